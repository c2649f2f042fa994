"""Write files atomically so an interrupted write never leaves a complete-looking file."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

# mkstemp creates files 0600; give finished files the usual 0666 & ~umask instead.
_UMASK = os.umask(0o022)
os.umask(_UMASK)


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
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        if fsync:
            _fsync(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _fsync(path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
