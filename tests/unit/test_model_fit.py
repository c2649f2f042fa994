"""The model fit's solver against scipy's least_squares, and what a fit costs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

import istlung
from istlung.analysis import model_fit as mf
from istlung.model.engine import DrivenSignals


def _decay_problem(seed=0, noise=0.01):
    t = np.linspace(0.0, 5.0, 400)
    rng = np.random.default_rng(seed)
    y = 2.0 * np.exp(-0.7 * t) + 0.3 + rng.normal(0.0, noise, t.size)

    def fun(x):
        return x[0] * np.exp(-x[1] * t) + x[2] - y

    return fun


@pytest.mark.parametrize("start", [(1.8, 0.75, 0.25), (1.0, 2.0, 0.0)])
def test_gauss_newton_finds_the_least_squares_solution(start):
    fun = _decay_problem()
    lo, hi = np.array([0.0, 0.0, -1.0]), np.array([10.0, 10.0, 1.0])
    ref = least_squares(fun, start, bounds=(lo, hi), x_scale=np.abs(start) + 0.1,
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    sol = mf.gauss_newton(fun, np.array(start), lo, hi, np.abs(start) + 0.1, 60)
    assert sol.success
    # the noise puts the solution ~5e-3 (one standard error) from the truth; both
    # solvers reach the same minimum far closer than that: the fit stops once a step
    # is below STEP_TOL (1e-4) of the scale, taken on the linear model of a
    # secant-updated Jacobian, so within ~1e-4 of the scale (2e-5 here)
    np.testing.assert_allclose(sol.x, ref.x, rtol=1e-4, atol=1e-6)
    # the reported cost is the linear model's after the last (unevaluated) step
    assert sol.cost == pytest.approx(ref.cost, rel=1e-6)
    # the Jacobian (secant-updated, within JAC_FINAL of the solution) gives standard
    # errors within a few per cent of those of the solution's own Jacobian
    se = np.sqrt(np.diag(np.linalg.inv(sol.jac.T @ sol.jac)))
    se_ref = np.sqrt(np.diag(np.linalg.inv(ref.jac.T @ ref.jac)))
    np.testing.assert_allclose(se, se_ref, rtol=0.05)


def test_gauss_newton_stops_at_a_bound():
    fun = _decay_problem()
    lo, hi = np.array([0.0, 0.0, -1.0]), np.array([10.0, 10.0, 0.2])  # offset 0.3 barred
    x0 = np.array([1.8, 0.75, 0.1])
    ref = least_squares(fun, x0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12, gtol=1e-12)
    sol = mf.gauss_newton(fun, x0, lo, hi, np.abs(x0), 60)
    assert sol.x[2] == pytest.approx(0.2)
    np.testing.assert_allclose(sol.x, ref.x, rtol=1e-4)


def test_gauss_newton_respects_the_budget():
    fun = _decay_problem()
    lo, hi = np.array([0.0, 0.0, -1.0]), np.array([10.0, 10.0, 1.0])
    sol = mf.gauss_newton(fun, np.array([9.0, 9.0, -0.9]), lo, hi, np.ones(3), 2)
    assert sol.nfev <= 2 and not sol.success
    assert "budget" in sol.message


@pytest.fixture(scope="module")
def normal_180():
    return istlung.simulate("normal", istlung.Protocol(period=180.0), truth=False)


def _driven_least_squares(rec, x0):
    """The fit's residuals solved by scipy (as before the solver of the fit)."""
    d = mf.prepare_drive(rec, 180.0, 360.0)
    signals = DrivenSignals(d.t, d.flow, d.fi, volume_l=d.vol)

    def fun(x):
        return signals.run_lung(*x, initial_f=d.fbar)[d.use] - d.target

    lo = np.array([0.01, max(0.1, d.min_elv), 0.1])
    hi = np.array([2.0, 20.0, 40.0])
    return least_squares(fun, x0, bounds=(lo, hi), x_scale=np.array(x0), diff_step=1e-5,
                         method="trf"), d


@pytest.mark.parametrize("noise", [0.0, 0.001])
def test_model_fit_agrees_with_scipy_on_the_same_residuals(noise):
    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, noise_f=noise), seed=4,
                           truth=False)
    res = mf.model_fit(rec, period=180.0)
    ref, d = _driven_least_squares(rec, (res.vd, res.elv, res.qp))
    x = np.array([res.vd, res.elv, res.qp])
    if noise == 0.0:
        # the minimum is pinned by the driven model's small mismatch with the parametric
        # run (ELV 1.4e-5 from the truth): both solvers, each with its own
        # tolerances, agree inside that (2e-6 seen)
        np.testing.assert_allclose(x, ref.x, rtol=1e-5)
    else:
        # with noise the minimum is flat: agreement within a small fraction of the
        # standard errors (the Jacobian comes from the coarser model, JAC_MAX_STEP)
        se = np.array([res.vd_se, res.elv_se, res.qp_se])
        assert np.all(np.abs(x - ref.x) < 0.05 * se), (x - ref.x) / se
    # the cost after the last, unevaluated step is the linear model's prediction: for
    # this near-zero residual (the model mismatch, RMS 1.4e-6) 2e-4 off
    cost = 0.5 * np.sum((d.target - signals_run(d, x)) ** 2)
    assert res.diagnostics["cost"] == pytest.approx(cost, rel=2e-3)


def signals_run(d, x):
    return DrivenSignals(d.t, d.flow, d.fi, volume_l=d.vol).run_lung(
        *x, initial_f=d.fbar)[d.use]


def test_model_fit_from_the_classic_start_costs_a_few_runs(normal_180):
    res = mf.model_fit(normal_180, period=180.0)
    # three model runs for steps and one coarse Jacobian (four runs at 0.5 s steps)
    # from the tidal estimate; more means the start or the solver got worse
    assert res.diagnostics["nfev"] <= 4
    assert res.diagnostics["njev"] == 1
    s = istlung.load_subject("normal")
    assert abs(res.elv / s.va - 1.0) < 5e-5 and abs(res.qp / s.qp - 1.0) < 5e-5
    assert abs(res.vd / s.vd - 1.0) < 5e-6


def test_coarse_jacobian_stands_for_the_fitted_models(normal_180):
    d = mf.prepare_drive(normal_180, 180.0, 360.0)
    fine = DrivenSignals(d.t, d.flow, d.fi, volume_l=d.vol)
    coarse = fine.with_max_step(mf.JAC_MAX_STEP)
    x = np.array([0.155, 2.56, 4.8])  # where a fit from the tidal estimate starts

    def res(model):
        return lambda p: model.run_lung(*p, initial_f=d.fbar)[d.use] - d.target

    lo, hi = np.array([0.01, 0.1, 0.1]), np.array([2.0, 20.0, 40.0])
    jf = mf._fd_jacobian(res(fine), x, res(fine)(x), lo, hi)
    jc = mf._fd_jacobian(res(fine), x, None, lo, hi, jac_fun=res(coarse))
    rel = np.linalg.norm(jc - jf, axis=1) / np.linalg.norm(jf, axis=1)
    # 2e-4 .. 3e-4 at 0.5 s steps (second order in the step)
    assert np.all(rel < 1e-3), rel


def test_run_lung_is_the_one_compartment_subject(normal_180):
    d = mf.prepare_drive(normal_180, 180.0, 360.0)
    signals = DrivenSignals(d.t, d.flow, d.fi, volume_l=d.vol)
    lung = istlung.Subject(vd=0.16, va=2.4, vt=0.42, ti=0.5, rr=30.0, gamma=1.0, shunt=0.0,
                           cardiac_output=4.5)
    a = signals.run_lung(0.16, 2.4, 4.5, initial_f=d.fbar)
    b, _ = signals.run(lung, initial_f=d.fbar)
    # the body flows are scaled from a template: equal to round-off
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
    with pytest.raises(istlung.IstlungError, match="positive"):
        signals.run_lung(0.16, -1.0, 4.5)
