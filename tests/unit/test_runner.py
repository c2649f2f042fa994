"""The local runner: input order, determinism across workers and chunks, failures kept."""

from __future__ import annotations

import time

import numpy as np
import pytest

from istlung.errors import IstlungError
from istlung.runner import Failure, TaskResults, run_tasks

# --- tasks (top level, so the worker processes can unpickle them) -----------------------------


def square_slowly(i: int) -> tuple[int, int]:
    """Later items finish first: a pool that returned in completion order would be caught."""
    time.sleep(0.002 * ((7 * i) % 5))
    return i, i * i


def random_draw(item) -> float:
    """A seeded task: the result depends only on the item's own seed."""
    i, seed = item
    return float(np.random.default_rng(seed).normal() + i)


def sometimes_fails(i: int):
    if i % 5 == 1:
        raise IstlungError(f"item {i} is invalid: bad parameter")
    if i % 5 == 3:
        return Failure(f"analysis of {i} failed", "analysis")
    return i


def buggy(i: int) -> int:
    if i == 2:
        raise ZeroDivisionError("a bug")
    return i


# --- tests ------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_workers, chunk_size", [(1, None), (2, 1), (2, 3), (2, None)])
def test_results_come_back_in_input_order(n_workers, chunk_size):
    res = run_tasks(square_slowly, range(23), n_workers=n_workers, chunk_size=chunk_size,
                    progress=False)
    assert isinstance(res, TaskResults)
    assert res.values == [(i, i * i) for i in range(23)]
    assert res.n_failed == 0 and all(res.ok)


def test_deterministic_across_workers_and_chunk_sizes():
    items = [(i, [42, i]) for i in range(31)]
    ref = run_tasks(random_draw, items, n_workers=1, progress=False).values
    for n_workers, chunk in [(2, 1), (2, 4), (2, 7), (2, None), (1, 5)]:
        got = run_tasks(random_draw, items, n_workers=n_workers, chunk_size=chunk,
                        progress=False).values
        assert got == ref, (n_workers, chunk)
    # and the values really are random draws (not all equal)
    assert len(set(round(v - i, 12) for (i, _), v in zip(items, ref, strict=True))) > 25


@pytest.mark.parametrize("n_workers", [1, 2])
def test_failures_are_counted_not_raised(n_workers):
    res = run_tasks(sometimes_fails, range(20), n_workers=n_workers, chunk_size=3,
                    progress=False)
    assert res.n_failed == 8
    assert res.failure_counts() == {"invalid": 4, "analysis": 4}
    assert [i for i, _ in res.failures] == [1, 3, 6, 8, 11, 13, 16, 18]
    assert res.ok == [i % 5 not in (1, 3) for i in range(20)]
    assert res.values[0] == 0 and res.values[4] == 4
    assert isinstance(res.values[1], Failure) and not res.values[1]
    assert "bad parameter" in res.values[1].message
    assert res.failure_messages(1) == ["item 1: item 1 is invalid: bad parameter"]


def test_an_unexpected_exception_is_a_bug_and_names_the_item():
    with pytest.raises(RuntimeError, match="item 2 raised an unexpected exception"):
        run_tasks(buggy, range(5), n_workers=2, chunk_size=1, progress=False)
    with pytest.raises(RuntimeError, match="ZeroDivisionError"):
        run_tasks(buggy, range(5), n_workers=1, progress=False)


def test_empty_input_and_bad_arguments():
    res = run_tasks(square_slowly, [], progress=False)
    assert res.values == [] and res.n_failed == 0
    with pytest.raises(IstlungError, match="n_workers"):
        run_tasks(square_slowly, [1], n_workers=0)
    with pytest.raises(IstlungError, match="chunk_size"):
        run_tasks(square_slowly, [1], chunk_size=0)
    with pytest.raises(IstlungError, match="chunk_size = 2.5 is invalid: must be a whole"):
        run_tasks(square_slowly, [1], chunk_size=2.5)  # not truncated to 2


def test_the_study_task_records_invalid_subjects_and_analysis_failures():
    from istlung.studies._common import simulate_analyse

    good = dict(vd=0.15, va=2.5, vt=0.7, ti=2.0, rr=12.0, gamma=1.0, shunt=0.0,
                cardiac_output=5.0)
    items = [
        dict(subject=good, protocol=dict(period=180.0), analyses=[{"method": "tidal"}]),
        dict(subject=dict(good, vt=0.1), protocol=dict(period=180.0)),  # vt <= vd
        dict(subject=good, protocol=dict(period=180.0, duration=200.0),  # window too long
             analyses=[{"method": "tidal"}]),
    ]
    res = run_tasks(simulate_analyse, items, n_workers=2, chunk_size=1, progress=False)
    assert abs(res.values[0]["vd"] - 0.15) < 0.02
    assert isinstance(res.values[1], Failure) and res.values[1].kind == "invalid"
    assert "vt" in res.values[1].message
    assert isinstance(res.values[2], Failure) and res.values[2].kind == "analysis"
    assert res.failure_counts() == {"invalid": 1, "analysis": 1}


# --- a warm pool shared by several runs --------------------------------------------------------

_WARM = {"value": None}


def warm_mark() -> None:
    """Warm-up of the tests: leaves a mark in this process (inherited by forked workers)."""
    _WARM["value"] = "warm"


def pid_and_mark(i: int) -> tuple[int, int, str | None]:
    import os

    return i, os.getpid(), _WARM["value"]


def kill_worker_at_3(item) -> int:
    """Item ``(i, marker)``: item 3 SIGKILLs its worker the first time (the marker guards)."""
    import os
    import signal

    i, marker = item
    if i == 3:
        try:
            os.close(os.open(marker, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
        except FileExistsError:
            pass
        else:
            os.kill(os.getpid(), signal.SIGKILL)
    return i


def test_one_worker_pool_serves_several_runs_with_the_same_processes():
    import os
    import threading

    from istlung.runner import WorkerPool

    calls = []
    with WorkerPool(2, warm_up=lambda: calls.append(os.getpid()) or warm_mark()) as pool:
        assert calls == [] and pool.starts == 0  # nothing starts before a run needs it
        a = run_tasks(pid_and_mark, range(12), executor=pool, chunk_size=1, progress=False)
        b = run_tasks(pid_and_mark, range(12), executor=pool, chunk_size=5, progress=False)
        assert pool.starts == 1 and calls == [os.getpid()]  # warmed once, in this process
        assert a.n_workers == b.n_workers == 2 and a.backend == "local"
        method = pool.start_method
    assert method == ("fork" if threading.active_count() == 1 else "forkserver")
    pids_a = {p for _, p, _ in a.values}
    pids_b = {p for _, p, _ in b.values}
    # the same (at most 2) processes served both runs; a pool per run would make 4
    assert os.getpid() not in pids_a | pids_b and len(pids_a | pids_b) <= 2
    assert [i for i, _, _ in a.values] == [i for i, _, _ in b.values] == list(range(12))
    if method == "fork":  # forked workers inherit the warm-up (forkserver ones do not)
        assert {m for _, _, m in a.values} == {"warm"}
    plain = run_tasks(square_slowly, range(23), n_workers=2, chunk_size=3, progress=False)
    with WorkerPool(2) as pool:
        shared = run_tasks(square_slowly, range(23), executor=pool, progress=False)
    assert shared.values == plain.values


def test_a_worker_pool_of_one_runs_in_this_process_without_warm_up():
    import os

    from istlung.runner import WorkerPool

    calls = []
    with WorkerPool(1, warm_up=lambda: calls.append(os.getpid())) as pool:
        res = run_tasks(pid_and_mark, range(4), executor=pool, chunk_size=1, progress=False)
        assert pool.starts == 0 and calls == []  # no process started, nothing warmed
    assert {p for _, p, _ in res.values} == {os.getpid()}
    assert res.n_workers == 1 and res.backend == "local"


def test_a_worker_pool_of_one_reports_an_exception_through_its_future():
    from istlung.runner import WorkerPool

    with WorkerPool(1) as pool:
        fut = pool.submit(int, "not a number")  # raises ValueError in the call
        with pytest.raises(ValueError, match="not a number"):
            fut.result()
        assert pool.submit(int, "7").result() == 7


def test_a_worker_pool_replaces_a_dead_worker_and_keeps_serving(tmp_path):
    from istlung.runner import WorkerPool

    items = [(i, str(tmp_path / "killed")) for i in range(8)]
    with WorkerPool(2) as pool:
        res = run_tasks(kill_worker_at_3, items, executor=pool, chunk_size=1, progress=False)
        assert (tmp_path / "killed").exists(), "no worker was killed: the test tested nothing"
        assert res.values == list(range(8)) and pool.starts == 2
        again = run_tasks(square_slowly, range(5), executor=pool, progress=False)
        assert again.values == [(i, i * i) for i in range(5)] and pool.starts == 2


def test_a_pool_found_broken_when_a_chunk_is_submitted_loses_no_chunk():
    from concurrent.futures.process import BrokenProcessPool

    from istlung.runner import WorkerPool

    class BreaksOnce(WorkerPool):
        """Its third submit finds the pool broken, as a worker that just died leaves it."""

        calls = 0

        def submit(self, fn, /, *args, **kwargs):
            self.calls += 1
            if self.calls == 3:
                raise BrokenProcessPool("a worker died")
            return super().submit(fn, *args, **kwargs)

    with BreaksOnce(2) as pool:
        res = run_tasks(square_slowly, range(6), executor=pool, chunk_size=1, progress=False)
        assert pool.calls > 3 and pool.starts == 2  # the break was met, the pool restarted
    assert res.values == [(i, i * i) for i in range(6)]  # chunk 2 too


def test_any_executor_can_run_the_chunks_and_is_left_running():
    from concurrent.futures import ThreadPoolExecutor

    from istlung.runner import WorkerPool

    ref = run_tasks(sometimes_fails, range(20), n_workers=1, chunk_size=3, progress=False)
    with ThreadPoolExecutor(3) as ex:
        res = run_tasks(sometimes_fails, range(20), executor=ex, chunk_size=3, progress=False)
        assert ex.submit(int, "7").result() == 7  # not shut down by the run
    assert res.values == ref.values and res.n_workers == 3 and res.backend == "executor"
    assert res.failure_counts() == {"invalid": 4, "analysis": 4}
    with pytest.raises(RuntimeError, match="item 2 raised an unexpected exception"):
        with ThreadPoolExecutor(2) as ex:
            run_tasks(buggy, range(5), executor=ex, chunk_size=1, progress=False)
    with pytest.raises(IstlungError, match="without scheduler and n_workers"):
        with WorkerPool(2) as pool:
            run_tasks(square_slowly, [1], executor=pool, n_workers=2)
    with pytest.raises(IstlungError, match="executor = 'pool' is invalid"):
        run_tasks(square_slowly, [1], executor="pool")
    with pytest.raises(IstlungError, match="n_workers = 0"):
        WorkerPool(0)


def test_what_the_cluster_does_to_a_chunk_becomes_a_run_error_naming_it():
    from concurrent.futures import CancelledError

    from distributed import KilledWorker

    from istlung.errors import RunError
    from istlung.runner.dask_backend import chunk_failure

    killed = chunk_failure(KilledWorker("chunk", "worker", 3), 3, 10, 20, retries=2)
    assert isinstance(killed, RunError)
    assert "chunk 3 (items 10-19)" in str(killed) and "allowed-failures" in str(killed)
    assert "lost the Dask scheduler" in str(chunk_failure(CancelledError(), 3, 10, 20, 2))
    other = chunk_failure(ValueError("no such file"), 3, 10, 20, retries=2)
    assert "chunk 3 (items 10-19) failed on the cluster after 2 retries: ValueError: no such" \
           " file" in str(other)


def test_a_bug_stops_its_chunk_and_comes_back_as_a_value():
    from istlung.runner.results import _Bug, _run_chunk

    def task(x):
        if x == 2:
            raise ZeroDivisionError("a bug")
        if x == 1:
            raise IstlungError("bad item")
        return x

    assert _run_chunk(task, [(0, 0), (1, 1)]) == [(0, 0), (1, Failure("bad item", "invalid"))]
    bug = _run_chunk(task, [(5, 0), (6, 2), (7, 3)])
    assert isinstance(bug, _Bug) and bug.index == 6 and "ZeroDivisionError: a bug" in bug.text
    assert "task for item 6 raised an unexpected exception" in str(bug.error())


def doubled(x: int) -> int:
    return 2 * x


def test_meanwhile_runs_on_the_executor_or_here_and_here_when_the_workers_are_lost():
    import os
    import threading
    from concurrent.futures import CancelledError, Future, ThreadPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    from istlung.runner import WorkerPool
    from istlung.runner.local import meanwhile

    calls = []

    def counted(x):
        calls.append(threading.get_ident())
        return doubled(x)

    later = meanwhile(None, counted, 4)  # no executor: here, when asked, once
    assert calls == []
    assert later() == 8 and later() == 8 and calls == [threading.get_ident()]
    with ThreadPoolExecutor(1) as ex:
        calls.clear()
        assert meanwhile(ex, counted, 5)() == 10 and calls != [threading.get_ident()]
        with pytest.raises(ValueError, match="not a number"):  # the task's own error
            meanwhile(ex, int, "not a number")()
    with WorkerPool(2) as pool:  # another process
        assert meanwhile(pool, os.getpid)() != os.getpid()

    class Lost:
        """An executor whose task was cancelled (a pool restarted) or whose worker died."""

        def __init__(self, how):
            self.how = how

        def submit(self, fn, /, *args):
            fut = Future()
            if self.how == "broken at submit":
                raise BrokenProcessPool("a worker died since the last task")
            if self.how == "cancelled":
                fut.cancel()
            else:
                fut.set_exception(BrokenProcessPool("a worker died"))
            return fut

    for how in ("cancelled", "broken", "broken at submit"):
        calls.clear()
        assert meanwhile(Lost(how), counted, 6)() == 12 and calls == [threading.get_ident()]
    with pytest.raises(CancelledError):  # what is lost really is (the double checked)
        f = Future()
        f.cancel()
        f.result()


def test_a_worker_pool_keeps_frozen_what_its_process_froze_and_thaws_its_own_freeze():
    import subprocess
    import sys

    code = """
import gc, os
from istlung.runner import WorkerPool
frozen = gc.get_freeze_count()
with WorkerPool(2) as pool:
    pool.submit(os.getpid).result()
    thawed = gc.get_freeze_count()
gc.freeze()
before = gc.get_freeze_count()
keep = [[] for _ in range(1000)]  # tracked objects made after the freeze (the warm-up's)
with WorkerPool(2) as pool:
    pool.submit(os.getpid).result()
    kept = gc.get_freeze_count()
print(frozen, thawed, before > 0, kept >= before + 1000, pool.start_method)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.split()
    # a process that froze nothing gets nothing frozen by a pool (its freeze is for the fork)
    assert out[:2] == ["0", "0"]
    # one that froze its objects keeps them, and the pool's, frozen (the CLI's process)
    assert out[2:4] == ["True", "True"] and out[4] == "fork"
