"""Figure of a trend: VD, ELV and Qp with their standard errors over time."""

from __future__ import annotations

import numpy as np

from istlung.errors import IstlungError


def plot_trend(trend, path=None, *, title: str | None = None):
    """Plot a trend table of :func:`istlung.analysis.trend.analyse_trend`.

    Parameters
    ----------
    trend : pandas.DataFrame
        Columns ``t_mid`` [s], ``vd_l``, ``elv_l`` [L], ``qp_l_min`` [L/min],
        their standard errors and ``quality``.
    path : str or path-like, optional
        Where to save (``.png``, ``.pdf``, ``.svg``), written atomically.
    title : str, optional
        Figure title (default: method, period and window from ``trend.attrs``).

    Returns
    -------
    matplotlib.figure.Figure
        Three panels on a time axis in minutes: each window's value at its
        middle with ± 1 SE bars; windows flagged ``check`` or
        ``unreliable`` drawn hollow, failed windows marked on the time axis.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if trend is None or len(trend) == 0:
        raise IstlungError("the trend has no windows to plot")
    fig = Figure(figsize=(9, 7), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 1, sharex=True)
    tm = trend["t_mid"].to_numpy(dtype=float) / 60.0
    quality = trend["quality"].astype(str).to_numpy()
    ok = quality != "failed"
    good = quality == "good"
    for ax, (col, se, label, color) in zip(axes, (
            ("vd_l", "vd_se_l", "VD [L]", "tab:blue"),
            ("elv_l", "elv_se_l", "ELV [L]", "tab:green"),
            ("qp_l_min", "qp_se_l_min", "Qp [L/min]", "tab:red")), strict=True):
        y = trend[col].to_numpy(dtype=float)
        e = trend[se].to_numpy(dtype=float)
        e = np.where(np.isfinite(e), e, 0.0)
        ax.errorbar(tm[ok], y[ok], yerr=e[ok], fmt="none", ecolor=color, alpha=0.5, lw=0.8)
        ax.plot(tm[ok & good], y[ok & good], "o", ms=3.5, color=color, label="good")
        flagged = ok & ~good
        if flagged.any():
            ax.plot(tm[flagged], y[flagged], "o", ms=3.5, mfc="none", color=color,
                    label="check / unreliable")
        if (~ok).any():
            lo = np.nanmin(y[ok]) if ok.any() else 0.0
            ax.plot(tm[~ok], np.full((~ok).sum(), lo), "x", color="0.4", label="failed")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (window middle) [min]")
    a = getattr(trend, "attrs", {}) or {}
    if title is None and a:
        title = (f"IST trend, {a.get('method', '')} method, period {a.get('period_s', 0):g} s, "
                 f"windows of {a.get('window_s', 0):g} s every {a.get('step_s', 0):g} s")
    if title:
        axes[0].set_title(title)
    if path is not None:
        from istlung.plotting.signals import save_figure

        save_figure(fig, path)
    return fig
