"""The runner: chunks of items on a local process pool or a Dask cluster, in input order.

Rules every study relies on:

* **Order.** Results come back in the order of the items, whatever the number
  of workers or the chunk size.
* **Determinism.** The runner draws no random numbers and gives a worker no
  identity: an item must carry everything its task needs, including its seed
  (one seed per item, never per worker or per chunk). The result of an item
  then depends only on the item.
* **No lost failures.** A task that raises :class:`~istlung.errors.IstlungError`
  or returns a :class:`Failure` is recorded as failed with its message; it is
  not re-raised, so a study can count, drop and report failures. Any other
  exception is a bug: it is re-raised (as a ``RuntimeError`` naming the item)
  after the pool is shut down.
* **Processes.** ``n_workers > 1`` uses a ``concurrent.futures.ProcessPoolExecutor``
  (a :class:`WorkerPool`, made for the call and shut down after it, or one
  given as ``executor=`` and kept warm across calls: a study of several
  stages starts its workers once).
  The start method is ``fork`` when the calling process runs a single thread
  (fast: the workers inherit the imported, compiled model; with ``fork`` every
  worker is created at the first submission, before the progress bar's thread
  starts), and ``forkserver`` otherwise (a clean single-threaded parent, safe
  when the caller runs threads); ``spawn`` where neither exists. With
  ``forkserver`` or ``spawn`` a script must guard its entry point with
  ``if __name__ == "__main__":``. ``n_workers = 1`` runs in-process (through
  the same executor interface). The task must be a picklable top-level function
  and the items and results picklable.
* **Backends.** ``scheduler="tcp://HOST:PORT"`` sends the chunks to a Dask
  distributed cluster instead (:mod:`istlung.runner.dask_backend`); the results
  are the same values. ``executor=`` takes any ``concurrent.futures.Executor``
  as well (for example ``distributed.Client.get_executor()``); the chunks are
  submitted to it in the same way.
* **Chunk store.** With ``store=FOLDER`` every chunk is written as it completes
  (:mod:`istlung.runner.store`), and ``resume=True`` loads the stored chunks
  and computes only the missing ones. The values returned are then those
  decoded from the stored tables, for fresh and loaded chunks alike.
* **Worker death.** A local worker process that dies (killed, out of memory)
  breaks the pool; the unfinished chunks are resubmitted to a new pool, at
  most ``retries`` times in a run. On Dask, the scheduler reschedules the
  chunk of a dead worker (``distributed.scheduler.allowed-failures``, default
  3) and ``retries`` re-runs a chunk that failed on a worker. Past
  that, :class:`~istlung.errors.RunError`; stored chunks are kept. A local
  worker whose parent is killed (SIGKILL) exits within half a second.
"""

from __future__ import annotations

import contextlib
import gc
import math
import multiprocessing
import os
import time
from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import (
    FIRST_COMPLETED,
    BrokenExecutor,
    Executor,
    Future,
    ProcessPoolExecutor,
    wait,
)
from types import SimpleNamespace

from istlung.errors import IstlungError, RunError
from istlung.runner.results import Failure, TaskResults, _Bug, _run_chunk

#: Seconds to wait for a Dask scheduler to answer before giving up.
CONNECT_TIMEOUT = 5.0

#: Modules the forkserver imports once, so that each worker starts warm.
_PRELOAD = ["numpy", "pandas", "scipy.stats", "istlung.model.engine", "istlung.analysis.api"]


def default_workers() -> int:
    """All cores: ``os.cpu_count()`` (at least 1)."""
    return max(1, os.cpu_count() or 1)


def _auto_chunk(n: int, workers: int) -> int:
    """About 8 chunks per worker (balance against overhead), at most 64 items each."""
    return max(1, min(64, math.ceil(n / (8 * workers)))) if n else 1


def store_chunk_size(n: int) -> int:
    """Default chunk size with a store: at least 16 chunks, at most 64 items each.

    It depends on the number of items only (not on the workers), so the same
    study gets the same chunk files on any machine or cluster.
    """
    return max(1, min(64, math.ceil(n / 16))) if n else 1


def check_scheduler(address) -> str:
    """Validate a Dask scheduler address ``tcp://HOST:PORT``; return it stripped.

    Raises
    ------
    IstlungError
        Not of the form ``tcp://HOST:PORT`` with a port in 1-65535.
    """
    import re

    a = str(address).strip()
    m = re.fullmatch(r"tcp://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})", a)
    if m is None or not 1 <= int(m.group(2)) <= 65535:
        raise IstlungError(f"scheduler = {str(address)!r} is invalid: give the Dask scheduler "
                           "address as tcp://HOST:PORT (e.g. tcp://10.0.0.5:8786)")
    return a


@contextlib.contextmanager
def _progress(enabled: bool, description: str, total: int):
    """A Rich progress bar on stderr (stopped at the end), or a stand-in without one."""
    from rich.console import Console

    console = Console(stderr=True)
    if not (enabled and console.is_terminal):  # no bar in logs and captured output
        yield SimpleNamespace(start=lambda: None, advance=lambda task, k: None)  # no bar
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TimeElapsedColumn(), TimeRemainingColumn(), console=console,
                   transient=False)
    bar.add_task(description, total=total)
    try:
        yield bar
    finally:
        bar.stop()


def _context():
    import threading

    methods = multiprocessing.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1:
        return multiprocessing.get_context("fork")
    method = "forkserver" if "forkserver" in methods else "spawn"
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(_PRELOAD)
    return ctx


def run_tasks(func: Callable, items: Iterable, *, chunk_size: int | None = None,
              n_workers: int | None = None, progress: bool = True,
              description: str = "runs", scheduler: str | None = None, store=None,
              resume: bool = False, fingerprint: dict | None = None, retries: int = 2,
              connect_timeout: float = CONNECT_TIMEOUT, executor=None) -> TaskResults:
    """Evaluate ``func(item)`` for every item, in parallel, keeping every failure.

    Parameters
    ----------
    func : callable
        A picklable top-level function of one item. It may raise
        :class:`~istlung.errors.IstlungError` or return a :class:`Failure`
        to mark the item failed.
    items : iterable
        The items (picklable). Each carries its own seed if the task is random.
    chunk_size : int, optional
        Items per chunk: one task sent to a worker and, with a store, one file.
        Default: about 8 chunks per worker, at most 64 items (local pool, no
        store); :func:`store_chunk_size` with a store, or the stored chunk size
        when continuing one. Does not change the results.
    n_workers : int, optional
        Local worker processes (default: all cores). ``1`` runs in this
        process. Not allowed with ``scheduler`` or ``executor`` (they have
        their workers).
    progress : bool
        Show a Rich progress bar on stderr (only when stderr is a terminal).
    description : str
        Label of the progress bar.
    scheduler : str, optional
        Address ``tcp://HOST:PORT`` of a Dask distributed scheduler (started
        with ``dask scheduler``, workers with ``dask worker``); default: the
        local process pool.
    store : path-like or ChunkStore, optional
        Folder of the chunk store (:mod:`istlung.runner.store`): each chunk is
        written there as it completes, and a manifest when all are.
    resume : bool
        Continue a store that already holds chunks (load them, compute only
        the missing ones). Without it such a store is refused.
    fingerprint : dict, optional
        What is computed (name, seed, parameters), recorded in a new store and
        required to match when continuing one.
    retries : int
        Local pool: how many times a broken pool (a worker process died) is
        replaced in a run. Dask: ``retries`` of each chunk task.
    connect_timeout : float, [s]
        How long to wait for the Dask scheduler (and for its first worker is
        6 times this).
    executor : WorkerPool or concurrent.futures.Executor, optional
        Where the chunks run instead of a process pool made for this call: a
        :class:`WorkerPool` (kept warm across calls, replaced when a worker
        dies) or any executor (e.g. ``distributed.Client.get_executor()``),
        which is used as is and never shut down here. Not allowed with
        ``scheduler``.

    Returns
    -------
    TaskResults
        ``values`` in input order (results or :class:`Failure`), the list of
        failures, the elapsed time [s], the workers used and the chunks
        loaded and computed.

    Raises
    ------
    IstlungError
        Invalid ``chunk_size``, ``n_workers``, ``retries`` or ``scheduler``,
        ``n_workers`` together with ``scheduler``, or a store that cannot be
        continued (the message says why).
    RunError
        The scheduler cannot be reached or was lost, the cluster has no
        worker, or workers kept dying; stored chunks are kept.
    RuntimeError
        A task raised an exception other than IstlungError (a bug); the
        message names the item and holds the worker's traceback.
    """
    from istlung.runner import dask_backend

    items = items if isinstance(items, (list, tuple, range)) else list(items)
    n = len(items)
    pool, scheduler = _check(n_workers, chunk_size, retries, executor, scheduler)
    backend = ("dask" if scheduler is not None else
               "executor" if isinstance(pool, _GivenExecutor) else "local")
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        client = None
        if scheduler is not None and n > 0:
            client = dask_backend.connect(scheduler, connect_timeout)
            stack.callback(dask_backend.close, client)
        st = _open_store(store, fingerprint, resume, stack)
        workers, size = _sizes(client, pool, n_workers, chunk_size, st, n)
        chunks = [(s, min(s + size, n)) for s in range(0, n, size)]
        values: list = [None] * n
        loaded = _load(st, func, items, size, chunks, values)
        todo = sorted(set(range(len(chunks))) - set(loaded))
        if st is not None and todo:
            st.invalidate_manifest()
            st.log("run", backend=backend, scheduler=scheduler, chunks_loaded=len(loaded),
                   chunks_todo=len(todo))
        if client is None and pool is None:
            workers = max(1, min(workers, len(todo)))
        with _progress(progress and n > 0, description, n) as bar:
            bar.advance(0, sum(chunks[c][1] - chunks[c][0] for c in loaded))
            _execute(func, items, chunks, todo, _keeper(st, chunks, values), bar, client, pool,
                     workers, int(retries))
        if st is not None:
            st.finish(chunks, values)
    failures = [(i, v) for i, v in enumerate(values) if isinstance(v, Failure)]
    return TaskResults(values=values, failures=failures, elapsed=time.perf_counter() - t0,
                       n_workers=workers, backend=backend, chunk_size=size,
                       n_chunks=len(chunks), chunks_loaded=loaded, chunks_computed=todo,
                       store=None if st is None else st.path)


def _check(n_workers, chunk_size, retries, executor, scheduler) -> tuple:
    """The options of :func:`run_tasks` checked: (the pool to use or None, the scheduler)."""
    if n_workers is not None and int(n_workers) < 1:
        raise IstlungError(f"n_workers = {n_workers} is invalid: must be >= 1")
    if chunk_size is not None and int(chunk_size) < 1:
        raise IstlungError(f"chunk_size = {chunk_size} is invalid: must be >= 1")
    if isinstance(retries, bool) or int(retries) < 0:
        raise IstlungError(f"retries = {retries} is invalid: must be >= 0")
    if executor is not None:
        if scheduler is not None or n_workers is not None:
            raise IstlungError("executor runs the chunks on its own workers: give it without "
                               "scheduler and n_workers")
        if not isinstance(executor, (WorkerPool, Executor)):
            raise IstlungError(f"executor = {executor!r} is invalid: give a WorkerPool "
                               "or a concurrent.futures.Executor")
        if not isinstance(executor, WorkerPool):
            executor = _GivenExecutor(executor)
    if scheduler is not None:
        scheduler = check_scheduler(scheduler)
        if n_workers is not None:
            raise IstlungError("n_workers (--workers) sets the local process pool; with a "
                               "Dask scheduler the cluster's workers are used (start them "
                               "with `dask worker`): give one of the two")
    return executor, scheduler


def _sizes(client, pool, n_workers, chunk_size, st, n: int) -> tuple[int, int]:
    """The workers and the chunk size of a run (see :func:`run_tasks`)."""
    from istlung.runner import dask_backend

    if client is not None:
        workers = dask_backend.cluster_threads(client)
    else:
        workers = pool.n_workers if pool is not None else int(n_workers or default_workers())
    if chunk_size is not None:
        return workers, int(chunk_size)
    if st is not None:
        return workers, st.chunk_size or store_chunk_size(n)
    return workers, _auto_chunk(n, workers)


def _open_store(store, fingerprint, resume: bool, stack: contextlib.ExitStack):
    """The :class:`ChunkStore` of ``store`` (one opened here is closed with ``stack``)."""
    from istlung.runner.store import ChunkStore

    if store is None or isinstance(store, ChunkStore):
        return store
    st = ChunkStore.open(store, fingerprint, resume=resume)
    stack.callback(st.close)
    return st


def _load(st, func, items, size: int, chunks: list, values: list) -> list[int]:
    """Bind the store to these runs and put its stored chunks into ``values``; their numbers."""
    from istlung.runner.store import items_sha256, task_name

    if st is None:
        return []
    st.bind(dict(task=task_name(func), n_items=len(items), chunk_size=size,
                 n_chunks=len(chunks), items_sha256=items_sha256(items)))
    loaded = []
    for c, (a, b) in enumerate(chunks):
        got = st.load(c, a, b)
        if got is not None:
            values[a:b] = got
            loaded.append(c)
    return loaded


def _keeper(st, chunks: list, values: list) -> Callable:
    """``done(c, pairs)``: put chunk ``c``'s results into ``values`` (stored first, if a store)."""

    def done(c: int, pairs: list) -> None:
        a, b = chunks[c]
        got = [v for _, v in pairs]
        values[a:b] = got if st is None else st.write(c, a, b, got)

    return done


def _execute(func, items, chunks, todo, done, bar, client, pool, workers: int,
             retries: int) -> None:
    """Chunks ``todo`` on the cluster, the pool given, this process or a new local pool."""
    from istlung.runner import dask_backend

    if not todo:
        return
    with contextlib.ExitStack() as stack:
        if client is not None:
            pool = stack.enter_context(dask_backend.ClusterPool(client, retries))
        elif pool is None:
            pool = (_GivenExecutor(_InProcess()) if workers == 1
                    else stack.enter_context(WorkerPool(workers)))
        _run_pool(func, items, chunks, todo, pool, done, bar, retries)


def _run_pool(func, items, chunks, todo, pool, done, bar, retries: int) -> None:
    """Chunks ``todo`` on the pool's executor; a broken one is replaced ``retries`` times."""
    queue = deque(todo)
    breaks = 0
    while queue:
        ex = pool.executor()  # with fork, every worker is started here, single-threaded
        bar.start()  # after: the bar's thread would make the next pool use forkserver
        lost = _drain(func, items, chunks, queue, ex, pool, done, bar)
        if lost is None:
            continue
        breaks += 1
        pool.discard()
        if breaks > retries or not pool.replaceable:
            failed = sorted(lost) or sorted(queue)[:1]
            what = (f"giving up after {retries} restart(s) of the pool" if pool.replaceable
                    else "the executor given cannot be restarted")
            raise RunError(f"a worker process died {breaks} times (killed, or out of "
                           f"memory?) while computing chunk(s) "
                           f"{', '.join(str(c) for c in failed[:5])}: {what}")
        queue.extendleft(sorted(lost, reverse=True))


def _drain(func, items, chunks, queue: deque, ex: Executor, pool, done, bar) -> list | None:
    """Run the queued chunks on ``ex``, two per worker of ``pool`` at a time, until the
    queue is empty (None) or ``ex`` breaks (the chunks it lost, to resubmit)."""
    pending: dict = {}

    def fill() -> bool:
        while queue and len(pending) < 2 * pool.n_workers:
            a, b = chunks[queue[0]]
            try:
                fut = ex.submit(_run_chunk, func, [(i, items[i]) for i in range(a, b)])
            except BrokenExecutor:
                return False
            pending[fut] = queue.popleft()
        return True

    lost: list[int] = []
    try:
        broken = not fill()
        while pending and not broken:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in sorted(finished, key=pending.get):
                c = pending.pop(fut)
                try:
                    pairs = fut.result()
                except BrokenExecutor:
                    lost.append(c)
                    broken = True
                    continue
                except Exception as exc:  # the executor failed the chunk, not its tasks
                    raise pool.failure(exc, c, *chunks[c]) from None
                if isinstance(pairs, _Bug):
                    raise pairs.error()
                done(c, pairs)
                bar.advance(0, chunks[c][1] - chunks[c][0])
            broken = broken or not fill()
    except BaseException:
        for fut in pending:
            fut.cancel()
        raise
    return lost + list(pending.values()) if broken else None


class WorkerPool:
    """Local worker processes for :func:`run_tasks`, kept warm across calls.

    One pool given to several :func:`run_tasks` calls (``executor=pool``)
    starts its processes once: the stages of a study then pay the start-up
    (process creation, imports, loading the compiled kernels) once instead of
    once per stage. The processes are started at the first use, after
    ``warm_up`` has run in this process, so that workers created by ``fork``
    inherit what it imported and loaded. A pool whose worker died (killed, out
    of memory) is replaced by a new one at the next use. Use it as a context
    manager, or call :meth:`close`.

    Parameters
    ----------
    n_workers : int, optional
        Worker processes (default: all cores, :func:`default_workers`).
    warm_up : callable, optional
        Called once, without arguments, in this process before the workers
        are started (for example: import the model and run it once).
    The start method (see the module notes) is chosen when the processes start.
    """

    replaceable = True

    def __init__(self, n_workers: int | None = None, warm_up: Callable | None = None) -> None:
        if n_workers is not None and (isinstance(n_workers, bool) or int(n_workers) < 1):
            raise IstlungError(f"n_workers = {n_workers} is invalid: must be >= 1")
        self.n_workers = default_workers() if n_workers is None else int(n_workers)
        self._warm_up = warm_up
        self._executor: ProcessPoolExecutor | None = None
        #: Process pools started so far (more than one after a worker died).
        self.starts = 0
        #: Start method of the running pool's workers (``"fork"``, ...), None before.
        self.start_method: str | None = None

    def executor(self) -> ProcessPoolExecutor:
        """The running ``ProcessPoolExecutor``, started (all its workers) on first use."""
        if self._executor is None:
            if self._warm_up is not None:
                warm, self._warm_up = self._warm_up, None
                warm()
            ctx = _context()
            forking = ctx.get_start_method() == "fork"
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
                if forking:
                    gc.unfreeze()
            self._executor = ex
            self.starts += 1
            self.start_method = ctx.get_start_method()
        return self._executor

    def failure(self, exc: BaseException, c: int, a: int, b: int) -> RunError:
        """The error of a run whose chunk ``c`` (items ``a:b``) the executor failed."""
        return RunError(f"chunk {c} (items {a}-{b - 1}) failed in its executor: "
                        f"{' '.join(f'{type(exc).__name__}: {exc}'.split())}")

    def discard(self) -> None:
        """Shut down a broken executor; the next :meth:`executor` starts a new one."""
        ex, self._executor = self._executor, None
        if ex is not None:
            ex.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        """Stop the workers (waits for running tasks; pending ones are cancelled)."""
        self.discard()

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _exit_with_parent(interval: float = 0.5) -> None:
    """Worker initializer: end this worker when its parent process is gone.

    A worker of a ``ProcessPoolExecutor`` whose parent is killed (SIGKILL)
    would otherwise wait for tasks for ever: the other workers hold the task
    queue open. A daemon thread checks every ``interval`` [s] whether the
    worker was re-parented, and exits the process then.
    """
    import threading
    import time

    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval)
        os._exit(1)

    threading.Thread(target=watch, name="istlung-exit-with-parent", daemon=True).start()


class _GivenExecutor:
    """A ``concurrent.futures.Executor`` given by the caller: used as is, never shut down."""

    replaceable = False

    def __init__(self, executor: Executor) -> None:
        self._executor = executor
        n = getattr(executor, "_max_workers", None)
        self.n_workers = int(n) if isinstance(n, int) and n > 0 else default_workers()

    def executor(self) -> Executor:
        return self._executor

    failure = WorkerPool.failure

    def discard(self) -> None:
        pass


class _InProcess(Executor):
    """An executor that runs each task in this process when it is submitted."""

    _max_workers = 1

    def submit(self, fn, /, *args, **kwargs) -> Future:
        fut: Future = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except Exception as exc:
            fut.set_exception(exc)
        return fut

