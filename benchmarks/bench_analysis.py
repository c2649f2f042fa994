"""Speed of the IST analysis of a 540 s, 100 Hz recording, against simulating it.

One run, the calls interleaved in rounds so that they see the same machine
load; each time is the **median** over ``--repeats`` rounds (the plain RK45
reference over ``--reference-runs``), and each ratio is to the median of the
default ``istlung.simulate`` measured in the same run (BLAS on one thread, as
the simulation kernel runs on one). Each round runs every slow call once,
then the millisecond ones (simulate, and tidal and sinusoid with and without
conditioning: the calls the targets compare) :data:`FAST_ROTATIONS` times,
each time in a new (seeded) random order: a call runs on the caches its
predecessor left, and so each follows each of the others, the simulate and a
slow call equally often. (In a fixed rotation one analysis would always run
right after the simulate, on the caches its fresh arrays evicted; a call timed
only after a model fit would be compared with a simulate timed on warm caches.)

* ``istlung.simulate(subject, Protocol(period=180.0))`` (default, the unit);
* one plain solve_ivp RK45 run of ``tests/reference_model.py``
  (``reference_simulate(subject, method="RK45", rtol=1e-6, atol=1e-9)``);
* ``istlung.analyse`` with the methods tidal, sinusoid, model and auto, each
  on the path without signal conditioning (``delay=0, response_time=0,
  flow_correction="none"``: what the studies run on simulated recordings)
  and as the default call (conditioning on);
* the default tidal and sinusoid calls with the period given (``period=180``
  instead of the recording's metadata), which checks it against the inspired
  concentration (:func:`istlung.analysis.period.check_period`);
* the default tidal and sinusoid calls on the same recording as an analyser
  shows it (:data:`ANALYSER`: a transport delay and a first-order response,
  :func:`istlung.model.artefacts.analyser`), whose conditioning estimates
  and removes them: what a laboratory file costs.

Targets (the default call and the no-conditioning path): tidal and
sinusoid <= 1x the default simulate, model <= 20x. The recovered VD, ELV
and Qp are printed with each.

    python benchmarks/bench_analysis.py [--repeats 15] [--reference-runs 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time
from pathlib import Path

# one BLAS thread: after the model fit's matrix products, idle BLAS workers spin and
# take the CPU from the next (sub-millisecond) calls on a shared machine
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import numpy as np  # noqa: E402

import istlung  # noqa: E402
from istlung.model.artefacts import analyser  # noqa: E402
from reference_model import reference_simulate  # noqa: E402

PERIOD = 180.0
#: Analyser delay [s] and first-order time constant [s] of the "analyser" cases.
ANALYSER = (0.3, 0.1)
PLAIN = dict(delay=0, response_time=0, flow_correction="none")
TARGETS = {"tidal": 1.0, "sinusoid": 1.0, "model": 20.0}

#: Calls of each millisecond case (simulate, tidal and sinusoid with and without
#: conditioning) per round, in a new order each time.
FAST_ROTATIONS = 5

#: Seed of the order of the millisecond calls in each rotation.
SHUFFLE_SEED = 20261225


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15,
                    help="calls per median (analysis and simulate; at least 10)")
    ap.add_argument("--reference-runs", type=int, default=3,
                    help="plain RK45 runs (about 1-2 s each)")
    args = ap.parse_args()
    subject = istlung.load_subject("normal")
    proto = istlung.Protocol(period=PERIOD)
    rec = istlung.simulate(subject, proto)
    fs = 1.0 / float(rec.time_s[1] - rec.time_s[0])
    lab = dataclasses.replace(rec, fn2o=analyser(rec.fn2o, fs, *ANALYSER), truth=None)

    fast = {"simulate (default)": lambda: istlung.simulate(subject, proto)}
    slow = {}
    for method in ("tidal", "sinusoid", "model", "auto"):
        plain = lambda m=method: istlung.analyse(rec, method=m, **PLAIN)  # noqa: E731
        default = lambda m=method: istlung.analyse(rec, method=m)  # noqa: E731
        classic = method in ("tidal", "sinusoid")
        (fast if classic else slow)[f"{method}, no conditioning"] = plain
        (fast if classic else slow)[f"{method}, default"] = default
        if method in ("tidal", "sinusoid"):
            slow[f"{method}, default, analyser"] = \
                lambda m=method: istlung.analyse(lab, method=m)  # noqa: E731
            # a period given (not the metadata's) is checked against the data
            slow[f"{method}, default, period given"] = \
                lambda m=method: istlung.analyse(rec, period=PERIOD, method=m)  # noqa: E731
    cases = {**fast, **slow}
    results = {name: fn() for name, fn in cases.items()}  # warm: imports, compiled kernels
    times: dict[str, list[float]] = {name: [] for name in cases}
    times["plain RK45 (rtol 1e-6)"] = []

    shuffle = np.random.default_rng(SHUFFLE_SEED)

    def timed(name, fn):
        t0 = time.perf_counter()
        fn()
        times[name].append(time.perf_counter() - t0)

    for k in range(max(args.repeats, args.reference_runs)):
        if k < args.repeats:
            for name, fn in slow.items():
                timed(name, fn)
            # the millisecond calls FAST_ROTATIONS times after the slow ones, each time
            # in a new order: a call runs on the caches its predecessor left (the
            # simulate's 8 MB of fresh arrays evict the recording the analyses read),
            # and in a fixed rotation one call would always follow the simulate
            for _ in range(FAST_ROTATIONS):
                for i in shuffle.permutation(len(fast)):
                    timed(*list(fast.items())[i])
        if k < args.reference_runs:
            timed("plain RK45 (rtol 1e-6)",
                  lambda: reference_simulate(subject, method="RK45", rtol=1e-6, atol=1e-9))

    med = {name: statistics.median(v) for name, v in times.items()}
    unit = med["simulate (default)"]
    print(f"540 s, 100 Hz recording of 'normal' (period {PERIOD:g} s); medians of "
          f"{args.repeats} interleaved rounds ({FAST_ROTATIONS} calls per round of the "
          f"millisecond cases, {args.reference_runs} RK45 runs)")
    print(f"{'':32s} {'median':>11s} {'/ simulate':>11s}   recovered")
    for name, dt in med.items():
        line = f"{name:32s} {dt * 1e3:8.3f} ms {dt / unit:10.2f}x"
        res = results.get(name)
        if res is not None and hasattr(res, "vd"):
            line += f"   VD {res.vd:.4f} L  ELV {res.elv:.3f} L  Qp {res.qp:.3f} L/min"
        method = name.split(",")[0]
        if name.endswith(("no conditioning", "default")) and method in TARGETS:
            line += f"   (target <= {TARGETS[method]:g}x)"
        if name.endswith("analyser"):
            est = results[name].conditioning
            line += (f"   (estimated delay {est['delay_s']:.3f} s, time constant "
                     f"{est['response_time_s']:.3f} s)")
        print(line)


if __name__ == "__main__":
    main()
