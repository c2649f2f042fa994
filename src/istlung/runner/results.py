"""What :func:`~istlung.runner.run_tasks` returns, the evaluation of one chunk and the error
of a chunk its executor failed: below the local pool and the Dask backend, which use them."""

from __future__ import annotations

import traceback
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from istlung.errors import Failure, IstlungError, RunError, described, one_line


@dataclass
class TaskResults:
    """Outcome of :func:`run_tasks`, in input order.

    Attributes
    ----------
    values : list
        One entry per item: the task's return value, or a :class:`Failure`.
    failures : list of (int, Failure)
        Position and failure of every failed item, in input order.
    elapsed : float, [s]
        Wall-clock time of the run.
    n_workers : int
        Workers used (local processes, or worker threads of the Dask cluster).
    backend : str
        ``"local"`` (a process pool), ``"dask"`` (``scheduler``) or
        ``"executor"`` (an executor given that is not a :class:`WorkerPool`).
    chunk_size : int
        Items per chunk.
    n_chunks : int
        Number of chunks.
    chunks_loaded : list of int
        Chunks read from the store (computed by an earlier run).
    chunks_computed : list of int
        Chunks computed by this run.
    """

    values: list
    failures: list = field(default_factory=list)
    elapsed: float = 0.0
    n_workers: int = 1
    backend: str = "local"
    chunk_size: int = 1
    n_chunks: int = 0
    chunks_loaded: list = field(default_factory=list)
    chunks_computed: list = field(default_factory=list)

    @property
    def n_failed(self) -> int:
        """Number of failed items."""
        return len(self.failures)

    @property
    def ok(self) -> list[bool]:
        """Per item: True when it succeeded."""
        return [not isinstance(v, Failure) for v in self.values]

    @property
    def runner(self) -> dict:
        """How the runs were executed: backend, workers, chunk size and chunk counts."""
        return dict(backend=self.backend, n_workers=self.n_workers, chunk_size=self.chunk_size,
                    n_chunks=self.n_chunks, chunks_loaded=len(self.chunks_loaded),
                    chunks_computed=len(self.chunks_computed))

    def failure_counts(self) -> dict[str, int]:
        """Number of failures by :attr:`Failure.kind`."""
        return dict(Counter(f.kind for _, f in self.failures))

    def failure_messages(self, limit: int | None = None) -> list[str]:
        """``"item i: message"`` for the failures (the first ``limit`` of them)."""
        return [f"item {i}: {f.message}" for i, f in self.failures[:limit]]


@dataclass(frozen=True)
class _Bug:
    """An unexpected exception inside a task: the item and the worker's traceback."""

    index: int
    text: str

    def error(self) -> RuntimeError:
        return RuntimeError(f"task for item {self.index} raised an unexpected exception "
                            f"(a bug, not a failed run):\n{self.text}")


def _run_chunk(func: Callable, chunk: Sequence[tuple[int, object]]) -> list | _Bug:
    """``(index, func(item))`` per item, IstlungError as a Failure, a bug as a _Bug (no
    executor retries a returned value)."""
    out = []
    for index, item in chunk:
        try:
            out.append((index, func(item)))
        except IstlungError as exc:
            out.append((index, Failure(one_line(exc), "invalid")))
        except Exception as exc:  # a bug: report it with the item, do not mask it
            return _Bug(index, "".join(traceback.format_exception(exc)))
    return out


def chunk_error(exc: BaseException, c: int, a: int, b: int,
                where: str = "in its executor") -> RunError:
    """The error of a run whose chunk ``c`` (items ``a:b``) failed ``where``."""
    return RunError(f"chunk {c} (items {a}-{b - 1}) failed {where}: {described(exc)}")
