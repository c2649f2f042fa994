"""The driven model's steps: against per-sample stepping, the solve_ivp reference, masks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import istlung
from istlung.model import kernels
from istlung.model.engine import DrivenSignals

DATA = Path(__file__).resolve().parents[1] / "data" / "reference_fn2o.npz"


def _drive(name, period=180.0, **proto):
    s = istlung.load_subject(name)
    rec = istlung.simulate(s, istlung.Protocol(period=period, **proto), seed=3)
    return s, rec


@pytest.mark.parametrize("name", ("normal", "emphysema", "embolism"))
def test_steps_agree_with_per_sample_stepping(name):
    s, rec = _drive(name)
    args = (s, rec.time_s, rec.flow_l_s, rec.truth.fi)
    f, info = istlung.simulate_driven(*args, volume_l=rec.volume_l, initial_f=0.06)
    # max_step = the sampling interval: one step per sample interval (the layout
    # before steps spanned samples)
    f1, info1 = istlung.simulate_driven(*args, volume_l=rec.volume_l, initial_f=0.06,
                                        max_step=0.01)
    steps = DrivenSignals(rec.time_s, rec.flow_l_s, rec.truth.fi, volume_l=rec.volume_l)
    assert steps.n_steps < rec.time_s.size / 8  # ~10 samples a step at 100 Hz
    # both are second order in the step; what is left is the 0.1 s step's own error,
    # ~1e-7 as the parametric kernel's (docs/model.md §11: 1.3e-7 against solve_ivp)
    assert np.max(np.abs(f - f1)) < 3e-7
    for i in (info, info1):
        assert i["conservation"]["relative_imbalance"] < 1e-9
    # the tracer inspired is the same whatever the stepping: each step's quadratic
    # input carries exactly the tracer of the sample intervals it spans
    assert info["conservation"]["inspired"] == pytest.approx(
        info1["conservation"]["inspired"], rel=1e-12)


@pytest.mark.parametrize("name,period,bound", [("normal", 60, 2e-7), ("normal", 180, 2e-7),
                                               ("emphysema", 180, 2e-6),
                                               ("embolism", 60, 5e-6)])
def test_steps_agree_with_the_solve_ivp_reference(name, period, bound):
    with np.load(DATA) as z:
        ref = z[f"{name}_{period}_fn2o"]
    s, rec = _drive(name, float(period))
    f, _ = istlung.simulate_driven(s, rec.time_s, rec.flow_l_s, rec.truth.fi,
                                   volume_l=rec.volume_l, initial_f=0.06)
    # normal: 5e-8 (switches on samples, as the parametric run's 9e-8). emphysema and
    # embolism switch between samples, where the driven flow is piecewise constant
    # instead of the reference's exponential: 9e-7 and 3.2e-6, the same with one step
    # per sample interval
    assert np.max(np.abs(f - ref)) < bound


def test_noisy_inspired_concentration_is_not_smoothed_away():
    # the fit drives the model with the recorded (noisy) inspired concentration: a
    # step spanning ten samples must carry the same tracer as ten per-sample steps
    s, rec = _drive("normal", 60.0, duration=120.0)
    rng = np.random.default_rng(5)
    fi = rec.truth.fi + rng.normal(0.0, 1e-3, rec.time_s.size)
    args = (s, rec.time_s, rec.flow_l_s, fi)
    f, info = istlung.simulate_driven(*args, volume_l=rec.volume_l, initial_f=0.06)
    f1, info1 = istlung.simulate_driven(*args, volume_l=rec.volume_l, initial_f=0.06,
                                        max_step=0.01)
    exp = rec.flow_l_s <= 0
    # the noise enters each step as a quadratic in volume, not sample by sample: the
    # mouth differs by a fraction of the noise early in expiration (deadspace gas)
    # and far less once alveolar gas arrives
    assert np.max(np.abs(f - f1)[exp]) < 5e-4
    assert np.median(np.abs(f - f1)[exp]) < 2e-5
    assert info["conservation"]["inspired"] == pytest.approx(
        info1["conservation"]["inspired"], rel=1e-12)


def test_sample_mask_and_reuse_of_the_layout():
    s, rec = _drive("normal", 60.0, duration=120.0)
    signals = DrivenSignals(rec.time_s, rec.flow_l_s, rec.truth.fi, volume_l=rec.volume_l)
    full, info = signals.run(s, initial_f=0.06)
    ref, _ = istlung.simulate_driven(s, rec.time_s, rec.flow_l_s, rec.truth.fi,
                                     volume_l=rec.volume_l, initial_f=0.06)
    np.testing.assert_array_equal(full, ref)
    want = (rec.flow_l_s <= 0) & (np.arange(rec.time_s.size) % 3 == 0)
    part, info_p = signals.run(s, initial_f=0.06, samples=want)
    np.testing.assert_array_equal(part[want], full[want])
    assert np.all(np.isnan(part[~want]))
    assert info_p["conservation"] == info["conservation"]
    # a second subject on the same layout is the same as its own call
    other = istlung.load_subject("embolism")
    a, _ = signals.run(other, initial_f=0.06)
    b, _ = istlung.simulate_driven(other, rec.time_s, rec.flow_l_s, rec.truth.fi,
                                   volume_l=rec.volume_l, initial_f=0.06)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(istlung.IstlungError, match="samples"):
        signals.run(s, samples=want[:-1])


def test_truth_inside_a_step_is_interpolated():
    s, rec = _drive("embolism", 60.0, duration=120.0)
    args = (s, rec.time_s, rec.flow_l_s, rec.truth.fi)
    _, info = istlung.simulate_driven(*args, volume_l=rec.volume_l, initial_f=0.06, truth=True)
    _, info1 = istlung.simulate_driven(*args, volume_l=rec.volume_l, initial_f=0.06,
                                       truth=True, max_step=0.01)
    # linear in time across a step of 0.1 s, as the parametric kernel's truth: the
    # alveolar concentration bends by up to ~3e-5 over an inspiration's step
    assert np.max(np.abs(info["fa"] - info1["fa"])) < 1e-4
    assert np.max(np.abs(info["ca"] - info1["ca"])) < 1e-4
    ends = DrivenSignals(*args[1:], volume_l=rec.volume_l).scum < 0
    # at a sample that ends a step the truth is the step's own state, not interpolated
    assert np.max(np.abs(info["fa"] - info1["fa"])[ends]) < 2e-6


def test_sample_intervals_longer_than_the_step():
    s, rec = _drive("normal", 60.0, duration=120.0, fs=4.0)  # 0.25 s between samples
    args = (s, rec.time_s, rec.flow_l_s, rec.truth.fi)
    f, info = istlung.simulate_driven(*args, volume_l=rec.volume_l, initial_f=0.06)
    f1, _ = istlung.simulate_driven(*args, volume_l=rec.volume_l, initial_f=0.06,
                                    max_step=0.02)
    steps, send, scum = kernels.driven_schedule(rec.time_s, rec.flow_l_s, np.diff(rec.volume_l),
                                                rec.truth.fi, 0.1)
    assert np.all(steps[:, kernels._SC_H] <= 0.1 * (1 + 1e-9))
    assert np.all(np.diff(steps[:, kernels._SC_T1]) > 0)
    assert np.all(np.diff(send) >= 0) and send[-1] == rec.time_s.size - 1
    assert info["conservation"]["relative_imbalance"] < 1e-9
    # five times finer steps: the 0.1 s step's second-order error, as above
    assert np.max(np.abs(f - f1)) < 3e-7


def test_layout_of_a_switch_inside_a_sample_interval():
    # flow +1 L/s, then -1 L/s, and the interval [0.2, 0.3] s holding the switch moves
    # no net volume: it is cut at 0.25 s, where it has inspired as much as it expires
    t = np.arange(6) * 0.1
    q = np.array([1.0, 1.0, 1.0, -1.0, -1.0, -1.0])
    v = np.array([0.0, 0.1, 0.2, 0.2, 0.1, 0.0])
    fi = 0.05 + 0.01 * t
    steps, send, scum = kernels.driven_schedule(t, q, np.diff(v), fi, 0.25)
    np.testing.assert_allclose(steps[:, kernels._SC_T1], [0.25, 0.5])
    np.testing.assert_allclose(steps[:, kernels._SC_DV], [0.25, -0.25])
    np.testing.assert_allclose(steps[:, kernels._SC_THETA], [0.5, 0.5])
    # the inspired concentration after 0, half and all of the inspiration's volume
    np.testing.assert_allclose(steps[0, kernels._SC_FI0:], [0.05, 0.05125, 0.0525])
    np.testing.assert_array_equal(send, [2, 5])
    # volume moved within the step at each sample; the last ends its step
    np.testing.assert_allclose(scum[1:], [0.1, 0.2, 0.05, 0.15, -1.0])
    # a shorter max_step cuts every step at 0.1 s, the samples' spacing
    steps, send, _ = kernels.driven_schedule(t, q, np.diff(v), fi, 0.1)
    np.testing.assert_allclose(steps[:, kernels._SC_T1], [0.1, 0.2, 0.25, 0.3, 0.4, 0.5])
    np.testing.assert_array_equal(send, [1, 2, 2, 3, 4, 5])
