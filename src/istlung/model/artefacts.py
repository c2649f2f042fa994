"""Measurement artefacts of docs/model.md §7: all off by default, all seeded."""

from __future__ import annotations

import numpy as np


def breath_tidal_volumes(vt: float, n_breaths: int, cv: float,
                         rng: np.random.Generator) -> np.ndarray:
    """Tidal volume of each breath [L]: ``vt (1 + cv e)``, ``e`` ~ N(0, 1) truncated at 3 SD."""
    if cv == 0.0:
        return np.full(n_breaths, vt)
    e = np.clip(rng.standard_normal(n_breaths), -3.0, 3.0)
    return vt * (1.0 + cv * e)


def analyser(f: np.ndarray, fs: float, delay: float, response_time: float) -> np.ndarray:
    """Apply a transport delay [s] and a first-order response (time constant [s]).

    The delayed signal is linearly interpolated; before the first delayed sample
    the analyser reads the first value. The first-order lag is discretised
    exactly for a signal held linear between samples (first-order hold).
    """
    out = np.asarray(f, dtype=float)
    n = out.size
    if delay > 0.0:
        t = np.arange(n) / fs
        out = np.interp(t - delay, t, out, left=out[0])
    if response_time > 0.0:
        # deferred: scipy.signal costs 810 ms at import
        from scipy.signal import lfilter

        a = np.exp(-1.0 / (fs * response_time))
        # first-order hold: y[n] = a y[n-1] + b0 x[n] + b1 x[n-1]
        k = fs * response_time
        b0 = 1.0 - k * (1.0 - a)
        b1 = k * (1.0 - a) - a
        zi = np.array([out[0] * (1.0 - b0)])  # steady state at the first value
        out, _ = lfilter([b0, b1], [1.0, -a], out, zi=zi)
    return out


def add_noise(x: np.ndarray, sd: float, rng: np.random.Generator) -> np.ndarray:
    """Add Gaussian white noise of standard deviation ``sd`` (``x`` itself when sd = 0)."""
    if sd == 0.0:
        return np.asarray(x, dtype=float)
    return x + sd * rng.standard_normal(x.shape)
