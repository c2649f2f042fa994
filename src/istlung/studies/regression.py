"""Recovered against input: linear regression with and without noise (paper Fig. 2).

Design
------
* ``samples`` subjects are drawn uniformly (independently per factor, with
  ``numpy.random.default_rng(seed)``) from the Morris ranges of docs/model.md
  §9 for the eight subject factors; the lung is one homogeneous
  compartment. The forcing period is fixed at **180 s** (:data:`PERIOD`), the
  paper's standard IST period, because the period is a test setting and not
  a property of the subject.
* Each subject is simulated twice from the same clean model output: without
  artefacts, and with Gaussian white noise of SD ``noise`` (fraction) on the
  recorded N2O (``Protocol(noise_f=noise)``, seed ``[seed, i]`` for subject i),
  and each recording is analysed with ``method`` over the default window.
* For VD (against ``vd``), VA (ELV against ``va``) and Qp (against
  ``cardiac_output - shunt``) and each noise condition:
  ``scipy.stats.linregress(input, recovered)`` gives slope, intercept, R²,
  and the bias (mean recovered - input) and mean error %. Failed runs are
  counted and left out of that condition's regression only; a condition
  with fewer than 3 successful runs is an error (no NaN reaches linregress).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from istlung.errors import IstlungError
from istlung.studies import _common as cm

#: Forcing period of the regression study [s].
PERIOD = 180.0

#: Subject factors sampled (the Morris factors without the period).
SUBJECT_FACTORS = ("vd", "va", "vt", "ti", "rr", "gamma", "shunt", "cardiac_output")

#: Quantities regressed: (name, recovered column, truth column, unit).
TARGETS = (("VD", "vd", "truth_vd", "L"), ("VA", "elv", "truth_va", "L"),
           ("Qp", "qp", "truth_qp", "L/min"))

#: Default noise SD on the recorded N2O fraction (0.2 % N2O, 1/15 of the 3 % sine amplitude).
DEFAULT_NOISE = 0.002


@dataclass
class RegressionResult:
    """Results of :func:`regression_study`.

    Attributes
    ----------
    fits : DataFrame
        One row per (quantity, condition): ``n``, ``slope``, ``intercept``
        [unit], ``r2``, ``p_value``, ``stderr``, ``bias`` [unit],
        ``mean_error_pct``.
    runs : DataFrame
        One row per (subject, condition): inputs, truth, recovered, errors,
        status, message.
    summary : dict
        Counts, parameters, seed, provenance, elapsed time [s].
    out : Path or None
        Output folder, if written.
    """

    fits: pd.DataFrame
    runs: pd.DataFrame
    summary: dict
    out: Path | None = None
    tables: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.tables = {"fits": self.fits, "runs": self.runs}


def sample_subjects(samples: int, seed: int, ranges: dict | None = None) -> list[dict]:
    """Draw subject parameters uniformly from the Morris ranges (seeded).

    Parameters
    ----------
    samples : int
        Number of subjects.
    seed : int
        Seed of ``numpy.random.default_rng``.
    ranges : dict, optional
        Override ranges ``{factor: (lo, hi)}``.

    Returns
    -------
    list of dict
        Subject keyword arguments (one-compartment lung).
    """
    from istlung.parameters import MORRIS_RANGES

    r = dict(MORRIS_RANGES)
    r.update(ranges or {})
    rng = np.random.default_rng([int(seed), 2])
    draws = {f: rng.uniform(*r[f], size=samples) for f in SUBJECT_FACTORS}
    return [{f: float(draws[f][i]) for f in SUBJECT_FACTORS} | {"name": f"sample{i}"}
            for i in range(samples)]


def regression_study(samples: int = 1000, noise: float = DEFAULT_NOISE, seed: int = 1,
                     method: str = "tidal", out=None, *, overwrite: bool = False,
                     n_workers: int | None = None, progress: bool = True,
                     discard: float = cm.DISCARD, window: float = cm.WINDOW,
                     protocol: dict | None = None, chunk_size: int | None = None,
                     scheduler: str | None = None, resume: bool = False,
                     executor=None) -> RegressionResult:
    """Linear regression of recovered against input VD, VA and Qp (paper Fig. 2).

    Parameters
    ----------
    samples : int
        Number of sampled subjects (paper: 1000); at least 3.
    noise : float, [fraction]
        SD of the Gaussian noise on the recorded N2O in the noisy condition.
    seed : int
        Seed of the subject draw and of the noise.
    method : {"tidal", "sinusoid", "model"}
        Analysis method.
    out : path-like, optional
        Folder for ``fits`` and ``runs`` (CSV + Parquet), ``summary.json`` and
        ``regression.png``, written atomically.
    overwrite : bool
        Replace an existing ``out``.
    n_workers : int, optional
        Worker processes (default: all cores).
    progress : bool
        Show a progress bar.
    discard, window : float, [s]
        Analysis window.
    protocol : dict, optional
        Extra :class:`~istlung.Protocol` fields for both conditions.
    chunk_size : int, optional
        Runs per chunk (worker task and stored file; does not change the results).
    scheduler : str, optional
        Dask scheduler ``tcp://HOST:PORT`` (default: the local process pool).
    resume : bool
        Continue the study stored in an existing ``out``.
    executor : WorkerPool or concurrent.futures.Executor, optional
        Where the runs go instead of a process pool started for this study
        (e.g. the warm :class:`~istlung.runner.WorkerPool` that
        :func:`~istlung.studies.reproduce.reproduce` shares between its
        stages); see :func:`~istlung.runner.run_tasks`. Not with ``n_workers``
        or ``scheduler``.

    Returns
    -------
    RegressionResult

    Raises
    ------
    IstlungError
        ``samples < 3``, a negative noise, an unknown method, an existing
        ``out`` (without ``overwrite`` / ``resume``), a folder of another study
        to resume, or fewer than 3 successful runs in a condition.
    RunError
        The Dask cluster cannot be reached or was lost (stored chunks are kept).
    """
    from istlung.runner import LazyItems, run_tasks

    samples = cm.check_count("samples", samples, 3)
    noise = cm.check_fraction("noise", noise, 0.0, 0.5)
    seed = cm.check_seed(seed)
    method = cm.check_method(method)
    discard = cm.check_fraction("discard", discard, 0.0)
    window = cm.check_fraction("window", window, 1e-9)
    cm.check_output(out, overwrite, resume)
    scheduler = cm.check_scheduler(scheduler)
    fp = cm.fingerprint("regression", seed, samples=samples, noise_f=noise, method=method,
                        discard=discard, window=window, period=PERIOD,
                        protocol=dict(protocol or {}))
    t0 = time.perf_counter()
    subjects = sample_subjects(samples, seed)
    conditions = (("no noise", 0.0), (f"noise SD {noise:g}", noise))
    base = dict(protocol or {}, period=PERIOD, duration=discard + window)
    analysis = [dict(method=method, discard=discard, window=window)]

    def make(j: int) -> dict:  # run j: condition j // samples, subject j % samples
        c, i = divmod(j, samples)
        return dict(subject=subjects[i], protocol=dict(base, noise_f=conditions[c][1]),
                    seed=[seed, i], analyses=analysis)

    items = LazyItems(len(conditions) * samples, make)
    with cm.study_output(out, overwrite=overwrite, resume=resume, fingerprint=fp) as folder, \
            cm.study_workers(executor, n_workers, scheduler) as workers:
        results = run_tasks(cm.simulate_analyse, items, **workers,
                            progress=progress, chunk_size=chunk_size, scheduler=scheduler,
                            description=f"Regression ({samples} subjects x 2, {method})",
                            **(folder.run_options() if folder else {}))
        result = _finish(results, subjects, conditions, samples, noise, method, seed, discard,
                         window, protocol, t0)
        if folder is not None:
            write_outputs(result, folder.final)
    if out is not None:
        result.out = Path(out)
    return result


def _finish(results, subjects, conditions, samples, noise, method, seed, discard, window,
            protocol, t0) -> RegressionResult:
    """Tables and fits of the runs (everything after the runner)."""
    rows = cm.Rows()
    for c, (label, sd) in enumerate(conditions):
        for i, s in enumerate(subjects):
            v = results.values[c * samples + i]
            truth = cm.truth_of(s)
            row = dict(subject=i, condition=label, noise_f=sd,
                       **{f: s[f] for f in SUBJECT_FACTORS}, period=PERIOD,
                       truth_vd=truth["vd"], truth_va=truth["va"], truth_qp=truth["qp"])
            row.update(cm.result_columns(v, truth))
            rows.append(row)
    runs = rows.frame()
    fits = fit_table(runs, [c[0] for c in conditions])
    summary = dict(
        study="regression", samples=samples, noise_f=noise, period_s=PERIOD, method=method,
        seed=seed, discard_s=discard, window_s=window, protocol=dict(protocol or {}),
        n_runs=len(runs), n_failed=results.n_failed,
        failures_by_kind=results.failure_counts(),
        failures_by_condition={label: int((runs["condition"] == label).sum()
                                          - ((runs["condition"] == label)
                                             & (runs["status"] == "ok")).sum())
                               for label, _ in conditions},
        conditions=[c[0] for c in conditions],
        elapsed_s=time.perf_counter() - t0, n_workers=results.n_workers,
        runner=cm.runner_info(results),
    )
    summary["provenance"] = cm.provenance(seed=seed)
    return RegressionResult(fits=fits, runs=runs, summary=summary)


def fit_table(runs: pd.DataFrame, conditions) -> pd.DataFrame:
    """``linregress(input, recovered)`` per quantity and condition on the successful runs.

    Raises
    ------
    IstlungError
        Fewer than 3 successful runs, or no spread of the input, in a condition.
    """
    from scipy.stats import linregress

    rows = []
    for label in conditions:
        sub = runs[(runs["condition"] == label) & (runs["status"] == "ok")]
        n_all = int((runs["condition"] == label).sum())
        if len(sub) < 3:
            raise IstlungError(f"the regression '{label}' has {len(sub)} successful runs of "
                               f"{n_all}: it needs at least 3")
        for name, col, tcol, unit in TARGETS:
            x = sub[tcol].to_numpy(float)
            y = sub[col].to_numpy(float)
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
                raise IstlungError(f"non-finite values in the regression of {name}")
            if np.ptp(x) <= 0.0:
                raise IstlungError(f"the input {tcol} does not vary: no regression possible")
            lr = linregress(x, y)
            rows.append(dict(quantity=name, condition=label, unit=unit, n=len(sub),
                             n_failed=n_all - len(sub), slope=float(lr.slope),
                             intercept=float(lr.intercept), r2=float(lr.rvalue ** 2),
                             p_value=float(lr.pvalue), stderr=float(lr.stderr),
                             bias=float(np.mean(y - x)),
                             mean_error_pct=float(np.mean(100.0 * (y - x) / x))))
    return pd.DataFrame(rows)


def plot_regression(result: RegressionResult):
    """Fig. 2: recovered against input for VD, VA, Qp, both noise conditions."""
    fig, axes = cm.panel_figure(13, 4.4, len(TARGETS))
    runs, fits = result.runs, result.fits
    conds = list(dict.fromkeys(runs["condition"]))
    for ax, (name, col, tcol, unit) in zip(axes, TARGETS, strict=True):
        lo = hi = None
        for k, label in enumerate(conds):
            sub = runs[(runs["condition"] == label) & (runs["status"] == "ok")]
            x, y = sub[tcol].to_numpy(float), sub[col].to_numpy(float)
            f = fits[(fits["quantity"] == name) & (fits["condition"] == label)].iloc[0]
            ax.scatter(x, y, s=6, alpha=0.45, color=f"C{k}",
                       label=f"{label}: slope {f['slope']:.3f}, R² {f['r2']:.3f}")
            xs = np.array([x.min(), x.max()])
            ax.plot(xs, f["intercept"] + f["slope"] * xs, color=f"C{k}", lw=1.5)
            lo = min(x.min(), y.min()) if lo is None else min(lo, x.min(), y.min())
            hi = max(x.max(), y.max()) if hi is None else max(hi, x.max(), y.max())
        ax.plot([lo, hi], [lo, hi], color="0.3", lw=0.8, ls="--", label="identity")
        ax.set_xlabel(f"input {name} [{unit}]")
        ax.set_ylabel(f"recovered {name} [{unit}]")
        ax.set_title(name, y=1.01)  # a fixed position: no search of the tick labels' boxes
        ax.legend(fontsize=7, loc="upper left")
    return fig


def write_outputs(result: RegressionResult, folder: Path) -> None:
    """Write the tables, summary and figure of a regression study into ``folder``."""
    cm.write_study(result.tables, result.summary, plot_regression(result), folder,
                   "regression.png")


