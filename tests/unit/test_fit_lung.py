"""fit_lung: parametrisation, arguments, the result object, the ``istlung fit`` command."""

from __future__ import annotations

import dataclasses
import importlib
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

import istlung
from istlung.cli import app

# the module (the package exports the function of the same name)
fl = importlib.import_module("istlung.analysis.fit_lung")


def test_stick_breaking_parametrisation_round_trip():
    x = fl._pack(0.15, 2.5, 5.0, [0.2, 0.5, 0.3], [0.1, 0.3, 0.6], [0.5, 0.25, 0.25])
    vd, elv, qp, fv, ft, fq = fl._unpack(x, 3)
    assert (vd, elv, qp) == pytest.approx((0.15, 2.5, 5.0), rel=1e-12)
    np.testing.assert_allclose(fv, [0.2, 0.5, 0.3], rtol=1e-12)
    np.testing.assert_allclose(ft, [0.1, 0.3, 0.6], rtol=1e-12)
    np.testing.assert_allclose(fq, [0.5, 0.25, 0.25], rtol=1e-12)
    # proportions: f2 = s2, f3 = (1 - s2) s3 (worked by hand for fv)
    np.testing.assert_allclose(x[3:5], [0.5, 0.3 / 0.5], rtol=1e-12)
    # fractions are positive and sum to 1 anywhere in the box, also at its corners
    b = fl.FRACTION_BOUND
    for s2, s3 in ((b, b), (b, 1 - b), (1 - b, b), (1 - b, 1 - b), (0.5, 0.5)):
        f = fl._unpack(np.array([0.0, 0.0, 0.0, s2, s3, s2, s3, s3, s2]), 3)[3:]
        for v in f:
            assert v.sum() == pytest.approx(1.0, abs=1e-15) and np.all(v > 0)


def test_natural_coordinates_round_trip():
    x = fl._pack(0.2, 3.0, 4.0, [0.4, 0.6], [0.7, 0.3], [0.1, 0.9])
    u = fl._to_natural(x, 2)
    np.testing.assert_allclose(u[3:], [0.6, 0.3, 0.9], rtol=1e-12)
    np.testing.assert_allclose(fl._from_natural(u, 2), x, atol=1e-12)


def test_sd_indices_zero_for_a_homogeneous_lung():
    f = np.array([0.3, 0.7])
    assert fl._sd_indices(f, f, f) == pytest.approx((0.0, 0.0), abs=1e-12)
    # two compartments with specific ventilations in ratio e^2, equal ventilation:
    # ventilation-weighted SD of log specific ventilation is exactly 1
    sd_sv, _ = fl._sd_indices(np.array([0.5 * np.e, 0.5 / np.e]) / np.cosh(1.0),
                              np.array([0.5, 0.5]), np.array([0.5, 0.5]))
    assert sd_sv == pytest.approx(1.0, rel=1e-12)


@pytest.fixture(scope="module")
def normal_fit():
    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, fs=50.0), truth=False)
    return istlung.fit_lung(rec, compartments=1, ratios=False)


def test_one_compartment_fit_recovers_the_normal_lung(normal_fit):
    s = istlung.load_subject("normal")
    # noise-free, one compartment: the fitted model is the simulator at 25 Hz (drive
    # within ~1e-5 of the full-rate one), so the totals are close to exact; 1 % leaves
    # room for the 5-sample means at the expiration fronts
    assert normal_fit.vd_l == pytest.approx(s.vd, rel=0.01)
    assert normal_fit.elv_l == pytest.approx(s.va, rel=0.01)
    assert normal_fit.qp_l_min == pytest.approx(s.qp, rel=0.01)
    assert normal_fit.selected_compartments == 1
    assert all(normal_fit.identifiable.values())
    assert normal_fit.identifiability_notes == []
    c = normal_fit.compartments
    assert len(c) == 1 and c["volume_fraction"].iloc[0] == 1.0
    for lo, v, hi in ((*normal_fit.elv_ci[:1], normal_fit.elv_l, normal_fit.elv_ci[1]),):
        assert lo < v < hi


def test_to_dict_is_json_with_the_documented_keys(normal_fit):
    d = normal_fit.to_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    for key in ("vd_l", "elv_l", "qp_l_min", "compartments", "indices", "identifiable",
                "selected_compartments", "selected"):
        assert key in back
    comp = back["compartments"][0]
    for name in ("volume_fraction", "ventilation_fraction", "perfusion_fraction"):
        assert name in comp and len(comp[name + "_ci"]) == 2


@pytest.mark.parametrize("bad", (0, 4, 1.5, "two"))
def test_compartments_must_be_1_to_3(bad):
    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, fs=25.0), truth=False)
    with pytest.raises(istlung.IstlungError, match="compartments"):
        istlung.fit_lung(rec, compartments=bad)


def test_one_period_per_recording():
    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, fs=25.0), truth=False)
    with pytest.raises(istlung.IstlungError, match="one period for all or one per"):
        istlung.fit_lung([rec, rec], compartments=1, periods=[60.0, 180.0, 180.0])


def test_period_found_from_the_data_without_metadata():
    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, fs=25.0), truth=False)
    rec.meta = {}
    fit = istlung.fit_lung(rec, compartments=1, max_nfev=5)
    assert fit.periods == [180.0]
    assert fit.period_sources[0].startswith("estimated from the inspired concentration")
    assert fit.to_dict()["period_sources"] == fit.period_sources
    flat = dataclasses.replace(rec, fn2o=np.random.default_rng(3).normal(0.06, 5e-4,
                                                                         rec.fn2o.size))
    with pytest.raises(istlung.IstlungError, match="recording 1: the forcing period could "
                                                   "not be found from the data"):
        istlung.fit_lung(flat, compartments=1)


def test_a_given_period_the_data_disagree_with_is_a_warning():
    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, fs=25.0), truth=False)
    fit = istlung.fit_lung(rec, compartments=1, periods=60.0, max_nfev=5)
    assert fit.period_sources == ["given"]
    assert any("recording 1: the forcing period 60 s disagrees with the recording" in w
               and "180" in w for w in fit.warnings)


def test_two_compartment_fit_is_deterministic_and_sorted():
    # a short, coarse recording keeps this fast; the checks are structural
    s = istlung.load_subject("embolism")
    recs = [istlung.simulate(s, istlung.Protocol(period=60.0, duration=240.0, fs=25.0,
                                                 noise_f=5e-4), seed=k, truth=False)
            for k in (1, 2)]
    a = istlung.fit_lung(recs, compartments=2, ratios=False, max_nfev=8)
    b = istlung.fit_lung(recs, compartments=2, ratios=False, max_nfev=8)
    assert a.to_dict() == b.to_dict()
    c = a.compartments
    sv = c["specific_ventilation_per_min"].to_numpy()
    assert np.all(np.diff(sv) >= 0)
    for name in ("volume_fraction", "ventilation_fraction", "perfusion_fraction"):
        assert c[name].sum() == pytest.approx(1.0, abs=1e-9)
        assert np.all((c[name + "_ci_low"] <= c[name]) & (c[name] <= c[name + "_ci_high"]))
        assert np.all((c[name + "_ci_low"] >= 0) & (c[name + "_ci_high"] <= 1))
    assert list(a.models["n_compartments"]) == [1, 2]
    # the 1-compartment fit says its intervals assume one compartment, and gives the others
    note = a.fits[1].identifiability_notes[-1]
    assert "assume 1 compartment;" in note and f"{a.elv_ci[1]:.3g} L" in note
    assert not any("assume" in w for w in a.identifiability_notes)
    assert a.selected_compartments in (1, 2)
    # every quantity has a verdict, and each one that is not identifiable is said in words
    assert len(a.identifiable) == 3 + 3 * 2
    n_not = sum(not v for v in a.identifiable.values())
    words = [w for w in a.identifiability_notes if "not constrained by these data" in w]
    assert len(words) == n_not


def test_cli_fit_json_and_errors(tmp_path):
    runner = CliRunner()
    paths = []
    for p in (60.0, 180.0):
        rec = istlung.simulate("normal", istlung.Protocol(period=p, fs=25.0), truth=False)
        path = tmp_path / f"normal_{p:g}.csv"
        istlung.write_recording(rec, path)
        paths.append(str(path))
    res = runner.invoke(app, ["fit", *paths, "--compartments", "1", "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    assert d["periods"] == [60.0, 180.0]  # from the files' metadata
    assert d["elv_l"] == pytest.approx(2.5, rel=0.02)
    res = runner.invoke(app, ["fit", *paths, "--compartments", "4"])
    assert res.exit_code == 2
    assert res.stderr.strip().count("\n") == 0 and res.stderr.startswith("error:")
    res = runner.invoke(app, ["fit", *paths, "--period", "60", "--period", "180",
                              "--period", "60", "--compartments", "1"])
    assert res.exit_code == 2 and "one per file" in res.stderr
    res = runner.invoke(app, ["fit", str(tmp_path / "missing.csv"), "--compartments", "1"])
    assert res.exit_code == 2 and res.stderr.startswith("error:")


def _linear_solution(jac, r, size):
    m = r.size
    return fl._Solution(n=1, x=np.zeros(3), cost=0.5 * float(r @ r), jac=jac, m=m, nfev=0,
                        message="", success=True, residual=r,
                        clusters=np.arange(0, m, size))


def test_interval_covariance_counts_correlated_residuals_once():
    # a linear model with 1000 expirations of 4 samples whose Jacobian rows are equal
    # within an expiration: with independent residuals the sandwich is the Gauss-Newton
    # inverse; with one shared error per expiration the 4 samples carry the information of
    # one, and the variance of the estimate is 4 times what Gauss-Newton says
    # ((J'J)^-1 J' S J (J'J)^-1 with S the block of ones: 16 / 4)
    rng = np.random.default_rng(7)
    rows = rng.normal(size=(1000, 3))
    jac = np.repeat(rows, 4, axis=0)
    gauss_newton = np.linalg.inv(jac.T @ jac)
    for noise, factor in ((rng.normal(size=4000), 1.0),
                          (np.repeat(rng.normal(size=1000), 4), 4.0)):
        _, cov, s2 = fl._covariance(_linear_solution(jac, noise, 4))
        ratio = np.diag(cov) / (s2 * np.diag(gauss_newton))
        # the sandwich's own sampling error with 1000 clusters is ~sqrt(2/1000) = 4.5 %
        np.testing.assert_allclose(ratio, factor, rtol=0.15)


def _rosenbrock(x):
    # residuals of Rosenbrock's valley, scaled so that the absolute cost tolerance (0.02)
    # corresponds to about 2e-3 in x
    return 100.0 * np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def test_levenberg_marquardt_follows_a_curved_valley_to_its_minimum():
    lo, hi = np.array([-2.0, -2.0]), np.array([2.0, 2.0])
    sol = fl._levenberg_marquardt(_rosenbrock, np.array([-1.2, 1.0]), lo, hi, np.ones(2), 200)
    assert sol.success, sol.message
    np.testing.assert_allclose(sol.x, [1.0, 1.0], atol=0.01)  # the minimum of the valley
    assert sol.cost == pytest.approx(0.5 * float(_rosenbrock(sol.x) @ _rosenbrock(sol.x)))


def test_levenberg_marquardt_stops_at_a_bound():
    # the minimum (1, 1) lies outside the box: the solution is on its edge x0 = 0.5, where
    # the valley's floor is x1 = 0.25
    lo, hi = np.array([-2.0, -2.0]), np.array([0.5, 2.0])
    sol = fl._levenberg_marquardt(_rosenbrock, np.array([-1.2, 1.0]), lo, hi, np.ones(2), 200)
    np.testing.assert_allclose(sol.x, [0.5, 0.25], atol=0.01)


def test_levenberg_marquardt_damps_before_renewing_a_carried_jacobian():
    # along Rosenbrock's valley a secant-updated Jacobian whose step fails is first damped
    # (one residual evaluation) rather than renewed by finite differences (two here, and
    # one per parameter of the lung fit): the same minimum with fewer Jacobians
    lo, hi = np.array([-2.0, -2.0]), np.array([2.0, 2.0])
    every = fl._levenberg_marquardt(_rosenbrock, np.array([-1.2, 1.0]), lo, hi, np.ones(2),
                                    200, stale_failures=1)
    damped = fl._levenberg_marquardt(_rosenbrock, np.array([-1.2, 1.0]), lo, hi, np.ones(2),
                                     200, stale_failures=2)
    assert every.success and damped.success
    np.testing.assert_allclose(damped.x, [1.0, 1.0], atol=0.01)
    assert damped.njev < every.njev
    assert damped.nfev + 2 * damped.njev < every.nfev + 2 * every.njev


class _FakeModel:
    """The parts of a lung model the profile uses: one residual function at every level."""

    def __init__(self, fun):
        from types import SimpleNamespace

        self.n, self.data, self.runs = 2, [SimpleNamespace(min_elv=0.0)], [0, 0, 0]
        self.coarse_residual = self.jacobian_residual = fun


def _profile_problem(curve=None):
    rng = np.random.default_rng(3)
    a = rng.normal(size=(60, 6)) * 20.0
    if curve is not None:
        a[:, 1] = 0.0  # log ELV only in the curved residual
    x_hat = np.array([np.log(0.15), np.log(2.5), np.log(5.0), 0.5, 0.4, 0.6])
    noise = rng.normal(size=60)
    noise -= a @ np.linalg.lstsq(a, noise, rcond=None)[0]  # x_hat is the least-squares fit

    def fun(x):
        r = a @ (x - x_hat) + noise
        if curve is not None:  # a residual that flattens out along log ELV
            r = np.append(r, curve(x[1] - x_hat[1]))
        return r

    r0 = fun(x_hat)
    sol = fl._Solution(n=2, x=x_hat, cost=0.5 * float(r0 @ r0), jac=a if curve is None else
                       np.vstack([a, np.eye(6)[1] * 25.0]), m=r0.size, nfev=0, message="",
                       success=True)
    s2 = 1.0
    cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2
    return sol, _FakeModel(fun), cov, s2


def test_profile_ends_of_a_linear_model_are_the_linearised_ends():
    sol, model, cov, s2 = _profile_problem()
    ends, rise = fl._profile_ends(sol, model, cov, s2)
    se = np.sqrt(np.diag(cov))
    # order: log ELV low, high, log Qp low, high; a quadratic cost gives the Wald ends
    for e, (k, side) in zip(ends, ((1, -1), (1, 1), (2, -1), (2, 1)), strict=True):
        assert e[k] == pytest.approx(sol.x[k] + side * fl.Z95 * se[k], rel=1e-4)
    # at the stepped lung (half-way) the cost rises by a quarter of the threshold
    np.testing.assert_allclose(rise, 0.25, rtol=1e-3)


def test_profile_reaches_past_the_linearised_end_where_the_cost_flattens():
    # log ELV is in one residual 2.5 tanh(d / 0.1): the cost is quadratic at the solution
    # and flatter away from it; it rises by the threshold 0.5 * 1.96^2 at d = 0.1055, the
    # linearised end is at 0.0784, the profile's extrapolation from half-way at 0.0824
    sol, model, cov, s2 = _profile_problem(lambda d: 2.5 * np.tanh(d / 0.1))
    ends, _ = fl._profile_ends(sol, model, cov, s2)
    se1 = math.sqrt(cov[1, 1])
    wald = fl.Z95 * se1
    reached = ends[1][1] - sol.x[1]
    assert wald == pytest.approx(0.0784, abs=1e-4)
    assert reached == pytest.approx(0.0824, abs=2e-4)
    # and not past the end of the exact profile (where the cost rises by the threshold)
    c0 = sol.cost
    x = sol.x.copy()
    x[1] += reached
    assert 0.5 * float(model.coarse_residual(x) @ model.coarse_residual(x)) - c0 <= \
        0.5 * fl.Z95 ** 2 * s2 * 1.01


# --------------------------------------------------------------------------- Cramer-Rao bound


@pytest.fixture(scope="module")
def normal_recording():
    s = istlung.load_subject("normal")
    return s, istlung.simulate(s, istlung.Protocol(period=180.0, fs=25.0), truth=False)


def _simulated_information(s, fs: float, period: float, noise_sd: float) -> np.ndarray:
    """Fisher information of ln VD, ln ELV, ln Qp from the simulator itself (not the fit's
    driven model): central differences of the recorded concentration at the samples of
    expiration in the window (the last one before each inspiration left out, as the fit)."""
    h = 1e-4
    cols = []
    for name in ("vd", "va", "cardiac_output"):
        f = []
        for sign in (1.0, -1.0):
            sub = s.replace(**{name: getattr(s, name) * math.exp(sign * h)})
            rec = istlung.simulate(sub, istlung.Protocol(period=period, fs=fs), truth=False)
            f.append(np.asarray(rec.fn2o, dtype=float))
        cols.append((f[0] - f[1]) / (2.0 * h))
    t = np.asarray(rec.time_s, dtype=float)
    insp = np.asarray(rec.flow_l_s, dtype=float) > 0.0
    use = ~insp & ~np.concatenate([insp[1:], [True]]) & (t >= period)
    j = np.column_stack(cols)[use] / noise_sd
    return j.T @ j


def test_cramer_rao_bound_agrees_with_the_simulator_and_scales_with_the_noise(
        normal_recording):
    s, rec = normal_recording
    b = fl.cramer_rao_bound(rec, s, 5e-4)
    cov = np.linalg.inv(_simulated_information(s, 25.0, 180.0, 5e-4))
    # the fit's driven model (drive from the recording) against the simulator's own output:
    # they differ by ~1e-5 in the fraction and the sample selection may differ at the
    # window's edges; 3 % on an SD is far below what would change a conclusion
    np.testing.assert_allclose([b["sd_log_vd"], b["sd_log_elv"], b["sd_log_qp"]],
                               np.sqrt(np.diag(cov)), rtol=0.03)
    assert b["n_compartments"] == 1 and b["covariance"].shape == (3, 3)
    # the information is J^T J / noise_sd^2 with J noise-free: the bound is proportional to it
    b2 = fl.cramer_rao_bound(rec, s, 1e-3)
    assert b2["sd_log_elv"] == pytest.approx(2.0 * b["sd_log_elv"], rel=1e-12)
    # two copies of the recording carry twice the information
    b3 = fl.cramer_rao_bound([rec, rec], s, 5e-4)
    assert b3["sd_log_qp"] == pytest.approx(b["sd_log_qp"] / math.sqrt(2.0), rel=1e-9)
    assert b3["n_samples"] == 2 * b["n_samples"]


def test_cramer_rao_bound_does_not_depend_on_the_difference_step():
    s = istlung.load_subject("embolism").replace(shunt=0.0)
    rec = istlung.simulate(s, istlung.Protocol(period=60.0, duration=240.0, fs=25.0),
                           truth=False)
    a, b = (fl.cramer_rao_bound(rec, s, 5e-4, step=h) for h in (1e-4, 1e-5))
    # central differences of a smooth model: the default step against one 10 times
    # smaller. This lung is ill-conditioned (its two compartments differ only in perfusion
    # per volume; the bound of SD(ln Qp) is about 2), which magnifies the truncation error:
    # at step 1e-3 the ELV bound was 3 % off, at 1e-4 0.03 %; 1e-3 on an SD is far below use
    for key in ("sd_log_vd", "sd_log_elv", "sd_log_qp"):
        assert a[key] == pytest.approx(b[key], rel=1e-3), key
    assert a["covariance"].shape == (6, 6)


@pytest.mark.parametrize("kw, match", (({"noise_sd": 0.0}, "noise_sd"),
                                       ({"noise_sd": float("nan")}, "noise_sd"),
                                       ({"noise_sd": 5e-4, "step": -1.0}, "step")))
def test_cramer_rao_bound_rejects_bad_arguments(normal_recording, kw, match):
    s, rec = normal_recording
    with pytest.raises(istlung.IstlungError, match=match):
        fl.cramer_rao_bound(rec, s, **kw)



def _verdicts(reach, selected: int = 2) -> dict:
    """Verdicts on a 2-compartment lung whose fraction intervals reach ``reach`` out.

    ``reach``: per fraction vector, per compartment, how far (low side, high side).
    """
    fr = (np.array([0.4, 0.6]), np.array([0.3, 0.7]), np.array([0.5, 0.5]))
    ci = {name: [(f - lo, f + hi) for f, (lo, hi) in zip(vals, r, strict=True)]
          for name, vals, r in zip(("volume_fraction", "ventilation_fraction",
                                    "perfusion_fraction"), fr, reach, strict=True)}
    ident: dict = {}
    notes: list = []
    fl._identify_fractions(fr, ci, selected, ident, notes)
    return ident, notes


def test_a_fraction_is_identifiable_only_within_0_05_on_both_sides():
    # the rule (docs/heterogeneity.md, Identifiability): a 95 % interval reaching less than
    # 0.05 out on each side, so that an error of 0.1 is about 4 standard errors; 0.06 (an
    # error of 0.1 at 3.3 SE) is not enough, whichever side reaches out
    ident, notes = _verdicts([[(0.04, 0.04), (0.049, 0.049)],
                              [(0.06, 0.01), (0.01, 0.06)],
                              [(0.03, 0.03), (0.0999, 0.0999)]])
    assert ident == {"volume_fraction_1": True, "volume_fraction_2": True,
                     "ventilation_fraction_1": False, "ventilation_fraction_2": False,
                     "perfusion_fraction_1": True, "perfusion_fraction_2": False}
    assert sum("not constrained" in w for w in notes) == 3


def test_no_fraction_is_identifiable_when_the_bic_selects_fewer_compartments():
    ident, notes = _verdicts([[(0.01, 0.01)] * 2] * 3, selected=1)
    assert not any(ident.values())
    assert any("do not support 2 compartments" in w for w in notes)


def test_intervals_hold_the_fit_the_bic_selects_when_it_has_fewer_compartments():
    # the embolism lung's two compartments differ only in perfusion per volume, which
    # these tests barely see: with this noise draw the BIC selects one compartment (Qp
    # 2.90 L/min, truth 2.96) while the 2-compartment optimum lies at Qp 5.5 L/min, its
    # own interval (3.45-8.84) excluding both; the reported intervals must hold the
    # selected lung, which is a 2-compartment lung (of two alike compartments) too
    s = istlung.load_subject("embolism")
    recs = [istlung.simulate(s, istlung.Protocol(period=p, noise_f=5e-4), seed=3,
                             truth=False) for p in (60.0, 180.0)]
    fit = istlung.fit_lung(recs, compartments=2, ratios=False)
    assert fit.selected_compartments == 1
    one = fit.fits[1]
    for name, key in (("vd", "vd_l"), ("elv", "elv_l"), ("qp", "qp_l_min")):
        lo, hi = getattr(fit, name + "_ci")
        olo, ohi = getattr(one, name + "_ci")
        assert lo <= min(getattr(one, key), olo) and max(getattr(one, key), ohi) <= hi, name
    assert fit.qp_ci[0] < s.cardiac_output - s.shunt < fit.qp_ci[1]
    assert not fit.identifiable["qp_l_min"]
    # the selected lung has no spread of specific ventilation: the indices' intervals hold 0
    assert fit.indices["sd_log_specific_ventilation_ci"][0] == 0.0
    assert fit.indices["sd_log_vq_ci"][0] == 0.0
