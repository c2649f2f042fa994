"""The chunk store: exact encoding of task results, fingerprint, damaged files, manifest."""

from __future__ import annotations

import json
import math
import os
import pickle

import numpy as np
import pytest

from istlung.errors import IstlungError
from istlung.io.chunkfile import decode_values, encode_values
from istlung.runner import ChunkStore, Failure, run_tasks


def same(a, b) -> bool:
    """Equal, of the same type, NaN equal to NaN and -0.0 distinct from 0.0 (bit for bit)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return np.float64(a).tobytes() == np.float64(b).tobytes()
    if isinstance(a, dict):
        return list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


VALUES = [
    {"vd": 0.1 + 0.2, "elv": 3.0065658326087936, "n_breaths": 79, "warning": "", "ok": True},
    {"vd": math.nan, "elv": -0.0, "n_breaths": -(2**63), "warning": "drift ⚠", "ok": False},
    Failure("analysis failed: singular", "analysis"),
    [{"vd": 1.5, "n_breaths": 3}, Failure("bad window", "analysis")],  # several analyses
    {"mixed": 1, "none": None, "big": 2**70, "np": np.float64(2.5), "tup": (1, "a")},
    {"mixed": 1.0, "inf": math.inf, "5e-324": 5e-324},
    (3, 9), 7, None, [], "text", -0.0,
]


def test_encoding_gives_back_equal_values_of_the_same_types():
    table, pickled = encode_values(VALUES, start=40)
    # one row per result; the two parts of item 43 (a list of analyses) are two rows
    assert table.column("item").to_pylist() == [40, 41, 42, 43] + list(range(43, 52))
    assert table.column("part").to_pylist() == [-1, -1, -1, 0, 1] + [-1] * 8
    back = decode_values(table, pickled)
    for a, b in zip(VALUES, back, strict=True):
        assert same(a, b), (a, b)
    # the study columns are plain Parquet columns; only odd values are pickled
    assert str(table.schema.field(".vd").type) == "double"
    assert str(table.schema.field(".n_breaths").type) == "int64"
    assert str(table.schema.field(".warning").type) == "string"
    assert str(table.schema.field("#message").type) == "string"
    assert set(pickled) == {".mixed", ".big", ".np", ".tup"}


def test_the_study_task_returns_small_rows_not_signals():
    """Memory is bounded by the chunk: a run comes back as ~10 scalars, never a recording."""
    from istlung.studies._common import simulate_analyse

    item = dict(subject=dict(vd=0.15, va=2.5, vt=0.7, ti=2.0, rr=12.0, gamma=1.0, shunt=0.0,
                             cardiac_output=5.0),
                protocol=dict(period=180.0, duration=540.0), seed=[1, 0],
                analyses=[dict(method="tidal")])
    v = simulate_analyse(item)
    assert isinstance(v, dict)
    assert all(type(x) in (float, int, str) for x in v.values()), v
    assert len(pickle.dumps(v)) < 1000  # bytes; a 540 s, 100 Hz recording is ~1.7 MB
    table, pickled = encode_values([v, v])
    assert pickled == []


def square(i: int) -> dict:
    return {"i": i, "sq": float(i * i)}


def test_a_damaged_chunk_file_is_recomputed_and_stale_temp_files_removed(tmp_path):
    st = tmp_path / "s"
    ref = run_tasks(square, range(10), n_workers=1, chunk_size=3, store=st, progress=False)
    (st / "chunk-000001.parquet").write_bytes(b"garbage")
    (st / ".chunk-000002.parquet.k3x9_q.part").write_bytes(b"half a write")  # as atomic_path
    res = run_tasks(square, range(10), n_workers=1, store=st, resume=True, progress=False)
    assert res.chunks_computed == [1] and res.chunks_loaded == [0, 2, 3]
    assert res.values == ref.values
    assert not list(st.glob(".chunk-*"))
    log = [json.loads(x) for x in (st / "log.jsonl").read_text().splitlines()]
    assert any(e["event"] == "ignored" and e["chunk"] == 1 for e in log)


def square_unless_told(i: int) -> dict:
    if i == 2 and os.environ.get("ISTLUNG_TEST_FAIL_AT_2"):
        raise ZeroDivisionError("told to fail")
    return square(i)


def test_the_manifest_is_removed_while_chunks_are_missing(tmp_path, monkeypatch):
    st = tmp_path / "s"
    run_tasks(square_unless_told, range(6), n_workers=1, chunk_size=2, store=st,
              progress=False)
    man = json.loads((st / "manifest.json").read_text())
    assert man["complete"] and man["n_chunks"] == 3 and man["n_items"] == 6
    assert [c["file"] for c in man["chunks"]] == [f"chunk-00000{c}.parquet" for c in range(3)]
    (st / "chunk-000001.parquet").unlink()
    monkeypatch.setenv("ISTLUNG_TEST_FAIL_AT_2", "1")  # recomputing chunk 1 crashes
    with pytest.raises(RuntimeError, match="item 2"):
        run_tasks(square_unless_told, range(6), n_workers=1, store=st, resume=True,
                  progress=False)
    assert not (st / "manifest.json").exists()  # the folder no longer claims completion
    monkeypatch.delenv("ISTLUNG_TEST_FAIL_AT_2")
    res = run_tasks(square_unless_told, range(6), n_workers=1, store=st, resume=True,
                    progress=False)
    assert res.chunks_computed == [1] and (st / "manifest.json").is_file()
    with pytest.raises(IstlungError, match="runs differ.*task"):  # another task function
        run_tasks(square, range(6), n_workers=1, store=st, resume=True, progress=False)


def test_opening_checks_the_study_before_anything_is_computed(tmp_path):
    st = ChunkStore.open(tmp_path / "s", {"name": "morris", "seed": 1, "params": {"r": 4}})
    assert st.fingerprint["study"]["name"] == "morris"
    with pytest.raises(IstlungError, match="holds a 'morris' study, not 'regression'"):
        ChunkStore.open(tmp_path / "s", {"name": "regression", "seed": 1, "params": {"r": 4}})
    with pytest.raises(IstlungError, match=r"r = 4 in the folder, 5 in this run"):
        ChunkStore.open(tmp_path / "s", {"name": "morris", "seed": 1, "params": {"r": 5}})
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "chunk-000000.parquet").write_bytes(b"")
    with pytest.raises(IstlungError, match="no fingerprint.json"):
        ChunkStore.open(tmp_path / "t", {"name": "x"})


def test_a_store_has_one_writer_at_a_time(tmp_path):
    study = {"name": "x", "seed": 0}
    first = ChunkStore.open(tmp_path / "s", study)
    with pytest.raises(IstlungError, match=rf"in use by another running study \(process "
                                           rf"{os.getpid()} on "):
        ChunkStore.open(tmp_path / "s", study, resume=True)
    first.close()
    ChunkStore.open(tmp_path / "s", study, resume=True).close()


def test_items_without_a_deterministic_fingerprint_are_refused_before_any_run(tmp_path):
    calls = []
    with pytest.raises(IstlungError, match="item 1 cannot be stored in a chunk store"):
        run_tasks(calls.append, [1, object()], n_workers=1, store=tmp_path / "s",
                  progress=False)
    assert calls == [] and not list((tmp_path / "s").glob("chunk-*"))


def test_keys_identify_the_runs_in_the_store_instead_of_the_items(tmp_path):
    st = tmp_path / "s"
    keys = [f"run {i}" for i in range(4)]
    ref = run_tasks(square, range(4), n_workers=1, chunk_size=2, store=st, progress=False,
                    keys=keys)
    # other items under the same keys: the stored runs are theirs (nothing recomputed)
    res = run_tasks(square, range(10, 14), n_workers=1, store=st, resume=True,
                    progress=False, keys=keys)
    assert res.chunks_computed == [] and res.values == ref.values
    with pytest.raises(IstlungError, match="items_sha256"):
        run_tasks(square, range(4), n_workers=1, store=st, resume=True, progress=False)
    with pytest.raises(ValueError, match="3 keys for 4 items"):
        run_tasks(square, range(4), n_workers=1, store=st, resume=True, progress=False,
                  keys=keys[:3])
