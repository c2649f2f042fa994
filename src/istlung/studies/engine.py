"""The study engine: one :func:`run_study` for every study, in its folder (studies.folder).

A study module describes its science as a :class:`Study`; how it runs is a
:class:`RunOptions`, the same for every study. :func:`run_study` owns the rest: the
folder, the chunk store, resume, the workers, the summary and the files (what a
folder holds and when it is kept: docs/studies.md, "The study folder" and "Resume").
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import ClassVar

import pandas as pd

from istlung._json import write_json
from istlung._version import provenance
from istlung.io.outputs import write_table
from istlung.runner import WorkerPool, check_scheduler, run_tasks
from istlung.studies import _common as cm
from istlung.studies.folder import check_output, fingerprint, study_output


@dataclass(frozen=True)
class RunOptions:
    """How a study runs, the same for every study.

    Attributes
    ----------
    out : path-like, optional
        Study folder (tables CSV + Parquet, figure, ``summary.json``, the
        chunk store ``chunks/``).
    overwrite : bool
        Replace an existing ``out`` (only after success).
    resume : bool
        Continue the study stored in an existing ``out`` (recompute only the
        missing chunks; same parameters, seed and versions required).
    n_workers : int, optional
        Local worker processes (default: all cores).
    scheduler : str, optional
        Dask scheduler ``tcp://HOST:PORT`` (default: the local process pool).
    chunk_size : int, optional
        Runs per chunk: one worker task and one stored file (does not change
        the results; default: see :func:`~istlung.runner.run_tasks`).
    progress : bool
        Show a progress bar.
    executor : WorkerPool or concurrent.futures.Executor, optional
        Where the runs go instead of a process pool started for this study
        (e.g. a pool shared by several studies); not with ``n_workers`` or ``scheduler``.
    """

    out: object = None
    overwrite: bool = False
    resume: bool = False
    n_workers: int | None = None
    scheduler: str | None = None
    chunk_size: int | None = None
    progress: bool = True
    executor: object = None

    def __post_init__(self) -> None:
        check_output(self.out, self.overwrite, self.resume)  # bad options fail here, early
        if self.scheduler is not None:
            check_scheduler(self.scheduler)


@dataclass
class Study:
    """A study's science: its runs and what becomes of their results.

    Attributes
    ----------
    name : str
        Name in the fingerprint and the summary (``"morris"``, ...).
    seed : int or None
        The study's seed (fingerprint and provenance).
    params : dict or callable
        Everything else that shapes the runs or the tables (JSON-able): the
        fingerprint, and (a dict) the head of the summary after ``study``; a
        callable is called only when there is a folder, for the fingerprint only.
    items : sequence
        One item per run, for ``task``.
    tabulate : callable
        ``tabulate(results, **staged)`` -> the study's result (``tables``,
        ``summary``, ``out``) from the :class:`~istlung.runner.TaskResults`.
    figures : dict of str -> callable
        File name -> ``figure(result)``: a matplotlib Figure saved there (PNG),
        or None for none.
    description : str
        Label of the progress bar.
    task : callable
        The picklable task of each item.
    extra : callable, optional
        ``extra(result, folder)`` writes further files.
    stages : callable, optional
        ``stages(root, kw)`` -> dict ``staged``: run first, in the study's folder
        ``root`` with its workers (``kw``: the run keywords of a study function,
        ``resume=True``), e.g. sub-studies in sub-folders. A study in stages
        writes ``provenance.json`` (its summary: versions and parameters, the
        stages' summaries being theirs) instead of ``summary.json``.
    keys : sequence, optional
        What identifies each item in the chunk store (default: the items): no
        absolute path, so that a folder that moved (``overwrite`` moves it) can
        be continued.
    """

    name: str
    seed: int | None
    params: dict | Callable[[], dict]
    items: Sequence
    tabulate: Callable
    figures: dict
    description: str
    task: Callable = cm.simulate_analyse
    extra: Callable | None = None
    stages: Callable | None = None
    keys: Sequence | None = None


@dataclass(kw_only=True)
class StudyResult:
    """What every study result has: ``summary``, ``out`` and its ``tables``.

    Attributes
    ----------
    summary : dict
        Counts, parameters, seed; completed by :func:`run_study` with
        ``failures_by_kind``, ``elapsed_s`` [s], ``n_workers``, ``runner`` (how the
        runs were executed) and ``provenance``.
    out : Path or None
        Output folder, if written.
    tables : dict of str -> DataFrame
        The tables by file name: every field holding a DataFrame, in their
        order, named as the field unless ``FILE_NAMES`` (field -> file name)
        renames it.
    """

    summary: dict
    out: Path | None = None
    FILE_NAMES: ClassVar[dict] = {}

    @property
    def tables(self) -> dict:
        """The tables by file name."""
        return {self.FILE_NAMES.get(f.name, f.name): v for f in fields(self)
                if isinstance(v := getattr(self, f.name), pd.DataFrame)}


def run_study(study: Study, options: RunOptions):
    """Run ``study`` as ``options`` say: folder, chunk store, resume, workers, files.

    Parameters
    ----------
    study : Study
        The runs and their tables.
    options : RunOptions
        Folder, workers, chunks and progress.

    Returns
    -------
    object
        The result of ``study.tabulate``, its summary completed with
        ``elapsed_s`` [s], ``n_workers``, ``runner`` and ``provenance``, and
        ``out`` set when written.

    Raises
    ------
    IstlungError
        Bad options, an existing ``out`` without ``overwrite`` / ``resume``, a
        folder of another study to resume, or an error of the study itself.
    RunError
        The Dask cluster cannot be reached or was lost (stored chunks are kept).
    """
    t0 = time.perf_counter()
    fp = None
    if options.out is not None:
        params = study.params() if callable(study.params) else study.params
        fp = fingerprint(study.name, study.seed, **params)
    summary_name = "summary.json" if study.stages is None else "provenance.json"
    with study_output(options.out, overwrite=options.overwrite, resume=options.resume,
                      fingerprint=fp, last=(summary_name,)) as folder, \
            study_workers(options.executor, options.n_workers, options.scheduler) as workers:
        staged = {} if study.stages is None else study.stages(
            folder.root if folder else None,
            dict(workers, progress=options.progress, scheduler=options.scheduler, resume=True))
        results = run_tasks(study.task, study.items, **workers, progress=options.progress,
                            chunk_size=options.chunk_size, scheduler=options.scheduler,
                            description=study.description,
                            store=folder.store if folder else None, keys=study.keys)
        result = study.tabulate(results, **staged)
        result.summary = _summary(study, result.summary, results, time.perf_counter() - t0)
        if folder is not None:
            for name, df in result.tables.items():
                write_table(df, folder.final, name)
            write_json(result.summary, folder.final / summary_name)
            for name, draw in study.figures.items():
                fig = draw(result)
                if fig is not None:
                    fig.savefig(folder.final / name, format="png", dpi=110)
            if study.extra is not None:
                study.extra(result, folder.final)
    if options.out is not None:
        result.out = Path(options.out)
    return result


def _summary(study: Study, summary: dict, results, elapsed: float) -> dict:
    """The study's summary completed: how it ran and its provenance (``elapsed`` [s])."""
    if study.stages is not None:  # provenance.json
        return {**provenance(seed=study.seed, **summary), "run_time_s": elapsed}
    head = {"study": study.name, **study.params} if isinstance(study.params, dict) else {}
    return {**head, **summary, "failures_by_kind": results.failure_counts(),
            "elapsed_s": elapsed, "n_workers": results.n_workers, "runner": results.runner,
            "provenance": provenance(seed=study.seed)}


@contextlib.contextmanager
def study_workers(executor=None, n_workers: int | None = None, scheduler: str | None = None):
    """Keyword arguments of :func:`~istlung.runner.run_tasks` saying where a study's runs go:
    one warm :class:`~istlung.runner.WorkerPool` for every stage (after
    :func:`~istlung.studies._common.warm_up`) unless an ``executor`` or a ``scheduler``."""
    if executor is not None or scheduler is not None:
        yield dict(executor=executor, n_workers=n_workers)
    else:
        with WorkerPool(n_workers, warm_up=cm.warm_up) as pool:
            yield dict(executor=pool)
