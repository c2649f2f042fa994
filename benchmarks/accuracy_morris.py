"""Accuracy of the three IST methods on subjects drawn from the Morris ranges.

Draws N subjects (seeded, uniform on the docs/model.md §9 ranges), simulates
each at 60 s and 180 s (noise-free, default protocol), analyses with every
method and prints mean and max |error| [%] per method, period and quantity
(truth: the simulation inputs vd, va, qp).

    python benchmarks/accuracy_morris.py [--subjects 50] [--seed 7]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd

import istlung
from istlung.parameters import MORRIS_RANGES


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--subjects", type=int, default=50)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    subjects = []
    for _ in range(args.subjects):
        d = {k: rng.uniform(*MORRIS_RANGES[k]) for k in MORRIS_RANGES if k != "period"}
        subjects.append(istlung.Subject(**d))
    rows = []
    t0 = time.perf_counter()
    for period in (60.0, 180.0):
        recs = istlung.simulate_many(subjects, istlung.Protocol(period=period))
        for s, rec in zip(subjects, recs, strict=True):
            for method in ("tidal", "sinusoid", "model"):
                res = istlung.analyse(rec, method=method)
                for q, attr in (("vd", "vd"), ("elv", "va"), ("qp", "qp")):
                    truth = getattr(s, attr)
                    rows.append(dict(method=method, period=period, quantity=q,
                                     err=100 * (getattr(res, q) - truth) / truth))
    df = pd.DataFrame(rows)
    df["abs_err"] = df["err"].abs()
    summary = (df.groupby(["method", "period", "quantity"])["abs_err"]
               .agg(mean="mean", max="max").round(2).unstack("quantity"))
    print(f"{args.subjects} Morris subjects, seed {args.seed}: |error| [%] "
          f"({time.perf_counter() - t0:.0f} s)")
    print(summary.to_string())


if __name__ == "__main__":
    main()
