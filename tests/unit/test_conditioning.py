"""Conditioning of recorded signals: each check and correction on its own."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.signal import lfilter

import istlung
from istlung.analysis import _conditioning_kernels
from istlung.analysis.api import ImplausibleResult, analysis_window, judge
from istlung.analysis.breaths import detect_breaths
from istlung.analysis.conditioning import (
    _consistent_steps,
    _fit_steps,
    _phases,
    _step_response,
    _step_sums,
    _step_windows,
    _StepSums,
    balance_flow,
    check_concentration,
    check_flow_scale,
    check_sign,
    check_time_axis,
    condition,
    deconvolution_lag,
    deconvolve,
    estimate_analyser,
)
from istlung.analysis.result import ISTResult
from istlung.errors import IstlungError
from istlung.model.artefacts import analyser
from reference_breaths import awkward_flow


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


@pytest.mark.parametrize("flip", [1.0, -1.0])
def test_inspiration_sign_allows_for_a_slow_analyser(rec, flip):
    # 1.2 s of delay and a 0.2 s response on short inspirations: unshifted, the
    # inspired gas is seen mostly during the expirations and the sign reads
    # wrong or not at all (checked below); with the delays tried it reads right
    f = analyser(np.asarray(rec.fn2o), 100.0, 1.2, 0.2)
    w = 2 * np.pi / 180.0
    sign, ratio = check_sign(rec.time_s, flip * rec.flow_l_s, f, w)
    assert sign == flip
    assert (ratio < 0.8) if flip > 0 else (ratio > 1.25)
    unshifted, _ = check_sign(rec.time_s, flip * rec.flow_l_s, f, w, max_delay=0.0)
    assert unshifted != flip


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


def _full_step_fit(monkeypatch):
    """Make :func:`estimate_response` run the step fit even where the steps show
    no analyser response."""
    from istlung.analysis import _conditioning_kernels as kern

    monkeypatch.setattr(kern, "steps_at_samples", lambda *args: False)


def _steps_at_samples(r) -> bool:
    from istlung.analysis import _conditioning_kernels as kern
    from istlung.analysis.conditioning import NO_RESPONSE_BEND, _median_dt

    t, q = np.asarray(r.time_s, dtype=float), np.asarray(r.flow_l_s, dtype=float)
    t0, width, _ = _step_windows(t, q, _phases(t, q), 1.6, vol=np.asarray(r.volume_l))
    return bool(kern.steps_at_samples(t, np.asarray(r.fn2o, dtype=float), t0, width,
                                      _median_dt(t), NO_RESPONSE_BEND))


def test_steps_without_analyser_response_skip_the_fit_with_its_answer(rec, monkeypatch):
    # a simulated recording switches the gas at the sample the flow reverses
    assert _steps_at_samples(rec)
    est = istlung.analysis.conditioning.estimate_response(rec)
    _full_step_fit(monkeypatch)
    full = istlung.analysis.conditioning.estimate_response(rec)
    assert (est.delay, est.time_constants) == (full.delay, full.time_constants) == (0.0, (0.0,))
    # the residual at no delay and no response, on every step (the full fit's
    # leaves out outlier breaths): the same to a percent
    assert est.rel_rss == pytest.approx(full.rel_rss, rel=0.01)


@pytest.mark.parametrize("spread", [0.0, 0.01])
def test_residual_at_no_response_is_the_step_fits(rec, spread):
    from istlung.analysis.conditioning import _residual_at_zero

    t, q = np.asarray(rec.time_s, dtype=float), np.asarray(rec.flow_l_s, dtype=float)
    f = np.array(rec.fn2o, dtype=float)
    t0, _, ti_n = _step_windows(t, q, _phases(t, q), 1.6)
    t0 = t0 + 0.003                      # steps off the samples, sharp or spread
    width = np.full(t0.size, spread)
    f[np.searchsorted(t, t0[4]) + 20] = np.nan   # a gap drops that window
    # the first window reaches back to before the recording's first sample
    first = int(np.searchsorted(t, t0[0])) - 10
    t, f = t[first:], f[first:]
    sums = _step_sums(t, f, t0, width, ti_n, 0.3, 0.0, 0.01)
    assert sums.arrays[0].shape[0] == t0.size - 1
    assert sums.arrays[5][0] > 21 and sums.arrays[7][0] > 0.01 * sums.arrays[7].mean()
    ref = sums.table([0.0], [0.0])[0, 0] / sums.total
    # one pass of raw moments against the centred windows: agreement to rounding
    assert _residual_at_zero(t, f, t0, width, ti_n, 0.3, 0.01) == pytest.approx(ref, rel=1e-9)


@pytest.mark.parametrize(("delay", "tau"), [(0.01, 0.0), (0.005, 0.0), (0.0, 0.005),
                                            (0.0, 0.01), (0.0, 0.002), (0.3, 0.1)])
def test_a_delay_or_response_of_a_fraction_of_a_sample_is_fitted(rec, delay, tau,
                                                                  monkeypatch):
    # one sample interval (100 Hz) of delay, half of one, a time constant of a
    # fifth, a half and a whole sample interval: each one moves or bends the steps
    r = dataclasses.replace(rec, fn2o=analyser(rec.fn2o, 100.0, delay, tau))
    assert not _steps_at_samples(r)
    est = istlung.analysis.conditioning.estimate_response(r)
    _full_step_fit(monkeypatch)
    assert est == istlung.analysis.conditioning.estimate_response(r)
    if delay == 0.01 or tau == 0.01:
        # a whole sample interval is resolved: a tenth of a sample on either
        assert est.delay == pytest.approx(delay, abs=0.001)
        assert est.time_constants[0] == pytest.approx(tau, abs=0.001)


@pytest.mark.parametrize("name", ["delay_0.1s", "tau_0.05s", "rise_0.25s", "delay_tau",
                                  "combination_1", "combination_3", "combination_6",
                                  "combination_7"])
def test_realistic_analyser_recordings_never_skip_the_step_fit(name, monkeypatch):
    # cases of the generator with a delay, a first-order or a two-stage response
    # (the combinations: 0.05 s and 0.3 s; 0.03 s with noise; 0.1 s and a 0.4 s
    # rise; 0.1 s at 200 Hz)
    from istlung.analysis import _conditioning_kernels as kern
    from realistic.generator import make_case, random_combination

    case = (random_combination(int(name.split("_")[1])) if name.startswith("combination")
            else make_case(name))
    seen = []
    check = kern.steps_at_samples
    monkeypatch.setattr(kern, "steps_at_samples", lambda *a: seen.append(check(*a)) or False)
    condition(case.recording, case.period)
    assert seen == [False]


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


def _direct_rss(sums: _StepSums, d: float, tau: float) -> float:
    """The step fit's residual evaluated sample by sample (the definition)."""
    r, m, rc, yp, width, n, srr, syy = sums.arrays
    u = _step_response(r - d, tau, width) * m
    su, sru, suy = u.sum(1), (rc * u).sum(1), (u * yp).sum(1)
    suu = (u * u).sum(1) - su * su / n - sru * sru / srr
    good = suu > 1e-12
    return float(np.where(good, syy - suy ** 2 / np.where(good, suu, 1.0), syy).sum())


def test_compiled_step_fit_is_the_direct_residual():
    rng = np.random.default_rng(1)
    r = np.sort(rng.uniform(-0.3, 1.5, (7, 50)), axis=1)
    r[0] = np.linspace(-0.3, 1.5, 50)      # one evenly sampled row
    m = (rng.random(r.shape) > 0.1).astype(float)
    y = rng.standard_normal(r.shape) * m
    width = np.where(rng.random(7) > 0.5, 0.02, 0.0)
    n = m.sum(1)
    rc = np.where(m > 0, r - ((m * r).sum(1) / n)[:, None], 0.0)
    srr = (rc * rc).sum(1)
    yc = np.where(m > 0, y - ((m * y).sum(1) / n)[:, None], 0.0)
    yp = yc - ((rc * yc).sum(1) / srr)[:, None] * rc
    sums = _StepSums(r, m, rc, yp, width, n, srr, (yp * yp).sum(1))
    ds, taus = np.linspace(0.0, 0.8, 17), np.array([0.0, 0.005, 0.05, 0.2, 1.0])
    ref = np.array([[_direct_rss(sums, d, tau) for tau in taus] for d in ds])
    # suffix sums reorder the additions: agreement to rounding
    np.testing.assert_allclose(sums.table(ds, taus), ref, rtol=1e-10)
    np.testing.assert_allclose(sums.rows(ds, 0.05).sum(axis=0), ref[:, 2], rtol=1e-10)
    one = _conditioning_kernels.rss_one(*sums.args, 0.3, 0.2)
    assert one == pytest.approx(_direct_rss(sums, 0.3, 0.2), rel=1e-10)


def test_conditioning_breaths_are_detect_breaths(rec):
    rng = np.random.default_rng(3)
    flows = [(rec.time_s, rec.flow_l_s), (rec.time_s, -rec.flow_l_s)]
    for k in range(60):
        flows.append(awkward_flow(rng, k, n_min=50))
    for t, q in flows:
        ref, got = detect_breaths(t, q), _phases(t, q)
        for c in ("i_insp", "i_exp", "i_end"):
            np.testing.assert_array_equal(got[c].to_numpy(), ref[c].to_numpy())


def _square_breaths(fs: float, switch_frac: float, n_breaths: int = 12):
    """Square flow (0.35 L/s in for 2 s, -0.2 L/s out for 3.5 s, breath 5.5 s)
    whose switches fall ``switch_frac`` into a sample interval; the exact
    volume and the switch times [s]."""
    dt = 1.0 / fs
    t = np.arange(int(n_breaths * 5.5 * fs)) * dt
    starts = (np.arange(1, n_breaths) * 5.5 // dt + switch_frac) * dt
    ph = np.searchsorted(starts, t, side="right") - 1
    since = t - starts[np.maximum(ph, 0)]
    q = np.where((ph >= 0) & (since < 2.0), 0.35, -0.2)
    fine = np.arange(int(t[-1] / 1e-4) + 1) * 1e-4
    phf = np.searchsorted(starts, fine, side="right") - 1
    qf = np.where((phf >= 0) & (fine - starts[np.maximum(phf, 0)] < 2.0), 0.35, -0.2)
    vol = np.interp(t, fine, np.concatenate(([0.0], np.cumsum(qf[1:]) * 1e-4)))
    return t, q, vol, starts


def test_a_square_flow_switch_is_located_from_the_volume():
    t, q, vol, starts = _square_breaths(10.0, 0.37)
    br = detect_breaths(t, q)
    t0, spread, _ = _step_windows(t, q, br, 1.0, vol=vol)
    truth = starts[np.searchsorted(starts, t0 - 0.05)]
    # the volume integrates the flow between the samples (to the 0.1 ms grid)
    np.testing.assert_allclose(t0, truth, atol=2e-4)
    assert np.all(spread == 0.0)
    # a volume integrated from the samples says nothing: the middle, spread over dt
    t0, spread, _ = _step_windows(t, q, br, 1.0, vol=_integral(t, q))
    np.testing.assert_allclose(t0 - truth, 0.5 * 0.1 - 0.37 * 0.1, atol=1e-9)
    np.testing.assert_allclose(spread, 0.1)


def _halfsine_flow(fs: float, noise: float, seed: int = 0, n_breaths: int = 150):
    """Half-sine inspirations (1.8 s, peak 0.6 L/s) after expirations that
    reach zero flow linearly (3.2 s); flow noise ``noise`` [L/s]; the breath
    starts [s]."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(n_breaths * 5.0 * fs)) / fs
    starts = 0.7 + np.arange(n_breaths) * 5.0 + rng.uniform(0, 1, n_breaths) / fs
    k = np.searchsorted(starts, t, side="right") - 1
    s = t - starts[np.maximum(k, 0)]
    ins = (k >= 0) & (s < 1.8)
    q = np.where(ins, 0.6 * np.sin(np.pi * s / 1.8),
                 -0.4 * (1.0 - np.exp(-1.2 * (5.0 - s))) / (1.0 - np.exp(-1.2 * 3.2)))
    return t, q + noise * rng.standard_normal(t.size), starts


@pytest.mark.parametrize(("fs", "noise", "bias_ms"), [(100.0, 0.0, 1.5), (25.0, 0.01, 3.0)])
def test_a_smooth_rise_start_is_unbiased_under_flow_noise(fs, noise, bias_ms):
    t, q, starts = _halfsine_flow(fs, noise)
    br = _phases(t, q)
    t0, spread, _ = _step_windows(t, q, br, 1.0, n_max=1000)
    later = t0 > 3.0                       # the first breath follows no expiration
    t0, spread = t0[later], spread[later]
    err = t0 - starts[np.argmin(np.abs(starts[None, :] - t0[:, None]), axis=1)]
    assert np.all(spread == 0.0)
    # the old straight line through the 10-40 % band was 3 ms early without noise
    # and 7 ms early at 25 Hz with 0.01 L/s noise; the mean of 150 breaths has a
    # standard error of about 1.5 ms in the noisy case, so the bound is 2 SE
    assert abs(1e3 * np.median(err)) < bias_ms


def test_breaths_whose_flow_timing_is_off_are_refitted_without():
    proto = istlung.Protocol(period=180.0, duration=300.0, delay=0.3, response_time=0.1)
    r = istlung.simulate("normal", proto, truth=False)
    t, q, f = r.time_s, r.flow_l_s, r.fn2o
    br = detect_breaths(t, q)
    t0, width, ti = _step_windows(t, q, br, 1.6, vol=r.volume_l)
    off = np.zeros(t0.size)
    off[::12] = -0.08                       # every 12th step timed 80 ms early
    bad = np.flatnonzero(off)

    def fit(sums):
        return _fit_steps(sums, 0.01, 1.6, None, None, 1.0)[0]

    sums = _step_sums(t, f, t0 + off, width, ti - off, 0.3, 0.3, 0.01)
    clean = fit(_step_sums(t, f, t0, width, ti, 0.3, 0.3, 0.01))
    d_all = fit(sums)
    keep = _consistent_steps(sums, d_all, 0.1, 0.01)
    # every mistimed breath goes (a few with a small step, whose timing is not
    # resolved, may go too)
    assert keep is not None and not set(keep) & set(bad)
    assert len(keep) >= t0.size - bad.size - 8
    # the mistimed breaths pull the joint fit (by 0.8 ms here); without them it is
    # the clean fit's to a tenth of that
    refit = fit(sums.subset(keep))
    assert abs(d_all - clean) > 5e-4
    assert abs(refit - clean) < 0.1 * abs(d_all - clean)


def test_deconvolved_concentration_is_advanced_by_its_lag():
    fs, tau = 25.0, 0.15
    t = np.arange(0, 60.0, 1.0 / fs)
    x = 0.06 + 0.03 * np.sin(2 * np.pi * t / 3.0)
    y = analyser(x, fs, 0.0, tau)          # a continuous first-order analyser
    lag = deconvolution_lag(1.0 / fs, tau)
    # half a sample interval for a slow analyser, less for a fast one
    assert lag == pytest.approx(0.02, abs=1e-3)
    assert deconvolution_lag(0.01, 0.002) < 0.002 and deconvolution_lag(0.01, 0.0) == 0.0
    xd = deconvolve(t, y, tau)
    late = t > 2.0
    shifted = np.interp(t + lag, t, xd)[late & (t < t[-1] - 1.0)]
    err_plain = np.abs(xd[late] - x[late]).max()
    err_shifted = np.abs(shifted - x[late & (t < t[-1] - 1.0)]).max()
    # unshifted the half-sample lag leaves 0.03 * 2 pi / 3 * 0.02 = 1.3e-3; advanced,
    # only the interpolation's curvature error is left
    assert err_plain > 1e-3
    assert err_shifted < 1e-4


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


def test_a_time_axis_that_goes_back_is_refused_before_the_window_takes_it_as_checked():
    # analyse() tells analysis_window the time axis is increasing once the flow
    # checks passed: those checks must refuse one that is not
    rec = istlung.simulate("normal", istlung.Protocol(period=60.0, duration=240.0))
    t = rec.time_s.copy()
    t[5000], t[5001] = t[5001], t[5000]
    bad = dataclasses.replace(rec, time_s=t, truth=None)
    with pytest.raises(IstlungError, match="strictly increasing"):
        istlung.analyse(bad, method="tidal")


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


def test_steps_lost_in_noise_are_not_used_for_the_analyser():
    # N2O noise of SD 0.05, larger than the forcing sine's 0.03: the step fit explains
    # almost none of the windows' variance, and whatever delay it finds is noise
    loud = istlung.simulate("normal", istlung.Protocol(period=180.0, noise_f=0.05), seed=2,
                            truth=False)
    cond = condition(loud, 180.0)
    assert cond.info["delay_s"] == 0.0 and cond.info["response_time_s"] == 0.0
    assert any("lost in noise" in w for w in cond.warnings)
    # ordinary analyser noise keeps its estimate
    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, noise_f=0.002, delay=0.3),
                           seed=2, truth=False)
    quiet = condition(rec, 180.0)
    assert quiet.info["delay_s"] == pytest.approx(0.3, abs=0.02)
    assert not any("lost in noise" in w for w in quiet.warnings)


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan"), float("inf")])
def test_estimate_response_refuses_an_impossible_sample_interval(dt):
    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, duration=200.0),
                           truth=False)
    with pytest.raises(istlung.IstlungError, match="sample_interval .* is invalid"):
        istlung.analysis.conditioning.estimate_response(rec, sample_interval=dt)
