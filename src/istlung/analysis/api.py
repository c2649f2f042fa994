"""analyse(): the Inspired Sinewave Test analysis of one recording (docs/model.md §10).

The pipeline, each step a public function of its own module::

    detect_breaths -> breath_table -> bohr_deadspace -> tidal_fit | sinusoid_fit -> ISTResult

Checks, in this order (each an :class:`~istlung.errors.IstlungError` with one
message): unknown method or option; the period (given, or the recording's
``meta['period']``; finite and > 0; with neither, one found from the data by
:func:`~istlung.analysis.period.estimate_period`); the window (``discard >= 0``,
``window > 0``, ``discard + window`` within the recording); a concentration
that does not vary in the window; no breaths in the flow; fewer valid breaths
in the window than the fit needs; a period the breath series cannot support
(longer than the window, or shorter than :data:`MIN_BREATHS_PER_PERIOD` mean
breaths).

Warnings (strings in ``ISTResult.warnings``): fewer than two forcing periods
in the window; tidal volume CV above :data:`MAX_VT_CV`; a fit with r2 below
:data:`MIN_R2` (tidal: the breath-pair regression; sinusoid: the end-tidal or
the inspired sine fit); invalid breaths dropped; a deadspace estimate outside
(0, mean tidal volume).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from istlung.analysis import _kernels
from istlung.analysis.breaths import (
    END_TIDAL_FRACTION,
    HYSTERESIS_FRACTION,
    TIME_AXIS_ERROR,
    BreathArrays,
    Integrals,
    _detect_options,
    breath_volume,
    table_arrays,
)
from istlung.analysis.conditioning import MIN_PHASE_S as DEFAULT_MIN_PHASE_S
from istlung.analysis.conditioning import analyser_time_constants, condition
from istlung.analysis.deadspace import bohr_deadspace
from istlung.analysis.model_fit import model_fit
from istlung.analysis.period import check_period, estimate_period
from istlung.analysis.result import ISTResult
from istlung.analysis.sinusoid import fit_sine, n_coefficients, sinusoid_fit
from istlung.analysis.tidal import MIN_EQUATIONS, tidal_fit
from istlung.errors import IstlungError, fail
from istlung.io import as_recording
from istlung.parameters.protocol import OSTWALD_N2O, common_period
from istlung.recording import Recording

METHODS = ("auto", "model", "tidal", "sinusoid")

#: Relative disagreement between the model-based and tidal results above which
#: the result is flagged for checking, and above which it is unreliable.
CROSS_CHECK = 0.10
CROSS_CHECK_UNRELIABLE = 0.25

#: Share of a forcing period by which the default window may end beyond the
#: last sample (see :func:`analysis_window`).
WINDOW_SLACK = 0.02

#: Shortest forcing period accepted, in mean breath durations: the per-breath
#: series samples the sine, and below ~4 samples per cycle amplitude and phase
#: are no longer resolved (the Nyquist limit is 2).
MIN_BREATHS_PER_PERIOD = 4.0

#: Forcing periods in the window below which a warning is given.
MIN_PERIODS = 2.0

#: Coefficient of variation of the inspired volume above which a warning is given.
MAX_VT_CV = 0.10

#: r2 below which a fit is reported as poor. Noise-free simulations of the
#: built-in subjects give >= 0.996 (tidal) and >= 0.9999 (sinusoid).
MIN_R2 = 0.9

#: Physiological ranges of the results (adults, children and large animals,
#: wide on purpose): a value outside cannot be a lung's and is refused.
PLAUSIBLE = {"vd": (0.005, 1.5, "L"), "elv": (0.1, 15.0, "L"), "qp": (0.1, 40.0, "L/min")}

#: Warning prefix that makes a result unreliable (rather than one to check).
UNRELIABLE = "unreliable:"

#: Options of :func:`analyse` passed to the reader (:func:`istlung.io.read_recording`).
READER_OPTIONS = ("time_col", "flow_col", "volume_col", "fn2o_col", "time_unit", "flow_unit",
                  "volume_unit", "concentration", "inspiration_sign")

_COMMON_OPTIONS = ("hysteresis", "min_phase_s", "end_tidal_fraction", "end_inspired_fraction",
                   "vd")
_MODEL_OPTIONS = ("x0", "body", "max_nfev", "fit_analyser")
_RECIRCULATION_OPTIONS = ("recirculation", "body")
_OPTIONS = {
    "tidal": _COMMON_OPTIONS + _RECIRCULATION_OPTIONS,
    "sinusoid": _COMMON_OPTIONS + ("drift", "inspired_time", "lung_model")
    + _RECIRCULATION_OPTIONS,
    "model": _MODEL_OPTIONS,
    "auto": _COMMON_OPTIONS + ("recirculation",) + _MODEL_OPTIONS,
}


#: The sinusoid method's lung model unless one is given: the per-breath
#: recurrence (the published continuous model reads Qp60/Qp180 = 0.74 for a
#: homogeneous lung; the studies, which reproduce the paper, ask for it).
SINUSOID_LUNG_MODEL = "per_breath"


class ImplausibleResult(IstlungError):
    """The analysis ran but its result cannot be a lung's (see :data:`PLAUSIBLE`).

    ``result`` holds the :class:`ISTResult`, flagged ``quality="unreliable"``.
    """

    def __init__(self, message: str, result: ISTResult) -> None:
        super().__init__(message)
        self.result = result


def judge(res: ISTResult, *, strict: bool = True) -> str:
    """Set ``res.quality`` from the result and its warnings; refuse impossible results.

    ``"unreliable"``: a warning marked unreliable (poor or failed fit, a
    parameter at the bound of the fit, the methods disagreeing beyond
    :data:`CROSS_CHECK_UNRELIABLE`), or a value outside :data:`PLAUSIBLE`
    (then :class:`ImplausibleResult` is raised when ``strict``); ``"check"``:
    any other warning; ``"good"``: none.
    """
    problems = []
    for name, (lo, hi, unit) in PLAUSIBLE.items():
        v = float(getattr(res, name))
        if not (math.isfinite(v) and lo <= v <= hi):
            problems.append(f"{name} = {v:.4g} {unit} (possible {lo:g}-{hi:g} {unit})")
    vt = res.diagnostics.get("vt_mean")
    if vt is not None and math.isfinite(res.vd) and res.vd >= vt:
        problems.append(f"vd = {res.vd:.3g} L is not below the tidal volume {vt:.3g} L")
    unreliable = [w for w in res.warnings if w.startswith(UNRELIABLE)]
    if problems:
        res.quality = "unreliable"
        msg = ("the analysis gives a result that cannot be a lung's: " + "; ".join(problems)
               + (". " + " ".join(res.warnings) if res.warnings else "")
               + " Check the units, the flow sign, the period, and that the inspired N2O "
                 "(the tracer) follows the forcing sine.")
        if strict:
            raise ImplausibleResult(msg, res)
        res.warnings.insert(0, UNRELIABLE + " " + msg)
    elif unreliable:
        res.quality = "unreliable"
    elif res.warnings:
        res.quality = "check"
    else:
        res.quality = "good"
    return res.quality


# time comparisons at the window edges tolerate round-off of sample times
_EPS = 1e-9


def _meta_periods(recording) -> tuple[float, ...] | None:
    """The forcing periods in ``recording.meta`` [s], or None."""
    if type(recording) is Recording:
        # one float period (a simulation's): Recording.periods without its conversions
        meta = recording.meta
        p = meta.get("period") if type(meta) is dict else None
        if type(p) is float:
            return (p,)
    periods = getattr(recording, "periods", None)
    if periods is None and (getattr(recording, "meta", None) or {}).get("period") is not None:
        periods = tuple(float(x) for x in np.atleast_1d(recording.meta["period"]))
    return periods


def _period(recording, period) -> float:
    return period_and_source(recording, period)[0]


def period_and_source(recording, period=None) -> tuple[float, str]:
    """The forcing period [s] to analyse and where it came from.

    ``"given"`` (``period``), ``"metadata"`` (``recording.meta['period']``),
    or, with neither, found from the inspired concentration
    (:func:`~istlung.analysis.period.estimate_period`, whose
    :attr:`~istlung.analysis.period.PeriodEstimate.source` names the estimate
    and its standard error).

    Raises
    ------
    IstlungError
        A bad period, a multi-forcing recording without the period to
        analyse, or a period that cannot be found from the data.
    """
    source = "given"
    if period is None:
        periods = _meta_periods(recording)
        if periods is None:
            est = estimate_period(recording)
            return est.period, est.source
        source = "metadata"
        if len(periods) > 1:
            raise IstlungError(
                "the recording is a multi-forcing test (periods "
                f"{', '.join(f'{x:g}' for x in periods)} s): give the period to analyse, "
                f"e.g. period={periods[0]:g}")
        period = periods[0]
    elif not np.isscalar(period) and np.size(period) > 1:
        raise fail("period", period, "analyse() takes one forcing period [s]; for a "
                   "multi-forcing test analyse each period in turn")
    try:
        p = float(period)
    except (TypeError, ValueError):
        raise fail("period", period, "must be a number > 0 [s]") from None
    if not (math.isfinite(p) and p > 0.0):
        raise fail("period", p, "must be a finite number > 0 [s]")
    return p, source


def forcing_periods(recording, period: float) -> tuple[float, ...]:
    """All forcing periods of a recording analysed at ``period`` [s].

    The recording's own periods when ``period`` is one of them (a
    multi-forcing test), otherwise ``(period,)``.
    """
    periods = _meta_periods(recording)
    if periods and any(abs(x - period) <= 1e-6 * period for x in periods):
        return periods
    return (float(period),)


def window_period(recording, period=None) -> float:
    """The unit of the analysis window [s]: the period, or for a multi-forcing
    test the time after which its whole waveform repeats."""
    periods = _meta_periods(recording)
    if period is None and periods is not None and len(periods) > 1:
        return common_period(periods)
    if period is not None and not np.isscalar(period) and np.size(period) > 1:
        given = tuple(_period(recording, x) for x in np.atleast_1d(period))
        return common_period(given)
    p = _period(recording, period)
    return common_period(forcing_periods(recording, p))


def _number(name: str, value, *, positive: bool, unit: str = "s") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise fail(name, value, f"must be a number [{unit}]") from None
    if not math.isfinite(v) or (v <= 0.0 if positive else v < 0.0):
        raise fail(name, v, f"must be a finite number {'> 0' if positive else '>= 0'} "
                   f"[{unit}]")
    return v


def _signals(recording) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        t = np.asarray(recording.time_s, dtype=float)
        q = np.asarray(recording.flow_l_s, dtype=float)
        f = np.asarray(recording.fn2o, dtype=float)
    except AttributeError as exc:
        raise IstlungError("recording must be an istlung Recording (time_s, flow_l_s, fn2o "
                           f"arrays); got {type(recording).__name__}") from exc
    if t.ndim != 1 or t.size < 3 or q.shape != t.shape or f.shape != t.shape:
        raise IstlungError(f"recording signals have shapes time_s {t.shape}, flow_l_s "
                           f"{q.shape}, fn2o {f.shape}: they must be 1-D, equally long, "
                           "with at least 3 samples")
    return t, q, f


def analyse(recording, period: float | None = None, method: str = "auto",
            discard: float | None = None, window: float | None = None, *,
            ostwald: float = OSTWALD_N2O, delay: float | str = "auto",
            response_time: float | str = "auto", flow_correction: str = "auto",
            strict: bool = True, **options) -> ISTResult:
    """Analyse an Inspired Sinewave Test recording.

    Parameters
    ----------
    recording : Recording, path, pandas.DataFrame or dict of arrays
        Mouth ``time_s`` [s], ``flow_l_s`` [L/s] (positive on inspiration) and
        ``fn2o`` [fraction]; a path or table is read with
        :func:`istlung.io.read_recording`. Simulation ground truth is never used.
    period : float, optional, [s]
        Forcing period; default ``recording.meta['period']``, else found from
        the inspired concentration
        (:func:`~istlung.analysis.period.estimate_period`; refused when it
        cannot be). ``ISTResult.period_source`` says which. A given period
        the concentration clearly disagrees with makes the result unreliable
        (:func:`~istlung.analysis.period.check_period`).
    method : {"auto", "model", "tidal", "sinusoid"}
        ``"auto"`` (default): the model-based fit, with the tidal result
        beside it in ``methods`` as a cross-check (a disagreement beyond
        :data:`CROSS_CHECK` is a quality problem); the tidal result is
        reported, with a warning, when the model fit fails. ``"tidal"``:
        breath-by-breath balloon-on-a-straw mass balance
        (:func:`~istlung.analysis.tidal.tidal_fit`); ``"sinusoid"``:
        continuous-ventilation amplitude and phase
        (:func:`~istlung.analysis.sinusoid.sinusoid_fit`); both take the
        deadspace from the Bohr regression
        (:func:`~istlung.analysis.deadspace.bohr_deadspace`). ``"model"``:
        :func:`istlung.analysis.model_fit.model_fit`.
    discard : float, optional, [s]
        Time skipped from the start of the recording (transient); default
        one forcing period.
    window : float, optional, [s]
        Length of the analysis window ``[t0 + discard, t0 + discard + window]``
        (``t0`` = first sample time); default: as many whole forcing periods
        as the rest of the recording holds (see :func:`analysis_window`). A
        breath belongs to the window when the sample times of its first
        sample and of the first sample of the next breath both lie in it.
    ostwald : float, [-]
        Blood-gas partition coefficient ``λ`` of the tracer.
    delay : float or "auto", [s]
        Analyser transport delay; ``"auto"`` (default) estimates it
        (:func:`~istlung.analysis.conditioning.estimate_analyser`).
    response_time : float or "auto", [s]
        First-order analyser time constant; ``"auto"`` (default) estimates it.
    flow_correction : {"auto", "none"}
        ``"auto"``: check the flow scale and sign and the concentration unit,
        correct a flow offset or expiratory leak
        (:func:`~istlung.analysis.conditioning.condition`); ``"none"``: use
        the flow as it is.
    strict : bool
        Raise :class:`ImplausibleResult` for a physically impossible result
        (default). With False it is returned with ``quality="unreliable"``.
    **options
        Reading options (:data:`READER_OPTIONS`, see
        :func:`istlung.io.read_recording`: ``flow_unit``, ``time_unit``,
        ``concentration``, ``inspiration_sign``, column names);
        ``hysteresis`` [L/s], ``min_phase_s`` [s] (:func:`detect_breaths`),
        ``end_tidal_fraction``, ``end_inspired_fraction`` [-]
        (:func:`breath_table`); tidal and sinusoid: ``vd`` [L], a known
        deadspace used instead of the Bohr regression's (its standard error
        taken as 0); sinusoid only: ``drift`` (bool, default
        True), ``lung_model`` (``"per_breath"``, default: the tidal lung's
        breath-by-breath recurrence, which holds at every forcing period;
        ``"continuous"``: the published continuous-ventilation method, whose
        once-per-breath sampling reads Qp about 28 % low at 60 s; see
        :func:`~istlung.analysis.sinusoid.sinusoid_fit`), ``inspired_time``
        (of the continuous model; giving it without ``lung_model`` selects
        that model); tidal and sinusoid: ``recirculation``
        (``"standard"``, default: the mixed-venous tracer returning from the
        body, or ``"none"``: a constant mixed-venous level, the classic
        method); ``body`` (the Body of the recirculation and of the
        model-based fit, default the standard 70 kg man); model only:
        ``x0``, ``max_nfev``.

    Returns
    -------
    ISTResult
        ``vd`` [L], ``elv`` [L], ``qp`` [L/min], their standard errors, the
        window's breath table, the conditioning applied (``delay_s``,
        ``response_time_s``, ``conditioning``), ``quality``, diagnostics and
        warnings.

    Raises
    ------
    IstlungError
        See the module notes for the list of checks.
    ImplausibleResult
        The result cannot be right (``strict=True``).

    Examples
    --------
    >>> import istlung
    >>> from istlung.analysis import analyse
    >>> rec = istlung.simulate("normal", istlung.Protocol(period=180.0))
    >>> res = analyse(rec, method="tidal")   # 180 s discarded, 360 s analysed
    >>> round(res.vd, 2), round(res.elv, 1)
    (0.15, 2.4)
    """
    meth = str(method).strip().lower() if isinstance(method, str) else method
    if meth not in METHODS:
        raise fail("method", method, "allowed methods are " + ", ".join(map(repr, METHODS)))
    reader = {k: options.pop(k) for k in READER_OPTIONS if k in options}
    allowed = _OPTIONS[meth]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise IstlungError(f"unknown option(s) {', '.join(unknown)} for method {meth!r}: "
                           f"allowed are {', '.join(allowed)}")
    recording = _as_recording(recording, reader)
    p, source = period_and_source(recording, period)
    discard = None if discard is None else _number("discard", discard, positive=False)
    window = None if window is None else _number("window", window, positive=True)
    lam = float(ostwald)
    if not (math.isfinite(lam) and lam > 0.0):
        raise fail("ostwald", ostwald, "must be a finite number > 0")
    t, _, _ = _signals(recording)
    forcing = forcing_periods(recording, p)
    multi = len(forcing) > 1
    others = tuple(x for x in forcing if abs(x - p) > 1e-6 * p)
    cond = condition(recording, p, delay=delay, response_time=response_time,
                     flow_correction=flow_correction)
    # whole periods of the whole waveform: of every sine of a multi-forcing test
    # the flow checks (flow_correction="auto") refuse a time axis that is not
    # strictly increasing
    w0, w1, wnotes = analysis_window(t, common_period(forcing), discard, window,
                                     increasing=True if flow_correction == "auto" else None)
    rec = cond.recording
    if multi and meth == "auto":
        meth = "tidal"
        wnotes = wnotes + [
            f"multi-forcing test: the tidal result at {p:g} s is reported (the model-based "
            "fit of one compartment fits the whole inspired waveform and so cannot tell the "
            "periods apart; istlung.fit_lung fits the lung behind them)"]
    if meth in ("auto", "model"):
        # the model-based fit models the analyser response instead of deconvolving
        taus = analyser_time_constants(cond.info)
        model_in = (cond.aligned, taus[0] if len(taus) == 1 else taus)
        if meth == "auto":
            res = _auto(rec, model_in, p, (w0, w1), lam, options, cond.breaths,
                        cond.cumulative)
        else:
            res = _dispatch(model_in[0], "model", p, (w0, w1), lam,
                            dict(options, response_time=model_in[1]))
    else:
        res = _dispatch(rec, meth, p, (w0, w1), lam, options, others, cond.breaths,
                        cond.cumulative)
    res.conditioning = dict(cond.info)
    if res.method == "model" and options.get("fit_analyser"):
        res.conditioning["delay_s"] = (cond.info.get("delay_s", 0.0)
                                       + res.diagnostics.get("delay_adjust_s", 0.0))
        res.conditioning["response_time_s"] = res.diagnostics.get("response_time_s", 0.0)
        res.conditioning["analyser_source"] = "refined by the model-based fit"
    pnotes, pwarns = _period_notes(recording, p, source, multi, flow_correction, cond)
    res.period_source = source
    res.notes = pnotes + cond.notes + wnotes + res.notes
    res.warnings = pwarns + cond.warnings + res.warnings
    res.diagnostics["delay_s"] = res.conditioning.get("delay_s", 0.0)
    judge(res, strict=strict)
    return res


def _period_notes(recording, p: float, source: str, multi: bool, flow_correction: str,
                  cond) -> tuple[list[str], list[str]]:
    """The note of an estimated period, or the warning of a given period that
    disagrees with the inspired concentration's (checked with the flow
    corrections, ``flow_correction="auto"``, for a single-forcing test; a
    metadata period is the recording system's own and is not checked;
    ``cond``: the :func:`condition` result, whose breaths are those of the
    recording's flow when it kept them and did not invert the flow, and its
    running sums of the recording's concentration)."""
    if source not in ("given", "metadata"):
        return [f"forcing period {p:g} s, {source}"], []
    if source != "given" or multi or flow_correction != "auto":
        return [], []
    breaths = cond.breaths if cond.info.get("inspiration_sign") == 1 else None
    msg = check_period(recording, p, breaths, cond.fn2o_sums)
    return [], ([] if msg is None else [f"{UNRELIABLE} {msg} (the period is {source})"])


def _as_recording(recording, reader: dict):
    """A Recording from a Recording, path, table or arrays, with reading options.

    Reading options given with a Recording describe its arrays (for example
    ``flow_unit="L/min"`` for a flow in L/min): it is read again as a table.
    """
    if isinstance(recording, Recording):
        if not reader:
            return recording
        frame = recording.to_frame()
        return as_recording(frame, **reader)
    return as_recording(recording, **reader)


def analysis_window(t: np.ndarray, period: float, discard: float | None = None,
                    window: float | None = None, *,
                    increasing: bool | None = None) -> tuple[float, float, list[str]]:
    """The analysis window ``(start, end)`` [s] for a recording of sample times ``t``.

    Defaults: discard one forcing period; analyse as many whole periods as
    the rest holds. A recording whose last sample falls just short of a whole
    period (54,000 samples at 100 Hz end at 539.99 s, not 540 s) still counts
    that period: the end may lie up to :data:`WINDOW_SLACK` of a period (at
    least two sample intervals) beyond the last sample, where only the last,
    incomplete breath is lost, which the analysis drops anyway.

    Parameters
    ----------
    t : array, [s]
        Sample times.
    period : float, [s]
        Forcing period.
    discard, window : float, optional, [s]
        Given values (each checked against the recording).
    increasing : bool, optional
        Whether ``t`` is known to be strictly increasing (True once the
        conditioning's checks passed it); None: looked at where it matters
        (:func:`window_slack`).

    Returns
    -------
    (start, end, notes)
        Window [s] and notes on how it was chosen.

    Raises
    ------
    IstlungError
        Less than one forcing period (or the given window) after the discard.
    """
    t0, t_last = float(t[0]), float(t[-1])
    span = t_last - t0
    slack = window_slack(t, period, increasing)
    notes: list[str] = []
    if discard is None:
        discard = period
    if discard >= span:
        raise IstlungError(f"discard = {discard:g} s leaves nothing of the recording, which "
                           f"lasts {span:g} s")
    rest = span - discard
    if window is None:
        n = math.floor((rest + slack) / period)
        if n < 1:
            raise IstlungError(f"after discarding {discard:g} s the recording holds "
                               f"{rest:g} s, less than one forcing period ({period:g} s): "
                               "record longer or discard less (--discard)")
        window = n * period
        notes.append(f"analysis window {t0 + discard:g}-{t0 + discard + window:g} s: "
                     f"{n} whole forcing period(s) after discarding {discard:g} s")
    elif window > rest + slack:
        raise IstlungError(f"discard + window = {discard:g} + {window:g} = "
                           f"{discard + window:g} s exceeds the recording, which lasts "
                           f"{span:g} s (t = {t0:g} to {t_last:g} s): shorten the window to at "
                           f"most {rest:g} s")
    return t0 + discard, t0 + discard + window, notes


def window_slack(t: np.ndarray, period: float, increasing: bool | None = None) -> float:
    """How far [s] a window may end beyond the last sample: :data:`WINDOW_SLACK` of a
    period, at least two median sample intervals of ``t``.

    The median is computed only when it can matter. For a strictly increasing
    ``t`` at least half of the ``n - 1`` intervals are at or above their
    median, so the median is at most ``2 (t[-1] - t[0]) / (n - 1)``; that
    bound is mostly far below the period's share. ``increasing``: whether
    ``t`` is known to be strictly increasing (None: checked here, when the
    bound is used).
    """
    base = WINDOW_SLACK * period
    if t.size < 2:
        return max(base, 0.0)
    t = np.ascontiguousarray(t, dtype=float)
    bound = 2.0 * (float(t[-1]) - float(t[0])) / (t.size - 1)
    if 2.0 * bound <= base and (_kernels.strictly_increasing(t) if increasing is None
                                else increasing):
        return base
    return max(base, 2.0 * float(np.median(np.diff(t))))


def _auto(rec, model_in, p, win, lam, options, detected=None, cumulative=None) -> ISTResult:
    """Model-based result with the tidal one beside it (method ``"auto"``).

    ``model_in`` is the recording the model-based fit gets and the analyser
    response time it models; ``detected`` the breaths of ``rec``'s flow and
    ``cumulative`` its breath-table integrals when known (see
    :func:`window_breaths`).
    """
    classic = {k: v for k, v in options.items() if k in _OPTIONS["tidal"]}
    model_opts = {k: v for k, v in options.items() if k in _MODEL_OPTIONS}
    model_opts["response_time"] = model_in[1]
    tidal = None
    try:
        tidal = _dispatch(rec, "tidal", p, win, lam, classic, detected=detected,
                          cumulative=cumulative)
    except IstlungError as exc:
        tidal_error = str(exc)
    if tidal is not None and "x0" not in model_opts:
        x0 = (tidal.vd, tidal.elv, tidal.qp)
        if all(math.isfinite(v) and v > 0 for v in x0):
            model_opts["x0"] = x0
    try:
        model = _dispatch(model_in[0], "model", p, win, lam, model_opts)
    except IstlungError as exc:
        if tidal is None:
            raise IstlungError(f"both methods failed: model: {exc}; tidal: "
                               f"{tidal_error}") from None
        tidal.warnings.append(f"the model-based fit failed ({exc}); the tidal result is "
                              "reported")
        tidal.methods = {"tidal": tidal.summary()}
        return tidal
    model.methods = {"model": model.summary()}
    if tidal is None:
        model.warnings.append(f"the tidal cross-check failed ({tidal_error})")
        return model
    model.methods["tidal"] = tidal.summary()
    worst = 0.0
    parts = []
    for name in ("vd", "elv", "qp"):
        a, b = getattr(model, name), getattr(tidal, name)
        rel = abs(b - a) / abs(a) if a else math.inf
        worst = max(worst, rel)
        if rel > CROSS_CHECK:
            parts.append(f"{name} {a:.3g} (model) vs {b:.3g} (tidal)")
    model.diagnostics["cross_check_max_rel"] = worst
    if parts:
        level = UNRELIABLE + " " if worst > CROSS_CHECK_UNRELIABLE else ""
        model.warnings.append(f"{level}the model-based and tidal methods disagree by more "
                              f"than {100 * CROSS_CHECK:g} %: " + "; ".join(parts))
    return model


def _dispatch(recording, meth, p, win, lam, options, others=(), detected=None,
              cumulative=None) -> ISTResult:
    """Run ``meth`` on the window ``win`` [s]; ``detected``: the breaths of the
    recording's flow, ``cumulative`` its breath-table integrals, when known (see
    :func:`window_breaths`)."""
    t, q, f = _signals(recording)
    w0, w1 = win
    if meth == "model":
        t0 = float(t[0])
        return model_fit(recording, period=p, discard=w0 - t0, window=w1 - w0, ostwald=lam,
                         **options)
    guard = int(bool((recording.meta or {}).get("delay_corrected_s")))
    return _classic(t, q, f, meth, p, (w0, w1), lam, options, _volume(recording, t), guard,
                    others=others, detected=detected, cumulative=cumulative)


#: Smallest inspired amplitude at a period of a multi-forcing test, as a share of
#: the largest at its periods, below which that sine is taken to be absent.
MIN_FORCING_SHARE = 0.05


def _check_forcing(table, valid, period: float, others) -> None:
    """Refuse a period of a multi-forcing test that the inspired series (of the valid
    breaths of ``table``) does not show."""
    periods = (period, *others)
    t = 0.5 * (table["t_start"][valid] + table["t_end"][valid])
    ws = [2.0 * math.pi / x for x in periods]
    fit = fit_sine(t, table["fi_mean"][valid], ws[0], drift=True, others=tuple(ws[1:]))
    c = fit["coef"]
    amps = [math.hypot(c[1], c[2])] + [math.hypot(c[4 + 2 * k], c[5 + 2 * k])
                                       for k in range(len(others))]
    if not amps[0] >= MIN_FORCING_SHARE * max(amps):
        raise IstlungError(
            f"the inspired N2O shows no sine at {period:g} s (amplitude {amps[0]:.2g}, "
            f"against {max(amps):.2g} at the other periods): check the forcing periods "
            f"given ({', '.join(f'{x:g}' for x in sorted(periods))} s)")


def _volume(recording, t):
    """The recording's volume column when it has the samples' shape (whether the
    breath integrals use it, :func:`~istlung.analysis.breaths.breath_volume`
    decides: not without a finite change)."""
    v = getattr(recording, "volume_l", None)
    if v is None:
        return None
    v = np.asarray(v, dtype=float)
    return v if v.shape == t.shape else None


class WindowBreaths:
    """What the classic methods need of a recording's breaths for one window.

    ``table``: the :class:`~istlung.analysis.breaths.BreathArrays` of the
    breaths inside the window; ``integrals``: the recording's
    :class:`~istlung.analysis.breaths.Integrals` (for the fresh-gas integral);
    ``n_recording``: breaths in the whole recording; ``hysteresis`` [L/s]:
    of the detection.
    """

    __slots__ = ("table", "integrals", "n_recording", "hysteresis")

    def __init__(self, table: BreathArrays, integrals: Integrals, n_recording: int,
                 hysteresis: float) -> None:
        self.table = table
        self.integrals = integrals
        self.n_recording = int(n_recording)
        self.hysteresis = float(hysteresis)


def _fractions(options: dict) -> tuple[float, float]:
    etf = options.get("end_tidal_fraction", END_TIDAL_FRACTION)
    eif = options.get("end_inspired_fraction", END_TIDAL_FRACTION)
    if type(etf) is float and type(eif) is float and 0.0 < etf <= 1.0 and 0.0 < eif <= 1.0:
        return etf, eif
    for name, frac in (("end_tidal_fraction", etf), ("end_inspired_fraction", eif)):
        if not (np.isfinite(frac) and 0.0 < frac <= 1.0):
            raise IstlungError(f"{name} = {frac!r} is invalid: must lie in (0, 1]")
    return float(etf), float(eif)


def window_breaths(t, q, f, v, options: dict, w0: float, w1: float,
                   guard: int = 0, detected=None, cumulative=None) -> WindowBreaths:
    """Detect the breaths of a recording and tabulate those inside ``[w0, w1]`` [s].

    One compiled call (:func:`istlung.analysis._kernels.classic_pass`; with the
    breaths known :func:`~istlung.analysis._kernels.window_table`, with the
    cumulative integrals known too
    :func:`~istlung.analysis._kernels.window_table_of`): the
    numbers of :func:`~istlung.analysis.breaths.detect_breaths` and
    :func:`~istlung.analysis.breaths.breath_table` (options ``hysteresis``,
    ``min_phase_s``, ``end_tidal_fraction``, ``end_inspired_fraction``; ``v``
    the volume signal or None; ``guard`` the end-tidal guard). The window
    bounds are taken as given (the caller adds its tolerance).

    ``detected``: ``(i_insp, i_exp, i_end, hysteresis)``, the
    :func:`~istlung.analysis.breaths.detect_breaths` breaths of this ``t`` and
    ``q`` with the default hysteresis and shortest phase, when known (the
    conditioning detected them); used only when ``options`` ask for those
    defaults. ``cumulative``: ``(cq, cqf)``, the
    :func:`~istlung.analysis._kernels.cumulative` integrals of these samples
    with the volume signal ``v`` over the whole recording, all finite, when
    known (:attr:`~istlung.analysis.conditioning.Conditioned.cumulative`);
    used with ``detected`` when ``v`` is the signal integrated.
    """
    t = np.ascontiguousarray(t, dtype=float)
    q = np.ascontiguousarray(q, dtype=float)
    f = np.ascontiguousarray(f, dtype=float)
    # the checks of detect_breaths and breath_table, in their order (breaths detected
    # already were detected on a checked time axis)
    if detected is None and not _kernels.strictly_increasing(t):
        raise IstlungError(TIME_AXIS_ERROR)
    h = _detect_options(options.get("hysteresis"), options.get("min_phase_s", 0.2))
    etf, eif = _fractions(options)
    vol, use_v = breath_volume(v, t)
    min_phase = float(options.get("min_phase_s", 0.2))
    if detected is not None and math.isnan(h) and min_phase == DEFAULT_MIN_PHASE_S:
        i0, i1, i2, h = detected
        if cumulative is not None and use_v and cumulative[0].size == t.size:
            first, stop, cq, cqf, bad, vals, valid = _kernels.window_table_of(
                t, q, f, vol, use_v, *cumulative, i0, i1, i2, float(w0), float(w1), etf, eif,
                int(guard))
        else:
            first, stop, cq, cqf, bad, vals, valid = _kernels.window_table(
                t, q, f, vol, use_v, i0, i1, i2, float(w0), float(w1), etf, eif, int(guard))
    else:
        (i0, i1, i2, h, first, stop, cq, cqf, bad, vals,
         valid) = _kernels.classic_pass(t, q, f, vol, use_v, h, HYSTERESIS_FRACTION,
                                        min_phase, float(w0), float(w1), etf, eif,
                                        int(guard))
    ig = Integrals.of_arrays(t, q, f, vol, use_v, cq, cqf, bad)
    table = table_arrays(i0[first:stop], i1[first:stop], i2[first:stop], vals, valid, etf,
                         eif)
    return WindowBreaths(table, ig, i0.size, h)


def _fn2o_varies(n: int, lo: float, hi: float, w0: float, w1: float) -> None:
    """The errors of a window [s] whose ``n`` finite fn2o samples, from ``lo`` to
    ``hi``, are none or do not vary."""
    if n == 0:
        raise IstlungError(f"fn2o has no finite samples in the analysis window [{w0:g}, "
                           f"{w1:g}] s")
    if float(hi - lo) <= 1e-9:
        raise IstlungError(f"fn2o is constant ({lo:g}) in the analysis window [{w0:g}, "
                           f"{w1:g}] s: the IST needs a sinusoidally forced inspired "
                           "concentration")


def _check_breaths(meth: str, period: float, win, tol: float, wb: WindowBreaths,
                   options: dict, others=()) -> tuple[np.ndarray, int, float, float, float]:
    """Validity mask, valid count, mean breath duration [s], mean inspired volume
    [L] and its coefficient of variation of the window
    (:func:`~istlung.analysis._kernels.window_stats`); the errors of too few
    breaths, a sine of a multi-forcing test that is absent (``others``: its
    other periods), or a period the breaths cannot resolve."""
    w0, w1 = win
    h = wb.hysteresis
    if wb.n_recording == 0:
        raise IstlungError(f"no breaths detected in flow_l_s: a breath needs the flow to rise "
                           f"above +{h:.3g} L/s (inspiration) and fall below -{h:.3g} L/s "
                           "(expiration), each phase lasting at least "
                           f"{options.get('min_phase_s', 0.2):g} s")
    table = wb.table
    valid = np.asarray(table["valid"], dtype=bool)
    # the window's breath table (its columns of one length)
    n_valid, tb_mean, vt_mean, vt_cv = _kernels.window_stats(
        valid, np.ascontiguousarray(table["duration_s"], dtype=float),
        np.ascontiguousarray(table["vi_l"], dtype=float))
    drift = bool(options.get("drift", True))
    need = MIN_EQUATIONS + 1 if meth == "tidal" else n_coefficients(drift, len(others)) + 1
    if others and meth == "tidal":
        need = max(need, n_coefficients(True, len(others)) + 1)
    if n_valid < need:
        raise IstlungError(f"the analysis window [{w0:g}, {w1:g}] s holds {n_valid} valid "
                           f"breath(s) ({wb.n_recording} in the whole recording): the {meth} "
                           f"method needs at least {need}")
    if others:
        _check_forcing(wb.table, valid, period, others)
    wlen = w1 - w0
    if period > wlen + tol:
        raise IstlungError(f"period = {period:g} s is longer than the analysis window "
                           f"({wlen:g} s): the window must hold at least one forcing period")
    if period < MIN_BREATHS_PER_PERIOD * tb_mean * (1.0 - 1e-9):
        raise IstlungError(f"period = {period:g} s is shorter than "
                           f"{MIN_BREATHS_PER_PERIOD:g} breaths (mean breath {tb_mean:.3g} s, "
                           f"so at least {MIN_BREATHS_PER_PERIOD * tb_mean:.3g} s): the "
                           "breath-by-breath series cannot resolve the forcing")
    return valid, n_valid, tb_mean, vt_mean, vt_cv


def _classic(t, q, f, meth: str, period: float, win: tuple[float, float], lam: float,
             options: dict, v=None, guard: int = 0,
             breaths: WindowBreaths | None = None, others=(), detected=None,
             cumulative=None) -> ISTResult:
    """Tidal and sinusoid methods: breaths, Bohr deadspace, fit, warnings.

    ``others``: the other forcing periods of a multi-forcing test [s]; the
    fits then separate the sines and give this ``period``'s ELV and Qp.

    ``breaths``: the :func:`window_breaths` of this window, when the caller
    has them already (a trend detects and tabulates the breaths once for the
    whole recording); default: computed here, from the breaths ``detected``
    and the integrals ``cumulative`` when known (see :func:`window_breaths`).
    """
    w0, w1 = win
    warns: list[str] = []
    tol = _EPS * max(1.0, abs(w1))
    # the window's samples (np.searchsorted) and the range of fn2o there, in one call
    _fn2o_varies(*_kernels.window_range(t, np.ascontiguousarray(f, dtype=float), w0 - tol,
                                        w1 + tol)[2:], w0, w1)
    wb = breaths if breaths is not None else window_breaths(t, q, f, v, options, w0 - tol,
                                                            w1 + tol, guard, detected,
                                                            cumulative)
    table = wb.table
    valid, n_valid, tb_mean, vt_mean, vt_cv = _check_breaths(meth, period, win, tol, wb,
                                                             options, others)
    n_invalid = len(table) - n_valid
    if n_invalid:
        warns.append(f"{n_invalid} invalid breath(s) dropped from the window (non-finite "
                     "flow or concentration samples, or a non-positive volume)")
    wlen = w1 - w0
    n_periods = wlen / period
    if n_periods < MIN_PERIODS - 1e-9:
        warns.append(f"the window holds {n_periods:.3g} forcing periods ({wlen:g} s / "
                     f"{period:g} s): at least {MIN_PERIODS:g} are recommended")
    if vt_cv > MAX_VT_CV:
        warns.append(f"unstable tidal volume: the coefficient of variation of the inspired "
                     f"volume is {100 * vt_cv:.1f} % (above {100 * MAX_VT_CV:g} %)")

    if options.get("vd") is not None:
        vd, vd_se = _known_deadspace(options["vd"], vt_mean), 0.0
    else:
        vd, vd_se = bohr_deadspace(table)
        if not (0.0 < vd < vt_mean):
            warns.append(f"implausible deadspace: the Bohr regression gives vd = {vd:.3g} L, "
                         f"outside (0, mean tidal volume {vt_mean:.3g} L)")

    etf, eif = table.attrs["end_tidal_fraction"], table.attrs["end_inspired_fraction"]
    diag = dict(hysteresis=wb.hysteresis, end_tidal_fraction=float(etf),
                end_inspired_fraction=float(eif), n_invalid=n_invalid,
                n_breaths_recording=wb.n_recording, vt_mean=vt_mean, vt_cv=vt_cv,
                breath_period_mean=tb_mean, periods_in_window=n_periods)
    fit = _fit(meth, table, wb, vd, vd_se, period, lam, options, warns, others)
    warns.extend(fit.pop("warnings", []))
    diag.update({k: v for k, v in fit.items() if k not in ("elv", "qp", "elv_se", "qp_se")})
    return ISTResult(vd=vd, elv=fit["elv"], qp=fit["qp"], vd_se=vd_se, elv_se=fit["elv_se"],
                     qp_se=fit["qp_se"], method=meth, period=period, n_breaths=n_valid,
                     window=(w0, w1), breaths=table, diagnostics=diag, warnings=warns)


def _known_deadspace(value, vt_mean: float) -> float:
    """A deadspace given by the user [L], checked against the breaths' tidal volume."""
    vd = _number("vd", value, positive=True, unit="L")
    if vd >= vt_mean:
        raise fail("vd", vd, f"must be below the mean tidal volume of the window "
                   f"({vt_mean:.3g} L) [L]")
    return vd


def _fit(meth: str, table: BreathArrays, wb: WindowBreaths, vd: float, vd_se: float,
         period: float, lam: float, options: dict, warns: list, others=()) -> dict:
    """The tidal or sinusoid fit of the window's table, with its poor-fit warnings."""
    recirc = {k: options[k] for k in ("recirculation", "body") if k in options}

    def fresh() -> np.ndarray:
        out = wb.integrals.fresh(table["i_insp"], table["i_exp"], table["i_end"], vd)
        table["fresh_l"] = out
        return out

    if meth == "tidal":
        fit = tidal_fit(table, fresh(), vd, ostwald=lam, period=period, others=others,
                        **recirc)
        if not fit["r2"] >= MIN_R2:
            warns.append(f"{UNRELIABLE} poor fit: the tidal breath-pair regression has "
                         f"r2 = {fit['r2']:.3f} (below {MIN_R2:g})")
        return fit
    kw = {k: options[k] for k in ("inspired_time", "lung_model") if k in options}
    kw.setdefault("lung_model", "continuous" if "inspired_time" in kw else SINUSOID_LUNG_MODEL)
    if kw["lung_model"] == "per_breath" and "inspired_time" in kw:
        raise IstlungError("inspired_time applies to lung_model='continuous' only (the "
                           "per-breath model times each breath's fresh gas itself)")
    if kw["lung_model"] == "per_breath":
        kw["fresh"] = fresh()
    fit = sinusoid_fit(table, period, vd, ostwald=lam, drift=bool(options.get("drift", True)),
                       vd_se=vd_se, **kw, others=others, **recirc)
    for key, label in (("r2_et", "end-tidal"), ("r2_insp", "inspired")):
        if not fit[key] >= MIN_R2:
            warns.append(f"{UNRELIABLE} poor fit: the {label} sine fit has r2 = "
                         f"{fit[key]:.3f} (below {MIN_R2:g})")
    return fit


def analyse_periods(recording, periods=None, method: str = "auto", **options) -> dict:
    """Analyse a multi-forcing test at each of its forcing periods.

    Parameters
    ----------
    recording : Recording, path, DataFrame or dict of arrays
        One recording whose inspired concentration is a sum of sines.
    periods : sequence of float, optional, [s]
        Its forcing periods; default ``recording.meta['period']`` (without
        it, the one period :func:`~istlung.analysis.period.estimate_period`
        finds; a sum of sines is refused there, naming its periods). Given
        periods replace the metadata's.
    method : str
        As in :func:`analyse` (``"auto"``: the tidal method for a
        multi-forcing test, see there).
    **options
        Further options of :func:`analyse`, used at every period.

    Returns
    -------
    dict
        ``results`` (period [s] -> :class:`ISTResult`, shortest period first)
        and ``ratios``: ``periods`` ``[short, long]`` (the shortest and the
        longest period), ``elv_ratio`` = ELV(short)/ELV(long) and
        ``qp_ratio`` = Qp(short)/Qp(long) (ELV60/ELV180 and Qp60/Qp180 for a
        60 s + 180 s test).

    Examples
    --------
    >>> import istlung
    >>> rec = istlung.simulate("normal", istlung.Protocol(period=(60.0, 180.0)))
    >>> out = istlung.analyse_periods(rec, method="tidal")
    >>> round(out["ratios"]["elv_ratio"], 2)
    1.0
    """
    reader = {k: options.pop(k) for k in list(options) if k in READER_OPTIONS}
    rec = _as_recording(recording, reader)
    if periods is None:
        # without the metadata's periods, the one period found from the data (a
        # multi-forcing test is refused there, naming its periods)
        plist = _meta_periods(rec) or (estimate_period(rec).period,)
    else:
        plist = tuple(_period(rec, p) for p in np.atleast_1d(np.asarray(periods, float)))
        if len(plist) > 1:
            rec = dataclasses.replace(rec, meta=dict(rec.meta or {}, period=plist))
    plist = tuple(sorted(plist))
    results = {p: analyse(rec, period=p, method=method, **options) for p in plist}
    ratios = {}
    if len(plist) >= 2:
        a, b = results[plist[0]], results[plist[-1]]
        ratios = {"periods": [plist[0], plist[-1]], "elv_ratio": a.elv / b.elv,
                  "qp_ratio": a.qp / b.qp}
    return {"results": results, "ratios": ratios}


analyze = analyse
