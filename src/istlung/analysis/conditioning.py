"""Signal conditioning of a recording before the IST analysis.

What a laboratory records differs from what the analysis assumes in a handful
of ordinary ways; each is checked here, in this order, and either corrected
(the correction is reported) or refused with one message naming the fix:

1. **Time axis.** A sampling rate below :data:`MIN_FS` Hz or above
   :data:`MAX_FS` Hz is refused (a time column in milliseconds read as
   seconds gives 0.01-0.1 Hz).
2. **Concentration unit.** N2O above 1 cannot be a fraction: it is read as
   percent and divided by 100 (or refused when the unit was given
   explicitly as a fraction).
3. **Inspiration sign.** The mouth reads the inspired gas while the subject
   breathes in, so the phase whose concentration follows the forcing sine
   with the larger amplitude is the inspiration. Breath phases are cut from
   the flow sign; if the negative phases carry clearly the larger sine
   (:data:`SIGN_RATIO`), the flow is inspiration-negative and is inverted.
4. **Flow scale.** The median inspired volume must be a tidal volume
   (:data:`VT_RANGE`); a flow in L/min or mL/s read as L/s gives tidal
   volumes 60 or 1000 times too large, and is refused naming the likely
   unit. A volume column that disagrees with the integrated flow is replaced
   by the integral (the flow is the primary measurement).
5. **Analyser delay and response.** The start of every inspiration is a step
   of the mouth concentration from expired to inspired gas; the analyser
   shows it ``delay`` seconds late and smoothed by a first-order response
   of time constant ``response_time``. Both are estimated jointly from the
   inspiratory steps (:func:`estimate_analyser`) unless given, then
   removed: the concentration is advanced by the delay and deconvolved
   (:func:`deconvolve`, about ``F + tau dF/dt``), the deconvolved one
   advanced by its own lag as well (:func:`deconvolution_lag`, about half a
   sample interval). Every analysed quantity is an integral or mean over a
   breath phase, where the noise the derivative amplifies largely cancels.
6. **Volume balance.** Over whole breaths the inspired and expired volumes
   of an inert, dilute tracer test are equal. An imbalance is either a flow
   offset (a constant added to the flow) or an expiratory leak (expired flow
   read short by a factor). The two are told apart by the end of passive
   expiration, where the true flow decays towards zero: an offset makes it
   decay towards the offset instead. The identified cause is corrected; the
   balance before and after is reported.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.optimize import brentq, minimize_scalar

from istlung.analysis import _conditioning_kernels as kern
from istlung.analysis._flow_kernels import (
    breath_volumes,
    finite_negative_counts,
    flow_pass,
    integrate_against,
    interval_counts,
    intervals_between,
    median_difference,
    running_sums,
    shorter_median_phase,
    sign_contrast,
)
from istlung.analysis._kernels import hysteresis_detect
from istlung.analysis.breaths import (
    HYSTERESIS_FRACTION,
    breaths_frame,
    detect_breaths,
)
from istlung.errors import IstlungError
from istlung.recording import Recording

#: Sampling rates accepted [Hz].
MIN_FS, MAX_FS = 5.0, 5000.0

#: Physiological tidal volume range [L] used to check the flow scale.
VT_RANGE = (0.03, 3.0)

#: Amplitude ratio (negative-phase sine / positive-phase sine) above which the
#: flow is taken to be inspiration-negative.
SIGN_RATIO = 1.25

#: Relative inspired-expired volume imbalance below which no correction is made.
BALANCE_TOLERANCE = 0.005

#: Largest analyser delay searched [s].
MAX_DELAY_S = 2.0

#: Largest analyser time constant searched [s].
MAX_RESPONSE_S = 1.0

#: A response time below this is not corrected [s].
MIN_RESPONSE_S = 0.005

#: A step the volume located inside its sample interval is taken as sharp
#: only when its fit leaves at most this share of the residual of the same
#: step spread over the interval.
SHARP_STEP_GAIN = 0.97

#: Shortest breath phase [s] (the default of
#: :func:`~istlung.analysis.breaths.detect_breaths`).
MIN_PHASE_S = 0.2

_FLOW_UNITS = {"L/min": 1.0 / 60.0, "mL/s": 1e-3, "mL/min": 1e-3 / 60.0}


@dataclass
class Conditioned:
    """A conditioned recording and what was done to it.

    Attributes
    ----------
    recording : Recording
        Flow in L/s positive on inspiration, concentration as a fraction,
        aligned and deconvolved, volume balanced.
    aligned : Recording
        The same, aligned but not deconvolved (for a method that models the
        analyser response itself).
    info : dict
        ``delay_s`` [s], ``response_time_s`` [s] (the largest time constant),
        ``response_time_2_s`` [s] (a second stage's, 0 without),
        ``analyser_poles`` (stages resolved: 0, 1 or 2), ``rise_time_10_90_s``
        [s], ``flow_offset_l_s`` [L/s],
        ``expiratory_gain`` [-], ``volume_balance_pct`` (before) and
        ``volume_balance_corrected_pct`` (after) [%], ``inspiration_sign``,
        ``concentration_scale``, and how each was obtained (``*_source``:
        ``"given"`` or ``"estimated"``).
    notes : list of str
        Corrections made (informational).
    warnings : list of str
        Findings that put the result in question.
    breaths : tuple or None
        ``(i_insp, i_exp, i_end, hysteresis)``: the breaths of ``recording``'s
        flow as :func:`~istlung.analysis.breaths.detect_breaths` finds them
        with its defaults, when the checks detected them on that very flow
        (finite, not corrected, not shortened by a delay); else None.
    fn2o_sums : tuple or None
        ``(cf, cn)``: the running sums of the finite values of the input
        recording's ``fn2o`` and of their count
        (:func:`~istlung.analysis._flow_kernels.running_sums`; an empty
        ``cn`` when every sample is finite, see
        :func:`~istlung.analysis._flow_kernels.count_at`), when the
        checks computed them on that concentration as it was given (not
        rescaled from percent); else None.
    cumulative : tuple or None
        ``(cq, cqf)``: the breath table's cumulative integrals [L], [L
        tracer] of :attr:`recording` from sample 0 with its volume signal
        (:func:`~istlung.analysis._kernels.cumulative`, over every sample),
        computed in the checks' pass when no check changed the samples and
        every one is finite; else None.
    """

    recording: Recording
    aligned: Recording | None = None
    info: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    breaths: tuple | None = None
    fn2o_sums: tuple | None = None
    cumulative: tuple | None = field(default=None, repr=False, compare=False)


# --------------------------------------------------------------------------- helpers


def _read_meta(recording) -> dict:
    meta = getattr(recording, "meta", None) or {}
    read = meta.get("read")
    return read if isinstance(read, dict) else {}


def _explicit(recording, role: str) -> bool:
    """True when the file reader was told (or the header said) the unit of ``role``."""
    units = _read_meta(recording).get("units", {})
    entry = units.get(role) if isinstance(units, dict) else None
    if isinstance(entry, dict):
        return entry.get("source") in ("option", "header", "units_row")
    return False


class _Phases:
    """Breaths of a flow as arrays: the columns ``i_insp``, ``i_exp``, ``i_end`` of
    :func:`~istlung.analysis.breaths.detect_breaths` (read as ``breaths[name]``),
    its ``hysteresis`` [L/s] and whether the flow was all finite."""

    __slots__ = ("i_insp", "i_exp", "i_end", "hysteresis", "finite")

    def __init__(self, i0, i1, i2, hysteresis: float, finite: bool) -> None:
        self.i_insp, self.i_exp, self.i_end = i0, i1, i2
        self.hysteresis = float(hysteresis)
        self.finite = bool(finite)

    def __len__(self) -> int:
        return int(self.i_insp.size)

    def __getitem__(self, name: str) -> np.ndarray:
        return getattr(self, name)

    def frame(self) -> pd.DataFrame:
        """The :func:`~istlung.analysis.breaths.detect_breaths` table."""
        return breaths_frame(self.i_insp, self.i_exp, self.i_end, self.hysteresis)


class _TableColumn(np.ndarray):
    """A column of :class:`_TableView`: the array, with the ``to_numpy()`` and
    ``values`` of a pandas column (both the plain array)."""

    def to_numpy(self, dtype=None, copy: bool = False) -> np.ndarray:
        out = self.view(np.ndarray)
        return out.astype(dtype, copy=copy) if dtype is not None or copy else out

    @property
    def values(self) -> np.ndarray:
        return self.view(np.ndarray)


class _TableView:
    """:class:`_Phases` read as the :func:`~istlung.analysis.breaths.detect_breaths`
    table: ``len(view)``, ``view[name]`` (a column with ``to_numpy()``) and
    ``attrs`` without building the DataFrame; anything else of a DataFrame
    (``iloc``, a list of columns, ...) from the table built on first use."""

    __slots__ = ("_phases", "_frame", "attrs")

    def __init__(self, phases: _Phases) -> None:
        self._phases = phases
        self._frame = None
        self.attrs = {"hysteresis": phases.hysteresis}

    def __len__(self) -> int:
        return len(self._phases)

    def __getitem__(self, key):
        if isinstance(key, str) and key in _Phases.__slots__[:3]:
            return getattr(self._phases, key).view(_TableColumn)
        return self.frame()[key]

    @property
    def finite(self) -> bool:
        """Whether the flow the breaths were detected on was all finite."""
        return self._phases.finite

    def frame(self) -> pd.DataFrame:
        """The DataFrame (built once)."""
        if self._frame is None:
            self._frame = self._phases.frame()
        return self._frame

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.frame(), name)


def _columns(breaths) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(i_insp, i_exp, i_end)`` of a breath table (DataFrame or :class:`_Phases`)."""
    return tuple(np.asarray(breaths[c]) for c in ("i_insp", "i_exp", "i_end"))


def _valid_shapes(t: np.ndarray, q: np.ndarray) -> None:
    """Raise :func:`~istlung.analysis.breaths.detect_breaths`' message for a time
    axis and flow that cannot hold breaths (not 1-D, fewer than 3 samples,
    different shapes)."""
    if t.ndim != 1 or t.size < 3 or q.shape != t.shape:
        detect_breaths(t, q)          # raises the message for the shapes


def _phase_arrays(t: np.ndarray, q: np.ndarray, checked=None) -> _Phases:
    """Breaths of a flow with NaNs treated as zero (the
    :func:`~istlung.analysis.breaths.detect_breaths` breaths, with its default
    hysteresis and shortest phase), from the compiled detection without a
    table. ``checked``: ``(increasing, finite)`` of ``t`` and ``q`` when known
    (:func:`~istlung.analysis._flow_kernels.flow_pass`)."""
    t = np.ascontiguousarray(t, dtype=float)
    q = np.ascontiguousarray(q, dtype=float)
    _valid_shapes(t, q)
    increasing, finite = kern.increasing_finite(t, q) if checked is None else checked
    if not increasing:
        raise IstlungError("time_s must be finite and strictly increasing")
    qz = q if finite else np.where(np.isfinite(q), q, 0.0)
    # every sample of qz is finite: no counting pass
    i0, i1, i2, h, _ = hysteresis_detect(t, qz, float("nan"), HYSTERESIS_FRACTION,
                                         MIN_PHASE_S, qz.size)
    return _Phases(i0, i1, i2, h, finite)


def _phases(t: np.ndarray, q: np.ndarray) -> pd.DataFrame:
    """Breaths (the :func:`~istlung.analysis.breaths.detect_breaths` table, with
    its default hysteresis and shortest phase) of a flow with NaNs treated as
    zero (:func:`_phase_arrays` as a table)."""
    return _phase_arrays(t, q).frame()


def _integrate(t, q):
    """Running trapezoidal integral [L] of the flow [L/s] from 0 (gaps read as 0)."""
    return kern.integrate(np.ascontiguousarray(t, dtype=float),
                             np.ascontiguousarray(q, dtype=float))


# --------------------------------------------------------------------------- checks


#: Intervals whose median gives the sampling rate that is only checked, not
#: used (no analyser estimate, no deconvolution): plenty for a plausibility check.
CHECK_INTERVALS = 2_000


def _median_dt(t: np.ndarray, n: int = 100_000, first=None) -> float:
    """Median sample interval [s] of the first ``n`` intervals (100,000: enough, and
    cheap): exactly ``np.median(np.diff(t[:n + 1]))``.

    From 512 intervals on, the sorted intervals of a subsample (of at most
    :data:`MEDIAN_SUBSAMPLE`, at most an eighth of them) give two values of
    the intervals bracketing the median, one
    compiled pass counts the intervals below, at, between and above them
    (:func:`~istlung.analysis._flow_kernels.interval_counts`), and the middle
    order statistics are read off the counts and the sorted few between;
    numpy's median where the bracket misses or holds too many. ``first``:
    the :class:`_FirstPass` of ``t`` and ``n``, whose pass counted them already.
    """
    t = np.asarray(t, dtype=float)
    m = min(int(n), t.size - 1)
    bracket = _interval_bracket(t, m) if first is None else first.bracket
    if bracket is not None:
        lo, hi = bracket
        tc = np.ascontiguousarray(t)
        counts = interval_counts(tc, m, lo, hi) if first is None else first.counts
        value = _median_from_counts(tc, m, lo, hi, counts)
        if value is not None:
            return value
    return float(np.median(np.diff(t[:n + 1])))


def _interval_bracket(t: np.ndarray, m: int) -> tuple[float, float] | None:
    """Two sample intervals [s] that bracket the median of the first ``m`` intervals
    of ``t`` (from a sorted subsample, :func:`_median_dt`), or None below 512
    intervals."""
    if not (t.ndim == 1 and m >= 8 * 64):
        return None
    step = max(m // MEDIAN_SUBSAMPLE, 8)      # a subsample of at most 1/8
    sub = np.sort(t[1:m + 1:step] - t[:m:step])
    ns = sub.size
    centre = ((m - 1) // 2) * ns // m
    width = int(2.0 * math.sqrt(ns)) + 4
    return float(sub[max(centre - width, 0)]), float(sub[min(centre + width, ns - 1)])


def _median_from_counts(t: np.ndarray, m: int, lo: float, hi: float,
                        counts: tuple) -> float | None:
    """The median of the first ``m`` intervals of ``t`` from the
    :func:`~istlung.analysis._flow_kernels.interval_counts` of the bracket ``[lo,
    hi]`` [s]; NaN with a NaN interval, None when the bracket misses the median or
    holds too many intervals (:func:`_median_dt`)."""
    n_lt, n_lo, n_mid, n_hi, n_gt, n_nan = counts
    r_lo, r_hi = (m - 1) // 2, m // 2   # ranks of the middle order statistics
    if n_nan:
        return float("nan")
    if not (n_lt <= r_lo and n_gt <= m - 1 - r_hi and n_mid <= max(m // 4, 4096)):
        return None
    between = np.sort(intervals_between(t, m, lo, hi, n_mid)) if n_mid else t[:0]

    def value(j):
        j -= n_lt
        return lo if j < n_lo else (float(between[j - n_lo]) if j - n_lo < n_mid else hi)

    return (value(r_lo) + value(r_hi)) / 2.0


#: Subsample of the sample intervals in :func:`_median_dt`.
MEDIAN_SUBSAMPLE = 1024


def check_time_axis(t: np.ndarray, dt: float | None = None) -> float:
    """Sampling rate [Hz] from the median interval ``dt`` [s] (computed when not
    given); refuse implausible rates."""
    dt = _median_dt(t) if dt is None else dt
    fs = 1.0 / dt if dt > 0 else float("inf")
    if fs < MIN_FS:
        hint = (" (is the time column in milliseconds? give the time unit, e.g. "
                "--time-unit ms / time_unit='ms')") if 1.0 <= dt <= 200.0 else ""
        raise IstlungError(f"the time axis has a median sample interval of {dt:g} s "
                           f"({fs:.3g} Hz): allowed are {MIN_FS:g} to {MAX_FS:g} Hz{hint}")
    if fs > MAX_FS:
        raise IstlungError(f"the time axis has a median sample interval of {dt:g} s "
                           f"({fs:.3g} Hz): allowed are {MIN_FS:g} to {MAX_FS:g} Hz "
                           "(is the time column in minutes or hours?)")
    return fs


class _FirstPass:
    """What the one pass of the flow checks learnt of a recording's samples before
    any check ran (:func:`_first_pass`): the median interval's ``bracket`` and
    ``counts``, the concentration's ``stats`` (:func:`_finite_stats`),
    :func:`~istlung.analysis._flow_kernels.flow_pass`'s ``flow`` results
    (``increasing, finite, integral, sums, running sums of f``) of the
    contiguous ``t``, ``q``, ``vol`` (``has_vol``) and ``f``, and the breath
    table's cumulative integrals of these samples with the volume signal
    (``cumulative``: ``(cq, cqf)``, None unless every sample is finite)."""

    __slots__ = ("bracket", "counts", "stats", "flow", "has_vol", "cumulative")

    def __init__(self, bracket, counts, stats, flow, has_vol: bool, cumulative) -> None:
        self.bracket, self.counts, self.stats = bracket, counts, stats
        self.flow, self.has_vol, self.cumulative = flow, has_vol, cumulative


def _first_pass(t, q, f, vol, n: int) -> _FirstPass | None:
    """The time axis's, concentration's and flow's passes of :func:`condition`
    (flow corrections on), before any check: the sample intervals counted
    about the median's bracket (``n`` intervals, :func:`_median_dt`), and in
    one pass the concentration's finite, negative and largest values and
    :func:`_correct_flow`'s flow pass.
    None for samples of other shapes (each check then makes its own pass and
    message)."""
    tc = np.ascontiguousarray(t, dtype=float)
    qc = np.ascontiguousarray(q, dtype=float)
    fc = np.ascontiguousarray(f, dtype=float)
    if tc.ndim != 1 or tc.size < 3 or qc.shape != tc.shape or fc.shape != tc.shape:
        return None
    has_vol = vol.shape == tc.shape
    vc = np.ascontiguousarray(vol, dtype=float) if has_vol else tc
    m = min(int(n), tc.size - 1)
    bracket = _interval_bracket(tc, m)
    lo, hi = bracket if bracket is not None else (0.0, 0.0)
    (inc, fin, cv, srr, srf, sff, cf, cn, (n_fin, n_neg, top),
     cum) = flow_pass(tc, qc, vc, has_vol, fc, True, True)
    counts = interval_counts(tc, m, lo, hi) if bracket is not None else None
    stats = (int(n_fin), float(top), int(n_neg))
    return _FirstPass(bracket, counts, stats, (inc, fin, cv, (srr, srf, sff), (cf, cn)),
                      has_vol, cum if cum[0].size else None)


def _finite_stats(f: np.ndarray) -> tuple[int, float, int]:
    """Count of the finite samples of ``f``, their maximum (-inf without any) and
    the count of the negative ones (vectorised passes)."""
    f = np.ascontiguousarray(f, dtype=float).ravel()
    n_fin, n_neg = finite_negative_counts(f)
    if n_fin == 0:
        return 0, float("-inf"), 0
    top = f.max() if n_fin == f.size else f[np.isfinite(f)].max()
    return int(n_fin), float(top), int(n_neg)


def check_concentration(recording, f: np.ndarray, notes: list,
                        stats=None) -> tuple[np.ndarray, float]:
    """Return the concentration as a fraction and the scale applied (``stats``: the
    :func:`_finite_stats` of ``f`` when known)."""
    n_fin, fmax, n_neg = _finite_stats(f) if stats is None else stats
    if n_fin == 0:
        raise IstlungError("fn2o has no finite samples")
    fmax = float(fmax)
    # the median is negative only when at least half the samples are
    if 2 * n_neg >= n_fin:
        med = float(np.median(f[np.isfinite(f)]))
        if med < 0.0:
            raise IstlungError(f"fn2o has a negative median ({med:g}): a concentration "
                               "cannot be negative (allowed: fraction 0-1 or percent 0-100)")
    if fmax <= 1.0:
        return f, 1.0
    if fmax > 100.0:
        raise IstlungError(f"fn2o reaches {fmax:g}: allowed are a fraction (0-1) or percent "
                           "(0-100); convert ppm or other units first")
    if _explicit(recording, "fn2o"):
        raise IstlungError(f"fn2o reaches {fmax:g}, which cannot be a fraction: the N2O "
                           "column is in percent (--concentration percent / "
                           "concentration='percent')")
    notes.append(f"fn2o reaches {fmax:.3g}, above 1: read as percent and divided by 100 "
                 "(give the N2O unit to silence this: concentration='percent')")
    return f * 0.01, 0.01


#: Step of the analyser delays the inspiration-sign check tries [s].
SIGN_SHIFT_STEP_S = 0.1


def sign_shifts(t, i0, i1, i2, max_delay: float) -> tuple[int, int]:
    """The analyser advances :func:`check_sign` tries, in samples: up to ``max_delay``
    [s] and 0.8 of the shorter phase's median duration, every
    :data:`SIGN_SHIFT_STEP_S`. Returns ``(largest, step)``."""
    dt = (float(t[-1]) - float(t[0])) / max(t.size - 1, 1)
    shorter = float(shorter_median_phase(*(np.ascontiguousarray(x) for x in (t, i0, i1, i2))))
    k_max = int(max(0.0, min(max_delay, 0.8 * shorter)) / dt)
    return k_max, max(1, int(round(SIGN_SHIFT_STEP_S / dt)))


def check_sign(t, q, f, omega: float, breaths=None,
               max_delay: float = MAX_DELAY_S, sums=None) -> tuple[int, float]:
    """Inspiration sign of the flow from where the inspired sine is seen.

    The forcing sine is fitted to the mean concentration of the middle 60 %
    of each positive-flow and each negative-flow phase. The analyser shows
    the gas late, so the concentration is looked at advanced by 0 s,
    :data:`SIGN_SHIFT_STEP_S`, ... up to ``max_delay`` (and no more than 0.8 of
    the shorter phase's median duration), and the advance at which the two
    phases differ most (the largest ``|log ratio|``) decides: a slow analyser
    with a long sampling line (0.8 s delay and 0.4 s rise on 1.7 s
    inspirations) shows the inspired gas mostly in the middle of the
    expirations, and the unshifted phases read the sign the wrong way round.

    Returns ``(sign, ratio)``: ``sign`` is -1 when the negative-flow phases
    carry the larger forcing sine by more than :data:`SIGN_RATIO`, and
    ``ratio`` is that amplitude ratio (negative / positive phases) at the
    deciding advance. ``sums``: the running sums of the finite ``f`` and of
    their count (:func:`~istlung.analysis._flow_kernels.running_sums`; an
    empty count when every sample is finite), when known.
    """
    breaths = _phase_arrays(t, q) if breaths is None else breaths
    if len(breaths) < 6:
        return 1, float("nan")
    i0, i1, i2 = (np.ascontiguousarray(x, dtype=np.int64) for x in _columns(breaths))
    tc = np.ascontiguousarray(t, dtype=float)
    k_max, k_step = sign_shifts(tc, i0, i1, i2, max_delay)
    # running sums of the finite samples and their count, then per phase sign the
    # sine's amplitude in the means of the same phases at every advance (compiled)
    cf, cn = running_sums(np.ascontiguousarray(f, dtype=float)) if sums is None else sums
    best_ratio = float(sign_contrast(tc, cf, cn, i0, i1, i2, k_max, k_step, float(omega)))
    if not math.isfinite(best_ratio):
        return 1, float("nan")
    return (-1 if best_ratio > SIGN_RATIO else 1), best_ratio


def _unit_hint(vt: float) -> str:
    lo, hi = VT_RANGE
    for unit, scale in _FLOW_UNITS.items():
        if lo <= vt * scale <= hi:
            return (f": the flow is probably in {unit}, not L/s (tidal volume "
                    f"{vt * scale:.3g} L); give the flow unit (--flow-unit {unit} / "
                    f"flow_unit='{unit}')")
    if lo <= vt * 1000.0 <= hi:
        return (f": the flow is probably in L/s but was read as mL/s (tidal volume "
                f"{vt * 1000:.3g} L); give the flow unit (--flow-unit L/s)")
    if lo <= vt * 60.0 <= hi:
        return (f": the flow is probably in L/s but was read as L/min (tidal volume "
                f"{vt * 60:.3g} L); give the flow unit (--flow-unit L/s)")
    return ": check the flow column and its unit"


def check_flow_scale(t, q, breaths=None, cv=None) -> float:
    """Median inspired volume [L]; refuse one outside :data:`VT_RANGE` naming the unit.

    ``cv`` is the flow's running integral [L] (:func:`_integrate`) when known.
    """
    breaths = _phase_arrays(t, q) if breaths is None else breaths
    if len(breaths) < 2:
        raise IstlungError("no breaths detected in the flow: a breath needs the flow to "
                           "change sign, with each phase lasting at least 0.2 s")
    cv = _integrate(t, q) if cv is None else cv
    i0, i1, _ = _columns(breaths)
    vt = float(median_difference(np.ascontiguousarray(cv, dtype=float),
                                 np.ascontiguousarray(i1), np.ascontiguousarray(i0)))
    lo, hi = VT_RANGE
    if not (lo <= vt <= hi):
        raise IstlungError(f"the flow implies a tidal volume of {vt:.3g} L, outside the "
                           f"physiological {lo:g}-{hi:g} L{_unit_hint(vt)}")
    return vt


# --------------------------------------------------------------------------- analyser


def _sample_interval(t: np.ndarray, given) -> float:
    """The sample interval [s] of :func:`estimate_response`: ``given``, else the
    median of ``t``'s; refused unless finite and > 0."""
    dt = _median_dt(t) if given is None else float(given)
    if not (math.isfinite(dt) and dt > 0.0):
        raise IstlungError(
            f"sample_interval = {given!r} is invalid: must be a finite number of seconds > 0"
            if given is not None else
            f"the time axis has a median sample interval of {dt:g} s: it must be finite and "
            "strictly increasing")
    return dt


def _step_windows(t, q, breaths, max_delay: float, n_max: int = 60, vol=None,
                  with_located: bool = False):
    """Step times, spreads and inspiratory durations of up to ``n_max`` usable
    inspirations spread over the recording [s].

    Where the flow jumps (a square inspiratory flow: the largest rise between
    two samples before the peak is more than half the peak inspiratory flow),
    the gas changed somewhere in that sample interval. The volume ``vol``
    (a spirometer integrates the flow between the samples) places the switch
    inside it: with the flow ``q[k-1]`` before and ``q[k]`` after,
    ``t_k - (dV - q[k-1] dt) / (q[k] - q[k-1])``. A volume integrated from
    the samples themselves (the trapezoid or a rectangle rule) holds no such
    information: the step is then placed at the middle of the interval and
    spread over it
    (:func:`_step_response`). Where the flow rises smoothly the step time
    (spread 0) is where the flow leaves zero: the kink of a hinge fitted by
    least squares to the samples around it, a straight line through zero
    before (the end of the expiration, or a pause) and a parabola through
    zero after, with the samples chosen by time, not by value, so that
    flowmeter noise does not bias the choice (exactly zero samples, a
    deadband's, are left out).
    """
    i0, i1 = breaths["i_insp"].to_numpy(), breaths["i_exp"].to_numpy()
    # the breaths of the checks know whether the flow was finite
    known = isinstance(breaths, _TableView) and breaths.finite
    qz = q if known or kern.all_finite(q) else np.where(np.isfinite(q), q, 0.0)

    has_vol = vol is not None and vol.shape == t.shape
    v = np.ascontiguousarray(vol if has_vol else t, dtype=float)
    # the inspirations' ends (the flow's zero crossings), the selection and the
    # step times in one compiled pass
    t0, spread, ti_n, located = kern.usable_steps(
        np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(qz, dtype=float), v,
        has_vol, np.ascontiguousarray(i0, dtype=np.int64),
        np.ascontiguousarray(i1, dtype=np.int64), float(max_delay), int(n_max))
    if with_located:
        return t0, spread, ti_n, located
    return t0, spread, ti_n


def _step_response(x: np.ndarray, tau: float, width) -> np.ndarray:
    """First-order response (time constant ``tau``) to a unit step whose time is
    spread uniformly over ``width`` centred on ``x = 0`` (per row of ``x``).

    A sampled recording cannot place an abrupt step inside a sample interval,
    and an analyser (or a delay interpolated between samples) shows a step
    that fell between two samples as an intermediate value: the spread step
    fits both. For ``tau = 0`` it is a ramp of that width; for ``width = 0``
    the plain exponential approach.
    """
    w = np.asarray(width, dtype=float).reshape(-1, 1)
    h = 0.5 * w
    z = np.maximum(x + h, 0.0)           # time since the spread step began
    wz = np.where(w > 0.0, w, 1.0)
    if tau <= 0.0:
        return np.where(w > 0.0, np.minimum(z / wz, 1.0), (x >= 0.0).astype(float))
    e = np.exp(-z / tau)
    # inside the spread: (z - tau (1 - e)) / w; after it: 1 - (tau / w) e expm1(w / tau);
    # no spread: 1 - e
    grow = np.where(w > 0.0, (tau / wz) * np.expm1(np.minimum(w / tau, 50.0)), 1.0)
    after = 1.0 - grow * e
    inside = (z - tau * (1.0 - e)) / wz
    return np.where((w > 0.0) & (z < w), inside, after)


class _StepSums:
    """The windows of the step fit and their suffix sums (compiled kernels' inputs)."""

    def __init__(self, r, m, rc, yp, width, n, srr, syy):
        self.arrays = (r, m, rc, yp, width, n, srr, syy)
        self.args = self.arrays + tuple(kern.static_sums(r, m, rc, yp))
        self.total = float(syy.sum())

    def subset(self, rows: np.ndarray) -> _StepSums:
        return _StepSums(*(np.ascontiguousarray(a[rows]) for a in self.arrays))

    def table(self, d_grid, tau_grid) -> np.ndarray:
        """Summed residual, rows: delays [s], columns: time constants [s]."""
        return kern.rss_table(*self.args, np.asarray(d_grid, dtype=float),
                                   np.asarray(tau_grid, dtype=float))

    def rows(self, d_grid, tau: float) -> np.ndarray:
        """Residual of every breath (rows) at every delay (columns)."""
        return kern.rss_rows(*self.args, np.asarray(d_grid, dtype=float), float(tau))


def _step_sums(t, f, t0, width, ti_n, pre: float, shift: float, dt: float) -> _StepSums:
    """The step fit's windows: one fixed window per breath for every candidate
    (so that residuals compare), from ``pre`` before ``t0 + shift`` (the step
    as the analyser shows it, at the delay ``shift``) to the end of the
    inspiration (where expired gas could reach the analyser at the shortest
    delay); per breath the levels before and after the step drift with the
    forcing sine, so a constant and a slope are projected out.

    Raises
    ------
    IstlungError
        Fewer than 3 windows without gaps.
    """
    end = np.maximum(ti_n, shift + 3 * dt)
    k0 = np.searchsorted(t, t0 + shift)
    n_pre = int(math.ceil(pre / dt)) + 1
    n_post = int(math.ceil(float((end - shift).max()) / dt)) + 1
    rows, r, m, rc, yp, n, srr, syy = kern.step_windows(
        np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(f, dtype=float),
        k0.astype(np.int64), np.ascontiguousarray(t0, dtype=float),
        np.ascontiguousarray(end, dtype=float), float(shift - pre), n_pre, n_post)
    if rows.size < 3:
        raise IstlungError("cannot estimate the analyser delay: fewer than 3 inspirations "
                           "without gaps")
    width = np.ascontiguousarray(np.asarray(width, dtype=float)[rows])
    return _StepSums(r, m, rc, yp, width, n, srr, syy)


#: The step fit is skipped (no delay, no response) when the concentration
#: bends, in the two sample intervals before and the two after every step,
#: by at most this fraction of the step (summed squares; the step between
#: the samples around the flow's reversal: a first-order response of a fifth
#: of a sample interval bends 7 times as much, a delay of one sample moves
#: the whole step; :func:`~istlung.analysis._conditioning_kernels.steps_at_samples`).
NO_RESPONSE_BEND = 1e-3


def _residual_at_zero(t, f, t0, width, ti_n, pre: float, dt: float) -> float:
    """The relative residual of the step fit (:func:`_step_sums`) at no delay
    and no response."""
    rss, total = kern.residual_at_zero(
        np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(f, dtype=float),
        np.ascontiguousarray(t0, dtype=float), np.ascontiguousarray(width, dtype=float),
        np.ascontiguousarray(ti_n, dtype=float), float(pre), float(dt))
    return float(rss / max(total, 1e-300))


#: Breaths the coarse grid of the step fit uses at most (the fine grid and the
#: simplex use all).
COARSE_ROWS = 20


def _fit_steps(sums: _StepSums, dt: float, d_max: float, delay, response_time,
               max_response: float) -> tuple[float, float, float]:
    """Least-squares ``(d, tau)`` of the step fit: a coarse grid (on at most
    :data:`COARSE_ROWS` breaths), a fine grid around its best pair, then a
    simplex search in ``(d, log tau)``."""
    def search(d_grid, tau_grid):
        tab = sums.table(d_grid, tau_grid)
        kd, kt = np.unravel_index(int(np.argmin(tab)), tab.shape)
        return tab, kd, kt

    tau_all = np.concatenate(([0.0], np.geomspace(0.01, max_response, 24)))
    taus = tau_all[::3] if response_time is None else np.array([float(response_time)])
    d_coarse = (np.arange(0.0, d_max + 1e-9, max(0.05, dt)) if delay is None
                else np.array([float(delay)]))
    # the coarse grid on at most COARSE_ROWS breaths spread over the recording
    n_rows = sums.arrays[0].shape[0]
    coarse = sums if n_rows <= COARSE_ROWS else sums.subset(
        np.unique(np.linspace(0, n_rows - 1, COARSE_ROWS).round().astype(int)))
    tab = coarse.table(d_coarse, taus)
    kd, kt = np.unravel_index(int(np.argmin(tab)), tab.shape)
    d_fine = d_coarse
    if delay is None:
        lo, hi = max(0.0, d_coarse[kd] - 0.05), min(d_max, d_coarse[kd] + 0.05)
        d_fine = np.linspace(lo, hi, 11)
    tau_fine = taus
    if response_time is None:
        j = int(np.searchsorted(tau_all, taus[kt]))
        tau_fine = tau_all[max(0, j - 2):j + 3]
    tab, kd, kt = search(d_fine, tau_fine)
    d_best, tau_best, best = float(d_fine[kd]), float(tau_fine[kt]), float(tab[kd, kt])
    free_d, free_tau = delay is None, response_time is None and tau_best > 0.0
    if free_d or free_tau:
        x0 = ([d_best] if free_d else []) + ([math.log(tau_best)] if free_tau else [])
        steps = ([max(dt, 0.01)] if free_d else []) + ([0.2] if free_tau else [])
        cfg = np.array([free_d, free_tau, d_best, tau_best, d_max, max_response, 0.0, 0.0],
                       dtype=float)
        x, fx = kern.nelder_mead(np.array(x0, dtype=float), np.array(steps, dtype=float),
                                      cfg, 1e-4, 120, *sums.args)
        if fx <= best:
            best = float(fx)
            if free_d:
                d_best = float(x[0])
            if free_tau:
                tau_best = float(math.exp(x[-1]))
    return d_best, tau_best, best


#: A breath whose own best delay is further than this many robust standard
#: deviations (1.4826 median absolute deviations) from the median is refitted
#: without.
STEP_OUTLIER_SD = 3.5


def _consistent_steps(sums: _StepSums, d: float, tau: float,
                      dt: float) -> np.ndarray | None:
    """Rows whose own best delay (each breath fitted alone, ``tau`` fixed)
    agrees with the others, or None when all do.

    The spread allowed is :data:`STEP_OUTLIER_SD` robust standard deviations,
    and never less than half a sample interval (a step time is only
    resolved to about that). A breath whose step is small (twice per forcing
    period the inspired and the expired concentration are nearly equal) has
    a poorly resolved step time and may be left out too; it weighs little in
    the fit anyway.
    """
    n_rows = sums.arrays[0].shape[0]
    if n_rows < 8:
        return None
    step = min(0.25 * dt, 0.005)
    grid = np.arange(max(0.0, d - 0.25), d + 0.25 + 0.5 * step, step)
    if grid.size < 3:
        return None
    res = sums.rows(grid, tau)
    k = np.clip(np.argmin(res, axis=1), 1, grid.size - 2)
    ii = np.arange(n_rows)
    a, b, c = res[ii, k - 1], res[ii, k], res[ii, k + 1]
    den = a - 2.0 * b + c
    off = np.where(den > 0.0, 0.5 * (a - c) / np.where(den > 0.0, den, 1.0), 0.0)
    own = grid[k] + np.clip(off, -1.0, 1.0) * step
    med = float(np.median(own))
    mad = 1.4826 * float(np.median(np.abs(own - med)))
    keep = np.abs(own - med) <= max(STEP_OUTLIER_SD * mad, 0.5 * dt)
    if keep.all() or keep.sum() < max(3, n_rows // 2):
        return None
    return np.flatnonzero(keep)


def _fit_analyser(t, f, t0, width, ti_n, pre: float, dt: float, d_max: float, delay,
                  response_time, max_response: float):
    """The step fit of :func:`estimate_analyser` for given step times: the
    fit, the fit again with the windows after a delayed step, and the fit
    without outlier breaths. Returns ``(d, tau, rss, sums)``."""
    sums = _step_sums(t, f, t0, width, ti_n, pre, 0.0, dt)
    d_best, tau_best, fx = _fit_steps(sums, dt, d_max, delay, response_time, max_response)
    if d_best > dt:
        # the expired gas before a delayed step is a curve (the end of the
        # alveolar plateau), not the straight line of the fit: look only
        # ``pre`` before the step the analyser shows, and fit again
        sums = _step_sums(t, f, t0, width, ti_n, pre, d_best, dt)
        d_best, tau_best, fx = _fit_steps(sums, dt, d_max, delay, response_time,
                                          max_response)
    # a breath whose flow-timed step is off (noise that moved the flow's
    # zero crossing, a misread breath) pulls the joint fit: refit without the
    # breaths whose own best delay is an outlier
    keep = _consistent_steps(sums, d_best, tau_best, dt)
    if keep is not None:
        sums = sums.subset(keep)
        d_best, tau_best, fx = _fit_steps(sums, dt, d_max, delay, response_time,
                                          max_response)
    return d_best, tau_best, fx, sums


@dataclass(frozen=True)
class AnalyserResponse:
    """The analyser's delay and response as estimated from the inspiratory steps.

    Attributes
    ----------
    delay : float, [s]
        Transport delay.
    time_constants : tuple of float, [s]
        One first-order time constant, or two (largest first) for an analyser
        that responds as two first-order stages in series (``(0.0,)``: no
        resolved response).
    rel_rss : float
        Residual of the step fit over the total variance of its windows.
    """

    delay: float
    time_constants: tuple
    rel_rss: float

    @property
    def rise_time(self) -> float:
        """10-90 % rise time of the response [s] (0 when there is none)."""
        return rise_time_10_90(self.time_constants)


#: The second pole of the analyser response is kept only when it lowers the
#: step fit's residual to at most this fraction of the first-order one, and
#: is resolved (at least half a sample interval).
TWO_POLE_GAIN = 0.9

#: A second pole is looked for only when the first-order time constant spans
#: at least this many sample intervals (a faster response shows no shape).
TWO_POLE_MIN_SAMPLES = 2.0

#: An estimate of the analyser whose step fit leaves more than this fraction of
#: the windows' variance is not used (a warning says so): the steps are lost in
#: noise (clean recordings leave 0.01-0.1 %, an analyser noise of 0.002 about 20 %,
#: one larger than the forcing sine 99 %).
MAX_STEP_FIT_RESIDUAL = 0.5

#: Breaths the two-pole search uses at most (spread over the recording).
TWO_POLE_ROWS = 20


def _fit_two_pole(sums: _StepSums, dt: float, d_max: float, delay, d1: float, tau1: float,
                  max_response: float):
    """Least-squares two-pole analyser ``(d, ta, tb, rss)`` (``ta >= tb``) from
    the first-order fit ``(d1, tau1)``: a simplex search in
    ``(d, log ta, tb / ta)`` started from the same delay and a summed time
    constant equal to ``tau1``; None when it fails."""
    free_d = delay is None
    kappa0 = 0.7
    x0 = ([d1] if free_d else []) + [math.log(tau1 / (1.0 + kappa0)), kappa0]
    steps = ([max(dt, 0.01)] if free_d else []) + [0.2, 0.25]
    cfg = np.array([free_d, 1.0, d1, tau1, d_max, max_response, 1.0, 0.0], dtype=float)
    # the search on at most TWO_POLE_ROWS breaths spread over the recording,
    # its result judged on all of them
    n_rows = sums.arrays[0].shape[0]
    few = sums if n_rows <= TWO_POLE_ROWS else sums.subset(
        np.unique(np.linspace(0, n_rows - 1, TWO_POLE_ROWS).round().astype(int)))
    x, fx = kern.nelder_mead(np.array(x0, dtype=float), np.array(steps, dtype=float),
                                  cfg, 1e-3, 200, *few.args)
    if not math.isfinite(fx):
        return None
    d = float(x[0]) if free_d else d1
    ta = math.exp(x[-2])
    tb = float(x[-1]) * ta
    return d, ta, tb, float(kern.rss_two(*sums.args, d, ta, tb))


def analyser_time_constants(info: dict) -> tuple:
    """The analyser time constants [s] that :func:`condition` found or was
    given, from its ``info`` (``response_time_s``, and ``response_time_2_s``
    for a second stage): one or two values, largest first, or ``(0.0,)``."""
    taus = tuple(float(info.get(k, 0.0)) for k in ("response_time_s", "response_time_2_s"))
    return tuple(x for x in taus if x > 0.0) or (0.0,)


def rise_time_10_90(time_constants) -> float:
    """10-90 % rise time [s] of first-order stages in series with the given
    time constants [s] (``ln 9`` times the time constant for one stage)."""
    taus = [float(x) for x in time_constants if x > 0.0]
    if not taus:
        return 0.0
    if len(taus) == 1:
        return taus[0] * math.log(9.0)
    ta, tb = max(taus), min(taus)

    def step(x, level):
        if ta - tb <= 1e-5 * ta:
            return 1.0 - (1.0 + x / ta) * math.exp(-x / ta) - level
        return 1.0 - (ta * math.exp(-x / ta) - tb * math.exp(-x / tb)) / (ta - tb) - level

    top = 50.0 * (ta + tb)
    return float(brentq(step, 0.0, top, args=(0.9,)) - brentq(step, 0.0, top, args=(0.1,)))


def _fit_delay_two(t, f, t0, width, ti_n, pre, dt, d_max, delay, taus: tuple, max_response):
    """The delay for a known response of two stages ``taus`` [s]: the
    first-order fit at their summed time constant, then a simplex search of
    the delay with both stages. Returns ``(d, taus, rss, sums)``."""
    d, _, fx, sums = _fit_analyser(t, f, t0, width, ti_n, pre, dt, d_max, delay, sum(taus),
                                   max_response)
    if delay is not None:
        return d, taus, float(kern.rss_two(*sums.args, d, *taus)), sums
    ta, tb = max(taus), min(taus)
    cfg = np.array([1.0, 0.0, d, ta, d_max, max_response, 1.0, tb], dtype=float)
    x, fx = kern.nelder_mead(np.array([d]), np.array([max(dt, 0.01)]), cfg, 1e-4, 100,
                                  *sums.args)
    return float(x[0]), (ta, tb), float(fx), sums


def _fit_response(t, f, t0, width, ti_n, pre: float, dt: float, d_max: float, delay,
                  response_time, max_response: float, poles):
    """The first-order step fit (:func:`_fit_analyser`) for given step times,
    and the two-pole one from it where ``poles`` allows and the data show a
    second pole. Returns ``(d, time_constants, rss, sums)``."""
    if isinstance(response_time, tuple):
        return _fit_delay_two(t, f, t0, width, ti_n, pre, dt, d_max, delay, response_time,
                              max_response)
    d, tau, fx, sums = _fit_analyser(t, f, t0, width, ti_n, pre, dt, d_max, delay,
                                     response_time, max_response)
    if poles == 1 or response_time is not None or tau < TWO_POLE_MIN_SAMPLES * dt:
        return d, (tau,), fx, sums
    two = _fit_two_pole(sums, dt, d_max, delay, d, tau, max_response)
    if two is not None and (poles == 2 or (two[3] <= TWO_POLE_GAIN * fx
                                           and two[2] >= 0.5 * dt)):
        return two[0], (two[1], two[2]), two[3], sums
    return d, (tau,), fx, sums


def estimate_analyser(recording: Recording, *, delay: float | None = None,
                      response_time: float | None = None,
                      max_delay: float = MAX_DELAY_S,
                      max_response: float = MAX_RESPONSE_S,
                      breaths=None, sample_interval: float | None = None
                      ) -> tuple[float, float, float]:
    """Estimate the analyser transport delay and first-order response time.

    The first-order case of :func:`estimate_response` (which see), as
    ``(delay, response_time, rel_rss)``: ``delay`` [s], ``response_time``
    (first-order time constant) [s] and the relative residual of the step
    fit (residual over the total variance of the windows; small when the
    steps are clean).
    """
    est = estimate_response(recording, delay=delay, response_time=response_time,
                            max_delay=max_delay, max_response=max_response, breaths=breaths,
                            sample_interval=sample_interval, poles=1)
    return est.delay, est.time_constants[0], est.rel_rss


def estimate_response(recording: Recording, *, delay: float | None = None,
                      response_time: float | None = None,
                      max_delay: float = MAX_DELAY_S,
                      max_response: float = MAX_RESPONSE_S,
                      breaths=None, sample_interval: float | None = None,
                      poles="auto") -> AnalyserResponse:
    """Estimate the analyser transport delay and response (one or two poles).

    At the start of each inspiration the gas at the mouth changes from
    expired to inspired: a step at the flow's zero crossing ``t0``
    (:func:`_step_windows`: from the volume where the flow jumps, from a
    hinge fitted to the flow where it rises smoothly). The analyser shows it
    as ``a + c t + b (1 - exp(-(t - t0 - d) / tau))`` after the delay ``d``
    (``a + c t`` before it; the slope follows the forcing sine). The
    estimate minimises the squared residual of that shape at the recorded
    samples, with ``a``, ``b`` and ``c`` free for every breath, over up to
    60 inspirations spread over the recording: a coarse grid of ``d`` and
    ``tau``, then a fine one around the best pair, polished by a simplex
    search (:func:`_fit_steps`). Evaluating the shape at the samples (not
    interpolating between them) keeps a step that falls between two samples
    of a 10 Hz recording from looking like a slow analyser. A delay above a
    sample interval is fitted again with the windows starting before the
    step as the analyser shows it, and breaths whose own best delay is an
    outlier are left out of a last fit (:func:`_consistent_steps`). Steps
    that the volume located inside their sample interval are fitted sharp
    and, again, spread over the interval; the sharp fit is kept only when
    its residual is at most :data:`SHARP_STEP_GAIN` of the spread one's.
    When both are estimated and the steps show no analyser response at all
    (the concentration changes between the samples around every step and
    bends nowhere near it, :data:`NO_RESPONSE_BEND`), the fit is skipped:
    no delay, no response, and the residual at those.

    Many analysers respond as more than one stage (a sampling line that
    disperses the gas, then a sensor): their step response starts with a
    horizontal tangent, which one exponential times late. When the
    first-order time constant spans :data:`TWO_POLE_MIN_SAMPLES` sample
    intervals or more, the same windows are fitted by two first-order stages
    in series, ``1 - (ta exp(-x / ta) - tb exp(-x / tb)) / (ta - tb)``
    (``1 - (1 + x / ta) exp(-x / ta)`` for equal ones), by a simplex search
    in ``(d, log ta, tb / ta)`` (:func:`_fit_two_pole`); the second pole is
    kept when it lowers the residual to :data:`TWO_POLE_GAIN` of the
    first-order one or less and is resolved (at least half a sample
    interval).

    Parameters
    ----------
    recording : Recording
        Flow positive on inspiration [L/s], concentration [fraction].
    delay, response_time : float, optional, [s]
        Known values: only the other one is estimated (a known response time
        is one first-order stage, or a tuple of two stages' time constants).
    max_delay, max_response : float, [s]
        Search ranges.
    breaths : DataFrame, optional
        The recording's breaths (:func:`~istlung.analysis.breaths.detect_breaths`),
        when already detected.
    sample_interval : float, optional, [s]
        The median sample interval, when already known.
    poles : {"auto", 1, 2}
        ``"auto"``: a second pole where the data show it (above); 1: first
        order only; 2: always two poles (where a response is resolved).

    Returns
    -------
    AnalyserResponse
        ``delay`` [s], ``time_constants`` [s] (one or two, largest first) and
        the relative residual of the step fit (residual over the total
        variance of the windows; small when the steps are clean).

    Raises
    ------
    IstlungError
        Fewer than 3 usable inspirations, or ``poles`` not one of those allowed.
    """
    if poles not in ("auto", 1, 2):
        raise IstlungError(f"poles = {poles!r} is invalid: allowed are 'auto', 1 and 2")
    t = np.asarray(recording.time_s, dtype=float)
    q = np.asarray(recording.flow_l_s, dtype=float)
    f = np.asarray(recording.fn2o, dtype=float)
    breaths = _phases(t, q) if breaths is None else breaths
    if len(breaths) < 3:
        raise IstlungError("cannot estimate the analyser delay: fewer than 3 complete breaths")
    dt = _sample_interval(t, sample_interval)
    t_insp = float(median_difference(np.ascontiguousarray(t),
                                     *(np.ascontiguousarray(breaths[c].to_numpy(), dtype=np.int64)
                                       for c in ("i_exp", "i_insp"))))
    d_max = min(max_delay, 0.8 * t_insp) if delay is None else float(delay)
    vol = np.asarray(recording.volume_l, dtype=float)
    vol = vol if vol.shape == t.shape else None
    t0, width, ti_n, located = _step_windows(t, q, breaths, d_max, vol=vol,
                                             with_located=True)
    if t0.size < 3:
        raise IstlungError("cannot estimate the analyser delay: fewer than 3 complete "
                           "inspirations")
    pre = min(0.3, 0.4 * t_insp)
    if delay is None and response_time is None and kern.steps_at_samples(
            np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(f, dtype=float), t0,
            width, dt, NO_RESPONSE_BEND):
        # no analyser response to fit: the steps are where the flow reverses
        return AnalyserResponse(0.0, (0.0,), _residual_at_zero(t, f, t0, width, ti_n, pre, dt))
    args = (pre, dt, d_max, delay, response_time, max_response, poles)
    d_best, taus, fx, sums = _fit_response(t, f, t0, width, ti_n, *args)
    if located.any():
        # a switch the volume located is a sharp step for an analyser that
        # responds continuously; a concentration that passes from one sample
        # to the next by interpolation (a delay or a response applied to the
        # samples, as a simulation at the export rate does) shows it spread
        # over the sample interval. The two fit alike but for the step's
        # timing; the sharp step is kept only when it fits clearly better
        k = np.clip(np.searchsorted(t, t0), 1, t.size - 1)   # the interval's end
        mid = np.where(located, 0.5 * (t[k - 1] + t[k]), t0)
        spread = np.where(located, t[k] - t[k - 1], width)
        alt = _fit_response(t, f, mid, spread, ti_n + (t0 - mid), *args)
        if fx / max(sums.total, 1e-300) > SHARP_STEP_GAIN * alt[2] / max(alt[3].total, 1e-300):
            d_best, taus, fx, sums = alt
    rel = fx / max(sums.total, 1e-300)
    # below about half a sample interval a response is not resolved
    if response_time is None:
        taus = tuple(x for x in taus if x >= 0.5 * dt) or (0.0,)
    if d_best < 0.25 * dt and delay is None:
        d_best = 0.0
    return AnalyserResponse(max(d_best, 0.0), taus, float(rel))


def deconvolve(t: np.ndarray, f: np.ndarray, tau: float) -> np.ndarray:
    """Undo a first-order analyser response of time constant ``tau`` [s].

    The exact inverse of the sampled first-order lag
    ``y[n] = a y[n-1] + (1 - a) x[n]``, ``a = exp(-dt / tau)``:
    ``x[n] = y[n] + a / (1 - a) (y[n] - y[n-1])``, which tends to
    ``F + tau dF/dt`` for ``dt << tau``. For an analyser that responds
    continuously, ``x[n]`` is its input averaged over the interval before
    ``t_n`` (weighted by ``exp(-(t_n - s) / tau)``), whose centre lies
    :func:`deconvolution_lag` before ``t_n``; :func:`condition` advances the
    result by that lag. It looks only backwards, so the last sample of an
    expiration never borrows gas from the next inspiration. The first sample
    and gaps stay as they are.
    """
    if tau <= 0.0:
        return f
    return kern.deconvolve(np.ascontiguousarray(t, dtype=float),
                              np.ascontiguousarray(f, dtype=float), float(tau))


def deconvolution_lag(dt: float, tau: float) -> float:
    """Lag [s] of the deconvolved concentration behind the analyser input.

    The deconvolved sample ``x[n]`` (:func:`deconvolve`) is the input
    averaged over ``(t_n - dt, t_n]`` with the weight
    ``exp(-(t_n - s) / tau)``; the centre of that weight lies
    ``tau - dt a / (1 - a)`` before ``t_n`` (``a = exp(-dt / tau)``): half a
    sample interval for ``dt << tau`` (20 ms at 25 Hz), 0 for ``tau = 0``.
    """
    if tau <= 0.0 or dt <= 0.0:
        return 0.0
    a = math.exp(-dt / tau)
    return float(max(tau - dt * a / (1.0 - a), 0.0))


# --------------------------------------------------------------------------- balance


def _expiratory_asymptote(t, q, breaths) -> float:
    """Flow that passive expirations decay towards [L/s] (median over breaths).

    Each expiration's last 60 % is fitted by ``c + a exp(-g (t - t_e))`` with a
    rate ``g`` common to all breaths (grid search); ``c`` is the asymptote.
    """
    _, i1, i2 = _columns(breaths)
    n = i2 - i1
    lo = i1 + (0.4 * n).astype(np.int64)
    sel = np.flatnonzero((i2 - lo) >= 5)
    if sel.size < 3:
        return float("nan")
    sel = sel[np.linspace(0, sel.size - 1, min(sel.size, 150)).round().astype(int)]
    segs = [(t[lo[k]:i2[k]] - t[lo[k]], q[lo[k]:i2[k]]) for k in sel]

    def fit(g: float) -> tuple[float, float]:
        tot, cs = 0.0, []
        for tt, y in segs:
            x = np.column_stack((np.ones_like(tt), np.exp(-g * tt)))
            coef, *_ = np.linalg.lstsq(x, y, rcond=None)
            r = y - x @ coef
            tot += float(r @ r)
            cs.append(coef[0])
        return tot, float(np.median(cs))

    grid = np.geomspace(0.1, 10.0, 30)
    k = int(np.argmin([fit(g)[0] for g in grid]))
    lo_g, hi_g = np.log(grid[max(k - 1, 0)]), np.log(grid[min(k + 1, grid.size - 1)])
    sol = minimize_scalar(lambda lg: fit(math.exp(lg))[0], bounds=(lo_g, hi_g),
                          method="bounded", options=dict(xatol=1e-4))
    return fit(math.exp(sol.x))[1]


def _volumes(t, q, vol, breaths, finite: bool = False):
    """Inspired and expired volume [L] and duration [s] of each breath.

    The same volumes as :func:`~istlung.analysis.breaths.breath_table` with the
    volume signal (the volume at a crossing is the extreme of its two
    neighbours), computed at the breath boundaries only. ``finite``: ``q`` and
    ``vol`` are known to be finite everywhere (no breath is then looked over
    for gaps).
    """
    i0, i1, i2 = (np.ascontiguousarray(x, dtype=np.int64) for x in _columns(breaths))
    q = np.ascontiguousarray(q, dtype=float)
    qz = q if finite or np.isfinite(q).all() else np.where(np.isfinite(q), q, 0.0)
    vi, ve, dur = breath_volumes(np.ascontiguousarray(t, dtype=float), qz,
                                 np.ascontiguousarray(vol, dtype=float), i0, i1, i2)
    if not finite:
        bad = kern.bad_in_ranges(np.ascontiguousarray(q, dtype=float),
                                    np.ascontiguousarray(vol, dtype=float),
                                    (i0 - 1).astype(np.int64), (i2 + 1).astype(np.int64))
        vi = np.where(bad, np.nan, vi)
        ve = np.where(bad, np.nan, ve)
    return vi, ve, dur


#: Breaths over which a drifting flow offset is averaged.
OFFSET_BREATHS = 15


def _offset_curve(t, breaths, vi_n, ve_n, dur, ok, mean_offset: float) -> np.ndarray:
    """Flow offset at every sample [L/s]: the breath-by-breath imbalance per second,
    averaged over :data:`OFFSET_BREATHS` breaths, so that an offset that drifts
    (a warming flowmeter) is followed; constant at the ends of the recording."""
    c = np.where(ok, (vi_n - ve_n) / np.where(dur > 0, dur, 1.0), np.nan)
    i0, _, i2 = _columns(breaths)
    mid = 0.5 * (t[i0] + t[i2])
    good = np.isfinite(c)
    if good.sum() < OFFSET_BREATHS:
        return np.full(t.shape, mean_offset)
    c, mid = c[good], mid[good]
    kernel = np.ones(OFFSET_BREATHS) / OFFSET_BREATHS
    pad = OFFSET_BREATHS // 2
    smooth = np.convolve(np.pad(c, pad, mode="edge"), kernel, mode="valid")
    return np.interp(t, mid, smooth)


def balance_flow(t, q, vol, notes: list, warnings: list, info: dict, breaths=None,
                 finite: bool = False):
    """Remove a flow offset or an expiratory leak so that whole breaths balance.

    Returns the corrected flow [L/s] and volume [L] (the same correction
    applied to both). ``breaths``: those of ``q`` when known
    (:func:`~istlung.analysis.breaths.detect_breaths`); ``finite``: ``q`` and
    ``vol`` are known to hold no NaN.
    """
    breaths = _phase_arrays(t, q) if breaths is None else breaths
    info["volume_balance_pct"] = float("nan")
    info["flow_offset_l_s"] = 0.0
    info["expiratory_gain"] = 1.0
    info["balance_correction"] = "none"
    if len(breaths) < 3:
        return q, vol
    vi_n, ve_n, dur = _volumes(t, q, vol, breaths, finite)
    ok = np.isfinite(vi_n) & np.isfinite(ve_n)
    vi, ve, total_t = float(vi_n[ok].sum()), float(ve_n[ok].sum()), float(dur[ok].sum())
    imbalance = (vi - ve) / vi if vi > 0 else float("nan")
    info["volume_balance_pct"] = 100.0 * imbalance
    if not math.isfinite(imbalance) or abs(imbalance) < BALANCE_TOLERANCE:
        info["volume_balance_corrected_pct"] = info["volume_balance_pct"]
        return q, vol
    offset = (vi - ve) / total_t
    asym = _expiratory_asymptote(t, q, breaths)
    info["expiratory_asymptote_l_s"] = asym
    dvol = np.diff(vol)
    # an offset makes expirations decay towards +offset, a leak towards 0
    if math.isfinite(asym) and abs(asym - offset) < abs(asym):
        curve = _offset_curve(t, breaths, vi_n, ve_n, dur, ok, offset)
        q = q - curve
        vol = vol - np.concatenate(([0.0], np.cumsum(0.5 * (curve[1:] + curve[:-1])
                                                     * np.diff(t))))
        info["flow_offset_l_s"] = offset
        info["flow_offset_range_l_s"] = [float(curve.min()), float(curve.max())]
        info["balance_correction"] = "offset"
        notes.append(f"inspired volume exceeded expired by {100 * imbalance:.1f} %; the "
                     f"expirations decay towards {asym:+.3g} L/s: removed a flow offset of "
                     f"{offset:+.3g} L/s")
    else:
        gain = vi / ve
        q = np.where(q < 0.0, q * gain, q)
        vol = np.concatenate(([vol[0]], vol[0] + np.cumsum(np.where(dvol < 0.0, gain * dvol,
                                                                    dvol))))
        info["expiratory_gain"] = gain
        info["balance_correction"] = "expiratory gain"
        notes.append(f"inspired volume exceeded expired by {100 * imbalance:.1f} % with "
                     "expirations decaying to zero flow (a leak or a gain error, not an "
                     f"offset): expiratory flow scaled by {gain:.4f}")
    if abs(imbalance) > 0.10:
        warnings.append(f"large volume imbalance ({100 * imbalance:.1f} % of the inspired "
                        "volume): check the flowmeter and for leaks")
    vi_n, ve_n, _ = _volumes(t, q, vol, breaths)
    ok = np.isfinite(vi_n) & np.isfinite(ve_n)
    info["volume_balance_corrected_pct"] = 100.0 * (1.0 - ve_n[ok].sum() / vi_n[ok].sum())
    return q, vol


# --------------------------------------------------------------------------- pipeline


def _number_or_auto(name: str, value, hi: float) -> float | None:
    if value is None:
        return None
    if isinstance(value, str):
        if value.strip().lower() == "auto":
            return None
        try:
            value = float(value)
        except ValueError:
            raise IstlungError(f"{name} = {value!r} is invalid: give seconds (>= 0) or "
                               "'auto'") from None
    v = float(value)
    if not (math.isfinite(v) and 0.0 <= v <= hi):
        raise IstlungError(f"{name} = {value!r} is invalid: must be 'auto' or a number of "
                           f"seconds in [0, {hi:g}]")
    return v


def _flow_results(t, q, f, vol, first: _FirstPass | None, scaled: bool):
    """:func:`~istlung.analysis._flow_kernels.flow_pass`'s ``(increasing, finite,
    integral, sums, running sums of f or None)`` for :func:`_correct_flow`: of
    the first pass when made (the running sums again when ``f`` was rescaled
    since), else of a pass made here (the running sums only when ``f`` has the
    samples' shape)."""
    if first is not None:
        inc, fin, cv, sums, fsums = first.flow
        if scaled:
            fsums = running_sums(np.ascontiguousarray(f, dtype=float))
        return inc, fin, cv, sums, fsums
    tc = np.ascontiguousarray(t, dtype=float)
    vc = np.ascontiguousarray(vol, dtype=float) if vol.shape == t.shape else tc
    fc = np.ascontiguousarray(f, dtype=float)
    with_f = fc.shape == t.shape
    inc, fin, cv, srr, srf, sff, cf, cn, _, _ = flow_pass(
        tc, np.ascontiguousarray(q, dtype=float), vc, vol.shape == t.shape,
        fc if with_f else tc, with_f)
    return inc, fin, cv, (srr, srf, sff), ((cf, cn) if with_f else None)


def _correct_flow(recording, t, q, f, vol, period: float, notes: list, warns: list,
                  info: dict, first: _FirstPass | None = None, scaled: bool = False):
    """Checks 3-5 and 6 of the module notes: inspiration sign, flow scale,
    volume column, volume balance. Returns the flow [L/s], the volume [L],
    the inspiration sign, the breaths of the returned flow (None when they
    must be detected again), the running sums of ``f`` (None when ``f``
    has not the samples' shape) and whether the flow and volume returned are
    those given. ``first``: the :func:`_first_pass` of the samples when made
    (``scaled``: ``f`` was rescaled since)."""
    tc = np.ascontiguousarray(t, dtype=float)
    qc = np.ascontiguousarray(q, dtype=float)
    _valid_shapes(tc, qc)
    has_vol = vol.shape == t.shape
    q_in, vol_in = q, vol
    # the time axis's and flow's checks, the flow's integral and the concentration's
    # running sums in one pass (independent chains of additions overlap)
    inc, fin, cv, sums, fsums = _flow_results(tc, qc, f, vol, first, scaled)
    breaths = _phase_arrays(tc, qc, (inc, fin))
    sign, ratio = check_sign(tc, qc, f, 2.0 * math.pi / period, breaths, sums=fsums)
    info["sign_ratio"] = ratio
    given = (_read_meta(recording).get("inspiration_sign") or {}).get("source") == "option"
    if sign < 0 and given:
        raise IstlungError(f"the negative-flow phases carry the inspired sine ({ratio:.2f} "
                           "times the amplitude of the positive phases), so inspiration "
                           "is negative in this flow although the inspiration sign was "
                           "given: give the other sign (--inspiration-sign)")
    if sign < 0:
        q, vol = -q, -vol
        warns.append(f"the expiratory (negative-flow) phases carry the inspired sine "
                     f"({ratio:.2f} times the amplitude of the positive phases): the "
                     "flow is inspiration-negative and was inverted")
        breaths = _phase_arrays(t, q)
        # the integral of the inverted flow (not the negated one: a zero's sign)
        cv, *sums = integrate_against(tc, np.ascontiguousarray(q, dtype=float),
                                      np.ascontiguousarray(vol, dtype=float) if has_vol
                                      else tc, has_vol)
    info["vt_l"] = check_flow_scale(t, q, breaths, cv)
    vol = _consistent_volume(t, vol, cv, notes, sums if has_vol else None)
    # a finite flow and volume have no gaps to look for: the volume kept passed the
    # increments' sums (NaN with a gap), the flow's integral is finite when its end is
    finite = breaths.finite and (math.isfinite(cv[-1]) if vol is cv
                                 else all(math.isfinite(x) for x in sums))
    q, vol = balance_flow(t, q, vol, notes, warns, info, breaths, finite)
    if info.get("balance_correction", "none") != "none":
        breaths = None   # the corrected flow crosses zero elsewhere: detect again
    return q, vol, sign, breaths, fsums, q is q_in and vol is vol_in


def _response_or_auto(value):
    """None ("auto"), one time constant [s], or a tuple of the stages' (two at most)."""
    if isinstance(value, (list, tuple, np.ndarray)):
        vals = tuple(_number_or_auto("response_time", v, 10.0) for v in value)
        if not 1 <= len(vals) <= 2 or None in vals:
            raise IstlungError(f"response_time = {value!r} is invalid: give 'auto', one time "
                               "constant or those of two stages in series [s]")
        return vals if len(vals) > 1 else vals[0]
    return _number_or_auto("response_time", value, 10.0)


def _delay_only(rec: Recording, taus: tuple, breaths, dt0: float):
    """The delay for a known two-stage response (:func:`estimate_response`)."""
    est = estimate_response(rec, response_time=taus, breaths=breaths, sample_interval=dt0)
    return est.delay, taus, est.rel_rss


def _analyser(rec: Recording, d_given, r_given, breaths, dt0: float, info: dict,
              notes: list, warns: list) -> tuple[float, tuple]:
    """The analyser delay [s] and time constants [s] of :func:`condition`:
    given, or estimated (:func:`estimate_response`), recorded in ``info``."""
    if isinstance(breaths, _Phases):
        # the estimate reads the breaths as the detect_breaths table (a view of the
        # arrays: building the DataFrame would take a fifth of a millisecond)
        breaths = _TableView(breaths)
    try:
        if isinstance(r_given, tuple):   # the stages of a known response
            d, taus, rel = (d_given, r_given, float("nan")) if d_given is not None else \
                _delay_only(rec, r_given, breaths, dt0)
        elif d_given is not None and r_given is not None:
            d, taus, rel = d_given, (r_given,), float("nan")
        else:
            est = estimate_response(rec, delay=d_given, response_time=r_given,
                                    breaths=breaths, sample_interval=dt0)
            d, taus, rel = est.delay, est.time_constants, est.rel_rss
        if rel > MAX_STEP_FIT_RESIDUAL:
            raise IstlungError(f"the inspiratory steps are lost in noise: the step fit "
                               f"leaves {100 * rel:.0f} % of their variance; give the "
                               "analyser delay and response time if known")
    except IstlungError as exc:
        d = d_given or 0.0
        taus = r_given if isinstance(r_given, tuple) else (r_given or 0.0,)
        rel = float("nan")
        warns.append(f"analyser delay and response not estimated ({exc}); "
                     f"using delay {d:g} s, response time {taus[0]:g} s")
    taus = tuple(float(x) for x in taus if x >= MIN_RESPONSE_S)
    rise = rise_time_10_90(taus)
    info["delay_s"] = float(d)
    info["delay_source"] = "given" if d_given is not None else "estimated"
    info["response_time_s"] = taus[0] if taus else 0.0
    info["response_time_2_s"] = taus[1] if len(taus) > 1 else 0.0
    info["analyser_poles"] = len(taus)
    info["response_source"] = "given" if r_given is not None else "estimated"
    info["rise_time_10_90_s"] = rise
    info["step_fit_residual"] = rel
    if len(taus) > 1:
        notes.append(f"analyser response of two stages: time constants {taus[0]:.3f} s and "
                     f"{taus[1]:.3f} s (10-90 % rise {rise:.2f} s), both deconvolved")
    if sum(taus) > 0.5:
        warns.append(f"slow analyser: response time {sum(taus):.2f} s (10-90 % rise "
                     f"{rise:.2f} s); the correction amplifies noise")
    return float(d), taus


def condition(recording: Recording, period: float, *, delay="auto", response_time="auto",
              flow_correction: str = "auto") -> Conditioned:
    """Check and correct a recording for the IST analysis (see the module notes).

    Parameters
    ----------
    recording : Recording
        As read; flow [L/s] nominally positive on inspiration, concentration
        nominally a fraction.
    period : float, [s]
        Forcing period (for the inspiration-sign check).
    delay : float or "auto", [s]
        Analyser transport delay; ``"auto"`` estimates it.
    response_time : float, pair of float or "auto", [s]
        First-order analyser time constant, or the time constants of two
        first-order stages in series; ``"auto"`` estimates it (one stage or
        two, :func:`estimate_response`).
    flow_correction : {"auto", "none"}
        ``"auto"``: unit, sign and volume-balance checks and corrections;
        ``"none"``: the flow is used as it is (simulated or already
        conditioned data).

    Returns
    -------
    Conditioned

    Raises
    ------
    IstlungError
        A time axis, unit or flow scale that cannot be right, with the fix.
    """
    if flow_correction not in ("auto", "none"):
        raise IstlungError(f"flow_correction = {flow_correction!r} is invalid: allowed are "
                           "'auto' and 'none'")
    d_given = _number_or_auto("delay", delay, 10.0)
    r_given = _response_or_auto(response_time)
    notes: list[str] = []
    # what the reader had to guess (a unit from the values, a truncated line) is
    # for the user to check
    warns: list[str] = [f"reading: {w}" for w in _read_meta(recording).get("warnings", [])]
    info: dict = {}
    t = np.asarray(recording.time_s, dtype=float)
    q = np.asarray(recording.flow_l_s, dtype=float)
    f = np.asarray(recording.fn2o, dtype=float)
    vol = np.asarray(recording.volume_l, dtype=float)
    # the median interval feeds the analyser estimate and the deconvolution; when
    # neither runs it only gives the sampling rate checked here
    only_checked = (d_given is not None and r_given is not None
                    and max(np.atleast_1d(r_given)) < MIN_RESPONSE_S)
    n_dt = CHECK_INTERVALS if only_checked else 100_000
    # the checks' passes over the samples as one, before the first check
    first = _first_pass(t, q, f, vol, n_dt) if flow_correction == "auto" else None
    dt0 = _median_dt(t, n_dt, first)
    check_time_axis(t, dt0)
    f, fscale = check_concentration(recording, f, warns,
                                    first.stats if first is not None else None)
    info["concentration_scale"] = fscale
    sign, breaths, fsums, unchanged = 1, None, None, False
    if flow_correction == "auto":
        q, vol, sign, breaths, fsums, unchanged = _correct_flow(
            recording, t, q, f, vol, period, notes, warns, info, first, fscale != 1.0)
    info["inspiration_sign"] = sign
    rec = dataclasses.replace(recording, flow_l_s=q, fn2o=f, volume_l=vol, truth=None)
    d, taus = _analyser(rec, d_given, r_given, breaths, dt0, info, notes, warns)
    # the deconvolved sample n is the analyser input averaged over the interval
    # before t_n: it is advanced by that average's lag as well as by the delay
    lag = sum(deconvolution_lag(dt0, x) for x in taus)
    info["deconvolution_lag_s"] = float(lag)
    aligned = _advance(rec, t, f, float(d), float(d + lag))
    if taus:
        fd = f
        for x in taus:
            fd = deconvolve(t, fd, x)
        fd = _advance(rec, t, fd, float(d + lag), float(d + lag)).fn2o
        rec = dataclasses.replace(aligned, fn2o=fd,
                                  meta=dict(aligned.meta, delay_corrected_s=float(d + lag)))
    else:
        rec = aligned
    # the first pass's cumulative integrals are those of the returned samples when the
    # checks changed none of them (no flow or volume correction, no rescaling, no
    # analyser correction)
    same = unchanged and fscale == 1.0 and d + lag <= 0.0 and not taus
    return Conditioned(recording=rec, aligned=aligned, info=info, notes=notes, warnings=warns,
                       breaths=_reusable(breaths, float(d + lag)),
                       fn2o_sums=fsums if fscale == 1.0 else None,
                       cumulative=first.cumulative if same and first is not None else None)


def _reusable(breaths: _Phases | None, advanced: float) -> tuple | None:
    """The breaths of the checks as :attr:`Conditioned.breaths`: those of the
    returned flow, unless the concentration was advanced (``advanced`` [s] > 0
    drops the recording's end, and the default hysteresis then comes from
    fewer samples) or NaNs of the flow were read as zero flow."""
    if breaths is None or not breaths.finite or advanced > 0.0:
        return None
    return breaths.i_insp, breaths.i_exp, breaths.i_end, breaths.hysteresis


def _advance(rec: Recording, t: np.ndarray, f: np.ndarray, by: float,
             drop: float) -> Recording:
    """``rec`` with the concentration ``f`` advanced by ``by`` seconds
    (``F(t) <- f(t + by)``, linear interpolation) and the last ``drop``
    seconds, which the analyser never showed, dropped."""
    if drop <= 0.0:
        return dataclasses.replace(rec, fn2o=f)
    if drop >= t[-1] - t[0]:
        raise IstlungError(f"delay = {drop:g} s is invalid: longer than the recording "
                           f"({t[-1] - t[0]:g} s)")
    keep = int(np.searchsorted(t, t[-1] - drop, side="right"))
    fa = (kern.advance(np.ascontiguousarray(t, dtype=float),
                          np.ascontiguousarray(f, dtype=float), float(by), keep)
          if by > 0.0 else f[:keep])
    meta = dict(rec.meta or {}, delay_corrected_s=by) if by > 0.0 else rec.meta
    return dataclasses.replace(rec, time_s=t[:keep], flow_l_s=rec.flow_l_s[:keep],
                               volume_l=rec.volume_l[:keep], fn2o=fa, meta=meta)


def _consistent_volume(t, vol, vol_flow, notes, sums=None) -> np.ndarray:
    """Keep the recorded volume when it moves with the flow, else the flow's integral.

    ``sums``: the sums of ``dvol^2``, ``dvol dvol_flow`` and ``dvol_flow^2`` over the
    increments, when known (:func:`~istlung.analysis._flow_kernels.integrate_against`).
    """
    if vol.shape != t.shape:
        return vol_flow
    srr, srf, sff = (sums if sums is not None else kern.increment_products(
        np.ascontiguousarray(vol, dtype=float), np.ascontiguousarray(vol_flow, dtype=float)))
    den = float(sff)
    # a gap in the volume makes the sums NaN
    if not (math.isfinite(srr) and math.isfinite(srf)) or den <= 0.0:
        return vol_flow
    gain = float(srf) / den
    # squared residual of the recorded increments about gain times the flow's
    resid2 = max(float(srr) - 2.0 * gain * float(srf) + gain * gain * den, 0.0)
    if abs(gain - 1.0) > 0.05 or resid2 > 0.1 * den:
        notes.append(f"the volume column does not follow the integrated flow (it changes "
                     f"{gain:.3g} times as fast): the integrated flow was used instead")
        return vol_flow
    return vol
