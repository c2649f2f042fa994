"""Tasks for the runner tests that must be importable by worker processes.

The Dask scheduler and workers started by the tests get this folder on their
``PYTHONPATH``, so these functions are unpickled by reference there, exactly
like the study tasks of istlung.
"""

from __future__ import annotations

import os
import signal
import time


def kill_own_worker_once(item):
    """Item ``(i, marker, parent_pid)``: at ``i == 5`` the first time, SIGKILL this process.

    The marker file (holding the killed process id) guards against killing
    twice, so the retried chunk succeeds. ``parent_pid`` protects the test
    process itself: the task never kills it (a task run in-process).
    """
    i, marker, parent_pid = item
    if i == 5 and os.getpid() != parent_pid:
        try:
            fd = os.open(marker, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            pass
        else:
            os.write(fd, str(os.getpid()).encode())
            os.close(fd)
            os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.01)
    return {"i": i, "square": i * i, "pid": os.getpid()}


def always_kill_own_worker(item):
    """Item ``(i, parent_pid)``: item 1 kills its worker every time (never the test process)."""
    i, parent_pid = item
    if i == 1 and os.getpid() != parent_pid:
        os.kill(os.getpid(), signal.SIGKILL)
    return i


def buggy(i: int) -> int:
    """Raise a bug (not an IstlungError) at item 3."""
    if i == 3:
        raise ZeroDivisionError("a bug in the task")
    return i


def count_calls(item):
    """Item ``(i, log, marker)``: append ``i`` to ``log``; a bug at i == 13 while ``marker`` exists.

    The log (one line per call, appended with O_APPEND) counts how often each
    item was computed across runs and processes.
    """
    i, log, marker = item
    fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, f"{i}\n".encode())
    finally:
        os.close(fd)
    if i == 13 and os.path.exists(marker):
        raise RuntimeError("simulated crash of the study at item 13")
    return {"i": i, "x": i / 7.0}


def square(i: int) -> int:
    """``i * i`` (a plain task)."""
    return i * i


def tag_count(item):
    """Item ``(i, tags, weights)``, a set and an array (not JSON): ``i`` and their sizes."""
    i, tags, weights = item
    return {"i": i, "n": len(tags) + int(weights.sum())}
