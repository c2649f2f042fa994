"""Morris elementary-effects screening of the IST (paper Table 2; docs/studies.md, Morris).

The nine factors of docs/model.md §9 (:data:`FACTORS`) uniform on the Morris
ranges, one homogeneous compartment, the period a factor; SALib samples and
analyses (4 levels, the study seed for both). A trajectory with any failed run
is dropped as a whole before the analysis, which never sees a NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from istlung.analysis.sensitivity import CLASS_BOUNDS, morris_statistics
from istlung.errors import IstlungError
from istlung.plotting.studies import plot_mu_sigma
from istlung.studies import _common as cm
from istlung.studies.engine import RunOptions, Study, StudyResult, run_study

#: The Morris factors (docs/model.md §9), in the paper's Table 2 order.
FACTORS = ("vd", "va", "vt", "ti", "rr", "gamma", "shunt", "cardiac_output", "period")

#: Factor labels with units.
FACTOR_LABELS = {
    "vd": "Deadspace volume [L]", "va": "Alveolar volume [L]", "vt": "Tidal volume [L]",
    "ti": "Inhaled time [s]", "rr": "Respiratory rate [1/min]",
    "gamma": "Expiratory flow coefficient [1/s]", "shunt": "Shunt [L/min]",
    "cardiac_output": "Blood flow [L/min]", "period": "IST forcing period [s]",
}

#: Recovered outputs and their error outputs.
OUTPUTS = ("vd", "elv", "qp")
ERROR_OUTPUTS = tuple(f"{o}_error_pct" for o in OUTPUTS)
OUTPUT_LABELS = {"vd": "VD", "elv": "ELV", "qp": "Qp"}

NUM_LEVELS = 4


def problem_spec(ranges: dict | None = None) -> dict:
    """SALib problem dict over :data:`FACTORS` with the Morris ranges (or ``ranges``)."""
    from istlung.parameters import MORRIS_RANGES

    r = dict(MORRIS_RANGES)
    if ranges:
        unknown = sorted(set(ranges) - set(FACTORS))
        if unknown:
            raise IstlungError(f"ranges has unknown factor {unknown[0]!r}: factors are "
                               f"{', '.join(FACTORS)}")
        r.update(ranges)
    bounds = []
    for f in FACTORS:
        lo, hi = (float(v) for v in r[f])
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise IstlungError(f"range of {f} = [{lo:g}, {hi:g}] is invalid: need lo < hi")
        bounds.append([lo, hi])
    return {"num_vars": len(FACTORS), "names": list(FACTORS), "bounds": bounds}


@dataclass
class MorrisResult(StudyResult):
    """Results of :func:`morris_study`.

    Attributes
    ----------
    table : DataFrame
        Table 2 equivalent: per output (vd, elv, qp) and factor, ``mu``,
        ``mu_star``, ``sigma``, ``mu_star_conf``, ``sigma_over_mu_star``,
        ``rank``, ``relationship``, ``mean_error_pct``, ``error_mu_pct``.
    sensitivity : DataFrame
        Morris statistics for all six outputs (recovered and error %).
    runs : DataFrame
        One row per sampled point: trajectory, step, moved factor, factor
        values, truth, recovered values, errors, status and message.
    failures : DataFrame
        The failed runs (trajectory, step, status, message).
    """

    table: pd.DataFrame
    sensitivity: pd.DataFrame
    runs: pd.DataFrame
    failures: pd.DataFrame
    TABLES = {"table2": "table", "sensitivity": "sensitivity", "runs": "runs",
              "failures": "failures"}


def morris_study(trajectories: int = 1000, seed: int = 1, method: str = "tidal", out=None, *,
                 overwrite: bool = False, n_workers: int | None = None, progress: bool = True,
                 ranges: dict | None = None, discard: float = cm.DISCARD,
                 window: float = cm.WINDOW, protocol: dict | None = None,
                 chunk_size: int | None = None, scheduler: str | None = None,
                 resume: bool = False, executor=None) -> MorrisResult:
    """Morris sensitivity analysis of the simulate-and-analyse IST (paper Table 2).

    Parameters
    ----------
    trajectories : int
        Morris trajectories r (paper: 1000); ``r (k + 1) = 10 r`` runs.
    seed : int
        Seed of the SALib sampler and of the bootstrap confidence intervals.
    method : {"tidal", "sinusoid", "model"}
        Analysis method.
    out, overwrite, resume, n_workers, scheduler, chunk_size, progress, executor
        How the study runs (:class:`~istlung.studies.engine.RunOptions`); ``out``
        receives ``table2.csv/.parquet/.md``, ``sensitivity``, ``runs``,
        ``failures`` (CSV + Parquet), ``summary.json`` and ``morris_mu_sigma.png``.
    ranges : dict, optional
        Override factor ranges, ``{factor: (lo, hi)}`` in the units of
        :data:`FACTOR_LABELS`.
    discard, window : float, [s]
        Analysis window.
    protocol : dict, optional
        Extra :class:`~istlung.Protocol` fields (e.g. ``noise_f``,
        ``initial``); ``period`` and ``duration`` are set per run.

    Returns
    -------
    MorrisResult

    Raises
    ------
    IstlungError
        ``trajectories < 2``, an unknown method, bad run options, or fewer
        than 2 complete trajectories after failures.
    RunError
        The Dask cluster cannot be reached or was lost (stored chunks are kept).
    """
    from SALib.sample import morris as salib_sample

    trajectories = cm.check_count("trajectories", trajectories, 2)
    seed = cm.check_seed(seed)
    method, discard, window = cm.check_analysis(method, discard, window)
    opts = RunOptions(out, overwrite, resume, n_workers, scheduler, chunk_size, progress,
                      executor).checked()
    problem = problem_spec(ranges)
    protocol = dict(protocol or {})
    X = salib_sample.sample(problem, trajectories, num_levels=NUM_LEVELS, seed=seed)
    analyses = [dict(method=method, discard=discard, window=window)]  # shared: read only
    items = []
    for x in X:
        p = dict(zip(FACTORS, (float(v) for v in x), strict=True))
        proto = dict(protocol, period=p.pop("period"), duration=discard + window)
        items.append(dict(subject=dict(p, name="morris"), protocol=proto, seed=None,
                          analyses=analyses))
    settings = dict(trajectories=trajectories, factors=list(FACTORS), num_levels=NUM_LEVELS,
                    method=method, seed=seed, discard_s=discard, window_s=window,
                    ranges={f: list(b) for f, b in zip(FACTORS, problem["bounds"],
                                                        strict=True)},
                    protocol=protocol)
    study = Study("morris", seed, settings,
                  items, lambda results: _analyse(problem, X, results, settings),
                  lambda r: plot_mu_sigma(r.table, OUTPUTS, OUTPUT_LABELS, CLASS_BOUNDS),
                  "morris_mu_sigma.png",
                  f"Morris ({trajectories} trajectories, {method})", extra=_write_markdown)
    return run_study(study, opts)


def _write_markdown(result: MorrisResult, folder: Path) -> None:
    (folder / "table2.md").write_text(table2_markdown(result.table, result.summary),
                                      encoding="utf-8")


def _analyse(problem: dict, X: np.ndarray, results, settings: dict) -> MorrisResult:
    """The Morris analysis of the runs (everything after the runner)."""
    runs = _runs_table(X, results.values, len(FACTORS))
    complete = runs.groupby("trajectory")["status"].apply(lambda s: bool((s == "ok").all()))
    kept = complete.index[complete.to_numpy()].to_numpy()
    n_kept, trajectories = int(kept.size), settings["trajectories"]
    if n_kept < 2:
        raise IstlungError(
            f"only {n_kept} of {trajectories} Morris trajectories are complete "
            f"({results.n_failed} of {len(runs)} runs failed: "
            f"{'; '.join(results.failure_messages(3))}): the analysis needs at least 2")
    keep_rows = runs["trajectory"].isin(kept).to_numpy()
    outs = {o: runs.loc[keep_rows, o].to_numpy(float) for o in OUTPUTS + ERROR_OUTPUTS}
    sens = morris_statistics(problem, X[keep_rows], outs, seed=settings["seed"])
    table = _table2(sens, runs[keep_rows])
    failures = runs.loc[runs["status"] != "ok",
                        ["trajectory", "step", "moved", "status", "message"]]
    ok = runs[keep_rows]
    summary = dict(
        n_runs=len(runs), n_failed=results.n_failed,
        failures_by_kind=results.failure_counts(),
        trajectories_kept=n_kept, trajectories_dropped=trajectories - n_kept,
        drop_rule="a trajectory with any failed run is dropped as a whole",
        mean_error_pct={o: float(ok[f"{o}_error_pct"].mean()) for o in OUTPUTS},
        mean_abs_error_pct={o: float(ok[f"{o}_error_pct"].abs().mean()) for o in OUTPUTS},
        qp_bias_l_min=float((ok["qp"] - ok["truth_qp"]).mean()),
        elv_bias_l=float((ok["elv"] - ok["truth_va"]).mean()),
        vd_bias_l=float((ok["vd"] - ok["truth_vd"]).mean()))
    return MorrisResult(table=table, sensitivity=sens, runs=runs,
                        failures=failures.reset_index(drop=True), summary=summary)


def _runs_table(X: np.ndarray, values: list, k: int) -> pd.DataFrame:
    rows = []
    for i, (x, v) in enumerate(zip(X, values, strict=True)):
        traj, step = divmod(i, k + 1)
        p = dict(zip(FACTORS, (float(a) for a in x), strict=True))
        moved = ""
        if step > 0:
            d = np.flatnonzero(X[i] != X[i - 1])
            moved = FACTORS[int(d[0])] if d.size == 1 else ""
        truth = cm.truth_of(p)
        row = dict(trajectory=traj, step=step, moved=moved, **p,
                   truth_vd=truth["vd"], truth_va=truth["va"], truth_qp=truth["qp"])
        row.update(cm.result_columns(v, truth))
        rows.append(row)
    return pd.DataFrame(rows)


def _table2(sens: pd.DataFrame, ok_runs: pd.DataFrame) -> pd.DataFrame:
    t = sens[sens["output"].isin(OUTPUTS)].copy()
    err = sens[sens["output"].isin(ERROR_OUTPUTS)].set_index(["output", "factor"])["mu"]
    mean_err = []
    err_mu = []
    for o, f in zip(t["output"], t["factor"], strict=True):
        sel = ok_runs.loc[ok_runs["moved"] == f, f"{o}_error_pct"]
        mean_err.append(float(sel.mean()) if len(sel) else float("nan"))
        err_mu.append(float(err.loc[(f"{o}_error_pct", f)]))
    t["mean_error_pct"] = mean_err
    t["error_mu_pct"] = err_mu
    t.insert(2, "label", [FACTOR_LABELS[f] for f in t["factor"]])
    return t.reset_index(drop=True)


def table2_markdown(table: pd.DataFrame, summary: dict | None = None) -> str:
    """Markdown rendering of the Table 2 equivalent (wide summary, then the long table)."""
    lines = ["# Morris sensitivity analysis (Table 2 equivalent)", ""]
    if summary:
        lines += [f"Method `{summary['method']}`, {summary['trajectories']} trajectories "
                  f"({summary['trajectories_kept']} complete, "
                  f"{summary['trajectories_dropped']} dropped), {summary['n_runs']} runs, "
                  f"{summary['n_failed']} failed, seed {summary['seed']}.", ""]
    head = "| Factor |" + "".join(f" {OUTPUT_LABELS[o]} rank | {OUTPUT_LABELS[o]} class | "
                                  f"{OUTPUT_LABELS[o]} mean error (%) |" for o in OUTPUTS)
    lines += [head, "|---|" + "---:|---|---:|" * len(OUTPUTS)]
    by = table.set_index(["output", "factor"])
    for f in FACTORS:
        cells = [FACTOR_LABELS[f]]
        for o in OUTPUTS:
            r = by.loc[(o, f)]
            cells += [str(int(r["rank"])), str(r["relationship"]), f"{r['mean_error_pct']:+.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "L: linear (sigma/mu* < 0.1), M: monotonic (< 0.5), AM: almost monotonic "
              "(< 1), NM: non-monotonic.", "", "## All statistics", "",
              "| output | factor | mu | mu* | sigma | mu* conf | sigma/mu* | rank | class | "
              "mean error (%) | mu of error (%) |",
              "|---|---|---:|---:|---:|---:|---:|---:|---|---:|---:|"]
    for r in table.itertuples():
        lines.append(f"| {OUTPUT_LABELS[r.output]} | {r.factor} | {r.mu:.4g} | {r.mu_star:.4g} "
                     f"| {r.sigma:.4g} | {r.mu_star_conf:.3g} | {r.sigma_over_mu_star:.3g} | "
                     f"{r.rank} | {r.relationship} | {r.mean_error_pct:+.2f} | "
                     f"{r.error_mu_pct:+.3g} |")
    return "\n".join(lines) + "\n"
