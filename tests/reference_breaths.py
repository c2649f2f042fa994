"""The breath detection, breath table and fresh-gas integral in plain NumPy.

The formulation :mod:`istlung.analysis.breaths` had before its compiled
kernels (:mod:`istlung.analysis._kernels`), kept as the reference the kernels
are tested against (tests/unit/test_breaths_kernels.py). Same rules, same
arguments; see :mod:`istlung.analysis.breaths` for the documentation.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from istlung.analysis.breaths import (  # the input checks are not what is tested here
    BREATH_COLUMNS,
    END_TIDAL_FRACTION,
    HYSTERESIS_FRACTION,
    _signals,
    volume_after_crossing,
    zero_crossing,
)
from istlung.errors import IstlungError


def _empty_breaths() -> pd.DataFrame:
    return pd.DataFrame({c: np.zeros(0, dtype=np.int64) for c in BREATH_COLUMNS})


def _breath_indices(breaths) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        i0, i1, i2 = (np.asarray(breaths[c], dtype=np.int64) for c in BREATH_COLUMNS)
    except (KeyError, TypeError, ValueError) as exc:
        raise IstlungError("breaths must be the table of detect_breaths, with integer "
                           f"columns {', '.join(BREATH_COLUMNS)}") from exc
    return i0, i1, i2


# --------------------------------------------------------------------------- detection


def detect_breaths(time_s, flow_l_s, *, hysteresis: float | None = None,
                   min_phase_s: float = 0.2) -> pd.DataFrame:
    """NumPy reference of :func:`istlung.analysis.breaths.detect_breaths` (documented there)."""
    t, q = _signals(time_s, flow_l_s)
    if not np.isfinite(min_phase_s) or min_phase_s < 0.0:
        raise IstlungError(f"min_phase_s = {min_phase_s!r} is invalid: must be a finite "
                           "number >= 0 [s]")
    finite = q[np.isfinite(q)]
    if hysteresis is None:
        if finite.size == 0:
            h = 0.0
        else:
            lo, hi = np.percentile(finite, [1.0, 99.0])
            h = HYSTERESIS_FRACTION * float(hi - lo)
    else:
        h = float(hysteresis)
        if not np.isfinite(h) or h < 0.0:
            raise IstlungError(f"hysteresis = {hysteresis!r} is invalid: must be a finite "
                               "number >= 0 [L/s]")
    out = _empty_breaths()
    out.attrs["hysteresis"] = h
    if finite.size == 0:
        return out

    state = np.zeros(q.size, dtype=np.int8)
    state[q > h] = 1
    state[q < -h] = -1
    set_at = np.flatnonzero(state)
    if set_at.size < 2:
        return out
    levels = state[set_at]
    change = np.flatnonzero(levels[1:] != levels[:-1]) + 1
    trig = set_at[change]
    kind = levels[change]  # +1: inspiration starts, -1: expiration starts

    # move each switch back to the start of its run of same-signed flow
    start = np.empty_like(trig)
    ins = kind == 1
    nonpos = np.flatnonzero(q <= 0.0)
    nonneg = np.flatnonzero(q >= 0.0)
    # a trigger is always preceded by a sample of the other sign: the index exists
    start[ins] = nonpos[np.searchsorted(nonpos, trig[ins]) - 1] + 1
    start[~ins] = nonneg[np.searchsorted(nonneg, trig[~ins]) - 1] + 1

    # remove phases shorter than min_phase_s, shortest first
    if min_phase_s > 0.0 and start.size > 1:
        keep = np.ones(start.size, dtype=bool)
        while True:
            idx = np.flatnonzero(keep)
            if idx.size < 2:
                break
            dur = np.diff(t[start[idx]])
            m = int(np.argmin(dur))
            if dur[m] >= min_phase_s:
                break
            keep[idx[m]] = False
            keep[idx[m + 1]] = False
        start, kind = start[keep], kind[keep]

    first = np.flatnonzero(kind == 1)
    first = first[first + 2 < kind.size]
    if first.size == 0:
        return out
    out = pd.DataFrame({"i_insp": start[first].astype(np.int64),
                        "i_exp": start[first + 1].astype(np.int64),
                        "i_end": start[first + 2].astype(np.int64)})
    out.attrs["hysteresis"] = h
    return out


# --------------------------------------------------------------------------- integration


class _Integrals:
    """Cumulative integrals of flow and flow*F, with NaNs zeroed.

    ``cq[k]`` / ``cqf[k]`` integrate from sample 0 to sample k. Without a
    volume signal both are trapezoidal in time and the partial pieces at a
    crossing in the interval ``[k-1, k]`` are triangles (zero at the
    crossing). With a volume signal ``v`` (the lung volume at the samples)
    the volume moved is read from it (``cq = v - v[0]``), the tracer is
    ``∫ F dV`` by the trapezoidal rule in F, and the volume at a crossing is
    the extreme of its two neighbours (see :meth:`_after`); this is exact for
    a flow that jumps between samples (a square inspiratory flow sampled at
    10 Hz), where the trapezoid in time is not.
    """

    def __init__(self, t: np.ndarray, q: np.ndarray, f: np.ndarray,
                 v: np.ndarray | None = None) -> None:
        self.t, self.q, self.f = t, q, f
        bad = ~(np.isfinite(q) & np.isfinite(f))
        self.bad_c = np.concatenate(([0], np.cumsum(bad)))
        qz = np.where(bad, 0.0, q)
        qf = np.where(bad, 0.0, q * np.where(bad, 0.0, f))
        self.qz, self.qfz = qz, qf
        self.fz = np.where(bad, 0.0, f)
        dt = np.diff(t)
        self.dv = None
        if v is not None:
            v = np.asarray(v, dtype=float)
            dv = np.diff(v)
            gap = ~np.isfinite(dv)
            if v.shape == t.shape and not gap.all():
                dv = np.where(gap, 0.5 * dt * (qz[1:] + qz[:-1]), dv)
                self.dv = dv
                self.cq = np.concatenate(([0.0], np.cumsum(dv)))
                self.cqf = np.concatenate(([0.0], np.cumsum(0.5 * (self.fz[1:] + self.fz[:-1])
                                                             * dv)))
                return
        self.cq = np.concatenate(([0.0], np.cumsum(0.5 * dt * (qz[1:] + qz[:-1]))))
        self.cqf = np.concatenate(([0.0], np.cumsum(0.5 * dt * (qf[1:] + qf[:-1]))))

    def crossing(self, k: np.ndarray) -> np.ndarray:
        """Zero crossing time of the interpolated flow in the interval ``[k-1, k]`` [s]."""
        return zero_crossing(self.t, self.qz, k)

    def at_crossing(self, k: np.ndarray, tc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cumulative flow and flow*F integrals at the crossing ``tc`` in ``[k-1, k]``."""
        if self.dv is None:
            w = 0.5 * (self.t[k] - tc)
            return self.cq[k] - w * self.qz[k], self.cqf[k] - w * self.qfz[k]
        after = self._after(k)
        return self.cq[k] - after, self.cqf[k] - after * self.fz[k]

    def _after(self, k: np.ndarray) -> np.ndarray:
        """Volume moved from the crossing in ``[k-1, k]`` to sample k
        (:func:`volume_after_crossing`)."""
        return volume_after_crossing(self.qz[k - 1], self.dv[k - 1])

    def between(self, ka: np.ndarray, ta: np.ndarray, kb: np.ndarray, tb: np.ndarray):
        """Integrals of flow and flow*F from the crossing ``ta`` in ``[ka-1, ka]`` to the
        crossing ``tb`` in ``[kb-1, kb]`` (``kb > ka``)."""
        if self.dv is None:
            t, q, qf = self.t, self.qz, self.qfz
            wa = 0.5 * (t[ka] - ta)
            wb = 0.5 * (tb - t[kb - 1])
            vq = wa * q[ka] + (self.cq[kb - 1] - self.cq[ka]) + wb * q[kb - 1]
            vqf = wa * qf[ka] + (self.cqf[kb - 1] - self.cqf[ka]) + wb * qf[kb - 1]
            return vq, vqf
        # the end piece, from sample kb-1 to the crossing, carries the F of sample kb-1
        piece_b = self.dv[kb - 1] - self._after(kb)
        qa, qfa = self.at_crossing(ka, ta)
        vq = self.cq[kb - 1] + piece_b - qa
        vqf = self.cqf[kb - 1] + piece_b * self.fz[kb - 1] - qfa
        return vq, vqf

    def n_bad(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Number of non-finite flow or F samples in ``[a, b]`` (inclusive)."""
        return self.bad_c[b + 1] - self.bad_c[a]


def _ranges(starts: np.ndarray, stops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated ``arange(start, stop)`` for each pair, and the pair number of each."""
    lens = stops - starts
    owner = np.repeat(np.arange(starts.size), lens)
    offs = np.concatenate(([0], np.cumsum(lens)[:-1])) if starts.size else np.zeros(0, int)
    idx = np.arange(owner.size) - np.repeat(offs, lens) + np.repeat(starts, lens)
    return idx.astype(np.int64), owner


def _tail_mean(ig: _Integrals, a: np.ndarray, b: np.ndarray, base: np.ndarray,
               volume: np.ndarray, fraction: float, sign: float,
               guard: int = 0) -> np.ndarray:
    """Mean F of the samples ``a .. b-1`` of each phase lying in its last ``fraction`` of
    volume (``base``: cumulative flow at the phase's start crossing; ``sign`` +1 for an
    inspiration, -1 for an expiration). The last ``guard`` samples are left out, and the
    last sample kept is always included."""
    last = np.maximum(b - 1 - guard, a)
    b = last + 1
    idx, owner = _ranges(a, b)
    moved = sign * (ig.cq[idx] - base[owner])
    sel = (moved >= (1.0 - fraction) * volume[owner]) | (idx == (b - 1)[owner])
    fz = np.where(np.isfinite(ig.f), ig.f, 0.0)
    cnt = np.bincount(owner[sel], minlength=a.size)
    tot = np.bincount(owner[sel], weights=fz[idx[sel]], minlength=a.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        return tot / cnt


def breath_table(time_s, flow_l_s, fn2o, breaths, *,
                 end_tidal_fraction: float = END_TIDAL_FRACTION,
                 end_inspired_fraction: float = END_TIDAL_FRACTION,
                 volume_l=None, end_tidal_guard: int = 0) -> pd.DataFrame:
    """NumPy reference of :func:`istlung.analysis.breaths.breath_table` (documented there)."""
    t, q, f = _signals(time_s, flow_l_s, fn2o)
    for name, frac in (("end_tidal_fraction", end_tidal_fraction),
                       ("end_inspired_fraction", end_inspired_fraction)):
        if not (np.isfinite(frac) and 0.0 < frac <= 1.0):
            raise IstlungError(f"{name} = {frac!r} is invalid: must lie in (0, 1]")
    i0, i1, i2 = _breath_indices(breaths)
    n = i0.size
    if n and (i0.min() < 1 or i2.max() >= t.size or np.any(i1 <= i0) or np.any(i2 <= i1)):
        raise IstlungError("breaths do not match the signals: need 1 <= i_insp < i_exp < "
                           f"i_end < {t.size} (the number of samples)")
    ig = _Integrals(t, q, f, volume_l)
    c0, c1, c2 = ig.crossing(i0), ig.crossing(i1), ig.crossing(i2)
    vi, fi_int = ig.between(i0, c0, i1, c1)
    vq_e, vqf_e = ig.between(i1, c1, i2, c2)
    ve = -vq_e
    bad = ig.n_bad(i0 - 1, i2) > 0
    valid = ~bad & (vi > 0.0) & (ve > 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        fe_mixed = -vqf_e / ve
        fi_mean = fi_int / vi

    # cumulative flow at the start crossings of inspiration and expiration
    cq_c0 = ig.at_crossing(i0, c0)[0]
    cq_c1 = ig.at_crossing(i1, c1)[0]
    fet = _tail_mean(ig, i1, i2, cq_c1, ve, end_tidal_fraction, -1.0, int(end_tidal_guard))
    fi_end = _tail_mean(ig, i0, i1, cq_c0, vi, end_inspired_fraction, 1.0)

    table = pd.DataFrame({
        "i_insp": i0, "i_exp": i1, "i_end": i2,
        "t_start": c0, "t_exp": c1, "t_end": c2, "duration_s": c2 - c0,
        "vi_l": vi, "ve_l": ve, "fet": fet, "fe_mixed": fe_mixed,
        "fi_int_l": fi_int, "fi_end": fi_end, "fi_mean": fi_mean,
        "valid": valid,
    })
    bad_cols = ["vi_l", "ve_l", "fet", "fe_mixed", "fi_int_l", "fi_end", "fi_mean"]
    table.loc[bad, bad_cols] = np.nan
    table.attrs["end_tidal_fraction"] = float(end_tidal_fraction)
    table.attrs["end_inspired_fraction"] = float(end_inspired_fraction)
    return table


def fresh_inspired_integral(time_s, flow_l_s, fn2o, breaths, vd: float, *,
                            volume_l=None) -> np.ndarray:
    """NumPy reference of :func:`istlung.analysis.breaths.fresh_inspired_integral`
    (documented there)."""
    t, q, f = _signals(time_s, flow_l_s, fn2o)
    vd = float(vd)
    if not np.isfinite(vd):
        raise IstlungError(f"vd = {vd!r} is invalid: must be a finite number [L]")
    i0, i1, i2 = _breath_indices(breaths)
    n = i0.size
    if n == 0:
        return np.zeros(0)
    ig = _Integrals(t, q, f, volume_l)
    c0, c1 = ig.crossing(i0), ig.crossing(i1)
    vi, fi_int = ig.between(i0, c0, i1, c1)
    # nodes: start crossing, samples i0 .. i1-1, end crossing
    idx, owner = _ranges(i0, i1)
    base_q, base_f = ig.at_crossing(i0, c0)   # cumulative integrals at the start crossing
    lens = i1 - i0 + 2
    total = int(lens.sum())
    first = np.concatenate(([0], np.cumsum(lens)[:-1]))
    v = np.empty(total)
    g = np.empty(total)
    v[first] = 0.0
    g[first] = 0.0
    last = first + lens - 1
    v[last] = vi
    g[last] = fi_int
    pos = first[owner] + 1 + (idx - i0[owner])
    v[pos] = ig.cq[idx] - base_q[owner]
    g[pos] = ig.cqf[idx] - base_f[owner]
    # keep breaths apart on one monotone axis
    span = float(np.nanmax(np.abs(v))) + 1.0 if total else 1.0
    step = 2.0 * span
    node_owner = np.repeat(np.arange(n), lens)
    axis = np.maximum.accumulate(np.clip(v, 0.0, None) + step * node_owner)
    target = np.clip(vi - max(vd, 0.0), 0.0, None)
    fresh = np.interp(target + step * np.arange(n), axis, g)
    fresh = np.where(vi <= vd, 0.0, fresh)
    bad = ig.n_bad(i0 - 1, i2) > 0
    return np.where(bad, np.nan, fresh)


def awkward_flow(rng: np.random.Generator, k: int, n_min: int = 3, nan_every: int = 0):
    """A random flow for the detection tests: a sine of random period and amplitude
    with noise, irregular sampling, and for trial ``k`` ties at zero (every third),
    gaps (every ``nan_every``-th, 0: none) and coarse rounding (every fifth).
    Returns ``(t, q)``."""
    n = int(rng.integers(n_min, 4000))
    t = np.cumsum(rng.uniform(0.005, 0.02, n))
    q = (rng.uniform(0.1, 1.0) * np.sin(2 * np.pi * t / rng.uniform(0.3, 5.0))
         + rng.normal(0.0, rng.uniform(0.0, 0.3), n))
    if k % 3 == 0:
        q[rng.random(n) < 0.1] = 0.0      # ties at zero and with the percentiles
    if nan_every and k % nan_every == 0:
        q[rng.random(n) < 0.05] = np.nan
    if k % 5 == 0:
        q = np.round(q, 1)
    return t, q
