"""The study engine on a toy study: files, summary, resume, refusals, clean-up on error."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pandas as pd
import pytest

from istlung.errors import IstlungError
from istlung.studies.engine import RunOptions, Study, StudyResult, run_study


def _square(item: dict) -> dict:
    return {"y": float(item["x"]) ** 2}


@dataclass
class ToyResult(StudyResult):
    table: pd.DataFrame


def toy_study(n: int, *, fail: bool = False, **run) -> ToyResult:
    """``y = x ** 2`` for ``x = 0 .. n-1``: a study of a few lines on the engine."""

    def tabulate(results) -> ToyResult:
        if fail:
            raise IstlungError("the toy study refuses its results")
        table = pd.DataFrame({"x": range(n), "y": [v["y"] for v in results.values]})
        return ToyResult(table=table, summary=dict(study="toy", n=n))

    def figure(result):
        from matplotlib.figure import Figure

        fig = Figure(figsize=(2, 2))
        fig.subplots().plot(result.table["x"], result.table["y"])
        return fig

    study = Study("toy", 0, dict(n=n), [{"x": i} for i in range(n)], tabulate,
                  {"toy.png": figure}, "toy", task=_square)
    return run_study(study, RunOptions(n_workers=1, progress=False, **run))


def test_a_study_writes_its_tables_summary_and_figure(tmp_path):
    out = tmp_path / "toy"
    res = toy_study(10, out=out, chunk_size=3)
    assert res.out == out
    assert res.table["y"].tolist() == [float(x * x) for x in range(10)]
    assert pd.read_parquet(out / "table.parquet")["y"].tolist() == res.table["y"].tolist()
    assert (out / "table.csv").is_file() and (out / "toy.png").read_bytes()[:4] == b"\x89PNG"
    s = json.loads((out / "summary.json").read_text())
    assert list(s)[:2] == ["study", "n"] and s["n"] == 10
    assert list(s)[2:] == ["failures_by_kind", "elapsed_s", "n_workers", "runner", "provenance"]
    assert s["failures_by_kind"] == {}
    assert s["runner"] == dict(backend="local", n_workers=1, chunk_size=3, n_chunks=4,
                               chunks_loaded=0, chunks_computed=4)
    assert s["provenance"]["seed"] == 0
    assert len(list((out / "chunks").glob("chunk-*.parquet"))) == 4


def test_without_a_folder_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = toy_study(4)
    assert res.out is None and res.summary["runner"]["n_chunks"] >= 1
    assert list(tmp_path.iterdir()) == []


def test_resume_reads_every_stored_chunk_and_gives_the_same_table(tmp_path):
    out = tmp_path / "toy"
    first = toy_study(10, out=out, chunk_size=3)
    again = toy_study(10, out=out, resume=True)
    assert again.summary["runner"]["chunks_loaded"] == 4
    assert again.summary["runner"]["chunks_computed"] == 0
    pd.testing.assert_frame_equal(first.table, again.table, check_exact=True)


def test_an_existing_folder_or_another_study_is_refused(tmp_path):
    out = tmp_path / "toy"
    toy_study(5, out=out)
    with pytest.raises(IstlungError, match="already exists"):
        toy_study(5, out=out)
    with pytest.raises(IstlungError, match="parameters differ"):
        toy_study(6, out=out, resume=True)
    with pytest.raises(IstlungError, match="exclude each other"):
        toy_study(5, out=out, resume=True, overwrite=True)


def test_options_are_checked_when_made_and_a_stray_chunks_folder_is_refused(tmp_path):
    out = tmp_path / "toy"
    (out / "chunks").mkdir(parents=True)
    with pytest.raises(IstlungError, match="already exists"):
        RunOptions(out=out)
    with pytest.raises(IstlungError, match="scheduler = 'nowhere' is invalid"):
        RunOptions(scheduler="nowhere")
    (out / "chunks" / "chunk-000000.parquet").write_bytes(b"")
    with pytest.raises(IstlungError, match="holds chunk files but no fingerprint.json"):
        toy_study(3, out=out, resume=True)
    assert [p.name for p in (out / "chunks").iterdir()] == ["chunk-000000.parquet"]
    (out / "chunks" / "chunk-000000.parquet").unlink()  # an empty chunks/: a study starts
    assert toy_study(3, out=out, resume=True).summary["runner"]["chunks_computed"] == 3


def test_overwrite_replaces_the_folder(tmp_path):
    out = tmp_path / "toy"
    out.mkdir()
    (out / "old.txt").write_text("old")
    toy_study(3, out=out, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["chunks", "summary.json", "table.csv",
                                                     "table.parquet", "toy.png"]
    assert [p.name for p in tmp_path.iterdir()] == ["toy"]  # no staging folder left


def test_a_study_error_removes_the_folder_it_created(tmp_path):
    out = tmp_path / "toy"
    with pytest.raises(IstlungError, match="refuses"):
        toy_study(4, out=out, fail=True)
    assert list(tmp_path.iterdir()) == []


def test_tables_are_the_dataframe_fields_renamed_by_file_names():
    @dataclass
    class Two(StudyResult):
        first: pd.DataFrame
        second: pd.DataFrame | None = None
        label: str = "not a table"
        FILE_NAMES = {"first": "table2"}

    df = pd.DataFrame({"x": [1]})
    assert list(Two(first=df, summary={}).tables) == ["table2"]  # None is no table
    both = Two(first=df, second=df, summary={}).tables
    assert list(both) == ["table2", "second"] and both["second"] is df
