"""The HTML report of one recording (``--report``) and of a trend."""

from __future__ import annotations

import base64
from html.parser import HTMLParser

import numpy as np
import pytest
from typer.testing import CliRunner

import istlung
from istlung.cli import app
from istlung.errors import IstlungError
from istlung.report.recording import (
    _tidal_equations,
    render_report,
    write_report,
    write_trend_report,
)

runner = CliRunner()
PERIOD = 60.0
VOID = {"meta", "img", "br", "hr", "link", "input"}


class _Page(HTMLParser):
    """Collects tags, checks their nesting, and the inline images."""

    def __init__(self):
        super().__init__()
        self.stack, self.errors, self.images, self.text = [], [], [], []
        self.tags = set()

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src", ""))
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1:] or 'nothing'}")
        else:
            self.stack.pop()

    def handle_data(self, data):
        self.text.append(data)


def _parse(text: str) -> _Page:
    assert text.startswith("<!DOCTYPE html>")
    page = _Page()
    page.feed(text)
    page.close()
    assert not page.errors, page.errors[:3]
    assert page.stack == [], page.stack
    assert {"html", "head", "title", "style", "body", "table", "figure"} <= page.tags
    assert "script" not in page.tags and "http" not in text.replace("http-equiv", "")
    for src in page.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    return page


@pytest.fixture(scope="module")
def recording():
    proto = istlung.Protocol(period=PERIOD, duration=300.0, fs=25.0, noise_f=0.0003,
                             delay=0.2)
    return istlung.simulate("normal", proto, seed=3, truth=False)


@pytest.fixture(scope="module")
def csv(recording, tmp_path_factory):
    path = tmp_path_factory.mktemp("report") / "subject 1.csv"
    recording.to_csv(path)
    return path


def test_report_of_the_default_analysis(recording):
    res = istlung.analyse(recording, PERIOD)
    assert res.method == "model" and "tidal" in res.methods
    page = _parse(render_report(res, recording, title="subject 1"))
    text = " ".join(page.text)
    # signals, breath marks, breath series, tidal regression, model fit
    assert len(page.images) == 5
    for words in ("Quality", "analyser delay [s]", "analyser response time [s]",
                  "volume balance before correction [%]", "volume balance after correction [%]",
                  "analysis window [s]", "valid breaths in the window", "Method cross-check",
                  "Warnings", "What was done to the recording", "one-compartment model",
                  "Tidal method", "end-tidal"):
        assert words in text, words
    assert f"{res.delay_s:.3f}" in text


def test_tidal_regression_in_the_report_is_the_fit(recording):
    res = istlung.analyse(recording, PERIOD, method="tidal")
    tn, y, pred = _tidal_equations(res, 0.47)
    r2 = 1.0 - np.sum((y - pred) ** 2) / np.sum((y - y.mean()) ** 2)
    assert r2 == pytest.approx(res.diagnostics["r2"], abs=1e-9)
    assert tn.size == res.diagnostics["n"]


def test_report_command(csv, tmp_path):
    out = tmp_path / "report.html"
    r = runner.invoke(app, ["analyze", str(csv), "--period", "60", "--method", "tidal",
                            "--report", str(out)])
    assert r.exit_code == 0, r.output
    page = _parse(out.read_text(encoding="utf-8"))
    assert len(page.images) == 4  # no model-based figure for the tidal method
    assert "subject 1.csv" in " ".join(page.text)


def test_report_with_json(csv, tmp_path):
    import json

    out = tmp_path / "r.html"
    r = runner.invoke(app, ["analyze", str(csv), "--period", "60", "--method", "tidal",
                            "--report", str(out), "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout)["method"] == "tidal"
    assert out.is_file()


def test_batch_report_folder(csv, tmp_path):
    bad = tmp_path / "broken.csv"
    bad.write_text("a;b\n", encoding="utf-8")
    folder = tmp_path / "pages"
    r = runner.invoke(app, ["analyze", str(csv), str(bad), str(csv), "--period", "60",
                            "--method", "tidal", "--report", str(folder)])
    assert r.exit_code == 2
    assert sorted(p.name for p in folder.iterdir()) == ["subject 1-2.html", "subject 1.html"]
    for p in folder.iterdir():
        _parse(p.read_text(encoding="utf-8"))


def test_report_written_atomically(recording, tmp_path):
    res = istlung.analyse(recording, PERIOD, method="tidal")
    blocker = tmp_path / "file"
    blocker.write_text("x", encoding="utf-8")
    with pytest.raises(IstlungError, match="cannot write"):
        write_report(res, recording, blocker / "r.html")
    assert [p.name for p in tmp_path.iterdir()] == ["file"]
    r = runner.invoke(app, ["analyze", "nothing.csv", "--report", "x.txt", "--period", "60"])
    assert r.exit_code == 2


def test_report_rejects_a_non_html_name(csv, tmp_path):
    r = runner.invoke(app, ["analyze", str(csv), "--period", "60", "--report",
                            str(tmp_path / "r.txt")])
    assert r.exit_code == 2 and ".html" in r.stderr


def test_trend_report(recording, csv, tmp_path):
    from istlung.analysis.trend import analyse_trend

    df = analyse_trend(recording, PERIOD)
    out = tmp_path / "trend.html"
    write_trend_report(df, recording, out, title="trend")
    page = _parse(out.read_text(encoding="utf-8"))
    assert len(page.images) == 2
    text = " ".join(page.text)
    assert "failed windows" in text and "Windows" in text
    cli_out = tmp_path / "cli.html"
    r = runner.invoke(app, ["analyze", str(csv), "--period", "60", "--trend", "--report",
                            str(cli_out)])
    assert r.exit_code == 0, r.output
    _parse(cli_out.read_text(encoding="utf-8"))


def test_report_model_curve_is_the_fitted_model():
    # the figure's prediction is driven exactly as the fit was: on a noise-free
    # recording it reproduces the recorded expired N2O as closely as the fit itself
    # (the fit's residual RMS is ~2e-6 here; 1e-4 is 1 % of the expired range)
    from istlung.analysis.conditioning import condition
    from istlung.report.recording import _model_prediction

    rec = istlung.simulate("normal", istlung.Protocol(duration=360.0, response_time=0.1),
                           truth=False)
    res = istlung.analyse(rec, method="model")
    cond = condition(rec, 180.0)
    t, f, fm, expiring = _model_prediction(cond.aligned, res, res.response_time_s, 0.47)
    s = (t >= res.window[0]) & expiring
    assert np.sqrt(np.mean((f[s] - fm[s]) ** 2)) < 1e-4
