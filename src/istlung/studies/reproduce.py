"""Reproduce the paper's studies and write a self-contained HTML report.

:func:`reproduce` is a :class:`~istlung.studies.engine.Study` in stages: Morris, the
regression, the heterogeneity populations and the comparison of the synthetic pigs
(:func:`~istlung.datasets.make_example_dataset`) in sub-folders, then its own runs (the
investigation of the choices the paper does not state, :mod:`~istlung.studies.investigation`),
the readings of its Table 1 and ``report.html`` (docs/studies.md, Reproduce).
"""

from __future__ import annotations

import datetime
import time
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from istlung.analysis import simulated as sim
from istlung.analysis import table1
from istlung.datasets import make_example_dataset
from istlung.errors import IstlungError
from istlung.parameters import _checks as ck
from istlung.report import comparison as rc
from istlung.report.html import write_report
from istlung.runner.local import meanwhile
from istlung.studies.compare import compare_study
from istlung.studies.engine import RunOptions, Study, StudyResult, run_study
from istlung.studies.heterogeneity import heterogeneity_study
from istlung.studies.investigation import investigation_items, investigation_table
from istlung.studies.morris import FACTOR_LABELS, FACTORS, OUTPUT_LABELS, OUTPUTS, morris_study
from istlung.studies.regression import DEFAULT_NOISE, regression_study, sample_subjects

#: Study sizes of the paper (and of the investigation), and small ones for ``quick=True``.
FULL = dict(trajectories=1000, samples=1000, per_group=100, inv_subjects=300, inv_model=30)
QUICK = dict(trajectories=4, samples=12, per_group=3, inv_subjects=8, inv_model=3)

#: Seed of the synthetic pig dataset (the one shipped in examples/compare).
EXAMPLE_SEED = 2024


@dataclass(kw_only=True)
class ReproduceResult(StudyResult):
    """Results of :func:`reproduce`.

    Attributes
    ----------
    comparison : DataFrame
        Headline values: section, quantity, paper, ours, verdict, note.
    morris_comparison : DataFrame
        Per factor and output: paper's and our rank and class.
    investigation : DataFrame
        One row per variant (``n``, ``n_failed``, mean errors [%], biases,
        slopes, nominal ratios, ``available``, ``note``): what moves the headline numbers.
    reach : DataFrame
        Per headline metric: range over the variants and whether one reaches the paper.
    studies : dict
        The study results (``morris``, ``regression``, ``heterogeneity``, ``compare``).
    table1 : DataFrame
        The readings of Table 1 (:func:`~istlung.analysis.table1.investigate_table1`),
        ``table1_verdict`` their :func:`~istlung.analysis.table1.verdict` and
        ``table1_reach`` its tolerance.
    labels : dict
        ``factors`` and ``outputs``: the Morris factor and output labels, in order.
    provenance : dict
        The summary: versions, seeds, sizes, parameters, timings and run time [s], date.
    """

    comparison: pd.DataFrame
    morris_comparison: pd.DataFrame
    investigation: pd.DataFrame
    reach: pd.DataFrame
    studies: dict
    table1: pd.DataFrame
    table1_verdict: list = field(default_factory=list)
    table1_reach: float = float("nan")
    labels: dict = field(default_factory=dict)
    FILE_NAMES = {"reach": "investigation_reach", "table1": "table1_readings"}

    @property
    def provenance(self) -> dict:
        """The summary (``provenance.json``)."""
        return self.summary


def reproduce(out, quick: bool = False, seed: int = 1, *, overwrite: bool = False,
              n_workers: int | None = None, progress: bool = True,
              noise: float | None = None, scheduler: str | None = None,
              resume: bool = False) -> ReproduceResult:
    """Run every study at the paper's size (or small) and write ``report.html``.

    Parameters
    ----------
    out : path-like
        Output folder: ``report.html``, ``comparison``, ``morris_comparison``,
        ``investigation``, ``investigation_reach``, ``table1_readings`` (CSV +
        Parquet), ``provenance.json`` and one sub-folder per study (``morris``,
        ``regression``, ``heterogeneity``, ``compare``, ``compare-data``).
    quick : bool
        Small sizes (:data:`QUICK`, every step small) instead of the paper's (:data:`FULL`).
    seed : int
        Seed of every study (the synthetic pig data use :data:`EXAMPLE_SEED`).
    overwrite, resume, n_workers, scheduler, progress
        How the studies run (:class:`~istlung.studies.engine.RunOptions`), one
        worker pool for every stage; ``resume`` continues each sub-folder
        (finished studies are only re-read) and the investigation's ``chunks/``.
    noise : float, optional, [fraction]
        Noise SD of the regression study (default
        :data:`~istlung.studies.regression.DEFAULT_NOISE`).

    Returns
    -------
    ReproduceResult

    Raises
    ------
    IstlungError
        Bad options, no ``out``, an existing ``out`` (without ``overwrite`` /
        ``resume``), a folder of another study or size to resume, or a study that fails.
    RunError
        The Dask cluster cannot be reached or was lost (stored chunks are kept).
    """
    seed = ck.count("seed", seed, 0)
    noise = DEFAULT_NOISE if noise is None else ck.bounded("noise", noise, 0.0, 0.5)
    if out is None:
        raise IstlungError("reproduce needs an output folder (out) for its studies and report")
    opts = RunOptions(out, overwrite, resume, n_workers, scheduler, None, progress)
    sizes = QUICK if quick else FULL
    subjects = sample_subjects(sizes["inv_subjects"], seed)
    items, where = investigation_items(subjects, sizes["inv_model"], seed)

    def tabulate(results, studies: dict, started: str, timings: dict, done: float,
                 side) -> ReproduceResult:
        timings["investigation"] = time.perf_counter() - done
        inv = investigation_table(subjects, where, results.values)
        t = time.perf_counter()
        readings = side()  # the Table 1 readings (_side_work)
        timings["table1_readings"] = time.perf_counter() - t
        failed = {k: r.summary["n_failed_runs" if k == "heterogeneity" else "n_failed"]
                  for k, r in studies.items()}
        summary = dict(quick=bool(quick), sizes=dict(sizes), method="tidal",
                       regression_noise_f=noise, heterogeneity_jitter=0.1,
                       example_seed=EXAMPLE_SEED, n_workers=studies["morris"].summary[
                           "n_workers"], started=started,
                       window={"discard_s": sim.DISCARD, "window_s": sim.WINDOW},
                       failures=dict(failed, investigation=int(inv["n_failed"].fillna(0).sum())),
                       timings_s=timings)
        return ReproduceResult(
            comparison=rc.headline_comparison(*studies.values(), inv),
            morris_comparison=rc.morris_comparison(studies["morris"].table), investigation=inv,
            reach=rc.investigation_reach(inv), studies=studies, summary=summary, table1=readings,
            table1_verdict=table1.verdict(readings), table1_reach=table1.REACH,
            labels=dict(factors={f: FACTOR_LABELS[f] for f in FACTORS},
                        outputs={o: OUTPUT_LABELS[o] for o in OUTPUTS}))

    study = Study("reproduce", seed, dict(quick=bool(quick), sizes=dict(sizes), noise_f=noise,
                                          example_seed=EXAMPLE_SEED),
                  items, tabulate, {}, "Investigation of unstated choices", extra=_write_report,
                  stages=lambda root, kw: _stages(root, kw, sizes, seed, noise))
    result = run_study(study, opts)
    for name, r in result.studies.items():
        r.out = result.out / name
    return result


def _stages(root: Path, kw: dict, sizes: dict, seed: int, noise: float) -> dict:
    """The paper's studies in sub-folders of ``root`` with the workers of ``kw``, timed [s]."""
    started = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    studies, timings = {}, {}

    def timed(name: str, call, *args) -> None:
        t = time.perf_counter()
        studies[name] = call(*args, out=root / name, **kw)
        timings[name] = time.perf_counter() - t

    def compare(**kw):
        side()  # the pig data written
        return compare_study(root / "compare-data" / "manifest.csv", **kw)

    timed("morris", morris_study, sizes["trajectories"], seed, "tidal")
    side = meanwhile(kw.get("executor"), _side_work, root / "compare-data")
    timed("regression", regression_study, sizes["samples"], noise, seed, "tidal")
    timed("heterogeneity", heterogeneity_study, sizes["per_group"], 0.1, seed, "tidal")
    timed("compare", compare)
    return dict(studies=studies, started=started, timings=timings, done=time.perf_counter(),
                side=side)


def _side_work(data: Path) -> pd.DataFrame:
    """The pig data written into ``data``, then the Table 1 readings: they use no stage's
    result, so a worker computes them while this process tabulates and draws the stages."""
    make_example_dataset(data, seed=EXAMPLE_SEED)
    return table1.investigate_table1()


def _write_report(result: ReproduceResult, folder: Path) -> None:
    # the figures are the sub-studies', in their folders beside the report
    write_report(result, folder / "report.html", figures_from=result.studies["morris"].out.parent)
