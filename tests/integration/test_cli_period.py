"""Command line: recordings without a forcing period (plain CSV from another system)."""

from __future__ import annotations

import json
import re

import pandas as pd
import pytest
from typer.testing import CliRunner

import istlung
from istlung.cli import app

runner = CliRunner()
ESTIMATED = "estimated from the inspired concentration"


def _plain_csv(path, period, subject="embolism"):
    """A CSV with the columns time,flow,n2o and no metadata lines, as another program
    writes it."""
    rec = istlung.simulate(subject, istlung.Protocol(period=period, noise_f=5e-4),
                           truth=False, seed=0)
    pd.DataFrame({"time": rec.time_s, "flow": rec.flow_l_s, "n2o": rec.fn2o}).to_csv(
        path, index=False)
    return path


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    d = tmp_path_factory.mktemp("plain")
    return {p: _plain_csv(d / f"ext{p:g}.csv", p) for p in (60.0, 180.0)}


def _json(result):
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_analyze_finds_the_period_and_says_so(plain):
    s = istlung.load_subject("embolism")
    out = _json(runner.invoke(app, ["analyze", str(plain[60.0]), "--json"]))
    assert out["period_s"] == 60.0
    assert out["period_source"].startswith(ESTIMATED + ": 60.00 +- ")
    assert out["quality"] == "good"
    # the model-based fit of this 2-compartment subject reads ELV within 1 % and Qp
    # within 2 % when the period is given (docs/validation.md); 5 % allows the model
    # error of fitting one compartment, not a wrong period (60 s read as 180 s gives
    # an unreliable result, below)
    assert out["elv_l"] == pytest.approx(s.va, rel=0.05)
    assert out["qp_l_min"] == pytest.approx(s.qp, rel=0.05)
    res = runner.invoke(app, ["analyze", str(plain[180.0])])
    assert res.exit_code == 0, res.output
    assert "period 180 s: " + ESTIMATED in " ".join(res.stdout.split())


def test_fit_of_plain_files_without_period(plain):
    s = istlung.load_subject("embolism")
    out = _json(runner.invoke(app, ["fit", str(plain[60.0]), str(plain[180.0]),
                                    "--compartments", "2", "--json"]))
    for key in ("vd_l", "elv_l", "qp_l_min", "compartments", "periods", "period_sources",
                "warnings"):
        assert key in out
    assert out["periods"] == [60.0, 180.0]
    assert all(src.startswith(ESTIMATED) for src in out["period_sources"])
    # a 2-compartment fit of the 2-compartment subject: within 3 % at this noise and
    # seed (test_fit_lung recovers the totals within 1 % noise-free); the periods
    # taken are the whole seconds, so the fit is the one of the periods given
    for fit in (out, out["selected"]):
        assert fit["elv_l"] == pytest.approx(s.va, rel=0.03)
        assert fit["qp_l_min"] == pytest.approx(s.qp, rel=0.03)
        assert fit["vd_l"] == pytest.approx(s.vd, rel=0.03)
    assert not out["warnings"]
    given = _json(runner.invoke(app, ["fit", str(plain[60.0]), str(plain[180.0]),
                                      "--compartments", "2", "--period", "60", "--period", "180",
                                      "--json"]))
    assert given["period_sources"] == ["given", "given"]
    assert (given["elv_l"], given["qp_l_min"]) == (out["elv_l"], out["qp_l_min"])


def test_a_wrong_period_is_flagged(plain):
    out = _json(runner.invoke(app, ["analyze", str(plain[180.0]), "--period", "60",
                                    "--method", "tidal", "--json"]))
    assert out["period_source"] == "given"
    assert out["quality"] == "unreliable"
    flagged = [w for w in out["warnings"] if "60 s disagrees" in w]
    assert len(flagged) == 1, out["warnings"]
    # the period the data follow is named (the estimate, 0.01 % from 180 s here)
    found = float(re.search(r"sine of period ([\d.]+) \+- ", flagged[0]).group(1))
    assert found == pytest.approx(180.0, rel=1e-3)


def test_a_multi_forcing_file_without_periods_is_refused(tmp_path):
    rec = istlung.simulate("normal", istlung.Protocol(period=(60.0, 180.0)), truth=False)
    path = tmp_path / "multi.csv"
    pd.DataFrame({"time": rec.time_s, "flow": rec.flow_l_s, "n2o": rec.fn2o}).to_csv(
        path, index=False)
    for args in (["analyze", str(path)], ["fit", str(path), "--compartments", "1"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 2
        assert res.stderr.startswith("error: ") and res.stderr.strip().count("\n") == 0
        assert "more than one sine" in res.stderr and "--period 60 180" in res.stderr
