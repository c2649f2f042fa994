"""Physical invariants of the forward model (docs/model.md §2, §6, §8)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import istlung

SUBJECTS = ("normal", "emphysema", "embolism")


@pytest.mark.parametrize("name", SUBJECTS)
@pytest.mark.parametrize("period", (60.0, 180.0))
@pytest.mark.parametrize("initial", ("equilibrated", "washin"))
def test_tracer_conservation(name, period, initial):
    rec = istlung.simulate(name, istlung.Protocol(period=period, initial=initial))
    c = rec.truth.conservation
    # docs/model.md §8: relative imbalance below 1e-9 on the integrator's own grid
    assert c["relative_imbalance"] < 1e-9
    # and the balance is not trivially zero: tracer did move through the mouth
    assert c["inspired"] > 1.0 and c["expired"] > 1.0


@pytest.mark.parametrize("name", SUBJECTS)
def test_periodic_end_expiratory_volume(name):
    s = istlung.load_subject(name)
    proto = istlung.Protocol(duration=120.0, fs=1000.0)
    rec = istlung.simulate(s, proto, truth=False)
    e = math.exp(-s.gamma * (60.0 / s.rr - s.ti))
    closed_form = s.vt * e / (1.0 - e)  # volume above relaxed, docs/model.md §2
    # the last breath start that falls on a sample; volumes there are end-expiratory
    tb = 60.0 / s.rr
    k = int(100.0 / tb)
    i = int(round(k * tb * proto.fs))
    t_i = rec.time_s[i]
    dt = t_i - k * tb
    assert abs(dt) < 1e-3  # a sample within 1 ms of the breath start
    # carry that sample's volume back/forward to the breath start exactly: after it,
    # inspiration adds vt/ti per s; before it, expiration decays as exp(-gamma t)
    if dt >= 0:
        v_start = rec.volume_l[i] - dt * s.vt / s.ti
    else:
        v_start = rec.volume_l[i] * math.exp(-s.gamma * (-dt))
    # after 100 s the transient e^(-k gamma T_E) is far below 1e-9
    assert v_start == pytest.approx(closed_form, rel=1e-9, abs=1e-12)


def test_three_identical_compartments_equal_one():
    one = istlung.load_subject("normal")
    third = (1 / 3, 1 / 3, 1 / 3)
    three = one.replace(tidal_fraction=third, volume_fraction=third, perfusion_fraction=third)
    proto = istlung.Protocol(period=60.0)
    a = istlung.simulate(one, proto)
    b = istlung.simulate(three, proto)
    # identical arithmetic up to round-off in the splits: 1e-12 is ~1e4 ulp of 0.06
    np.testing.assert_allclose(b.fn2o, a.fn2o, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.flow_l_s, a.flow_l_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.truth.fa, np.repeat(a.truth.fa, 3, axis=1), atol=1e-12)
    np.testing.assert_allclose(b.truth.cv, a.truth.cv, atol=1e-12)


@pytest.mark.parametrize("initial", ("equilibrated", "washin"))
def test_linearity_in_the_tracer(initial):
    s = istlung.load_subject("emphysema")
    p1 = istlung.Protocol(period=60.0, mean=0.03, amplitude=0.01, initial=initial)
    p2 = p1.replace(mean=0.06, amplitude=0.02)
    a = istlung.simulate(s, p1)
    b = istlung.simulate(s, p2)
    # the model is linear in F and C (docs/model.md §1); round-off only
    np.testing.assert_allclose(b.fn2o, 2 * a.fn2o, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(b.truth.ck, 2 * a.truth.ck, rtol=1e-12, atol=1e-15)


def test_zero_amplitude_equilibrated_stays_constant():
    proto = istlung.Protocol(amplitude=0.0, mean=0.05)
    rec = istlung.simulate("embolism", proto)
    np.testing.assert_allclose(rec.fn2o, 0.05, rtol=0, atol=1e-14)
    np.testing.assert_allclose(rec.truth.fa, 0.05, rtol=0, atol=1e-14)
    # blood contents are sums of five stores updated 11,000 times: round-off ~1e-14
    np.testing.assert_allclose(rec.truth.cv, 0.47 * 0.05, rtol=0, atol=1e-13)


def test_washin_rises_from_zero():
    rec = istlung.simulate("normal", istlung.Protocol(initial="washin", duration=60.0))
    assert rec.truth.fa[0, 0] == 0.0
    assert rec.truth.cv[0] == 0.0
    assert rec.truth.fa[-1, 0] > 0.02  # about half a minute of 6 % tracer washes in
    assert np.all(np.diff(rec.truth.ck[:, 4]) >= 0)  # the slowest store only fills


def test_step_refinement_converges():
    s = istlung.load_subject("normal")
    runs = [istlung.simulate(s, istlung.Protocol(period=60.0, max_step=h), truth=False).fn2o
            for h in (0.04, 0.02, 0.01)]
    e1 = np.abs(runs[0] - runs[2]).max()
    e2 = np.abs(runs[1] - runs[2]).max()
    # second-order scheme: halving the step cuts the error about 4x (accept >= 2.5x)
    assert e1 > 0
    assert e2 < e1 / 2.5


def test_inspiration_reads_the_inspired_sine():
    s = istlung.load_subject("normal")
    proto = istlung.Protocol(period=60.0, duration=30.0)
    rec = istlung.simulate(s, proto)
    tb = 60.0 / s.rr
    phase = np.mod(rec.time_s, tb)
    insp = phase < s.ti - 1e-9
    fi = 0.06 + 0.03 * np.sin(2 * np.pi * rec.time_s / 60.0)
    np.testing.assert_allclose(rec.fn2o[insp], fi[insp], atol=1e-15)
    assert np.all(rec.flow_l_s[insp] == pytest.approx(s.vt / s.ti))
    assert np.all(rec.flow_l_s[~insp] < 0)


def test_simulate_many_matches_simulate():
    subs = ["normal", "emphysema", "embolism", "normal"]
    proto = istlung.Protocol(duration=60.0, vt_cv=0.1, noise_f=0.001)
    many = istlung.simulate_many(subs, proto, seeds=[1, 2, 3, 4])
    for s, seed, rec in zip(subs, [1, 2, 3, 4], many, strict=True):
        one = istlung.simulate(s, proto, seed=seed)
        np.testing.assert_array_equal(rec.fn2o, one.fn2o)
        np.testing.assert_array_equal(rec.flow_l_s, one.flow_l_s)
        assert rec.meta["conservation"]["relative_imbalance"] < 1e-9


def test_artefacts_are_seeded():
    proto = istlung.Protocol(duration=30.0, noise_f=0.001, noise_flow=0.01, vt_cv=0.1,
                             delay=0.2, response_time=0.1)
    a = istlung.simulate("normal", proto, seed=5)
    b = istlung.simulate("normal", proto, seed=5)
    c = istlung.simulate("normal", proto, seed=6)
    np.testing.assert_array_equal(a.fn2o, b.fn2o)
    np.testing.assert_array_equal(a.flow_l_s, b.flow_l_s)
    assert not np.array_equal(a.fn2o, c.fn2o)
    noise = a.flow_l_s - a.truth.flow_clean
    assert np.std(noise) == pytest.approx(0.01, rel=0.05)  # 3000 samples: SE of SD ~1.3 %


def test_analyser_delay_shifts_the_signal():
    proto = istlung.Protocol(duration=30.0, delay=0.25)
    rec = istlung.simulate("normal", proto)
    clean = rec.truth.fn2o_clean
    # 0.25 s at 100 Hz is exactly 25 samples
    np.testing.assert_allclose(rec.fn2o[25:], clean[:-25], atol=1e-15)


def test_tidal_volume_variability():
    s = istlung.load_subject("normal")
    proto = istlung.Protocol(duration=300.0, vt_cv=0.1)
    rec = istlung.simulate(s, proto, seed=3)
    insp_flow = rec.flow_l_s[rec.flow_l_s > 0]
    vts = np.unique(np.round(insp_flow * s.ti, 12))
    assert len(vts) > 40  # one tidal volume per breath
    assert np.std(vts) / np.mean(vts) == pytest.approx(0.1, rel=0.3)  # 60 breaths
    assert rec.truth.conservation["relative_imbalance"] < 1e-9


@pytest.mark.parametrize("name", ("normal", "embolism"))
def test_driven_model_reproduces_the_parametric_run(name):
    s = istlung.load_subject(name)
    proto = istlung.Protocol(duration=120.0, fs=100.0, period=60.0)
    rec = istlung.simulate(s, proto)
    f, info = istlung.simulate_driven(s, rec.time_s, rec.flow_l_s, rec.truth.fi,
                                      volume_l=rec.volume_l, initial_f=0.06)
    assert info["conservation"]["relative_imbalance"] < 1e-9
    # with the sampled volumes the driven model moves exactly the same gas; what is
    # left is the flow's shape inside the sample intervals that hold a switch (none
    # for normal, whose switches fall on samples) and within expiration
    err = np.abs(f - rec.fn2o)
    assert np.median(err) < 1e-7
    assert err.max() < (1e-6 if name == "normal" else 1e-5)


def test_driven_model_without_volumes_integrates_the_flow():
    s = istlung.load_subject("normal")
    rec = istlung.simulate(s, istlung.Protocol(duration=60.0))
    f, info = istlung.simulate_driven(s, rec.time_s, rec.flow_l_s, rec.truth.fi, initial_f=0.06)
    assert info["conservation"]["relative_imbalance"] < 1e-9
    # the trapezoid mis-assigns ~3 mL per breath at each switch: close, not exact
    assert np.median(np.abs(f - rec.fn2o)) < 1e-3


def test_driven_model_rejects_bad_signals():
    s = istlung.load_subject("normal")
    t = np.arange(10) * 0.01
    with pytest.raises(istlung.IstlungError, match="non-finite"):
        istlung.simulate_driven(s, t, np.full(10, np.nan), np.full(10, 0.06))
    with pytest.raises(istlung.IstlungError, match="strictly increasing"):
        istlung.simulate_driven(s, t[::-1], np.ones(10), np.full(10, 0.06))
    with pytest.raises(istlung.IstlungError, match="empties"):
        istlung.simulate_driven(s, np.arange(1000) * 0.01, np.full(1000, -1.0),
                                np.full(1000, 0.06))
