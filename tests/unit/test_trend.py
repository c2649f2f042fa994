"""Trend: sliding windows of whole forcing periods over one conditioned recording."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import istlung
from istlung.analysis import trend as trend_mod
from istlung.analysis.trend import TREND_COLUMNS, analyse_trend, trend_windows
from istlung.errors import IstlungError

PERIOD = 60.0
FS = 25.0


def _sim(subject, duration, seed=1):
    proto = istlung.Protocol(period=PERIOD, duration=duration, fs=FS, noise_f=0.0003)
    return istlung.simulate(subject, proto, seed=seed, truth=False)


def _join(a, b):
    """``b`` appended to ``a``: time, volume continued; both hold whole breaths and periods."""
    t = np.concatenate([a.time_s, b.time_s[1:] + a.time_s[-1]])
    vol_b = b.volume_l[1:] - b.volume_l[0] + a.volume_l[-1]
    return istlung.Recording(time_s=t, flow_l_s=np.concatenate([a.flow_l_s, b.flow_l_s[1:]]),
                             volume_l=np.concatenate([a.volume_l, vol_b]),
                             fn2o=np.concatenate([a.fn2o, b.fn2o[1:]]),
                             meta={"period": PERIOD})


@pytest.fixture(scope="module")
def normal():
    return _sim("normal", 420.0)


@pytest.fixture(scope="module")
def changing():
    """600 s of the normal subject, then 600 s of a subject with a larger lung and
    more blood flow (normal: 12 breaths/min, so both parts hold whole breaths)."""
    base = istlung.load_subject("normal")
    other = dataclasses.replace(base, va=3.5, cardiac_output=8.0, name="changed")
    return _join(_sim(base, 600.0), _sim(other, 600.0, seed=2))


def test_trend_follows_a_change_of_subject(changing):
    df = analyse_trend(changing, PERIOD)
    assert (df["quality"] != "failed").all()
    before = df[df["t_end"] <= 600.0 + 1e-6]
    # one period into the second part for its lung and blood to settle
    after = df[df["t_start"] >= 600.0 + PERIOD - 1e-6]
    assert len(before) >= 4 and len(after) >= 4
    assert before["elv_l"].median() == pytest.approx(2.5, rel=0.10)
    assert before["qp_l_min"].median() == pytest.approx(5.0, rel=0.10)
    assert after["elv_l"].median() == pytest.approx(3.5, rel=0.10)
    assert after["qp_l_min"].median() == pytest.approx(8.0, rel=0.12)
    # every window of each part is on its own side of the change
    assert after["elv_l"].min() > before["elv_l"].max()
    assert after["qp_l_min"].min() > before["qp_l_min"].max()
    assert df["vd_l"].between(0.135, 0.165).all()


def test_windows_are_whole_periods_and_cover_the_recording(normal):
    t = normal.time_s
    for window, step in ((None, None), (180.0, 30.0), (60.0, 60.0)):
        df = analyse_trend(normal, PERIOD, window=window, step=step)
        assert list(df.columns) == list(TREND_COLUMNS)
        length = (df["t_end"] - df["t_start"]).to_numpy()
        n_per = length / PERIOD
        assert np.allclose(n_per, np.round(n_per)) and (n_per >= 1).all()
        assert np.allclose(length, 2 * PERIOD if window is None else window)
        s = PERIOD if step is None else step
        assert df["t_start"].iloc[0] == pytest.approx(t[0] + PERIOD)
        assert np.allclose(np.diff(df["t_start"]), s)
        # the windows run to the end: no room for one more
        assert df["t_end"].iloc[-1] <= t[-1] + 0.02 * PERIOD
        assert df["t_end"].iloc[-1] + s > t[-1] + 0.02 * PERIOD
        assert np.allclose(df["t_mid"], 0.5 * (df["t_start"] + df["t_end"]))
        assert df.attrs["method"] == "tidal" and df.attrs["period_s"] == PERIOD


@pytest.mark.parametrize("method", ["tidal", "sinusoid"])
def test_a_window_row_is_the_analysis_of_that_window(normal, method):
    df = analyse_trend(normal, PERIOD, window=120.0, step=90.0, method=method)
    assert df.attrs["method"] == method
    for row in df.iloc[[0, -1]].itertuples():
        res = istlung.analyse(normal, PERIOD, method=method, discard=row.t_start,
                              window=row.t_end - row.t_start)
        assert row.vd_l == pytest.approx(res.vd, rel=1e-9)
        assert row.elv_l == pytest.approx(res.elv, rel=1e-9)
        assert row.qp_l_min == pytest.approx(res.qp, rel=1e-9)
        assert row.qp_se_l_min == pytest.approx(res.qp_se, rel=1e-6)
        assert row.n_breaths == res.n_breaths and row.quality == res.quality


def test_a_failing_window_is_a_failed_row(normal):
    rec = dataclasses.replace(normal, flow_l_s=normal.flow_l_s.copy(),
                              volume_l=normal.volume_l.copy())
    # an apnoea of 150 s: no breaths in the window 180-300 s
    gap = (rec.time_s >= 170.0) & (rec.time_s < 320.0)
    rec.flow_l_s[gap] = 0.0
    rec.volume_l[gap] = rec.volume_l[np.flatnonzero(gap)[0]]
    df = analyse_trend(rec, PERIOD, window=120.0, step=60.0)
    assert len(df) == 5
    failed = df[df["quality"] == "failed"]
    assert len(failed) >= 1
    row = failed.iloc[0]
    assert "breath" in row["warning"] and row["n_warnings"] == 1
    assert np.isnan(row["vd_l"]) and np.isnan(row["qp_l_min"])
    assert (failed["t_start"] < 320.0).all() and (failed["t_end"] > 170.0).all()
    # the windows after the apnoea are analysed
    last = df.iloc[-1]
    assert last["quality"] != "failed"
    assert last["elv_l"] == pytest.approx(2.5, rel=0.15)


def test_model_trend_fits_each_window_from_its_start(normal, monkeypatch):
    starts = []
    real = trend_mod.model_fit

    def spy(recording, *args, **kwargs):
        starts.append((float(recording.time_s[0]), float(kwargs["discard"])))
        return real(recording, *args, **kwargs)

    monkeypatch.setattr(trend_mod, "model_fit", spy)  # the name trend.py calls
    monkeypatch.setattr(trend_mod, "MODEL_WARMUP_S", 0.0)
    df = analyse_trend(normal, PERIOD, window=120.0, step=120.0, method="model")
    assert len(df) == 3 and (df["quality"] != "failed").all()
    for (t_first, discard), row in zip(starts, df.itertuples(), strict=True):
        # simulated from one period before the window, residuals in the window only
        assert t_first == pytest.approx(row.t_start - PERIOD, abs=1.0 / FS)
        assert t_first + discard == pytest.approx(row.t_start)


def test_model_trend_recovers_the_subject():
    rec = _sim("normal", 900.0)
    df = analyse_trend(rec, PERIOD, window=120.0, step=360.0, method="model")
    assert df["t_start"].tolist() == [60.0, 420.0, 780.0]
    assert (df["quality"] != "failed").all()
    assert df["vd_l"].to_numpy() == pytest.approx(0.15, rel=0.03)
    assert df["elv_l"].to_numpy() == pytest.approx(2.5, rel=0.03)
    assert df["qp_l_min"].to_numpy() == pytest.approx(5.0, rel=0.03)


def test_conditioned_once(normal, monkeypatch):
    calls = []
    real = trend_mod.condition
    monkeypatch.setattr(trend_mod, "condition", lambda *a, **k: calls.append(1) or real(*a, **k))
    real_detect = trend_mod.detect_breath_arrays
    detect = []
    monkeypatch.setattr(trend_mod, "detect_breath_arrays",
                        lambda *a, **k: detect.append(1) or real_detect(*a, **k))
    df = analyse_trend(normal, PERIOD, step=30.0)
    assert len(df) > 5 and calls == [1] and detect == [1]


def test_progress_is_called(normal):
    seen = []
    df = analyse_trend(normal, PERIOD, progress=lambda done, total: seen.append((done, total)))
    assert seen[-1] == (len(df), len(df)) and len(seen) == len(df)


@pytest.mark.parametrize("kwargs, words", [
    (dict(window=100.0), "whole number of forcing periods"),
    (dict(window=-60.0), "window"),
    (dict(step=0.0), "step"),
    (dict(window=420.0), "no trend window"),
    (dict(method="auto"), "method"),
    (dict(drift=True), "unknown option"),
])
def test_refusals(normal, kwargs, words):
    with pytest.raises(IstlungError, match=words):
        analyse_trend(normal, PERIOD, **kwargs)


def test_trend_windows_defaults():
    t = np.arange(0.0, 540.0, 0.04)
    assert trend_windows(t, 180.0) == [(180.0, 540.0)]
    assert trend_windows(t, 60.0, step=120.0)[:2] == [(60.0, 180.0), (180.0, 300.0)]


def test_plot_trend(normal, tmp_path):
    from istlung.plotting.trend import plot_trend

    df = analyse_trend(normal, PERIOD)
    df.loc[1, ["vd_l", "elv_l", "qp_l_min"]] = np.nan
    df.loc[1, "quality"] = "failed"
    path = tmp_path / "trend.png"
    fig = plot_trend(df, path)
    assert len(fig.axes) == 3 and path.stat().st_size > 10_000
