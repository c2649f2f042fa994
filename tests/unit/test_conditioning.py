"""Conditioning of recorded signals: each check and correction on its own."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.signal import lfilter

import istlung
from istlung.analysis.api import ImplausibleResult, analysis_window, judge
from istlung.analysis.conditioning import (
    _step_response,
    balance_flow,
    check_concentration,
    check_flow_scale,
    check_sign,
    check_time_axis,
    condition,
    deconvolve,
    estimate_analyser,
)
from istlung.analysis.result import ISTResult
from istlung.errors import IstlungError


@pytest.fixture(scope="module")
def rec():
    return istlung.simulate("normal", istlung.Protocol(period=180.0, duration=360.0),
                            truth=False)


def _integral(t, q):
    return np.concatenate(([0.0], np.cumsum(0.5 * (q[1:] + q[:-1]) * np.diff(t))))


# --------------------------------------------------------------------------- checks


def test_time_axis_in_milliseconds_is_refused_naming_the_unit():
    t = np.arange(0, 540_000.0, 10.0)  # 100 Hz written in ms, read as s
    with pytest.raises(IstlungError, match="milliseconds"):
        check_time_axis(t)
    assert check_time_axis(np.arange(0, 10.0, 0.01)) == pytest.approx(100.0)


def test_percent_is_read_as_percent_with_a_warning(rec):
    warns = []
    f, scale = check_concentration(rec, rec.fn2o * 100.0, warns)
    np.testing.assert_allclose(f, rec.fn2o, rtol=1e-12)
    assert scale == 0.01 and "percent" in warns[0]
    # a fraction is left alone
    f, scale = check_concentration(rec, rec.fn2o, warns)
    assert scale == 1.0 and f is rec.fn2o


def test_flow_in_l_min_is_refused_naming_the_unit(rec):
    t = rec.time_s
    with pytest.raises(IstlungError, match="probably in L/min"):
        check_flow_scale(t, rec.flow_l_s * 60.0)
    with pytest.raises(IstlungError, match="probably in mL/s"):
        check_flow_scale(t, rec.flow_l_s * 1000.0)
    # the normal subject's tidal volume, 0.7 L, less the trapezoid's error at the
    # square flow's jumps (under 1 % at 100 Hz)
    assert check_flow_scale(t, rec.flow_l_s) == pytest.approx(0.7, rel=0.01)


def test_inspiration_sign_from_where_the_inspired_sine_is_seen(rec):
    w = 2 * np.pi / 180.0
    sign, ratio = check_sign(rec.time_s, rec.flow_l_s, rec.fn2o, w)
    assert sign == 1 and ratio < 1.0
    sign, ratio = check_sign(rec.time_s, -rec.flow_l_s, rec.fn2o, w)
    assert sign == -1 and ratio > 1.25


# --------------------------------------------------------------------------- analyser


@pytest.mark.parametrize(("delay", "tau"), [(0.0, 0.0), (0.3, 0.0), (0.0, 0.2), (0.4, 0.1)])
def test_analyser_delay_and_response_are_recovered(delay, tau):
    proto = istlung.Protocol(period=180.0, duration=300.0, delay=delay, response_time=tau)
    r = istlung.simulate("normal", proto, truth=False)
    d, t_est, rel = estimate_analyser(r)
    # 100 Hz: a few milliseconds on the delay, a few percent on the time constant
    assert d == pytest.approx(delay, abs=0.006)
    assert t_est == pytest.approx(tau, rel=0.05, abs=0.005)
    assert rel < 0.01


def test_step_response_limits():
    x = np.linspace(-0.1, 1.0, 111)[None, :]
    # no spread: the plain exponential; no response: a ramp over the spread
    np.testing.assert_allclose(_step_response(x, 0.2, 0.0)[0],
                               np.where(x[0] >= 0, 1 - np.exp(-np.maximum(x[0], 0) / 0.2), 0))
    ramp = _step_response(x, 0.0, 0.1)[0]
    np.testing.assert_allclose(ramp, np.clip((x[0] + 0.05) / 0.1, 0, 1))
    # a spread step approaches the unspread one as the spread shrinks
    np.testing.assert_allclose(_step_response(x, 0.2, 1e-6)[0],
                               _step_response(x, 0.2, 0.0)[0], atol=1e-5)


def test_deconvolve_inverts_a_sampled_first_order_lag():
    t = np.arange(0, 20.0, 0.01)
    x = np.where((t % 5.0) < 2.0, 0.08, 0.05) + 0.001 * np.sin(t)
    a = np.exp(-0.01 / 0.3)
    y = lfilter([1 - a], [1, -a], x, zi=[a * x[0]])[0]
    np.testing.assert_allclose(deconvolve(t, y, 0.3)[1:], x[1:], atol=1e-12)


# --------------------------------------------------------------------------- balance


@pytest.mark.parametrize("kind", ["offset", "leak"])
def test_offset_and_leak_are_told_apart_and_removed(rec, kind):
    t, q = rec.time_s, rec.flow_l_s
    bad = q + 0.01 if kind == "offset" else np.where(q < 0, 0.95 * q, q)
    # the volume a spirometer would export: the exact volume plus the offset's drift,
    # or the integral of the leaking flow
    vol = rec.volume_l + 0.01 * t if kind == "offset" else _integral(t, bad)
    info, notes, warns = {}, [], []
    fixed, vol = balance_flow(t, bad, vol, notes, warns, info)
    assert info["balance_correction"] == ("offset" if kind == "offset" else "expiratory gain")
    assert abs(info["volume_balance_pct"]) > 3.0
    # balanced afterwards, to the trapezoid's share of the jump intervals (0.01 %)
    assert abs(info["volume_balance_corrected_pct"]) < 0.01
    if kind == "offset":
        # exactly, once the first breaths' genuine net inspiration (the end-expiratory
        # volume creeping up to its periodic value) is out of the breath average
        late = t > 60.0
        np.testing.assert_allclose(fixed[late], q[late], atol=1e-9)
        np.testing.assert_allclose(fixed, q, atol=3e-4)
    else:
        # the gain undoes the leak to within the trapezoid's 0.5 % error on the
        # volumes of this square-flow recording
        assert info["expiratory_gain"] == pytest.approx(1 / 0.95, rel=0.006)


def test_condition_reports_what_it_did(rec):
    bad = dataclasses.replace(rec, flow_l_s=-rec.flow_l_s, volume_l=-rec.volume_l,
                              fn2o=rec.fn2o * 100.0)
    c = condition(bad, 180.0)
    assert c.info["inspiration_sign"] == -1 and c.info["concentration_scale"] == 0.01
    np.testing.assert_allclose(c.recording.flow_l_s, rec.flow_l_s)
    assert any("inverted" in w for w in c.warnings) and any("percent" in w for w in c.warnings)
    with pytest.raises(IstlungError, match="flow_correction"):
        condition(rec, 180.0, flow_correction="sometimes")
    with pytest.raises(IstlungError, match="delay"):
        condition(rec, 180.0, delay="soon")


# --------------------------------------------------------------------------- window, judge


def test_nine_minutes_of_samples_hold_two_periods_after_the_discard():
    t = np.arange(54_000) / 100.0  # ends at 539.99 s
    w0, w1, notes = analysis_window(t, 180.0)
    assert (w0, w1) == (180.0, 540.0) and "2 whole" in notes[0]
    w0, w1, _ = analysis_window(np.arange(40_001) / 100.0, 180.0)  # 400 s
    assert (w0, w1) == (180.0, 360.0)
    with pytest.raises(IstlungError, match="less than one forcing period"):
        analysis_window(np.arange(33_001) / 100.0, 180.0)  # 330 s


def _result(**values):
    base = dict(vd=0.15, elv=2.5, qp=5.0, vd_se=0.0, elv_se=0.0, qp_se=0.0, method="tidal",
                period=180.0, n_breaths=72, window=(180.0, 540.0),
                diagnostics={"vt_mean": 0.7})
    base.update(values)
    return ISTResult(**base)


def test_judge_refuses_what_cannot_be_a_lung():
    assert judge(_result()) == "good"
    assert judge(_result(warnings=["something to read"])) == "check"
    assert judge(_result(warnings=["unreliable: poor fit"])) == "unreliable"
    for bad in (dict(elv=154.0), dict(elv=-1.45), dict(qp=-7.0), dict(vd=0.8)):
        with pytest.raises(ImplausibleResult, match="cannot be a lung"):
            judge(_result(**bad))
    res = _result(elv=154.0)
    assert judge(res, strict=False) == "unreliable"
    assert res.warnings[0].startswith("unreliable:")
