"""Shared pieces of the studies: the simulate-and-analyse task, output folders, tables.

The task
--------
:func:`simulate_analyse` is the one top-level (picklable) function every study
sends to :func:`istlung.runner.run_tasks`. An item (a plain ``dict``) holds
the subject's parameters, the protocol, the artefact seed and one or more
analyses of the same recording. Building the :class:`~istlung.Subject`
happens in the worker, so an invalid sampled combination surfaces as an
``IstlungError`` that the runner records as an ``"invalid"`` failure; an
analysis that fails (``IstlungError``, a singular system, a non-finite
result) becomes a :class:`~istlung.runner.Failure` of kind ``"analysis"``.
The studies reproduce the paper's method: the tidal and sinusoid analyses
take the mixed-venous level as constant (``recirculation="none"``,
:data:`RECIRCULATION`) unless an analysis asks for the correction.

Output folders
--------------
A study given ``out`` keeps its runs in a chunk store ``out/chunks/``
(:mod:`istlung.runner.store`): each chunk of runs is written as it completes,
then the tables and figures, each file atomically, and the summary
(``summary.json``, for reproduce ``provenance.json``) last, so a folder
without it is not finished. See :func:`study_output` for the rules:

* ``out`` missing: it is created and the study runs in it;
* ``out`` exists: refused, unless ``resume=True`` (continue the study stored
  in it: same study, parameters, seed and versions, else refused with the
  reason) or ``overwrite=True`` (the new study is built in a temporary
  folder beside ``out``, ``.<name>.tmp-XXXX``, which replaces ``out`` only
  after success; such a run cannot be resumed);
* a study that fails with an error (bad data, too few successful runs)
  removes the folder it created; one that is interrupted (Ctrl-C, SIGKILL, a
  lost cluster) keeps it when it holds stored chunks, for ``resume``.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from istlung.errors import IstlungError, fail
from istlung.runner import Failure

#: Analysis methods a study accepts.
METHODS = ("tidal", "sinusoid", "model")

#: Default analysis window of docs/model.md §10.10: discard [s], window [s].
DISCARD = 180.0
WINDOW = 360.0

#: Mixed-venous model of the classic methods in the studies: the paper's, a constant
#: level (no recirculation), so that the studies keep reproducing its method. An
#: analysis dict may ask for ``recirculation="standard"`` explicitly.
RECIRCULATION = "none"

#: Recovered quantities, the Subject attribute that is their truth, and the unit.
QUANTITIES = (("vd", "vd", "L"), ("elv", "va", "L"), ("qp", "qp", "L/min"))


# ------------------------------------------------------------------------------ checks


def check_count(name: str, value, minimum: int = 1) -> int:
    """Return ``value`` as an int >= ``minimum`` or raise a clear IstlungError."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if not (isinstance(value, float) and value.is_integer()):
            raise fail(name, value, f"must be a whole number >= {minimum}")
    v = int(value)
    if v < minimum:
        raise fail(name, v, f"must be >= {minimum}")
    return v


def check_method(method: str) -> str:
    """Normalise and validate an analysis method name."""
    m = str(method).strip().lower()
    if m not in METHODS:
        raise fail("method", method, "allowed methods are " + ", ".join(METHODS))
    return m


def check_seed(seed) -> int:
    """A seed is a non-negative whole number."""
    return check_count("seed", seed, 0)


def check_fraction(name: str, value, lo: float = 0.0, hi: float = math.inf) -> float:
    """A finite float in [lo, hi]."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise fail(name, value, "must be a number") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise fail(name, v, f"must be a finite number in [{lo:g}, {hi:g}]")
    return v


# ------------------------------------------------------------------------------ the task


def _subject(params):
    from istlung.parameters import Body, Subject

    if isinstance(params, Subject):
        return params
    p = dict(params)
    body = p.pop("body", None)
    if isinstance(body, dict):
        body = Body(**body)
    return Subject(**p, body=body)


def _analysis_failure(exc: BaseException) -> Failure:
    msg = " ".join(str(exc).split())
    if not isinstance(exc, IstlungError):
        msg = f"{type(exc).__name__}: {msg}"
    return Failure(f"analysis failed: {msg}", "analysis")


def analyse_one(rec, period: float, opts: dict):
    """Analyse ``rec``; a dict of results or a :class:`Failure` (never raises for bad data).

    The tidal and sinusoid methods get ``recirculation =`` :data:`RECIRCULATION`
    and the sinusoid method ``lung_model="continuous"`` (the paper's method)
    unless ``opts`` says otherwise.
    """
    from istlung.analysis.api import analyse

    opts = dict(opts)
    method = opts.pop("method", "tidal")
    if method in ("tidal", "sinusoid"):
        opts.setdefault("recirculation", RECIRCULATION)
    if method == "sinusoid":
        opts.setdefault("lung_model", "continuous")  # the published sinusoid method
    discard = opts.pop("discard", DISCARD)
    window = opts.pop("window", WINDOW)
    # simulated runs are analysed as they are: the conditioning for real
    # recordings (delay and response estimation, flow checks) is opt-in here
    opts.setdefault("delay", 0.0)
    opts.setdefault("response_time", 0.0)
    opts.setdefault("flow_correction", "none")
    try:
        res = analyse(rec, period=period, method=method, discard=discard, window=window,
                      **opts)
    except (IstlungError, np.linalg.LinAlgError, ArithmeticError) as exc:
        return _analysis_failure(exc)
    vals = {k: float(getattr(res, k)) for k in ("vd", "elv", "qp")}
    if not all(math.isfinite(v) for v in vals.values()):
        bad = ", ".join(k for k, v in vals.items() if not math.isfinite(v))
        return Failure(f"analysis failed: non-finite {bad}", "analysis")
    out = dict(vals)
    out.update({f"{k}_se": float(getattr(res, f"{k}_se")) for k in ("vd", "elv", "qp")})
    out["n_breaths"] = int(res.n_breaths)
    out["n_warnings"] = len(res.warnings)
    out["warning"] = res.warnings[0] if res.warnings else ""
    return out


def simulate_analyse(item: dict):
    """Simulate one subject and analyse the recording once or several times.

    Parameters
    ----------
    item : dict
        ``subject`` (Subject or its keyword arguments, ``body`` as a dict
        allowed), ``protocol`` (Protocol keyword arguments), ``seed`` (int,
        list of ints or None; seeds the artefacts) and ``analyses``: a list of
        dicts with ``method``, ``discard`` [s], ``window`` [s] and any other
        :func:`~istlung.analysis.api.analyse` options.

    Returns
    -------
    dict or Failure or list
        With one analysis: its result dict (``vd``, ``elv`` [L], ``qp``
        [L/min], their ``*_se``, ``n_breaths``, ``n_warnings``, ``warning``)
        or a :class:`Failure`. With several: a list of those, in order.

    Raises
    ------
    IstlungError
        The subject or protocol is invalid (recorded by the runner as an
        ``"invalid"`` failure).
    """
    from istlung.model import simulate
    from istlung.parameters import Protocol

    subject = _subject(item["subject"])
    protocol = Protocol(**item.get("protocol", {}))
    rec = simulate(subject, protocol, seed=item.get("seed"), truth=False)
    results = [analyse_one(rec, protocol.period, a) for a in item.get("analyses", [{}])]
    return results[0] if len(results) == 1 else results


def warm_up() -> None:
    """Import the model and the classic analyses and run each once (a short recording).

    Loads the compiled kernels (from the cache, or compiles them) in this
    process, so that worker processes forked afterwards start ready
    (:class:`~istlung.runner.WorkerPool` ``warm_up``). Takes about 0.5 s with
    the kernel cache; the results are discarded.
    """
    from istlung.model import simulate
    from istlung.parameters import Protocol

    rec = simulate("normal", Protocol(period=60.0, duration=240.0), truth=False)
    for method in ("tidal", "sinusoid"):
        analyse_one(rec, 60.0, dict(method=method, discard=60.0, window=180.0))


@contextlib.contextmanager
def worker_pool(n_workers: int | None = None, scheduler: str | None = None):
    """A warm :class:`~istlung.runner.WorkerPool` for the stages of a study, or None.

    None (each stage then runs as it would alone) with a Dask ``scheduler``
    or a single worker (the runs are made in this process).

    Parameters
    ----------
    n_workers : int, optional
        Worker processes (default: all cores).
    scheduler : str, optional
        Dask scheduler address: no local pool.

    Yields
    ------
    WorkerPool or None
    """
    from istlung.runner import WorkerPool
    from istlung.runner.local import default_workers

    n = default_workers() if n_workers is None else n_workers
    if scheduler is not None or n == 1:
        yield None
        return
    with WorkerPool(n, warm_up=warm_up) as pool:
        yield pool


@contextlib.contextmanager
def study_workers(executor=None, n_workers: int | None = None, scheduler: str | None = None):
    """Keyword arguments of :func:`~istlung.runner.run_tasks` that say where a study's runs go.

    ``executor`` when given (a pool shared by the stages of a larger study);
    else a warm pool of :func:`worker_pool` for this study (started only if
    a run is left to compute), or ``n_workers`` (one worker, or a Dask
    ``scheduler``).

    Yields
    ------
    dict
        ``executor=...`` or ``n_workers=...``.
    """
    if executor is not None:
        yield dict(executor=executor, n_workers=n_workers)
        return
    with worker_pool(n_workers, scheduler) as pool:
        yield dict(n_workers=n_workers) if pool is None else dict(executor=pool)


def truth_of(params) -> dict:
    """Truth of docs/model.md §10.8 from subject parameters: vd, va [L], qp [L/min]."""
    p = params.to_dict() if hasattr(params, "to_dict") else params
    return {"vd": float(p["vd"]), "va": float(p["va"]),
            "qp": float(p["cardiac_output"]) - float(p["shunt"])}


def result_columns(value, truth: dict, prefix: str = "") -> dict:
    """Flatten one analysis outcome into table columns (NaN and a message on failure)."""
    cols: dict = {}
    if isinstance(value, Failure):
        for k in ("vd", "elv", "qp", "vd_se", "elv_se", "qp_se"):
            cols[prefix + k] = math.nan
        for k in ("vd", "elv", "qp"):
            cols[f"{prefix}{k}_error_pct"] = math.nan
        cols[prefix + "n_breaths"] = 0
        cols[prefix + "status"] = value.kind
        cols[prefix + "message"] = value.message
        return cols
    for k in ("vd", "elv", "qp", "vd_se", "elv_se", "qp_se"):
        cols[prefix + k] = value[k]
    for name, tkey, _ in QUANTITIES:
        cols[f"{prefix}{name}_error_pct"] = 100.0 * (value[name] - truth[tkey]) / truth[tkey]
    cols[prefix + "n_breaths"] = value["n_breaths"]
    cols[prefix + "status"] = "ok"
    cols[prefix + "message"] = value.get("warning", "")
    return cols


class Rows:
    """Rows of a table gathered column by column (a list of row dicts costs ~3 times more).

    ``rows.append(row)`` then ``rows.frame()`` gives the same DataFrame as
    ``pandas.DataFrame(list_of_rows)`` when every row has the same keys in the
    same order (checked).
    """

    def __init__(self) -> None:
        self._cols: dict | None = None
        self._n = 0

    def append(self, row: dict) -> None:
        """Add one row."""
        if self._cols is None:
            self._cols = {k: [v] for k, v in row.items()}
        else:
            if list(row) != list(self._cols):
                raise ValueError("every row must have the same columns in the same order")
            for k, v in row.items():
                self._cols[k].append(v)
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def frame(self):
        """The DataFrame (columns in the rows' key order)."""
        import pandas as pd

        return pd.DataFrame(self._cols or {})


# ------------------------------------------------------------------------------ outputs


def check_output(out, overwrite: bool, resume: bool = False) -> Path | None:
    """Validate an output folder before a study runs.

    An existing folder is refused unless ``overwrite`` (replace it after success)
    or ``resume`` (continue the study stored in it); the two exclude each other.
    """
    if out is None:
        if resume:
            raise IstlungError("resume needs an output folder (--out) holding the study "
                               "to continue")
        return None
    if resume and overwrite:
        raise IstlungError("--resume and --overwrite exclude each other: --resume continues "
                           "the study in the folder, --overwrite replaces it")
    path = Path(out)
    if path.exists() or path.is_symlink():
        if not path.is_dir():
            raise IstlungError(f"output {str(path)!r} exists and is not a folder")
        if resume:
            _check_resumable(path)
        elif not overwrite:
            raise IstlungError(f"output folder {str(path)!r} already exists: choose another "
                               "folder, pass --resume to continue the study stored in it, "
                               "or --overwrite (overwrite=True) to replace it")
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise IstlungError(f"cannot create {str(path)!r}: {str(parent)!r} is not a folder")
    return path


def _is_empty_start(path: Path) -> bool:
    """True for an empty folder, or one holding only an empty ``chunks/``."""
    entries = list(path.iterdir())
    if not entries:
        return True
    return (len(entries) == 1 and entries[0].name == "chunks" and entries[0].is_dir()
            and not any(entries[0].iterdir()))


def _check_resumable(path: Path) -> None:
    from istlung.runner.store import FINGERPRINT

    if (path / "chunks" / FINGERPRINT).is_file() or _is_empty_start(path):
        return
    raise IstlungError(f"cannot resume {str(path)!r}: it holds no istlung study (no "
                       f"chunks/{FINGERPRINT}); a folder written by another program or by "
                       "an istlung without chunk stores cannot be continued")


def check_scheduler(scheduler) -> str | None:
    """``None``, or a valid Dask scheduler address ``tcp://HOST:PORT``."""
    if scheduler is None:
        return None
    from istlung.runner import check_scheduler as check

    return check(scheduler)


def fingerprint(name: str, seed, **params) -> dict:
    """What a study computes, for its chunk store: name, seed and parameters (JSON-able)."""
    from istlung.runner.store import canonical

    return canonical({"name": name, "seed": seed, "params": params})


@dataclass
class StudyFolder:
    """Where a running study keeps its chunk store and writes its files.

    Attributes
    ----------
    root : Path
        The study folder while it runs (``out``, or the staging folder beside it
        with ``overwrite``); sub-studies go here.
    final : Path
        Where the tables, figures and summary are written; moved into ``root``
        (the summary last) when the study succeeds.
    store : ChunkStore
        The chunk store in ``root / "chunks"``, opened (fingerprint checked).
    """

    root: Path
    final: Path
    store: object

    def run_options(self) -> dict:
        """Keyword arguments of :func:`~istlung.runner.run_tasks` for this folder's store."""
        return dict(store=self.store)


def _holds_chunks(path: Path) -> bool:
    return next(path.rglob("chunk-*.parquet"), None) is not None


@contextlib.contextmanager
def study_output(out, *, overwrite: bool = False, resume: bool = False,
                 fingerprint: dict | None = None,
                 last: tuple = ("summary.json",)) -> Iterator[StudyFolder | None]:
    """The folder of a study: created, continued (``resume``) or staged (``overwrite``).

    Parameters
    ----------
    out : path-like or None
        The study folder (None: nothing written, yields None).
    overwrite : bool
        Replace an existing ``out``, only after success (built beside it).
    resume : bool
        Continue the study stored in an existing ``out``.
    fingerprint : dict, optional
        The study's fingerprint, checked against the stored one before any work.
    last : tuple of str
        Files moved into the folder last (the marks of a finished study).

    Yields
    ------
    StudyFolder or None

    Raises
    ------
    IstlungError
        ``out`` exists without ``resume`` / ``overwrite``, it holds another
        study (the message says how it differs), or it cannot be created.

    Notes
    -----
    On an error raised by the study (an :class:`~istlung.errors.IstlungError`
    other than :class:`~istlung.errors.RunError`), a folder created by this
    call is removed. On anything else (interrupt, lost cluster, a bug), it is
    kept when it holds stored chunks, so that the study can be resumed.
    """
    from istlung.errors import RunError
    from istlung.runner.store import ChunkStore

    if out is None:
        check_output(out, overwrite, resume)
        yield None
        return
    path = check_output(out, overwrite, resume)
    if path.exists() and overwrite:
        with staged_output(path, overwrite) as tmp:
            store = ChunkStore.open(tmp / "chunks", fingerprint, label=str(path))
            try:
                yield StudyFolder(root=tmp, final=tmp, store=store)
            finally:
                store.close()
        return
    created = False
    try:
        if not path.exists():
            path.mkdir(parents=True)
            created = True
    except OSError as exc:
        raise IstlungError(f"cannot create {str(path)!r}: {exc.strerror or exc}") from None
    final = store = None
    try:
        store = ChunkStore.open(path / "chunks", fingerprint, resume=True, label=str(path))
        for old in path.glob(".final-*"):  # files of a run killed while writing them
            shutil.rmtree(old, ignore_errors=True)
        final = Path(tempfile.mkdtemp(prefix=".final-", dir=path))
        os.chmod(final, 0o777 & ~_umask())
        yield StudyFolder(root=path, final=final, store=store)
        _publish(final, path, last)
        store.close()
    except BaseException as exc:
        if store is not None:
            store.close()
        if final is not None:
            shutil.rmtree(final, ignore_errors=True)
        study_error = isinstance(exc, IstlungError) and not isinstance(exc, RunError)
        if created and (study_error or not _holds_chunks(path)):
            shutil.rmtree(path, ignore_errors=True)
        elif isinstance(exc, RunError) and _holds_chunks(path) and "--resume" not in str(exc):
            raise RunError(f"{exc}; the completed chunks are kept in {str(path)!r}: run the "
                           "same command with --resume to continue") from None
        raise


def _publish(final: Path, path: Path, last: tuple) -> None:
    """Move the files of ``final`` into ``path`` (each atomically), ``last`` ones last."""
    entries = sorted(final.iterdir(), key=lambda p: (p.name in last, last.index(p.name)
                                                     if p.name in last else 0, p.name))
    for e in entries:
        target = path / e.name
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        os.replace(e, target)
    final.rmdir()


def runner_info(results) -> dict:
    """How the runs were executed (for a study's summary)."""
    return dict(backend=results.backend, n_workers=results.n_workers,
                chunk_size=results.chunk_size, n_chunks=results.n_chunks,
                chunks_loaded=len(results.chunks_loaded),
                chunks_computed=len(results.chunks_computed))


@contextlib.contextmanager
def staged_output(out, overwrite: bool) -> Iterator[Path]:
    """Yield a temporary folder beside ``out``; move it to ``out`` on success.

    Parameters
    ----------
    out : path-like
        Final folder.
    overwrite : bool
        Replace an existing ``out`` (only after the new one is complete).

    Raises
    ------
    IstlungError
        ``out`` exists and ``overwrite`` is False, or the folder cannot be made.
    """
    path = check_output(out, overwrite)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    except OSError as exc:
        raise IstlungError(f"cannot create {str(path)!r}: {exc.strerror or exc}") from None
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        old = None
        if path.exists():
            if not overwrite:  # appeared while the study ran
                raise IstlungError(f"output folder {str(path)!r} appeared while the study "
                                   "ran; the new results were not written")
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
            old.rmdir()
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_table(df, folder: Path, name: str) -> list[str]:
    """Write ``df`` as ``name.csv`` and ``name.parquet`` in ``folder``; return the names."""
    df.to_csv(folder / f"{name}.csv", index=False)
    pq = df.copy()
    for c in pq.columns:  # Parquet needs one type per column: mixed objects become text
        if pq[c].dtype == object and not all(isinstance(v, str) for v in pq[c]):
            if not all(isinstance(v, (bool, np.bool_)) for v in pq[c]):
                pq[c] = [v if isinstance(v, str) else ("" if v is None else str(v))
                         for v in pq[c]]
    pq.to_parquet(folder / f"{name}.parquet", index=False)
    return [f"{name}.csv", f"{name}.parquet"]


def write_json(obj, path: Path) -> None:
    """Write ``obj`` as strict JSON (non-finite floats become null)."""
    import json

    path.write_text(json.dumps(_json_ready(obj), indent=2, allow_nan=False) + "\n",
                    encoding="utf-8")


def _json_ready(obj):
    if isinstance(obj, dict):
        return {str(k): _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_ready(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_study(tables: dict, summary: dict, fig, folder: Path, figure_name: str) -> None:
    """Write a study's tables (CSV + Parquet), ``summary.json`` and figure into ``folder``."""
    for name, df in tables.items():
        write_table(df, folder, name)
    write_json(summary, folder / "summary.json")
    save_png(fig, folder / figure_name)


def save_png(fig, path: Path) -> None:
    """Save a matplotlib figure as PNG (the folder itself is staged, so no temp file)."""
    fig.savefig(path, format="png", dpi=110)


def new_figure(**kw):
    """A matplotlib Figure not tied to pyplot (no global state, any backend)."""
    from matplotlib.figure import Figure

    return Figure(**kw)


def panel_figure(width: float, height: float, ncols: int, *, left: float = 0.75,
                 right: float = 0.2, bottom: float = 0.6, top: float = 0.4,
                 gap: float = 0.9):
    """A figure of ``ncols`` panels side by side, with fixed margins.

    The margins are set once from the given sizes instead of being computed
    from the drawn labels at every save (``layout="constrained"`` measures
    every tick label, which costs about 0.3 s per three-panel figure).

    Parameters
    ----------
    width, height : float, [in]
        Figure size.
    ncols : int
        Panels in the row.
    left, right, bottom, top : float, [in]
        Margins around the row of panels (room for the y label and ticks on
        the left, the x label at the bottom, the title on top).
    gap : float, [in]
        Space between two panels (room for the y ticks and label of the next).

    Returns
    -------
    fig : matplotlib.figure.Figure
    axes : numpy.ndarray of Axes
        The ``ncols`` panels, left to right.
    """
    from matplotlib.figure import Figure

    panel = (width - left - right - (ncols - 1) * gap) / ncols
    fig = Figure(figsize=(width, height))
    fig.subplots_adjust(left=left / width, right=1.0 - right / width, bottom=bottom / height,
                        top=1.0 - top / height, wspace=gap / panel)
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    return fig, axes


def provenance(seed=None, **params) -> dict:
    """Versions, date and parameters of a study run."""
    import datetime
    import platform

    import scipy

    from istlung import __version__

    try:
        from importlib.metadata import version

        salib = version("SALib")
    except Exception:  # pragma: no cover - SALib metadata missing
        salib = "unknown"
    return {
        "istlung": __version__, "numpy": np.__version__, "scipy": scipy.__version__,
        "SALib": salib, "python": platform.python_version(), "platform": platform.platform(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "seed": seed, **params,
    }
