"""Speed of the default signal conditioning (what every ``istlung.analyse`` call pays).

:func:`istlung.analysis.conditioning.condition` with its defaults (unit,
sign, flow-scale and volume-balance checks, analyser delay and response
estimated, deconvolution) on

* the default simulated recording (540 s at 100 Hz, ``normal`` subject), and
* an 8-hour 100 Hz recording (mild noise and tidal-volume variability, as in
  ``bench_trend.py``),

each timed (wall and process CPU time) as the median of interleaved runs
beside one default ``istlung.simulate`` (540 s), so that the ratio holds
under a shared load.
Also ``analyse(rec, method="tidal")`` with the default conditioning and with
``delay=0, response_time=0, flow_correction="none"`` (540 s).
Targets: 540 s <= 10 ms, 8 h <= 0.1 s.

    python benchmarks/bench_conditioning.py [--runs 15] [--hours 8]
"""

from __future__ import annotations

import argparse
import statistics
import time

import istlung
from istlung.analysis.conditioning import condition

PERIOD = 180.0


def median_times(fns, runs: int) -> tuple[list[float], list[float]]:
    """Median wall and process (CPU) times [s] of each function; runs interleaved
    so that load hits all alike (the CPU time is the steadier one on a shared
    machine)."""
    wall: list[list[float]] = [[] for _ in fns]
    cpu: list[list[float]] = [[] for _ in fns]
    for _ in range(runs):
        for k, fn in enumerate(fns):
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    return ([statistics.median(t) for t in wall], [statistics.median(t) for t in cpu])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--hours", type=float, default=8.0)
    args = ap.parse_args(argv)

    proto = istlung.Protocol(period=PERIOD)
    short = istlung.simulate("normal", proto, truth=False)
    long = istlung.simulate("normal", istlung.Protocol(period=PERIOD,
                                                       duration=args.hours * 3600.0,
                                                       noise_f=0.0005, noise_flow=0.005,
                                                       vt_cv=0.05), seed=1, truth=False)

    def sim():
        istlung.simulate("normal", proto, truth=False)

    def cond_short():
        condition(short, PERIOD)

    def cond_long():
        condition(long, PERIOD)

    def tidal_default():
        istlung.analyse(short, period=PERIOD, method="tidal")

    def tidal_bare():
        istlung.analyse(short, period=PERIOD, method="tidal", delay=0, response_time=0,
                        flow_correction="none")

    fns = (sim, cond_short, cond_long, tidal_default, tidal_bare)
    for fn in fns:          # warm: compile or load the cached kernels
        fn()
    wall, cpu = median_times(fns, args.runs)
    info = condition(short, PERIOD).info
    names = ("simulate 540 s (reference)", "condition 540 s, 100 Hz",
             f"condition {args.hours:g} h, 100 Hz", "analyse tidal, default",
             "analyse tidal, no conditioning")
    targets = ("", "target 10 ms", "target 100 ms", "", "")
    print(f"{'':34s} {'wall':>9s} {'cpu':>9s}   cpu / simulate")
    for name, w, c, tg in zip(names, wall, cpu, targets, strict=True):
        print(f"{name:34s} {1e3 * w:6.1f} ms {1e3 * c:6.1f} ms   {c / cpu[0]:6.2f}   {tg}")
    print(f"{len(long):,} samples in the long recording")
    print(f"estimates (540 s): delay {info['delay_s']:.4f} s, "
          f"response time {info['response_time_s']:.4f} s")


if __name__ == "__main__":
    main()
