"""Speed of a 2-compartment lung fit against one default simulation, in one run.

A 2-compartment fit (``istlung.fit_lung(..., compartments=2)``: conditioning,
the N = 1 and N = 2 fits for the model selection, intervals with the profile
widening of the N = 2 fit, and the paper's ratios of the fitted lung) of two
540 s, 100 Hz recordings (60 s and 180 s forcing, analyser noise 0.0005) of
the built-in embolism subject. Target: the median fit time at most 100 times
the median time of one default ``istlung.simulate`` measured in the same run.
The fit with the analyser given (no delay estimation) and without the ratios
is timed as well, to show where the time goes, and a fit of recordings with an
analyser response (as a laboratory's are), which is fitted at the recorded
rate. On a loaded machine a long task is preempted more than a millisecond
one, which inflates the wall-time ratio; the ratio of the process (CPU) times
is printed beside it.

    python benchmarks/bench_fit_lung.py [--repeats N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import istlung

TARGET_RATIO = 100.0


def median_time(fn, repeats: int, clock=time.perf_counter) -> float:
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="fits timed (median)")
    args = parser.parse_args()
    subject = istlung.load_subject("embolism")
    recs = [istlung.simulate(subject, istlung.Protocol(period=p, noise_f=5e-4), seed=k,
                             truth=False) for k, p in enumerate((60.0, 180.0))]
    istlung.simulate("normal")  # warm (compilation)
    t_sim = median_time(lambda: istlung.simulate("normal"), max(10, 5 * args.repeats))
    fit = istlung.fit_lung(recs, compartments=2)  # warm
    t_fit = median_time(lambda: istlung.fit_lung(recs, compartments=2), args.repeats)
    t_bare = median_time(lambda: istlung.fit_lung(recs, compartments=2, delay=0.0,
                                                  response_time=0.0, ratios=False),
                         args.repeats)
    t_sim2 = median_time(lambda: istlung.simulate("normal"), max(10, 5 * args.repeats))
    t_sim = statistics.median([t_sim, t_sim2])
    ratio = t_fit / t_sim
    cpu_fit = median_time(lambda: istlung.fit_lung(recs, compartments=2), args.repeats,
                          time.process_time)
    cpu_sim = median_time(lambda: istlung.simulate("normal"), max(20, 10 * args.repeats),
                          time.process_time)
    print(f"default simulate           {t_sim * 1e3:8.1f} ms (median, before and after)")
    print(f"fit_lung, 2 compartments   {t_fit:8.2f} s  = {ratio:6.1f} x simulate "
          f"(target <= {TARGET_RATIO:g} x): {'met' if ratio <= TARGET_RATIO else 'NOT met'}")
    print(f"  analyser given, no ratios {t_bare:7.2f} s  = {t_bare / t_sim:6.1f} x simulate")
    print(f"  CPU time                 {cpu_fit:8.2f} s  = {cpu_fit / cpu_sim:6.1f} x simulate "
          f"({cpu_sim * 1e3:.2f} ms)")
    runs = fit.diagnostics["model_runs"]
    print(f"  model runs (two recordings each): {runs[0]} fitted (0.1 s steps), {runs[1]} "
          f"coarse (0.5 s), {runs[2]} Jacobian (1 s); "
          f"{fit.diagnostics['ranked_starts']} starts ranked (one recording each)")
    print(f"  ELV {fit.elv_l:.3f} L (truth {subject.va:g}), Qp {fit.qp_l_min:.3f} L/min "
          f"(truth {subject.qp:g}), selected N = {fit.selected_compartments}")
    # what a laboratory recording costs: an analyser response to model (fitted at the
    # recorded rate, not 25 Hz)
    lab = [istlung.simulate(subject, istlung.Protocol(period=p, noise_f=5e-4, delay=0.3,
                                                      response_time=0.1), seed=k, truth=False)
           for k, p in enumerate((60.0, 180.0))]
    lab_fit = istlung.fit_lung(lab, compartments=2)
    t_lab = median_time(lambda: istlung.fit_lung(lab, compartments=2), args.repeats)
    print(f"  with an analyser (delay 0.3 s, response 0.1 s; fitted at "
          f"{lab_fit.diagnostics['fit_fs_hz'][0]:.0f} Hz) {t_lab:6.2f} s = "
          f"{t_lab / t_sim:6.1f} x simulate; selected ELV {lab_fit.selected.elv_l:.3f} L, "
          f"Qp {lab_fit.selected.qp_l_min:.3f} L/min")


if __name__ == "__main__":
    main()
