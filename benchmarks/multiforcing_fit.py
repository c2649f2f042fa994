"""Lung fits from one multi-forcing test against two single-period tests.

For each virtual subject, ``istlung.fit_lung`` (2 compartments, model
selection by BIC) is run on

* two single-period tests: 540 s at 60 s and 540 s at 180 s (amplitude 0.03),
* one multi-forcing test of 600 s: 60 s + 180 s (amplitude 0.015 each, so the
  inspired range is that of one single test),

all at 50 Hz with white noise SD 0.0005 on the N2O fraction (a real
analyser). Printed: a markdown table of the errors of the selected fit's ELV
and Qp, whether the 95 % intervals of the N = 2 fit cover the truth, the
selected number of compartments, and the wall time of each fit.

    python benchmarks/multiforcing_fit.py [--subjects 10] [--seed 2026]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import istlung

FS = 50.0
NOISE = 5e-4


def random_subjects(n: int, seed: int) -> list:
    """2-compartment subjects over physiological ranges (no shunt)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        fv, ft, fq = rng.uniform(0.2, 0.8, size=3)
        out.append(istlung.Subject(
            name=f"random {i + 1}", vd=rng.uniform(0.1, 0.2), va=rng.uniform(1.5, 4.0),
            vt=rng.uniform(0.45, 0.9), ti=rng.uniform(1.5, 2.5), rr=rng.uniform(9.0, 16.0),
            gamma=rng.uniform(0.7, 1.3), shunt=0.0, cardiac_output=rng.uniform(3.5, 6.5),
            tidal_fraction=(ft, 1 - ft), volume_fraction=(fv, 1 - fv),
            perfusion_fraction=(fq, 1 - fq)))
    return out


def designs(subject, seed: int) -> dict:
    two = [istlung.simulate(subject, istlung.Protocol(period=p, fs=FS, noise_f=NOISE),
                            seed=[seed, k], truth=False) for k, p in enumerate((60.0, 180.0))]
    one = [istlung.simulate(subject, istlung.Protocol(period=(60.0, 180.0), duration=600.0,
                                                      fs=FS, noise_f=NOISE),
                            seed=[seed, 0], truth=False)]
    return {"two single tests (2 x 540 s)": two, "one multi-forcing test (600 s)": one}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=10)
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args()
    subjects = [istlung.load_subject("normal"), istlung.load_subject("embolism")]
    subjects += random_subjects(args.subjects, args.seed)
    rows = {}
    for i, s in enumerate(subjects):
        for label, recs in designs(s, 100 + i).items():
            t0 = time.perf_counter()
            fit = istlung.fit_lung(recs, compartments=2, ratios=False)
            dt = time.perf_counter() - t0
            sel = fit.selected
            r = dict(subject=s.name, elv=100 * (sel.elv_l / s.va - 1),
                     qp=100 * (sel.qp_l_min / s.qp - 1), n=fit.selected_compartments,
                     elv_cov=fit.elv_ci[0] <= s.va <= fit.elv_ci[1],
                     qp_cov=fit.qp_ci[0] <= s.qp <= fit.qp_ci[1], time=dt)
            rows.setdefault(label, []).append(r)
            print(f"{s.name:10s} {label:32s} ELV {r['elv']:+6.2f} %  Qp {r['qp']:+6.2f} %  "
                  f"N={r['n']}  covers ELV {r['elv_cov']!s:5s} Qp {r['qp_cov']!s:5s}  "
                  f"{dt:.1f} s", flush=True)
    print()
    print("| design | subjects | median abs. error ELV / Qp | worst ELV / Qp | "
          "intervals cover ELV / Qp | median fit time |")
    print("|---|---:|---|---|---|---:|")
    for label, rs in rows.items():
        e = np.array([abs(r["elv"]) for r in rs])
        q = np.array([abs(r["qp"]) for r in rs])
        ce = np.mean([r["elv_cov"] for r in rs]) * 100
        cq = np.mean([r["qp_cov"] for r in rs]) * 100
        tm = np.median([r["time"] for r in rs])
        print(f"| {label} | {len(rs)} | {np.median(e):.2f} % / {np.median(q):.2f} % | "
              f"{e.max():.2f} % / {q.max():.2f} % | {ce:.0f} % / {cq:.0f} % | {tm:.1f} s |")


if __name__ == "__main__":
    main()
