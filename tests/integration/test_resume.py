"""Chunked, resumable studies: SIGKILL part way, resume, same tables; refusals say why."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import _runner_tasks as T
import pandas as pd
import pytest
from typer.testing import CliRunner

from istlung.cli import app
from istlung.errors import IstlungError, RunError
from istlung.io.outputs import write_table
from istlung.runner import run_tasks
from istlung.studies import engine

runner = CliRunner()
TABLES = ("table2", "sensitivity", "runs", "failures")


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_clean_error(res, *words):
    assert res.exit_code == 2, (res.exit_code, res.output)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


def log_events(store: Path) -> list[dict]:
    out = []
    for line in (store / "log.jsonl").read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:  # a line cut by SIGKILL (not expected: one write per line)
            pass
    return out


def snapshot(folder: Path) -> dict:
    """Identity of every file: inode, modification time [ns], SHA-256."""
    return {p.relative_to(folder): (p.stat().st_ino, p.stat().st_mtime_ns,
                                    hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_same_tables(a: Path, b: Path) -> None:
    for name in TABLES:
        pd.testing.assert_frame_equal(pd.read_parquet(a / f"{name}.parquet"),
                                      pd.read_parquet(b / f"{name}.parquet"), check_exact=True)
        assert (a / f"{name}.csv").read_bytes() == (b / f"{name}.csv").read_bytes(), name
        assert (a / f"{name}.parquet").read_bytes() == (b / f"{name}.parquet").read_bytes()


# ------------------------------------------------------------------------------ kill & resume


def _kill_when(cmd, ready, timeout: float, message: str, watch=None) -> None:
    """Run ``cmd`` and SIGKILL it as soon as ``ready()`` holds (within ``timeout`` s);
    ``watch(pid)`` is called while it runs and just before the kill."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and proc.poll() is None:
            if watch is not None:
                watch(proc.pid)
            if ready():
                break
            time.sleep(0.005)
        assert proc.poll() is None, message
        if watch is not None:
            watch(proc.pid)
        proc.send_signal(signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL


def test_a_study_killed_part_way_resumes_to_the_uninterrupted_tables(tmp_path):
    from istlung.studies.morris import morris_study

    traj, seed = 8, 3  # 80 runs in 27 chunks of 3 (about 50 ms each on one worker)
    # reference: uninterrupted, no chunk store, other workers and chunk size, in-process;
    # its tables written by the same writer as the study's
    ref = tmp_path / "ref"
    ref.mkdir()
    for name, df in morris_study(traj, seed, n_workers=2, chunk_size=7,
                                 progress=False).tables.items():
        write_table(df, ref, name)

    out = tmp_path / "out"
    store = out / "chunks"
    cmd = [sys.executable, "-m", "istlung.cli", "morris", "--trajectories", str(traj),
           "--seed", str(seed), "--out", str(out), "--workers", "1", "--chunk-size", "3"]
    _kill_when(cmd, lambda: store.is_dir() and len(list(store.glob("chunk-*.parquet"))) >= 4,
               60, "the study ended before it could be killed")
    done_before = sorted(int(p.stem.split("-")[1]) for p in store.glob("chunk-*.parquet"))
    assert 4 <= len(done_before) < 27, done_before  # part way: some chunks, not all
    assert not (store / "manifest.json").exists() and not (out / "summary.json").exists()
    first_run = {e["chunk"] for e in log_events(store) if e["event"] == "chunk"}
    first_ids = {e["run"] for e in log_events(store)}
    assert first_run <= set(done_before)  # the log lags the files by at most the kill
    before = {k: v for k, v in snapshot(store).items() if k.name.startswith("chunk-")}

    res = run("morris", "--trajectories", traj, "--seed", seed, "--out", out, "--resume",
              "--workers", 2)
    assert res.exit_code == 0, res.output
    # the chunks stored before the kill were read, not recomputed or rewritten
    after = snapshot(store)
    for k, v in before.items():
        assert after[k] == v, k
    computed = sorted(e["chunk"] for e in log_events(store)
                      if e["event"] == "chunk" and e["run"] not in first_ids)
    assert computed == sorted(set(range(27)) - set(done_before))  # each missing chunk once
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runner"]["chunks_loaded"] == len(done_before)
    assert summary["runner"]["chunks_computed"] == 27 - len(done_before)
    assert json.loads((store / "manifest.json").read_text())["n_chunks"] == 27
    assert_same_tables(out, ref)


def test_no_stored_item_is_computed_again(tmp_path):
    """Count every call of the task across an aborted run and its resumption."""
    log, marker, store = tmp_path / "calls.txt", tmp_path / "crash", tmp_path / "store"
    marker.touch()
    items = [(i, str(log), str(marker)) for i in range(20)]
    fp = {"name": "count", "seed": 0}
    with pytest.raises(RuntimeError, match="item 13"):
        run_tasks(T.count_calls, items, chunk_size=4, n_workers=1, store=store, fingerprint=fp,
                  progress=False)
    assert sorted(p.name for p in store.glob("chunk-*")) == [
        "chunk-000000.parquet", "chunk-000001.parquet", "chunk-000002.parquet"]
    marker.unlink()
    res = run_tasks(T.count_calls, items, chunk_size=4, n_workers=2, store=store,
                    fingerprint=fp, resume=True, progress=False)
    assert res.chunks_loaded == [0, 1, 2] and res.chunks_computed == [3, 4]
    assert [v["i"] for v in res.values] == list(range(20))
    calls = [int(x) for x in log.read_text().split()]
    counts = {i: calls.count(i) for i in range(20)}
    # items of stored chunks: once; chunk 3 (12-15) was cut at 13, so 12 and 13 ran twice
    assert counts == {i: (2 if i in (12, 13) else 1) for i in range(20)}
    again = run_tasks(T.count_calls, items, n_workers=1, store=store, fingerprint=fp,
                      resume=True, progress=False)  # complete: nothing computed
    assert again.chunks_computed == [] and again.chunk_size == 4  # the stored chunk size
    assert again.values == res.values and len(log.read_text().split()) == len(calls)


def test_a_store_without_resume_is_refused(tmp_path):
    items = [(i, str(tmp_path / "log"), str(tmp_path / "none")) for i in range(5)]
    run_tasks(T.count_calls, items, n_workers=1, store=tmp_path / "s", progress=False)
    with pytest.raises(IstlungError, match="already holds 5 chunk"):
        run_tasks(T.count_calls, items, n_workers=1, store=tmp_path / "s", progress=False)
    with pytest.raises(IstlungError, match="chunk_size = 1 in the folder, 2 in this run"):
        run_tasks(T.count_calls, items, n_workers=1, store=tmp_path / "s", chunk_size=2,
                  resume=True, progress=False)
    with pytest.raises(IstlungError, match="items_sha256.*different runs"):
        run_tasks(T.count_calls, items[::-1], n_workers=1, store=tmp_path / "s", resume=True,
                  progress=False)


_TAGGED = """
import hashlib, json, pickle, sys
import numpy as np
sys.path.insert(0, sys.argv[2])
import _runner_tasks as T
from istlung.runner import run_tasks
items = [(i, {f"tag{k}" for k in range(i + 3)}, np.arange(i, dtype=float)) for i in range(6)]
res = run_tasks(T.tag_count, items, n_workers=1, chunk_size=2, store=sys.argv[1],
                resume=True, progress=False)
print(json.dumps([res.chunks_loaded, res.chunks_computed, [v["n"] for v in res.values],
                  hashlib.sha256(pickle.dumps(items)).hexdigest()]))
"""


def test_items_json_cannot_hold_are_recognised_by_another_process(tmp_path):
    """Such items (a set, an array) are fingerprinted with dask's tokenize: a store
    written by a process of another hash seed (another set order) resumes."""
    store = tmp_path / "store"

    def run_with_seed(seed: str) -> list:
        out = subprocess.run([sys.executable, "-c", _TAGGED, str(store),
                              str(Path(T.__file__).parent)], capture_output=True, text=True,
                             env=dict(os.environ, PYTHONHASHSEED=seed), check=True,
                             timeout=300)
        return json.loads(out.stdout.strip().splitlines()[-1])

    first, second = run_with_seed("1"), run_with_seed("2")
    assert first[3] != second[3], "the sets pickle alike: the test would test nothing"
    assert first[:2] == [[], [0, 1, 2]] and second[:2] == [[0, 1, 2], []]
    assert first[2] == second[2] == [i + 3 + i * (i - 1) // 2 for i in range(6)]
    import numpy as np

    other = [(i, {f"tag{k}" for k in range(i + 3)} | ({"new"} if i == 4 else set()),
              np.arange(i, dtype=float)) for i in range(6)]
    with pytest.raises(IstlungError, match="items_sha256.*different runs"):
        run_tasks(T.tag_count, other, n_workers=1, store=store, resume=True, progress=False)


# ------------------------------------------------------------------------------ refusals


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("resume") / "morris2"
    res = run("morris", "--trajectories", 2, "--seed", 1, "--out", out, "--workers", 1)
    assert res.exit_code == 0, res.output
    return out


@pytest.mark.parametrize("args, words", [
    (("regression", "--samples", 3), ("holds a 'morris' study, not 'regression'",)),
    (("morris", "--trajectories", 3), ("parameters differ", "trajectories = 2 in the folder, "
                                                            "3 in this run")),
    (("morris", "--trajectories", 2, "--seed", 9), ("seed 1", "this run uses 9")),
    (("morris", "--trajectories", 2, "--method", "sinusoid"), ("method = 'tidal' in the "
                                                               "folder, 'sinusoid'",)),
])
def test_resuming_a_different_study_or_parameters_is_refused(finished, args, words):
    before = snapshot(finished)
    res = run(*args, "--out", finished, "--resume")
    assert_clean_error(res, "cannot resume", *words)
    assert snapshot(finished) == before  # untouched


def test_resuming_a_folder_of_another_version_is_refused(finished, tmp_path):
    import shutil

    out = tmp_path / "old"
    shutil.copytree(finished, out)
    fp_file = out / "chunks" / "fingerprint.json"
    fp = json.loads(fp_file.read_text())
    fp["versions"]["istlung"] = "0.0.1"
    fp_file.write_text(json.dumps(fp))
    before = snapshot(out)
    res = run("morris", "--trajectories", 2, "--seed", 1, "--out", out, "--resume")
    assert_clean_error(res, "other package versions", "istlung = '0.0.1' in the folder")
    assert snapshot(out) == before


def test_resuming_a_finished_study_recomputes_nothing(finished, tmp_path):
    import shutil

    out = tmp_path / "again"
    shutil.copytree(finished, out)
    chunks = {k: v for k, v in snapshot(out / "chunks").items() if k.name.startswith("chunk-")}
    res = run("morris", "--trajectories", 2, "--seed", 1, "--out", out, "--resume",
              "--workers", 2)
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runner"]["chunks_computed"] == 0
    assert summary["runner"]["chunks_loaded"] == summary["runner"]["n_chunks"] > 1
    assert {k: v for k, v in snapshot(out / "chunks").items() if k in chunks} == chunks
    assert_same_tables(out, finished)


def test_resume_needs_a_study_folder_and_excludes_overwrite(tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("not a study")
    res = run("morris", "--trajectories", 2, "--out", other, "--resume")
    assert_clean_error(res, "holds no istlung study", "chunks/fingerprint.json")
    assert sorted(p.name for p in other.iterdir()) == ["keep.txt"]
    res = run("morris", "--trajectories", 2, "--out", other, "--resume", "--overwrite")
    assert_clean_error(res, "--resume and --overwrite exclude each other")
    res = run("morris", "--trajectories", 2, "--out", other)
    assert_clean_error(res, "already exists", "--resume", "--overwrite")


def test_resume_of_a_missing_folder_starts_the_study(tmp_path):
    out = tmp_path / "new"
    res = run("regression", "--samples", 3, "--out", out, "--resume", "--workers", 1)
    assert res.exit_code == 0, res.output
    assert (out / "summary.json").is_file() and (out / "chunks" / "manifest.json").is_file()


# ------------------------------------------------------------------------------ folder rules


@pytest.mark.parametrize("exc, kept", [
    (IstlungError("too few successful runs"), False),  # a study error: nothing worth keeping
    (RunError("lost the Dask scheduler"), True),       # the cluster failed: keep for --resume
    (KeyboardInterrupt(), True),
])
def test_a_failed_study_keeps_its_folder_only_when_resumable(tmp_path, exc, kept):
    out = tmp_path / "study"
    fp = engine.fingerprint("unit", 0)
    with pytest.raises(type(exc)) as info:
        with engine.study_output(out, fingerprint=fp) as folder:
            run_tasks(T.buggy, range(3), n_workers=1, progress=False,
                      store=folder.store)  # stores chunks 0..
            raise exc
    assert out.exists() == kept
    if kept:
        assert not list(out.glob(".final-*"))  # the half-written outputs are gone
        assert list((out / "chunks").glob("chunk-*.parquet"))
    if isinstance(exc, RunError):
        assert "run the same command with --resume" in str(info.value)


def test_a_failed_study_without_stored_chunks_leaves_nothing(tmp_path):
    out = tmp_path / "study"
    with pytest.raises(RunError):
        with engine.study_output(out, fingerprint=engine.fingerprint("unit", 0)):
            raise RunError("cannot reach the Dask scheduler")
    assert not out.exists()


def test_the_summary_is_written_last(tmp_path, monkeypatch):
    """Outputs go to a hidden folder first; summary.json is moved in after the tables."""
    moved = []
    real = os.replace

    def spy(a, b):
        moved.append(Path(b).name)
        return real(a, b)

    out = tmp_path / "study"
    with engine.study_output(out, fingerprint=engine.fingerprint("unit", 0)) as folder:
        for name in ("summary.json", "a.csv", "z.csv"):
            (folder.final / name).write_text(name)
        monkeypatch.setattr(os, "replace", spy)
    assert moved == ["a.csv", "z.csv", "summary.json"]
    assert sorted(p.name for p in out.iterdir()) == ["a.csv", "chunks", "summary.json", "z.csv"]


def test_resuming_compare_after_a_recording_changed_is_refused(tmp_path):
    import shutil

    repo = Path(__file__).resolve().parents[2]
    data = tmp_path / "data"
    shutil.copytree(repo / "examples" / "compare", data)
    out = tmp_path / "cmp"
    res = run("compare", data / "manifest.csv", "--out", out, "--workers", 2)
    assert res.exit_code == 0, res.output
    assert run("compare", data / "manifest.csv", "--out", out, "--resume").exit_code == 0
    rec = sorted((data / "data").glob("*.parquet"))[0]
    rec.write_bytes(rec.read_bytes() + b"\0")  # one byte more: not the analysed recording
    res = run("compare", data / "manifest.csv", "--out", out, "--resume")
    assert_clean_error(res, "cannot resume", "inputs_sha256")


def test_a_compare_study_moved_with_its_recordings_resumes(tmp_path):
    """What ``reproduce --overwrite`` does to its compare sub-study: built in a staging
    folder, renamed into place, then continued there; the stored runs must still match."""
    import shutil

    repo = Path(__file__).resolve().parents[2]
    first = tmp_path / "first"
    shutil.copytree(repo / "examples" / "compare", first / "compare-data")
    res = run("compare", first / "compare-data" / "manifest.csv", "--out", first / "compare",
              "--workers", 1)
    assert res.exit_code == 0, res.output
    moved = tmp_path / "moved"
    first.rename(moved)
    res = run("compare", moved / "compare-data" / "manifest.csv", "--out", moved / "compare",
              "--resume")
    assert res.exit_code == 0, res.output
    summary = json.loads((moved / "compare" / "summary.json").read_text())
    assert summary["runner"]["chunks_computed"] == 0  # every run read from the store
    assert summary["runner"]["chunks_loaded"] == summary["runner"]["n_chunks"] > 0


@pytest.mark.slow
def test_reproduce_overwritten_then_resumed_recomputes_nothing(tmp_path):
    """--overwrite builds the folder beside DIR and renames it: the sub-studies' stored
    runs (compare: its manifest and recordings) must still be recognised in DIR."""
    out = tmp_path / "D"
    for flag in (None, "--overwrite", "--resume"):
        res = run("reproduce", "--quick", "--out", out, "--workers", 2,
                  *([flag] if flag else []))
        assert res.exit_code == 0, (flag, res.output)
    for name in ("morris", "regression", "heterogeneity", "compare"):
        summary = json.loads((out / name / "summary.json").read_text())
        assert summary["runner"]["chunks_computed"] == 0, name


def _children(pid: int) -> set[int]:
    """Process ids of the children of ``pid`` (Linux /proc; empty elsewhere)."""
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return set()
    return {int(c) for c in text.split()}


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def test_reproduce_killed_in_a_later_stage_resumes_to_the_uninterrupted_tables(tmp_path):
    """One worker pool serves every stage: SIGKILL mid-stage, its workers go, --resume completes."""
    from istlung.studies.reproduce import reproduce

    ref = tmp_path / "ref"
    reproduce(ref, quick=True, seed=2, n_workers=2, progress=False)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "istlung.cli", "reproduce", "--quick", "--seed", "2",
           "--out", str(out), "--workers", "2"]
    workers: set[int] = set()
    # killed once Morris is finished and the regression stage is under way
    _kill_when(cmd, lambda: next((out / "regression" / "chunks").glob("chunk-*.parquet"),
                                 None) is not None,
               120, "reproduce ended before it could be killed",
               watch=lambda pid: workers.update(_children(pid)))
    assert (out / "morris" / "summary.json").is_file()
    assert not (out / "provenance.json").exists()
    if Path("/proc").is_dir():
        assert len(workers) >= 2, workers  # the pool's processes were seen
        deadline = time.monotonic() + 30
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(p) for p in workers), "a worker outlived the killed study"
    res = run("reproduce", "--quick", "--seed", 2, "--out", out, "--resume", "--workers", 2)
    assert res.exit_code == 0, res.output
    tables = sorted(p.relative_to(ref) for p in ref.rglob("*")
                    if p.suffix in (".csv", ".parquet", ".md") and "chunks" not in p.parts)
    assert len(tables) > 40
    for t in tables:
        assert (out / t).read_bytes() == (ref / t).read_bytes(), t
