"""Compiled kernels of the breath-by-breath analysis (docs/model.md §10.1-10.2).

One pass over the samples finds the breaths (:func:`detect`), the cumulative
flow and ``flow * F`` integrals (:func:`cumulative`), and per breath its zero
crossings, volumes, tracer integrals and end-tidal / end-inspiratory means
(:func:`table`); :func:`fresh` integrates the fresh gas of each inspiration
once the deadspace is known. :func:`classic_pass` chains detection, the
cumulative integrals and the table of the breaths inside an analysis window
in one call (:func:`window_table` the last two, for breaths detected
already). The functions of :mod:`istlung.analysis.breaths` wrap these and
document the rules; every arithmetic expression here is written in the order
of the NumPy formulation there (no fast-math, no fused multiply-add), so that
the cumulative integrals, crossings and breath values are the same floating
point numbers.

The helpers called once per breath or per phase switch take arrays and
allocate nothing: they are compiled without the reference-counting runtime
(``_nrt=False``) and called, not inlined. Inlined, or called with it, every
call counts references to each array it is passed, which cost ten times the
arithmetic of a breath's crossings and integrals.

Time is in s, volumes in L, flows in L/s.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# columns of the float block returned by :func:`table`, in order
TABLE_FLOATS = ("t_start", "t_exp", "t_end", "vi_l", "ve_l", "fet", "fe_mixed", "fi_int_l",
                "fi_end", "fi_mean")
_NF = len(TABLE_FLOATS)


# --------------------------------------------------------------------------- percentiles


@njit(cache=True, error_model="numpy", inline="always")
def _lerp(a, b, g):
    """NumPy's interpolation between neighbouring order statistics (``_lerp``)."""
    d = b - a
    if g >= 0.5:
        return b - d * (1.0 - g)
    return a + d * g


@njit(cache=True, error_model="numpy")
def _pair(low, nl, thr, j):
    """Order statistics ``j`` and ``j+1`` of the values ``low[:nl]`` (those below
    ``thr``, selected here) followed by copies of ``thr``."""
    if j + 1 < nl:
        s = np.partition(low[:nl], j)
        return s[j], s[j + 1:].min()
    if j < nl:
        return low[:nl].max(), thr
    return thr, thr


@njit(cache=True, error_model="numpy", _nrt=False)
def _collect(x, k0, k1, t_lo, t_hi, low, nl, high, nh):
    """Append the values of ``x[k0:k1]`` below ``t_lo`` to ``low`` and the negated ones
    above ``t_hi`` to ``high``, as far as they fit; returns the new counts (all
    counted)."""
    for k in range(k0, k1):
        v = x[k]
        if v < t_lo:
            if nl < low.size:
                low[nl] = v
            nl += 1
        if v > t_hi:
            if nh < high.size:
                high[nh] = -v
            nh += 1
    return nl, nh


#: Samples per block of the scans that pass over blocks without a hit.
_BLOCK = 64


@njit(cache=True, error_model="numpy", _nrt=False)
def _block_counts(seg, t_lo, t_hi):
    """Values of ``seg`` below ``t_lo`` or above ``t_hi``, and equal to each.

    ``seg`` is a slice, indexed from 0: with a loop index that could be negative
    every access goes through the negative-index wraparound, which the
    vectoriser turns into gathers (or leaves the loop scalar)."""
    hit = 0
    e_lo = 0
    e_hi = 0
    for j in range(seg.size):
        v = seg[j]
        hit += (v < t_lo) + (v > t_hi)
        e_lo += v == t_lo
        e_hi += v == t_hi
    return hit, e_lo, e_hi


@njit(cache=True, error_model="numpy")
def _tails(x, n, need_lo, need_hi):
    """The ``need_lo`` smallest and ``need_hi`` largest finite values of ``x``, in
    parts: values beyond a threshold each side (collected), how many equal it,
    and the thresholds; ``ok`` False when the thresholds missed (too few
    values beyond them, or more than the buffers hold)."""
    step = max(1, x.size // 2048)
    sub = x[::step]
    sub = sub[np.isfinite(sub)]
    ns = sub.size
    # thresholds at 1.5 times the wanted share of the subsample, plus a margin
    r_lo = min(ns - 1, int(1.5 * need_lo / n * ns) + 8)
    r_hi = min(ns - 1, int(1.5 * need_hi / n * ns) + 8)
    t_lo = np.partition(sub, r_lo)[r_lo]
    t_hi = np.partition(sub, ns - 1 - r_hi)[ns - 1 - r_hi]
    cap_lo = min(n, 4 * (int(r_lo * (n / ns)) + 64))
    cap_hi = min(n, 4 * (int(r_hi * (n / ns)) + 64))
    low = np.empty(cap_lo)
    high = np.empty(cap_hi)
    nl = 0
    nh = 0
    el = 0
    eh = 0
    # the values beyond the thresholds, by blocks of 64: a block without one (most of
    # them) is passed over after a vectorised count, which counts the ties too (NaN
    # is equal to nothing)
    for k0 in range(0, x.size, _BLOCK):
        k1 = min(k0 + _BLOCK, x.size)
        hit, e_lo, e_hi = _block_counts(x[k0:k1], t_lo, t_hi)
        el += e_lo
        eh += e_hi
        if hit:
            nl, nh = _collect(x, k0, k1, t_lo, t_hi, low, nl, high, nh)
    ok = (nl <= cap_lo and nh <= cap_hi and nl + el >= need_lo and nh + eh >= need_hi)
    return ok, low, nl, t_lo, high, nh, t_hi


@njit(cache=True, error_model="numpy")
def finite_percentiles(x, p_lo, p_hi, n_finite=-1):
    """Number of finite values of ``x`` and their ``p_lo``-th and ``p_hi``-th
    percentiles [same unit as ``x``], as ``numpy.percentile`` (method
    ``"linear"``) of the finite values; NaN percentiles when none is finite.
    ``n_finite``: that number when known (``x.size`` for a flow known to be
    finite, which saves the counting pass); -1: counted here.

    Instead of a sort or a selection over all values: thresholds from a sorted
    subsample of about 2000 values, then one pass that keeps the values
    beyond them (about 1.5 times the tail wanted) and counts the values equal
    to them, and a sort of the kept ones. Exact: the thresholds are values of
    ``x``, and where they miss (a tail not below the threshold) all finite
    values are sorted instead.
    """
    n = n_finite
    if n < 0:
        n = 0
        for k in range(x.size):
            n += math.isfinite(x[k])
    if n == 0:
        return 0, np.nan, np.nan
    vi = np.array([(n - 1) * (p_lo / 100.0), (n - 1) * (p_hi / 100.0)])
    j = np.floor(vi).astype(np.int64)
    out = np.empty(2)
    if vi[1] < n - 1 and n >= 64:
        ok, low, nl, t_lo, high, nh, t_hi = _tails(x, n, j[0] + 2, n - j[1])
        if ok:
            a, b = _pair(low, nl, t_lo, j[0])
            out[0] = _lerp(a, b, vi[0] - j[0])
            # the upper tail is the lower one of -x: order statistic n-1-i is -(i-th of -x)
            nb, na = _pair(high, nh, -t_hi, n - 2 - j[1])
            out[1] = _lerp(-na, -nb, vi[1] - j[1])
            return n, out[0], out[1]
    vals = np.sort(x[np.isfinite(x)])
    for side in range(2):
        if vi[side] >= n - 1:
            out[side] = vals[n - 1]
        else:
            out[side] = _lerp(vals[j[side]], vals[j[side] + 1], vi[side] - j[side])
    return n, out[0], out[1]


# --------------------------------------------------------------------------- detection


@njit(cache=True, error_model="numpy", _nrt=False)
def _run_start(q, k, sign):
    """First sample of the run before ``k`` of flow of the sign ``sign`` (+1: > 0,
    -1: < 0): one past the last sample before ``k`` that is not (NaN included)."""
    j = k - 1
    if sign > 0:
        while j >= 0 and not (q[j] <= 0.0):
            j -= 1
    else:
        while j >= 0 and not (q[j] >= 0.0):
            j -= 1
    return j + 1


@njit(cache=True, error_model="numpy", _nrt=False)
def _n_below(seg, lo):
    """Values of the slice ``seg`` below ``lo`` (vectorised, see :func:`_block_counts`)."""
    hit = 0
    for j in range(seg.size):
        hit += seg[j] < lo
    return hit


@njit(cache=True, error_model="numpy", _nrt=False)
def _n_above(seg, hi):
    """Values of the slice ``seg`` above ``hi``."""
    hit = 0
    for j in range(seg.size):
        hit += seg[j] > hi
    return hit


#: Samples per block of the threshold scans of the detection.
_SCAN = 32


@njit(cache=True, error_model="numpy", _nrt=False)
def _next_below(q, k, lo):
    """First sample from ``k`` on with ``q < lo`` (``q.size`` without one): blocks
    without one are passed over after a vectorised count."""
    n = q.size
    while k < n:
        k1 = min(k + _SCAN, n)
        if _n_below(q[k:k1], lo):
            break
        k = k1
    while k < n and not (q[k] < lo):
        k += 1
    return k


@njit(cache=True, error_model="numpy", _nrt=False)
def _next_above(q, k, hi):
    """First sample from ``k`` on with ``q > hi`` (as :func:`_next_below`)."""
    n = q.size
    while k < n:
        k1 = min(k + _SCAN, n)
        if _n_above(q[k:k1], hi):
            break
        k = k1
    while k < n and not (q[k] > hi):
        k += 1
    return k


@njit(cache=True, error_model="numpy")
def _switch_loop(q, h, start, kind):
    """Phase switches of the Schmitt trigger into ``start`` (first sample of the
    run of same-signed flow that reaches the threshold) and ``kind`` (+1:
    inspiration, -1: expiration), as far as they fit; returns their number.

    Held in a phase, the trigger only looks for the opposite threshold (a
    tight forward scan); the run start is found by scanning back from the
    switch."""
    n = q.size
    cap = start.size
    m = 0
    k = 0
    level = 0
    while k < n:     # before the first phase: the first sample beyond either threshold
        x = q[k]
        if x > h:
            level = 1
            break
        if x < -h:
            level = -1
            break
        k += 1
    lo = -h
    while k < n:
        k = _next_below(q, k, lo) if level == 1 else _next_above(q, k, h)
        if k >= n:
            break
        level = -level
        if m < cap:
            start[m] = _run_start(q, k, level)
            kind[m] = level
        m += 1
        k += 1
    return m


@njit(cache=True, error_model="numpy")
def _switches(q, h):
    """Phase switches (start sample, kind) of the flow ``q`` with hysteresis ``h``."""
    cap = q.size // 64 + 16
    start = np.empty(cap, dtype=np.int64)
    kind = np.empty(cap, dtype=np.int8)
    m = _switch_loop(q, h, start, kind)
    if m > cap:
        start = np.empty(m, dtype=np.int64)
        kind = np.empty(m, dtype=np.int8)
        _switch_loop(q, h, start, kind)
    return start[:m], kind[:m]


@njit(cache=True, error_model="numpy")
def _merge_short(t, start, kind, min_phase_s):
    """Remove phases shorter than ``min_phase_s``, shortest first (the first of
    equal ones), with the phase after each; returns the kept count."""
    m = start.size
    while m >= 2:
        best = 0
        dmin = t[start[1]] - t[start[0]]
        for i in range(1, m - 1):
            d = t[start[i + 1]] - t[start[i]]
            if d < dmin:
                dmin = d
                best = i
        if dmin >= min_phase_s:
            break
        for i in range(best, m - 2):
            start[i] = start[i + 2]
            kind[i] = kind[i + 2]
        m -= 2
    return m


@njit(cache=True, error_model="numpy")
def detect(t, q, h, min_phase_s):
    """Complete breaths ``(i_insp, i_exp, i_end)`` of the flow ``q`` with hysteresis
    ``h`` [L/s] and shortest phase ``min_phase_s`` [s] (see ``detect_breaths``)."""
    start, kind = _switches(q, h)
    m = start.size
    if min_phase_s > 0.0 and m > 1:
        m = _merge_short(t, start, kind, min_phase_s)
    nb = 0
    for i in range(m - 2):
        if kind[i] == 1:
            nb += 1
    i0 = np.empty(nb, dtype=np.int64)
    i1 = np.empty(nb, dtype=np.int64)
    i2 = np.empty(nb, dtype=np.int64)
    b = 0
    for i in range(m - 2):
        if kind[i] == 1:
            i0[b] = start[i]
            i1[b] = start[i + 1]
            i2[b] = start[i + 2]
            b += 1
    return i0, i1, i2


@njit(cache=True, error_model="numpy")
def hysteresis_detect(t, q, h, fraction, min_phase_s, n_finite=-1):
    """:func:`detect` with the default hysteresis when ``h`` is NaN: ``fraction``
    times the 1st-99th percentile range of the finite flow. Returns the breaths,
    the hysteresis used and the number of finite flow samples (``n_finite``
    when known, see :func:`finite_percentiles`)."""
    n_finite, lo, hi = finite_percentiles(q, 1.0, 99.0, n_finite)
    if math.isnan(h):
        h = fraction * (hi - lo) if n_finite > 0 else 0.0
    if n_finite == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e.copy(), e.copy(), h, n_finite
    i0, i1, i2 = detect(t, q, h, min_phase_s)
    return i0, i1, i2, h, n_finite


# --------------------------------------------------------------------------- integrals


@njit(cache=True, error_model="numpy")
def volume_usable(t, v):
    """True when ``v`` (lung volume [L]) has the samples' shape and at least one
    finite change: the breath integrals then read volumes from it."""
    if v.size != t.size:
        return False
    for k in range(1, v.size):
        if math.isfinite(v[k] - v[k - 1]):
            return True
    return False


@njit(cache=True, error_model="numpy", _nrt=False)
def _good(q, f, k):
    return math.isfinite(q[k]) and math.isfinite(f[k])


@njit(cache=True, error_model="numpy", _nrt=False)
def _dv(t, q, f, v, k):
    """Volume change over ``[k-1, k]`` [L]: from ``v``, or the flow trapezoid where
    ``v`` has a gap."""
    d = v[k] - v[k - 1]
    if math.isfinite(d):
        return d
    qa = q[k - 1] if _good(q, f, k - 1) else 0.0
    qb = q[k] if _good(q, f, k) else 0.0
    return 0.5 * (t[k] - t[k - 1]) * (qb + qa)


@njit(cache=True, error_model="numpy")
def _cumulative_loop(t, q, f, v, use_v, cq, cqf, bad):
    """Fill ``cq`` and ``cqf`` (see :func:`cumulative`) and, as far as it fits,
    ``bad``; returns the number of bad samples."""
    stop = cq.size
    cap = bad.size
    cq[0] = 0.0
    cqf[0] = 0.0
    g = math.isfinite(q[0]) and math.isfinite(f[0])
    qa = q[0] if g else 0.0
    fa = f[0] if g else 0.0
    qfa = q[0] * f[0] if g else 0.0
    nbad = 0
    if not g:
        if cap > 0:
            bad[0] = 0
        nbad = 1
    sq = 0.0
    sqf = 0.0
    for k in range(1, stop):
        qb = q[k]
        fb = f[k]
        if math.isfinite(qb) and math.isfinite(fb):
            qfb = qb * fb
        else:
            qb = 0.0
            fb = 0.0
            qfb = 0.0
            if nbad < cap:
                bad[nbad] = k
            nbad += 1
        if use_v:
            d = v[k] - v[k - 1]
            if not math.isfinite(d):
                d = 0.5 * (t[k] - t[k - 1]) * (qb + qa)
            sq += d
            sqf += 0.5 * (fb + fa) * d
        else:
            w = 0.5 * (t[k] - t[k - 1])
            sq += w * (qb + qa)
            sqf += w * (qfb + qfa)
        cq[k] = sq
        cqf[k] = sqf
        qa = qb
        fa = fb
        qfa = qfb
    return nbad


@njit(cache=True, error_model="numpy")
def _cumulative_finite(t, q, f, v, use_v, cq, cqf):
    """Fill ``cq`` and ``cqf`` as :func:`_cumulative_loop` does when every flow,
    F and volume change is finite, without testing a sample; returns whether
    they all were (else the arrays hold garbage).

    The test is the sums themselves: a NaN or infinity in the flow, F or a
    volume change makes the running sum it enters (with a volume signal the
    flow enters a sum of its own) NaN or infinite from there on, and a sum
    that overflows is sent to the checked loop too, which gives the same."""
    stop = cq.size
    cq[0] = 0.0
    cqf[0] = 0.0
    sq = 0.0
    sqf = 0.0
    qa = q[0]
    fa = f[0]
    sqq = qa + fa
    if use_v:
        for k in range(1, stop):
            fb = f[k]
            d = v[k] - v[k - 1]
            sq += d
            sqf += 0.5 * (fb + fa) * d
            sqq += q[k]
            cq[k] = sq
            cqf[k] = sqf
            fa = fb
    else:
        qfa = qa * fa
        for k in range(1, stop):
            qb = q[k]
            qfb = qb * f[k]
            w = 0.5 * (t[k] - t[k - 1])
            sq += w * (qb + qa)
            sqf += w * (qfb + qfa)
            cq[k] = sq
            cqf[k] = sqf
            qa = qb
            qfa = qfb
    return math.isfinite(sq) and math.isfinite(sqf) and math.isfinite(sqq)


@njit(cache=True, error_model="numpy")
def cumulative(t, q, f, v, use_v, stop):
    """Cumulative integrals ``cq`` [L] and ``cqf`` [L tracer] from sample 0 to each
    sample ``k < stop`` (non-finite flow or F counted as zero), and the sorted
    sample numbers where flow or F is not finite.

    A recording without a gap takes the loop without tests
    (:func:`_cumulative_finite`, half the time); the same numbers."""
    cq = np.empty(stop)
    cqf = np.empty(stop)
    bad = np.empty(16, dtype=np.int64)
    if stop == 0:
        return cq, cqf, bad[:0]
    if _cumulative_finite(t, q, f, v, use_v, cq, cqf):
        return cq, cqf, bad[:0]
    nbad = _cumulative_loop(t, q, f, v, use_v, cq, cqf, bad)
    if nbad > bad.size:
        bad = np.empty(nbad, dtype=np.int64)
        _cumulative_loop(t, q, f, v, use_v, cq, cqf, bad)
    return cq, cqf, bad[:nbad]


@njit(cache=True, error_model="numpy", _nrt=False)
def _crossing(t, q, f, k):
    """Zero crossing [s] of the linearly interpolated flow in ``[k-1, k]``."""
    qa = q[k - 1] if _good(q, f, k - 1) else 0.0
    qb = q[k] if _good(q, f, k) else 0.0
    den = qa - qb
    frac = qa / den if den != 0.0 else 0.0
    frac = min(max(frac, 0.0), 1.0)
    return t[k - 1] + (t[k] - t[k - 1]) * frac


@njit(cache=True, error_model="numpy", _nrt=False)
def _after(t, q, f, v, k):
    """Volume [L] from the crossing in ``[k-1, k]`` to sample ``k`` (volume signal)."""
    dv = _dv(t, q, f, v, k)
    qa = q[k - 1] if _good(q, f, k - 1) else 0.0
    return min(dv, 0.0) if qa > 0.0 else max(dv, 0.0)


@njit(cache=True, error_model="numpy", _nrt=False)
def _at_crossing(t, q, f, v, use_v, cq, cqf, k, tc):
    """Cumulative flow and flow*F integrals at the crossing ``tc`` in ``[k-1, k]``."""
    g = _good(q, f, k)
    if not use_v:
        w = 0.5 * (t[k] - tc)
        qk = q[k] if g else 0.0
        qfk = q[k] * f[k] if g else 0.0
        return cq[k] - w * qk, cqf[k] - w * qfk
    after = _after(t, q, f, v, k)
    fk = f[k] if g else 0.0
    return cq[k] - after, cqf[k] - after * fk


@njit(cache=True, error_model="numpy", _nrt=False)
def _between(t, q, f, v, use_v, cq, cqf, ka, ta, kb, tb):
    """Flow and flow*F integrals from the crossing ``ta`` in ``[ka-1, ka]`` to the
    crossing ``tb`` in ``[kb-1, kb]``."""
    if not use_v:
        ga, gb = _good(q, f, ka), _good(q, f, kb - 1)
        qa = q[ka] if ga else 0.0
        qfa = q[ka] * f[ka] if ga else 0.0
        qb = q[kb - 1] if gb else 0.0
        qfb = q[kb - 1] * f[kb - 1] if gb else 0.0
        wa = 0.5 * (t[ka] - ta)
        wb = 0.5 * (tb - t[kb - 1])
        vq = wa * qa + (cq[kb - 1] - cq[ka]) + wb * qb
        vqf = wa * qfa + (cqf[kb - 1] - cqf[ka]) + wb * qfb
        return vq, vqf
    piece_b = _dv(t, q, f, v, kb) - _after(t, q, f, v, kb)
    ca, cfa = _at_crossing(t, q, f, v, use_v, cq, cqf, ka, ta)
    fb = f[kb - 1] if _good(q, f, kb - 1) else 0.0
    return cq[kb - 1] + piece_b - ca, cqf[kb - 1] + piece_b * fb - cfa


@njit(cache=True, error_model="numpy", _nrt=False)
def _n_bad(bad, a, b):
    """Bad samples in ``[a, b]``."""
    return np.searchsorted(bad, b, side="right") - np.searchsorted(bad, a, side="left")


@njit(cache=True, error_model="numpy", _nrt=False)
def _count_beyond(cq, a, b, base, sign, lim):
    """How many samples ``k`` in ``a .. b-1`` have ``sign * (cq[k] - base) >= lim``.

    Indexed through a slice from 0, so that the loop reads the array in
    vector loads: a loop index that could be negative makes every access go
    through the negative-index wraparound, which the vectoriser turns into
    gathers."""
    seg = cq[a:b]
    n = 0
    for j in range(seg.size):
        n += sign * (seg[j] - base) >= lim
    return n


@njit(cache=True, error_model="numpy", _nrt=False)
def _finite_sum(f, a, b, tot):
    """``tot`` plus the finite values of ``f[a:b]``, added in order (non-finite
    ones as 0)."""
    for k in range(a, b):
        fk = f[k]
        tot += fk if math.isfinite(fk) else 0.0
    return tot


@njit(cache=True, error_model="numpy", _nrt=False)
def _tail_mean(f, cq, a, b, base, volume, fraction, sign, guard):
    """Mean F of the samples ``a .. b-1`` in the last ``fraction`` of the phase's
    volume (the last ``guard`` samples left out, the last one kept always in).

    The samples in the tail are counted first; when they are the last ones of
    the phase (the volume moves one way), only those are summed, else every
    sample is tested again in order. The same sum either way."""
    last = max(b - 1 - guard, a)
    lim = (1.0 - fraction) * volume
    cnt = _count_beyond(cq, a, last, base, sign, lim)
    start = last - cnt
    if _count_beyond(cq, start, last, base, sign, lim) == cnt:
        tot = _finite_sum(f, start, last, 0.0)
    else:
        tot = 0.0
        for k in range(a, last):
            if sign * (cq[k] - base) >= lim:
                fk = f[k]
                tot += fk if math.isfinite(fk) else 0.0
    return _finite_sum(f, last, last + 1, tot) / (cnt + 1)


@njit(cache=True, error_model="numpy", _nrt=False)
def _breath_row(t, q, f, v, use_v, cq, cqf, bad, a, e, n, etf, eif, guard, out):
    """Fill ``out[:, :]`` (rows :data:`TABLE_FLOATS`) for the breath ``(a, e, n)``;
    returns its validity."""
    c0 = _crossing(t, q, f, a)
    c1 = _crossing(t, q, f, e)
    c2 = _crossing(t, q, f, n)
    vi, fi_int = _between(t, q, f, v, use_v, cq, cqf, a, c0, e, c1)
    vq_e, vqf_e = _between(t, q, f, v, use_v, cq, cqf, e, c1, n, c2)
    ve = -vq_e
    out[0], out[1], out[2] = c0, c1, c2
    if _n_bad(bad, a - 1, n) > 0:
        for c in range(3, _NF):
            out[c] = np.nan
        return False
    base0 = _at_crossing(t, q, f, v, use_v, cq, cqf, a, c0)[0]
    base1 = _at_crossing(t, q, f, v, use_v, cq, cqf, e, c1)[0]
    out[3] = vi
    out[4] = ve
    out[5] = _tail_mean(f, cq, e, n, base1, ve, etf, -1.0, guard)
    out[6] = -vqf_e / ve
    out[7] = fi_int
    out[8] = _tail_mean(f, cq, a, e, base0, vi, eif, 1.0, 0)
    out[9] = fi_int / vi
    return vi > 0.0 and ve > 0.0


@njit(cache=True, error_model="numpy")
def table(t, q, f, v, use_v, cq, cqf, bad, i0, i1, i2, etf, eif, guard):
    """Per-breath floats (rows :data:`TABLE_FLOATS`, one column per breath) and
    validity of the breaths ``(i0, i1, i2)``; the quantities of a breath with a
    non-finite sample are NaN (see ``breath_table``)."""
    nb = i0.size
    vals = np.empty((_NF, nb))
    valid = np.empty(nb, dtype=np.bool_)
    row = np.empty(_NF)
    for b in range(nb):
        valid[b] = _breath_row(t, q, f, v, use_v, cq, cqf, bad, i0[b], i1[b], i2[b], etf, eif,
                               guard, row)
        for c in range(_NF):
            vals[c, b] = row[c]
    return vals, valid


# --------------------------------------------------------------------------- fresh gas


@njit(cache=True, error_model="numpy", _nrt=False)
def _fresh_at(ax0, g0, ax1, g1, x):
    """Tracer [L] at the volume ``x`` between the nodes ``(ax0, g0)`` and
    ``(ax1, g1)`` of the fresh-gas interpolation (``ax0 <= x < ax1``)."""
    if ax0 == x:
        return g0
    slope = (g1 - g0) / (ax1 - ax0)
    res = slope * (x - ax0) + g0
    if math.isnan(res):
        res = slope * (x - ax1) + g1
        if math.isnan(res) and g0 == g1:
            res = g0
    return res


@njit(cache=True, error_model="numpy", _nrt=False)
def _fresh_scan(cq, cqf, a, e, base_q, base_f, vi, fi_int, x):
    """:func:`_fresh_one` node by node: the running-maximum volume axis from the
    start crossing ``(0, 0)`` over the samples ``a .. e-1`` to the end crossing
    ``(vi, fi_int)``, interpolated where it passes ``x`` [L]."""
    ax0 = 0.0
    g0 = 0.0
    for k in range(a, e + 1):
        if k < e:
            vk = cq[k] - base_q
            gk = cqf[k] - base_f
        else:
            vk = vi
            gk = fi_int
        ax1 = max(ax0, max(vk, 0.0))
        if ax1 > x:
            return _fresh_at(ax0, g0, ax1, gk, x)
        ax0 = ax1
        g0 = gk
    return g0


@njit(cache=True, error_model="numpy", _nrt=False)
def _first_above(cq, a, e, base_q, x):
    """The first sample ``k`` of ``a .. e-1`` whose volume ``cq[k] - base_q`` passes
    ``x`` (``e``: none does) when the volume does not fall before it and every
    later sample is beyond ``x`` too (an inspiration's volume rises); -1 when
    that is not so or not known (NaN)."""
    seg = cq[a:e]
    n_above = 0
    for j in range(seg.size):
        n_above += seg[j] - base_q > x
    s = seg.size - n_above
    late = seg[s:]
    n_late = 0
    for j in range(late.size):
        n_late += late[j] - base_q > x
    early = seg[:s]
    n_fall = 0
    for j in range(1, early.size):
        n_fall += not (early[j] >= early[j - 1])
    if n_late != n_above or n_fall or (early.size and not early[0] == early[0]):
        return -1
    return a + s


@njit(cache=True, error_model="numpy", _nrt=False)
def _fresh_one(t, q, f, v, use_v, cq, cqf, a, e, vd):
    """Tracer [L] inspired with the first ``V_I - V_D`` litres of the inspiration
    ``a .. e-1`` (``np.interp`` on the running-maximum volume axis).

    Mostly the volume rises through the inspiration: the node where it passes
    ``x = V_I - V_D`` is then found by vectorised counts (:func:`_first_above`),
    and the running maximum before it is the volume of the node before;
    otherwise node by node (:func:`_fresh_scan`). The same numbers."""
    c0 = _crossing(t, q, f, a)
    c1 = _crossing(t, q, f, e)
    vi, fi_int = _between(t, q, f, v, use_v, cq, cqf, a, c0, e, c1)
    if vi <= vd:
        return 0.0
    base_q, base_f = _at_crossing(t, q, f, v, use_v, cq, cqf, a, c0)
    x = max(vi - max(vd, 0.0), 0.0)
    k = -1
    if (math.isfinite(x) and math.isfinite(base_q) and math.isfinite(base_f)
            and math.isfinite(vi) and math.isfinite(fi_int)):
        k = _first_above(cq, a, e, base_q, x)
    if k < 0:
        return _fresh_scan(cq, cqf, a, e, base_q, base_f, vi, fi_int, x)
    ax0 = 0.0
    g0 = 0.0
    if k > a:   # the node before: the running maximum of a volume that does not fall
        ax0 = max(ax0, max(cq[k - 1] - base_q, 0.0))
        g0 = cqf[k - 1] - base_f
    if k < e:
        vk = cq[k] - base_q
        gk = cqf[k] - base_f
    else:
        vk = vi
        gk = fi_int
    ax1 = max(ax0, max(vk, 0.0))
    if ax1 > x:
        return _fresh_at(ax0, g0, ax1, gk, x)
    return gk


@njit(cache=True, error_model="numpy")
def fresh(t, q, f, v, use_v, cq, cqf, bad, i0, i1, i2, vd):
    """:func:`_fresh_one` of each breath; NaN for a breath with a non-finite sample."""
    out = np.empty(i0.size)
    for b in range(i0.size):
        if _n_bad(bad, i0[b] - 1, i2[b]) > 0:
            out[b] = np.nan
        else:
            out[b] = _fresh_one(t, q, f, v, use_v, cq, cqf, i0[b], i1[b], vd)
    return out


# --------------------------------------------------------------------------- one pass


@njit(cache=True, error_model="numpy")
def classic_pass(t, q, f, v, use_v, h, fraction, min_phase_s, w0, w1, etf, eif, guard):
    """Breaths of the recording and the table of those inside ``[w0, w1]`` [s].

    ``h`` NaN: the default hysteresis (:func:`hysteresis_detect`). Returns the
    breaths ``(i0, i1, i2)`` of the recording, ``h``, and the
    :func:`window_table` of the window.
    """
    i0, i1, i2, h, _ = hysteresis_detect(t, q, h, fraction, min_phase_s)
    first, stop, cq, cqf, bad, vals, valid = window_table(t, q, f, v, use_v, i0, i1, i2, w0,
                                                          w1, etf, eif, guard)
    return i0, i1, i2, h, first, stop, cq, cqf, bad, vals, valid


@njit(cache=True, error_model="numpy")
def window_table(t, q, f, v, use_v, i0, i1, i2, w0, w1, etf, eif, guard):
    """The table of the breaths ``(i0, i1, i2)`` inside ``[w0, w1]`` [s].

    A breath is inside when ``t[i_insp] >= w0`` and ``t[i_end] <= w1`` (the
    caller widens the window by its tolerance). Returns the first and
    one-past-last breath inside, the cumulative integrals and bad samples up
    to the last breath inside, and its :func:`table`.
    """
    first, stop = window_span(t, i0, i2, w0, w1)
    n_cum = i2[stop - 1] + 1 if stop > first else 0
    cq, cqf, bad = cumulative(t, q, f, v, use_v, n_cum)
    vals, valid = table(t, q, f, v, use_v, cq, cqf, bad, i0[first:stop], i1[first:stop],
                        i2[first:stop], etf, eif, guard)
    return first, stop, cq, cqf, bad, vals, valid


@njit(cache=True, error_model="numpy")
def window_span(t, i0, i2, w0, w1):
    """The first and one-past-last of the breaths ``(i0, ..., i2)`` inside ``[w0, w1]``
    [s] (:func:`window_table`)."""
    first = 0
    while first < i0.size and not (t[i0[first]] >= w0 and t[i2[first]] <= w1):
        first += 1
    stop = first
    while stop < i0.size and t[i0[stop]] >= w0 and t[i2[stop]] <= w1:
        stop += 1
    return first, stop


@njit(cache=True, error_model="numpy")
def window_table_of(t, q, f, v, use_v, cq, cqf, i0, i1, i2, w0, w1, etf, eif, guard):
    """:func:`window_table` with the cumulative integrals ``cq``, ``cqf`` given: those
    of :func:`cumulative` over at least the window's breaths, of samples that are all
    finite (no bad sample). Returns them as they are."""
    first, stop = window_span(t, i0, i2, w0, w1)
    bad = np.zeros(0, dtype=np.int64)
    vals, valid = table(t, q, f, v, use_v, cq, cqf, bad, i0[first:stop], i1[first:stop],
                        i2[first:stop], etf, eif, guard)
    return first, stop, cq, cqf, bad, vals, valid


@njit(cache=True, error_model="numpy")
def strictly_increasing(t):
    """True when every interval of ``t`` is > 0 (and not NaN)."""
    n = 0
    for k in range(1, t.size):
        n += not (t[k] > t[k - 1])
    return n == 0


@njit(cache=True, error_model="numpy", _nrt=False)
def _finite_range_scan(x, a, b):
    """:func:`finite_range` value by value."""
    n = 0
    lo = np.inf
    hi = -np.inf
    for k in range(a, b):
        v = x[k]
        if math.isfinite(v):
            n += 1
            lo = min(lo, v)
            hi = max(hi, v)
    return n, lo, hi


#: Bits below the sign of a float64: flipped for negative values, they order
#: the bit patterns as the numbers (:func:`finite_range`).
_MAGNITUDE = np.int64(0x7FFFFFFFFFFFFFFF)


@njit(cache=True, error_model="numpy")
def finite_range(x, a, b):
    """Number, smallest and largest of the finite values of ``x[a:b]`` (``inf`` and
    ``-inf`` without any).

    First a vectorised pass over the bit patterns as order keys (the sign bit
    set: the other bits flipped), whose smallest and largest are the extremes;
    a NaN or an infinity makes an extreme non-finite. Extremes that are finite
    and not zero are those of the value by value loop
    (:func:`_finite_range_scan`, used otherwise: which zero is the extreme
    depends on the order)."""
    a = max(a, 0)
    b = min(b, x.size)
    if b <= a:
        return 0, np.inf, -np.inf
    bits = x[a:b].view(np.int64)
    lo = _MAGNITUDE
    hi = -_MAGNITUDE - 1
    for j in range(bits.size):
        key = bits[j] ^ ((bits[j] >> 63) & _MAGNITUDE)
        lo = min(lo, key)
        hi = max(hi, key)
    ends = np.empty(2, dtype=np.int64)
    ends[0] = lo ^ ((lo >> 63) & _MAGNITUDE)
    ends[1] = hi ^ ((hi >> 63) & _MAGNITUDE)
    vals = ends.view(np.float64)
    if (math.isfinite(vals[0]) and math.isfinite(vals[1]) and vals[0] != 0.0
            and vals[1] != 0.0):
        return b - a, vals[0], vals[1]
    return _finite_range_scan(x, a, b)


@njit(cache=True, error_model="numpy", _nrt=False)
def _less(a, b):
    """NumPy's sort order of floats: ``a < b``, NaN after everything."""
    return a < b or (b != b and a == a)


@njit(cache=True, error_model="numpy", _nrt=False)
def _search(t, key, right):
    """``numpy.searchsorted(t, key, side="right" if right else "left")`` of one
    key: NumPy's bisection, step for step (so the same index for an unsorted
    ``t`` or NaNs too)."""
    lo = 0
    hi = t.size
    while lo < hi:
        mid = lo + ((hi - lo) >> 1)
        if (not _less(key, t[mid])) if right else _less(t[mid], key):
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, error_model="numpy")
def window_range(t, f, t_lo, t_hi):
    """The samples ``a .. b-1`` of the window ``[t_lo, t_hi]`` [s]
    (``searchsorted`` left of ``t_lo``, right of ``t_hi``) and the
    :func:`finite_range` of ``f`` there: ``(a, b, n, lo, hi)``."""
    a = _search(t, t_lo, False)
    b = _search(t, t_hi, True)
    n, lo, hi = finite_range(f, a, b)
    return a, b, n, lo, hi


# --------------------------------------------------------------------------- window means


@njit(cache=True, error_model="numpy", _nrt=False)
def _block_sum(a, lo, n):
    """NumPy's pairwise sum of ``a[lo:lo+n]`` for ``n <= 128``: below 8 values in
    order from -0.0, else eight interleaved partial sums, combined pairwise,
    then the rest in order."""
    if n < 8:
        res = -0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = lo + 8
    end8 = lo + n - n % 8
    while i < end8:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for k in range(i, lo + n):
        res += a[k]
    return res


@njit(cache=True, error_model="numpy")
def _pairwise_sum(a):
    """NumPy's pairwise sum of the contiguous float64 array ``a``: blocks of up
    to 128 values (:func:`_block_sum`), a longer range the sum of its two
    halves (split at a multiple of 8), left plus right.

    The halving runs on an explicit stack (a cached recursive kernel crashes
    when loaded from the cache): frames ``(start, length, stage)``, stage 0
    not split yet, 1 left half pushed, 2 both pushed; the values of finished
    ranges on a second stack."""
    lo = np.empty(64, dtype=np.int64)
    ln = np.empty(64, dtype=np.int64)
    stage = np.empty(64, dtype=np.int64)
    vals = np.empty(64)
    sp = 1
    nv = 0
    lo[0], ln[0], stage[0] = 0, a.size, 0
    while sp:
        top = sp - 1
        n = ln[top]
        if n <= 128:
            vals[nv] = _block_sum(a, lo[top], n)
            nv += 1
            sp -= 1
            continue
        n2 = n // 2
        n2 -= n2 % 8
        if stage[top] < 2:
            stage[top] += 1
            first = stage[top] == 1
            lo[sp] = lo[top] if first else lo[top] + n2
            ln[sp] = n2 if first else n - n2
            stage[sp] = 0
            sp += 1
            continue
        vals[nv - 2] = vals[nv - 2] + vals[nv - 1]
        nv -= 1
        sp -= 1
    return vals[0]


@njit(cache=True, error_model="numpy")
def _np_sum(a):
    """``numpy.add.reduce(a)``: the identity 0.0 plus the pairwise sum."""
    return 0.0 + _pairwise_sum(a)


@njit(cache=True, error_model="numpy")
def window_stats(valid, duration, vi):
    """Valid breaths of a window, their mean duration [s], mean inspired volume
    [L] and its coefficient of variation (``std(ddof=1) / mean``, 0 for one
    breath): the numbers of ``np.mean`` and ``np.std`` of the valid values (the
    same sums and divisions); NaN means without a valid breath."""
    n = 0
    for k in range(valid.size):
        n += valid[k]
    d = np.empty(n)
    x = np.empty(n)
    m = 0
    for k in range(valid.size):
        if valid[k]:
            d[m] = duration[k]
            x[m] = vi[k]
            m += 1
    if n == 0:
        return 0, np.nan, np.nan, 0.0
    tb_mean = _np_sum(d) / n
    vt_mean = _np_sum(x) / n
    if n < 2:
        return n, tb_mean, vt_mean, 0.0
    for k in range(n):
        dev = x[k] - vt_mean
        x[k] = dev * dev
    return n, tb_mean, vt_mean, math.sqrt(_np_sum(x) / (n - 1)) / vt_mean


# --------------------------------------------------------------------------- deadspace


@njit(cache=True, error_model="numpy")
def bohr_terms(ve, fet, fem, fie, valid):
    """The regressor ``x = fet - fie`` and response ``y = ve (fet - fem)`` of the
    Bohr regression (``bohr_deadspace``) for the valid breaths where both are
    finite, in breath order."""
    x = np.empty(ve.size)
    y = np.empty(ve.size)
    m = 0
    for k in range(ve.size):
        xk = fet[k] - fie[k]
        yk = ve[k] * (fet[k] - fem[k])
        if valid[k] and math.isfinite(xk) and math.isfinite(yk):
            x[m] = xk
            y[m] = yk
            m += 1
    return x[:m], y[:m]


# --------------------------------------------------------------------------- tidal fit


@njit(cache=True, error_model="numpy")
def tidal_rows(pairs, fresh, fet, ve, vd):
    """Rows ``n`` of the breath-pair equations of ``tidal_fit``: the ``pairs``
    (:func:`~istlung.analysis.tidal.tidal_pairs`) whose ``fresh[n]``, ``fet[n]``,
    ``fet[n-1]`` and ``ve[n]`` are finite; their right-hand side
    ``ve[n] fet[n] - vd fet[n-1] - fresh[n]`` [L tracer] and first column
    ``fet[n-1] - fet[n]``."""
    rows = np.empty(pairs.size, dtype=np.int64)
    y = np.empty(pairs.size)
    col0 = np.empty(pairs.size)
    m = 0
    for k in pairs:
        if (math.isfinite(fresh[k]) and math.isfinite(fet[k])
                and math.isfinite(fet[k - 1]) and math.isfinite(ve[k])):
            rows[m] = k
            y[m] = ve[k] * fet[k] - vd * fet[k - 1] - fresh[k]
            col0[m] = fet[k - 1] - fet[k]
            m += 1
    return rows[:m], y[:m], col0[:m]


# --------------------------------------------------------------------------- sinusoid fit


@njit(cache=True, error_model="numpy")
def per_breath_rows(valid, t_start, t_exp, t_end, fet, vi, dur, fresh, vd):
    """Rows of the per-breath sinusoid fit: valid breaths whose times, ``fet``,
    ``vi``, duration and ``fresh`` are finite, with ``vi > vd``. Returns the rows,
    the time of each one's fresh gas ``t_start + (t_exp - t_start) (1 + vd / vi) / 2``
    [s] and its mean fresh concentration ``fresh / (vi - vd)``."""
    keep = np.empty(valid.size, dtype=np.bool_)
    for k in range(valid.size):
        keep[k] = (valid[k] and math.isfinite(t_start[k]) and math.isfinite(t_exp[k])
                   and math.isfinite(t_end[k]) and math.isfinite(fet[k])
                   and math.isfinite(vi[k]) and math.isfinite(dur[k])
                   and math.isfinite(fresh[k]) and vi[k] > vd)
    rows = np.flatnonzero(keep)
    ts, vr = t_start[rows], vi[rows]
    # elementwise, each in the order of the NumPy expression it replaces
    return rows, ts + (t_exp[rows] - ts) * (1.0 + vd / vr) / 2.0, fresh[rows] / (vr - vd)
