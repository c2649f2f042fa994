"""Morris elementary-effects screening of the IST (paper Table 2; docs/studies.md, Morris).

The nine factors of docs/model.md §9 (:data:`FACTORS`) uniform on the Morris
ranges, one homogeneous compartment, the period a factor; SALib samples and
analyses (4 levels, the study seed for both). A trajectory with any failed run
is dropped as a whole before the analysis, which never sees a NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from SALib.sample import morris as salib_sample

from istlung.analysis import simulated as sim
from istlung.analysis.sensitivity import CLASS_BOUNDS, morris_statistics
from istlung.errors import IstlungError
from istlung.parameters import _checks as ck
from istlung.parameters.morris import FACTOR_LABELS, FACTORS, problem_spec
from istlung.plotting.studies import plot_mu_sigma, table2_markdown
from istlung.studies.engine import RunOptions, Study, StudyResult, run_study

#: Recovered outputs and their error outputs.
OUTPUTS = ("vd", "elv", "qp")
ERROR_OUTPUTS = tuple(f"{o}_error_pct" for o in OUTPUTS)
OUTPUT_LABELS = {"vd": "VD", "elv": "ELV", "qp": "Qp"}

NUM_LEVELS = 4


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
    FILE_NAMES = {"table": "table2"}


def morris_study(trajectories: int = 1000, seed: int = 1, method: str = "tidal", out=None, *,
                 overwrite: bool = False, n_workers: int | None = None, progress: bool = True,
                 ranges: dict | None = None, discard: float = sim.DISCARD,
                 window: float = sim.WINDOW, protocol: dict | None = None,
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
    trajectories = ck.count("trajectories", trajectories, 2)
    seed = ck.count("seed", seed, 0)
    method, discard, window = sim.check_analysis(method, discard, window)
    opts = RunOptions(out, overwrite, resume, n_workers, scheduler, chunk_size, progress, executor)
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
                    ranges={f: list(b) for f, b in zip(FACTORS, problem["bounds"], strict=True)},
                    protocol=protocol)
    study = Study("morris", seed, settings,
                  items, lambda results: _analyse(problem, X, results, settings),
                  {"morris_mu_sigma.png": lambda r: plot_mu_sigma(r.table, OUTPUTS, OUTPUT_LABELS,
                                                                  CLASS_BOUNDS)},
                  f"Morris ({trajectories} trajectories, {method})", extra=_write_markdown)
    return run_study(study, opts)


def _write_markdown(result: MorrisResult, folder: Path) -> None:
    (folder / "table2.md").write_text(table2_markdown(result.table, OUTPUT_LABELS, result.summary),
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
        truth = sim.truth_of(p)
        row = dict(trajectory=traj, step=step, moved=moved, **p, **sim.truth_columns(truth))
        row.update(sim.result_columns(v, truth))
        rows.append(row)
    return pd.DataFrame(rows)


def _table2(sens: pd.DataFrame, ok_runs: pd.DataFrame) -> pd.DataFrame:
    t = sens[sens["output"].isin(OUTPUTS)].copy()
    err = sens[sens["output"].isin(ERROR_OUTPUTS)].set_index(["output", "factor"])["mu"]
    pairs = list(zip(t["output"], t["factor"], strict=True))
    moved = [ok_runs.loc[ok_runs["moved"] == f, f"{o}_error_pct"] for o, f in pairs]
    t["mean_error_pct"] = [float(sel.mean()) if len(sel) else float("nan") for sel in moved]
    t["error_mu_pct"] = [float(err.loc[(f"{o}_error_pct", f)]) for o, f in pairs]
    t.insert(2, "label", [FACTOR_LABELS[f] for f in t["factor"]])
    return t.reset_index(drop=True)
