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


def _lag_kernel():
    """The compiled lag of :func:`lag_at_times` (numba imported on first use)."""
    global _LAG
    if _LAG is None:
        from numba import njit

        @njit(cache=True)
        def lag(t, x, tau, out):
            out[0] = x[0]
            last_h = -1.0
            a = b0 = b1 = 0.0
            for n in range(1, x.size):
                h = t[n] - t[n - 1]
                if h != last_h:
                    a = np.exp(-h / tau)
                    k = tau / h
                    b0 = 1.0 - k * (1.0 - a)
                    b1 = k * (1.0 - a) - a
                    last_h = h
                out[n] = a * out[n - 1] + b0 * x[n] + b1 * x[n - 1]
            return out

        _LAG = lag
    return _LAG


_LAG = None


def lag_at_times(t: np.ndarray, f: np.ndarray, response_time: float) -> np.ndarray:
    """A first-order response (time constant [s]) applied to samples at any times.

    The exact response to a signal held linear between its samples (first-order
    hold), step by step with each step's own interval: :func:`analyser`'s
    response for samples that are not evenly spaced (a fit that keeps extra
    samples around the breath switches). Starts in steady state at ``f[0]``.

    Parameters
    ----------
    t : ndarray, [s]
        Sample times, strictly increasing.
    f : ndarray
        Signal at ``t``.
    response_time : float, [s]
        Time constant (0: ``f`` itself).

    Returns
    -------
    ndarray
    """
    f = np.ascontiguousarray(f, dtype=float)
    if response_time <= 0.0 or f.size == 0:
        return f
    out = np.empty_like(f)
    return _lag_kernel()(np.ascontiguousarray(t, dtype=float), f, float(response_time), out)
