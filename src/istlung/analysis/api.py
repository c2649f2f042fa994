"""analyse(): the Inspired Sinewave Test analysis of one recording (MODEL.md section 10).

The pipeline, each step a public function of its own module::

    detect_breaths -> breath_table -> bohr_deadspace -> tidal_fit | sinusoid_fit -> ISTResult

Checks, in this order (each an :class:`~istlung.errors.IstlungError` with one
message): unknown method or option; the period (given, or the recording's
``meta['period']``; finite and > 0); the window (``discard >= 0``,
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

import math

import numpy as np

from istlung.analysis.breaths import (
    END_TIDAL_FRACTION,
    breath_table,
    detect_breaths,
    fresh_inspired_integral,
)
from istlung.analysis.deadspace import bohr_deadspace
from istlung.analysis.result import ISTResult
from istlung.analysis.sinusoid import n_coefficients, sinusoid_fit
from istlung.analysis.tidal import MIN_EQUATIONS, tidal_fit
from istlung.errors import IstlungError, fail
from istlung.parameters.protocol import OSTWALD_N2O

METHODS = ("tidal", "sinusoid", "model")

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

_COMMON_OPTIONS = ("hysteresis", "min_phase_s", "end_tidal_fraction", "end_inspired_fraction")
_OPTIONS = {
    "tidal": _COMMON_OPTIONS + ("recirculation", "body"),
    "sinusoid": _COMMON_OPTIONS + ("drift", "inspired_time", "recirculation", "body"),
}

# time comparisons at the window edges tolerate round-off of sample times
_EPS = 1e-9


def _period(recording, period) -> float:
    if period is None:
        period = (getattr(recording, "meta", None) or {}).get("period")
        if period is None:
            raise IstlungError("period is not given and recording.meta has no 'period': pass "
                               "the forcing period, e.g. analyse(recording, period=180.0) [s]")
    try:
        p = float(period)
    except (TypeError, ValueError):
        raise fail("period", period, "must be a number > 0 [s]") from None
    if not (math.isfinite(p) and p > 0.0):
        raise fail("period", p, "must be a finite number > 0 [s]")
    return p


def _number(name: str, value, *, positive: bool) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise fail(name, value, "must be a number [s]") from None
    if not math.isfinite(v) or (v <= 0.0 if positive else v < 0.0):
        raise fail(name, v, f"must be a finite number {'> 0' if positive else '>= 0'} [s]")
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


def analyse(recording, period: float | None = None, method: str = "tidal",
            discard: float = 180.0, window: float = 360.0, *, ostwald: float = OSTWALD_N2O,
            delay: float | str = 0.0, **options) -> ISTResult:
    """Analyse an Inspired Sinewave Test recording.

    Parameters
    ----------
    recording : Recording
        Mouth ``time_s`` [s], ``flow_l_s`` [L/s] (positive on inspiration) and
        ``fn2o`` [fraction]. Simulation ground truth is never used.
    period : float, optional, [s]
        Forcing period; default ``recording.meta['period']``.
    method : {"tidal", "sinusoid", "model"}
        ``"tidal"``: breath-by-breath balloon-on-a-straw mass balance
        (:func:`~istlung.analysis.tidal.tidal_fit`); ``"sinusoid"``:
        continuous-ventilation amplitude and phase
        (:func:`~istlung.analysis.sinusoid.sinusoid_fit`); both take the
        deadspace from the Bohr regression
        (:func:`~istlung.analysis.deadspace.bohr_deadspace`). ``"model"``:
        :func:`istlung.analysis.model_fit.model_fit`, which receives
        ``recording, period, discard, window, ostwald`` and ``options``.
    discard : float, [s]
        Time skipped from the start of the recording (transient).
    window : float, [s]
        Length of the analysis window ``[t0 + discard, t0 + discard + window]``
        (``t0`` = first sample time). A breath belongs to the window when the
        sample times of its first sample and of the first sample of the next
        breath both lie in it.
    ostwald : float, [-]
        Blood-gas partition coefficient ``λ`` of the tracer.
    delay : float or "auto", [s]
        Analyser transport delay removed before the analysis
        (:func:`~istlung.analysis.preprocess.shift_concentration`); ``"auto"``
        estimates it from the recording
        (:func:`~istlung.analysis.preprocess.estimate_delay`). The delay used
        is reported in ``diagnostics["delay_s"]``.
    **options
        ``hysteresis`` [L/s], ``min_phase_s`` [s] (:func:`detect_breaths`),
        ``end_tidal_fraction``, ``end_inspired_fraction`` [-]
        (:func:`breath_table`); sinusoid only:
        ``drift`` (bool, default True), ``inspired_time``; tidal and
        sinusoid: ``recirculation`` (``"standard"``, default: the mixed-venous
        tracer returning from the body, or ``"none"``: a constant
        mixed-venous level, the classic method) and ``body`` (the Body of
        the recirculation, default the standard 70 kg man).

    Returns
    -------
    ISTResult
        ``vd`` [L], ``elv`` [L], ``qp`` [L/min], their standard errors, the
        window's breath table, diagnostics and warnings.

    Raises
    ------
    IstlungError
        See the module notes for the list of checks.

    Examples
    --------
    >>> import istlung
    >>> from istlung.analysis import analyse
    >>> rec = istlung.simulate("normal", istlung.Protocol(period=180.0))
    >>> res = analyse(rec)               # tidal method, 180 s discarded, 360 s analysed
    >>> round(res.vd, 2), round(res.elv, 1)
    (0.15, 2.6)
    """
    meth = str(method).strip().lower() if isinstance(method, str) else method
    if meth not in METHODS:
        raise fail("method", method, "allowed methods are " + ", ".join(map(repr, METHODS)))
    if meth in _OPTIONS:
        unknown = sorted(set(options) - set(_OPTIONS[meth]))
        if unknown:
            raise IstlungError(f"unknown option(s) {', '.join(unknown)} for method {meth!r}: "
                               f"allowed are {', '.join(_OPTIONS[meth])}")
    p = _period(recording, period)
    discard = _number("discard", discard, positive=False)
    window = _number("window", window, positive=True)
    lam = float(ostwald)
    if not (math.isfinite(lam) and lam > 0.0):
        raise fail("ostwald", ostwald, "must be a finite number > 0")
    _signals(recording)
    from istlung.analysis.preprocess import prepare

    recording, delay_used = prepare(recording, delay)
    res = _dispatch(recording, meth, p, discard, window, lam, options)
    if isinstance(res, ISTResult):
        res.diagnostics["delay_s"] = delay_used
    return res


def _dispatch(recording, meth, p, discard, window, lam, options) -> ISTResult:
    t, q, f = _signals(recording)
    t0, t_last = float(t[0]), float(t[-1])
    w0, w1 = t0 + discard, t0 + discard + window
    span = t_last - t0
    if w1 > t_last + _EPS * max(1.0, abs(t_last)):
        raise IstlungError(f"discard + window = {discard:g} + {window:g} = {discard + window:g} "
                           f"s exceeds the recording, which lasts {span:g} s (t = {t0:g} to "
                           f"{t_last:g} s): shorten the window to at most {span - discard:g} s")
    if meth == "model":
        from istlung.analysis.model_fit import model_fit

        return model_fit(recording, period=p, discard=discard, window=window, ostwald=lam,
                         **options)
    return _classic(t, q, f, meth, p, (w0, w1), lam, options)


def _classic(t, q, f, meth: str, period: float, win: tuple[float, float], lam: float,
             options: dict) -> ISTResult:
    """Tidal and sinusoid methods: breaths, Bohr deadspace, fit, warnings."""
    w0, w1 = win
    warns: list[str] = []
    tol = _EPS * max(1.0, abs(w1))
    a = np.searchsorted(t, w0 - tol, side="left")
    b = np.searchsorted(t, w1 + tol, side="right")
    fw = f[a:b]
    fw = fw[np.isfinite(fw)]
    if fw.size == 0:
        raise IstlungError(f"fn2o has no finite samples in the analysis window [{w0:g}, "
                           f"{w1:g}] s")
    if float(fw.max() - fw.min()) <= 1e-9:
        raise IstlungError(f"fn2o is constant ({fw[0]:g}) in the analysis window [{w0:g}, "
                           f"{w1:g}] s: the IST needs a sinusoidally forced inspired "
                           "concentration")

    det = {k: options[k] for k in ("hysteresis", "min_phase_s") if k in options}
    breaths = detect_breaths(t, q, **det)
    h = breaths.attrs.get("hysteresis", float("nan"))
    if len(breaths) == 0:
        raise IstlungError(f"no breaths detected in flow_l_s: a breath needs the flow to rise "
                           f"above +{h:.3g} L/s (inspiration) and fall below -{h:.3g} L/s "
                           "(expiration), each phase lasting at least "
                           f"{options.get('min_phase_s', 0.2):g} s")
    ts, te = t[breaths["i_insp"].to_numpy()], t[breaths["i_end"].to_numpy()]
    inside = (ts >= w0 - tol) & (te <= w1 + tol)
    etf = options.get("end_tidal_fraction", END_TIDAL_FRACTION)
    eif = options.get("end_inspired_fraction", END_TIDAL_FRACTION)
    table = breath_table(t, q, f, breaths[inside].reset_index(drop=True),
                         end_tidal_fraction=etf, end_inspired_fraction=eif)
    valid = table["valid"].to_numpy()
    n_valid = int(valid.sum())
    drift = bool(options.get("drift", True))
    need = MIN_EQUATIONS + 1 if meth == "tidal" else n_coefficients(drift) + 1
    if n_valid < need:
        raise IstlungError(f"the analysis window [{w0:g}, {w1:g}] s holds {n_valid} valid "
                           f"breath(s) ({len(breaths)} in the whole recording): the {meth} "
                           f"method needs at least {need}")
    n_invalid = len(table) - n_valid
    if n_invalid:
        warns.append(f"{n_invalid} invalid breath(s) dropped from the window (non-finite "
                     "flow or concentration samples, or a non-positive volume)")

    good = table[valid]
    tb_mean = float(good["duration_s"].mean())
    wlen = w1 - w0
    if period > wlen + tol:
        raise IstlungError(f"period = {period:g} s is longer than the analysis window "
                           f"({wlen:g} s): the window must hold at least one forcing period")
    if period < MIN_BREATHS_PER_PERIOD * tb_mean:
        raise IstlungError(f"period = {period:g} s is shorter than "
                           f"{MIN_BREATHS_PER_PERIOD:g} breaths (mean breath {tb_mean:.3g} s, "
                           f"so at least {MIN_BREATHS_PER_PERIOD * tb_mean:.3g} s): the "
                           "breath-by-breath series cannot resolve the forcing")
    n_periods = wlen / period
    if n_periods < MIN_PERIODS - 1e-9:
        warns.append(f"the window holds {n_periods:.3g} forcing periods ({wlen:g} s / "
                     f"{period:g} s): at least {MIN_PERIODS:g} are recommended")
    vi = good["vi_l"].to_numpy()
    vt_mean = float(vi.mean())
    vt_cv = float(vi.std(ddof=1) / vt_mean) if vi.size > 1 else 0.0
    if vt_cv > MAX_VT_CV:
        warns.append(f"unstable tidal volume: the coefficient of variation of the inspired "
                     f"volume is {100 * vt_cv:.1f} % (above {100 * MAX_VT_CV:g} %)")

    vd, vd_se = bohr_deadspace(table)
    if not (0.0 < vd < vt_mean):
        warns.append(f"implausible deadspace: the Bohr regression gives vd = {vd:.3g} L, "
                     f"outside (0, mean tidal volume {vt_mean:.3g} L)")

    diag = dict(hysteresis=h, end_tidal_fraction=float(etf),
                end_inspired_fraction=float(eif), n_invalid=n_invalid,
                n_breaths_recording=len(breaths), vt_mean=vt_mean, vt_cv=vt_cv,
                breath_period_mean=tb_mean, periods_in_window=n_periods)
    recirc = {k: options[k] for k in ("recirculation", "body") if k in options}
    if meth == "tidal":
        fresh = fresh_inspired_integral(t, q, f, table, vd)
        table["fresh_l"] = fresh
        fit = tidal_fit(table, fresh, vd, ostwald=lam, period=period, **recirc)
        if not fit["r2"] >= MIN_R2:
            warns.append(f"poor fit: the tidal breath-pair regression has r2 = {fit['r2']:.3f} "
                         f"(below {MIN_R2:g})")
    else:
        kw = {"inspired_time": options["inspired_time"]} if "inspired_time" in options else {}
        fit = sinusoid_fit(table, period, vd, ostwald=lam, drift=drift, vd_se=vd_se, **kw,
                           **recirc)
        for key, label in (("r2_et", "end-tidal"), ("r2_insp", "inspired")):
            if not fit[key] >= MIN_R2:
                warns.append(f"poor fit: the {label} sine fit has r2 = {fit[key]:.3f} (below "
                             f"{MIN_R2:g})")
    warns.extend(fit.pop("warnings", []))
    diag.update({k: v for k, v in fit.items() if k not in ("elv", "qp", "elv_se", "qp_se")})
    return ISTResult(vd=vd, elv=fit["elv"], qp=fit["qp"], vd_se=vd_se, elv_se=fit["elv_se"],
                     qp_se=fit["qp_se"], method=meth, period=period, n_breaths=n_valid,
                     window=(w0, w1), breaths=table, diagnostics=diag, warnings=warns)


analyze = analyse
