"""Compiled kernels of the conditioning's signal checks (:mod:`istlung.analysis.conditioning`).

* :func:`interval_counts`, :func:`intervals_between`: the counting pass of
  the median sample interval of :func:`istlung.analysis.conditioning._median_dt`
  (exactly ``numpy.median`` of ``numpy.diff``, without a selection over every
  interval).
* :func:`finite_negative_counts`: how many samples are finite, and negative
  (the concentration-unit check).
* :func:`breath_volumes`: inspired and expired volume and duration of each
  breath from the volume signal (the volume-balance check).
* :func:`running_sums`, :func:`shifted_keep`, :func:`shifted_means`: the
  phase means of the inspiration-sign check at every analyser advance tried;
  :func:`sine_amplitudes`: the forcing sine's amplitude in each advance's means;
  :func:`phase_amplitudes`: all of it for one set of phases;
  :func:`sign_contrast`: the ratio of the two phases' at the deciding advance;
  :func:`shorter_median_phase`: the shorter of the median phase durations;
  :func:`median_difference`: the median inspired volume (the flow-scale check).
* :func:`integrate_against`: the flow's running trapezoidal integral and, in
  the same pass, the sums of products of its increments with a volume
  signal's (the volume-column check).

Every arithmetic expression is written in the order of the NumPy
formulation it replaces (no fast-math), so that the results are the same
floating point numbers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def interval_counts(t, m, lo, hi):
    """Of the intervals ``t[k+1] - t[k]``, ``k < m``: how many are below ``lo``, equal
    to ``lo``, strictly between ``lo`` and ``hi``, equal to ``hi`` (when above
    ``lo``), above ``hi``, and NaN (a branch-free pass)."""
    n_lt = 0
    n_eq_lo = 0
    n_mid = 0
    n_eq_hi = 0
    n_gt = 0
    n_nan = 0
    for k in range(m):
        d = t[k + 1] - t[k]
        n_lt += d < lo
        n_eq_lo += d == lo
        n_mid += (d > lo) & (d < hi)
        n_eq_hi += (d == hi) & (hi > lo)
        n_gt += d > hi
        n_nan += d != d
    return n_lt, n_eq_lo, n_mid, n_eq_hi, n_gt, n_nan


@njit(cache=True, error_model="numpy")
def intervals_between(t, m, lo, hi, n_mid):
    """The ``n_mid`` intervals ``t[k+1] - t[k]``, ``k < m``, strictly between ``lo``
    and ``hi``, in sample order."""
    out = np.empty(n_mid)
    j = 0
    for k in range(m):
        d = t[k + 1] - t[k]
        if d > lo and d < hi:
            out[j] = d
            j += 1
    return out


@njit(cache=True, error_model="numpy")
def flow_pass(t, q, vol, with_vol, f, with_f, with_cum=False):
    """One pass over the samples: whether ``t`` is strictly increasing (and
    finite) and ``q`` finite, :func:`integrate_against`'s integral and sums
    and, when ``with_f``, :func:`running_sums` of ``f`` (same length as
    ``t``; else arrays of one element) with :func:`finite_negative_counts` of
    ``f`` and its largest finite value (-inf without any). The running sums
    and counts are independent chains of additions, each in its own order:
    one pass overlaps them, and reads each sample once. (The sample
    intervals' counts of :func:`interval_counts` are a pass of their own: in
    this loop they would slow it by more than that pass costs.)

    The pass first takes every flow and concentration sample as finite (no
    tests, no selections, no running count: for a finite ``f`` it is the
    sample number, and ``cn`` is returned without elements, see
    :func:`count_at`); a NaN or an infinity in either makes its running sum
    non-finite, and only then is the pass made again with the tests. A finite
    sum means the numbers of the tested pass. (The count's stores would cost
    about as much as the rest of the pass.)

    ``with_cum`` (with ``with_vol`` and ``with_f``): the untested pass also
    integrates the volume's increments and ``F`` over them, the breath table's
    cumulative integrals ``cq`` [L] and ``cqf`` [L tracer] from sample 0
    (:func:`~istlung.analysis._kernels.cumulative` with the volume signal, the
    same numbers) while the samples are read anyway; empty unless every flow,
    concentration and volume change is finite.

    Returns ``(increasing, finite, integral, srr, srf, sff, cf, cn,
    (n_finite_f, n_negative_f, max_f), (cq, cqf))``."""
    n = t.size
    out = np.empty(n)
    cf = np.empty(n + 1 if with_f else 1)
    cf[0] = 0.0
    cn = np.zeros(0 if with_f else 1, dtype=np.int64)
    m = n if with_cum and with_vol and with_f and n > 1 else 0
    cq = np.empty(m)
    cqf = np.empty(m)
    if n == 0:
        return (True, True, out, 0.0, 0.0, 0.0, cf, np.zeros(1, dtype=np.int64),
                (0, 0, -np.inf), (cq, cqf))
    out[0] = 0.0
    r = _flow_finite(t, q, vol, with_vol, f, with_f, out, cf, cq, cqf)
    if not r[1]:
        cn = np.empty(cf.size, dtype=np.int64)
        cn[0] = 0
        r = _flow_tested(t, q, vol, with_vol, f, with_f, out, cf, cn) + (False,)
    inc, fin, srr, srf, sff, fstats, cum_ok = r
    if not cum_ok:
        cq, cqf = cq[:0], cqf[:0]
    return inc, fin, out, srr, srf, sff, cf, cn, fstats, (cq, cqf)


@njit(cache=True, error_model="numpy", inline="always")
def _products(da, db, srr, srf, sff):
    """The sums ``srr``, ``srf``, ``sff`` of :func:`flow_pass` with the increments
    ``da`` (volume) and ``db`` (integrated flow) added."""
    return srr + da * da, srf + da * db, sff + db * db


@njit(cache=True, error_model="numpy", _nrt=False)
def _flow_finite(t, q, vol, with_vol, f, with_f, out, cf, cq, cqf):
    """:func:`flow_pass` for finite flow and concentration samples (``out[0]`` and
    ``cf[0]`` set), and the cumulative integrals ``cq``, ``cqf`` when they have
    the samples' length; ``finite`` False when the sums say a flow or
    concentration sample was not, the last value whether the integrals hold
    (every volume change finite)."""
    n = t.size
    cum = cq.size == n
    sq = 0.0
    sqf = 0.0
    if cum:
        cq[0] = 0.0
        cqf[0] = 0.0
    inc = True
    acc = 0.0
    prev = q[0]
    fa = f[0] if with_f else 0.0
    neg = int(with_f and fa < 0.0)
    top = fa if with_f else -np.inf
    srr = 0.0
    srf = 0.0
    sff = 0.0
    if with_f:
        cf[1] = fa
    for k in range(1, n):
        dt = t[k] - t[k - 1]
        inc &= dt > 0.0
        cur = q[k]
        new = acc + 0.5 * (cur + prev) * dt
        out[k] = new
        da = vol[k] - vol[k - 1] if with_vol else 0.0
        if with_vol:
            srr, srf, sff = _products(da, new - acc, srr, srf, sff)
        acc = new
        prev = cur
        if with_f:
            v = f[k]
            if cum:    # the breath table's integrals, in its order (cumulative)
                sq += da
                sqf += 0.5 * (v + f[k - 1]) * da
                cq[k] = sq
                cqf[k] = sqf
            fa = fa + v
            neg += v < 0.0
            top = max(top, v)
            cf[k + 1] = fa
    # a NaN or infinity of the flow (or of the time) makes the integral's end
    # non-finite, one of the concentration its sum (inf - inf is NaN), one of the
    # volume's changes their sum
    ok = math.isfinite(acc) and math.isfinite(prev) and math.isfinite(fa)
    return (inc, ok, srr, srf, sff, (n if with_f else 0, neg, top),
            cum and ok and math.isfinite(sq) and math.isfinite(sqf))


@njit(cache=True, error_model="numpy", _nrt=False)
def _flow_tested(t, q, vol, with_vol, f, with_f, out, cf, cn):
    """:func:`flow_pass` with every flow and concentration sample tested (NaN and
    infinity read as 0 and not counted; the count in ``cn``)."""
    n = t.size
    srr = 0.0
    srf = 0.0
    sff = 0.0
    inc = True
    fin = math.isfinite(q[0])
    acc = 0.0
    prev = q[0] if fin else 0.0
    fa = 0.0
    c = 0
    neg = 0
    top = -np.inf
    if with_f:
        v = f[0]
        ff = math.isfinite(v)
        fa = v if ff else 0.0
        c = ff
        neg = ff & (v < 0.0)
        top = v if ff else top
        cf[1] = fa
        cn[1] = c
    for k in range(1, n):
        qk = q[k]
        qf = math.isfinite(qk)
        fin &= qf
        dt = t[k] - t[k - 1]
        inc &= dt > 0.0
        cur = qk if qf else 0.0
        new = acc + 0.5 * (cur + prev) * dt
        out[k] = new
        if with_vol:
            srr, srf, sff = _products(vol[k] - vol[k - 1], new - acc, srr, srf, sff)
        acc = new
        prev = cur
        if with_f:
            v = f[k]
            ff = math.isfinite(v)
            fa = fa + (v if ff else 0.0)
            c += ff
            neg += ff & (v < 0.0)
            top = max(top, v) if ff else top
            cf[k + 1] = fa
            cn[k + 1] = c
    return inc, fin, srr, srf, sff, (c, neg, top)


@njit(cache=True, error_model="numpy", inline="always")
def count_at(cn, i):
    """The running count ``cn`` of :func:`running_sums` at ``i``: ``i`` for the
    empty ``cn`` of :func:`flow_pass` (every sample finite)."""
    return i if cn.size == 0 else cn[i]


@njit(cache=True, error_model="numpy")
def integrate_against(t, q, vol, with_vol):
    """Running trapezoidal integral ``cv`` of ``q`` over ``t`` from 0 (NaN read as
    0) and, when ``with_vol``, the sums of ``dvol^2``, ``dvol dcv`` and ``dcv^2``
    over the increments (NaN when ``vol`` has a gap): :func:`flow_pass`."""
    _, _, out, srr, srf, sff, _, _, _, _ = flow_pass(t, q, vol, with_vol, t, False)
    return out, srr, srf, sff


@njit(cache=True, error_model="numpy", inline="always")
def _volume_at(qz, vol, k):
    """Volume [L] at the flow crossing in ``[k-1, k]``: the more extreme of the two
    samples (``vol[k]`` less ``volume_after_crossing``, NaN kept as NumPy's
    ``minimum`` / ``maximum`` keep it)."""
    dv = vol[k] - vol[k - 1]
    if dv != dv:
        after = dv
    elif qz[k - 1] > 0.0:
        after = dv if dv < 0.0 else 0.0
    else:
        after = dv if dv > 0.0 else 0.0
    return vol[k] - after


@njit(cache=True, error_model="numpy", inline="always")
def _crossing_time(t, qz, k):
    """Zero crossing [s] of the flow ``qz`` (no NaNs) in ``[k-1, k]`` (``zero_crossing``)."""
    qa = qz[k - 1]
    den = qa - qz[k]
    frac = qa / den if den != 0.0 else 0.0
    frac = min(max(frac, 0.0), 1.0)
    return t[k - 1] + (t[k] - t[k - 1]) * frac


@njit(cache=True, error_model="numpy")
def breath_volumes(t, qz, vol, i0, i1, i2):
    """Inspired and expired volume [L] (volume signal ``vol``, crossings at the
    extreme neighbour) and duration [s] (between the flow's zero crossings) of
    each breath ``(i0, i1, i2)`` of the flow ``qz`` (no NaNs)."""
    nb = i0.size
    vi = np.empty(nb)
    ve = np.empty(nb)
    dur = np.empty(nb)
    for b in range(nb):
        v0 = _volume_at(qz, vol, i0[b])
        v1 = _volume_at(qz, vol, i1[b])
        v2 = _volume_at(qz, vol, i2[b])
        vi[b] = v1 - v0
        ve[b] = v1 - v2
        dur[b] = _crossing_time(t, qz, i2[b]) - _crossing_time(t, qz, i0[b])
    return vi, ve, dur


@njit(cache=True, error_model="numpy")
def finite_negative_counts(x):
    """Counts of the finite values of ``x`` and of the finite negative ones (a
    branch-free, vectorised pass)."""
    n = 0
    neg = 0
    for k in range(x.size):
        v = x[k]
        fin = math.isfinite(v)
        n += fin
        neg += fin & (v < 0.0)
    return n, neg


@njit(cache=True, error_model="numpy")
def running_sums(f):
    """Running sums from 0 of the finite values of ``f`` (NaN and inf read as 0) and
    of their count: ``numpy.cumsum`` of each, after a leading 0 (length
    ``f.size + 1``)."""
    n = f.size
    cf = np.empty(n + 1)
    cn = np.empty(n + 1, dtype=np.int64)
    cf[0] = 0.0
    cn[0] = 0
    acc = 0.0
    c = 0
    for k in range(n):
        v = f[k]
        fin = math.isfinite(v)
        x = v if fin else 0.0
        acc = x if k == 0 else acc + x
        c += fin
        cf[k + 1] = acc
        cn[k + 1] = c
    return cf, cn


@njit(cache=True, error_model="numpy")
def shifted_keep(cn, lo, hi, k_max, k_step, n):
    """Which windows ``[lo, hi)`` hold a finite sample at every advance ``k = 0,
    k_step, ... <= k_max`` (``cn`` the running count of :func:`running_sums`) and
    end, advanced by ``k_max``, within the ``n`` samples."""
    keep = np.empty(lo.size, dtype=np.bool_)
    for j in range(lo.size):
        ok = hi[j] + k_max <= n
        for k in range(0, k_max + 1, k_step):
            ok &= (count_at(cn, min(hi[j] + k, n)) - count_at(cn, min(lo[j] + k, n))) > 0
        keep[j] = ok
    return keep


@njit(cache=True, error_model="numpy")
def shifted_means(cf, cn, lo, hi, k_max, k_step):
    """Means of the finite samples over ``[lo + k, hi + k)``, one row per advance
    ``k = 0, k_step, ... <= k_max``, from the running sums of :func:`running_sums`
    (windows of :func:`shifted_keep`)."""
    out = np.empty((k_max // k_step + 1, lo.size))
    for i in range(out.shape[0]):
        k = i * k_step
        for j in range(lo.size):
            out[i, j] = ((cf[hi[j] + k] - cf[lo[j] + k])
                         / (count_at(cn, hi[j] + k) - count_at(cn, lo[j] + k)))
    return out


@njit(cache=True, error_model="numpy")
def sine_amplitudes(tm, omega, means):
    """Amplitude ``hypot(a, b)`` of the least-squares fit of
    ``M + a sin(omega t) + b cos(omega t) + c (t - mean t)`` to each row of
    ``means`` (values at the times ``tm``).

    The design's columns are orthonormalised once (Gram-Schmidt, each
    projection done twice; the trend scaled to at most 1, which leaves ``a``
    and ``b`` as they are), and each row's coefficients follow from its four
    projections by back-substitution: the least-squares solution of a
    full-rank design, as from the pseudo-inverse, up to rounding.
    """
    n = tm.size
    q = np.empty((4, n))
    centre = 0.0
    for k in range(n):
        centre += tm[k]
    centre /= n
    scale = 0.0
    for k in range(n):
        scale = max(scale, abs(tm[k] - centre))
    scale = scale if scale > 0.0 else 1.0
    for k in range(n):
        q[0, k] = 1.0
        q[1, k] = math.sin(omega * tm[k])
        q[2, k] = math.cos(omega * tm[k])
        q[3, k] = (tm[k] - centre) / scale
    r = np.zeros((4, 4))
    for j in range(4):
        for _ in range(2):
            for i in range(j):
                d = 0.0
                for k in range(n):
                    d += q[i, k] * q[j, k]
                r[i, j] += d
                for k in range(n):
                    q[j, k] -= d * q[i, k]
        norm = 0.0
        for k in range(n):
            norm += q[j, k] * q[j, k]
        norm = math.sqrt(norm)
        r[j, j] = norm
        for k in range(n):
            q[j, k] /= norm
    out = np.empty(means.shape[0])
    b = np.empty(4)
    c = np.empty(4)
    for row in range(means.shape[0]):
        for i in range(4):
            d = 0.0
            for k in range(n):
                d += q[i, k] * means[row, k]
            b[i] = d
        for i in range(3, -1, -1):
            v = b[i]
            for j in range(i + 1, 4):
                v -= r[i, j] * c[j]
            c[i] = v / r[i, i]
        out[row] = math.hypot(c[1], c[2])
    return out


@njit(cache=True, error_model="numpy")
def phase_amplitudes(t, cf, cn, a, b, k_max, k_step, omega):
    """The inspiration-sign check's sine amplitudes for the phases ``[a, b)``
    (:func:`~istlung.analysis.conditioning.check_sign`): the middle 60 % of each
    phase, the phases with finite samples at every advance
    (:func:`shifted_keep`), their means at each advance (:func:`shifted_means`,
    from the running sums ``cf``, ``cn`` of :func:`running_sums`) and the
    amplitude of the sine in each advance's means (:func:`sine_amplitudes`) at
    the phases' middle times. Empty when fewer than 6 phases are kept."""
    n = t.size
    m = b - a
    lo = np.empty(a.size, dtype=np.int64)
    hi = np.empty(a.size, dtype=np.int64)
    for j in range(a.size):
        lo[j] = a[j] + np.int64(0.2 * m[j])
        hi[j] = max(a[j] + np.int64(0.8 * m[j]), lo[j] + 1)
    keep = np.flatnonzero(shifted_keep(cn, lo, hi, k_max, k_step, n))
    if keep.size < 6:
        return np.empty(0)
    lo = lo[keep]
    hi = hi[keep]
    tm = np.empty(lo.size)
    for j in range(lo.size):
        tm[j] = 0.5 * (t[lo[j]] + t[min(hi[j], n - 1)])
    return sine_amplitudes(tm, omega, shifted_means(cf, cn, lo, hi, k_max, k_step))


@njit(cache=True, error_model="numpy")
def sign_contrast(t, cf, cn, i0, i1, i2, k_max, k_step, omega):
    """The inspiration-sign check's amplitude ratio (negative / positive phases,
    :func:`phase_amplitudes` of ``[i0, i1)`` and ``[i1, i2)``) at the advance where
    the two differ most (the first largest ``|log ratio|`` of the advances whose
    amplitudes are finite and positive); NaN without one."""
    ap = phase_amplitudes(t, cf, cn, i0, i1, k_max, k_step, omega)
    an = phase_amplitudes(t, cf, cn, i1, i2, k_max, k_step, omega)
    best = -1.0
    ratio = np.nan
    if ap.size == 0 or an.size == 0:
        return ratio
    for k in range(ap.size):
        a = ap[k]
        b = an[k]
        if not (math.isfinite(a) and math.isfinite(b)) or a <= 0.0 or b <= 0.0:
            continue
        contrast = abs(math.log(b / a))
        if contrast > best:
            best = contrast
            ratio = b / a
    return ratio


@njit(cache=True, error_model="numpy")
def shorter_median_phase(t, i0, i1, i2):
    """The smaller of the median durations [s] of the phases ``[i0, i1)`` and
    ``[i1, i2)`` (``numpy.median`` of ``t[i1] - t[i0]`` and of ``t[i2] - t[i1]``)."""
    return min(np.median(t[i1] - t[i0]), np.median(t[i2] - t[i1]))


@njit(cache=True, error_model="numpy")
def median_difference(x, b, a):
    """``numpy.median(x[b] - x[a])``."""
    return np.median(x[b] - x[a])
