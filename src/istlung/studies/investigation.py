"""The investigation of the choices the paper does not state (docs/studies.md, Reproduce).

Subjects sampled from the Morris ranges (as the regression study, period 180 s)
and the nominal emphysema and embolism subjects (60 s and 180 s) are run once
per variant of :data:`VARIANTS` (initial state, analysis window, deadspace,
method, noise); :func:`investigation_table` says per variant what moves the
headline numbers of :func:`~istlung.studies.reproduce.reproduce`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.stats import linregress

from istlung.analysis import simulated as sim
from istlung.parameters import SUBJECTS
from istlung.runner import Failure

#: Investigation variants: (name, what it changes, protocol changes, analysis changes).
VARIANTS = (
    ("baseline", "as the studies: equilibrated start, discard 180 s + window 360 s, "
     "Bohr VD, tidal method, no noise", {}, {}),
    ("initial state: washin", "tracer-free start instead of equilibrated",
     {"initial": "washin"}, {}),
    ("window: discard 60 s, window 480 s", "shorter transient, longer window", {},
     {"discard": 60.0, "window": 480.0}),
    ("window: discard 360 s, window 360 s", "longer settling (recording 720 s)", {},
     {"discard": 360.0, "window": 360.0}),
    ("window: discard 180 s, window 180 s", "one 180 s period only", {},
     {"discard": 180.0, "window": 180.0}),
    ("deadspace: true VD", "the simulated VD passed to the analysis instead of Bohr", {},
     {"vd": "truth"}),
    ("method: sinusoid", "continuous-ventilation amplitude/phase method", {},
     {"method": "sinusoid"}),
    ("method: model", "forward model fitted to the recording (sampled subset)", {},
     {"method": "model"}),
    ("noise SD 0.001", "Gaussian noise on N2O, SD 0.001", {"noise_f": 0.001}, {}),
    ("noise SD 0.005", "Gaussian noise on N2O, SD 0.005", {"noise_f": 0.005}, {}),
)


def spread_order(slow: list[bool]) -> list[int]:
    """An order of the items that spreads the slow ones evenly among the others.

    Parameters
    ----------
    slow : list of bool
        Per item (in its original order): True for an expensive item.

    Returns
    -------
    list of int
        The original positions in the new order. Each kind keeps its relative
        order; the first slow item comes first (expensive work starts early),
        the others at even intervals.
    """
    fast = [j for j, s in enumerate(slow) if not s]
    heavy = [j for j, s in enumerate(slow) if s]
    if not heavy or not fast:
        return fast + heavy
    step = len(fast) / len(heavy)
    cuts = [round(i * step) for i in range(len(heavy))] + [len(fast)]
    return [j for h_i, h in enumerate(heavy) for j in (h, *fast[cuts[h_i]:cuts[h_i + 1]])]


def investigation_items(subjects: list, n_model: int, seed: int) -> tuple:
    """The runs of the investigation (:data:`VARIANTS`), the model fits spread out.

    Parameters
    ----------
    subjects : list of dict
        Sampled subjects (:func:`~istlung.parameters.populations.sample_subjects`),
        run at 180 s in every variant.
    n_model : int
        How many of them (the first) the slow ``model`` method runs.
    seed : int
        Seed of the artefacts.

    Returns
    -------
    items : list of dict
        Items of :func:`~istlung.studies._common.simulate_analyse`.
    where : list of tuple
        Per item: (variant index, ``"sample"`` or the nominal subject, subject
        index, period [s]), for :func:`investigation_table`.
    """
    nominal = {g: {k: v for k, v in SUBJECTS[g].items() if k != "source"} | {"name": g}
               for g in ("emphysema", "embolism")}
    items, where = [], []
    for v_i, (_, _, proto, ana) in enumerate(VARIANTS):
        discard = float(ana.get("discard", sim.DISCARD))
        window = float(ana.get("window", sim.WINDOW))
        n_here = min(n_model, len(subjects)) if ana.get("method") == "model" else len(subjects)
        runs = [("sample", i, s, 180.0, [seed, 11, i]) for i, s in enumerate(subjects[:n_here])]
        runs += [(g, 0, nominal[g], p, [seed, 12, j, k]) for j, g in enumerate(nominal)
                 for k, p in enumerate((60.0, 180.0))]
        for kind, i, s, period, item_seed in runs:
            a = dict(method="tidal", discard=discard, window=window)
            a.update({k: v for k, v in ana.items() if k not in ("discard", "window")})
            if a.get("vd") == "truth":
                a["vd"] = float(s["vd"])
            items.append(dict(subject=s, protocol=dict(proto, period=period,
                                                       duration=discard + window),
                              seed=item_seed, analyses=[a]))
            where.append((v_i, kind, i, period))
    # the model fits cost some 30 simulate-and-analyse runs each: spread them over the
    # chunks (instead of one chunk of them, computed last by one worker)
    order = spread_order([it["analyses"][0].get("method") == "model" for it in items])
    return [items[j] for j in order], [where[j] for j in order]


def _variant_values(subjects: list, got: list) -> dict:
    """The investigation's numbers of one variant from its runs ``(where, value)``."""
    samp = [(subjects[w[2]], v) for w, v in got if w[1] == "sample"]
    ok = [(s, v) for s, v in samp if not isinstance(v, Failure)]
    row = dict(n=len(samp), n_failed=len(samp) - len(ok))
    if len(ok) >= 3:
        truth = [sim.truth_of(s) for s, _ in ok]
        tv, ta, tq = (np.array([t[k] for t in truth]) for k in ("vd", "va", "qp"))
        rv, ra, rq = (np.array([v[k] for _, v in ok]) for k in ("vd", "elv", "qp"))
        row.update(vd_error_pct=float(np.mean(100 * (rv - tv) / tv)),
                   elv_error_pct=float(np.mean(100 * (ra - ta) / ta)),
                   qp_error_pct=float(np.mean(100 * (rq - tq) / tq)),
                   elv_bias_l=float(np.mean(ra - ta)), qp_bias_l_min=float(np.mean(rq - tq)),
                   va_slope=float(linregress(ta, ra).slope),
                   qp_slope=float(linregress(tq, rq).slope))
    else:
        row["note"] = f"only {len(ok)} successful runs: no regression"
    nom = {(w[1], w[3]): v for w, v in got if w[1] != "sample"}
    for key, group, q in (("emphysema_elv_ratio", "emphysema", "elv"),
                          ("embolism_qp_ratio", "embolism", "qp")):
        short, long_ = nom.get((group, 60.0)), nom.get((group, 180.0))
        if isinstance(short, dict) and isinstance(long_, dict):
            row[key] = short[q] / long_[q]
    return row


#: Columns of :func:`investigation_table`, in order.
COLUMNS = ("variant", "description", "available", "n", "n_failed", "vd_error_pct",
           "elv_error_pct", "qp_error_pct", "elv_bias_l", "qp_bias_l_min", "va_slope",
           "qp_slope", "emphysema_elv_ratio", "embolism_qp_ratio", "note")


def investigation_table(subjects: list, where: list, values: list) -> pd.DataFrame:
    """The investigation's table from its runs.

    Parameters
    ----------
    subjects : list of dict
        The sampled subjects of :func:`investigation_items`.
    where : list of tuple
        Its ``where``.
    values : list
        The runs' results, in the order of the items.

    Returns
    -------
    DataFrame
        Per variant: ``n``, ``n_failed``, mean errors [%] of ``vd``, ``elv``,
        ``qp``, ``elv_bias_l`` [L], ``qp_bias_l_min`` [L/min], ``va_slope``,
        ``qp_slope`` (linregress of recovered on input), ``emphysema_elv_ratio``
        and ``embolism_qp_ratio`` (nominal subjects, 60 s / 180 s),
        ``available`` and ``note`` (:data:`COLUMNS`).
    """
    rows = []
    for v_i, (name, desc, _, _) in enumerate(VARIANTS):
        got = [(w, v) for w, v in zip(where, values, strict=True) if w[0] == v_i]
        rows.append(dict(dict(variant=name, description=desc, available=True, note=""),
                         **_variant_values(subjects, got)))
    return pd.DataFrame(rows).reindex(columns=list(COLUMNS))
