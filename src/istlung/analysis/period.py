"""The forcing period of a recording, found from its inspired concentration.

A recording from another system may carry no forcing period. The inspired
gas is the forcing sine ``F_I(t) = mean + A sin(2 pi t / T)``, and the mouth
shows it during every inspiration, so ``T`` can be read from the data:

1. Breath phases are cut from the flow sign; each positive- and each
   negative-flow phase gives one point, the mean concentration of its
   middle 60 % at the phase's mid-time (the analyser response smears the
   phase edges; the mean of a phase averages the noise). A first scan of
   these series finds the sine; then the phase sign and the advance of the
   concentration (0 to :data:`~istlung.analysis.conditioning.MAX_DELAY_S`
   in steps of :data:`~istlung.analysis.conditioning.SIGN_SHIFT_STEP_S`,
   for the analyser's transport delay) whose series carries it largest
   give the inspired series (as
   :func:`~istlung.analysis.conditioning.check_sign` reads the sign), which
   also covers an expiration-positive flow.
2. A constant, a line and a sine are fitted by least squares to that series
   at every period of a grid (frequency steps of ``1 / (8 D)``, ``D`` the
   length of the recording) from :data:`MIN_PERIOD_S` (or
   :data:`MIN_BREATHS_PER_PERIOD` median breaths, if longer) to
   :data:`MAX_PERIOD_S` (or ``D / 2``: at least two whole periods); the
   best is refined by a one-dimensional minimisation of the residual.
3. The standard error of ``T`` is that of the nonlinear least-squares fit
   (the Jacobian of the constant, line, sine and frequency at the optimum,
   scaled by the residual variance).

Quality rule (:func:`estimate_period` raises :class:`IstlungError`, naming
``--period`` / ``period=``, unless all hold):

* the sine explains at least :data:`MIN_PERIOD_R2` of the series' variance
  about its line (a forced inspired gas: 0.986 and more for every artefact
  the realistic test recordings carry; a flat, absent or broken forcing far
  less);
* after removing it, no second sine at another period explains more than
  :data:`MAX_SECOND_SHARE` of that variance (a multi-forcing test, a sum
  of sines, is refused, naming the periods seen);
* the best period lies inside the grid, not at its ends (a period longer
  than half the recording, or as short as a few breaths, is not resolved);
* the flow shows at least :data:`MIN_PHASES` breaths.

Forcing periods are set in whole seconds by the IST systems described in the
literature, so an estimate within :data:`WHOLE_SECOND_SHARE` (0.5 %) of a
whole number of seconds is taken as that whole number (the estimate itself
is reported beside it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from istlung.analysis._flow_kernels import running_sums
from istlung.analysis.conditioning import (
    MAX_DELAY_S,
    SIGN_SHIFT_STEP_S,
    _phase_arrays,
    check_time_axis,
)
from istlung.errors import IstlungError

#: Shortest and longest forcing period looked for [s].
MIN_PERIOD_S, MAX_PERIOD_S = 10.0, 600.0

#: Shortest period looked for, in mean breath durations (as
#: :data:`istlung.analysis.api.MIN_BREATHS_PER_PERIOD`: a faster forcing the
#: breath-by-breath analysis cannot resolve anyway).
MIN_BREATHS_PER_PERIOD = 4.0

#: Share of the inspired series' variance (about its line) the sine must explain.
MIN_PERIOD_R2 = 0.9

#: Share of that variance a second sine may explain before the recording is
#: taken for a multi-forcing test (a second sine of a tenth of the first's
#: amplitude explains about 1 %).
MAX_SECOND_SHARE = 0.01

#: Relative distance from a whole number of seconds within which the estimate
#: is taken as that whole number.
WHOLE_SECOND_SHARE = 0.005

#: Fewest breath phases of each sign the estimate needs.
MIN_PHASES = 8

#: Grid oversampling: frequency steps of ``1 / (OVERSAMPLE * duration)``.
OVERSAMPLE = 8

ADVICE = ("give the forcing period (command line: --period 60; Python: period=60.0, "
          "fit_lung: periods=) [s]")


@dataclass
class PeriodEstimate:
    """A forcing period found from the inspired concentration.

    Attributes
    ----------
    period : float, [s]
        The period to use: :attr:`estimate`, or the whole number of seconds
        within :data:`WHOLE_SECOND_SHARE` of it.
    estimate : float, [s]
        The least-squares period.
    se : float, [s]
        Its standard error.
    r2 : float, [-]
        Share of the inspired series' variance (about its line) the sine explains.
    second_share : float, [-]
        Share explained by the best second sine (at another period).
    second_period : float, [s]
        That second sine's period.
    amplitude : float, [fraction]
        Amplitude of the sine in the inspired series (the recording's unit).
    inspiration_sign : int
        +1 when the positive-flow phases carry the sine, -1 when the negative ones.
    n_phases : int
        Phases in the series fitted.
    """

    period: float
    estimate: float
    se: float
    r2: float
    second_share: float
    second_period: float
    amplitude: float
    inspiration_sign: int
    n_phases: int

    @property
    def source(self) -> str:
        """How the period was found, for reports: ``"estimated from the inspired
        concentration: 59.98 +- 0.05 s"`` (and the whole second taken, if any)."""
        text = f"estimated from the inspired concentration: {self.estimate:.2f} +- " \
               f"{self.se:.2g} s"
        if self.period != self.estimate:
            text += f", taken as {self.period:g} s (a whole number of seconds)"
        return text

    def to_dict(self) -> dict:
        """The attributes and :attr:`source` as plain data."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["source"] = self.source
        return out


def _phase_series(t, sums, a, b, shift: int = 0):
    """Mid-times [s] and mean concentrations of the middle 60 % of the phases
    ``[a, b)`` (sample indices), the concentration advanced by ``shift``
    samples; ``sums``: the :func:`running_sums` of the concentration (an empty
    count: every sample finite). Phases
    without a finite sample are dropped."""
    cf, cn = sums
    n = b - a
    lo = np.minimum(a + np.floor(0.2 * n).astype(np.int64) + shift, cf.size - 1)
    hi = np.minimum(np.maximum(a + np.ceil(0.8 * n).astype(np.int64), a + 1) + shift,
                    cf.size - 1)
    # an empty count: every sample finite (the flow checks' pass, :func:`count_at`)
    count = cn[hi] - cn[lo] if cn.size else hi - lo
    ok = count > 0
    mean = (cf[hi] - cf[lo])[ok] / count[ok]
    tm = 0.5 * (t[a[ok]] + t[np.maximum(b[ok] - 1, a[ok])])
    return tm, mean


def _detrended(x, y):
    """Residuals of ``y`` (a vector or columns) about a least-squares line in ``x``."""
    basis, _ = np.linalg.qr(np.column_stack([np.ones_like(x), x - x.mean()]))
    return y - basis @ (basis.T @ y)


def _explained(x, y, freqs):
    """Sum of squares of ``y`` (about its line) the sine at each frequency [Hz]
    explains, with the line; and that total sum of squares. ``x`` [s]."""
    yr = _detrended(x, y)
    ph = 2.0 * np.pi * np.outer(x, freqs)
    s = _detrended(x, np.sin(ph))
    c = _detrended(x, np.cos(ph))
    ss, cc, sc = (s * s).sum(0), (c * c).sum(0), (s * c).sum(0)
    sy, cy = s.T @ yr, c.T @ yr
    det = ss * cc - sc * sc
    det = np.where(det > 0.0, det, np.inf)
    a = (cc * sy - sc * cy) / det
    b = (ss * cy - sc * sy) / det
    return a * sy + b * cy, float(yr @ yr)


def _fit(x, y, freq):
    """Coefficients (constant, line, sine, cosine) and residual of the sine at ``freq``."""
    w = 2.0 * np.pi * freq
    basis = np.column_stack([np.ones_like(x), x, np.sin(w * x), np.cos(w * x)])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return coef, y - basis @ coef


def _frequency_se(x, y, freq) -> float:
    """Standard error [Hz] of the frequency of the nonlinear least-squares fit."""
    coef, resid = _fit(x, y, freq)
    w = 2.0 * np.pi * freq
    a, b = coef[2], coef[3]
    # d/dfreq of a sin(w x) + b cos(w x)
    dfreq = 2.0 * np.pi * x * (a * np.cos(w * x) - b * np.sin(w * x))
    jac = np.column_stack([np.ones_like(x), x, np.sin(w * x), np.cos(w * x), dfreq])
    dof = max(x.size - jac.shape[1], 1)
    s2 = float(resid @ resid) / dof
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        return float("inf")
    return float(math.sqrt(max(cov[-1, -1], 0.0)))


def _scan(x, y, freqs, step):
    """The best frequency of the grid, refined; its explained share and sine amplitude."""
    expl, total = _explained(x, y, freqs)
    if not total > 0.0:
        return None
    k = int(np.argmax(expl))

    def rss(fq):
        return float(np.sum(_fit(x, y, fq)[1] ** 2))

    lo, hi = freqs[max(k - 1, 0)], freqs[min(k + 1, freqs.size - 1)]
    best = minimize_scalar(rss, bounds=(lo, hi), method="bounded",
                           options={"xatol": step * 1e-6}).x
    coef, resid = _fit(x, y, best)
    r2 = 1.0 - float(resid @ resid) / total
    return dict(freq=float(best), k=k, r2=r2, amp=float(math.hypot(coef[2], coef[3])),
                resid=resid, total=total)


def _phases(recording, breaths=None, sums=None, median_breath: bool = True):
    """Times [s], the running sums of the concentration, the phases of each sign
    (``(start, end)`` sample indices) and the median breath duration [s] (NaN
    unless ``median_breath``). ``breaths``: the recording's ``(i_insp, i_exp,
    i_end)`` when known; ``sums``: the :func:`running_sums` of its ``fn2o``
    when known."""
    t = np.asarray(recording.time_s, dtype=float)
    f = np.asarray(recording.fn2o, dtype=float) if sums is None else None
    if breaths is None:
        ph = _phase_arrays(t, np.asarray(recording.flow_l_s, dtype=float))
        breaths = (ph.i_insp, ph.i_exp, ph.i_end)
    i0, i1, i2 = (np.asarray(x, dtype=np.int64) for x in breaths[:3])
    if i0.size < MIN_PHASES:
        raise IstlungError(f"the forcing period could not be found from the data: the flow "
                           f"shows {i0.size} breaths (at least {MIN_PHASES} are needed); "
                           f"{ADVICE}")
    tb = float(np.median(np.diff(t[i0]))) if median_breath else float("nan")
    if sums is None:
        sums = running_sums(np.ascontiguousarray(f, dtype=float))
    return t, sums, ((i0, i1), (i1, i2)), tb


def _shifts(t, phases) -> range:
    """Advances [samples] looked at: 0 to :data:`MAX_DELAY_S` (no more than 0.8 of
    the shorter phase's median duration) in steps of :data:`SIGN_SHIFT_STEP_S`."""
    dt = float(np.median(np.diff(t[: min(t.size, 10_000)])))
    shortest = min(float(np.median(t[b] - t[a])) for a, b in phases)
    k_max = int(min(MAX_DELAY_S, 0.8 * shortest) / dt)
    return range(0, k_max + 1, max(int(round(SIGN_SHIFT_STEP_S / dt)), 1))


def _inspired_series(t, sums, phases, freq: float):
    """The phase sign and advance whose series carries the largest sine at ``freq``
    [Hz]: (sign, x [s] centred, y)."""
    mid = 0.5 * (t[0] + t[-1])
    best = None
    for k in _shifts(t, phases):
        for sign, (a, b) in zip((1, -1), phases, strict=True):
            tm, y = _phase_series(t, sums, a, b, k)
            if y.size < MIN_PHASES:
                continue
            coef, _ = _fit(tm - mid, y, freq)
            amp = math.hypot(coef[2], coef[3])
            if best is None or amp > best[0]:
                best = (amp, sign, tm - mid, y)
    return best[1:]


def _grid(duration: float, tb: float) -> tuple[np.ndarray, float]:
    """Frequencies [Hz] of the scan and their step."""
    pmin = max(MIN_PERIOD_S, MIN_BREATHS_PER_PERIOD * tb if math.isfinite(tb) else 0.0)
    pmax = min(MAX_PERIOD_S, duration / 2.0)
    if not pmax > pmin:
        raise IstlungError(f"the forcing period could not be found from the data: the "
                           f"recording is {duration:g} s long, and two whole periods of at "
                           f"least {pmin:g} s (the shortest looked for) do not fit in it; "
                           f"{ADVICE}")
    step = 1.0 / (OVERSAMPLE * duration)
    n = int(math.ceil((1.0 / pmin - 1.0 / pmax) / step)) + 1
    return np.linspace(1.0 / pmax, 1.0 / pmin, max(n, 3)), step


def _second(x, resid, total, freqs, freq0, duration):
    """The best second sine of the residual away from ``freq0``: (share, period [s])."""
    away = np.abs(freqs - freq0) > 1.0 / duration
    if not away.any():
        return 0.0, float("nan")
    expl, _ = _explained(x, resid, freqs[away])
    k = int(np.argmax(expl))
    return float(expl[k] / total), float(1.0 / freqs[away][k])


def _two_periods(x, y, freq1: float, freq2: float) -> tuple[float, float]:
    """The periods [s] of two sines (with a constant and a line) fitted together by
    least squares from the frequencies ``freq1`` and ``freq2`` [Hz], shorter first."""
    def rss(fq):
        w1, w2 = 2.0 * np.pi * fq
        basis = np.column_stack([np.ones_like(x), x, np.sin(w1 * x), np.cos(w1 * x),
                                 np.sin(w2 * x), np.cos(w2 * x)])
        coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
        return float(np.sum((y - basis @ coef) ** 2))

    sol = minimize(rss, np.array([freq1, freq2]), method="Nelder-Mead",
                   options={"xatol": 1e-7 * freq1, "fatol": 0.0, "maxiter": 400})
    f1, f2 = (abs(float(v)) for v in sol.x)
    return tuple(sorted((1.0 / f1, 1.0 / f2)))


def _whole_second(p: float) -> float:
    n = round(p)
    return float(n) if n > 0 and abs(p - n) <= WHOLE_SECOND_SHARE * p else p


def estimate_period(recording) -> PeriodEstimate:
    """The forcing period of a recording, from its inspired concentration.

    See the module notes for the method and the quality rule.

    Parameters
    ----------
    recording : Recording
        Mouth ``time_s`` [s], ``flow_l_s`` [L/s] (either sign for inspiration)
        and ``fn2o`` [fraction, or percent: the fit does not depend on the
        unit], as read (:func:`istlung.io.read_recording`). The analyser
        delay and response, noise, flow offsets and leaks need no correction
        first.

    Returns
    -------
    PeriodEstimate
        ``period`` [s] to use, the ``estimate`` [s] and its standard error
        ``se`` [s], the fit's ``r2`` and the share of a second sine.

    Raises
    ------
    IstlungError
        The period could not be found from the data (too few breaths, a
        recording shorter than two periods, no sine that explains the
        inspired gas, or more than one sine): the message says why and to
        give the period.

    Examples
    --------
    >>> import istlung
    >>> rec = istlung.simulate("normal", istlung.Protocol(period=60.0), truth=False)
    >>> est = istlung.estimate_period(rec)
    >>> est.period
    60.0
    """
    # a time axis in other units than seconds is refused as the analysis refuses it
    check_time_axis(np.asarray(recording.time_s, dtype=float))
    t, sums, phases, tb = _phases(recording)
    duration = float(t[-1] - t[0])
    freqs, step = _grid(duration, tb)
    # a first scan of the unshifted phases finds the sine; the phase sign and the
    # analyser delay (the advance) that show it largest give the series refined
    mid = 0.5 * (t[0] + t[-1])
    rough = []
    for a, b in phases:
        tm, y = _phase_series(t, sums, a, b)
        if y.size >= MIN_PHASES:
            fit = _scan(tm - mid, y, freqs, step)
            if fit is not None:
                rough.append(fit)
    if not rough:
        raise IstlungError("the forcing period could not be found from the data: the "
                           f"concentration does not vary; {ADVICE}")
    freq0 = max(rough, key=lambda item: item["amp"])["freq"]
    sign, x, y = _inspired_series(t, sums, phases, freq0)
    fit = _scan(x, y, freqs, step)
    if fit is None:
        raise IstlungError("the forcing period could not be found from the data: the "
                           f"concentration does not vary; {ADVICE}")
    period = 1.0 / fit["freq"]
    share, p2 = _second(x, fit["resid"], fit["total"], freqs, fit["freq"], duration)
    pair = (period, p2)
    if share > MAX_SECOND_SHARE:     # the two sines' periods for the message
        pair = _two_periods(x, y, fit["freq"], 1.0 / p2)
    _check(fit, freqs, pair, share)
    se = _frequency_se(x, y, fit["freq"]) / fit["freq"] ** 2
    return PeriodEstimate(period=_whole_second(period), estimate=period, se=se,
                          r2=fit["r2"], second_share=share, second_period=p2,
                          amplitude=fit["amp"], inspiration_sign=sign, n_phases=int(x.size))


def _check(fit: dict, freqs: np.ndarray, pair: tuple[float, float], share: float) -> None:
    """The quality rule of the module notes; ``pair``: the best sine's period and
    the second's [s] (both fitted together when the second counts)."""
    period = 1.0 / fit["freq"]
    lead = "the forcing period could not be found from the data: "
    if fit["k"] in (0, freqs.size - 1):
        edge = "longer than half the recording" if fit["k"] == 0 else \
            "as short as the shortest looked for"
        raise IstlungError(
            lead + f"the strongest sine (period {period:.4g} s, explaining "
            f"{100 * fit['r2']:.0f} % of the inspired N2O's variance) is at the end of the "
            f"periods looked for ({1 / freqs[-1]:.4g}-{1 / freqs[0]:.4g} s; {edge}): at "
            f"least two whole periods must be in the recording; {ADVICE}")
    if share > MAX_SECOND_SHARE and fit["r2"] + share >= MIN_PERIOD_R2:
        raise IstlungError(
            lead + f"the inspired N2O holds more than one sine (periods of about "
            f"{pair[0]:.4g} s and {pair[1]:.4g} s; the weaker explains {100 * share:.1f} % "
            f"of its variance, more than {100 * MAX_SECOND_SHARE:g} %): a multi-forcing "
            "test? give its periods "
            "(command line: --period 60 180; Python: periods=(60.0, 180.0)) [s]")
    if not fit["r2"] >= MIN_PERIOD_R2:
        raise IstlungError(
            lead + f"the best sine (period {period:.4g} s) explains {100 * fit['r2']:.0f} % "
            f"of the inspired N2O's variance (at least {100 * MIN_PERIOD_R2:g} % needed): "
            f"is the tracer forced with one sine? {ADVICE}")


#: A period given by the user is flagged when it differs from the
#: inspired concentration's by more than this share of it and by more than
#: :data:`DISAGREE_SE` standard errors (the estimates of the realistic test
#: recordings are within 0.05 % of their forcing period).
DISAGREE_SHARE = 0.02
DISAGREE_SE = 5.0


def _r2_line_sine(x, y, freq: float) -> float:
    """Share of the variance of ``y`` about its line that a sine at ``freq`` [Hz]
    explains (the normal equations of the constant, line, sine and cosine)."""
    w = 2.0 * np.pi * freq
    basis = np.column_stack([np.ones_like(x), x, np.sin(w * x), np.cos(w * x)])
    gram, rhs, yy = basis.T @ basis, basis.T @ y, float(y @ y)
    try:
        line = yy - float(rhs[:2] @ np.linalg.solve(gram[:2, :2], rhs[:2]))
        full = yy - float(rhs @ np.linalg.solve(gram, rhs))
    except np.linalg.LinAlgError:
        return 0.0
    return 1.0 - full / line if line > 0.0 else 0.0


def _r2_at(recording, period: float, breaths=None, sums=None) -> float:
    """The share of the variance (about its line) of the unshifted phase series
    that a sine of ``period`` [s] explains: of the positive-flow phases, or when
    that falls short of :data:`MIN_PERIOD_R2`, the larger of both signs'."""
    t, sums, phases, _ = _phases(recording, breaths, sums, median_breath=False)
    mid = 0.5 * (t[0] + t[-1])
    best = 0.0
    for a, b in phases:
        tm, y = _phase_series(t, sums, a, b)
        if y.size >= MIN_PHASES:
            best = max(best, _r2_line_sine(tm - mid, y - y.mean(), 1.0 / period))
        if best >= MIN_PERIOD_R2:
            break
    return best


def check_period(recording, period: float, breaths=None, sums=None) -> str | None:
    """Whether a forcing period agrees with the recording's inspired concentration.

    Parameters
    ----------
    recording : Recording
        As read (see :func:`estimate_period`).
    period : float, [s]
        The period given for it.
    breaths : tuple of ndarray, optional
        The recording's breaths ``(i_insp, i_exp, i_end)`` (sample indices, as
        :func:`~istlung.analysis.breaths.detect_breaths`) when known.
    sums : tuple of ndarray, optional
        The running sums of the recording's ``fn2o`` (its finite values, NaN
        and inf read as 0) and of their count, when known
        (:func:`~istlung.analysis._flow_kernels.running_sums`; an empty count
        when every sample is finite, see
        :func:`~istlung.analysis._flow_kernels.count_at`).

    Returns
    -------
    str or None
        A message when a sine at ``period`` explains less than
        :data:`MIN_PERIOD_R2` of the inspired series (the unshifted phases of
        either sign, a fast check) and the concentration follows one sine
        whose period differs from ``period`` by more than
        :data:`DISAGREE_SHARE` and :data:`DISAGREE_SE` standard errors
        (:func:`estimate_period`, run only then); None when it agrees or the
        period cannot be found from the data.
    """
    try:
        if _r2_at(recording, float(period), breaths, sums) >= MIN_PERIOD_R2:
            return None      # the sine at this period explains the inspired gas
        est = estimate_period(recording)
    except IstlungError:
        return None
    d = abs(float(period) - est.estimate)
    if d > DISAGREE_SHARE * est.estimate and d > DISAGREE_SE * est.se:
        return (f"the forcing period {period:g} s disagrees with the recording: its inspired "
                f"N2O follows a sine of period {est.estimate:.2f} +- {est.se:.2g} s "
                f"(estimate_period); check the period")
    return None
