"""Reading an 8-hour 100 Hz lab export: time against pandas.read_csv, and peak memory.

Targets: ``istlung.read_recording`` at most 1.5x the median wall time of
``pandas.read_csv`` of the same file, and a peak memory increase while reading
at most 3x the file's numeric data (rows x columns x 8 bytes).

    python benchmarks/bench_read.py [--hours 8] [--runs 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HEADER = "Time (s),Flow (L/s),Volume (L),N2O (%),CO2 (%)"

# run in a fresh interpreter: peak RSS increase while reading, over the RSS after imports
# (Linux: writing 5 to /proc/self/clear_refs resets the high-water mark VmHWM)
_MEMORY = """
import json, sys, tracemalloc
import pandas, istlung
from istlung.io import read_recording
def status(key):
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) * 1024 for line in fh if line.startswith(key))
which, path = sys.argv[1], sys.argv[2]
read = (lambda: pandas.read_csv(path)) if which == "pandas" else (lambda: read_recording(path))
read()  # load lazily imported modules; then measure a second read
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")
base = status("VmRSS:")
tracemalloc.start()
obj = read()
traced = tracemalloc.get_traced_memory()[1]
peak = status("VmHWM:")
print(json.dumps({"rss_increase": peak - base, "tracemalloc_peak": traced}))
"""


def write_export(path: Path, hours: float, fs: float = 100.0) -> int:
    """Write a lab-style CSV (5 columns) of ``hours`` at ``fs``; return the row count."""
    n = int(round(hours * 3600 * fs))
    rng = np.random.default_rng(0)
    t = np.arange(n) / fs
    flow = 0.5 * np.sin(2 * np.pi * t / 4.0) + 0.01 * rng.standard_normal(n)
    vol = np.cumsum(flow) / fs
    n2o = 6.0 + 3.0 * np.sin(2 * np.pi * t / 180.0) + 0.05 * rng.standard_normal(n)
    co2 = 2.5 + 2.5 * np.sin(2 * np.pi * t / 4.0)
    data = np.column_stack([t, flow, vol, n2o, co2])
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(HEADER + "\n")
        step = 200_000
        for i in range(0, n, step):
            np.savetxt(fh, data[i:i + step], fmt=["%.2f", "%.5f", "%.5f", "%.4f", "%.3f"],
                       delimiter=",")
    return n


def median_times(fns, runs: int) -> list[float]:
    """Median wall time of each function; runs interleaved so that load hits both alike."""
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(runs):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times]


def memory(which: str, path: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", _MEMORY, which, str(path)], check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=8.0)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()

    import pandas as pd

    from istlung.io import read_recording

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "export.csv"
        n = write_export(path, args.hours)
        ncols = len(HEADER.split(","))
        numeric = n * ncols * 8
        print(f"file: {n:,} rows x {ncols} columns, {path.stat().st_size / 1e6:.0f} MB on disk, "
              f"{numeric / 1e6:.0f} MB of numbers")
        read_recording(path)  # warm imports and the page cache
        t_pd, t_ist = median_times([lambda: pd.read_csv(path), lambda: read_recording(path)],
                                   args.runs)
        print(f"pandas.read_csv          {t_pd:6.2f} s (median of {args.runs})")
        print(f"istlung.read_recording   {t_ist:6.2f} s (median of {args.runs})")
        print(f"time ratio               {t_ist / t_pd:6.2f} x   (target <= 1.5)")
        for which in ("pandas", "istlung"):
            m = memory(which, path)
            print(f"peak memory {which:8s}     {m['rss_increase'] / 1e6:6.0f} MB RSS increase = "
                  f"{m['rss_increase'] / numeric:4.2f} x numeric data"
                  + ("   (target <= 3)" if which == "istlung" else "")
                  + f"; tracemalloc peak {m['tracemalloc_peak'] / 1e6:.0f} MB")


if __name__ == "__main__":
    main()
