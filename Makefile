# Two entry points, both set everything up on a fresh machine (Python >= 3.11 and pip):
#   make demo   simulate the standard subject and write a recording and its figure
#   make test-all   lint and run the whole test suite (what CI runs)
# and, for everyday work:
#   make test       lint and run the fast tier (every test not marked slow)
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test test-all bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/istlung demo --out demo-output

test: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(PY) -m pytest -q -m "not slow"

test-all: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(PY) -m pytest -q

# make bench   every benchmark (simulate, analysis, trend, reading, fit_lung, studies,
#              scaling), then a summary of each figure beside its reference (see
#              benchmarks/README.md; BENCH_ARGS=--quick for reduced sizes)
bench: $(STAMP)
	$(PY) benchmarks/run_all.py $(BENCH_ARGS)

clean:
	rm -rf $(VENV) demo-output .pytest_cache .ruff_cache
