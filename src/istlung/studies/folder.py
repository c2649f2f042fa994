"""A study's folder, checked, created, continued or staged (apart from the engine that runs
in it, so that the command line checks it without importing the analysis)."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from istlung.errors import IstlungError, RunError
from istlung.io._atomic import published_files, staged_folder
from istlung.runner.store import FINGERPRINT, ChunkStore, canonical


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
        if resume and not (path / "chunks" / FINGERPRINT).is_file() \
                and any(p.name != "chunks" for p in path.iterdir()):
            raise IstlungError(f"cannot resume {str(path)!r}: it holds no istlung study (no "
                               f"chunks/{FINGERPRINT}); a folder written by another program "
                               "or by an istlung without chunk stores cannot be continued")
        if not (resume or overwrite):
            raise IstlungError(f"output folder {str(path)!r} already exists: choose another "
                               "folder, pass --resume to continue the study stored in it, "
                               "or --overwrite (overwrite=True) to replace it")
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise IstlungError(f"cannot create {str(path)!r}: {str(parent)!r} is not a folder")
    return path


def fingerprint(name: str, seed, /, **params) -> dict:
    """What a study computes, for its chunk store: name, seed and parameters (JSON-able)."""
    return canonical({"name": name, "seed": seed, "params": params})


@dataclass
class StudyFolder:
    """Where a running study keeps its chunk store and writes its files: ``root`` the
    study folder while it runs (``out``, or the staging folder beside it with
    ``overwrite``; the stages' sub-folders go here), ``final`` where the tables,
    figures and summary are written (moved into ``root``, the summary last, when the
    study succeeds), ``store`` the chunk store of ``root / "chunks"`` (opened)."""

    root: Path
    final: Path
    store: object


@contextlib.contextmanager
def study_output(out, *, overwrite: bool = False, resume: bool = False,
                 fingerprint: dict | None = None,
                 last: tuple = ("summary.json",)) -> Iterator[StudyFolder | None]:
    """The folder of a study: created, continued (``resume``) or staged (``overwrite``).

    ``out`` None: nothing written, yields None. ``overwrite`` builds the study beside
    ``out`` and replaces it only after success; ``fingerprint`` is checked against the
    stored one before any work; the files ``last`` are moved in last (the marks of a
    finished study). A folder created here is removed on an error of the study (an
    :class:`~istlung.errors.IstlungError` but a :class:`~istlung.errors.RunError`) and
    kept on anything else when it holds stored chunks.

    Raises
    ------
    IstlungError
        ``out`` exists without ``resume`` / ``overwrite``, it holds another
        study (the message says how it differs), or it cannot be created.
    """
    path = check_output(out, overwrite, resume)
    if path is None:
        yield None
        return
    if path.exists() and overwrite:
        with staged_folder(path) as tmp, \
                ChunkStore.open(tmp / "chunks", fingerprint, label=str(path)) as store:
            yield StudyFolder(root=tmp, final=tmp, store=store)
        return
    created = not path.exists()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise IstlungError(f"cannot create {str(path)!r}: {exc.strerror or exc}") from None
    try:
        with ChunkStore.open(path / "chunks", fingerprint, resume=True,
                             label=str(path)) as store, published_files(path, last) as final:
            yield StudyFolder(root=path, final=final, store=store)
    except BaseException as exc:
        study_error = isinstance(exc, IstlungError) and not isinstance(exc, RunError)
        held = next(path.rglob("chunk-*.parquet"), None) is not None  # worth a --resume
        if created and (study_error or not held):
            shutil.rmtree(path, ignore_errors=True)
        elif isinstance(exc, RunError) and held and "--resume" not in str(exc):
            raise RunError(f"{exc}; the completed chunks are kept in {str(path)!r}: run the "
                           "same command with --resume to continue") from None
        raise
