"""The runner: chunks of items on a ``concurrent.futures.Executor``, results in input order.

One loop submits the chunks, at most two per worker in flight, to a local process pool
(:class:`WorkerPool`, replaced when a worker dies), this process (``n_workers=1``), any
executor given or a Dask cluster (:mod:`istlung.runner.dask_backend`), and puts each
result in place, through the chunk store (:mod:`istlung.runner.store`) if there is one.
What the studies rely on: docs/studies.md, "The runner" and "When things fail".
"""

from __future__ import annotations

import contextlib
import functools
import gc
import math
import multiprocessing
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import (
    FIRST_COMPLETED,
    BrokenExecutor,
    CancelledError,
    Executor,
    Future,
    ProcessPoolExecutor,
    wait,
)
from dataclasses import dataclass

from rich import progress as rp
from rich.console import Console

from istlung.errors import Failure, IstlungError, RunError
from istlung.parameters._checks import count, scheduler_address
from istlung.runner import dask_backend
from istlung.runner.results import TaskResults, _Bug, _run_chunk, chunk_error
from istlung.runner.store import ChunkStore

#: Seconds to wait for a Dask scheduler to answer before giving up.
CONNECT_TIMEOUT = 5.0

#: Modules the forkserver imports once, so that each worker starts warm.
_PRELOAD = ["numpy", "pandas", "scipy.stats", "istlung.model.engine", "istlung.analysis.api"]


def default_workers() -> int:
    """All cores: ``os.cpu_count()`` (at least 1)."""
    return max(1, os.cpu_count() or 1)


def run_tasks(func: Callable, items: Iterable, *, chunk_size: int | None = None,
              n_workers: int | None = None, progress: bool = True,
              description: str = "runs", scheduler: str | None = None, store=None,
              resume: bool = False, fingerprint: dict | None = None, retries: int = 2,
              connect_timeout: float = CONNECT_TIMEOUT, executor=None,
              keys: Sequence | None = None) -> TaskResults:
    """Evaluate ``func(item)`` for every item, in parallel, keeping every failure.

    Parameters
    ----------
    func : callable
        A picklable top-level function of one item; it may raise
        :class:`~istlung.errors.IstlungError` or return a :class:`Failure`.
    items : iterable
        The items (picklable), each with its own seed if the task is random.
    chunk_size : int, optional
        Items per chunk (one task for a worker, one file in a store); does not
        change the results. Default: the stored one when continuing a store; with a
        store at least 16 chunks of at most 64 items (the same files on any machine);
        else about 8 chunks per worker.
    n_workers : int, optional
        Local worker processes (default: all cores); ``1`` runs in this process.
    progress : bool
        Show a Rich progress bar on stderr (only when stderr is a terminal).
    description : str
        Label of the progress bar.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask scheduler whose workers run the chunks.
    store : path-like or ChunkStore, optional
        The chunk store (:mod:`istlung.runner.store`): every chunk is written
        there as it completes, and a manifest when all are.
    resume : bool
        Continue a store that holds chunks (compute only the missing ones).
    fingerprint : dict, optional
        What is computed (name, seed, parameters): recorded in a new store,
        required to match when continuing one.
    retries : int
        Local: how many times a pool broken by a dying worker is replaced in a
        run. Dask: ``retries`` of each chunk task.
    connect_timeout : float, [s]
        How long to wait for the Dask scheduler (6 times this for a worker).
    executor : concurrent.futures.Executor, optional
        Where the chunks run instead of a pool made for this call: a
        :class:`WorkerPool` (kept warm, restarted when a worker dies) or any other
        executor (used as is, never shut down here).
    keys : sequence, optional
        What identifies each item in the store (one per item; default: the items),
        e.g. an item without the absolute paths it holds, so that a study folder
        that moved can be continued.

    Returns
    -------
    TaskResults
        Values in input order (results or :class:`Failure`), the failures, the
        elapsed time [s], the workers used and the chunks loaded and computed.

    Raises
    ------
    IstlungError
        An invalid option, two of ``n_workers``, ``scheduler`` and ``executor``
        together, or a store that cannot be continued (the message says why).
    RunError
        The scheduler cannot be reached or was lost, the cluster has no worker,
        or workers kept dying; stored chunks are kept.
    RuntimeError
        A task raised another exception (a bug): the item and its traceback.
    """
    items = items if isinstance(items, (list, tuple, range)) else list(items)
    n = len(items)
    scheduler = _check(n_workers, chunk_size, retries, executor, scheduler)
    backend = ("dask" if scheduler is not None else "local"
               if executor is None or isinstance(executor, WorkerPool) else "executor")
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        where = _given(executor, scheduler, int(retries), connect_timeout, n, stack)
        st = (store if store is None or isinstance(store, ChunkStore)
              else stack.enter_context(ChunkStore.open(store, fingerprint, resume=resume)))
        workers = where.threads() if where else int(n_workers or default_workers())
        size = int(chunk_size or _chunk_size(st, n, workers))
        chunks = [(s, min(s + size, n)) for s in range(0, n, size)]
        values: list = [None] * n
        loaded = _load(st, func, items, keys, size, chunks, values, backend=backend,
                       scheduler=scheduler)
        todo = sorted(set(range(len(chunks))) - set(loaded))
        if where is None:  # a local pool, of at most one worker per chunk to compute
            workers = max(1, min(workers, len(todo)))
            where = _Workers(stack.enter_context(WorkerPool(workers)), lambda: workers)
        bar = _progress(progress and n > 0, description, n)
        stack.callback(bar.stop)
        bar.advance(0, sum(chunks[c][1] - chunks[c][0] for c in loaded))
        _run(func, items, chunks, todo, where, st, values, bar, int(retries))
        if st is not None:
            st.finish(chunks, values)
    return TaskResults(values=values, failures=[(i, v) for i, v in enumerate(values)
                                                if isinstance(v, Failure)],
                       elapsed=time.perf_counter() - t0, n_workers=workers, backend=backend,
                       chunk_size=size, n_chunks=len(chunks), chunks_loaded=loaded,
                       chunks_computed=todo)


def meanwhile(executor: Executor | None, fn: Callable, *args) -> Callable:
    """Start ``fn(*args)`` (picklable) on a worker of ``executor`` while this process goes
    on (None: in this process, when asked); return a callable giving its result, waited
    for and kept (computed here if the workers were lost or the task cancelled)."""
    try:
        fut = None if executor is None else executor.submit(fn, *args)
    except BrokenExecutor:  # a pool whose worker died since its last task
        fut = None

    @functools.cache
    def result():
        with contextlib.suppress(BrokenExecutor, CancelledError):
            if fut is not None:
                return fut.result()
        return fn(*args)

    return result


def _check(n_workers, chunk_size, retries, executor, scheduler) -> str | None:
    for name, value, low in (("n_workers", n_workers, 1), ("chunk_size", chunk_size, 1),
                             ("retries", retries, 0)):
        if value is not None:
            count(name, value, low)
    if executor is not None:
        if scheduler is not None or n_workers is not None:
            raise IstlungError("executor runs the chunks on its own workers: give it without "
                               "scheduler and n_workers")
        if not isinstance(executor, Executor):
            raise IstlungError(f"executor = {executor!r} is invalid: give a WorkerPool "
                               "or a concurrent.futures.Executor")
    if scheduler is None:
        return None
    if n_workers is not None:
        raise IstlungError("n_workers (--workers) sets the local process pool; with a "
                           "Dask scheduler the cluster's workers are used (start them "
                           "with `dask worker`): give one of the two")
    return scheduler_address(scheduler)


def _chunk_size(st, n: int, workers: int) -> int:
    if st is not None:
        return st.chunk_size or max(1, min(64, math.ceil(n / 16)))
    return max(1, min(64, math.ceil(n / (8 * workers))))


@dataclass
class _Workers:
    pool: Executor
    threads: Callable[[], int]
    failure: Callable = chunk_error


def _given(executor, scheduler, retries: int, timeout: float, n: int, stack):
    """None: a local pool is to be made."""
    if scheduler is not None and n > 0:
        return _Workers(*dask_backend.executor(scheduler, timeout, retries, stack))
    if executor is not None:  # a WorkerPool, or the workers of a concurrent.futures pool
        m = getattr(executor, "n_workers", getattr(executor, "_max_workers", None))
        return _Workers(executor, lambda: m if isinstance(m, int) and m > 0
                        else default_workers())
    return None


def _load(st, func, items, keys, size: int, chunks: list, values: list,
          **info) -> list[int]:
    """The chunks stored, put into ``values`` (the runs identified by ``keys``, else the
    items)."""
    if keys is not None and len(keys) != len(items):
        raise ValueError(f"run_tasks: {len(keys)} keys for {len(items)} items (one per item)")
    if st is None:
        return []
    stored = st.bind(func, items if keys is None else keys, size, chunks, **info)
    for c, got in stored.items():
        values[slice(*chunks[c])] = got
    return sorted(stored)


def _progress(enabled: bool, description: str, total: int) -> rp.Progress:
    console = Console(stderr=True)
    bar = rp.Progress(rp.TextColumn("{task.description}"), rp.BarColumn(),
                      rp.MofNCompleteColumn(), rp.TimeElapsedColumn(),
                      rp.TimeRemainingColumn(), console=console,
                      disable=not (enabled and console.is_terminal))
    bar.add_task(description, total=total)
    return bar


def _run(func, items, chunks, todo, where: _Workers, st, values, bar, retries: int) -> None:
    """The one submit/collect loop: two chunks per worker in flight, each result put in
    ``values`` (as the store ``st`` decodes it); a broken WorkerPool is restarted
    ``retries`` times, its unfinished chunks resubmitted."""
    queue, pending, breaks = deque(todo), {}, 0
    if isinstance(where.pool, WorkerPool) and where.pool.n_workers > 1:
        where.pool.start()  # with fork, every worker is started here, single-threaded
    bar.start()  # after: the bar's thread would make the pool use forkserver
    try:
        while queue or pending:
            broken, limit = False, 2 * where.threads()
            while queue and len(pending) < limit:
                a, b = chunks[queue[0]]
                try:  # the chunk leaves the queue only once submitted
                    fut = where.pool.submit(_run_chunk, func, [(i, items[i]) for i in range(a, b)])
                except BrokenExecutor:
                    broken = True
                    break
                pending[fut] = queue.popleft()
            finished = wait(pending, return_when=FIRST_COMPLETED)[0] if pending else ()
            for fut in sorted(finished, key=pending.get):
                try:
                    pairs = fut.result()
                except BrokenExecutor:
                    broken = True
                    continue
                except Exception as exc:  # the executor failed the chunk, not its tasks
                    raise where.failure(exc, pending[fut], *chunks[pending[fut]]) from None
                if isinstance(pairs, _Bug):
                    raise pairs.error()
                c = pending.pop(fut)
                a, b = chunks[c]
                got = [v for _, v in pairs]
                values[a:b] = got if st is None else st.write(c, a, b, got)
                bar.advance(0, len(pairs))
            if broken:
                breaks += 1
                _restart(where.pool, sorted(pending.values()) or [queue[0]], breaks, retries)
                queue.extendleft(sorted(pending.values(), reverse=True))
                pending.clear()
    except BaseException:
        for fut in pending:
            fut.cancel()
        raise


def _restart(pool, lost: list[int], breaks: int, retries: int) -> None:
    if isinstance(pool, WorkerPool):
        pool.shutdown(cancel_futures=True)
        if breaks <= retries:
            return
    what = (f"giving up after {retries} restart(s) of the pool" if isinstance(pool, WorkerPool)
            else "the executor given cannot be restarted")
    raise RunError(f"a worker process died {breaks} times (killed, or out of memory?) while "
                   f"computing chunk(s) {', '.join(str(c) for c in lost[:5])}: {what}")


class WorkerPool(Executor):
    """Local worker processes for :func:`run_tasks`, kept warm across calls: an executor.

    Given to several calls (``executor=pool``), it starts its processes once, at
    the first use, after ``warm_up`` has run in this process (so that workers made
    by ``fork`` inherit what it imported and compiled). A pool whose worker died is
    restarted at the next use. With one worker the tasks run in this process (no
    warm-up, no process). Use it as a context manager, or call :meth:`close`.

    Parameters
    ----------
    n_workers : int, optional
        Worker processes (default: all cores, :func:`default_workers`).
    warm_up : callable, optional
        Called once, without arguments, in this process before the workers start.

    Attributes
    ----------
    starts : int
        Process pools started so far (more than one after a worker died).
    start_method : str or None
        Start method of the running pool's workers (``"fork"``, ...), None before.
    """

    def __init__(self, n_workers: int | None = None, warm_up: Callable | None = None) -> None:
        self.n_workers = default_workers() if n_workers is None else count("n_workers", n_workers)
        self._warm_up = warm_up
        self._executor: ProcessPoolExecutor | None = None
        self.starts = 0
        self.start_method: str | None = None

    def start(self) -> ProcessPoolExecutor:
        """The running ``ProcessPoolExecutor``, started (all its workers) if it is not."""
        if self._executor is None:
            if self._warm_up is not None:
                warm, self._warm_up = self._warm_up, None
                warm()
            ctx = _context()
            forking = ctx.get_start_method() == "fork"
            # a process that froze its objects (the CLI does) keeps the warm-up's frozen too
            thaw = forking and gc.get_freeze_count() == 0
            if forking:
                # forked workers share this process's heap; frozen objects are skipped
                # by their garbage collector, so it does not write to, and copy, those pages
                gc.freeze()
            try:
                ex = ProcessPoolExecutor(max_workers=self.n_workers, mp_context=ctx,
                                         initializer=_exit_with_parent)
                # the first task starts every worker with fork (and one with the others)
                ex.submit(os.getpid).result()
            finally:
                if thaw:
                    gc.unfreeze()
            self._executor = ex
            self.starts += 1
            self.start_method = ctx.get_start_method()
        return self._executor

    def submit(self, fn, /, *args, **kwargs) -> Future:
        """Run ``fn(*args, **kwargs)`` on a worker (starting the workers if need be), or in
        this process with one worker."""
        if self.n_workers > 1:
            return self.start().submit(fn, *args, **kwargs)
        fut: Future = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except Exception as exc:  # as an executor reports it: from the future, not here
            fut.set_exception(exc)
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Stop the workers; the next :meth:`submit` starts new ones."""
        ex, self._executor = self._executor, None
        if ex is not None:
            ex.shutdown(wait=wait, cancel_futures=cancel_futures)

    def close(self) -> None:
        """Stop the workers (waits for running tasks; pending ones are cancelled)."""
        self.shutdown(cancel_futures=True)

    def __exit__(self, *exc) -> None:
        self.close()


def _context():
    """``fork`` when this process runs one thread, else ``forkserver`` (or ``spawn``)."""
    methods = multiprocessing.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1:
        return multiprocessing.get_context("fork")
    method = "forkserver" if "forkserver" in methods else "spawn"
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(_PRELOAD)
    return ctx


def _exit_with_parent(interval: float = 0.5) -> None:
    """Worker initializer: exit when the parent is gone (a SIGKILLed parent's worker would
    wait for tasks for ever: the other workers hold the queue open)."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval)
        os._exit(1)

    threading.Thread(target=watch, name="istlung-exit-with-parent", daemon=True).start()
