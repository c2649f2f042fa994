"""VD, ELV and Qp over time: the IST analysis in sliding windows of a long recording.

The Inspired Sinewave Test suits bedside monitoring: over hours, a window of
a few forcing periods slides along the recording and every window gives VD,
ELV and Qp with their standard errors.

The recording is read and conditioned once (unit, sign and scale checks,
analyser delay and response, flow offset or leak: see
:func:`~istlung.analysis.conditioning.condition`), and its breaths are
detected and tabulated once, with the cumulative flow and tracer integrals
of the whole recording. Each window then takes the rows of its breaths,
integrates their fresh gas from those cumulative integrals and fits, so a
trend over 8 hours costs little more than one analysis of the whole
recording.

* Windows are whole forcing periods long (default two) and start one
  ``step`` apart (default one period), from ``t0 + discard`` (default one
  period after the first sample, as :func:`~istlung.analysis.api.analyse`).
  They run to the end of the recording: the last one ends no later than
  the last sample (up to the slack of
  :func:`~istlung.analysis.api.analysis_window`).
* With the tidal or sinusoid method a window's row is the result
  :func:`~istlung.analysis.api.analyse` gives for ``discard = t_start - t0``
  and ``window = t_end - t_start`` (the same conditioning, breaths and fit).
* With ``method="model"`` each window's model-based fit simulates from a
  warm-up before the window's start (one forcing period, at least
  :data:`MODEL_WARMUP_S`; less where the recording starts later), with
  residuals only inside the window, not from ``t = 0``. The optimiser
  starts from that window's tidal result.
* A window whose analysis fails (too few breaths, a poor fit, a result that
  cannot be a lung's) is a row with ``quality = "failed"``, NaN values and
  the reason in ``warning``; the trend goes on.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from istlung.analysis import api
from istlung.analysis.api import ImplausibleResult, judge
from istlung.analysis.breaths import Integrals, detect_breath_arrays
from istlung.analysis.conditioning import analyser_time_constants, condition
from istlung.analysis.model_fit import model_fit
from istlung.errors import IstlungError, fail
from istlung.parameters.protocol import OSTWALD_N2O

#: Methods a trend can use.
TREND_METHODS = ("tidal", "sinusoid", "model")

#: The model-based fit of a window simulates from this many forcing periods before
#: the window's start, and at least :data:`MODEL_WARMUP_S` seconds before it.
MODEL_WARMUP_PERIODS = 1.0

#: Shortest warm-up of a window's model-based fit [s]. The model starts
#: equilibrated at the mean inspired level; its lung, blood and body then
#: still have to reach the recording's state. On the ``normal`` subject a
#: warm-up of one 60 s period leaves Qp 7 % low, 300 s within 1 %.
MODEL_WARMUP_S = 300.0

#: Columns of the trend table, in order.
TREND_COLUMNS = ("t_start", "t_end", "t_mid", "vd_l", "vd_se_l", "elv_l", "elv_se_l",
                 "qp_l_min", "qp_se_l_min", "n_breaths", "quality", "n_warnings", "warning")

#: Separator of several warnings in one ``warning`` cell.
WARNING_SEPARATOR = " | "

# relative tolerance for "a whole number of periods"
_WHOLE = 1e-6


def trend_windows(t, period: float, window: float | None = None, step: float | None = None,
                  discard: float | None = None) -> list[tuple[float, float]]:
    """The windows ``(start, end)`` [s] of a trend over sample times ``t``.

    Parameters
    ----------
    t : array, [s]
        Sample times (increasing).
    period : float, [s]
        Forcing period.
    window : float, optional, [s]
        Window length, a whole number of forcing periods (default two).
    step : float, optional, [s]
        Distance between window starts, > 0 (default one forcing period).
    discard : float, optional, [s]
        Time before the first window (default one forcing period).

    Returns
    -------
    list of (float, float)
        Window starts and ends [s], in time order.

    Raises
    ------
    IstlungError
        A window that is not a whole number of periods, a step <= 0, or a
        recording too short for one window after the discard.
    """
    t = np.asarray(t, dtype=float)
    p = float(period)
    w = 2.0 * p if window is None else api._number("window", window, positive=True)
    n_per = w / p
    if n_per < 1.0 - _WHOLE or abs(n_per - round(n_per)) > _WHOLE * max(1.0, n_per):
        k = max(1, round(n_per))
        raise IstlungError(f"window = {w:g} s is not a whole number of forcing periods "
                           f"({p:g} s): give a multiple of the period, e.g. {k * p:g} s")
    w = round(n_per) * p
    s = p if step is None else api._number("step", step, positive=True)
    d = p if discard is None else api._number("discard", discard, positive=False)
    t0, t_last = float(t[0]), float(t[-1])
    slack = api.window_slack(t, p)
    first = t0 + d
    room = t_last + slack - first - w
    if room < -1e-9 * max(1.0, abs(t_last)):
        raise IstlungError(f"the recording ({t_last - t0:g} s) holds no trend window of "
                           f"{w:g} s after discarding {d:g} s: give a shorter --window "
                           "(a whole number of periods) or a smaller --discard")
    n = int(math.floor(max(room, 0.0) / s + 1e-9)) + 1
    return [(first + k * s, first + k * s + w) for k in range(n)]


def _failed_row(w0: float, w1: float, reason: str, n_breaths: int) -> dict:
    return dict(t_start=w0, t_end=w1, t_mid=0.5 * (w0 + w1), vd_l=np.nan, vd_se_l=np.nan,
                elv_l=np.nan, elv_se_l=np.nan, qp_l_min=np.nan, qp_se_l_min=np.nan,
                n_breaths=int(n_breaths), quality="failed", n_warnings=1,
                warning=" ".join(str(reason).split()))


def _row(w0: float, w1: float, res) -> dict:
    return dict(t_start=w0, t_end=w1, t_mid=0.5 * (w0 + w1), vd_l=float(res.vd),
                vd_se_l=float(res.vd_se), elv_l=float(res.elv), elv_se_l=float(res.elv_se),
                qp_l_min=float(res.qp), qp_se_l_min=float(res.qp_se),
                n_breaths=int(res.n_breaths), quality=str(res.quality),
                n_warnings=len(res.warnings),
                warning=WARNING_SEPARATOR.join(" ".join(str(w).split())
                                               for w in res.warnings))


class _Signals:
    """The conditioned recording, its breaths and breath table, detected and built
    once; each window takes the rows of its breaths (array views) and the
    recording's cumulative integrals for its fresh-gas integral."""

    def __init__(self, rec, options: dict) -> None:
        self.rec = rec
        self.t = np.ascontiguousarray(rec.time_s, dtype=float)
        self.q = np.ascontiguousarray(rec.flow_l_s, dtype=float)
        self.f = np.ascontiguousarray(rec.fn2o, dtype=float)
        self.guard = int(bool((rec.meta or {}).get("delay_corrected_s")))
        det = {k: options[k] for k in ("hysteresis", "min_phase_s") if k in options}
        i0, i1, i2, self.hysteresis = detect_breath_arrays(self.t, self.q, **det)
        etf, eif = api._fractions(options)
        self.n_breaths = int(i0.size)
        stop = int(i2[-1]) + 1 if i2.size else 0
        self.integrals = Integrals(self.t, self.q, self.f, api._volume(rec, self.t), stop)
        self.table = self.integrals.table(i0, i1, i2, etf, eif, self.guard)
        self.ts, self.te = self.t[i0], self.t[i2]

    def inside(self, w0: float, w1: float) -> tuple[int, int]:
        """First and one-past-last breath inside the window (a contiguous run: the
        start and end times both increase)."""
        tol = api._EPS * max(1.0, abs(w1))
        first = int(np.searchsorted(self.ts, w0 - tol, side="left"))
        stop = int(np.searchsorted(self.te, w1 + tol, side="right"))
        return first, max(first, stop)

    def classic(self, meth: str, p: float, w0: float, w1: float, lam: float, options: dict):
        """Tidal or sinusoid fit of one window."""
        first, stop = self.inside(w0, w1)
        wb = api.WindowBreaths(self.table.take(first, stop), self.integrals, self.n_breaths,
                               self.hysteresis)
        return api._classic(self.t, self.q, self.f, meth, p, (w0, w1), lam, options,
                            guard=self.guard, breaths=wb)


def _slice(rec, a: int, b: int):
    return dataclasses.replace(rec, time_s=rec.time_s[a:b], flow_l_s=rec.flow_l_s[a:b],
                               volume_l=rec.volume_l[a:b], fn2o=rec.fn2o[a:b])


def _model_window(model_rec, tau, p: float, w0: float, w1: float, lam: float,
                  options: dict, x0):
    """Model-based fit of one window, simulated from a warm-up before its start."""
    t = np.asarray(model_rec.time_s, dtype=float)
    start = max(float(t[0]), w0 - max(MODEL_WARMUP_PERIODS * p, MODEL_WARMUP_S))
    a = int(np.searchsorted(t, start, side="left"))
    # a few seconds past the end, so the window's last breath is complete
    b = int(np.searchsorted(t, w1 + 0.05 * p, side="right"))
    sub = _slice(model_rec, a, max(b, a + 3))
    ts0 = float(sub.time_s[0])
    opts = dict(options, response_time=tau)
    if x0 is not None and "x0" not in opts:
        opts["x0"] = x0
    return model_fit(sub, period=p, discard=w0 - ts0, window=w1 - w0, ostwald=lam, **opts)


def analyse_trend(recording, period: float | None = None, *, window: float | None = None,
                  step: float | None = None, method: str = "tidal",
                  discard: float | None = None, ostwald: float = OSTWALD_N2O,
                  delay: float | str = "auto", response_time: float | str = "auto",
                  flow_correction: str = "auto", progress=None, **options) -> pd.DataFrame:
    """VD, ELV and Qp in sliding windows of whole forcing periods (see the module notes).

    Parameters
    ----------
    recording : Recording, path, pandas.DataFrame or dict of arrays
        As for :func:`~istlung.analysis.api.analyse`; a path is read once.
    period : float, optional, [s]
        Forcing period; default ``recording.meta['period']``, else found from
        the inspired concentration
        (:func:`~istlung.analysis.period.estimate_period`).
    window : float, optional, [s]
        Window length, a whole number of forcing periods (default two periods).
    step : float, optional, [s]
        Distance between window starts (default one forcing period).
    method : {"tidal", "sinusoid", "model"}
        Analysis of each window (default ``"tidal"``, fast).
    discard : float, optional, [s]
        Time before the first window (default one forcing period).
    ostwald : float, [-]
        Blood-gas partition coefficient of the tracer.
    delay, response_time : float or "auto", [s]
        Analyser delay and first-order time constant (estimated once from
        the whole recording by default).
    flow_correction : {"auto", "none"}
        As for :func:`~istlung.analysis.api.analyse`.
    progress : callable, optional
        Called as ``progress(done, total)`` after each window.
    **options
        The method's options of :func:`~istlung.analysis.api.analyse`, and its
        reading options (:data:`~istlung.analysis.api.READER_OPTIONS`).

    Returns
    -------
    pandas.DataFrame
        One row per window, columns :data:`TREND_COLUMNS`: ``t_start``,
        ``t_end``, ``t_mid`` [s]; ``vd_l``, ``vd_se_l``, ``elv_l``,
        ``elv_se_l`` [L]; ``qp_l_min``, ``qp_se_l_min`` [L/min];
        ``n_breaths`` (valid breaths; for a failed window the breaths
        detected in it); ``quality`` (``good`` | ``check`` | ``unreliable``
        | ``failed``); ``n_warnings`` and ``warning`` (the window's
        warnings, the recording's conditioning warnings included, joined by
        :data:`WARNING_SEPARATOR`; for a failed window the reason).
        ``attrs`` holds ``period_s``, ``period_source`` (as
        :attr:`~istlung.analysis.result.ISTResult.period_source`),
        ``window_s``, ``step_s``, ``method``, ``delay_s``, ``response_time_s``,
        ``conditioning`` (dict),
        ``notes`` and ``warnings`` (of the recording as a whole).

    Raises
    ------
    IstlungError
        A problem of the whole recording (unreadable, wrong units, too short
        for one window) or of the options. A problem of one window is a
        failed row instead.
    """
    meth, reader, options = _trend_options(method, options)
    rec = api._as_recording(recording, reader)
    p, psource = api.period_and_source(rec, period)
    lam = float(ostwald)
    if not (math.isfinite(lam) and lam > 0.0):
        raise fail("ostwald", ostwald, "must be a finite number > 0")
    t_raw, _, _ = api._signals(rec)
    windows = trend_windows(t_raw, p, window, step, discard)
    cond = condition(rec, p, delay=delay, response_time=response_time,
                     flow_correction=flow_correction)
    classic_opts = {k: v for k, v in options.items() if k in api._OPTIONS["tidal"]}
    if meth == "sinusoid":
        classic_opts = {k: v for k, v in options.items() if k in api._OPTIONS["sinusoid"]}
    model_opts = {k: v for k, v in options.items() if k in api._MODEL_OPTIONS}
    sig = _Signals(cond.recording, classic_opts)
    tau = float(cond.info.get("response_time_s", 0.0))
    # as analyse(): the model-based fit models the analyser response instead of
    # deconvolving it
    model_rec = cond.aligned if cond.aligned is not None else cond.recording
    stages = analyser_time_constants(cond.info)   # one or two analyser stages
    model_tau = (stages[0] if len(stages) == 1 else stages) if cond.aligned is not None else 0.0

    def fit(w0: float, w1: float):
        if meth != "model":
            return sig.classic(meth, p, w0, w1, lam, classic_opts)
        x0 = _tidal_start(sig, p, w0, w1, lam, classic_opts)
        return _model_window(model_rec, model_tau, p, w0, w1, lam, model_opts, x0)

    rows = []
    for k, (w0, w1) in enumerate(windows):
        rows.append(_window_row(fit, sig, w0, w1, cond.warnings))
        if progress is not None:
            progress(k + 1, len(windows))
    out = pd.DataFrame(rows, columns=list(TREND_COLUMNS))
    out["n_breaths"] = out["n_breaths"].astype(int)
    out["n_warnings"] = out["n_warnings"].astype(int)
    pnote = [] if psource in ("given", "metadata") else [f"forcing period {p:g} s, {psource}"]
    out.attrs.update(period_s=p, period_source=psource,
                     window_s=windows[0][1] - windows[0][0],
                     step_s=(windows[1][0] - windows[0][0]) if len(windows) > 1
                     else (p if step is None else float(step)),
                     method=meth, delay_s=float(cond.info.get("delay_s", 0.0)),
                     response_time_s=tau, conditioning=dict(cond.info),
                     notes=pnote + list(cond.notes), warnings=list(cond.warnings))
    return out


def _trend_options(method, options: dict) -> tuple[str, dict, dict]:
    """(method, reading options, the method's options); IstlungError for an unknown one."""
    meth = str(method).strip().lower()
    if meth not in TREND_METHODS:
        raise fail("method", method, "a trend uses " + ", ".join(map(repr, TREND_METHODS)))
    options = dict(options)
    reader = {k: options.pop(k) for k in api.READER_OPTIONS if k in options}
    allowed = api._OPTIONS[meth] + (api._OPTIONS["tidal"] if meth == "model" else ())
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise IstlungError(f"unknown option(s) {', '.join(unknown)} for method {meth!r}: "
                           f"allowed are {', '.join(allowed)}")
    return meth, reader, options


def _tidal_start(sig: _Signals, p: float, w0: float, w1: float, lam: float,
                 options: dict) -> tuple[float, float, float] | None:
    """(VD, ELV, Qp) of the window's tidal fit, the model fit's start; None if the tidal
    fit fails or is not positive."""
    try:
        tid = sig.classic("tidal", p, w0, w1, lam, options)
    except IstlungError:
        return None
    if all(math.isfinite(x) and x > 0 for x in (tid.vd, tid.elv, tid.qp)):
        return (tid.vd, tid.elv, tid.qp)
    return None


def _window_row(fit, sig: _Signals, w0: float, w1: float, warnings: list[str]) -> dict:
    """The trend row of one window: ``fit(w0, w1)`` judged strictly, or a failed row."""
    try:
        res = fit(w0, w1)
        res.warnings = warnings + res.warnings
        judge(res, strict=True)
        return _row(w0, w1, res)
    except ImplausibleResult as exc:
        return _failed_row(w0, w1, str(exc), exc.result.n_breaths)
    except (IstlungError, np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
        first, stop = sig.inside(w0, w1)
        return _failed_row(w0, w1, str(exc) or type(exc).__name__, stop - first)


analyze_trend = analyse_trend
