"""Every benchmark in one run, then a summary of each figure beside its reference.

Runs each benchmark script of this folder as a subprocess (its output is
shown as it comes), in this order: simulate, analysis, trend, reading,
fit_lung, studies, scaling. Then prints a summary: per benchmark its exit
status, its wall time and the lines of its output that give a figure against
its reference or target (lines naming a target, a ratio, the RK45
reference or a cost per unit; the whole output when it is short).

By default each script runs at the size its targets are stated for, except
the scaling one (``--quick``). ``--quick`` runs every script at a reduced size
where it has an option for it (a first look in a few minutes; the figures
are then not those of the targets). ``--only NAME ...`` runs some of them.

    python benchmarks/run_all.py [--quick] [--only simulate studies]

Exit status 1 when a script failed (the others still run).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: name, script, arguments (target size), arguments with --quick.
BENCHMARKS = (
    ("simulate", "bench_simulate.py", [], ["--repeats", "10", "--ref-repeats", "1",
                                           "--subjects", "200"]),
    ("analysis", "bench_analysis.py", [], []),
    ("trend", "bench_trend.py", [], ["--hours", "1", "--runs", "1"]),
    ("reading", "bench_read.py", [], ["--hours", "1", "--runs", "3"]),
    ("fit_lung", "bench_fit_lung.py", [], ["--repeats", "1"]),
    ("studies", "bench_studies.py", [], ["--quick"]),
    ("scaling", "bench_scaling.py", ["--quick"], ["--quick"]),
)

#: A line of output that gives a figure against its reference (or a cost per unit).
FIGURE = re.compile(r"\btarget|\bratio|rk45|\breference|\bus per\b", re.IGNORECASE)


def run_one(script: str, args: list[str]) -> tuple[int, float, list[str]]:
    """Run one script; echo and return its output lines, exit status and wall time [s]."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, str(HERE / script), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, bufsize=1,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    lines = []
    for line in proc.stdout:
        print(line, end="", flush=True)
        lines.append(line.rstrip("\n"))
    rc = proc.wait()
    return rc, time.perf_counter() - t0, lines


def figures(lines: list[str], short: int = 10) -> list[str]:
    """The lines giving a figure beside its reference; all of a short output."""
    lines = [ln for ln in lines if ln.strip()]
    if len(lines) <= short:
        return lines
    got = [ln for ln in lines if FIGURE.search(ln)]
    return got or lines[-4:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="reduced sizes where possible")
    ap.add_argument("--only", nargs="+", metavar="NAME",
                    choices=[b[0] for b in BENCHMARKS], help="run only these benchmarks")
    args = ap.parse_args(argv)
    chosen = [b for b in BENCHMARKS if not args.only or b[0] in args.only]
    load0 = os.getloadavg()
    print(f"{os.cpu_count()} cores, load average {load0[0]:.2f} / {load0[1]:.2f} / "
          f"{load0[2]:.2f} at the start, python {sys.version.split()[0]}"
          + (", --quick (reduced sizes)" if args.quick else ""), flush=True)
    results = []
    for name, script, full, quick in chosen:
        a = quick if args.quick else full
        print(f"\n=== {name}: python benchmarks/{script} {' '.join(a)}".rstrip(), flush=True)
        rc, dt, lines = run_one(script, a)
        results.append((name, script, a, rc, dt, lines))
    print("\n" + "=" * 78)
    print(f"Summary (load average {os.getloadavg()[0]:.2f} at the end)")
    for name, script, a, rc, dt, lines in results:
        status = "ok" if rc == 0 else f"FAILED (exit {rc})"
        print(f"\n{name} ({script} {' '.join(a)}".rstrip() + f"): {status}, {dt:.0f} s")
        for ln in figures(lines):
            print(f"    {ln.strip()}")
    return 0 if all(r[3] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
