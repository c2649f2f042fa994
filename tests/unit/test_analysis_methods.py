"""Bohr deadspace, tidal and sinusoid fits, analyse(): equations, errors and warnings.

The fits are checked first on synthetic breath tables built to satisfy their
classic equations (constant mixed-venous level) exactly, so the algebra is
tested apart from the lung model, then through analyse() on simulated
recordings.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys

import numpy as np
import pandas as pd
import pytest

import istlung
from istlung import IstlungError, Protocol
from istlung.analysis import (
    ISTResult,
    analyse,
    analyze,
    bohr_deadspace,
    fit_sine,
    sinusoid_fit,
    tidal_fit,
)
from istlung.analysis.result import RESULT_KEYS
from istlung.analysis.tidal import tidal_pairs

LAM = 0.47

#: The synthetic tables below satisfy the classic equations, with a constant
#: mixed-venous level; the recirculation-corrected fits have their own tests
#: (test_recirculation.py).
CLASSIC = dict(recirculation="none")


def _table(n=72, tb=5.0, ti=2.0, vt=0.7, t0=180.0, **cols) -> pd.DataFrame:
    """A breath table of ``n`` contiguous breaths of ``tb`` seconds (100 Hz indices)."""
    k = np.arange(n)
    ts = t0 + k * tb
    d = dict(i_insp=(ts * 100).astype(int), i_exp=((ts + ti) * 100).astype(int),
             i_end=((ts + tb) * 100).astype(int), t_start=ts, t_exp=ts + ti, t_end=ts + tb,
             duration_s=np.full(n, tb), vi_l=np.full(n, vt), ve_l=np.full(n, vt),
             valid=np.ones(n, dtype=bool))
    d.update(cols)
    return pd.DataFrame(d)


# --------------------------------------------------------------------------- Bohr


def _bohr_table(vd, n=72, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    tab = _table(n)
    w = 2 * np.pi / 180.0
    fet = 0.06 + 0.015 * np.sin(w * tab["t_end"] - 0.6)
    fie = 0.06 + 0.03 * np.sin(w * tab["t_exp"])
    fem = fet - vd * (fet - fie) / tab["ve_l"] + noise * rng.standard_normal(n)
    return tab.assign(fet=fet, fi_end=fie, fe_mixed=fem)


def test_bohr_recovers_deadspace_exactly():
    vd, se = bohr_deadspace(_bohr_table(0.15))
    assert vd == pytest.approx(0.15, rel=1e-12)
    assert se < 1e-12


def test_bohr_standard_error_matches_monte_carlo():
    # 300 replicates: the SD of the estimate is known to ~4 % (1/sqrt(2*300))
    est, ses = [], []
    for seed in range(300):
        vd, se = bohr_deadspace(_bohr_table(0.15, noise=2e-4, seed=seed))
        est.append(vd)
        ses.append(se)
    assert np.mean(ses) == pytest.approx(np.std(est, ddof=1), rel=0.15)
    assert np.mean(est) == pytest.approx(0.15, abs=3 * np.std(est) / math.sqrt(300))


def test_bohr_ignores_invalid_breaths_and_needs_two():
    tab = _bohr_table(0.15)
    tab.loc[3, "fe_mixed"] = np.nan
    tab.loc[5, "valid"] = False
    tab.loc[5, "fe_mixed"] = 1.0  # garbage in an invalid breath must not matter
    assert bohr_deadspace(tab)[0] == pytest.approx(0.15, rel=1e-12)
    with pytest.raises(IstlungError, match="1 usable breath"):
        bohr_deadspace(tab.iloc[:1])


# --------------------------------------------------------------------------- tidal


def _tidal_case(va=2.5, vd=0.15, qp_l_s=5.0 / 60.0, n=72, noise=0.0, seed=0, invalid=()):
    """A table and fresh integrals satisfying docs/model.md §10.4 exactly (plus optional noise).

    F_v is the mean end-tidal value of the valid breaths, as in tidal_fit."""
    tab = _table(n)
    tab.loc[list(invalid), "valid"] = False
    w = 2 * np.pi / 180.0
    fet = (0.06 + 0.015 * np.sin(w * tab["t_end"].to_numpy() - 0.6)
           + 0.001 * np.cos(3.1 * w * tab["t_end"].to_numpy()))
    fv = fet[tab["valid"].to_numpy()].mean()
    ve = tab["ve_l"].to_numpy()
    tn = tab["duration_s"].to_numpy()
    fresh = np.full(n, np.nan)
    fresh[1:] = (ve[1:] * fet[1:] - vd * fet[:-1] - va * (fet[:-1] - fet[1:])
                 - LAM * qp_l_s * tn[1:] * (fv - fet[1:]))
    fresh[1:] += noise * np.random.default_rng(seed).standard_normal(n - 1)
    return tab.assign(fet=fet), fresh


def test_tidal_recovers_balloon_on_a_straw_exactly():
    tab, fresh = _tidal_case()
    fit = tidal_fit(tab, fresh, 0.15, ostwald=LAM, **CLASSIC)
    assert fit["elv"] == pytest.approx(2.5, rel=1e-9)
    assert fit["qp"] == pytest.approx(5.0, rel=1e-9)  # reported in L/min
    assert fit["n"] == 71
    assert fit["r2"] == pytest.approx(1.0, abs=1e-9)


def test_tidal_standard_errors_match_monte_carlo():
    elv, qp, elv_se, qp_se = [], [], [], []
    for seed in range(300):
        tab, fresh = _tidal_case(noise=2e-4, seed=seed)
        fit = tidal_fit(tab, fresh, 0.15, ostwald=LAM, **CLASSIC)
        elv.append(fit["elv"])
        qp.append(fit["qp"])
        elv_se.append(fit["elv_se"])
        qp_se.append(fit["qp_se"])
    # 300 replicates: the empirical SD is known to ~4 %, so 15 % is 3.5 sigma
    assert np.mean(elv_se) == pytest.approx(np.std(elv, ddof=1), rel=0.15)
    assert np.mean(qp_se) == pytest.approx(np.std(qp, ddof=1), rel=0.15)


def test_tidal_pairs_need_valid_contiguous_predecessors():
    tab, fresh = _tidal_case(n=10)
    assert list(tidal_pairs(tab)) == list(range(1, 10))
    tab.loc[4, "valid"] = False
    assert list(tidal_pairs(tab)) == [1, 2, 3, 6, 7, 8, 9]
    gap = tab.drop(index=7).reset_index(drop=True)  # a breath missing from the table
    assert 7 not in tidal_pairs(gap)
    # exact recovery needs F_v from the valid breaths only
    tab, fresh = _tidal_case(n=10, invalid=[4])
    fit = tidal_fit(tab, fresh, 0.15, ostwald=LAM, **CLASSIC)
    assert fit["n"] == 7
    assert fit["elv"] == pytest.approx(2.5, rel=1e-9)
    assert fit["qp"] == pytest.approx(5.0, rel=1e-9)
    with pytest.raises(IstlungError, match="2 usable pairs"):
        tidal_fit(tab.iloc[:3], fresh[:3], 0.15, **CLASSIC)


# --------------------------------------------------------------------------- sinusoid


def _sine_case(va_dot=0.11, qp_l_s=5.0 / 60.0, vol=2.925, vd=0.15, vt=0.7, tb=5.0,
               period=180.0, stamp="mid_breath", drift=(0.0, 0.0), noise=0.0, seed=0):
    """End-tidal and inspired series of the continuous-ventilation model, exactly."""
    n = int(round(360.0 / tb))
    tab = _table(n, tb=tb, vt=vt)
    tab["duration_s"] = (vt - vd) / va_dot  # so that RR (V_T - V_D) = va_dot
    w = 2 * np.pi / period
    z = (va_dot + LAM * qp_l_s + 1j * w * vol) / va_dot
    ratio, phi = 1.0 / abs(z), float(np.angle(z))
    t_end = tab["t_end"].to_numpy()
    t_i = 0.5 * (tab["t_start"] + (tab["t_end"] if stamp == "mid_breath" else tab["t_exp"]))
    t_i = t_i.to_numpy()
    fi = 0.06 + 0.03 * np.sin(w * t_i) + drift[0] * (t_i - 360.0)
    fe = (0.058 + 0.03 * ratio * np.sin(w * t_end - phi) + drift[1] * (t_end - 360.0)
          + noise * np.random.default_rng(seed).standard_normal(n))
    return tab.assign(fi_mean=fi, fet=fe)


def test_sinusoid_recovers_continuous_ventilation_model_exactly():
    tab = _sine_case()
    fit = sinusoid_fit(tab, 180.0, 0.15, ostwald=LAM, **CLASSIC)
    # ELV = V - (V_T + V_D) / 2 (Sainsbury), Qp in L/min
    assert fit["elv"] == pytest.approx(2.925 - 0.425, rel=1e-9)
    assert fit["qp"] == pytest.approx(5.0, rel=1e-9)
    assert fit["va_dot"] == pytest.approx(0.11 * 60, rel=1e-12)
    assert fit["r2_et"] == pytest.approx(1.0, abs=1e-12)


def test_sinusoid_inspired_time_stamp_is_honoured():
    tab = _sine_case(stamp="mid_inspiration")
    fit = sinusoid_fit(tab, 180.0, 0.15, ostwald=LAM, **CLASSIC, inspired_time="mid_inspiration")
    assert fit["elv"] == pytest.approx(2.5, rel=1e-9)
    other = sinusoid_fit(tab, 180.0, 0.15, ostwald=LAM, **CLASSIC)  # mid-breath: 1.5 s later stamps
    assert other["elv"] < 2.4
    with pytest.raises(IstlungError, match="inspired_time = 'start' is invalid"):
        sinusoid_fit(tab, 180.0, 0.15, inspired_time="start")


def test_sinusoid_drift_term():
    tab = _sine_case(drift=(2e-5, 1e-5))
    with_drift = sinusoid_fit(tab, 180.0, 0.15, ostwald=LAM, **CLASSIC)
    assert with_drift["elv"] == pytest.approx(2.5, rel=1e-9)
    assert with_drift["qp"] == pytest.approx(5.0, rel=1e-9)
    without = sinusoid_fit(tab, 180.0, 0.15, ostwald=LAM, **CLASSIC, drift=False)
    assert abs(without["qp"] / 5.0 - 1.0) > 0.05


def test_sinusoid_standard_errors_match_monte_carlo():
    elv, qp, elv_se, qp_se = [], [], [], []
    for seed in range(300):
        fit = sinusoid_fit(_sine_case(noise=3e-4, seed=seed), 180.0, 0.15, ostwald=LAM, **CLASSIC)
        elv.append(fit["elv"])
        qp.append(fit["qp"])
        elv_se.append(fit["elv_se"])
        qp_se.append(fit["qp_se"])
    # first-order propagation is accurate for noise << amplitude (3e-4 vs 0.018);
    # 300 replicates pin the empirical SD to ~4 %
    assert np.mean(elv_se) == pytest.approx(np.std(elv, ddof=1), rel=0.15)
    assert np.mean(qp_se) == pytest.approx(np.std(qp, ddof=1), rel=0.15)


def test_sinusoid_propagates_deadspace_uncertainty():
    tab = _sine_case()
    a = sinusoid_fit(tab, 180.0, 0.15, ostwald=LAM, **CLASSIC)
    b = sinusoid_fit(tab, 180.0, 0.15, ostwald=LAM, **CLASSIC, vd_se=0.01)
    # d ELV / d V_D and d Qp / d V_D by finite differences
    lo = sinusoid_fit(tab, 180.0, 0.149, ostwald=LAM, **CLASSIC)
    hi = sinusoid_fit(tab, 180.0, 0.151, ostwald=LAM, **CLASSIC)
    d_elv = (hi["elv"] - lo["elv"]) / 0.002
    d_qp = (hi["qp"] - lo["qp"]) / 0.002
    assert a["elv_se"] < 1e-9
    assert b["elv_se"] == pytest.approx(abs(d_elv) * 0.01, rel=1e-6)
    assert b["qp_se"] == pytest.approx(abs(d_qp) * 0.01, rel=1e-6)


def test_fit_sine_coefficients():
    t = np.linspace(0.0, 360.0, 73)
    w = 2 * np.pi / 60.0
    y = 0.05 + 0.01 * np.sin(w * t) - 0.02 * np.cos(w * t) + 1e-5 * (t - t.mean())
    fit = fit_sine(t, y, w)
    np.testing.assert_allclose(fit["coef"], [0.05, 0.01, -0.02, 1e-5], rtol=1e-10,
                               atol=1e-14)
    assert fit["amplitude"] == pytest.approx(math.hypot(0.01, 0.02))
    assert fit["phase"] == pytest.approx(math.atan2(-0.02, 0.01))



@pytest.mark.parametrize("log_cond", [2.0, 9.5, 10.5, 11.9, 12.1, 13.0, 15.0, 17.0])
def test_conditioned_inverse_decides_as_the_eigenvalues(log_cond):
    # symmetric positive semi-definite 4x4 matrices of a given eigenvalue ratio (rotated
    # diagonals): the shortcut by the Frobenius bound keeps the eigenvalues' decision on
    # either side of the limit of 1e12, and the inverse numpy.linalg.inv computes
    from istlung.analysis.sinusoid import _cond_sym, _conditioned_inverse

    rng = np.random.default_rng(int(10 * log_cond))
    q, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    a = (q * np.array([1.0, 3.0, 7.0, 10.0 ** log_cond])) @ q.T
    a = 0.5 * (a + a.T)
    unit = _conditioned_inverse(a)
    if _cond_sym(a) > 1e12:
        assert unit is None
    else:
        assert unit is not None
        assert unit.tobytes() == np.linalg.inv(a).tobytes()


def test_fit_sine_refuses_a_degenerate_design():
    # a quarter of a degree of the sine: the sine, the cosine and the drift are nearly
    # collinear with the constant
    t = np.linspace(100.0, 100.002, 20)
    with pytest.raises(IstlungError, match="spread over the forcing period"):
        fit_sine(t, np.sin(t), 2 * np.pi / 180.0)


# --------------------------------------------------------------------------- analyse()


@pytest.fixture(scope="module")
def rec180():
    return istlung.simulate("normal", Protocol(period=180.0))


def _with(rec, **changes):
    return dataclasses.replace(rec, **changes)


def _error(fragments, *args, **kwargs):
    with pytest.raises(IstlungError) as info:
        analyse(*args, **kwargs)
    msg = str(info.value)
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"
    return msg


def test_analyse_defaults_and_alias(rec180):
    res = analyse(rec180)
    assert isinstance(res, ISTResult)
    # the default reports the model-based fit with the tidal result beside it
    assert res.method == "model"
    assert set(res.methods) == {"model", "tidal"}
    assert res.methods["tidal"]["elv_l"] != res.elv
    assert res.period == 180.0  # from recording.meta
    # one period discarded, the two whole periods that remain analysed
    assert res.window == (180.0, 540.0)
    # breaths whose first sample and next inspiration lie in [180, 540] s: 72
    assert res.methods["tidal"]["n_breaths"] == 72
    assert res.n_breaths == 72 == len(res.breaths)
    assert res.warnings == [] and res.quality == "good"
    assert res.delay_s == 0.0 and res.response_time_s == 0.0
    tidal = analyse(rec180, method="tidal")
    assert "fresh_l" in tidal.breaths and tidal.n_breaths == 72
    assert analyze is analyse


def test_constant_concentration_is_an_error(rec180):
    _error(["fn2o is constant", "sinusoidally forced"],
           _with(rec180, fn2o=np.full_like(rec180.fn2o, 0.06)))


def test_a_window_without_finite_concentration_is_an_error(rec180):
    f = rec180.fn2o.copy()
    f[rec180.time_s >= 170.0] = np.nan
    _error(["fn2o has no finite samples in the analysis window [180, 540] s"],
           _with(rec180, fn2o=f), method="tidal", delay=0, response_time=0,
           flow_correction="none")


def test_window_concentration_range_is_numpys():
    from istlung.analysis._kernels import finite_range

    x = np.random.default_rng(2).normal(0.05, 0.01, 500)
    x[[3, 40, 41, 499]] = [np.nan, np.inf, -np.inf, np.nan]
    for a, b in ((0, 500), (10, 60), (38, 44), (41, 42), (200, 100), (490, 600)):
        y = x[a:b][np.isfinite(x[a:b])]
        want = (y.size, y.min(), y.max()) if y.size else (0, np.inf, -np.inf)
        assert finite_range(x, a, b) == want


def test_no_breaths_is_an_error(rec180):
    _error(["no breaths detected in the flow"],
           _with(rec180, flow_l_s=np.zeros_like(rec180.flow_l_s)))


@pytest.mark.parametrize(("method", "need"), [("tidal", 4), ("sinusoid", 5)])
def test_too_few_breaths_is_an_error(rec180, method, need):
    _error(["holds 3 valid breath(s)", f"needs at least {need}"], rec180, method=method,
           window=15.0)


def test_window_longer_than_recording_is_an_error(rec180):
    _error(["180 + 400 = 580 s exceeds the recording", "lasts 540 s",
            "at most 360 s"], rec180, window=400.0)
    _error(["window = -1 is invalid"], rec180, window=-1.0)
    _error(["discard = -5 is invalid"], rec180, discard=-5.0)


@pytest.mark.parametrize("bad", [0.0, -60.0, float("nan"), float("inf")])
def test_nonpositive_period_is_an_error(rec180, bad):
    _error(["period =", "is invalid", "> 0 [s]"], rec180, period=bad)


def test_missing_period_is_found_from_the_data_or_an_error(rec180):
    res = analyse(_with(rec180, meta={}), method="tidal")
    assert res.period == 180.0
    assert res.period_source.startswith("estimated from the inspired concentration")
    assert res.to_dict()["period_source"] == res.period_source
    assert analyse(rec180, method="tidal").period_source == "metadata"
    flat = np.random.default_rng(3).normal(0.06, 5e-4, rec180.fn2o.size)
    _error(["forcing period could not be found from the data", "--period"],
           _with(rec180, meta={}, fn2o=flat))


def test_period_shorter_than_four_breaths_is_an_error(rec180):
    _error(["period = 15 s is shorter than 4 breaths", "mean breath 5 s",
            "at least 20 s"], rec180, period=15.0, method="tidal")
    analyse(rec180, period=20.0, method="tidal")  # exactly 4 breaths is accepted


def test_period_longer_than_window_is_an_error(rec180):
    _error(["period = 400 s is longer than the analysis window (360 s)"], rec180, period=400.0,
           discard=180.0, window=360.0, method="tidal")
    # by default one period is discarded: nothing of a whole period remains
    _error(["after discarding 400 s the recording holds 140 s, less than one forcing "
            "period (400 s)"], rec180, period=400.0)


def test_unknown_method_and_option_are_errors(rec180):
    _error(["method = 'bohr' is invalid", "'auto', 'model', 'tidal', 'sinusoid'"], rec180,
           method="bohr")
    _error(["unknown option(s) drift for method 'tidal'", "hysteresis"], rec180, drift=False,
           method="tidal")
    _error(["unknown option(s) solver for method 'model'", "max_nfev"], rec180,
           method="model", solver="x")


def test_fewer_than_two_periods_warns(rec180):
    res = analyse(rec180, period=240.0, method="tidal", discard=180.0, window=360.0)
    assert any("holds 1.5 forcing periods" in w for w in res.warnings), res.warnings
    # exactly 2 periods: no warning
    assert analyse(rec180, period=180.0, method="tidal").warnings == []


def test_unstable_tidal_volume_warns():
    rec = istlung.simulate("normal", Protocol(period=180.0, vt_cv=0.15), seed=4)
    res = analyse(rec, method="tidal")
    assert any(w.startswith("unstable tidal volume") and "above 10 %" in w
               for w in res.warnings), res.warnings
    assert res.quality == "check"
    calm = istlung.simulate("normal", Protocol(period=180.0, vt_cv=0.05), seed=4)
    assert not any("tidal volume" in w for w in analyse(calm, method="tidal").warnings)


def test_poor_fit_warns():
    # N2O noise of 0.01 (a third of the forcing amplitude) swamps the breath-to-breath
    # differences the tidal regression uses: r2 ~ 0.6
    rec = istlung.simulate("normal", Protocol(period=180.0, noise_f=0.01), seed=5)
    res = analyse(rec, method="tidal")
    assert any(w.startswith("unreliable: poor fit: the tidal") for w in res.warnings), \
        res.warnings
    assert res.quality == "unreliable"
    # the sinusoid fit averages over the window; it needs far more noise (0.05: r2 ~ 0.84)
    assert not any("poor fit" in w for w in analyse(rec, method="sinusoid").warnings)
    loud = istlung.simulate("normal", Protocol(period=180.0, noise_f=0.05), seed=2)
    res = analyse(loud, method="sinusoid")
    assert any(w.startswith("unreliable: poor fit: the end-tidal sine fit")
               for w in res.warnings)


def test_invalid_breaths_are_dropped_with_a_warning(rec180):
    q = rec180.flow_l_s.copy()
    t = rec180.time_s
    q[(t > 301.0) & (t < 301.3)] = np.nan  # inside the expiration of the breath at 300 s
    res = analyse(_with(rec180, flow_l_s=q), method="tidal")
    assert any(w.startswith("1 invalid breath(s) dropped") for w in res.warnings)
    assert res.n_breaths == 71
    clean = analyse(rec180, method="tidal")
    # one breath (and the two equations that use it) fewer: the estimates barely move
    assert res.elv == pytest.approx(clean.elv, rel=0.01)
    assert res.qp == pytest.approx(clean.qp, rel=0.01)
    s_res = analyse(_with(rec180, flow_l_s=q), method="sinusoid")
    assert any("1 invalid breath" in w for w in s_res.warnings)


def test_model_method_dispatches(rec180, monkeypatch):
    calls = {}
    sentinel = object()

    def fake_model_fit(recording, **kwargs):
        calls["recording"] = recording
        calls.update(kwargs)
        return sentinel

    # analyse() looks model_fit up in its own module (imported there at module level)
    monkeypatch.setattr(sys.modules["istlung.analysis.api"], "model_fit", fake_model_fit)
    with pytest.raises(AttributeError):
        # the sentinel is not an ISTResult: analyse() fails when it judges it
        analyse(rec180, method="model", discard=120.0, window=300.0, ostwald=0.5,
                max_nfev=7)
    rec = calls.pop("recording")
    np.testing.assert_array_equal(rec.fn2o, rec180.fn2o)
    assert calls == dict(period=180.0, discard=120.0, window=300.0, ostwald=0.5,
                         max_nfev=7, response_time=0.0)


# --------------------------------------------------------------------------- ISTResult


def test_result_to_dict_is_json_ready(rec180):
    res = analyse(rec180, method="sinusoid")
    d = res.to_dict()
    assert set(RESULT_KEYS) <= set(d)
    assert set(d) - set(RESULT_KEYS) == {"period_s", "period_source", "window_s", "quality",
                                         "delay_s", "response_time_s", "notes",
                                         "conditioning", "methods"}
    assert d["quality"] == "good" and d["delay_s"] == 0.0
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    assert d["method"] == "sinusoid" and d["n_breaths"] == 72
    assert d["window_s"] == [180.0, 540.0]
    nan = dataclasses.replace(res, qp=float("nan")).to_dict()
    assert nan["qp_l_min"] is None


def test_result_str_is_readable(rec180):
    res = analyse(rec180, method="tidal")
    text = str(res)
    assert "tidal method" in text and "72 breaths" in text
    assert f"VD  = {res.vd:.4f}" in text and "L/min" in text
    assert "warnings: none" in text
    warned = dataclasses.replace(res, warnings=["something odd"])
    assert "- something odd" in str(warned)
