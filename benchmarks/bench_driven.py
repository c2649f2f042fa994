"""Speed of the driven model and of the model-based fit against the parametric simulate.

On the 540 s, 100 Hz recording of the built-in normal subject (180 s
forcing), in one run and interleaved (so that the machine's load falls on all
of them alike), the medians of

* ``istlung.simulate`` of that recording (default protocol but the period),
* ``istlung.simulate_driven`` driven by the model fit's signals
  (``prepare_drive``: recorded flow, volume and inspired concentration) with
  a one-compartment lung, the layout of its steps included,
* ``DrivenSignals.run``, the same without building the layout (what each
  evaluation of the fit costs),
* ``istlung.analyse(rec, method="model", delay=0, response_time=0,
  flow_correction="none")``, the model-based fit,

and their ratios to the simulate, in wall-clock time and in the thread's CPU
time (``time.thread_time``: on a shared machine a 20 ms call is preempted far
more often than a 1 ms one, which inflates the wall-clock ratio). Target: the
model fit at most 20 times the simulate.

    python benchmarks/bench_driven.py [--rounds N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import istlung
from istlung.analysis.model_fit import prepare_drive
from istlung.model.engine import DrivenSignals

TARGET_RATIO = 20.0


def _once(fn) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), time.thread_time()
    fn()
    return time.perf_counter() - t0, time.thread_time() - c0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15, help="interleaved rounds (median)")
    args = parser.parse_args()
    subject = istlung.load_subject("normal")
    proto = istlung.Protocol(period=180.0)
    rec = istlung.simulate(subject, proto)
    d = prepare_drive(rec, 180.0, 360.0)
    lung = istlung.Subject(vd=subject.vd, va=subject.va, vt=2.0 * subject.vd + 0.1, ti=0.5,
                           rr=30.0, gamma=1.0, shunt=0.0, cardiac_output=subject.qp,
                           name="one compartment")
    signals = DrivenSignals(d.t, d.flow, d.fi, volume_l=d.vol)
    cases = {
        "simulate (parametric)": (lambda: istlung.simulate(subject, proto), 10),
        "simulate_driven": (lambda: istlung.simulate_driven(lung, d.t, d.flow, d.fi,
                                                            volume_l=d.vol,
                                                            initial_f=d.fbar), 5),
        "DrivenSignals.run": (lambda: signals.run(lung, initial_f=d.fbar), 5),
        "model fit (analyse)": (lambda: istlung.analyse(rec, method="model", delay=0.0,
                                                        response_time=0.0,
                                                        flow_correction="none"), 1),
    }
    for fn, _ in cases.values():
        fn()  # warm (compilation)
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in cases}
    for _ in range(args.rounds):
        for name, (fn, inner) in cases.items():
            times[name].extend(_once(fn) for _ in range(inner))
    wall = {name: statistics.median(w for w, _ in v) for name, v in times.items()}
    cpu = {name: statistics.median(c for _, c in v) for name, v in times.items()}
    ref, ref_cpu = wall["simulate (parametric)"], cpu["simulate (parametric)"]
    print(f"{'':24s} {'wall':>8s}    {'ratio':>6s}   {'CPU':>8s}    {'ratio':>6s}")
    for name in cases:
        print(f"{name:24s} {wall[name] * 1e3:8.2f} ms {wall[name] / ref:6.2f} x "
              f"{cpu[name] * 1e3:8.2f} ms {cpu[name] / ref_cpu:6.2f} x")
    ratio = wall["model fit (analyse)"] / ref
    ratio_cpu = cpu["model fit (analyse)"] / ref_cpu
    res = istlung.analyse(rec, method="model", delay=0.0, response_time=0.0,
                          flow_correction="none")
    print(f"model fit / simulate {ratio:.1f} wall, {ratio_cpu:.1f} CPU (target <= "
          f"{TARGET_RATIO:g}): {'met' if ratio <= TARGET_RATIO else 'NOT met'} (wall)")
    print(f"  {signals.n_steps} driven steps for {d.t.size} samples; fit: "
          f"{res.diagnostics['nfev']} evaluations + {res.diagnostics['njev']} Jacobians")
    for name, attr in (("vd", "vd"), ("elv", "va"), ("qp", "qp")):
        est, truth = getattr(res, name), getattr(subject, attr)
        print(f"  {name:4s} {est:.6f} (truth {truth:g}, {100 * (est / truth - 1):+.4f} %)")


if __name__ == "__main__":
    main()
