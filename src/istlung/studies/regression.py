"""Recovered against input: linear regression with and without noise (paper Fig. 2).

Subjects drawn uniformly from the Morris ranges
(:func:`~istlung.parameters.populations.sample_subjects`), each simulated at
:data:`PERIOD` without artefacts and with noise on the N2O, analysed, and
``linregress(input, recovered)`` per quantity and condition on the successful
runs (docs/studies.md, Regression).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.stats import linregress

from istlung.analysis import simulated as sim
from istlung.errors import IstlungError
from istlung.parameters import _checks as ck
from istlung.parameters.populations import SUBJECT_FACTORS, sample_subjects
from istlung.plotting.studies import plot_regression
from istlung.studies.engine import RunOptions, Study, StudyResult, run_study

#: Forcing period of the regression study [s].
PERIOD = 180.0

#: Quantities regressed: (name, recovered column, truth column, unit).
TARGETS = (("VD", "vd", "truth_vd", "L"), ("VA", "elv", "truth_va", "L"),
           ("Qp", "qp", "truth_qp", "L/min"))

#: Default noise SD on the recorded N2O fraction (0.2 % N2O, 1/15 of the 3 % sine amplitude).
DEFAULT_NOISE = 0.002


@dataclass
class RegressionResult(StudyResult):
    """Results of :func:`regression_study`: the recovered values regressed on the true
    ones, without and with noise on the recorded concentration.

    Attributes
    ----------
    fits : DataFrame
        One row per (quantity, condition): ``n``, ``slope``, ``intercept``
        [unit], ``r2``, ``p_value``, ``stderr``, ``bias`` [unit],
        ``mean_error_pct``.
    runs : DataFrame
        One row per (subject, condition): inputs, truth, recovered, errors,
        status, message.
    """

    fits: pd.DataFrame
    runs: pd.DataFrame


def regression_study(samples: int = 1000, noise: float = DEFAULT_NOISE, seed: int = 1,
                     method: str = "tidal", out=None, *, overwrite: bool = False,
                     n_workers: int | None = None, progress: bool = True,
                     discard: float = sim.DISCARD, window: float = sim.WINDOW,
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
    out, overwrite, resume, n_workers, scheduler, chunk_size, progress, executor
        How the study runs (:class:`~istlung.studies.engine.RunOptions`); ``out``
        receives ``fits`` and ``runs`` (CSV + Parquet), ``summary.json`` and
        ``regression.png``.
    discard, window : float, [s]
        Analysis window.
    protocol : dict, optional
        Extra :class:`~istlung.Protocol` fields for both conditions.

    Returns
    -------
    RegressionResult

    Raises
    ------
    IstlungError
        ``samples < 3``, a negative noise, an unknown method, bad run options,
        or fewer than 3 successful runs in a condition.
    RunError
        The Dask cluster cannot be reached or was lost (stored chunks are kept).
    """
    samples = ck.count("samples", samples, 3)
    noise = ck.bounded("noise", noise, 0.0, 0.5)
    seed = ck.count("seed", seed, 0)
    method, discard, window = sim.check_analysis(method, discard, window)
    opts = RunOptions(out, overwrite, resume, n_workers, scheduler, chunk_size, progress, executor)
    protocol = dict(protocol or {})
    subjects = sample_subjects(samples, seed)
    conditions = (("no noise", 0.0), (f"noise SD {noise:g}", noise))
    base = dict(protocol, period=PERIOD, duration=discard + window)
    analysis = [dict(method=method, discard=discard, window=window)]
    # run j: condition j // samples, subject j % samples
    items = [dict(subject=s, protocol=dict(base, noise_f=sd), seed=[seed, i], analyses=analysis)
             for _, sd in conditions for i, s in enumerate(subjects)]
    settings = dict(samples=samples, noise_f=noise, period_s=PERIOD, method=method, seed=seed,
                    discard_s=discard, window_s=window, protocol=protocol)
    study = Study("regression", seed, settings,
                  items, lambda results: _tabulate(results, subjects, conditions),
                  {"regression.png": lambda r: plot_regression(r.runs, r.fits, TARGETS)},
                  f"Regression ({samples} subjects x 2, {method})")
    return run_study(study, opts)


def _tabulate(results, subjects, conditions) -> RegressionResult:
    """Tables and fits of the runs (everything after the runner)."""
    rows = []
    n = len(subjects)
    for c, (label, sd) in enumerate(conditions):
        for i, (s, v) in enumerate(zip(subjects, results.values[c * n:(c + 1) * n], strict=True)):
            truth = sim.truth_of(s)
            row = dict(subject=i, condition=label, noise_f=sd,
                       **{f: s[f] for f in SUBJECT_FACTORS}, period=PERIOD,
                       **sim.truth_columns(truth))
            row.update(sim.result_columns(v, truth))  # vd: the recovered value
            rows.append(row)
    runs = pd.DataFrame(rows)
    labels = [c[0] for c in conditions]
    failed = runs["status"] != "ok"
    summary = dict(
        n_runs=len(runs), n_failed=results.n_failed,
        failures_by_condition={label: int((failed & (runs["condition"] == label)).sum())
                               for label in labels},
        conditions=labels)
    return RegressionResult(fits=fit_table(runs, labels), runs=runs, summary=summary)


def fit_table(runs: pd.DataFrame, conditions) -> pd.DataFrame:
    """``linregress(input, recovered)`` per quantity and condition on the successful runs.

    Raises
    ------
    IstlungError
        Fewer than 3 successful runs, or no spread of the input, in a condition.
    """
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
