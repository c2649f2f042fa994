# Two entry points, both set everything up on a fresh machine (Python >= 3.11 and pip):
#   make demo   simulate the standard subject and write a recording and its figure
#   make test   lint and run the test suite
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/istlung demo --out demo-output

test: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(PY) -m pytest -q

# make bench   speed of simulate against the plain solve_ivp reference, and its scaling
bench: $(STAMP)
	$(PY) benchmarks/bench_simulate.py
	$(PY) benchmarks/bench_scaling.py --quick

clean:
	rm -rf $(VENV) demo-output .pytest_cache .ruff_cache
