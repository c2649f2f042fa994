"""The atomic writes of istlung.io._atomic: files, bytes, folders, a folder's files."""

from __future__ import annotations

import os
import stat

import pytest

from istlung.errors import IstlungError
from istlung.io import _atomic as A


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_write_bytes_gives_the_usual_permissions_and_fsyncs(tmp_path, monkeypatch):
    out = tmp_path / "chunk-000.parquet"
    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.fstat(fd).st_size), real(fd)))
    A.write_bytes(out, b"abc")
    assert out.read_bytes() == b"abc" and synced == [3]
    # as open() would create it: read-write for all the umask leaves (mkstemp makes 0600)
    assert _mode(out) == 0o666 & ~_umask()


def test_an_interrupted_write_keeps_the_old_file_and_leaves_no_part(tmp_path, monkeypatch):
    out = tmp_path / "manifest.json"
    A.write_bytes(out, b"old")

    def crash(fd):
        raise OSError("disk gone")

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(OSError, match="disk gone"):
        A.write_bytes(out, b"new")
    assert out.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json"]


def test_remove_parts_removes_only_the_parts_of_the_files_named(tmp_path):
    for name in (".chunk-000.parquet.x1y2.part", ".fingerprint.json.ab.part",
                 "chunk-001.parquet", ".chunk-002.parquet.keep"):
        (tmp_path / name).write_text("x")
    A.remove_parts(tmp_path, "chunk-*")
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        ".chunk-002.parquet.keep", ".fingerprint.json.ab.part", "chunk-001.parquet"]


def test_a_staged_folder_replaces_the_old_one_only_on_success(tmp_path):
    out = tmp_path / "study"
    out.mkdir()
    (out / "old.csv").write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with A.staged_folder(out) as tmp:
            (tmp / "new.csv").write_text("new")
            raise KeyboardInterrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study"]
    assert sorted(p.name for p in out.iterdir()) == ["old.csv"]
    with A.staged_folder(out) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".study.tmp-")
        (tmp / "new.csv").write_text("new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study"]
    assert sorted(p.name for p in out.iterdir()) == ["new.csv"]
    assert _mode(out) == 0o777 & ~_umask()  # as mkdir would make it (mkdtemp makes 0700)


def test_a_staged_folder_that_cannot_be_created_says_so(tmp_path):
    parent = tmp_path / "file"
    parent.write_text("not a folder")
    with pytest.raises(IstlungError, match="cannot create"):
        with A.staged_folder(parent / "study"):
            pass


def test_published_files_come_last_when_named_and_vanish_on_failure(tmp_path, monkeypatch):
    (tmp_path / ".final-killed").mkdir()  # left by a killed run
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "stale").write_text("x")
    with pytest.raises(RuntimeError):
        with A.published_files(tmp_path, last=("summary.json",)) as final:
            (final / "a.csv").write_text("a")
            raise RuntimeError("the study failed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]
    moved = []
    real = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (moved.append(os.path.basename(b)),
                                                     real(a, b)))
    with A.published_files(tmp_path, last=("summary.json",)) as final:
        assert _mode(final) == 0o777 & ~_umask()
        for name in ("summary.json", "b.csv", "a.csv"):
            (final / name).write_text(name)
        (final / "sub").mkdir()
    assert moved == ["a.csv", "b.csv", "sub", "summary.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.csv", "sub",
                                                          "summary.json"]
    assert not list((tmp_path / "sub").iterdir())  # the folder replaced, not merged
