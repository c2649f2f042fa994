"""Speed of the forward model against a plain solve_ivp run of the same model.

Measures, in one run (timings interleaved so that all of them see the same
machine load):

1. one 540 s, 100 Hz simulation of `normal` (period 180 s): the default call
   ``istlung.simulate(subject, Protocol())`` and the same with
   ``truth=False``, each the median of ``--repeats`` calls, against the plain
   solve_ivp RK45 (rtol 1e-6) reference of tests/reference_model.py, the
   median of ``--ref-repeats`` runs, single thread. Prints the medians, the
   spread (25th-75th percentile), both ratios to RK45, the default/truth=False
   ratio, the cost of the first access to the (deferred) truth, and each
   result's max |error| against the stored RK45 rtol 1e-10 reference;
2. simulate_many of ``--subjects`` subjects drawn (seeded) from the Morris
   ranges of docs/model.md §9, on 1 thread and on all cores.

    python benchmarks/bench_simulate.py [--repeats 30] [--ref-repeats 3] [--subjects 1000]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import istlung  # noqa: E402
from istlung.parameters import MORRIS_RANGES  # noqa: E402
from reference_model import reference_simulate  # noqa: E402


def morris_subjects(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    subs, periods = [], []
    for _ in range(n):
        d = {k: rng.uniform(lo, hi) for k, (lo, hi) in MORRIS_RANGES.items()}
        periods.append(d.pop("period"))
        if d["ti"] >= 60.0 / d["rr"]:  # invalid combination: shorten ti
            d["ti"] = 0.5 * 60.0 / d["rr"]
        subs.append(istlung.Subject(**d))
    return subs, periods


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def _fmt(times: list[float]) -> str:
    q25, q50, q75 = np.percentile(times, [25, 50, 75]) * 1e3
    return f"{q50:9.3f} ms  (IQR {q25:.3f}-{q75:.3f}, n={len(times)})"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=30, help="calls per simulate median")
    ap.add_argument("--ref-repeats", type=int, default=3, help="RK45 runs for its median")
    ap.add_argument("--subjects", type=int, default=1000, help="simulate_many subjects")
    args = ap.parse_args()
    if args.repeats < 10 or args.ref_repeats < 3:
        ap.error("medians need --repeats >= 10 and --ref-repeats >= 3")
    from numba import set_num_threads

    subject = istlung.load_subject("normal")
    proto = istlung.Protocol()
    istlung.simulate(subject, proto)  # warm (compiled kernel from cache)
    istlung.simulate(subject, proto, truth=False)
    t_default, t_fast, t_ref, t_truth = [], [], [], []
    per_block = -(-args.repeats // args.ref_repeats)
    for _ in range(args.ref_repeats):
        dt, (_, f_ref, _) = _timed(lambda: reference_simulate(
            subject, period=proto.period, method="RK45", rtol=1e-6, atol=1e-9))
        t_ref.append(dt)
        for i in range(per_block):
            # what users run, and truth=False, alternating which goes first
            for truth in ((True, False) if i % 2 == 0 else (False, True)):
                dt, r = _timed(lambda truth=truth: istlung.simulate(subject, proto, truth=truth))
                (t_default if truth else t_fast).append(dt)
                if truth:
                    rec = r
                else:
                    rec_fast = r
        # first access to the deferred truth of the last default recording
        t0 = time.perf_counter()
        rec.truth.fa  # noqa: B018
        dt = time.perf_counter() - t0
        t_truth.append(dt)
    stored = np.load(ROOT / "tests" / "data" / "reference_fn2o.npz")["normal_180_fn2o"]
    med_ref = float(np.median(t_ref))
    med_def = float(np.median(t_default))
    med_fast = float(np.median(t_fast))
    print("one 540 s, 100 Hz simulation of 'normal', period 180 s (single thread, medians)")
    print(f"  simulate (default)         {_fmt(t_default)}   max|err| "
          f"{np.abs(rec.fn2o - stored).max():.1e}")
    print(f"  simulate (truth=False)     {_fmt(t_fast)}   max|err| "
          f"{np.abs(rec_fast.fn2o - stored).max():.1e}")
    print(f"  first access to .truth     {_fmt(t_truth)}")
    print(f"  solve_ivp RK45 rtol 1e-6   {_fmt(t_ref)}   max|err| "
          f"{np.abs(f_ref - stored).max():.1e}")
    print(f"  ratio RK45 / default       {med_ref / med_def:9.0f} x   (target >= 1000)")
    print(f"  ratio RK45 / truth=False   {med_ref / med_fast:9.0f} x   (target >= 1500)")
    print(f"  default / truth=False      {med_def / med_fast:9.2f}     (target <= 1.3)")
    print(f"  conservation (default)     {rec.truth.conservation['relative_imbalance']:.1e}")

    if args.subjects <= 0:
        return
    subs, periods = morris_subjects(args.subjects)
    protos = [proto.replace(period=p) for p in periods]
    istlung.simulate_many(subs[:2], protocols=protos[:2])  # warm the parallel kernel
    for threads in (1, os.cpu_count() or 1):
        set_num_threads(threads)
        t0 = time.perf_counter()
        recs = istlung.simulate_many(subs, protocols=protos, n_threads=threads)
        dt = time.perf_counter() - t0
        worst = max(r.meta["conservation"]["relative_imbalance"] for r in recs)
        print(f"simulate_many: {len(subs)} Morris subjects, {threads} thread(s): {dt:6.2f} s "
              f"({len(subs) / dt:7.1f} subjects/s), worst conservation {worst:.1e}")


if __name__ == "__main__":
    main()
