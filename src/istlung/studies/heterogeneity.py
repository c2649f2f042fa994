"""Heterogeneity indices of virtual populations (paper Fig. 3a-b; docs/model.md §10.9).

Populations around the built-in subjects (:data:`GROUPS`, drawn by
:func:`~istlung.parameters.populations.draw_population`), each subject simulated at
T_f = 60 s and 180 s and analysed; ``elv_ratio = ELV60/ELV180``, ``qp_ratio = Qp60/Qp180``
(none for a subject with a failed analysis); one-way ANOVA and Tukey's HSD per ratio. With
``fit_compartments = N`` the two recordings are also fitted by :func:`istlung.fit_lung`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from istlung.analysis import simulated as sim
from istlung.analysis.compartments import check_compartments, fit_table, simulate_fit
from istlung.analysis.groups import HETEROGENEITY_RATIOS, group_statistics
from istlung.errors import IstlungError
from istlung.parameters import _checks as ck
from istlung.parameters import populations as pop
from istlung.plotting.lung_fits import plot_lung_fits
from istlung.plotting.studies import plot_heterogeneity
from istlung.runner import Failure
from istlung.studies._common import simulate_analyse
from istlung.studies.engine import RunOptions, Study, StudyResult, run_study

#: The populations, centred on the built-in subjects of Table 1.
GROUPS = ("normal", "emphysema", "embolism")

#: The two forcing periods [s]: ratios are short / long.
PERIODS = (60.0, 180.0)


@dataclass
class HeterogeneityResult(StudyResult):
    """Results of :func:`heterogeneity_study`.

    Attributes
    ----------
    subjects : DataFrame
        One row per subject: group, index, redraws, parameters, truth, ``vd``,
        ``elv`` [L] and ``qp`` [L/min] at 60 and 180 s (``elv_60``, ...),
        ``elv_ratio``, ``qp_ratio``, status, message.
    anova, tukey, groups : DataFrame
        Per ratio (:func:`~istlung.analysis.groups.group_statistics`): ANOVA, Tukey's HSD, groups.
    lung_fits : DataFrame or None
        With ``fit_compartments``: one row per subject
        (:func:`~istlung.analysis.compartments.fit_table`), else None.
    """

    subjects: pd.DataFrame
    anova: pd.DataFrame
    tukey: pd.DataFrame
    groups: pd.DataFrame
    lung_fits: pd.DataFrame | None = None


def heterogeneity_study(per_group: int = 100, jitter: float = 0.1, seed: int = 1,
                        method: str = "tidal", out=None, *, overwrite: bool = False,
                        n_workers: int | None = None, progress: bool = True,
                        noise: float = 0.0, discard: float = sim.DISCARD,
                        window: float = sim.WINDOW, groups=GROUPS,
                        chunk_size: int | None = None, scheduler: str | None = None,
                        resume: bool = False, executor=None,
                        fit_compartments: int = 0) -> HeterogeneityResult:
    """ELV60/ELV180 and Qp60/Qp180 of populations around normal, emphysema, embolism.

    Parameters
    ----------
    per_group : int
        Subjects per population (paper: 100); at least 2.
    jitter : float, [-]
        Relative SD of the parameter jitter, in [0, 0.45].
    seed : int
        Seed of the populations (and of the noise, if any).
    method : {"tidal", "sinusoid", "model"}
        Analysis method.
    out, overwrite, resume, n_workers, scheduler, chunk_size, progress, executor
        How the study runs (:class:`~istlung.studies.engine.RunOptions`); ``out``
        receives ``subjects``, ``anova``, ``tukey``, ``groups`` (CSV + Parquet),
        ``summary.json``, ``heterogeneity.png`` (and ``lung_fits``, ``lung_fits.png``).
    noise : float, [fraction]
        SD of noise on the recorded N2O (default none).
    discard, window : float, [s]
        Analysis window.
    groups : sequence of str
        Built-in subjects to centre populations on (default all three).
    fit_compartments : int
        0 (default): no lung fit; 1-3: also fit every subject's two recordings
        with that many compartments (docs/studies.md).

    Returns
    -------
    HeterogeneityResult

    Raises
    ------
    IstlungError
        ``per_group < 2``, a bad jitter, group or method, bad run options, or
        fewer than 2 subjects with ratios in a group.
    RunError
        The Dask cluster cannot be reached or was lost (stored chunks are kept).
    """
    per_group = ck.count("per_group", per_group, 2)
    jitter, seed = ck.bounded("jitter", jitter, 0.0, 0.45), ck.count("seed", seed, 0)
    method, discard, window = sim.check_analysis(method, discard, window)
    noise, groups = ck.bounded("noise", noise, 0.0, 0.5), pop.check_groups(groups)
    fit_compartments = check_compartments(fit_compartments)
    opts = RunOptions(out, overwrite, resume, n_workers, scheduler, chunk_size, progress, executor)
    members = [dict(group=g, index=i, **d) for g in groups
               for i, d in enumerate(pop.draw_population(g, per_group, jitter, seed))]
    analysis = [dict(method=method, discard=discard, window=window)]
    protocols = [dict(period=p, duration=discard + window, noise_f=noise) for p in PERIODS]
    items, where = [], []
    for m_i, m in enumerate(members):
        seeds = [[seed, 7, m_i, k] for k in range(len(PERIODS))]
        for k, protocol in enumerate(protocols if m["params"] is not None else ()):
            items.append(dict(subject=m["params"], protocol=protocol, seed=seeds[k],
                              analyses=analysis))
            where.append((m_i, k))
        if fit_compartments and m["params"] is not None:
            items.append(dict(subject=m["params"], compartments=fit_compartments,
                              protocols=protocols, seeds=seeds, discard=discard, window=window))
            where.append((m_i, "fit"))
    settings = dict(per_group=per_group, jitter=jitter, truncation_sd=pop.TRUNCATION,
                    max_redraws=pop.MAX_REDRAWS, groups=list(groups), periods_s=list(PERIODS),
                    method=method, seed=seed, noise_f=noise, discard_s=discard,
                    window_s=window, **({"fit_compartments": fit_compartments}
                                        if fit_compartments else {}))

    def tabulate(results) -> HeterogeneityResult:
        per = dict(zip(where, results.values, strict=True))
        subjects = _subject_table(members, per)
        anova, tukey, gstats = group_statistics(subjects, groups)
        n_ok = int((subjects["status"] == "ok").sum())
        summary = dict(
            n_subjects=len(subjects), n_subjects_ok=n_ok, n_subjects_failed=len(subjects) - n_ok,
            redraws_total=int(subjects["redraws"].sum()),
            redraws_by_group={g: int(subjects.loc[subjects["group"] == g, "redraws"].sum())
                              for g in groups},
            n_runs=len(items), n_failed_runs=results.n_failed, rule=pop.RULE)
        fits = fit_table(members, [per.get((m_i, "fit")) for m_i in range(len(members))],
                         fit_compartments) if fit_compartments else None
        if fits is not None:
            summary["n_lung_fits_ok"] = int((fits["status"] == "ok").sum())
        return HeterogeneityResult(subjects=subjects, anova=anova, tukey=tukey, groups=gstats,
                                   summary=summary, lung_fits=fits)

    figures = {"heterogeneity.png": lambda r: plot_heterogeneity(
                   r.subjects, r.anova, groups, HETEROGENEITY_RATIOS),
               "lung_fits.png": lambda r: None if r.lung_fits is None else plot_lung_fits(
                   r.lung_fits, fit_compartments, list(groups))}
    study = Study("heterogeneity", seed, settings, items, tabulate, figures,
                  f"Heterogeneity ({len(members)} subjects x 2, {method})", task=run_item)
    return run_study(study, opts)


def run_item(item: dict):
    """The study's task: a lung fit for a fit item, else simulate and analyse."""
    if "compartments" not in item:
        return simulate_analyse(item)
    try:
        return simulate_fit(item)
    except IstlungError as exc:
        return Failure("lung fit failed: " + " ".join(str(exc).split()), "analysis")


def _subject_table(members: list, per: dict) -> pd.DataFrame:
    """One row per subject: parameters, truth, the values at each period and the ratios."""
    rows = []
    short, long_ = (f"{p:g}" for p in PERIODS)
    for m_i, m in enumerate(members):
        p = m["params"] or {}
        truth = sim.truth_of(p) if p else dict(vd=np.nan, va=np.nan, qp=np.nan)
        row = dict(group=m["group"], index=m["index"], subject=f"{m['group']}{m['index']}",
                   redraws=m["redraws"], **{k: p.get(k, np.nan) for k in pop.SCALARS},
                   **{k: " ".join(f"{v:.6g}" for v in p[k]) if p else "" for k in pop.FRACTIONS},
                   **sim.truth_columns(truth))
        status, messages = ("ok", []) if p else ("invalid", [m["message"]])
        for k, period in enumerate(PERIODS):
            v, tag = per.get((m_i, k)), f"{period:g}"
            if isinstance(v, Failure):
                status = v.kind if status == "ok" else status
                messages.append(f"{tag} s: {v.message}")
            for q in ("vd", "elv", "qp"):
                row[f"{q}_{tag}"] = v[q] if isinstance(v, dict) else np.nan
        if status == "ok":
            row["elv_ratio"] = row[f"elv_{short}"] / row[f"elv_{long_}"]
            row["qp_ratio"] = row[f"qp_{short}"] / row[f"qp_{long_}"]
            if not (np.isfinite(row["elv_ratio"]) and np.isfinite(row["qp_ratio"])):
                status, messages = "analysis", messages + ["non-finite ratio"]
        if status != "ok":
            row["elv_ratio"] = row["qp_ratio"] = np.nan
        rows.append(dict(row, status=status, message="; ".join(messages)))
    return pd.DataFrame(rows)
