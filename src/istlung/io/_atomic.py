"""Every atomic write of istlung: a file, bytes, a folder, a folder's files.

An interrupted write never leaves a complete-looking file: a file is written
under a hidden temporary name beside it (``.NAME.*.part``) and renamed into
place when complete; a folder is built beside the one it replaces and swapped
in on success; the files of a finished folder are moved into another one by
one, those named last after the others (the marks of a finished study).
Written files get the usual permissions ``0o666 & ~umask``, folders
``0o777 & ~umask`` (the umask is read once, when this module is imported).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from istlung.errors import IstlungError

UMASK = os.umask(0o022)
os.umask(UMASK)

#: Suffix of the temporary file of :func:`atomic_path` (``.NAME.XXXX.part``).
PART = ".part"


@contextlib.contextmanager
def atomic_path(path, *, fsync: bool = False):
    """Yield a temporary path beside ``path``; rename it into place on success.

    Parameters
    ----------
    path : path-like
        The file to write; its folder is created if needed.
    fsync : bool
        Flush the written file to the disk before the rename, so that after a
        crash of the machine (not only of the process) ``path`` holds either the
        old content or the whole new one.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=PART, dir=target.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        if fsync:
            _fsync(tmp)
        os.chmod(tmp, 0o666 & ~UMASK)  # mkstemp creates files 0600
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, flushed to the disk before the rename."""
    with atomic_path(path, fsync=True) as tmp:
        tmp.write_bytes(data)


def remove_parts(folder, pattern: str = "*") -> None:
    """Remove the temporary files of writes into ``folder`` that were killed before their
    rename (those of the files matching ``pattern``)."""
    for q in Path(folder).glob(f".{pattern}.*{PART}"):
        q.unlink(missing_ok=True)


def _fsync(path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _mkdtemp(prefix: str, folder: Path) -> Path:
    """A new folder in ``folder`` with the usual permissions (mkdtemp makes it 0700)."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=folder))
    os.chmod(tmp, 0o777 & ~UMASK)
    return tmp


@contextlib.contextmanager
def staged_folder(path) -> Iterator[Path]:
    """Yield a new folder beside ``path``; it replaces ``path`` on success only.

    Raises
    ------
    IstlungError
        The folder beside ``path`` cannot be created.
    """
    path = Path(path)
    try:
        tmp = _mkdtemp(f".{path.name}.tmp-", path.parent)
    except OSError as exc:
        raise IstlungError(f"cannot create {str(path)!r}: {exc.strerror or exc}") from None
    try:
        yield tmp
        old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
        old.rmdir()
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def published_files(path, last: tuple = ()) -> Iterator[Path]:
    """Yield a hidden folder in the folder ``path``; on success its files are moved into
    ``path`` (each atomically; those named in ``last`` after the others), on failure it
    is removed. Such folders left by a killed process are removed first."""
    path = Path(path)
    for old in path.glob(".final-*"):
        shutil.rmtree(old, ignore_errors=True)
    final = _mkdtemp(".final-", path)
    try:
        yield final
        for e in sorted(final.iterdir(), key=lambda p: (p.name in last, p.name)):
            target = path / e.name
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            os.replace(e, target)
        final.rmdir()
    except BaseException:
        shutil.rmtree(final, ignore_errors=True)
        raise
