"""The Dask backend of :func:`~istlung.runner.run_tasks`: chunks on a distributed cluster.

The cluster is started by the user with the ``distributed`` package's own
commands, for example::

    dask scheduler --port 8786                  # on the head node
    dask worker tcp://HEAD:8786 --nthreads 1    # on every worker node (as many as wanted)

and a study is pointed at it with ``scheduler="tcp://HEAD:8786"``
(``--scheduler`` on the command line). Every worker needs the same istlung,
numpy, scipy, numba and Python versions as the client: this is checked when
connecting (a study's results must not depend on where a chunk ran).

* **Chunks.** One task per chunk of items (the same chunks as the local
  pool), so the per-task overhead (a few ms) stays small against the compute
  (about 17 ms per simulate-and-analyse run, 64 runs per chunk by default).
  At most two chunks per worker thread are in flight, so neither the client
  nor the scheduler holds the whole study; results come back as they
  complete and are written to the chunk store by the client.
* **Worker death.** When a worker dies mid-chunk the scheduler reschedules
  that chunk on another worker; after ``distributed.scheduler.allowed-failures``
  deaths (default 3) it gives up on the chunk, and so does the run, with a
  :class:`~istlung.errors.RunError` (stored chunks are kept). ``retries``
  re-runs a chunk whose task raised on the worker; a bug inside the study
  task is not retried: it is reported at once, naming the item.
* **Timeouts.** The scheduler must answer within ``timeout`` seconds, and at
  least one worker must be connected within 6 ``timeout``; otherwise a
  :class:`~istlung.errors.RunError` says so instead of waiting forever.
"""

from __future__ import annotations

import time
import uuid
from collections import deque

from istlung.errors import IstlungError, RunError
from istlung.runner.results import _bug_error, _run_chunk, _TaskBug


def _remote_chunk(func, chunk):
    """Run on a worker: a chunk's results, or the bug report (never retried)."""
    try:
        return ("ok", _run_chunk(func, chunk))
    except _TaskBug as bug:
        return ("bug", bug.index, bug.text)


def _worker_versions() -> dict:
    from istlung.runner.store import versions

    return versions()


def _one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def connect(address: str, timeout: float):
    """A ``distributed.Client`` connected to ``address`` with at least one suitable worker.

    Parameters
    ----------
    address : str
        ``tcp://HOST:PORT`` of the scheduler.
    timeout : float, [s]
        Connection timeout; the first worker may take 6 times as long.

    Returns
    -------
    distributed.Client

    Raises
    ------
    IstlungError
        ``dask`` / ``distributed`` are not installed.
    RunError
        The scheduler does not answer within ``timeout``, it has no worker,
        or a worker cannot run istlung tasks or runs other versions.
    """
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - both are dependencies of istlung
        raise IstlungError("the Dask backend needs the packages dask and distributed "
                           "(pip install dask distributed)") from None
    _probe(address, timeout)
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except Exception as exc:
        raise RunError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s "
                       f"({_one_line(exc)}): start it with `dask scheduler` and check the "
                       "host, the port and the firewall") from None
    try:
        _check_cluster(client, address, timeout)
    except BaseException:
        close(client)
        raise
    return client


def _probe(address: str, timeout: float) -> None:
    """Wait until something accepts TCP connections at ``address`` (at most ``timeout`` s).

    A plain socket first: when nothing listens, no ``distributed.Client`` is made
    (a failed one leaves its event-loop thread behind in this process).
    """
    import socket

    hostport = address.split("://", 1)[1]
    host, _, port = hostport.rpartition(":")
    host = host.strip("[]")
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        try:
            with socket.create_connection((host, int(port)), timeout=max(0.05, left)):
                return
        except OSError as exc:
            if time.monotonic() + 0.2 >= deadline:
                raise RunError(f"cannot reach the Dask scheduler at {address} within "
                               f"{timeout:g} s ({_one_line(exc)}): start it with `dask "
                               "scheduler` and check the host, the port and the "
                               "firewall") from None
        time.sleep(0.2)


def _check_cluster(client, address: str, timeout: float) -> None:
    from istlung.runner.store import versions

    wait = 6.0 * timeout
    try:
        client.wait_for_workers(1, timeout=wait)
    except Exception:
        raise RunError(f"the Dask scheduler at {address} has no worker after {wait:g} s: "
                       f"start workers with `dask worker {address}`") from None
    try:
        found = client.run(_worker_versions)
    except Exception as exc:
        raise RunError(f"a Dask worker of {address} cannot run istlung tasks "
                       f"({_one_line(exc)}): install this istlung in the workers' "
                       "environment") from None
    mine = versions()
    for worker, theirs in sorted(found.items()):
        diff = [f"{k} {theirs.get(k)} (here {v})" for k, v in mine.items()
                if theirs.get(k) != v]
        if diff:
            raise RunError(f"Dask worker {worker} runs other versions than this client: "
                           f"{', '.join(diff)}; results would depend on where a chunk ran: "
                           "install the same versions on the workers")


def cluster_threads(client) -> int:
    """Worker threads of the cluster now (at least 1)."""
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:
        return 1


def close(client) -> None:
    """Close the client (never raises)."""
    try:
        client.close(timeout=5)
    except Exception:
        pass


def run_chunks(client, func, items, chunks: list, todo: list, done, bar, *,
               retries: int) -> None:
    """Compute chunks ``todo`` on the cluster; call ``done(c, pairs)`` as each completes.

    Parameters
    ----------
    client : distributed.Client
        From :func:`connect`.
    func : callable
        The task (importable on the workers).
    items : sequence
        All items; chunk ``c`` is ``items[a:b]`` with ``(a, b) = chunks[c]``.
    chunks : list of (int, int)
        ``(start, stop)`` of every chunk.
    todo : list of int
        The chunks to compute.
    done : callable
        ``done(c, [(index, value), ...])``, called in this process.
    bar : rich.progress.Progress or None
        Progress bar to start and advance.
    retries : int
        Dask ``retries`` of each chunk task.

    Raises
    ------
    RunError
        A chunk killed ``allowed-failures`` workers, raised on the workers after
        ``retries`` retries, or the scheduler was lost.
    RuntimeError
        A task raised an exception other than IstlungError (a bug).
    """
    from distributed import KilledWorker, as_completed

    tag = uuid.uuid4().hex[:10]
    queue = deque(todo)
    futs: dict = {}
    ac = as_completed(loop=client.loop)
    threads = cluster_threads(client)
    checked = time.monotonic()

    def submit() -> None:
        c = queue.popleft()
        a, b = chunks[c]
        f = client.submit(_remote_chunk, func, [(i, items[i]) for i in range(a, b)],
                          key=f"istlung-chunk-{c}-{tag}", retries=retries, pure=False)
        futs[f] = c
        ac.add(f)

    while queue and len(futs) < 2 * threads:
        submit()
    if bar is not None:
        bar.start()
    try:
        for f in ac:
            c = futs.pop(f)
            status = f.status
            if status == "finished":
                out = f.result()
            elif status == "error":
                exc = f.exception()
                a, b = chunks[c]
                if isinstance(exc, KilledWorker):
                    raise RunError(f"chunk {c} (items {a}-{b - 1}) was running on every "
                                   "worker that died (the scheduler's allowed-failures "
                                   "limit): it crashes workers (out of memory?)") from None
                raise RunError(f"chunk {c} (items {a}-{b - 1}) failed on the cluster after "
                               f"{retries} retries: {_one_line(exc)}") from None
            else:
                raise RunError(f"lost the Dask scheduler (chunk {c} is {status}): the "
                               "completed chunks are kept") from None
            f.release()
            if out[0] == "bug":
                raise _bug_error(out[1], out[2])
            done(c, out[1])
            if bar is not None:
                bar.advance(0, chunks[c][1] - chunks[c][0])
            if time.monotonic() - checked > 2.0:
                threads, checked = cluster_threads(client), time.monotonic()
            while queue and len(futs) < 2 * threads:
                submit()
    except BaseException:
        try:
            client.cancel(list(futs))
        except Exception:
            pass
        raise
