"""The process of an ``istlung`` command started by :func:`istlung.cli.main`: one command,
then the end.

Such a process need not have Python's cyclic garbage collector walk the objects of the
libraries it imported (numba, scipy, pandas, matplotlib: some hundred thousand) again
and again. :func:`own` (called by ``main``) marks the process as the command's: its
objects are frozen out of the collector (:func:`gc.freeze`) once a study's modules are
imported (:func:`settle`; each full collection of ``reproduce --quick`` walked them all,
0.5 s in 5) and at exit, instead of the full collections of Python's finalization
(0.3-0.7 s per command); the system frees the memory. A command run in the process of
another program (``CliRunner`` in the tests, ``app()`` called from Python) leaves its
collector alone.
"""

from __future__ import annotations

import atexit
import gc

_STATE = {"own": False}


def own() -> None:
    """Mark this process as the command's: its objects are frozen at exit and by
    :func:`settle`."""
    if not _STATE["own"]:
        _STATE["own"] = True
        atexit.register(gc.freeze)


def settle() -> None:
    """Freeze the objects that exist now out of the cyclic garbage collector, in a process
    marked by :func:`own` (else nothing)."""
    if _STATE["own"]:
        gc.freeze()
