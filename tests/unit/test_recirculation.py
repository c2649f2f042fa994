"""Venous recirculation: the body transfer function and the corrected classic fits.

``H(ω)`` is checked against a long simulation of the body compartments alone
(an ODE integration independent of the closed form) and against a direct sum
over the standard body's table; the corrected tidal and sinusoid fits are
checked on synthetic breath tables built to satisfy their equations exactly
with that ``H``.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pandas as pd
import pytest
from scipy.integrate import solve_ivp

import istlung
from istlung import Body, IstlungError, Protocol
from istlung.analysis import analyse, sinusoid_fit, tidal_fit
from istlung.analysis import recirculation as rc
from istlung.analysis.recirculation import body_transfer, solve_with_recirculation
from istlung.parameters import standard_body

LAM = 0.47

#: The standard 70 kg man, typed in from the specification's table:
#: blood volume [L], tissue volume [L], tissue-blood partition, flow fraction.
TABLE = [(0.15, 1.4, 1.1, 0.14), (2.0, 4.6, 1.0, 0.61), (1.2, 33.0, 1.2, 0.18),
         (0.4, 14.5, 2.3, 0.055), (0.25, 12.0, 1.0, 0.015)]


def _h_sum(omega: float, qp_l_min: float) -> complex:
    """H by direct summation over TABLE: sum q_k / (1 + i w tau_k), tau_k = V*_k/(q_k Q)."""
    q = qp_l_min / 60.0
    return sum(f / (1 + 1j * omega * (vb + kap * vt) / (f * q)) for vb, vt, kap, f in TABLE)


def _h_ode(period: float, qp_l_min: float, body: Body | None = None) -> complex:
    """H from integrating V*_k dC_k/dt = q_k Q (C_a - C_k) with C_a = cos(w t).

    Started from rest and run 150 000 s (15 times the slowest time constant, 9 800 s,
    so the start-up transient is below 1e-6 of itself); the complex amplitude of
    C_v = sum q_k C_k is fitted over the last two periods."""
    b = body or standard_body()
    vstar = np.asarray(b.effective_volume)
    flow = np.asarray(b.flow_fraction) * qp_l_min / 60.0
    w = 2 * math.pi / period

    def rhs(t, c):
        return flow * (math.cos(w * t) - c) / vstar

    t1 = 150_000.0
    t_eval = np.linspace(t1 - 2 * period, t1, 401)
    sol = solve_ivp(rhs, (0.0, t1), np.zeros(vstar.size), method="DOP853", rtol=1e-10,
                    atol=1e-13, t_eval=t_eval, max_step=period / 8)
    cv = np.asarray(b.flow_fraction) @ sol.y
    x = np.column_stack((np.cos(w * t_eval), np.sin(w * t_eval)))
    c, s = np.linalg.lstsq(x, cv, rcond=None)[0]
    return complex(c, -s)  # c cos + s sin = Re{(c - i s) e^{iwt}}


def test_standard_body_matches_the_table():
    b = standard_body()
    np.testing.assert_allclose(b.effective_volume, [vb + k * vt for vb, vt, k, _ in TABLE])
    np.testing.assert_allclose(b.flow_fraction, [f for *_, f in TABLE])


def test_standard_body_at_180_s_returns_16_percent_78_degrees_late():
    # The specification's check, given to two figures: |H| ~ 0.16, lag ~ 78 deg.
    h = body_transfer(2 * math.pi / 180.0, 5.0)
    assert abs(h) == pytest.approx(0.16, abs=0.005)  # half a unit of the last figure
    assert math.degrees(cmath.phase(h)) == pytest.approx(-78.0, abs=0.5)
    assert h.real > 0.0 > h.imag  # convention e^{+iwt}: a lag is a negative phase


@pytest.mark.parametrize(("period", "qp"), [(180.0, 5.0), (60.0, 5.0), (180.0, 3.0),
                                            (600.0, 8.0)])
def test_body_transfer_matches_a_simulation_of_the_body(period, qp):
    h = body_transfer(2 * math.pi / period, qp)
    # the ODE is integrated to rtol 1e-10; the fitted amplitude is good to ~1e-7
    assert abs(h - _h_ode(period, qp)) < 1e-6
    assert abs(h - _h_sum(2 * math.pi / period, qp)) < 1e-12


def test_body_transfer_of_a_user_body_and_limits():
    b = Body(names=("a", "b", "c"), blood_volume=(1.0, 0.5, 0.0), tissue_volume=(3.0, 10.0, 4.0),
             partition=(1.5, 2.0, 1.0), flow_fraction=(0.7, 0.3, 0.0))
    assert abs(body_transfer(2 * math.pi / 90.0, 4.0, b) - _h_ode(90.0, 4.0, b)) < 1e-6
    # a compartment without flow returns nothing; at zero frequency all returns
    assert body_transfer(0.0, 4.0, b) == pytest.approx(1.0, abs=1e-15)
    assert body_transfer(0.0, 4.0, b.to_dict()) == pytest.approx(1.0, abs=1e-15)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(IstlungError, match="qp = .* is invalid"):
            body_transfer(0.1, bad)
    with pytest.raises(IstlungError, match="omega"):
        body_transfer(-0.1, 5.0)
    with pytest.raises(IstlungError, match="body must be an istlung Body"):
        body_transfer(0.1, 5.0, body="standard")


def test_iteration_stops_converges_and_warns():
    calls = []

    def slow(h):
        calls.append(h)
        return 5.0 + 1e-3 * len(calls)  # never settles

    qp, h, it, warning = solve_with_recirculation(slow, 0.03, mode="standard")
    assert it == rc.MAX_ITERATIONS == len(calls) and "did not converge" in warning
    assert calls[0] == 0j  # the first fit is uncorrected

    qp, h, it, warning = solve_with_recirculation(lambda h: -2.0, 0.03)
    assert (qp, h, it) == (-2.0, 0j, 1) and "not applied" in warning and "Qp = -2" in warning

    qp, h, it, warning = solve_with_recirculation(lambda h: 4.0, 0.03, mode="none")
    assert (qp, h, it, warning) == (4.0, 0j, 1, "")
    with pytest.raises(IstlungError, match="recirculation = 'full' is invalid"):
        solve_with_recirculation(lambda h: 4.0, 0.03, mode="full")


def test_iteration_uses_body_transfer_at_every_step():
    b = Body(names=("a", "b"), blood_volume=(1.0, 0.5), tissue_volume=(3.0, 10.0),
             partition=(1.5, 2.0), flow_fraction=(0.6, 0.4))
    for body in (None, b):
        seen = []

        def qp_of(h):
            return 4.0 + 3.0 * h.real - 0.5 * h.imag   # a contraction with a fixed point

        def fit(h, seen=seen):
            seen.append(h)
            return qp_of(h)

        qp, h, it, _ = solve_with_recirculation(fit, 2 * math.pi / 120.0, body)
        assert it == len(seen) >= 4 and qp == qp_of(h)
        # every correction is exactly body_transfer at the previous fit's Qp
        for k in range(1, it):
            assert seen[k] == body_transfer(2 * math.pi / 120.0, qp_of(seen[k - 1]), body)
        assert h == seen[-1]
    with pytest.raises(IstlungError, match="omega"):
        solve_with_recirculation(lambda h: 5.0, float("nan"))


@pytest.mark.parametrize("m", [1, 2, 3, 4, 5, 7, 8, 9, 13, 64, 65, 100])
def test_transfer_has_the_bits_of_the_numpy_sum(m):
    # the scalar H must equal NumPy's np.sum(q / (1 + i w tau)) bit for bit (the same
    # fits as before it, the same study tables), for any number of compartments
    rng = np.random.default_rng(m)
    for _ in range(300):
        frac = rng.dirichlet(np.ones(m))
        vstar = rng.uniform(0.05, 60.0, m) * rng.choice([1e-3, 1.0, 10.0], m)
        w = 2 * math.pi / rng.uniform(5.0, 2000.0) * rng.choice([0.0, 1.0, 1e3])
        qp = rng.uniform(0.05, 40.0)
        want = complex(np.sum(frac / (1.0 + 1j * w * (vstar / (frac * (qp / 60.0))))))
        got = rc._transfer(w, qp, tuple(frac.tolist()), tuple(vstar.tolist()))
        assert (got.real, got.imag) == (want.real, want.imag)
        assert repr(got) == repr(want)  # signed zeros too
    b = standard_body()
    assert body_transfer(0.0, 5.0, b) == 1.0


def test_solve_2x2_has_the_bits_of_numpy_solve():
    from istlung.analysis.sinusoid import solve_2x2

    rng = np.random.default_rng(7)
    for k in range(3000):
        m = rng.normal(size=(2, 2)) * rng.choice([1e-3, 1.0, 1e3], size=(2, 2))
        if k % 3 == 0:          # small integers: equal pivots (no row swap on a tie)
            m = rng.integers(-3, 4, size=(2, 2)).astype(float)
        b = rng.normal(size=2)
        try:
            want = np.linalg.solve(m, b)
        except np.linalg.LinAlgError:
            with pytest.raises(np.linalg.LinAlgError):
                solve_2x2(m[0, 0], m[0, 1], m[1, 0], m[1, 1], b[0], b[1])
            continue
        got = solve_2x2(m[0, 0], m[0, 1], m[1, 0], m[1, 1], b[0], b[1])
        assert got == (want[0], want[1])


def test_inverse_2x2_and_slope_have_the_bits_of_numpy():
    from istlung.analysis.sinusoid import inverse_2x2

    rng = np.random.default_rng(11)
    for k in range(3000):
        m = rng.normal(size=(2, 2)) * rng.choice([1e-3, 1.0, 1e3], size=(2, 2))
        if k % 3 == 0:          # small integers: ties and singular matrices
            m = rng.integers(-3, 4, size=(2, 2)).astype(float)
        try:
            want = np.linalg.inv(m)
        except np.linalg.LinAlgError:
            with pytest.raises(np.linalg.LinAlgError):
                inverse_2x2(*m.ravel())
            continue
        assert np.array_equal(inverse_2x2(*m.ravel()), want)
    frac = np.asarray(standard_body().flow_fraction)
    vstar = np.asarray(standard_body().effective_volume)
    for w in (0.0, 2 * math.pi / 60.0, 2 * math.pi / 180.0, 3.0):
        for qp in (0.3, 5.0, 25.0):
            x = 1j * w * (vstar / (frac * (qp / 60.0)))
            want = complex(np.sum(frac * x / (1.0 + x) ** 2)) / qp
            assert repr(rc.body_transfer_slope(w, qp)) == repr(want)


def test_tidal_normal_sums_solve_the_least_squares_of_the_design():
    from istlung.analysis.tidal import _normal_sums_solver

    rng = np.random.default_rng(3)
    n = 70
    col0, base, zr, zi, y = (rng.normal(size=n) for _ in range(5))
    solve = _normal_sums_solver(col0, base, zr, zi, y)
    for h in (0j, 0.03 - 0.16j, 0.5 + 0.2j):
        col1 = base + h.real * zr - h.imag * zi
        coef = np.linalg.lstsq(np.column_stack((col0, col1)), y, rcond=None)[0]
        # the normal equations of a well-conditioned design: rounding only
        assert solve(h) == pytest.approx(60.0 * coef[1], rel=1e-12)
    with pytest.raises(IstlungError, match="singular"):
        _normal_sums_solver(col0, col0, zr, zi, y)(0j)


# ------------------------------------------------------------------ synthetic tables


def _table(n=72, tb=5.0, ti=2.0, vt=0.7, t0=180.0) -> pd.DataFrame:
    k = np.arange(n)
    ts = t0 + k * tb
    return pd.DataFrame(dict(
        i_insp=(ts * 100).astype(int), i_exp=((ts + ti) * 100).astype(int),
        i_end=((ts + tb) * 100).astype(int), t_start=ts, t_exp=ts + ti, t_end=ts + tb,
        duration_s=np.full(n, tb), vi_l=np.full(n, vt), ve_l=np.full(n, vt),
        valid=np.ones(n, dtype=bool)))


def _tidal_case(period, va=2.5, vd=0.15, qp=5.0, amp=0.015, lag=0.6, drift=0.0):
    """Breath table and fresh integrals satisfying the tidal equation exactly with the
    recirculating mixed-venous level M + Re{H a e^{iwt}} at mid-breath, H at qp."""
    tab = _table()
    w = 2 * math.pi / period
    t_end = tab["t_end"].to_numpy()
    t_mid = 0.5 * (tab["t_start"].to_numpy() + t_end)
    fet = 0.058 + amp * np.sin(w * t_end - lag) + drift * (t_end - t_end.mean())
    a_hat = -1j * amp * cmath.exp(-1j * lag)  # amp sin(wt - lag) = Re{a_hat e^{iwt}}
    fv = 0.058 + np.real(_h_sum(w, qp) * a_hat * np.exp(1j * w * t_mid))
    ve, tn = tab["ve_l"].to_numpy(), tab["duration_s"].to_numpy()
    fresh = np.full(len(tab), np.nan)
    fresh[1:] = (ve[1:] * fet[1:] - vd * fet[:-1] - va * (fet[:-1] - fet[1:])
                 - LAM * qp / 60.0 * tn[1:] * (fv[1:] - fet[1:]))
    return tab.assign(fet=fet), fresh


@pytest.mark.parametrize("period", [60.0, 180.0])
@pytest.mark.parametrize("drift", [0.0, 1e-5])
def test_tidal_fit_recovers_a_recirculating_lung_exactly(period, drift):
    tab, fresh = _tidal_case(period, drift=drift)
    fit = tidal_fit(tab, fresh, 0.15, ostwald=LAM, period=period)
    # the iteration stops when Qp moves by < 1e-6 L/min, and each step shrinks the
    # error ~10-fold: 1e-6 relative bounds what is left
    assert fit["elv"] == pytest.approx(2.5, rel=1e-6)
    assert fit["qp"] == pytest.approx(5.0, rel=1e-6)
    assert fit["r2"] == pytest.approx(1.0, abs=1e-9)
    h = _h_sum(2 * math.pi / period, 5.0)
    assert fit["h_abs"] == pytest.approx(abs(h), rel=1e-5)
    assert fit["h_phase_deg"] == pytest.approx(math.degrees(cmath.phase(h)), abs=1e-3)
    assert fit["recirculation"] == "standard" and 2 <= fit["recirculation_iterations"] <= 10
    assert fit["warnings"] == []
    # the classic fit reads the returning tracer as a different lung (ELV +0.8 % at
    # 60 s, more at 180 s): far outside the 1e-6 of the corrected fit
    classic = tidal_fit(tab, fresh, 0.15, ostwald=LAM, recirculation="none")
    assert abs(classic["elv"] / 2.5 - 1) > 0.005


def test_tidal_fit_needs_the_period_for_the_correction():
    tab, fresh = _tidal_case(180.0)
    with pytest.raises(IstlungError, match="needs the forcing period"):
        tidal_fit(tab, fresh, 0.15)
    with pytest.raises(IstlungError, match="recirculation = 'body' is invalid"):
        tidal_fit(tab, fresh, 0.15, period=180.0, recirculation="body")


def _sine_case(period, va_dot=0.11, qp=5.0, vol=2.925, vd=0.15, vt=0.7, tb=5.0):
    """End-tidal and inspired series of the continuous model with F_v = M + H a_A:
    i w V a_A = V_A' (a_I - a_A) + lam Q (H - 1) a_A, so a_I / a_A = z below."""
    n = int(round(360.0 / tb))
    tab = _table(n, tb=tb, vt=vt)
    tab["duration_s"] = (vt - vd) / va_dot
    w = 2 * math.pi / period
    h = _h_sum(w, qp)
    z = (va_dot + LAM * qp / 60.0 * (1 - h) + 1j * w * vol) / va_dot
    t_end = tab["t_end"].to_numpy()
    t_i = 0.5 * (tab["t_start"] + tab["t_end"]).to_numpy()
    fi = 0.06 + 0.03 * np.sin(w * t_i)
    fe = 0.058 + 0.03 / abs(z) * np.sin(w * t_end - cmath.phase(z))
    return tab.assign(fi_mean=fi, fet=fe), h


@pytest.mark.parametrize("period", [60.0, 180.0])
def test_sinusoid_fit_recovers_a_recirculating_lung_exactly(period):
    tab, h = _sine_case(period)
    fit = sinusoid_fit(tab, period, 0.15, ostwald=LAM)
    # ELV = V - (V_T + V_D) / 2 (Sainsbury); tolerance as for the tidal fit
    assert fit["elv"] == pytest.approx(2.925 - 0.425, rel=1e-6)
    assert fit["qp"] == pytest.approx(5.0, rel=1e-6)
    assert fit["h_abs"] == pytest.approx(abs(h), rel=1e-5)
    classic = sinusoid_fit(tab, period, 0.15, ostwald=LAM, recirculation="none")
    # without the correction: H's lag reads as volume, Re H as less blood flow
    assert classic["elv"] > fit["elv"] and classic["qp"] < fit["qp"]
    assert classic["h_abs"] == 0.0 and classic["recirculation_iterations"] == 1


def test_body_transfer_slope_matches_finite_differences():
    from istlung.analysis.recirculation import body_transfer_slope

    for period, qp in ((60.0, 5.0), (180.0, 3.5)):
        w = 2 * math.pi / period
        fd = (_h_sum(w, qp + 1e-4) - _h_sum(w, qp - 1e-4)) / 2e-4
        # central difference: error O(1e-8) relative
        assert abs(body_transfer_slope(w, qp) - fd) < 1e-7 * abs(fd)


def test_sinusoid_standard_errors_include_the_correction():
    # d Qp / d V_D and d ELV / d V_D by finite differences, H moving with Qp as the
    # iteration lets it: the propagated errors must match (H depends on Qp, about
    # +7 % on the Qp error at 180 s, so ignoring it would fail by that much)
    tab, _ = _sine_case(180.0)
    b = sinusoid_fit(tab, 180.0, 0.15, ostwald=LAM, vd_se=0.01)
    lo = sinusoid_fit(tab, 180.0, 0.149, ostwald=LAM)
    hi = sinusoid_fit(tab, 180.0, 0.151, ostwald=LAM)
    # central differences over +-1 mL and the 1e-6 L/min stop of the iteration: 0.1 %
    assert b["qp_se"] == pytest.approx(abs(hi["qp"] - lo["qp"]) / 0.002 * 0.01, rel=1e-3)
    assert b["elv_se"] == pytest.approx(abs(hi["elv"] - lo["elv"]) / 0.002 * 0.01, rel=1e-3)


def test_tidal_standard_errors_match_monte_carlo():
    elv, qp, elv_se, qp_se = [], [], [], []
    tab, fresh0 = _tidal_case(180.0)
    rng = np.random.default_rng(7)
    for _ in range(300):
        fresh = fresh0 + 2e-4 * np.r_[0.0, rng.standard_normal(len(fresh0) - 1)]
        fit = tidal_fit(tab, fresh, 0.15, ostwald=LAM, period=180.0)
        elv.append(fit["elv"])
        qp.append(fit["qp"])
        elv_se.append(fit["elv_se"])
        qp_se.append(fit["qp_se"])
    # 300 replicates: the empirical SD is known to ~4 %, so 15 % is 3.5 sigma
    assert np.mean(elv_se) == pytest.approx(np.std(elv, ddof=1), rel=0.15)
    assert np.mean(qp_se) == pytest.approx(np.std(qp, ddof=1), rel=0.15)


# ------------------------------------------------------------------ through analyse()


@pytest.fixture(scope="module")
def rec180():
    return istlung.simulate("normal", Protocol(period=180.0))


@pytest.mark.parametrize("method", ["tidal", "sinusoid"])
def test_analyse_reports_the_correction(rec180, method):
    res = analyse(rec180, method=method)
    d = res.diagnostics
    assert d["recirculation"] == "standard"
    assert {"h_abs", "h_phase_deg", "recirculation_iterations"} <= set(d)
    # H at the recovered Qp, which is within 2 % of 5 L/min here
    h = _h_sum(2 * math.pi / 180.0, res.qp)
    assert d["h_abs"] == pytest.approx(abs(h), rel=1e-6)
    assert "warnings" not in d
    plain = analyse(rec180, method=method, recirculation="none")
    assert plain.diagnostics["recirculation"] == "none" and plain.diagnostics["h_abs"] == 0.0
    with pytest.raises(IstlungError, match="recirculation = 'yes' is invalid"):
        analyse(rec180, method=method, recirculation="yes")


def test_analyse_with_a_user_body(rec180):
    # a body with twice the standard stores returns less of the oscillation
    b = standard_body()
    big = Body(names=b.names, blood_volume=b.blood_volume,
               tissue_volume=tuple(2 * v for v in b.tissue_volume), partition=b.partition,
               flow_fraction=b.flow_fraction)
    std = analyse(rec180, method="sinusoid")
    res = analyse(rec180, method="sinusoid", body=big)
    assert res.diagnostics["h_abs"] < std.diagnostics["h_abs"]


def test_run_ist_passes_the_option():
    run = istlung.run_ist("normal", (180.0,), method="tidal", recirculation="none")
    assert run.results[180.0].diagnostics["recirculation"] == "none"
