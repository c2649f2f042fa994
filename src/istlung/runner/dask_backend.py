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
  pool), submitted through ``client.get_executor()`` by the same loop that
  feeds the local pool (:class:`ClusterPool`), so the per-task overhead (a
  few ms) stays small against the compute (about 17 ms per
  simulate-and-analyse run, 64 runs per chunk by default).
  At most two chunks per worker thread are in flight, so neither the client
  nor the scheduler holds the whole study; results come back as they
  complete and are written to the chunk store by the client.
* **Worker death.** When a worker dies mid-chunk the scheduler reschedules
  that chunk on another worker; after ``distributed.scheduler.allowed-failures``
  deaths (default 3) it gives up on the chunk, and so does the run, with a
  :class:`~istlung.errors.RunError` (stored chunks are kept). ``retries``
  re-runs a chunk that failed on a worker; a bug inside the study task comes
  back as a value and is not retried: it is reported at once, naming the item.
* **Timeouts.** The scheduler must answer within ``timeout`` seconds, and at
  least one worker must be connected within 6 ``timeout``; otherwise a
  :class:`~istlung.errors.RunError` says so instead of waiting forever.
"""

from __future__ import annotations

import time

from istlung.errors import IstlungError, RunError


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


class ClusterPool:
    """The cluster as the runner's pool: ``client.get_executor()`` and its worker threads.

    Parameters
    ----------
    client : distributed.Client
        From :func:`connect`.
    retries : int
        Dask ``retries`` of each chunk task.
    """

    replaceable = False

    def __init__(self, client, retries: int) -> None:
        self._client = client
        self._executor = client.get_executor(retries=retries, pure=False)
        self._retries = retries
        self._threads, self._checked = cluster_threads(client), time.monotonic()

    @property
    def n_workers(self) -> int:
        """Worker threads of the cluster (asked again every 2 s: workers come and go)."""
        if time.monotonic() - self._checked > 2.0:
            self._threads, self._checked = cluster_threads(self._client), time.monotonic()
        return self._threads

    def executor(self):
        return self._executor

    def failure(self, exc: BaseException, c: int, a: int, b: int) -> RunError:
        """The error of a run whose chunk ``c`` (items ``a:b``) the cluster failed."""
        from concurrent.futures import CancelledError

        from distributed import KilledWorker

        if isinstance(exc, KilledWorker):
            return RunError(f"chunk {c} (items {a}-{b - 1}) was running on every worker that "
                            "died (the scheduler's allowed-failures limit): it crashes "
                            "workers (out of memory?)")
        if isinstance(exc, CancelledError):
            return RunError(f"lost the Dask scheduler (chunk {c} was cancelled): the "
                            "completed chunks are kept")
        return RunError(f"chunk {c} (items {a}-{b - 1}) failed on the cluster after "
                        f"{self._retries} retries: {_one_line(exc)}")

    def discard(self) -> None:
        pass

    def __enter__(self) -> ClusterPool:
        return self

    def __exit__(self, *exc) -> None:
        self._executor.shutdown(wait=False)
