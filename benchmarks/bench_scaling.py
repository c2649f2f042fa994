"""How the cost of one simulation scales with duration, sampling rate and compartments.

For the `normal` subject (period 180 s, default max_step 0.1 s) it times, as
medians of ``--repeats`` interleaved calls on one thread:

* the default call ``istlung.simulate(subject, protocol)``,
* the same with ``truth=False``,
* the first access to the default call's (deferred) truth,

against duration (60-5400 s at 100 Hz), sampling rate (25-1000 Hz over 540 s)
and number of alveolar compartments (1-200 equal ones, 540 s at 100 Hz), and
fits the linear constants by least squares: microseconds per sample (duration
and rate tables) and per compartment-step (compartment table). Prints
Markdown tables (the ones in benchmarks/README.md).

    python benchmarks/bench_scaling.py [--repeats 15] [--quick]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import istlung


def _steps(subject, proto) -> int:
    """Engine steps of a run: each phase cut into ceil(length / max_step) steps."""
    tb = 60.0 / subject.rr
    per_breath = (math.ceil(subject.ti / proto.max_step - 1e-9)
                  + math.ceil((tb - subject.ti) / proto.max_step - 1e-9))
    return int(round(proto.duration / tb * per_breath))


def _time(subject, proto, repeats: int) -> dict:
    """Median seconds of the default call, truth=False, and the first truth access."""
    istlung.simulate(subject, proto)
    istlung.simulate(subject, proto, truth=False)
    t_def, t_fast, t_truth = [], [], []
    for i in range(repeats):
        # alternate the order so that neither call always runs right after the other;
        # each recording is dropped before the next call, as in a study's loop
        for truth in ((True, False) if i % 2 == 0 else (False, True)):
            t0 = time.perf_counter()
            rec = istlung.simulate(subject, proto, truth=truth)
            (t_def if truth else t_fast).append(time.perf_counter() - t0)
            del rec
    for _ in range(repeats):  # apart: its 7.7 MiB per 540 s would evict the caches above
        rec = istlung.simulate(subject, proto)
        t0 = time.perf_counter()
        rec.truth.fa  # noqa: B018  (first access computes the deferred truth)
        t_truth.append(time.perf_counter() - t0)
        del rec
    return dict(default=float(np.median(t_def)), fast=float(np.median(t_fast)),
                truth=float(np.median(t_truth)))


def _fit(x, y) -> tuple[float, float]:
    """Least-squares ``y = a + b x``: (a, b)."""
    b, a = np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)
    return float(a), float(b)


def _table(title, label, rows, xkey, unit):
    print(f"\n### {title}\n")
    print(f"| {label} | samples | steps | default [ms] | truth=False [ms] | "
          f"default / truth=False | first truth access [ms] |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['x']:g} | {r['samples']:,} | {r['steps']:,} | {1e3 * r['default']:.3f} | "
              f"{1e3 * r['fast']:.3f} | {r['default'] / r['fast']:.2f} | "
              f"{1e3 * r['truth']:.2f} |")
    x = [r[xkey] for r in rows]
    for key, name in (("default", "default"), ("fast", "truth=False")):
        a, b = _fit(x, [r[key] for r in rows])
        print(f"\n{name}: {1e6 * b:.4f} us per {unit} + {1e3 * a:.3f} ms")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=15, help="calls per median (>= 10)")
    ap.add_argument("--quick", action="store_true", help="10 calls per median")
    args = ap.parse_args()
    repeats = 10 if args.quick else max(10, args.repeats)
    base = istlung.load_subject("normal")
    proto0 = istlung.Protocol()

    rows = []
    for duration in (60.0, 180.0, 540.0, 1800.0, 5400.0):
        proto = proto0.replace(duration=duration)
        r = _time(base, proto, repeats)
        rows.append(dict(x=duration, samples=proto.n_samples, steps=_steps(base, proto), **r))
    _table("Duration (100 Hz, 1 compartment)", "duration [s]", rows, "samples", "sample")

    rows = []
    for fs in (25.0, 100.0, 250.0, 1000.0):
        proto = proto0.replace(fs=fs)
        r = _time(base, proto, repeats)
        rows.append(dict(x=fs, samples=proto.n_samples, steps=_steps(base, proto), **r))
    _table("Sampling rate (540 s, 1 compartment; same steps, more samples)", "fs [Hz]", rows,
           "samples", "sample")

    rows = []
    for n in (1, 3, 10, 50, 200):
        frac = tuple([1.0 / n] * n)
        sub = base.replace(tidal_fraction=frac, volume_fraction=frac, perfusion_fraction=frac)
        r = _time(sub, proto0, repeats)
        steps = _steps(sub, proto0)
        rows.append(dict(x=n, samples=proto0.n_samples, steps=steps, cstep=n * steps, **r))
    _table("Alveolar compartments (540 s, 100 Hz)", "compartments", rows, "cstep",
           "compartment-step")


if __name__ == "__main__":
    main()
