"""The Dask backend on a real local cluster: same tables as the local pool, worker death survived.

The module fixture starts a scheduler and two single-thread workers on
127.0.0.1 (random free ports, no dashboards) as subprocesses with the
``dask`` command of the ``distributed`` package, and stops every process it
started in a finalizer, whether the tests pass or fail. No traffic leaves
127.0.0.1.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import _runner_tasks as T
import pandas as pd
import pytest
from typer.testing import CliRunner

from istlung.cli import app
from istlung.errors import RunError
from istlung.runner import run_tasks

HERE = Path(__file__).resolve().parent


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_workers(address: str, n: int, timeout: float = 60.0) -> None:
    from distributed import Client

    with Client(address, timeout=timeout, set_as_default=False) as client:
        client.wait_for_workers(n, timeout=timeout)


def _stop(procs: list) -> None:
    """SIGTERM each process group we started (workers first), SIGKILL what is left."""
    for p, _fh in reversed(procs):
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    for p, fh in reversed(procs):
        try:
            p.wait(timeout=5)  # a graceful stop takes well under 1 s
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=15)
        fh.close()


@pytest.fixture(scope="module")
def cluster(request, tmp_path_factory):
    """A Dask scheduler and two workers (1 thread each) on 127.0.0.1; stopped at the end."""
    work = tmp_path_factory.mktemp("dask-cluster")
    # the scheduler and workers unpickle the test tasks of _runner_tasks by reference
    path = os.pathsep.join(p for p in (str(HERE), os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, PYTHONPATH=path)
    procs: list = []
    request.addfinalizer(lambda: _stop(procs))  # registered before anything starts

    def start(log: str, *args: str) -> None:
        fh = open(work / log, "wb")
        p = subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=fh,
                             stderr=subprocess.STDOUT, env=env, cwd=work,
                             start_new_session=True)  # own group: the nanny and its worker
        procs.append((p, fh))

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    start("scheduler.log", "scheduler", "--host", "127.0.0.1", "--port", str(port),
          "--no-dashboard", "--idle-timeout", "600")
    for k in range(2):
        start(f"worker{k}.log", "worker", address, "--host", "127.0.0.1", "--nworkers", "1",
              "--nthreads", "1", "--no-dashboard", "--local-directory", str(work / f"w{k}"),
              "--death-timeout", "60")
    _wait_for_workers(address, 2)
    yield SimpleNamespace(address=address, procs=procs, logs=work)
    _stop(procs)
    assert all(p.poll() is not None for p, _ in procs), "a cluster process survived"


def test_morris_on_two_dask_workers_gives_the_local_tables_bit_for_bit(cluster, tmp_path):
    from istlung.studies.morris import morris_study

    kw = dict(trajectories=3, seed=4, progress=False)
    local = morris_study(**kw, n_workers=1, out=tmp_path / "local")
    dist = morris_study(**kw, scheduler=cluster.address, chunk_size=4, out=tmp_path / "dask")
    assert local.summary["runner"]["backend"] == "local"
    assert dist.summary["runner"] == dict(backend="dask", n_workers=2, chunk_size=4,
                                          n_chunks=8, chunks_loaded=0, chunks_computed=8)
    assert set(local.tables) == {"table2", "sensitivity", "runs", "failures"}
    for name, df in local.tables.items():
        pd.testing.assert_frame_equal(df, dist.tables[name], check_exact=True)
        for ext in ("csv", "parquet"):
            a = (tmp_path / "local" / f"{name}.{ext}").read_bytes()
            assert a == (tmp_path / "dask" / f"{name}.{ext}").read_bytes(), (name, ext)
    assert (dist.runs["status"] == "ok").all() and len(dist.runs) == 30


def test_a_worker_killed_mid_chunk_is_retried_and_the_run_completes(cluster, tmp_path):
    marker = tmp_path / "killed-pid"
    items = [(i, str(marker), os.getpid()) for i in range(16)]
    res = run_tasks(T.kill_own_worker_once, items, scheduler=cluster.address, chunk_size=2,
                    progress=False, store=tmp_path / "store")
    assert marker.is_file(), "no worker was killed: the test did not test the retry"
    killed = int(marker.read_text())
    assert [v["square"] for v in res.values] == [i * i for i in range(16)]
    assert res.n_failed == 0
    # chunk 2 holds items 4 and 5: item 4 was computed by the killed worker before item 5
    # killed it, and the whole chunk was recomputed by a live worker
    assert res.values[4]["pid"] != killed and res.values[5]["pid"] != killed
    # (which workers took the other chunks depends on the machine's load: a loaded
    # machine may leave them all to the surviving worker while the killed one restarts)
    log = [json.loads(line) for line in (tmp_path / "store" / "log.jsonl").read_text()
           .splitlines()]
    assert sorted(e["chunk"] for e in log if e["event"] == "chunk") == list(range(8))
    assert (tmp_path / "store" / "manifest.json").is_file()
    _wait_for_workers(cluster.address, 2)  # the nanny restarted it: whole again


def test_a_bug_on_a_worker_names_the_item(cluster):
    with pytest.raises(RuntimeError, match=r"item 3 raised an unexpected exception"):
        run_tasks(T.buggy, range(6), scheduler=cluster.address, chunk_size=2, progress=False)


def test_an_unreachable_scheduler_is_a_clear_error_within_10_s(tmp_path):
    out = tmp_path / "out"
    port = _free_port()  # bound and released: nothing listens there
    t0 = time.monotonic()
    res = CliRunner().invoke(app, ["morris", "--trajectories", "2", "--out", str(out),
                                   "--scheduler", f"tcp://127.0.0.1:{port}"])
    elapsed = time.monotonic() - t0
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: cannot reach the Dask scheduler")
    assert f"tcp://127.0.0.1:{port}" in lines[0]
    assert elapsed < 10.0, elapsed  # the required limit (connect timeout 5 s + start-up)
    assert not out.exists()  # nothing was stored, so nothing is left
    t0 = time.monotonic()
    with pytest.raises(RunError, match="cannot reach"):
        run_tasks(T.buggy, range(3), scheduler=f"tcp://127.0.0.1:{port}", connect_timeout=1.0,
                  progress=False)
    assert time.monotonic() - t0 < 5.0


@pytest.mark.parametrize("address", ["127.0.0.1:8786", "tcp://127.0.0.1", "tcp://h:0",
                                     "tcp://h:70000", "http://h:8786", "tcp://a b:1"])
def test_a_malformed_scheduler_address_is_refused(tmp_path, address):
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["regression", "--samples", "3", "--out", str(out),
                                   "--scheduler", address])
    assert res.exit_code == 2
    assert "tcp://HOST:PORT" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_workers_and_scheduler_together_are_refused(tmp_path):
    res = CliRunner().invoke(app, ["heterogeneity", "--per-group", "2", "--out",
                                   str(tmp_path / "o"), "--scheduler", "tcp://127.0.0.1:1",
                                   "--workers", "2"])
    assert res.exit_code == 2 and "give one of the two" in res.stderr


# ------------------------------------------------------------------ the local pool, same policy


def test_a_local_worker_killed_mid_chunk_is_replaced_and_the_run_completes(tmp_path):
    marker = tmp_path / "killed-pid"
    items = [(i, str(marker), os.getpid()) for i in range(16)]
    res = run_tasks(T.kill_own_worker_once, items, n_workers=2, chunk_size=2, progress=False,
                    store=tmp_path / "store")
    assert marker.is_file(), "no worker was killed: the test did not test the retry"
    assert [v["square"] for v in res.values] == [i * i for i in range(16)]
    assert res.n_failed == 0
    assert res.values[5]["pid"] != int(marker.read_text())
    log = [json.loads(line) for line in (tmp_path / "store" / "log.jsonl").read_text()
           .splitlines()]
    assert sorted(e["chunk"] for e in log if e["event"] == "chunk") == list(range(8))


def test_a_chunk_that_always_kills_its_worker_ends_the_run_with_a_clear_error(tmp_path):
    items = [(i, os.getpid()) for i in range(6)]
    with pytest.raises(RunError, match=r"died 2 times.*chunk\(s\) 1.*after 1 restart"):
        run_tasks(T.always_kill_own_worker, items, n_workers=2, chunk_size=1, retries=1,
                  progress=False, store=tmp_path / "store")
    stored = sorted(p.name for p in (tmp_path / "store").glob("chunk-*.parquet"))
    assert "chunk-000001.parquet" not in stored and "chunk-000000.parquet" in stored
    assert not (tmp_path / "store" / "manifest.json").exists()


def test_a_dask_client_executor_can_run_the_chunks_with_a_store(cluster, tmp_path):
    from distributed import Client

    with Client(cluster.address, timeout=30, set_as_default=False) as client:
        ex = client.get_executor(pure=False)
        res = run_tasks(T.square, range(20), executor=ex, chunk_size=3, progress=False,
                        store=tmp_path / "store")
        assert res.values == [i * i for i in range(20)] and res.n_chunks == 7
        assert ex.submit(T.square, 9).result() == 81  # the executor is left running
        with pytest.raises(RuntimeError, match="item 3 raised an unexpected exception"):
            run_tasks(T.buggy, range(6), executor=ex, chunk_size=2, progress=False)
    assert (tmp_path / "store" / "manifest.json").is_file()
