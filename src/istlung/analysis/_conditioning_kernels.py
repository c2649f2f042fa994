"""Compiled kernels of the signal conditioning (:mod:`istlung.analysis.conditioning`).

* :func:`usable_steps`, :func:`step_times`: which inspirations the analyser
  estimate uses and where each one's gas step happens, from the flow (and
  the volume where the flow jumps between samples).
* :func:`steps_at_samples`, :func:`residual_at_zero`: whether the steps show
  no analyser response at all, and the step fit's residual there (one pass
  over the windows, :func:`rss_no_response`).
* :func:`static_sums`, :func:`rss_table`: the residual of the analyser step
  fit for many delays at one time constant, from suffix sums along each
  breath's window (the first-order response after the step is
  ``1 - A exp(-(r - r0) / tau)``, so every sum over the samples after the
  step is a weighted suffix sum that one backward pass per time constant
  gives for every delay).
* :func:`nelder_mead`: the simplex polish of the fit in ``(d, log tau)``.

Compiled with ``cache=True``: the first call of a fresh install compiles
(a few seconds), later processes load the cached machine code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ----------------------------------------------------------------------------- step times


@njit(cache=True)
def _smoothed(q, a, b, out):
    """Centred 5-point running mean of ``q[a:b]`` (fewer points at the ends)."""
    n = b - a
    for i in range(n):
        lo = max(i - 2, 0)
        hi = min(i + 3, n)
        s = 0.0
        for k in range(lo, hi):
            s += q[a + k]
        out[i] = s / (hi - lo)


@njit(cache=True)
def _line_start(t, q, a, top, peak, fallback):
    """Straight line through the rise between 10 % and 40 % of the peak flow,
    extrapolated back to zero flow (a first estimate) [s]."""
    n_sel = 0
    sx = 0.0
    sy = 0.0
    for k in range(a, top + 1):
        if 0.1 * peak <= q[k] <= 0.4 * peak:
            n_sel += 1
    lo = -1
    hi = -1
    if n_sel < 2:
        first = -1
        for k in range(a, top + 1):
            if q[k] >= 0.1 * peak:
                first = k
                break
        if first <= a:
            return fallback
        lo, hi = first - 1, first
    tref = 0.0
    found = False
    for k in range(a, top + 1):
        if (lo < 0 and 0.1 * peak <= q[k] <= 0.4 * peak) or (lo >= 0 and lo <= k <= hi):
            if not found:
                tref = t[k]
                found = True
    # least-squares line through the selected samples
    cnt = 0
    sxx = 0.0
    sxy = 0.0
    t_last = tref
    for k in range(a, top + 1):
        if (lo < 0 and 0.1 * peak <= q[k] <= 0.4 * peak) or (lo >= 0 and lo <= k <= hi):
            x = t[k] - tref
            cnt += 1
            sx += x
            sy += q[k]
            sxx += x * x
            sxy += x * q[k]
            t_last = t[k]
    den = cnt * sxx - sx * sx
    if den <= 0.0:
        return fallback
    slope = (cnt * sxy - sx * sy) / den
    icpt = (sy - slope * sx) / cnt
    if not slope > 0.0:
        return fallback
    start = tref - icpt / slope
    return min(max(start, t[a - 1]), t_last)


@njit(cache=True)
def _hinge_columns(x):
    """The hinge's regressors at ``x = t - ts``: ``min(x, 0)``, ``max(x, 0)``, ``max(x, 0)^2``."""
    c1 = x if x > 0.0 else 0.0
    return (x if x < 0.0 else 0.0), c1, c1 * c1


@njit(cache=True)
def _solve3(g, bv):
    """Least-squares coefficients from the normal equations ``g c = bv`` (3 x 3,
    destroyed); a column that carries no sample (zero diagonal) gets 0."""
    scale = max(g[0, 0], max(g[1, 1], g[2, 2]))
    keep = np.empty(3, dtype=np.bool_)
    for i in range(3):
        keep[i] = g[i, i] > 1e-14 * scale
    for i in range(3):
        if not keep[i] or g[i, i] <= 1e-14 * scale:
            keep[i] = False
            continue
        for j in range(i + 1, 3):
            if keep[j]:
                f = g[j, i] / g[i, i]
                for k in range(i, 3):
                    g[j, k] -= f * g[i, k]
                bv[j] -= f * bv[i]
    coef = np.zeros(3)
    for i in range(2, -1, -1):
        if keep[i]:
            s = bv[i]
            for j in range(i + 1, 3):
                s -= g[i, j] * coef[j]
            coef[i] = s / g[i, i]
    return coef


@njit(cache=True)
def _hinge_rss(t, q, lo, hi, ts):
    """Residual of ``e min(x, 0) + s max(x, 0) + c max(x, 0)^2`` (``x = t - ts``)
    fitted by least squares to the samples ``lo..hi`` that are not exactly zero."""
    g = np.zeros((3, 3))
    bv = np.zeros(3)
    cnt = 0
    for k in range(lo, hi):
        y = q[k]
        if y == 0.0 or not math.isfinite(y):
            continue
        col = _hinge_columns(t[k] - ts)
        for i in range(3):
            bv[i] += col[i] * y
            for j in range(3):
                g[i, j] += col[i] * col[j]
        cnt += 1
    if cnt < 5:
        return np.inf
    coef = _solve3(g, bv)
    fit = 0.0
    for k in range(lo, hi):
        y = q[k]
        if y == 0.0 or not math.isfinite(y):
            continue
        c0, c1, c2 = _hinge_columns(t[k] - ts)
        p = coef[0] * c0 + coef[1] * c1 + coef[2] * c2
        fit += (y - p) * (y - p)
    return fit


@njit(cache=True)
def _hinge_start(t, q, a, top, peak, sm, t_first):
    """Where the flow leaves zero: the kink of a hinge fitted around it [s].

    The flow before the start is a straight line through zero (the end of
    an expiration, or a pause), after it a parabola through zero; the kink
    time is found by a grid search on the residual refined by a parabola,
    twice, each time in a window from half the rise time before the current
    estimate to where the (smoothed) flow reaches half its peak. The
    samples are chosen by time, not by value, so that flowmeter noise does
    not select them; exactly zero samples (a deadband) are left out.
    """
    t_s = t_first
    t_hi = t[top]
    for k in range(0, top - a + 1):
        if sm[k] >= 0.5 * peak:
            t_hi = t[a + k]
            break
    dt = t[a] - t[a - 1]
    n_grid = 101
    for _ in range(2):
        w2 = max(t_hi - t_s, 3.0 * dt)
        w0, w1 = t_s - 0.5 * w2, t_s + w2
        lo = a
        while lo > 1 and t[lo - 1] >= w0 and a - lo < 400:
            lo -= 1
        hi = a
        while hi < top + 1 and t[hi] <= w1:
            hi += 1
        best = np.inf
        kb = -1
        rss = np.empty(n_grid)
        step = w2 / (n_grid - 1)
        g0 = t_s - 0.5 * w2
        for i in range(n_grid):
            rss[i] = _hinge_rss(t, q, lo, hi, g0 + i * step)
            if rss[i] < best:
                best = rss[i]
                kb = i
        if kb < 0:
            return t_first
        off = 0.0
        if 0 < kb < n_grid - 1:
            den = rss[kb - 1] - 2.0 * rss[kb] + rss[kb + 1]
            if den > 0.0 and math.isfinite(den):
                off = 0.5 * (rss[kb - 1] - rss[kb + 1]) / den
        t_s = g0 + (kb + off) * step
    return t_s


@njit(cache=True, error_model="numpy")
def _first_largest(q, a, b):
    """The first index of the largest of ``q[a:b]`` (``a < b``; a NaN is never
    the largest, ``a`` when ``q[a]`` is NaN): the ``top`` of
    ``for k in range(a, b): if q[k] > q[top]: top = k`` from ``top = a``.

    The largest value comes from four running maxima (the largest of a set
    is the same in any order; one running maximum is a chain of dependent
    comparisons), its first index from a scan that stops there."""
    p0 = p1 = p2 = p3 = q[a]
    k = a + 1
    while k + 3 < b:
        v0, v1, v2, v3 = q[k], q[k + 1], q[k + 2], q[k + 3]
        p0 = v0 if v0 > p0 else p0
        p1 = v1 if v1 > p1 else p1
        p2 = v2 if v2 > p2 else p2
        p3 = v3 if v3 > p3 else p3
        k += 4
    while k < b:
        p0 = q[k] if q[k] > p0 else p0
        k += 1
    p0 = p1 if p1 > p0 else p0
    p2 = p3 if p3 > p2 else p2
    peak = p2 if p2 > p0 else p0
    for k in range(a, b):
        if q[k] == peak:
            return k
    return a   # q[a] is NaN: nothing compares larger


@njit(cache=True)
def step_times(t, q, vol, has_vol, i0, i1):
    """Step time [s], spread [s] and whether the volume located it, for each
    inspiration ``[i0, i1)``.

    Where the flow jumps (the largest rise between two samples before the
    peak is more than half the peak flow), the switch lies in that sample
    interval: located from the volume increment when the volume holds more
    than an integral of the two samples (trapezoid or rectangle rule) does
    (spread 0), else put at the middle and spread over the interval.
    Elsewhere it is where a smoothly rising flow leaves zero
    (:func:`_hinge_start`, from a straight-line first estimate).
    """
    nb = i0.size
    t0 = np.empty(nb)
    spread = np.zeros(nb)
    located_at = np.zeros(nb, dtype=np.bool_)
    for j in range(nb):
        a, b = i0[j], i1[j]
        mid = 0.5 * (t[a - 1] + t[a])
        if b - a < 3:
            t0[j] = mid
            continue
        # the first largest flow, and the largest rise before it (the previous
        # value kept in a register: the same comparisons as against q[k - 1])
        top = _first_largest(q, a, b)
        peak = q[top]
        kj = a
        inc = q[a] - q[a - 1]
        prev = q[a]
        for k in range(a + 1, top + 1):
            v = q[k]
            if v - prev > inc:
                inc = v - prev
                kj = k
            prev = v
        if inc > 0.5 * peak:
            dtk = t[kj] - t[kj - 1]
            qa, qb = q[kj - 1], q[kj]
            located = False
            if has_vol:
                dv = vol[kj] - vol[kj - 1]
                den = qb - qa
                # a volume integrated from the samples themselves (trapezoid or
                # rectangle rule) holds nothing about where the switch fell
                tol = 1e-6 * den * dtk
                informative = (abs(dv - 0.5 * (qa + qb) * dtk) > tol
                               and abs(dv - qa * dtk) > tol and abs(dv - qb * dtk) > tol)
                if math.isfinite(dv) and den > 0.0 and informative:
                    frac = (dv - qa * dtk) / (den * dtk)
                    t0[j] = t[kj] - dtk * min(max(frac, 0.0), 1.0)
                    located = True
            located_at[j] = located
            if not located:
                t0[j] = 0.5 * (t[kj - 1] + t[kj])
                spread[j] = dtk
            continue
        # zero crossing of the straight line between the samples at the switch
        qa, qb = q[a - 1], q[a]
        den = qa - qb
        frac = qa / den if den != 0.0 else 0.0
        fallback = t[a - 1] + (t[a] - t[a - 1]) * min(max(frac, 0.0), 1.0)
        first = _line_start(t, q, a, top, peak, fallback)
        sm = np.empty(top - a + 1)
        _smoothed(q, a, top + 1, sm)
        speak = 0.0
        for k in range(sm.size):
            speak = max(speak, sm[k])
        t0[j] = _hinge_start(t, q, a, top, speak, sm, first)
    return t0, spread, located_at


@njit(cache=True, error_model="numpy", inline="always")
def _round_half_even(y):
    """``y`` rounded to the nearest integer, ties to even (NumPy's ``round``)."""
    fl = math.floor(y)
    r = y - fl            # exact: y and its floor are within a factor of two
    if r > 0.5 or (r == 0.5 and fl % 2.0 != 0.0):
        return int(fl) + 1
    return int(fl)


@njit(cache=True, error_model="numpy")
def spread_rows(n, n_max):
    """``np.linspace(0, n - 1, n_max).round().astype(int)`` for ``n > n_max``:
    ``n_max`` of ``n`` rows spread evenly, the first and the last included."""
    out = np.empty(max(n_max, 0), dtype=np.int64)
    if n_max == 1:
        out[0] = 0
    elif n_max > 1:
        step = float(n - 1) / (n_max - 1)
        for j in range(n_max - 1):
            out[j] = _round_half_even(j * step)
        out[n_max - 1] = n - 1
    return out


@njit(cache=True, error_model="numpy")
def usable_steps(t, qz, vol, has_vol, i0, i1, max_delay, n_max):
    """The steps of up to ``n_max`` inspirations ``[i0, i1)`` spread over the
    recording (see ``conditioning._step_windows``): those starting more than
    0.5 s after the first sample whose end (the flow's zero crossing in
    ``[i1 - 1, i1]``, interpolated linearly) lies more than ``max_delay``
    before the last; ``n_max`` of them, evenly spread, when there are more.
    Returns the step time, spread and whether the volume located it
    (:func:`step_times`) and the inspiration's duration from the step [s]."""
    nb = i0.size
    t1 = np.empty(nb)
    keep = np.empty(nb, dtype=np.int64)
    nk = 0
    for j in range(nb):
        k = i1[j]
        qa, qb = qz[k - 1], qz[k]
        den = qa - qb
        frac = qa / den if den != 0.0 else 0.0
        frac = 0.0 if frac < 0.0 else (1.0 if frac > 1.0 else frac)
        t1[j] = t[k - 1] + (t[k] - t[k - 1]) * frac
        if t[i0[j]] - 0.5 > t[0] and t1[j] + max_delay < t[t.size - 1]:
            keep[nk] = j
            nk += 1
    rows = keep[:nk]
    if nk > n_max:
        rows = rows[spread_rows(nk, n_max)]
    t0, spread, located = step_times(t, qz, vol, has_vol, i0[rows], i1[rows])
    return t0, spread, t1[rows] - t0, located


@njit(cache=True)
def steps_at_samples(t, f, t0, width, dt, tol):
    """True when every step shows no analyser response: the concentration
    passes from the expired to the inspired level between the two samples
    around the step time ``t0`` (the first sample at or after it is the
    first one changed) and bends nowhere else near it.

    Per step, ``J = f[k] - f[k-1]`` with ``t[k - 1] < t0 <= t[k]``, and the
    second differences of the two sample intervals before and the two after
    it; summed over the steps, their squares must stay below ``tol**2``
    times the sum of ``J**2`` (a response of a fifth of a sample interval
    leaves ``exp(-5) J`` in the interval after the step, a delay of one
    sample moves the whole step there), and each interval's own change
    below ``0.01`` of it (a step, not a drift). A sharp step (``width`` 0)
    must lie within a quarter of a sample interval before ``t[k]``: further,
    a delay up to ``t[k] - t0`` would show the same samples. Any step
    without three finite samples before it and two after fails.
    """
    n = t.size
    s_jump = 0.0
    s_bend = 0.0
    s_drift = 0.0
    for j in range(t0.size):
        k = np.searchsorted(t, t0[j])
        if k < 3 or k + 2 >= n:
            return False
        if width[j] <= 0.0 and t[k] - t0[j] > 0.25 * dt:
            return False
        for i in range(k - 3, k + 3):
            if not math.isfinite(f[i]):
                return False
        jump = f[k] - f[k - 1]
        before = f[k - 1] - f[k - 2]
        after = f[k + 1] - f[k]
        bend_before = before - (f[k - 2] - f[k - 3])
        bend_after = after - (f[k + 2] - f[k + 1])
        s_jump += jump * jump
        s_bend += bend_before * bend_before + bend_after * bend_after
        s_drift += before * before + after * after
    return s_jump > 0.0 and s_bend <= tol * tol * s_jump and s_drift <= 1e-4 * s_jump


# ----------------------------------------------------------------------------- step fit


@njit(cache=True)
def step_windows(t, f, k0, t0, end, lo, n_pre, n_post):
    """The step fit's windows (see ``conditioning._step_sums``): per breath the
    samples ``k0 - n_pre .. k0 + n_post`` (clipped to the recording) with
    ``lo <= t - t0 < end``; rows with a non-finite sample inside or fewer than
    4 inside are dropped. Returns the kept rows' indices and ``r``, ``m``,
    ``rc``, ``yp``, ``n``, ``srr``, ``syy`` (a constant and a slope projected
    out of each row)."""
    nb = k0.size
    nc = n_pre + n_post + 1
    last = t.size - 1
    keep = np.zeros(nb, dtype=np.bool_)
    for i in range(nb):
        cnt = 0
        ok = True
        for j in range(nc):
            k = min(max(k0[i] - n_pre + j, 0), last)
            x = t[k] - t0[i]
            if lo <= x < end[i]:
                cnt += 1
                if not math.isfinite(f[k]):
                    ok = False
                    break
        keep[i] = ok and cnt >= 4
    rows = np.flatnonzero(keep)
    nr = rows.size
    r = np.zeros((nr, nc))
    m = np.zeros((nr, nc))
    rc = np.zeros((nr, nc))
    yp = np.zeros((nr, nc))
    n = np.zeros(nr)
    srr = np.zeros(nr)
    syy = np.zeros(nr)
    yc = np.zeros(nc)
    for a in range(nr):
        i = rows[a]
        sn = 0.0
        sr = 0.0
        sy = 0.0
        for j in range(nc):
            k = min(max(k0[i] - n_pre + j, 0), last)
            x = t[k] - t0[i]
            r[a, j] = x
            if lo <= x < end[i]:
                m[a, j] = 1.0
                sn += 1.0
                sr += x
                sy += f[k]
        rbar = sr / sn
        ybar = sy / sn
        s_rr = 0.0
        s_ry = 0.0
        for j in range(nc):
            if m[a, j] > 0.0:
                k = min(max(k0[i] - n_pre + j, 0), last)
                rc[a, j] = r[a, j] - rbar
                yc[j] = f[k] - ybar
                s_rr += rc[a, j] * rc[a, j]
                s_ry += rc[a, j] * yc[j]
            else:
                yc[j] = 0.0
        beta = s_ry / s_rr
        s_yy = 0.0
        for j in range(nc):
            if m[a, j] > 0.0:
                yp[a, j] = yc[j] - beta * rc[a, j]
                s_yy += yp[a, j] * yp[a, j]
        n[a] = sn
        srr[a] = s_rr
        syy[a] = s_yy
    return rows, r, m, rc, yp, n, srr, syy


@njit(cache=True, error_model="numpy", inline="always")
def _window_bounds(t, k0, t0, end, lo, n_pre, n_post, last):
    """First and last sample ``a, b`` of a window of :func:`rss_no_response`
    (``lo <= t - t0 < end`` within ``k0 - n_pre .. k0 + n_post``), and how
    often the window holds each (a window clipped at an end of the recording
    repeats its end sample, as :func:`step_windows` does)."""
    a = max(k0 - n_pre, 0)
    b = min(k0 + n_post, last)
    wa = 1 + max(n_pre - k0, 0)
    wb = 1 + max(k0 + n_post - last, 0)
    while a <= b and t[a] - t0 < lo:
        a += 1
        wa = 1
    while b >= a and not t[b] - t0 < end:
        b -= 1
        wb = 1
    return a, b, wa, wb


@njit(cache=True, error_model="numpy", inline="always")
def _sharp_sample(s, x, y, c):
    """Add one sample of weight ``c`` to the moments ``s`` of :func:`_sharp_sums`."""
    cnt, sx, sy, sxx, sxy, syy, cu, sux, suy = s
    cx = c * x
    cy = c * y
    if x >= 0.0:
        return (cnt + c, sx + cx, sy + cy, sxx + cx * x, sxy + cx * y, syy + cy * y,
                cu + c, sux + cx, suy + cy)
    return cnt + c, sx + cx, sy + cy, sxx + cx * x, sxy + cx * y, syy + cy * y, cu, sux, suy


@njit(cache=True, error_model="numpy")
def _sharp_sums_checked(t, f, a, b, wa, wb, t0, y0):
    """:func:`_sharp_sums` with every concentration sample checked as it is
    added (``ok`` False at the first one not finite)."""
    s = (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0)
    if a > b:
        return True, s
    y = f[a] - y0
    if not math.isfinite(y):
        return False, s
    s = _sharp_sample(s, t[a] - t0, y, wa)
    cnt, sx, sy, sxx, sxy, syy, cu, sux, suy = s
    for k in range(a + 1, b):
        y = f[k] - y0
        if not math.isfinite(y):
            return False, s
        x = t[k] - t0
        cnt += 1
        sx += x
        sy += y
        sxx += x * x
        sxy += x * y
        syy += y * y
        if x >= 0.0:
            cu += 1
            sux += x
            suy += y
    s = (cnt, sx, sy, sxx, sxy, syy, cu, sux, suy)
    if b > a:
        y = f[b] - y0
        if not math.isfinite(y):
            return False, s
        s = _sharp_sample(s, t[b] - t0, y, wb)
    return True, s


@njit(cache=True, error_model="numpy")
def _sharp_sums(t, f, a, b, wa, wb, t0, y0):
    """Moments of the samples ``a..b`` for :func:`rss_no_response` at a sharp
    step (``u = 1`` from ``t0`` on, 0 before), in the order of the samples:
    ``ok`` (all concentrations finite), the count ``n``, ``sx, sy, sxx, sxy,
    syy``, ``su`` (= ``suu``), ``sux, suy``. The sums of whole weights
    (``n``, ``su``) are exact as integers, and the terms ``u x``, ``u y``
    before the step are zeros that change no sum: the interior skips both
    (the same numbers as the general sums, in half the time).

    The interior adds without checking each sample: ``syy`` sums squares, so
    it is finite only when every sample is; otherwise the window is summed
    again, checked (:func:`_sharp_sums_checked`), for the exact ``ok`` and
    sums."""
    if a >= b:
        return _sharp_sums_checked(t, f, a, b, wa, wb, t0, y0)
    s = _sharp_sample((0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0), t[a] - t0, f[a] - y0, wa)
    cnt, sx, sy, sxx, sxy, syy, cu, sux, suy = s
    for k in range(a + 1, b):
        x = t[k] - t0
        y = f[k] - y0
        cnt += 1
        sx += x
        sy += y
        sxx += x * x
        sxy += x * y
        syy += y * y
        if x >= 0.0:
            cu += 1
            sux += x
            suy += y
    s = _sharp_sample((cnt, sx, sy, sxx, sxy, syy, cu, sux, suy), t[b] - t0, f[b] - y0, wb)
    if not math.isfinite(s[5]):
        return _sharp_sums_checked(t, f, a, b, wa, wb, t0, y0)
    return True, s


@njit(cache=True, error_model="numpy", inline="always")
def _spread_sample(s, x, y, c, w):
    """Add one sample of weight ``c`` to the moments ``s`` of :func:`_spread_sums`."""
    cnt, sx, sy, sxx, sxy, syy, su, sux, suy, suu = s
    u = min(max(x + 0.5 * w, 0.0) / w, 1.0)
    return (cnt + c, sx + c * x, sy + c * y, sxx + c * x * x, sxy + c * x * y,
            syy + c * y * y, su + c * u, sux + c * u * x, suy + c * u * y, suu + c * u * u)


@njit(cache=True, error_model="numpy")
def _spread_sums(t, f, a, b, wa, wb, t0, y0, w):
    """Moments of the samples ``a..b`` for :func:`rss_no_response` at a step
    spread over ``w > 0`` around ``t0`` (``u`` rising from 0 to 1 across it),
    in the order of the samples: ``ok``, the count ``n``, ``sx, sy, sxx,
    sxy, syy, su, sux, suy, suu``. The terms of ``u`` before the spread are
    zeros that change no sum and are skipped."""
    s = (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if a > b:
        return True, s
    y = f[a] - y0
    if not math.isfinite(y):
        return False, s
    s = _spread_sample(s, t[a] - t0, y, wa, w)
    cnt, sx, sy, sxx, sxy, syy, su, sux, suy, suu = s
    h = 0.5 * w
    for k in range(a + 1, b):
        y = f[k] - y0
        if not math.isfinite(y):
            return False, s
        x = t[k] - t0
        cnt += 1
        sx += x
        sy += y
        sxx += x * x
        sxy += x * y
        syy += y * y
        z = x + h
        if not z <= 0.0:
            u = min(max(z, 0.0) / w, 1.0)
            su += u
            sux += u * x
            suy += u * y
            suu += u * u
    s = (cnt, sx, sy, sxx, sxy, syy, su, sux, suy, suu)
    if b > a:
        y = f[b] - y0
        if not math.isfinite(y):
            return False, s
        s = _spread_sample(s, t[b] - t0, y, wb, w)
    return True, s


@njit(cache=True, error_model="numpy")
def rss_no_response(t, f, k0, t0, end, lo, n_pre, n_post, width):
    """The step fit's summed residual at no delay and no response, and the
    windows' summed variance (the ``rss_table`` entry at ``d = tau = 0`` and
    the ``syy`` total of :func:`step_windows` with the same arguments), in
    one pass over the windows without building them (a window clipped at an
    end of the recording counts its end sample as often as ``step_windows``)."""
    last = t.size - 1
    rss = 0.0
    total = 0.0
    for i in range(k0.size):
        a, b, wa, wb = _window_bounds(t, k0[i], t0[i], end[i], lo, n_pre, n_post, last)
        # moments about the window's first sample (its values are then of the
        # size of the step, and the centred sums lose no significant digits)
        y0 = f[a] if a <= b else 0.0
        w = width[i]
        if w > 0.0:
            ok, s = _spread_sums(t, f, a, b, wa, wb, t0[i], y0, w)
            cnt, sx, sy, sxx, sxy, syy, su, sux, suy, suu = s
        else:
            ok, s = _sharp_sums(t, f, a, b, wa, wb, t0[i], y0)
            cnt, sx, sy, sxx, sxy, syy, cu, sux, suy = s
            su = float(cu)
            suu = su
        sn = float(cnt)
        if not ok or sn < 4:
            continue
        # centred, then the slope projected out (as step_windows does)
        s_rr = sxx - sx * sx / sn
        s_ry = sxy - sx * sy / sn
        s_ur = sux - su * sx / sn
        beta = s_ry / s_rr
        s_yy = (syy - sy * sy / sn) - beta * s_ry
        s_uy = (suy - su * sy / sn) - beta * s_ur
        rss += _breath_rss(su, s_ur, s_uy, suu, sn, s_rr, s_yy)
        total += s_yy
    return rss, total


@njit(cache=True, error_model="numpy")
def residual_at_zero(t, f, t0, width, ti_n, pre, dt):
    """:func:`rss_no_response` of the step fit's windows (``conditioning._step_sums``
    at no shift) for the steps ``t0`` [s] of spread ``width`` [s] and the
    inspiratory durations ``ti_n`` [s] after them: from ``pre`` before each
    step to the end of its inspiration (at least 3 sample intervals ``dt``)."""
    end = np.maximum(ti_n, 3 * dt)
    n_pre = int(math.ceil(pre / dt)) + 1
    n_post = int(math.ceil(end.max() / dt)) + 1 if end.size else 1
    return rss_no_response(t, f, np.searchsorted(t, t0), t0, end, -pre, n_pre, n_post,
                           width)


@njit(cache=True)
def static_sums(r, m, rc, yp):
    """Suffix sums along each row of the mask, ``rc`` and ``yp``, and each
    row's sample interval (-1 when the row is not evenly sampled)."""
    nr, nc = m.shape
    c0 = np.zeros((nr, nc + 1))
    c1 = np.zeros((nr, nc + 1))
    cy = np.zeros((nr, nc + 1))
    step = np.empty(nr)
    for i in range(nr):
        for j in range(nc - 1, -1, -1):
            c0[i, j] = c0[i, j + 1] + m[i, j]
            c1[i, j] = c1[i, j + 1] + rc[i, j]
            cy[i, j] = cy[i, j + 1] + yp[i, j]
        st = r[i, 1] - r[i, 0] if nc > 1 else 0.0
        for j in range(1, nc):
            if abs((r[i, j] - r[i, j - 1]) - st) > 1e-9 * abs(st) + 1e-15:
                st = -1.0
                break
        step[i] = st
    return c0, c1, cy, step


@njit(cache=True)
def _decay_sums(r, m, rc, yp, step, tau, p0, p1, py, p2):
    """Suffix sums of ``m``, ``rc``, ``yp`` weighted by
    ``exp(-(r_k - r_j) / tau)`` (and ``m`` by its square for ``p2``), for every ``j``."""
    nr, nc = m.shape
    for i in range(nr):
        p0[i, nc] = 0.0
        p1[i, nc] = 0.0
        py[i, nc] = 0.0
        p2[i, nc] = 0.0
        # one exponential per row when the row is evenly sampled
        even = step[i] >= 0.0
        rho = math.exp(-step[i] / tau) if even else 0.0
        rho2 = rho * rho
        for j in range(nc - 1, -1, -1):
            if j == nc - 1:
                rj = 0.0
                rj2 = 0.0
            elif even:
                rj = rho
                rj2 = rho2
            else:
                rj = math.exp(-(r[i, j + 1] - r[i, j]) / tau)
                rj2 = rj * rj
            p0[i, j] = m[i, j] + rj * p0[i, j + 1]
            p1[i, j] = rc[i, j] + rj * p1[i, j + 1]
            py[i, j] = yp[i, j] + rj * py[i, j + 1]
            p2[i, j] = m[i, j] + rj2 * p2[i, j + 1]


@njit(cache=True, inline="always")
def _inside_step(r, m, rc, yp, i, j0, w, h, d, tau):
    """The step-fit sums of breath ``i`` over its samples inside the step spread
    over ``[d - h, d + h]`` (``j0``: the first sample after it)."""
    su = 0.0
    sru = 0.0
    suy = 0.0
    suu = 0.0
    j = j0 - 1
    while j >= 0 and w > 0.0 and r[i, j] > d - h:
        z = r[i, j] - d + h
        if tau > 0.0:
            u = (z - tau * (1.0 - math.exp(-z / tau))) / w
        else:
            u = z / w
        u *= m[i, j]
        su += u
        sru += rc[i, j] * u
        suy += yp[i, j] * u
        suu += u * u
        j -= 1
    return su, sru, suy, suu


@njit(cache=True, inline="always")
def _breath_rss(su, sru, suy, suu, n, srr, syy):
    """Residual of one breath's step fit from its sums."""
    suu = suu - su * su / n - sru * sru / srr
    if suu > 1e-12:
        return syy - suy * suy / suu
    return syy


@njit(cache=True)
def rss_one(r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step, d, tau):
    """Summed residual of the step fit at one delay ``d`` and time constant
    ``tau`` (the simplex search's objective): the decaying sums are taken
    forwards from each breath's step, until the weight falls below 1e-18."""
    nr, nc = m.shape
    tot = 0.0
    for i in range(nr):
        w = width[i]
        h = 0.5 * w
        x = d + h
        lo, hi = 0, nc
        while lo < hi:
            mid = (lo + hi) >> 1
            if r[i, mid] < x:
                lo = mid + 1
            else:
                hi = mid
        j0 = lo
        su, sru, suy, suu = _inside_step(r, m, rc, yp, i, j0, w, h, d, tau)
        if j0 < nc:
            if tau > 0.0:
                grow = (tau / w) * math.expm1(min(w / tau, 50.0)) if w > 0.0 else 1.0
                amp = grow * math.exp(-(r[i, j0] - d + h) / tau)
                even = step[i] >= 0.0
                rho = math.exp(-step[i] / tau) if even else 0.0
                e = 1.0
                q0 = 0.0
                q1 = 0.0
                qy = 0.0
                q2 = 0.0
                for k in range(j0, nc):
                    q0 += m[i, k] * e
                    q1 += rc[i, k] * e
                    qy += yp[i, k] * e
                    q2 += m[i, k] * e * e
                    if k + 1 < nc:
                        e *= rho if even else math.exp(-(r[i, k + 1] - r[i, k]) / tau)
                    if e < 1e-18:
                        break
                su += c0[i, j0] - amp * q0
                sru += c1[i, j0] - amp * q1
                suy += cy[i, j0] - amp * qy
                suu += c0[i, j0] - 2.0 * amp * q0 + amp * amp * q2
            else:
                su += c0[i, j0]
                sru += c1[i, j0]
                suy += cy[i, j0]
                suu += c0[i, j0]
        tot += _breath_rss(su, sru, suy, suu, n[i], srr[i], syy[i])
    return tot


@njit(cache=True)
def _rows_at(r, m, rc, yp, width, n, srr, syy, c0, c1, cy, p0, p1, py, p2, ds, tau, out):
    """Residual of every breath (rows of ``out``) at every delay in ``ds``
    (sorted; columns of ``out``) and one time constant ``tau``, given the
    decay suffix sums ``p*`` of that ``tau``."""
    nr, nc = m.shape
    for i in range(nr):
        w = width[i]
        h = 0.5 * w
        grow = 1.0
        if tau > 0.0 and w > 0.0:
            grow = (tau / w) * math.expm1(min(w / tau, 50.0))
        j0 = 0
        for k in range(ds.size):
            d = ds[k]
            # first sample at or after the end of the spread step
            x = d + h
            if j0 > 0 and r[i, j0 - 1] >= x:
                j0 = 0
            while j0 < nc and r[i, j0] < x:
                j0 += 1
            su, sru, suy, suu = _inside_step(r, m, rc, yp, i, j0, w, h, d, tau)
            # after it: u = 1 - amp exp(-(r - r[j0]) / tau)
            if j0 < nc:
                if tau > 0.0:
                    amp = grow * math.exp(-(r[i, j0] - d + h) / tau)
                    su += c0[i, j0] - amp * p0[i, j0]
                    sru += c1[i, j0] - amp * p1[i, j0]
                    suy += cy[i, j0] - amp * py[i, j0]
                    suu += c0[i, j0] - 2.0 * amp * p0[i, j0] + amp * amp * p2[i, j0]
                else:
                    su += c0[i, j0]
                    sru += c1[i, j0]
                    suy += cy[i, j0]
                    suu += c0[i, j0]
            out[i, k] = _breath_rss(su, sru, suy, suu, n[i], srr[i], syy[i])


@njit(cache=True)
def rss_rows(r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step, ds, tau):
    """Residual of every breath (rows) at every delay in ``ds`` (sorted;
    columns), one ``tau``."""
    nr, nc = m.shape
    p0 = np.empty((nr, nc + 1))
    p1 = np.empty((nr, nc + 1))
    py = np.empty((nr, nc + 1))
    p2 = np.empty((nr, nc + 1))
    if tau > 0.0:
        _decay_sums(r, m, rc, yp, step, tau, p0, p1, py, p2)
    out = np.empty((nr, ds.size))
    _rows_at(r, m, rc, yp, width, n, srr, syy, c0, c1, cy, p0, p1, py, p2, ds, tau, out)
    return out


@njit(cache=True)
def rss_table(r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step, ds, taus):
    """Residual sum of squares of the step fit for every delay in ``ds``
    (sorted) and time constant in ``taus`` (rows: delays, columns: time
    constants).

    The same quantity as the direct evaluation (per breath: the step
    response projected off a constant and a slope, regressed on the
    projected concentration), with the sums over the samples after the step
    taken from suffix sums.
    """
    nr, nc = m.shape
    out = np.zeros((ds.size, taus.size))
    p0 = np.empty((nr, nc + 1))
    p1 = np.empty((nr, nc + 1))
    py = np.empty((nr, nc + 1))
    p2 = np.empty((nr, nc + 1))
    rows = np.empty((nr, ds.size))
    for it in range(taus.size):
        tau = taus[it]
        if tau > 0.0:
            _decay_sums(r, m, rc, yp, step, tau, p0, p1, py, p2)
        _rows_at(r, m, rc, yp, width, n, srr, syy, c0, c1, cy, p0, p1, py, p2, ds, tau,
                 rows)
        for k in range(ds.size):
            tot = 0.0
            for i in range(nr):
                tot += rows[i, k]
            out[k, it] = tot
    return out


@njit(cache=True, inline="always")
def _two_pole_after(ta, tb, w):
    """Coefficients of the two-pole step response after its spread:
    ``u = 1 - (ca + cz z) exp(-z / ta) - cb exp(-z / tb)``, ``z`` the time since
    the spread step began (``z >= w``); ``tb = ta`` (equal poles, within 1e-5)
    gives ``cb = 0``, ``tb = 0`` the first-order response."""
    if tb > 0.0 and ta - tb <= 1e-5 * ta:
        tau = ta
        if w > 0.0:
            e = math.expm1(min(w / tau, 50.0))
            return (2.0 * tau * e - w * (e + 1.0)) / w, e / w, 0.0
        return 1.0, 1.0 / tau, 0.0
    if w > 0.0:
        ea = math.expm1(min(w / ta, 50.0))
        eb = math.expm1(min(w / tb, 50.0)) if tb > 0.0 else 0.0
        return ta * ta * ea / ((ta - tb) * w), 0.0, -tb * tb * eb / ((ta - tb) * w)
    return ta / (ta - tb), 0.0, -tb / (ta - tb)


@njit(cache=True, inline="always")
def _two_pole_inside(z, ta, tb, w):
    """The two-pole response inside the spread (``0 < z < w``): the integral of
    the sharp step response over ``[0, z]``, over ``w``."""
    if tb > 0.0 and ta - tb <= 1e-5 * ta:
        tau = ta
        return (z - 2.0 * tau + (2.0 * tau + z) * math.exp(-z / tau)) / w
    ua = z + ta * math.expm1(-z / ta)
    ub = z + tb * math.expm1(-z / tb) if tb > 0.0 else z
    return (ta * ua - tb * ub) / ((ta - tb) * w)


@njit(cache=True)
def rss_two(r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step, d, ta, tb):
    """Summed residual of the step fit for a two-pole analyser (time constants
    ``ta >= tb >= 0`` [s], delay ``d`` [s]): the response to a step spread over
    each breath's width, evaluated sample by sample (one exponential per pole
    and row where the row is evenly sampled), the suffix sums taken once both
    decays fall below 1e-18."""
    nr, nc = m.shape
    if tb > 0.0 and ta - tb <= 1e-5 * ta:
        tb = ta
    tot = 0.0
    for i in range(nr):
        w = width[i]
        h = 0.5 * w
        ca, cz, cb = _two_pole_after(ta, tb, w)
        su = 0.0
        sru = 0.0
        suy = 0.0
        suu = 0.0
        even = step[i] >= 0.0
        rho_a = math.exp(-step[i] / ta) if even else 0.0
        rho_b = math.exp(-step[i] / tb) if (even and tb > 0.0) else 0.0
        ea = -1.0
        eb = 0.0
        for k in range(nc):
            z = r[i, k] - d + h
            if z < 0.0 or (z == 0.0 and w > 0.0):
                continue
            if z < w:
                u = _two_pole_inside(z, ta, tb, w) * m[i, k]
            else:
                if ea < 0.0 or not even:
                    ea = math.exp(-z / ta)
                    eb = math.exp(-z / tb) if tb > 0.0 else 0.0
                elif k > 0:
                    ea *= rho_a
                    eb *= rho_b
                if ea < 1e-18 and eb < 1e-18:
                    su += c0[i, k]
                    sru += c1[i, k]
                    suy += cy[i, k]
                    suu += c0[i, k]
                    break
                u = (1.0 - (ca + cz * z) * ea - cb * eb) * m[i, k]
            su += u
            sru += rc[i, k] * u
            suy += yp[i, k] * u
            suu += u * u
        tot += _breath_rss(su, sru, suy, suu, n[i], srr[i], syy[i])
    return tot


@njit(cache=True)
def _objective(x, cfg, r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step):
    """The simplex search's objective; ``cfg``: free delay (1/0), free response
    (1/0), the fixed delay and response [s], the largest delay and response
    [s], two poles (1/0: ``x`` ends with ``log ta`` and ``tb / ta`` when the
    response is free), and a fixed second time constant [s]."""
    free_d = cfg[0] > 0.0
    d = x[0] if free_d else cfg[2]
    if not (0.0 <= d <= cfg[4]):
        return np.inf
    if cfg[6] > 0.0:
        if cfg[1] <= 0.0:   # both stages given (cfg[3], cfg[7])
            return rss_two(r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step, d, cfg[3],
                           cfg[7])
        ta = math.exp(x[x.size - 2])
        kappa = x[x.size - 1]
        if ta > cfg[5] or not (0.0 <= kappa <= 1.0):
            return np.inf
        return rss_two(r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step, d, ta, kappa * ta)
    tau = math.exp(x[x.size - 1]) if cfg[1] > 0.0 else cfg[3]
    if tau > cfg[5]:
        return np.inf
    return rss_one(r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step, d, tau)


@njit(cache=True)
def _order(sim, fsim):
    """Sort the simplex by value (stable insertion sort)."""
    for i in range(1, fsim.size):
        fv = fsim[i]
        xv = sim[i].copy()
        j = i - 1
        while j >= 0 and fsim[j] > fv:
            fsim[j + 1] = fsim[j]
            sim[j + 1] = sim[j]
            j -= 1
        fsim[j + 1] = fv
        sim[j + 1] = xv


@njit(cache=True)
def nelder_mead(x0, steps, cfg, xatol, maxfev, r, m, rc, yp, width, n, srr, syy, c0, c1, cy,
                step):
    """Nelder-Mead simplex (the standard coefficients 1, 2, 0.5, 0.5) from the
    simplex ``x0 + diag(steps)``; stops when the simplex is within ``xatol``
    in every coordinate and its values are equal, or after ``maxfev``
    evaluations. Returns the best point and its value."""
    nd = x0.size
    sim = np.empty((nd + 1, nd))
    fsim = np.empty(nd + 1)
    sim[0] = x0
    for k in range(nd):
        sim[k + 1] = x0
        sim[k + 1, k] += steps[k]
    nfev = 0
    for k in range(nd + 1):
        fsim[k] = _objective(sim[k], cfg, r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step)
        nfev += 1

    _order(sim, fsim)
    while nfev < maxfev:
        spread_x = 0.0
        spread_f = 0.0
        for k in range(1, nd + 1):
            for i in range(nd):
                spread_x = max(spread_x, abs(sim[k, i] - sim[0, i]))
            spread_f = max(spread_f, abs(fsim[0] - fsim[k]))
        if spread_x <= xatol and spread_f <= 0.0:
            break
        xbar = np.zeros(nd)
        for k in range(nd):
            xbar += sim[k]
        xbar /= nd
        xr = 2.0 * xbar - sim[nd]
        fxr = _objective(xr, cfg, r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step)
        nfev += 1
        shrink = False
        if fxr < fsim[0]:
            xe = 3.0 * xbar - 2.0 * sim[nd]
            fxe = _objective(xe, cfg, r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step)
            nfev += 1
            if fxe < fxr:
                sim[nd] = xe
                fsim[nd] = fxe
            else:
                sim[nd] = xr
                fsim[nd] = fxr
        elif fxr < fsim[nd - 1]:
            sim[nd] = xr
            fsim[nd] = fxr
        else:
            if fxr < fsim[nd]:
                xc = 1.5 * xbar - 0.5 * sim[nd]
                fxc = _objective(xc, cfg, r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step)
                nfev += 1
                if fxc <= fxr:
                    sim[nd] = xc
                    fsim[nd] = fxc
                else:
                    shrink = True
            else:
                xcc = 0.5 * xbar + 0.5 * sim[nd]
                fxcc = _objective(xcc, cfg, r, m, rc, yp, width, n, srr, syy, c0, c1, cy, step)
                nfev += 1
                if fxcc < fsim[nd]:
                    sim[nd] = xcc
                    fsim[nd] = fxcc
                else:
                    shrink = True
            if shrink:
                for k in range(1, nd + 1):
                    sim[k] = sim[0] + 0.5 * (sim[k] - sim[0])
                    fsim[k] = _objective(sim[k], cfg, r, m, rc, yp, width, n, srr, syy, c0,
                                         c1, cy, step)
                    nfev += 1
        _order(sim, fsim)
    return sim[0].copy(), fsim[0]


# ----------------------------------------------------------------------------- passes


@njit(cache=True)
def all_finite(x):
    """True when every element of ``x`` is finite."""
    for v in x:
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True)
def integrate(t, q):
    """Running trapezoidal integral of ``q`` over ``t`` from 0, NaN read as 0."""
    n = t.size
    out = np.empty(n)
    if n == 0:
        return out
    out[0] = 0.0
    acc = 0.0
    prev = q[0] if math.isfinite(q[0]) else 0.0
    for k in range(1, n):
        cur = q[k] if math.isfinite(q[k]) else 0.0
        acc += 0.5 * (cur + prev) * (t[k] - t[k - 1])
        out[k] = acc
        prev = cur
    return out


@njit(cache=True)
def increment_products(a, b):
    """Sums of ``da^2``, ``da db`` and ``db^2`` over the increments of ``a`` and ``b``."""
    saa = 0.0
    sab = 0.0
    sbb = 0.0
    for k in range(1, a.size):
        da = a[k] - a[k - 1]
        db = b[k] - b[k - 1]
        saa += da * da
        sab += da * db
        sbb += db * db
    return saa, sab, sbb


@njit(cache=True)
def bad_in_ranges(q, vol, lo, hi):
    """Per range ``[lo, hi)``: True when ``q`` or ``vol`` holds a non-finite sample."""
    nb = lo.size
    out = np.zeros(nb, dtype=np.bool_)
    for j in range(nb):
        for k in range(max(lo[j], 0), min(hi[j], q.size)):
            if not (math.isfinite(q[k]) and math.isfinite(vol[k])):
                out[j] = True
                break
    return out


@njit(cache=True)
def deconvolve(t, f, tau):
    """``x[n] = y[n] + a / (1 - a) (y[n] - y[n-1])``, ``a = exp(-(t_n - t_{n-1}) / tau)``."""
    n = f.size
    out = np.empty(n)
    if n == 0:
        return out
    out[0] = f[0]
    last_dt = -1.0
    g = 0.0
    for k in range(1, n):
        dt = t[k] - t[k - 1]
        if dt != last_dt:
            a = math.exp(-dt / tau)
            g = a / (1.0 - a)
            last_dt = dt
        out[k] = f[k] + g * (f[k] - f[k - 1])
    return out


@njit(cache=True)
def advance(t, f, by, keep):
    """``f`` at ``t[:keep] + by`` by linear interpolation (``t`` increasing;
    ``t[keep - 1] + by <= t[-1]``)."""
    out = np.empty(keep)
    n = t.size
    j = 0
    for k in range(keep):
        x = t[k] + by
        while j < n - 2 and t[j + 1] <= x:
            j += 1
        if x >= t[n - 1]:
            out[k] = f[n - 1]
            continue
        w = (x - t[j]) / (t[j + 1] - t[j])
        if w == 0.0:
            out[k] = f[j]
        else:
            out[k] = f[j] + w * (f[j + 1] - f[j])
    return out


@njit(cache=True)
def increasing_finite(t, q):
    """Whether ``t`` is strictly increasing (and finite), and whether ``q`` is finite."""
    inc = True
    fin = True
    for k in range(t.size):
        if k > 0 and not (t[k] - t[k - 1] > 0.0):
            inc = False
        if not math.isfinite(q[k]):
            fin = False
    return inc, fin
