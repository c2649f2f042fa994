"""Simulate-and-analyse: the IST of a virtual subject at one or more forcing periods."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import pandas as pd

from istlung.analysis.api import analyse
from istlung.model import simulate
from istlung.parameters import Protocol, Subject, load_subject

QUANTITIES = (("vd", "vd", "L"), ("elv", "va", "L"), ("qp", "qp", "L/min"))


@dataclass
class ISTRun:
    """The IST of one subject at several periods.

    Attributes
    ----------
    subject : Subject
        The simulated subject (its inputs are the truth, docs/model.md §10.8).
    method : str
        Analysis method.
    results : dict
        Forcing period [s] -> ISTResult.
    table : pandas.DataFrame
        One row per (period, quantity): truth, recovered, standard error,
        error [%] against the input, and for ELV the error [%] against the
        periodic end-expiratory volume.
    ratios : dict
        ``elv_ratio`` = ELV(p1)/ELV(p2) and ``qp_ratio`` = Qp(p1)/Qp(p2) for the
        first two periods (ELV60/ELV180 and Qp60/Qp180 by default).
    """

    subject: Subject
    method: str
    results: dict
    table: object
    ratios: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {
            "subject": self.subject.name,
            "method": self.method,
            "periods": {f"{p:g}": r.to_dict() for p, r in self.results.items()},
            "table": self.table.to_dict(orient="records"),
            "ratios": self.ratios,
        }


def run_ist(subject: Subject | str = "normal", periods: Sequence[float] = (60.0, 180.0), *,
            method: str = "tidal", protocol: Protocol | None = None, seed: int | None = 0,
            multi_forcing: bool = False, **analysis_options) -> ISTRun:
    """Simulate a subject at each forcing period and analyse each recording.

    Parameters
    ----------
    subject : Subject or str
        Subject or built-in name / TOML path.
    periods : sequence of float, [s]
        Forcing periods; the heterogeneity ratios use the first two.
    method : {"tidal", "sinusoid", "model"}
        Analysis method.
    protocol : Protocol, optional
        Protocol for all periods (its ``period`` is replaced); artefacts such
        as ``noise_f`` apply to every run.
    seed : int, optional
        Seed of the artefacts (each period gets ``[seed, k]``).
    multi_forcing : bool
        One multi-forcing test (a sum of the periods' sines, each of the
        protocol's amplitude divided by the number of periods, seed
        ``[seed, 0]``) analysed at each period, instead of one test per
        period.
    **analysis_options
        Passed to :func:`istlung.analyse` (``discard``, ``window``,
        ``recirculation``, ...).

    Returns
    -------
    ISTRun
    """
    subj = load_subject(subject)
    base = protocol or Protocol()
    results = {}
    rows = []
    multi = None
    if multi_forcing:
        multi = simulate(subj, base.replace(period=tuple(float(p) for p in periods),
                                            amplitude=base.amplitudes[0]),
                         seed=None if seed is None else [int(seed), 0], truth=False)
    for k, period in enumerate(periods):
        rec = multi if multi is not None else simulate(
            subj, base.replace(period=float(period)),
            seed=None if seed is None else [int(seed), k], truth=False)
        res = analyse(rec, period=float(period), method=method, **analysis_options)
        results[float(period)] = res
        for name, truth_attr, unit in QUANTITIES:
            truth = float(getattr(subj, truth_attr))
            value = float(getattr(res, name))
            row = dict(period_s=float(period), quantity=name, unit=unit, truth=truth,
                       recovered=value, se=float(getattr(res, f"{name}_se")),
                       error_pct=100.0 * (value - truth) / truth)
            if name == "elv":
                eev = subj.periodic_eev
                row["error_vs_eev_pct"] = 100.0 * (value - eev) / eev
            rows.append(row)
    ratios = {}
    if len(periods) >= 2:
        a, b = (results[float(p)] for p in periods[:2])
        ratios = {"periods": [float(periods[0]), float(periods[1])],
                  "elv_ratio": a.elv / b.elv, "qp_ratio": a.qp / b.qp}
    return ISTRun(subject=subj, method=method, results=results, table=pd.DataFrame(rows),
                  ratios=ratios)
