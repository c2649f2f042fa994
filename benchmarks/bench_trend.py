"""Trend over an 8-hour 100 Hz recording: time against reading it, and peak memory.

An 8-hour IST recording of the ``normal`` subject (forcing period 180 s, mild
noise and tidal-volume variability) is written as a lab-style CSV (the
columns and number formats of ``bench_read.py``). In one run, interleaved,
the median wall times of

* ``pandas.read_csv`` of the file,
* ``istlung.read_recording`` of the file,
* the trend: ``read_recording`` once, then
  ``istlung.analysis.trend.analyse_trend`` with the tidal method (windows of
  two periods, one period apart),
* and, to show where the trend's time goes, the conditioning of the whole
  recording alone (:func:`istlung.analysis.conditioning.condition`, which the
  trend runs once),

and, in a fresh interpreter, the resident high-water mark of reading plus
the trend over the resident size after the imports. Targets: trend at most
3x ``read_recording``; peak memory at most 3x the file's numeric data
(rows x columns x 8 bytes).

    python benchmarks/bench_trend.py [--hours 8] [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_read import HEADER, median_times  # noqa: E402

PERIOD = 180.0

# fresh interpreter: warm the imports and compiled code on a short file, reset the
# high-water mark (Linux: 5 into /proc/self/clear_refs), then read and trend the big one
_MEMORY = """
import json, sys
import istlung
from istlung.analysis.trend import analyse_trend
def status(key):
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) * 1024 for line in fh if line.startswith(key))
small, path, period = sys.argv[1], sys.argv[2], float(sys.argv[3])
analyse_trend(istlung.read_recording(small), period)
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")
base = status("VmRSS:")
df = analyse_trend(istlung.read_recording(path), period)
peak = status("VmHWM:")
print(json.dumps({"rss_increase": peak - base, "windows": len(df),
                  "failed": int((df["quality"] == "failed").sum())}))
"""


def write_recording_export(path: Path, hours: float, fs: float = 100.0, seed: int = 1) -> int:
    """Write a simulated IST recording as the lab-style CSV of ``bench_read.py``.

    Columns ``Time (s)``, ``Flow (L/s)``, ``Volume (L)``, ``N2O (%)`` and an
    ignored ``CO2 (%)``; returns the row count.
    """
    import istlung

    proto = istlung.Protocol(period=PERIOD, duration=hours * 3600.0, fs=fs, noise_f=0.0005,
                             noise_flow=0.005, vt_cv=0.05)
    rec = istlung.simulate("normal", proto, seed=seed, truth=False)
    n = len(rec)
    co2 = 2.5 + 2.5 * np.sin(2 * np.pi * rec.time_s / 5.0)
    data = np.column_stack([rec.time_s, rec.flow_l_s, rec.volume_l, 100.0 * rec.fn2o, co2])
    del rec
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(HEADER + "\n")
        step = 200_000
        for i in range(0, n, step):
            np.savetxt(fh, data[i:i + step], fmt=["%.2f", "%.5f", "%.5f", "%.4f", "%.3f"],
                       delimiter=",")
    return n


def memory(small: Path, path: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", _MEMORY, str(small), str(path), str(PERIOD)],
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=8.0)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()

    import pandas as pd

    from istlung.analysis.conditioning import condition
    from istlung.analysis.trend import analyse_trend
    from istlung.io import read_recording

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "recording.csv"
        small = Path(tmp) / "short.csv"
        n = write_recording_export(path, args.hours)
        write_recording_export(small, 0.25)
        ncols = len(HEADER.split(","))
        numeric = n * ncols * 8
        print(f"file: {n:,} rows x {ncols} columns, {path.stat().st_size / 1e6:.0f} MB on disk, "
              f"{numeric / 1e6:.0f} MB of numbers")
        analyse_trend(read_recording(small), PERIOD)  # warm imports and compiled code
        read_recording(path)  # and the page cache
        result = {}

        def trend():
            result["df"] = analyse_trend(read_recording(path), PERIOD)

        result["rec"] = read_recording(path)

        def conditioning():
            condition(result["rec"], PERIOD)

        t_pd, t_read, t_trend, t_cond = median_times(
            [lambda: pd.read_csv(path), lambda: read_recording(path), trend, conditioning],
            args.runs)
        del result["rec"]
        df = result["df"]
        print(f"pandas.read_csv          {t_pd:6.2f} s (median of {args.runs})")
        print(f"istlung.read_recording   {t_read:6.2f} s (median of {args.runs})")
        print(f"read + tidal trend       {t_trend:6.2f} s (median of {args.runs}; "
              f"{len(df)} windows, {int((df['quality'] == 'failed').sum())} failed)")
        print(f"  of which conditioning  {t_cond:6.2f} s (condition() of the whole recording, "
              "median)")
        print(f"time ratio trend / read  {t_trend / t_read:6.2f} x   (target <= 3)")
        good = df[df["quality"] != "failed"]
        print(f"trend medians            VD {good['vd_l'].median():.4f} L, ELV "
              f"{good['elv_l'].median():.3f} L, Qp {good['qp_l_min'].median():.3f} L/min "
              "(truth 0.15, 2.5, 5.0)")
        m = memory(small, path)
        print(f"peak memory read + trend {m['rss_increase'] / 1e6:6.0f} MB RSS increase = "
              f"{m['rss_increase'] / numeric:4.2f} x numeric data   (target <= 3)")


if __name__ == "__main__":
    main()
