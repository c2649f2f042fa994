"""Figure of an IST analysis: the breath series and their fitted sinusoids."""

from __future__ import annotations

import numpy as np

from istlung.errors import IstlungError


def _sinusoid(t: np.ndarray, y: np.ndarray, period: float):
    """Least-squares ``M + a sin wt + b cos wt + c t``; returns a callable."""
    w = 2.0 * np.pi / period
    t0 = float(np.mean(t))

    def design(tt):
        tt = np.asarray(tt, dtype=float)
        return np.column_stack([np.ones_like(tt), np.sin(w * tt), np.cos(w * tt), tt - t0])

    coef, *_ = np.linalg.lstsq(design(t), y, rcond=None)
    return lambda tt: design(tt) @ coef


def plot_ist(result, path=None, *, title: str | None = None):
    """Plot an :class:`~istlung.analysis.result.ISTResult`.

    Parameters
    ----------
    result : ISTResult
        An analysis whose ``breaths`` table holds ``t_start``, ``t_exp``,
        ``t_end``, ``fet`` and ``fi_mean``.
    path : str or path-like, optional
        Where to save (``.png``, ``.pdf``, ``.svg``), written atomically.
    title : str, optional
        Figure title (default: method, period and the recovered values).

    Returns
    -------
    matplotlib.figure.Figure
        Top: end-tidal and mean inspired N2O of each breath with fitted
        sinusoids (mean, sine, cosine and linear drift at the forcing period).
        Bottom: inspired and expired volume of each breath.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    b = result.breaths
    if b is None or len(b) == 0:
        raise IstlungError("this result has no breath table to plot")
    if "valid" in b:
        b = b[b["valid"]]
    fig = Figure(figsize=(9, 6), constrained_layout=True)
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    t_et = b["t_end"].to_numpy()
    t_in = 0.5 * (b["t_start"].to_numpy() + b["t_exp"].to_numpy())
    fet = b["fet"].to_numpy()
    fin = b["fi_mean"].to_numpy()
    tt = np.linspace(min(t_in.min(), t_et.min()), max(t_in.max(), t_et.max()), 400)
    ax1.plot(t_in, fin, "o", ms=3, color="tab:orange", label="inspired (breath mean)")
    ax1.plot(t_et, fet, "o", ms=3, color="tab:red", label="end-tidal")
    if len(b) >= 5:
        ax1.plot(tt, _sinusoid(t_in, fin, result.period)(tt), color="tab:orange", lw=1)
        ax1.plot(tt, _sinusoid(t_et, fet, result.period)(tt), color="tab:red", lw=1)
    ax1.set_ylabel("N2O [fraction]")
    ax1.legend(loc="upper right", fontsize=8)
    ax2.plot(b["t_start"], b["vi_l"], ".", label="inspired")
    ax2.plot(b["t_start"], b["ve_l"], ".", label="expired")
    ax2.set_ylabel("volume [L]")
    ax2.set_xlabel("time [s]")
    ax2.legend(loc="upper right", fontsize=8)
    ax1.set_title(title or (f"{result.method} method, period {result.period:g} s: "
                            f"VD {result.vd:.3f} L, ELV {result.elv:.2f} L, "
                            f"Qp {result.qp:.2f} L/min"))
    if path is not None:
        from istlung.plotting.signals import save_figure

        save_figure(fig, path)
    return fig
