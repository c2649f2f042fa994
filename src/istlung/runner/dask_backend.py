"""The Dask backend of :func:`~istlung.runner.run_tasks`: chunks on a distributed cluster.

Start the cluster with ``dask scheduler --port 8786`` and ``dask worker
tcp://HEAD:8786 --nthreads 1`` and give ``scheduler="tcp://HEAD:8786"``. Connecting
checks that the scheduler answers within ``timeout`` s, that a worker joins within 6
``timeout`` and that every worker runs the client's versions (a result must not
depend on where its chunk ran); the chunks then go through ``client.get_executor()``
(docs/studies.md, "On a Dask cluster" and "When things fail").
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable
from concurrent.futures import CancelledError
from functools import partial

from istlung._version import versions
from istlung.errors import RunError
from istlung.runner.results import chunk_error, described


def _unreachable(address: str, timeout: float, exc: BaseException) -> RunError:
    return RunError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s "
                    f"({described(exc)}): start it with `dask scheduler` and check the "
                    "host, the port and the firewall")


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
    try:
        _check_cluster(client, address, timeout)
    except BaseException:
        close(client)
        raise
    return client


def _probe(address: str, timeout: float) -> None:
    """Wait (``timeout`` s) for a TCP listener: a failed Client would leave a thread behind."""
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


def threads(client) -> Callable[[], int]:
    """Calling it: the cluster's worker threads (at least 1), asked again every 2 s."""
    last = [-math.inf, 1]

    def now() -> int:
        if time.monotonic() - last[0] > 2.0:  # workers come and go
            try:
                last[1] = max(1, sum(client.nthreads().values()))
            except Exception:
                last[1] = 1
            last[0] = time.monotonic()
        return last[1]

    return now


def executor(address: str, timeout: float, retries: int, stack) -> tuple:
    """The executor of a cluster (closed by ``stack``), its thread count and chunk errors."""
    client = connect(address, timeout)
    stack.callback(close, client)
    ex = client.get_executor(retries=retries, pure=False)
    stack.callback(ex.shutdown, wait=False)
    return ex, threads(client), partial(chunk_failure, retries=retries)


def close(client) -> None:
    """Close the client (never raises)."""
    try:
        client.close(timeout=5)
    except Exception:
        pass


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
