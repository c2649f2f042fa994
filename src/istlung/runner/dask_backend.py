"""The Dask backend of :func:`~istlung.runner.run_tasks`: chunks on a distributed cluster.

Connecting checks that the scheduler answers, that a worker joins and that every worker
runs the client's versions; the chunks then go through ``client.get_executor()``
(starting a cluster: docs/studies.md, "On a Dask cluster" and "When things fail").
"""

from __future__ import annotations

import contextlib
import socket
import time
from concurrent.futures import CancelledError
from functools import partial

from istlung._version import versions
from istlung.errors import RunError, described
from istlung.runner.results import chunk_error


def executor(address: str, timeout: float, retries: int, stack) -> tuple:
    """The executor of the Dask cluster at ``address``, once it has a suitable worker.

    Parameters
    ----------
    address : str
        ``tcp://HOST:PORT`` of the scheduler.
    timeout : float, [s]
        Connection timeout; the first worker may take 6 times as long.
    retries : int
        Retries of each chunk task.
    stack : contextlib.ExitStack
        Closes the executor and the client.

    Returns
    -------
    executor, callable, callable
        The ``client.get_executor()``; the cluster's worker threads now (a call); the
        error of a chunk the cluster failed (:func:`chunk_failure`).

    Raises
    ------
    RunError
        The scheduler does not answer within ``timeout``, it has no worker,
        or a worker cannot run istlung tasks or runs other versions.
    """
    from distributed import Client

    _probe(address, timeout)
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except Exception as exc:
        raise _unreachable(address, timeout, exc) from None
    stack.callback(_close, client)
    _check_cluster(client, address, timeout)
    ex = client.get_executor(retries=retries, pure=False)
    stack.callback(ex.shutdown, wait=False)
    return ex, partial(_threads, client), partial(chunk_failure, retries=retries)


def _unreachable(address: str, timeout: float, exc: BaseException) -> RunError:
    return RunError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s "
                    f"({described(exc)}): start it with `dask scheduler` and check the "
                    "host, the port and the firewall")


def _probe(address: str, timeout: float) -> None:
    """Wait (``timeout`` s) for a TCP listener: a failed Client would leave a thread behind
    (and a later local pool would then not fork)."""
    host, _, port = address.split("://", 1)[1].rpartition(":")
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host.strip("[]"), int(port)),
                                          timeout=max(0.05, deadline - time.monotonic())):
                return
        except OSError as exc:
            if time.monotonic() + 0.2 >= deadline:
                raise _unreachable(address, timeout, exc) from None
        time.sleep(0.2)


def _check_cluster(client, address: str, timeout: float) -> None:
    wait = 6.0 * timeout
    try:
        client.wait_for_workers(1, timeout=wait)
    except Exception:
        raise RunError(f"the Dask scheduler at {address} has no worker after {wait:g} s: "
                       f"start workers with `dask worker {address}`") from None
    try:
        found = client.run(versions)
    except Exception as exc:
        raise RunError(f"a Dask worker of {address} cannot run istlung tasks "
                       f"({described(exc)}): install this istlung in the workers' "
                       "environment") from None
    mine = versions()
    for worker, theirs in sorted(found.items()):
        diff = [f"{k} {theirs.get(k)} (here {v})" for k, v in mine.items()
                if theirs.get(k) != v]
        if diff:
            raise RunError(f"Dask worker {worker} runs other versions than this client: "
                           f"{', '.join(diff)}; results would depend on where a chunk ran: "
                           "install the same versions on the workers")


def _threads(client) -> int:
    try:  # workers come and go
        return max(1, sum(client.nthreads().values()))
    except Exception:  # a lost scheduler: the chunks in flight say so
        return 1


def _close(client) -> None:
    with contextlib.suppress(Exception):
        client.close(timeout=5)


def chunk_failure(exc: BaseException, c: int, a: int, b: int, retries: int) -> RunError:
    """The error of a run whose chunk ``c`` (items ``a:b``) the cluster failed."""
    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        return RunError(f"chunk {c} (items {a}-{b - 1}) was running on every worker that "
                        "died (the scheduler's allowed-failures limit): it crashes "
                        "workers (out of memory?)")
    if isinstance(exc, CancelledError):
        return RunError(f"lost the Dask scheduler (chunk {c} was cancelled): the "
                        "completed chunks are kept")
    return chunk_error(exc, c, a, b, f"on the cluster after {retries} retries")
