"""An analyser that responds as two first-order stages in series.

A sampling line that disperses the gas followed by a sensor responds to a
step with a horizontal tangent at its start; one exponential times such a
step late. These tests check the two-pole step fit against a direct,
numerically integrated evaluation, its rise time, that it is found where it
is and not where it is not, and that the conditioning and the model-based
fit apply both stages.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import istlung
from istlung.analysis import _conditioning_kernels
from istlung.analysis.conditioning import (
    TWO_POLE_MIN_SAMPLES,
    _StepSums,
    analyser_time_constants,
    condition,
    estimate_response,
    rise_time_10_90,
)
from istlung.analysis.model_fit import model_fit, time_constants
from istlung.errors import IstlungError
from istlung.model.artefacts import analyser

#: 10-90 % rise time of two equal first-order stages in units of their time
#: constant: the roots of 1 - (1 + x) exp(-x) = 0.1 and 0.9 are 0.5318 and
#: 3.8897 (standard tables give 3.36).
RISE_TWO_EQUAL = 3.8897 - 0.5318


def _sharp(x, ta, tb):
    """Step response of two stages (time constants ta >= tb >= 0) to a sharp step."""
    xp = np.maximum(x, 0.0)
    if tb == 0.0:
        u = 1.0 - np.exp(-xp / ta)
    elif ta == tb:
        u = 1.0 - (1.0 + xp / ta) * np.exp(-xp / ta)
    else:
        u = 1.0 - (ta * np.exp(-xp / ta) - tb * np.exp(-xp / tb)) / (ta - tb)
    return np.where(x > 0.0, u, 0.0)


def _spread(x, ta, tb, w):
    """The response to a step spread uniformly over ``w`` centred on 0, by
    averaging the sharp response over 4,001 step times (midpoint rule)."""
    if w == 0.0:
        return _sharp(x, ta, tb)
    s = (np.arange(4001) + 0.5) / 4001 * w - 0.5 * w
    return _sharp(x[..., None] - s, ta, tb).mean(axis=-1)


def _random_sums(seed=1):
    rng = np.random.default_rng(seed)
    r = np.sort(rng.uniform(-0.3, 1.5, (7, 50)), axis=1)
    r[0] = np.linspace(-0.3, 1.5, 50)      # one evenly sampled row
    r[1] = np.linspace(-0.3, 1.5, 50)
    m = (rng.random(r.shape) > 0.1).astype(float)
    y = rng.standard_normal(r.shape) * m
    width = np.array([0.0, 0.04, 0.0, 0.02, 0.05, 0.0, 0.03])
    n = m.sum(1)
    rc = np.where(m > 0, r - ((m * r).sum(1) / n)[:, None], 0.0)
    srr = (rc * rc).sum(1)
    yc = np.where(m > 0, y - ((m * y).sum(1) / n)[:, None], 0.0)
    yp = yc - ((rc * yc).sum(1) / srr)[:, None] * rc
    return _StepSums(r, m, rc, yp, width, n, srr, (yp * yp).sum(1))


def _direct_rss(sums: _StepSums, d: float, ta: float, tb: float) -> float:
    r, m, rc, yp, width, n, srr, syy = sums.arrays
    u = np.stack([_spread(r[i] - d, ta, tb, width[i]) for i in range(r.shape[0])]) * m
    su, sru, suy = u.sum(1), (rc * u).sum(1), (u * yp).sum(1)
    suu = (u * u).sum(1) - su * su / n - sru * sru / srr
    good = suu > 1e-12
    return float(np.where(good, syy - suy ** 2 / np.where(good, suu, 1.0), syy).sum())


@pytest.mark.parametrize(("d", "ta", "tb"), [(0.1, 0.2, 0.05), (0.3, 0.1, 0.1),
                                             (0.0, 0.15, 0.0), (0.25, 0.08, 0.079)])
def test_two_pole_residual_is_the_direct_residual(d, ta, tb):
    sums = _random_sums()
    # the midpoint rule over 4,001 step times is exact to ~1e-8 of the response
    assert _conditioning_kernels.rss_two(*sums.args, d, ta, tb) == pytest.approx(
        _direct_rss(sums, d, ta, tb), rel=1e-6)


def test_two_pole_residual_without_a_second_pole_is_the_first_order_one():
    sums = _random_sums(2)
    for d, tau in [(0.1, 0.2), (0.4, 0.03)]:
        assert _conditioning_kernels.rss_two(*sums.args, d, tau, 0.0) == pytest.approx(
            _conditioning_kernels.rss_one(*sums.args, d, tau), rel=1e-10)


def test_rise_time_of_one_and_of_two_stages():
    assert rise_time_10_90((0.1,)) == pytest.approx(0.1 * math.log(9.0), rel=1e-12)
    # four digits in the roots of the table value
    assert rise_time_10_90((0.1, 0.1)) == pytest.approx(0.1 * RISE_TWO_EQUAL, rel=2e-4)
    # a small second stage adds little; none at all gives the first-order value
    assert 0.1 * math.log(9.0) < rise_time_10_90((0.1, 0.01)) < rise_time_10_90((0.1, 0.1))
    assert rise_time_10_90((0.0,)) == 0.0


def _with_analyser(taus, delay=0.0, seed=0, noise=2e-4):
    proto = istlung.Protocol(period=180.0, duration=540.0, noise_f=noise)
    rec = istlung.simulate("normal", proto, seed=seed, truth=False)
    f = analyser(np.asarray(rec.fn2o), 100.0, delay, taus[0])
    for tau in taus[1:]:
        f = analyser(f, 100.0, 0.0, tau)
    return dataclasses.replace(rec, fn2o=f)


TWO = 0.25 / RISE_TWO_EQUAL   # two equal stages, 10-90 % rise 0.25 s


def test_a_two_stage_analyser_is_found():
    est = estimate_response(_with_analyser((TWO, TWO), delay=0.2))
    assert len(est.time_constants) == 2
    # the rise time is what the steps pin down (the split between the two
    # stages much less): within 4 % at 100 Hz with analyser noise
    assert est.rise_time == pytest.approx(0.25, rel=0.04)
    assert sum(est.time_constants) == pytest.approx(2 * TWO, rel=0.05)
    assert est.delay == pytest.approx(0.2, abs=0.01)


def test_a_first_order_analyser_keeps_one_pole():
    est = estimate_response(_with_analyser((0.1,)))
    assert len(est.time_constants) == 1
    assert est.time_constants[0] == pytest.approx(0.1, rel=0.05)
    # and a response too fast to show its shape is not searched for a second pole
    fast = estimate_response(_with_analyser((0.015,)))
    assert fast.time_constants[0] < TWO_POLE_MIN_SAMPLES * 0.01
    assert len(fast.time_constants) == 1


def test_first_order_only_when_asked_and_poles_checked():
    rec = _with_analyser((TWO, TWO))
    one = estimate_response(rec, poles=1)
    assert len(one.time_constants) == 1
    # a single exponential fits a two-stage step clearly worse
    assert one.rel_rss > 2.0 * estimate_response(rec).rel_rss
    with pytest.raises(IstlungError, match="poles"):
        estimate_response(rec, poles=3)


def test_condition_deconvolves_both_stages_and_says_so():
    rec = _with_analyser((TWO, TWO), noise=0.0)
    cond = condition(rec, 180.0)
    assert cond.info["analyser_poles"] == 2
    assert analyser_time_constants(cond.info) == (cond.info["response_time_s"],
                                                  cond.info["response_time_2_s"])
    assert cond.info["rise_time_10_90_s"] == pytest.approx(0.25, rel=0.04)
    assert any("two stages" in n for n in cond.notes)
    # both stages undone: the conditioned concentration is the simulated one,
    # much closer than with one stage of the same summed time constant
    plain = istlung.simulate("normal", istlung.Protocol(period=180.0, duration=540.0),
                             truth=False)
    k = slice(18000, 36000)
    err = np.asarray(cond.recording.fn2o)[k] - np.asarray(plain.fn2o)[k]
    one = condition(rec, 180.0, response_time=sum(cond.info[x] for x in
                                                  ("response_time_s", "response_time_2_s")))
    err1 = np.asarray(one.recording.fn2o)[k] - np.asarray(plain.fn2o)[k]
    assert np.abs(err).mean() < 0.5 * np.abs(err1).mean()


@pytest.mark.parametrize("method", ["model", "tidal"])
def test_the_analysis_of_a_two_stage_analyser_recovers_the_lung(method):
    res = istlung.analyse(_with_analyser((TWO, TWO), delay=0.2), period=180.0, method=method)
    # the tolerances of the realistic recordings: 3 % (model), 10 % (tidal);
    # the tidal method's own bias on this lung is 2-4 % (see the validation)
    tol = 0.03 if method == "model" else 0.10
    assert res.vd == pytest.approx(0.15, rel=tol)
    assert res.elv == pytest.approx(2.5, rel=tol)
    assert res.qp == pytest.approx(5.0, rel=tol)


def test_model_fit_applies_every_stage_given():
    rec = _with_analyser((TWO, TWO))
    two = model_fit(rec, 180.0, response_time=(TWO, TWO))
    one = model_fit(rec, 180.0, response_time=2 * TWO)
    # the right response fits the expired waveform better and the lung truer
    assert two.diagnostics["rms"] < 0.7 * one.diagnostics["rms"]
    assert abs(two.vd / 0.15 - 1) < abs(one.vd / 0.15 - 1)
    assert time_constants((0.1, 0.0, 0.05)) == (0.1, 0.05)
    with pytest.raises(IstlungError, match="response_time"):
        time_constants(-0.1)


def test_a_known_two_stage_response_is_used_as_given():
    rec = _with_analyser((TWO, TWO), noise=0.0)
    cond = condition(rec, 180.0, response_time=(TWO, TWO))
    assert cond.info["response_source"] == "given"
    assert (cond.info["response_time_s"], cond.info["response_time_2_s"]) == (TWO, TWO)
    # the delay is still estimated: none was applied
    assert cond.info["delay_s"] == pytest.approx(0.0, abs=0.005)
    both = condition(rec, 180.0, delay=0.0, response_time=(TWO, TWO))
    assert both.info["delay_s"] == 0.0 and both.info["analyser_poles"] == 2
    with pytest.raises(IstlungError, match="two stages"):
        condition(rec, 180.0, response_time=(0.1, 0.1, 0.1))
