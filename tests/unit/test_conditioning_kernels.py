"""The analyser-estimate kernels (istlung.analysis._conditioning_kernels) against
plain Python formulations of the same sums.

The kernels skip work that cannot change a floating point result (terms that
add zeros, sums of whole weights kept as integers) and take the selections of
the estimate in one pass; the numbers must be the same as the direct
formulation, bit for bit, on random data with gaps, windows clipped at the
ends of the recording, sharp and spread steps.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

import istlung
from istlung.analysis import _conditioning_kernels as kern
from istlung.analysis import conditioning
from istlung.analysis.breaths import zero_crossing


def _breath_rss(su, sru, suy, suu, n, srr, syy):
    suu = suu - su * su / n - sru * sru / srr
    return syy - suy * suy / suu if suu > 1e-12 else syy


def _rss_no_response(t, f, k0, t0, end, lo, n_pre, n_post, width):
    """Every sample of every window with its weight and its ``u``, all ten sums."""
    last = t.size - 1
    rss = total = 0.0
    for i in range(k0.size):
        a, b = max(k0[i] - n_pre, 0), min(k0[i] + n_post, last)
        wa, wb = 1 + max(n_pre - k0[i], 0), 1 + max(k0[i] + n_post - last, 0)
        while a <= b and t[a] - t0[i] < lo:
            a, wa = a + 1, 1
        while b >= a and not t[b] - t0[i] < end[i]:
            b, wb = b - 1, 1
        y0 = f[a] if a <= b else 0.0
        s = [0.0] * 10
        ok = True
        w = width[i]
        for k in range(a, b + 1):
            c = float(wa if k == a else (wb if k == b else 1))
            y = f[k] - y0
            if not math.isfinite(y):
                ok = False
                break
            x = t[k] - t0[i]
            u = min(max(x + 0.5 * w, 0.0) / w, 1.0) if w > 0.0 else (1.0 if x >= 0.0 else 0.0)
            for j, term in enumerate((c, c * x, c * y, c * x * x, c * x * y, c * y * y, c * u,
                                      c * u * x, c * u * y, c * u * u)):
                s[j] += term
        sn, sx, sy, sxx, sxy, syy, su, sux, suy, suu = s
        if not ok or sn < 4:
            continue
        s_rr = sxx - sx * sx / sn
        s_ry = sxy - sx * sy / sn
        s_ur = sux - su * sx / sn
        beta = s_ry / s_rr
        s_yy = (syy - sy * sy / sn) - beta * s_ry
        s_uy = (suy - su * sy / sn) - beta * s_ur
        rss += _breath_rss(su, s_ur, s_uy, suu, sn, s_rr, s_yy)
        total += s_yy
    return rss, total


def _windows_case(seed):
    rng = np.random.default_rng(seed)
    dt = (0.01, 0.1, 0.04)[seed % 3]
    n = int(rng.integers(200, 1500))
    steps = np.full(n, dt) * (1.0 + (0.2 * rng.random(n) if seed % 4 == 0 else 0.0))
    t = np.cumsum(steps) - 3 * dt
    f = rng.normal(0.05, 0.01, n)
    f[rng.integers(0, n, seed % 3)] = np.nan          # gaps drop windows
    if seed % 5 == 4:
        f[: n // 2] *= 1e160                           # squares beyond the largest float
        f[n // 2] = np.inf
    nb = int(rng.integers(3, 25))
    # steps near both ends (windows clipped there), some on samples
    t0 = np.sort(rng.uniform(t[0] - 0.3, t[-1] + 0.3, nb))
    on = rng.random(nb) < 0.3
    t0[on] = t[np.clip(np.searchsorted(t, t0[on]), 0, n - 1)]
    width = np.where(rng.random(nb) < 0.5, 0.0, 2.0 * dt * rng.random(nb))
    if seed % 2:
        width[:] = 0.0
    end = rng.uniform(0.0, 2.5, nb)
    pre = float(rng.uniform(0.05, 0.5))
    k0 = np.searchsorted(t, t0).astype(np.int64)
    return (t, f, k0, t0, end, -pre, int(math.ceil(pre / dt)) + 1,
            int(math.ceil(float(end.max()) / dt)) + 1, width)


@pytest.mark.parametrize("seed", range(40))
def test_rss_no_response_is_the_direct_sum_bit_for_bit(seed):
    args = _windows_case(seed)
    with np.errstate(all="ignore"):   # a window of one sample repeated: 0 / 0
        want = _rss_no_response(*args)
    assert repr(tuple(map(float, kern.rss_no_response(*args)))) == repr(tuple(map(float, want)))


@pytest.mark.parametrize("n_max", [1, 2, 3, 7, 20, 60])
def test_spread_rows_are_numpys_linspace_rounded(n_max):
    for n in range(n_max + 1, n_max + 400):
        want = np.linspace(0, n - 1, n_max).round().astype(int)
        assert np.array_equal(kern.spread_rows(n, n_max), want), n


def _usable_steps(t, qz, vol, has_vol, i0, i1, max_delay, n_max):
    """The NumPy formulation: zero crossings, the selection, then the step times."""
    t1 = zero_crossing(t, qz, i1)
    keep = np.flatnonzero((t[i0] - 0.5 > t[0]) & (t1 + max_delay < t[-1]))
    if keep.size > n_max:
        keep = keep[np.linspace(0, keep.size - 1, n_max).round().astype(int)]
    t0, spread, located = kern.step_times(t, qz, vol, has_vol, i0[keep], i1[keep])
    return t0, spread, t1[keep] - t0, located


@functools.cache
def _flow(case):
    base = istlung.Protocol(period=60.0, duration=240.0)
    if case == 0:
        return istlung.simulate("normal", base)
    if case == 1:
        return istlung.simulate("normal", base.replace(fs=10.0))   # steps spread
    return istlung.simulate("emphysema", base.replace(noise_flow=0.02, vt_cv=0.15), seed=3)


@pytest.mark.parametrize("case", range(3))
@pytest.mark.parametrize("n_max", [5, 17, 60, 1000])
def test_usable_steps_are_the_numpy_selection_bit_for_bit(case, n_max):
    rec = _flow(case)
    t, q = np.asarray(rec.time_s, dtype=float), np.asarray(rec.flow_l_s, dtype=float)
    br = conditioning._phases(t, q)
    i0, i1 = (br[c].to_numpy().astype(np.int64) for c in ("i_insp", "i_exp"))
    for vol, max_delay in ((np.asarray(rec.volume_l, dtype=float), 1.0), (t, 2.0)):
        args = (t, q, vol, vol is not t, i0, i1, max_delay, n_max)
        got, want = kern.usable_steps(*args), _usable_steps(*args)
        assert all(g.tobytes() == w.tobytes() for g, w in zip(got, want, strict=True))


def _first_largest(q, a, b):
    top = a
    for k in range(a, b):
        if q[k] > q[top]:
            top = k
    return top


def test_first_largest_is_the_running_comparison():
    rng = np.random.default_rng(5)
    for trial in range(3000):
        n = int(rng.integers(1, 40))
        q = rng.integers(-3, 4, n).astype(float) * (0.5 if trial % 2 else 1.0)
        q[rng.random(n) < 0.15] = np.nan
        q[rng.random(n) < 0.1] = -0.0
        q[rng.random(n) < 0.05] = -np.inf
        a = int(rng.integers(0, n))
        b = int(rng.integers(a + 1, n + 1))
        assert kern._first_largest(q, a, b) == _first_largest(q, a, b), (q, a, b)
