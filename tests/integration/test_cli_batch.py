"""Command line: batch analysis (several files, --out) and --trend."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import istlung
from istlung.analysis.batch import BATCH_COLUMNS, analyse_files, write_table
from istlung.cli import app

runner = CliRunner()
PERIOD = 60.0


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Two good recordings (different subjects) and one malformed file."""
    d = tmp_path_factory.mktemp("batch")
    paths = {}
    for name, subject, seed in (("first", "normal", 1), ("second", "emphysema", 2)):
        proto = istlung.Protocol(period=PERIOD, duration=300.0, fs=25.0, noise_f=0.0003)
        paths[name] = d / f"{name}.csv"
        istlung.simulate(subject, proto, seed=seed, truth=False).to_csv(paths[name])
    paths["bad"] = d / "bad.csv"
    paths["bad"].write_text("time,pressure\n0,1\n0.04,2\n", encoding="utf-8")
    return paths


def _analyse(path):
    return istlung.analyse(path, PERIOD, method="tidal")


def test_batch_one_bad_file(files, tmp_path):
    out = tmp_path / "results.csv"
    args = [str(files["first"]), str(files["bad"]), str(files["second"])]
    r = runner.invoke(app, ["analyze", *args, "--period", "60", "--method", "tidal",
                            "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith(f"error: {files['bad']}: ")
    df = pd.read_csv(out, keep_default_na=False, na_values=[""])
    assert list(df.columns) == list(BATCH_COLUMNS)
    assert df["file"].tolist() == args
    bad = df.iloc[1]
    assert bad["quality"] == "failed" and "column" in bad["error"]
    assert np.isnan(bad["vd_l"])
    for k in (0, 2):
        res = _analyse(args[k])
        row = df.iloc[k]
        assert row["quality"] == res.quality and row["method"] == "tidal"
        assert row["vd_l"] == pytest.approx(res.vd, rel=1e-5)
        assert row["elv_l"] == pytest.approx(res.elv, rel=1e-5)
        assert row["qp_l_min"] == pytest.approx(res.qp, rel=1e-5)
        assert row["window_start_s"] == pytest.approx(res.window[0])
        assert row["window_end_s"] == pytest.approx(res.window[1])
        assert row["n_breaths"] == res.n_breaths
        assert row["delay_s"] == pytest.approx(res.delay_s, abs=1e-6)
        assert isinstance(row["error"], float) and np.isnan(row["error"])  # empty


def test_batch_all_good_exit_0(files, tmp_path):
    out = tmp_path / "sub" / "results.csv"
    r = runner.invoke(app, ["analyze", str(files["first"]), str(files["second"]), "--period",
                            "60", "--method", "tidal", "--out", str(out)])
    assert r.exit_code == 0, r.output
    df = pd.read_csv(out)
    assert len(df) == 2 and (df["quality"] != "failed").all()
    # the two subjects are told apart: emphysema has the larger deadspace and lung
    assert df["vd_l"].iloc[1] > 1.5 * df["vd_l"].iloc[0]
    assert "2 of 2 recording(s) analysed" in r.stdout


def test_batch_json_and_progress(files):
    r = runner.invoke(app, ["analyze", str(files["first"]), str(files["bad"]), "--period", "60",
                            "--method", "tidal", "--json"])
    assert r.exit_code == 2
    rows = json.loads(r.stdout)  # the progress bar is on stderr only
    assert [row["quality"] for row in rows][1] == "failed"
    assert rows[0]["vd_l"] == pytest.approx(0.15, rel=0.1) and rows[1]["vd_l"] is None
    assert "analysing" in r.stderr


def test_batch_csv_not_left_on_unwritable_path(files, tmp_path):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x", encoding="utf-8")
    out = blocker / "results.csv"
    r = runner.invoke(app, ["analyze", str(files["first"]), str(files["second"]), "--period",
                            "60", "--method", "tidal", "--out", str(out)])
    assert r.exit_code == 2
    assert r.stderr.strip().startswith("error: cannot write")
    assert len(r.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["not_a_folder"]


def test_write_table_is_atomic(tmp_path, monkeypatch):
    out = tmp_path / "results.csv"
    df = pd.DataFrame({"a": [1.0, 2.0]})

    def broken(self, path, **kwargs):
        with open(path, "w", encoding="utf-8") as fh:
            fh.write("a\n1.0\n")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pd.DataFrame, "to_csv", broken)
    with pytest.raises(istlung.IstlungError, match="cannot write"):
        write_table(df, out)
    assert list(tmp_path.iterdir()) == []


def test_analyse_files_library(files):
    seen = []
    df = analyse_files([files["bad"], files["first"]], PERIOD, method="tidal",
                       on_result=lambda k, p, res, rec, err: seen.append((k, err is None)))
    assert df["quality"].tolist()[0] == "failed" and df["quality"].tolist()[1] == "good"
    assert seen == [(0, False), (1, True)]


def test_one_file_without_out_is_unchanged(files):
    r = runner.invoke(app, ["analyze", str(files["first"]), "--period", "60", "--method",
                            "tidal"])
    assert r.exit_code == 0, r.output
    assert "deadspace" in r.stdout and "analysing" not in r.stderr
    bad = runner.invoke(app, ["analyze", str(files["bad"]), "--period", "60"])
    assert bad.exit_code == 2 and bad.stderr.startswith("error: ")
    assert len(bad.stderr.strip().splitlines()) == 1


def test_one_file_with_out(files, tmp_path):
    out, png = tmp_path / "one.csv", tmp_path / "one.png"
    r = runner.invoke(app, ["analyze", str(files["first"]), "--period", "60", "--method",
                            "tidal", "--out", str(out), "--plot", str(png)])
    assert r.exit_code == 0, r.output
    assert len(pd.read_csv(out)) == 1 and png.stat().st_size > 10_000
    r = runner.invoke(app, ["analyze", str(files["first"]), str(files["second"]), "--period",
                            "60", "--plot", str(png)])
    assert r.exit_code == 2 and "--report" in r.stderr


# ----------------------------------------------------------------------------- trend


def test_trend_command(files, tmp_path):
    out, png = tmp_path / "trend.csv", tmp_path / "trend.png"
    r = runner.invoke(app, ["analyze", str(files["first"]), "--period", "60", "--trend",
                            "--step", "60", "--window", "120", "--out", str(out), "--plot",
                            str(png), "--json"])
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    rows = got["trend"]
    assert got["method"] == "tidal" and got["window_length_s"] == 120.0
    assert [row["t_start"] for row in rows] == [60.0, 120.0, 180.0]
    for row in rows:
        assert row["elv_l"] == pytest.approx(2.5, rel=0.1)
        assert row["qp_l_min"] == pytest.approx(5.0, rel=0.15)
    df = pd.read_csv(out)
    assert len(df) == 3
    assert df["vd_l"].tolist() == pytest.approx([x["vd_l"] for x in rows], rel=1e-5)
    assert png.stat().st_size > 10_000


def test_trend_table_on_the_console(files):
    r = runner.invoke(app, ["analyze", str(files["first"]), "--period", "60", "--trend"])
    assert r.exit_code == 0, r.output
    assert "IST trend" in r.stdout and "3 of 3 window(s) analysed" in r.stdout
    assert "windows" in r.stderr  # the progress bar


@pytest.mark.parametrize("extra, words", [
    (["--window", "100"], "whole number of forcing periods"),
    (["--window", "600"], "no trend window"),
])
def test_trend_refusals(files, extra, words):
    r = runner.invoke(app, ["analyze", str(files["first"]), "--period", "60", "--trend", *extra])
    assert r.exit_code == 2 and words in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_trend_takes_one_file(files):
    r = runner.invoke(app, ["analyze", str(files["first"]), str(files["second"]), "--period",
                            "60", "--trend"])
    assert r.exit_code == 2 and "one recording" in r.stderr
    r = runner.invoke(app, ["analyze", str(files["first"]), "--period", "60", "--step", "60"])
    assert r.exit_code == 2 and "--trend" in r.stderr
