"""The report of one analysed recording: a self-contained HTML page.

What a respiratory laboratory checks before it trusts a result, on one page
with no external resources (inline CSS, figures as base64 PNG, no scripts):

* the result (VD, ELV, Qp with standard errors) and the quality table:
  quality, warnings, notes, analyser delay and response time, volume balance
  before and after the correction, the window, the breaths, and the
  cross-check of the methods;
* the signals (flow, volume, N2O) of the whole recording with the analysis
  window, and a stretch of a few breaths with the breath marks (start of
  inspiration and of expiration) and the end-tidal points;
* the fits and their residuals: the breath series with their fitted sines,
  the tidal breath-pair regression (predicted against recorded and the
  residual of each breath), and, for the model-based fit, the predicted
  against the recorded expired N2O over a stretch with the residual.

The signals shown are the conditioned ones the analysis used (flow positive
on inspiration in L/s, N2O as a fraction, aligned for the analyser delay).
"""

from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path

import numpy as np
import pandas as pd

from istlung.analysis.api import analyse
from istlung.analysis.conditioning import analyser_time_constants, condition
from istlung.analysis.model_fit import prepare_drive, time_constants
from istlung.analysis.tidal import mixed_venous_levels, tidal_pairs
from istlung.errors import IstlungError
from istlung.io._atomic import atomic_path
from istlung.model.artefacts import analyser
from istlung.model.engine import simulate_driven
from istlung.parameters import Subject
from istlung.parameters.protocol import OSTWALD_N2O
from istlung.report.html import CSS, _fmt, _table

#: Length of the stretch of signals shown in detail, in mean breaths.
STRETCH_BREATHS = 6

#: Most points drawn per line of the whole-recording figure.
MAX_POINTS = 20_000

_EXTRA_CSS = """
.q-good { color: #175; font-weight: bold; } .q-check { color: #a60; font-weight: bold; }
.q-unreliable, .q-failed { color: #a12; font-weight: bold; }
ul.warn li { color: #a12; } ul.notes li { color: #444; }
"""


def _png(fig, caption: str) -> str:
    """A figure as an inline base64 PNG with its caption."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    data = base64.b64encode(buf.getvalue()).decode("ascii")
    return (f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _new_figure(n: int, height: float = 2.3, sharex: bool = True):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, height * n), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 1, sharex=sharex)
    return fig, np.atleast_1d(axes)


def _conditioned(recording, result, flow_correction: str):
    """The conditioned recording the analysis used (delay and response as found)."""
    # a delay refined by the model-based fit (fit_analyser) is applied inside the fit
    delay = float(result.delay_s) - float(result.diagnostics.get("delay_adjust_s", 0.0))
    return condition(recording, float(result.period), delay=max(delay, 0.0),
                     response_time=analyser_time_constants(result.conditioning),
                     flow_correction=flow_correction)


# --------------------------------------------------------------------------- figures


def _signals_figure(rec, window) -> str:
    t = np.asarray(rec.time_s, dtype=float)
    k = max(1, int(math.ceil(t.size / MAX_POINTS)))
    fig, (a_q, a_v, a_f) = _new_figure(3)
    for ax, y, label, color in ((a_q, rec.flow_l_s, "flow [L/s]", "tab:blue"),
                                (a_v, rec.volume_l, "volume [L]", "tab:green"),
                                (a_f, rec.fn2o, "N2O [fraction]", "tab:gray")):
        ax.plot(t[::k], np.asarray(y, dtype=float)[::k], color=color, lw=0.5)
        ax.axvspan(window[0], window[1], color="tab:orange", alpha=0.08)
        ax.set_ylabel(label)
    a_q.set_title("Conditioned signals of the whole recording; shaded: the analysis window")
    a_f.set_xlabel("time [s]")
    return _png(fig, "Flow (positive on inspiration), volume and mouth N2O over the whole "
                     "recording" + (f" (every {k}th sample drawn)" if k > 1 else "")
                + f"; the analysis window {window[0]:g}-{window[1]:g} s is shaded.")


def _stretch(b: pd.DataFrame, window) -> tuple[float, float]:
    """A stretch of :data:`STRETCH_BREATHS` breaths in the middle of the window [s]."""
    if b is None or len(b) == 0:
        mid = 0.5 * (window[0] + window[1])
        return mid - 15.0, mid + 15.0
    k0 = max(0, len(b) // 2 - STRETCH_BREATHS // 2)
    k1 = min(len(b) - 1, k0 + STRETCH_BREATHS - 1)
    return float(b["t_start"].iloc[k0]) - 0.5, float(b["t_end"].iloc[k1]) + 0.5


def _breaths_figure(rec, b: pd.DataFrame, span) -> str:
    t = np.asarray(rec.time_s, dtype=float)
    s = (t >= span[0]) & (t <= span[1])
    fig, (a_q, a_v, a_f) = _new_figure(3, 2.0)
    a_q.plot(t[s], rec.flow_l_s[s], color="tab:blue", lw=0.9)
    a_q.axhline(0.0, color="0.6", lw=0.5)
    a_v.plot(t[s], rec.volume_l[s], color="tab:green", lw=0.9)
    a_f.plot(t[s], rec.fn2o[s], color="tab:gray", lw=0.9, label="mouth N2O")
    bb = b[(b["t_start"] >= span[0]) & (b["t_end"] <= span[1])] if b is not None else b
    if bb is not None and len(bb):
        for ax in (a_q, a_v, a_f):
            for x in bb["t_start"]:
                ax.axvline(x, color="tab:purple", lw=0.7, alpha=0.7)
            for x in bb["t_exp"]:
                ax.axvline(x, color="tab:purple", lw=0.7, ls=":", alpha=0.7)
        a_f.plot(bb["t_end"], bb["fet"], "o", color="tab:red", ms=5, label="end-tidal F_E'")
        if "fi_end" in bb:
            a_f.plot(bb["t_exp"], bb["fi_end"], "s", color="tab:orange", ms=4,
                     label="end-inspired")
    a_q.set_ylabel("flow [L/s]")
    a_v.set_ylabel("volume [L]")
    a_f.set_ylabel("N2O [fraction]")
    a_f.set_xlabel("time [s]")
    a_f.legend(loc="upper right", fontsize=8)
    a_q.set_title("A stretch of breaths: solid lines start inspiration, dotted ones "
                  "expiration")
    return _png(fig, f"Breath marks and end-tidal points, {span[0]:.1f}-{span[1]:.1f} s "
                     "(the middle of the analysis window).")


def _tidal_equations(res, ostwald: float):
    """Breath-pair equations of a tidal result: times, recorded and predicted [L tracer]."""
    b = res.breaths
    if b is None or "fresh_l" not in b:
        return None
    n = tidal_pairs(b)
    fet = b["fet"].to_numpy(dtype=float)
    ve = b["ve_l"].to_numpy(dtype=float)
    dur = b["duration_s"].to_numpy(dtype=float)
    fresh = b["fresh_l"].to_numpy(dtype=float)
    ok = np.isfinite(fresh[n]) & np.isfinite(fet[n]) & np.isfinite(fet[n - 1]) \
        & np.isfinite(ve[n])
    n = n[ok]
    if n.size < 3:
        return None
    d = res.diagnostics
    y = ve[n] * fet[n] - res.vd * fet[n - 1] - fresh[n]
    if d.get("recirculation") == "standard":
        h = d.get("h_abs", 0.0) * np.exp(1j * math.radians(d.get("h_phase_deg", 0.0)))
        fv = mixed_venous_levels(b, res.period, complex(h))["fv"][n]
    else:
        valid = b["valid"].to_numpy(dtype=bool) & np.isfinite(fet)
        fv = np.full(n.size, float(np.mean(fet[valid])))
    pred = res.elv * (fet[n - 1] - fet[n]) + ostwald * (res.qp / 60.0) * dur[n] * (fv - fet[n])
    return b["t_end"].to_numpy(dtype=float)[n], y, pred


def _tidal_figure(res, ostwald: float) -> str:
    eq = _tidal_equations(res, ostwald)
    if eq is None:
        return "<p><em>The tidal regression could not be drawn.</em></p>"
    tn, y, pred = eq
    fig, (a_y, a_r) = _new_figure(2, 2.4)
    a_y.plot(tn, y * 1000.0, "o", ms=3, color="tab:blue", label="recorded")
    a_y.plot(tn, pred * 1000.0, "-", lw=1, color="tab:red", label="fitted")
    a_y.set_ylabel("tracer [mL]")
    a_y.legend(loc="upper right", fontsize=8)
    a_r.plot(tn, (y - pred) * 1000.0, "o", ms=3, color="0.3")
    a_r.axhline(0.0, color="0.6", lw=0.5)
    a_r.set_ylabel("residual [mL]")
    a_r.set_xlabel("time (end of breath) [s]")
    r2 = res.diagnostics.get("r2")
    a_y.set_title("Tidal breath-pair mass balance: "
                  "V_E F_E'(n) - V_D F_E'(n-1) - fresh inspired tracer"
                  + (f" (r2 = {r2:.4f})" if isinstance(r2, float) else ""))
    return _png(fig, "Tidal method: the tracer balance of each breath pair, recorded and as "
                     f"fitted with VD {res.vd:.3f} L, ELV {res.elv:.3f} L, Qp "
                     f"{res.qp:.3f} L/min, and the residual of each breath.")


def _model_prediction(rec, res, tau, ostwald: float, body=None):
    """Mouth N2O predicted by the fitted one-compartment model, driven as the fit is
    (:func:`istlung.analysis.model_fit.prepare_drive`), with the analyser response
    and any residual delay the fit applied."""
    t0 = float(rec.time_s[0])
    w0, w1 = res.window
    d = prepare_drive(rec, w0 - t0, w1 - w0, tau)
    subj = Subject(vd=res.vd, va=res.elv, vt=2.0 * res.vd + 0.1, ti=0.5, rr=30.0, gamma=1.0,
                   shunt=0.0, cardiac_output=res.qp, body=body, name="fit")
    fm, _ = simulate_driven(subj, d.t, d.flow, d.fi, volume_l=d.vol, ostwald=ostwald,
                            initial_f=d.fbar)
    shift = float(res.diagnostics.get("delay_adjust_s", 0.0))
    if shift != 0.0:
        fm = np.interp(d.t - shift, d.t, fm)
    for stage in time_constants(tau):   # every stage of the analyser, as the fit
        fm = analyser(fm, 1.0 / float(np.median(np.diff(d.t))), 0.0, stage)
    return d.t, d.f, fm, ~(d.flow > 0)


def _model_figure(rec_aligned, res, tau, ostwald: float, span) -> str:
    try:
        pred = _model_prediction(rec_aligned, res, tau, ostwald)
    except (IstlungError, ValueError) as exc:
        return f"<p><em>The model-based prediction could not be drawn: {html.escape(str(exc))}" \
               "</em></p>"
    if pred is None:
        return "<p><em>The model-based prediction could not be drawn.</em></p>"
    t, f, fm, expiring = pred
    s = (t >= span[0]) & (t <= span[1])
    e = s & expiring
    fig, (a_f, a_r) = _new_figure(2, 2.4)
    a_f.plot(t[s], f[s], color="0.5", lw=0.8, label="recorded")
    a_f.plot(t[e], fm[e], ".", ms=2, color="tab:red", label="model, expiration")
    a_f.set_ylabel("N2O [fraction]")
    a_f.legend(loc="upper right", fontsize=8)
    a_r.plot(t[e], (f[e] - fm[e]) * 100.0, ".", ms=2, color="0.3")
    a_r.axhline(0.0, color="0.6", lw=0.5)
    a_r.set_ylabel("residual [% N2O]")
    a_r.set_xlabel("time [s]")
    rms = res.diagnostics.get("rms")
    a_f.set_title("Model-based fit: recorded and predicted expired N2O"
                  + (f" (residual RMS over the window {100 * rms:.3g} % N2O)"
                     if isinstance(rms, float) else ""))
    return _png(fig, "The fitted one-compartment model driven by the recorded flow and "
                     "inspired N2O: its expired N2O against the recorded one (the samples "
                     f"the fit uses), {span[0]:.1f}-{span[1]:.1f} s, and the residual.")


# --------------------------------------------------------------------------- tables


def _quality_rows(res) -> pd.DataFrame:
    c = res.conditioning or {}
    w0, w1 = res.window
    rows = [
        ("quality", res.quality),
        ("method", res.method),
        ("forcing period [s]", res.period),
        ("analysis window [s]", f"{_fmt(w0)} – {_fmt(w1)}"),
        ("valid breaths in the window", res.n_breaths),
        ("analyser delay [s]", f"{res.delay_s:.3f} ({c.get('delay_source', '–')})"),
        ("analyser response time [s]", f"{res.response_time_s:.3f} "
                                       f"({c.get('response_source', '–')})"),
        ("10–90 % rise time [s]", c.get("rise_time_10_90_s")),
        ("volume balance before correction [%]", c.get("volume_balance_pct")),
        ("volume balance after correction [%]", c.get("volume_balance_corrected_pct")),
        ("balance correction", c.get("balance_correction", "–")),
        ("flow offset removed [L/s]", c.get("flow_offset_l_s")),
        ("expiratory gain [-]", c.get("expiratory_gain")),
        ("inspiration sign of the file", c.get("inspiration_sign")),
        ("N2O scale applied", c.get("concentration_scale")),
        ("median tidal volume [L]", c.get("vt_l")),
    ]
    for key, label in (("r2", "tidal fit r2"), ("r2_et", "end-tidal sine r2"),
                       ("rms", "model residual RMS [fraction]"),
                       ("cross_check_max_rel", "largest model–tidal difference [-]")):
        if key in res.diagnostics:
            rows.append((label, res.diagnostics[key]))
    return pd.DataFrame(rows, columns=["item", "value"])


def _methods_table(res) -> str:
    if not res.methods:
        return ""
    rows = []
    for m, s in res.methods.items():
        rows.append(dict(method=m, vd=s.get("vd_l"), vd_se=s.get("vd_se_l"), elv=s.get("elv_l"),
                         elv_se=s.get("elv_se_l"), qp=s.get("qp_l_min"),
                         qp_se=s.get("qp_se_l_min"), n=s.get("n_breaths"),
                         warnings=len(s.get("warnings") or [])))
    df = pd.DataFrame(rows)
    return ("<h3>Method cross-check</h3>"
            + _table(df, left=("method",), headers=dict(vd="VD [L]", vd_se="SE", elv="ELV [L]",
                                                        elv_se="SE", qp="Qp [L/min]",
                                                        qp_se="SE", n="breaths")))


def _list(items, cls: str, empty: str) -> str:
    if not items:
        return f"<p>{html.escape(empty)}</p>"
    return f"<ul class='{cls}'>" + "".join(f"<li>{html.escape(str(i))}</li>"
                                           for i in items) + "</ul>"


def _head(title: str) -> list[str]:
    return ["<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
            f"<title>{html.escape(title)}</title>",
            f"<style>{CSS}{_EXTRA_CSS}</style></head><body>",
            f"<h1>{html.escape(title)}</h1>"]


def _result_section(res) -> list[str]:
    vals = pd.DataFrame([
        dict(quantity="deadspace VD", value=res.vd, se=res.vd_se, unit="L"),
        dict(quantity="effective lung volume ELV", value=res.elv, se=res.elv_se, unit="L"),
        dict(quantity="pulmonary blood flow Qp", value=res.qp, se=res.qp_se, unit="L/min"),
    ])
    q = html.escape(str(res.quality))
    return [f"<p class='box'>Quality: <span class='q-{q}'>{q}</span>. {res.method} method, "
            f"forcing period {_fmt(res.period)} s, window {_fmt(res.window[0])}–"
            f"{_fmt(res.window[1])} s, {res.n_breaths} breaths.</p>",
            _table(vals, left=("quantity", "unit"), headers=dict(se="SE"))]


def render_report(result, recording, *, title: str | None = None,
                  flow_correction: str = "auto", ostwald: float = OSTWALD_N2O) -> str:
    """HTML text of the report of one analysed recording (see the module notes).

    Parameters
    ----------
    result : ISTResult
        The analysis of ``recording`` (:func:`istlung.analysis.analyse`).
    recording : Recording
        The recording as read (it is conditioned again here with the delay
        and response time the analysis found, to show the signals it used).
    title : str, optional
        Page title (default: the recording's source name).
    flow_correction : {"auto", "none"}
        As given to the analysis.
    ostwald : float, [-]
        Blood-gas partition coefficient the analysis used.

    Returns
    -------
    str
        A complete HTML document without external resources.
    """
    from istlung.plotting.analysis import plot_ist

    res = result
    name = title or str((recording.meta or {}).get("source") or "recording")
    cond = _conditioned(recording, res, flow_correction)
    rec = cond.recording
    b = res.breaths
    span = _stretch(b, res.window)
    parts = _head(f"IST analysis: {name}")
    parts += _result_section(res)
    parts += ["<h2>Quality</h2>",
              _table(_quality_rows(res), left=("item", "value"), headers={}),
              "<h3>Warnings</h3>", _list(res.warnings, "warn", "None."),
              "<h3>What was done to the recording</h3>", _list(res.notes, "notes", "Nothing."),
              _methods_table(res)]
    parts += ["<h2>Signals</h2>", _signals_figure(rec, res.window),
              _breaths_figure(rec, b, span)]
    parts += ["<h2>Fits and residuals</h2>"]
    try:
        fig = plot_ist(res)
        parts.append(_png(fig, "Breath series of the window: end-tidal and mean inspired N2O "
                               "of each breath with sines fitted at the forcing period; "
                               "inspired and expired volume of each breath."))
    except IstlungError as exc:
        parts.append(f"<p><em>{html.escape(str(exc))}</em></p>")
    tidal = res if res.method == "tidal" else _tidal_for_report(rec, res)
    if tidal is not None:
        parts.append(_tidal_figure(tidal, ostwald))
    if res.method == "model":
        tau = analyser_time_constants(res.conditioning)
        model_rec = cond.aligned if cond.aligned is not None else rec
        parts.append(_model_figure(model_rec, res, tau if model_rec is cond.aligned else 0.0,
                                   ostwald, span))
    parts.append("</body></html>")
    return "\n".join(parts)


def _tidal_for_report(rec, res):
    """The tidal analysis of the same conditioned window (for its regression figure)."""
    t0 = float(rec.time_s[0])
    try:
        return analyse(rec, period=res.period, method="tidal", discard=res.window[0] - t0,
                       window=res.window[1] - res.window[0], delay=0.0, response_time=0.0,
                       flow_correction="none", strict=False)
    except IstlungError:
        return None


def write_report(result, recording, path, *, title: str | None = None,
                 flow_correction: str = "auto", ostwald: float = OSTWALD_N2O) -> None:
    """Write :func:`render_report` to ``path`` (UTF-8), atomically.

    Raises
    ------
    IstlungError
        The file cannot be written (naming ``path``).
    """
    text = render_report(result, recording, title=title, flow_correction=flow_correction,
                         ostwald=ostwald)
    _write(text, path)


def _write(text: str, path) -> None:
    target = Path(path)
    try:
        with atomic_path(target) as tmp:
            tmp.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise IstlungError(f"cannot write {str(target)!r}: {exc.strerror or exc}") from None


def render_trend_report(trend, recording, *, title: str | None = None) -> str:
    """HTML text of the report of a trend (:func:`istlung.analysis.trend.analyse_trend`).

    The recording's signals, the conditioning applied, the figure of VD, ELV
    and Qp over time and the table of every window.
    """
    from istlung.plotting.trend import plot_trend

    a = trend.attrs
    name = title or str((recording.meta or {}).get("source") or "recording")
    c = a.get("conditioning", {})
    cond = condition(recording, a["period_s"], delay=a["delay_s"],
                     response_time=analyser_time_constants(c) if c else a["response_time_s"])
    rec = cond.recording
    span = (float(trend["t_start"].min()), float(trend["t_end"].max()))
    n_bad = int((trend["quality"] == "failed").sum())
    info = pd.DataFrame([
        ("method", a.get("method")), ("forcing period [s]", a.get("period_s")),
        ("window length [s]", a.get("window_s")), ("step [s]", a.get("step_s")),
        ("windows", len(trend)), ("failed windows", n_bad),
        ("analyser delay [s]", a.get("delay_s")),
        ("analyser response time [s]", a.get("response_time_s")),
        ("volume balance before correction [%]", c.get("volume_balance_pct")),
        ("volume balance after correction [%]", c.get("volume_balance_corrected_pct")),
        ("balance correction", c.get("balance_correction", "–")),
    ], columns=["item", "value"])
    parts = _head(f"IST trend: {name}")
    parts += ["<h2>Trend</h2>",
              _png(plot_trend(trend), "VD, ELV and Qp of each window at its middle, ± 1 SE; "
                                      "hollow: quality check or unreliable; x: failed."),
              "<h2>Quality</h2>", _table(info, left=("item", "value")),
              "<h3>Warnings of the whole recording</h3>",
              _list(a.get("warnings"), "warn", "None."),
              "<h3>What was done to the recording</h3>",
              _list(a.get("notes"), "notes", "Nothing."),
              "<h2>Signals</h2>", _signals_figure(rec, span),
              "<h2>Windows</h2>",
              _table(trend, left=("quality", "warning"))]
    parts.append("</body></html>")
    return "\n".join(parts)


def write_trend_report(trend, recording, path, *, title: str | None = None) -> None:
    """Write :func:`render_trend_report` to ``path`` (UTF-8), atomically."""
    _write(render_trend_report(trend, recording, title=title), path)
