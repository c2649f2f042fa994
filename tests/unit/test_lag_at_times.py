"""A first-order analyser response on samples that are not evenly spaced."""

from __future__ import annotations

import numpy as np
import pytest

from istlung.model.artefacts import analyser, lag_at_times


def _signal(t):
    return (np.sin(t) > 0.3).astype(float) + 0.1 * np.cos(3.0 * t)


def test_evenly_spaced_samples_give_the_analyser_response():
    t = np.arange(0.0, 20.0, 0.04)
    x = _signal(t)
    # the same recursion: rounding only
    np.testing.assert_allclose(lag_at_times(t, x, 0.1), analyser(x, 25.0, 0.0, 0.1),
                               atol=1e-13)


def test_extra_samples_do_not_change_the_response_at_the_others():
    # a signal linear between the 25 Hz samples, seen at those samples and at extra
    # ones near a switch: the response at every sample is that of the 1 kHz grid
    t = np.arange(0.0, 20.0, 0.04)
    fine = np.arange(0.0, 19.999, 0.001)
    xf = np.interp(fine, t, _signal(t))
    ref = analyser(xf, 1000.0, 0.0, 0.1)
    sel = np.unique(np.concatenate([np.arange(0, fine.size, 40), np.arange(5000, 5100, 10)]))
    # exact for a piecewise-linear input: rounding only
    np.testing.assert_allclose(lag_at_times(fine[sel], xf[sel], 0.1), ref[sel], atol=1e-12)
    # and the evenly-spaced filter on the same samples is not: it is what this replaces
    assert np.max(np.abs(analyser(xf[sel], 25.0, 0.0, 0.1) - ref[sel])) > 1e-3


def test_no_response_is_the_signal():
    t = np.arange(5.0)
    assert lag_at_times(t, t ** 2, 0.0) == pytest.approx(t ** 2)
