"""Agreement with an independent plain solve_ivp implementation of docs/model.md.

The reference outputs (RK45, rtol 1e-10, atol 1e-13) are stored in
tests/data/reference_fn2o.npz by tests/make_reference_data.py, because the
reference takes about a minute for the six cases. One short case is also
recomputed live so the stored file cannot drift from the reference code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import istlung
from reference_model import reference_simulate

DATA = Path(__file__).resolve().parents[1] / "data" / "reference_fn2o.npz"
CASES = [(n, p) for n in ("normal", "emphysema", "embolism") for p in (60, 180)]


@pytest.fixture(scope="module")
def stored():
    with np.load(DATA) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("name,period", CASES)
def test_fn2o_matches_reference_every_sample(stored, name, period):
    rec = istlung.simulate(name, istlung.Protocol(period=float(period)), truth=False)
    ref = stored[f"{name}_{period}_fn2o"]
    assert ref.shape == rec.fn2o.shape
    # required: max |delta fn2o| <= 1e-6 over every sample of 540 s
    assert np.max(np.abs(rec.fn2o - ref)) <= 1e-6
    # the flows are analytic in both; they agree to round-off (1e-12 L/s)
    np.testing.assert_allclose(rec.flow_l_s, stored[f"{name}_{period}_flow"], atol=1e-12)


def test_stored_reference_is_current():
    s = istlung.load_subject("embolism")
    _, f, _ = reference_simulate(s, period=60.0, duration=20.0, rtol=1e-10, atol=1e-13)
    rec = istlung.simulate(s, istlung.Protocol(period=60.0, duration=20.0), truth=False)
    assert np.max(np.abs(rec.fn2o - f)) <= 1e-6


@pytest.mark.parametrize("name,initial", [("normal", "equilibrated"), ("emphysema", "washin")])
def test_multi_forcing_matches_reference(name, initial):
    # a sum of two sines is simulated as one run per sine added up (linearity of
    # the tracer equations); the reference integrates the summed forcing in one
    # go, so agreement checks the superposition, the wash-in split of the
    # initial state and the mean carried by the first sine
    s = istlung.load_subject(name)
    periods, amps = (60.0, 180.0), (0.02, 0.01)
    _, f, flow = reference_simulate(s, period=periods, amplitude=amps, duration=60.0,
                                    initial=initial, rtol=1e-10, atol=1e-13)
    rec = istlung.simulate(s, istlung.Protocol(period=periods, amplitude=amps, duration=60.0,
                                               initial=initial), truth=False)
    # same bound as the single-sine oracle test above (1e-6 over every sample)
    assert np.max(np.abs(rec.fn2o - f)) <= 1e-6
    np.testing.assert_allclose(rec.flow_l_s, flow, atol=1e-12)
    # the superposition is not trivially the first sine: the 180 s sine moves F
    one = istlung.simulate(s, istlung.Protocol(period=60.0, amplitude=0.02, duration=60.0,
                                               initial=initial), truth=False)
    assert np.max(np.abs(rec.fn2o - one.fn2o)) > 1e-3
