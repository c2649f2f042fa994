"""The forward model's fast paths: deferred truth, step tables, sine rotation, mouth polynomial."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

import istlung
from istlung.model import engine, kernels


def _eager(subject, proto, seed=None):
    """Truth arrays of a run recorded in the same pass as the signals."""
    s = istlung.load_subject(subject)
    rng = engine._rng(seed, proto)
    vt = engine.artefacts.breath_tidal_volumes(s.vt, engine._n_breaths(s, proto), proto.vt_cv,
                                               rng)
    signals, fa, blood, cons = engine._kernel(s, proto, vt, True)
    return signals, fa, blood, engine._conservation(cons)


@pytest.mark.parametrize("name", ("normal", "emphysema", "embolism"))
def test_deferred_truth_equals_eager_truth(name):
    proto = istlung.Protocol(duration=120.0, period=60.0)
    rec = istlung.simulate(name, proto)
    assert rec.truth.deferred  # nothing computed yet
    signals, fa, blood, cons = _eager(name, proto)
    # the same kernel on the same inputs: equal, not merely close
    np.testing.assert_array_equal(rec.truth.fa, fa)
    assert not rec.truth.deferred
    np.testing.assert_array_equal(rec.truth.ca, blood[:, 0])
    np.testing.assert_array_equal(rec.truth.cv, blood[:, 1])
    np.testing.assert_array_equal(rec.truth.ck, blood[:, 2:])
    np.testing.assert_array_equal(rec.truth.fn2o_clean, signals[1])
    np.testing.assert_array_equal(rec.truth.flow_clean, signals[2])
    fi = 0.06 + 0.03 * np.sin(2 * np.pi * rec.time_s / 60.0)
    np.testing.assert_allclose(rec.truth.fi, fi, rtol=0, atol=1e-15)
    assert rec.truth.conservation == cons
    # the recorded signals of the default call are those the truth pass records
    np.testing.assert_array_equal(rec.fn2o, signals[1])
    np.testing.assert_array_equal(rec.volume_l, signals[3])


def test_deferred_truth_never_shares_memory_with_the_recording():
    rec = istlung.simulate("normal", istlung.Protocol(duration=30.0))
    for clean, recorded in ((rec.truth.fn2o_clean, rec.fn2o),
                            (rec.truth.flow_clean, rec.flow_l_s)):
        np.testing.assert_array_equal(clean, recorded)  # no artefacts: same values
        assert not np.shares_memory(clean, recorded)
    rec.fn2o[:] = 0.0  # editing the recording leaves the truth alone
    assert rec.truth.fn2o_clean.min() > 0.0


def test_truth_with_artefacts_keeps_the_clean_signals():
    proto = istlung.Protocol(duration=30.0, noise_f=0.001, noise_flow=0.01, vt_cv=0.1,
                             delay=0.2, response_time=0.1)
    rec = istlung.simulate("normal", proto, seed=11)
    signals, fa, _, _ = _eager("normal", proto, seed=11)
    np.testing.assert_array_equal(rec.truth.fn2o_clean, signals[1])
    np.testing.assert_array_equal(rec.truth.flow_clean, signals[2])
    np.testing.assert_array_equal(rec.truth.fa, fa)  # same tidal volumes per breath
    assert not np.array_equal(rec.fn2o, rec.truth.fn2o_clean)


def test_truth_false_and_default_agree():
    proto = istlung.Protocol(duration=60.0)
    fast = istlung.simulate("embolism", proto, truth=False)
    full = istlung.simulate("embolism", proto)
    assert fast.truth is None
    np.testing.assert_array_equal(fast.fn2o, full.fn2o)
    assert fast.meta["conservation"] == full.truth.conservation
    assert "conservation" not in full.meta


def test_deferred_truth_survives_pickling():
    rec = istlung.simulate("emphysema", istlung.Protocol(duration=20.0))
    back = pickle.loads(pickle.dumps(rec))
    assert back.truth.deferred
    np.testing.assert_array_equal(back.truth.cv, rec.truth.cv)


def test_eager_truth_construction():
    t = istlung.Truth(fa=np.ones((3, 1)), ca=np.zeros(3), cv=np.zeros(3), ck=np.zeros((3, 5)),
                      fi=np.zeros(3), fn2o_clean=np.zeros(3), flow_clean=np.zeros(3),
                      conservation={"relative_imbalance": 0.0})
    assert not t.deferred
    assert t.fa.shape == (3, 1)
    t.cv = np.ones(3)
    assert t.cv[0] == 1.0
    assert "computed" in repr(t)


def test_inspired_sine_rotation_over_eight_hours():
    # every breath start of an 8 h run at RR 12 and RR 29 (off-grid starts), default
    # steps and steps short enough that the rotation is re-seeded within a phase
    famp = 0.03
    worst = 0.0
    for rr, ti, max_step in ((12.0, 2.0, 0.1), (29.0, 0.75, 0.1), (12.0, 2.0, 0.001)):
        tb = 60.0 / rr
        nmac = int(math.ceil(ti / max_step - 1e-9))
        out = np.empty(2 * nmac + 1)
        omega = 2 * math.pi / 180.0
        starts = np.arange(int(8 * 3600 / tb)) * tb
        k = np.arange(2 * nmac + 1)
        for pa in starts[:: max(1, len(starts) // 400)] if max_step < 0.01 else starts:
            kernels.inspired_points(pa, ti, nmac, omega, 0.06, famp, out)
            exact = 0.06 + famp * np.sin(omega * (pa + k * (ti / (2 * nmac))))
            worst = max(worst, float(np.abs(out - exact).max()))
    # a few ulps of the sine's argument at t = 8 h (~1e-13 rad) times famp
    assert worst < 2e-14


def test_recorded_inspiration_is_the_sine_over_eight_hours():
    s = istlung.load_subject("normal")
    proto = istlung.Protocol(duration=8 * 3600.0, period=60.0)
    rec = istlung.simulate(s, proto, truth=False)
    tb = 60.0 / s.rr
    insp = np.mod(rec.time_s, tb) < s.ti - 1e-9
    omega = 2 * np.pi / 60.0
    t = rec.time_s[insp]
    err = np.abs(rec.fn2o[insp] - (0.06 + 0.03 * np.sin(omega * t)))
    # re-seeded each breath, the rotation adds nothing that grows with the run: what
    # is left is the rounding of the sine's argument omega t (an ulp is 4.5e-13 rad
    # at 8 h), the same as a direct evaluation of the sine carries
    assert np.all(err <= 0.03 * 4 * np.finfo(float).eps * omega * t + 3e-15)
    assert err.max() < 3e-14
    assert rec.meta["conservation"]["relative_imbalance"] < 1e-9


def _mouth_exact(y0, z, u0, bq, cq):
    """The mouth row of the exact chain solution in extended precision."""
    ld = np.longdouble
    z = ld(z)
    e = np.exp(-z)
    terms = [e]
    for m in range(1, 400):  # the Poisson weights, far into the tail of z <= 20
        terms.append(terms[-1] * z / ld(m))
    acc = sum(terms[m] * ld(y0[kernels.ND - 1 - m]) for m in range(kernels.ND))
    uz = ld(u0) + (ld(bq) + ld(cq) * z) * z
    duz = ld(bq) + 2 * ld(cq) * z
    p10, p11, p12 = (sum(terms[n:]) for n in (10, 11, 12))
    return float(acc + uz * p10 - duz * 10 * p11 + ld(cq) * 110 * p12)


@pytest.mark.parametrize("d", (1e-9, 0.05, 0.5, 2.0, 5.0, 20.0))
def test_mouth_closed_forms_against_extended_precision(d):
    # smooth inputs (the alveolar mixture moves little within a step) and rough ones
    # (large slope and curvature per turnover: a step that moves almost no gas)
    rng = np.random.default_rng(4)
    a = np.empty(kernels._NPOLY + 3)
    worst_series = worst_poly = 0.0
    used_poly = 0
    for rough in (False, True):
        for _ in range(40):
            y0 = rng.uniform(0.0, 0.09, kernels.ND)
            u0 = rng.uniform(0.0, 0.09)
            spread = 0.03 if rough else 1e-4 * min(d, 1.0)
            um, u1 = u0 + rng.uniform(-spread, spread, 2)
            cq = 2.0 * (u1 - 2.0 * um + u0) / (d * d)
            bq = (u1 - u0) / d - cq * d
            kernels._mouth_polynomial(y0, u0, bq, cq, a)
            poly_ok = kernels._mouth_poly_ok(a, d)
            used_poly += poly_ok
            for z in np.linspace(0.0, d, 7):
                exact = _mouth_exact(y0, z, u0, bq, cq)
                series = kernels._mouth_in_expiration(y0, z, u0 + (bq + cq * z) * z,
                                                      bq + 2 * cq * z, cq)
                worst_series = max(worst_series, abs(series - exact))
                if poly_ok:
                    worst_poly = max(worst_poly, abs(kernels._mouth_eval(a, z, math.exp(-z))
                                                     - exact))
    # concentrations up to 0.1: both forms to round-off wherever the kernel uses them
    assert worst_series < 1e-15
    assert worst_poly < 1e-15
    if d >= 0.5:  # typical steps: the smooth inputs always take the polynomial
        assert used_poly >= 40


def test_phases_longer_than_the_step_table():
    # RR 2/min with 5 ms steps: expirations of 28 s have 5600 steps, beyond the table,
    # so their coefficients are computed step by step; results converge the same way
    s = istlung.load_subject("normal").replace(rr=2.0)
    long_ = istlung.simulate(s, istlung.Protocol(duration=90.0, max_step=0.005), truth=False)
    short = istlung.simulate(s, istlung.Protocol(duration=90.0, max_step=0.01), truth=False)
    nmac = math.ceil((30.0 - s.ti) / 0.005)
    assert nmac > kernels._QCAP
    assert long_.meta["conservation"]["relative_imbalance"] < 1e-9
    assert np.abs(long_.fn2o - short.fn2o).max() < 1e-7


def test_tidal_volume_variability_changes_every_breath_table_entry():
    # per-breath tidal volumes make every D differ: coefficients recomputed, same physics
    proto = istlung.Protocol(duration=60.0, vt_cv=0.2)
    rec = istlung.simulate("emphysema", proto, seed=2)
    assert rec.truth.conservation["relative_imbalance"] < 1e-9
    np.testing.assert_array_equal(rec.fn2o, istlung.simulate("emphysema", proto, seed=2).fn2o)


def test_deferred_truth_first_access_from_many_threads():
    from concurrent.futures import ThreadPoolExecutor

    rec = istlung.simulate("normal", istlung.Protocol(duration=20.0))
    with ThreadPoolExecutor(max_workers=4) as pool:
        got = list(pool.map(lambda _: rec.truth.cv, range(8)))
    assert all(g is got[0] for g in got)  # computed once, the same array for everyone
    assert got[0] is not None and got[0].shape == rec.time_s.shape
