"""Heterogeneity indices of virtual populations (paper Fig. 3a-b; docs/model.md §10.9).

Populations around the built-in subjects (:data:`GROUPS`;
:func:`~istlung.parameters.populations.draw_population`), each subject
simulated at T_f = 60 s and 180 s and analysed; ``elv_ratio = ELV60/ELV180``,
``qp_ratio = Qp60/Qp180`` (none for a subject with a failed analysis); one-way
ANOVA and Tukey's HSD per ratio. With ``fit_compartments = N`` the same two
recordings of every subject are also fitted by :func:`istlung.fit_lung`
(``lung_fits`` table; docs/studies.md, Heterogeneity).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from istlung.analysis.compartments import FIT_FRACTIONS, simulate_fit, true_compartments
from istlung.errors import IstlungError
from istlung.parameters.populations import (
    FRACTIONS,
    MAX_REDRAWS,
    SCALARS,
    TRUNCATION,
    draw_population,
)
from istlung.plotting.studies import plot_heterogeneity
from istlung.runner import Failure
from istlung.studies import _common as cm
from istlung.studies.engine import RunOptions, Study, StudyResult, run_study

#: The populations, centred on the built-in subjects of Table 1.
GROUPS = ("normal", "emphysema", "embolism")

#: The two forcing periods [s]: ratios are short / long.
PERIODS = (60.0, 180.0)

RATIOS = (("elv_ratio", "ELV60/ELV180"), ("qp_ratio", "Qp60/Qp180"))


@dataclass
class HeterogeneityResult(StudyResult):
    """Results of :func:`heterogeneity_study`.

    Attributes
    ----------
    subjects : DataFrame
        One row per subject: group, index, redraws, parameters, truth,
        ``elv_60``, ``elv_180``, ``qp_60``, ``qp_180``, ``vd_60``,
        ``vd_180``, ``elv_ratio``, ``qp_ratio``, status, message.
    anova : DataFrame
        Per ratio: ``F``, ``p_value``, ``df_between``, ``df_within``, ``n``
        and the group means.
    tukey : DataFrame
        Per ratio and pair of groups: mean difference, ``p_value``, 95 %
        confidence interval.
    groups : DataFrame
        Per ratio and group: n, mean, SD, median.
    lung_fits : DataFrame or None
        With ``fit_compartments``: one row per subject (docs/studies.md, Heterogeneity), else None.
    """

    subjects: pd.DataFrame
    anova: pd.DataFrame
    tukey: pd.DataFrame
    groups: pd.DataFrame
    lung_fits: pd.DataFrame | None = None
    TABLES = {"subjects": "subjects", "anova": "anova", "tukey": "tukey", "groups": "groups"}


def heterogeneity_study(per_group: int = 100, jitter: float = 0.1, seed: int = 1,
                        method: str = "tidal", out=None, *, overwrite: bool = False,
                        n_workers: int | None = None, progress: bool = True,
                        noise: float = 0.0, discard: float = cm.DISCARD,
                        window: float = cm.WINDOW, groups=GROUPS,
                        chunk_size: int | None = None, scheduler: str | None = None,
                        resume: bool = False, executor=None,
                        fit_compartments: int = 0) -> HeterogeneityResult:
    """ELV60/ELV180 and Qp60/Qp180 of populations around normal, emphysema, embolism.

    Parameters
    ----------
    per_group : int
        Subjects per population (paper: 100); at least 2.
    jitter : float, [-]
        Relative SD of the parameter jitter, in [0, 0.45]
        (:func:`~istlung.parameters.populations.draw_population`).
    seed : int
        Seed of the populations (and of the noise, if any).
    method : {"tidal", "sinusoid", "model"}
        Analysis method.
    out, overwrite, resume, n_workers, scheduler, chunk_size, progress, executor
        How the study runs (:class:`~istlung.studies.engine.RunOptions`); ``out``
        receives ``subjects``, ``anova``, ``tukey``, ``groups`` (CSV + Parquet),
        ``summary.json`` and ``heterogeneity.png``.
    noise : float, [fraction]
        SD of noise on the recorded N2O (default none).
    discard, window : float, [s]
        Analysis window.
    groups : sequence of str
        Built-in subjects to centre populations on (default all three).
    fit_compartments : int
        0 (default): no lung fit; 1-3: also fit every subject's two recordings
        with that many compartments (docs/studies.md; ``lung_fits`` table and
        figure).

    Returns
    -------
    HeterogeneityResult

    Raises
    ------
    IstlungError
        ``per_group < 2``, a bad jitter, an unknown group or method, bad run
        options, or fewer than 2 subjects with ratios in a group.
    RunError
        The Dask cluster cannot be reached or was lost (stored chunks are kept).
    """
    from istlung.parameters import SUBJECTS

    per_group = cm.check_count("per_group", per_group, 2)
    jitter, seed = cm.check_fraction("jitter", jitter, 0.0, 0.45), cm.check_seed(seed)
    method, discard, window = cm.check_analysis(method, discard, window)
    noise, groups = cm.check_fraction("noise", noise, 0.0, 0.5), tuple(groups)
    if fit_compartments not in (0, 1, 2, 3):
        raise IstlungError(f"fit_compartments = {fit_compartments!r} is invalid: allowed are "
                           "0 (no lung fit), 1, 2 and 3")
    unknown = [g for g in groups if g not in SUBJECTS]
    if unknown:
        raise IstlungError(f"group {unknown[0]!r} is not a built-in subject: allowed are "
                           f"{', '.join(SUBJECTS)}")
    if len(groups) < 2:
        raise IstlungError("heterogeneity_study needs at least 2 groups")
    opts = RunOptions(out, overwrite, resume, n_workers, scheduler, chunk_size, progress,
                      executor).checked()
    members = [dict(group=g, index=i, **d) for g in groups
               for i, d in enumerate(draw_population(g, per_group, jitter, seed))]
    analysis = [dict(method=method, discard=discard, window=window)]
    items, where = [], []
    for m_i, m in enumerate(members):
        for k, period in enumerate(PERIODS if m["params"] is not None else ()):
            items.append(dict(subject=m["params"],
                              protocol=dict(period=period, duration=discard + window,
                                            noise_f=noise),
                              seed=[seed, 7, m_i, k], analyses=analysis))
            where.append((m_i, k))
        if fit_compartments and m["params"] is not None:
            items.append(dict(subject=m["params"], compartments=fit_compartments,
                              protocols=[dict(period=p, duration=discard + window,
                                              noise_f=noise) for p in PERIODS],
                              seeds=[[seed, 7, m_i, k] for k in range(len(PERIODS))],
                              discard=discard, window=window))
            where.append((m_i, "fit"))
    settings = dict(per_group=per_group, jitter=jitter, truncation_sd=TRUNCATION,
                    max_redraws=MAX_REDRAWS, groups=list(groups), periods_s=list(PERIODS),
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
            n_runs=len(items), n_failed_runs=results.n_failed,
            failures_by_kind=results.failure_counts(),
            rule="x * (1 + jitter * e), e ~ N(0,1) truncated at +/-2; fractions jittered the "
                 "same way and renormalised; invalid draws redrawn (at most "
                 f"{MAX_REDRAWS} times per subject)")
        fits = (_fit_table(members, per, fit_compartments) if fit_compartments else None)
        if fits is not None:
            summary["n_lung_fits_ok"] = int((fits["status"] == "ok").sum())
        return HeterogeneityResult(subjects=subjects, anova=anova, tukey=tukey, groups=gstats,
                                   summary=summary, lung_fits=fits)

    study = Study("heterogeneity", seed, settings, items, tabulate,
                  lambda r: plot_heterogeneity(r.subjects, r.anova, groups, RATIOS),
                  "heterogeneity.png", f"Heterogeneity ({len(members)} subjects x 2, {method})",
                  task=run_item, extra=_write_lung_fits)
    return run_study(study, opts)


# ------------------------------------------------------------------------------ lung fits

def run_item(item: dict):
    """The study's task: a lung fit for a fit item, else simulate and analyse."""
    if "compartments" not in item:
        return cm.simulate_analyse(item)
    try:
        return simulate_fit(item)
    except IstlungError as exc:
        return Failure("lung fit failed: " + " ".join(str(exc).split()), "analysis")


def _fit_table(members: list, per: dict, n: int) -> pd.DataFrame:
    """One row per subject: the fitted lung beside the true one."""
    rows = []
    for m_i, m in enumerate(members):
        p = m["params"]
        row = dict(group=m["group"], index=m["index"], subject=f"{m['group']}{m['index']}")
        v = per.get((m_i, "fit"))
        true = true_compartments(p) if p else None
        row.update(true_compartments=true["n"] if true else 0,
                   true_sd_log_sv=true["sd_log_sv"] if true else np.nan,
                   true_sd_log_vq=true["sd_log_vq"] if true else np.nan)
        for j in range(n):
            for name, _ in FIT_FRACTIONS:
                same = true is not None and true["n"] == n
                row[f"true_{name}_{j + 1}"] = float(true[name][j]) if same else np.nan
        if isinstance(v, dict):
            row.update({f"fit_{k}" if not k.endswith("_identifiable") else k: x
                        for k, x in v.items()}, status="ok", message="")
        else:
            row.update(status=v.kind if isinstance(v, Failure) else "invalid",
                       message=v.message if isinstance(v, Failure) else m.get("message", ""))
        rows.append(row)
    return pd.DataFrame(rows)


def _write_lung_fits(result: HeterogeneityResult, folder) -> None:
    """The ``lung_fits`` table and its figure, when the study fitted lungs."""
    from istlung.studies.engine import write_table

    if result.lung_fits is None:
        return
    from istlung.plotting.lung_fits import plot_lung_fits

    write_table(result.lung_fits, folder, "lung_fits")
    plot_lung_fits(result.lung_fits, int(result.summary["fit_compartments"]),
                   result.summary["groups"]).savefig(folder / "lung_fits.png", format="png",
                                                     dpi=110)


def _subject_table(members: list, per: dict) -> pd.DataFrame:
    """One row per subject: parameters, truth, the values at each period and the ratios."""
    rows = []
    short, long_ = (f"{p:g}" for p in PERIODS)
    for m_i, m in enumerate(members):
        p = m["params"] or {}
        truth = cm.truth_of(p) if p else dict(vd=np.nan, va=np.nan, qp=np.nan)
        row = dict(group=m["group"], index=m["index"], subject=f"{m['group']}{m['index']}",
                   redraws=m["redraws"], **{k: p.get(k, np.nan) for k in SCALARS},
                   **{k: " ".join(f"{v:.6g}" for v in p[k]) if p else "" for k in FRACTIONS},
                   truth_vd=truth["vd"], truth_va=truth["va"], truth_qp=truth["qp"])
        status, messages = ("ok", []) if p else ("invalid", [m["message"]])
        for k, period in enumerate(PERIODS):
            v = per.get((m_i, k))
            tag = f"{period:g}"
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


def group_statistics(table: pd.DataFrame, groups, *, group_col: str = "group",
                     ratios=RATIOS) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """One-way ANOVA, Tukey HSD and group summaries of the ratios.

    Parameters
    ----------
    table : DataFrame
        Per-subject table with ``group_col``, ``status`` and the ratio columns.
    groups : sequence of str
        Groups in order.
    group_col : str
        Column holding the group label.
    ratios : sequence of (column, label)
        Ratio columns to test.

    Returns
    -------
    anova, tukey, groups : DataFrame

    Raises
    ------
    IstlungError
        A group with fewer than 2 subjects with finite ratios.
    """
    from scipy.stats import f_oneway, tukey_hsd

    ok = table[table["status"] == "ok"]
    a_rows, t_rows, g_rows = [], [], []
    for col, label in ratios:
        samples = []
        for g in groups:
            x = ok.loc[ok[group_col] == g, col].to_numpy(float)
            if not np.all(np.isfinite(x)):
                raise IstlungError(f"non-finite {label} in group {g!r}")
            if x.size < 2:
                raise IstlungError(f"group {g!r} has {x.size} subject(s) with {label}: the "
                                   "ANOVA needs at least 2 per group")
            samples.append(x)
            g_rows.append(dict(ratio=col, label=label, group=g, n=int(x.size),
                               mean=float(x.mean()), sd=float(x.std(ddof=1)),
                               median=float(np.median(x)), min=float(x.min()),
                               max=float(x.max())))
        res = f_oneway(*samples)
        n = sum(s.size for s in samples)
        a_rows.append(dict(ratio=col, label=label, F=float(res.statistic),
                           p_value=float(res.pvalue), df_between=len(samples) - 1,
                           df_within=n - len(samples), n=n,
                           **{f"mean_{g}": float(s.mean())
                              for g, s in zip(groups, samples, strict=True)}))
        hsd = tukey_hsd(*samples)
        ci = hsd.confidence_interval(0.95)
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                t_rows.append(dict(ratio=col, label=label, group_a=groups[i],
                                   group_b=groups[j],
                                   mean_difference=float(hsd.statistic[i, j]),
                                   p_value=float(hsd.pvalue[i, j]),
                                   ci_low=float(ci.low[i, j]), ci_high=float(ci.high[i, j])))
    return pd.DataFrame(a_rows), pd.DataFrame(t_rows), pd.DataFrame(g_rows)
