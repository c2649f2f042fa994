"""Plot the recorded signals: flow, volume and mouth N2O with the inspired sine."""

from __future__ import annotations

from collections.abc import Sequence
from os import PathLike

import numpy as np

from istlung.errors import IstlungError
from istlung.io import by_extension
from istlung.io._atomic import atomic_path

#: File extensions :func:`save_figure` writes, and the matplotlib format of each.
PLOT_FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}


def end_tidal_points(time, flow, f) -> tuple[np.ndarray, np.ndarray]:
    """End-tidal samples: the last mouth concentration of each expiration.

    An expiration is a maximal run of samples with ``flow <= 0`` that is
    followed by inspiration (a sample with ``flow > 0``). A run still going at
    the end of the record is not complete and gives no point.

    Parameters
    ----------
    time : array_like, shape (n,), [s]
        Sample times.
    flow : array_like, shape (n,), [L/s]
        Mouth flow, positive on inspiration.
    f : array_like, shape (n,), [fraction]
        Mouth tracer concentration.

    Returns
    -------
    t_et : ndarray, [s]
        Time of each end-tidal sample.
    f_et : ndarray, [fraction]
        End-tidal concentration.

    Raises
    ------
    IstlungError
        If the inputs are not one-dimensional arrays of equal length.
    """
    t = np.asarray(time, dtype=float)
    q = np.asarray(flow, dtype=float)
    c = np.asarray(f, dtype=float)
    if t.ndim != 1 or q.shape != t.shape or c.shape != t.shape:
        raise IstlungError(
            f"time, flow and f must be 1-D arrays of equal length (shapes {t.shape}, "
            f"{q.shape}, {c.shape})"
        )
    expiring = q <= 0.0
    idx = np.flatnonzero(expiring[:-1] & ~expiring[1:])
    return t[idx], c[idx]


def inspired_sine(recording, time=None) -> np.ndarray | None:
    """Inspired concentration ``mean + amplitude sin(2 pi t / period)`` [fraction].

    Parameters
    ----------
    recording : Recording
        Its ``meta['protocol']`` must hold ``mean`` and ``amplitude`` [fraction]
        and ``meta['period']`` the forcing period [s].
    time : array_like, optional, [s]
        Times to evaluate at (default: the recording's sample times).

    Returns
    -------
    ndarray or None
        None when the metadata lack any of the three values.
    """
    meta = recording.meta or {}
    proto = meta.get("protocol")
    period = meta.get("period")
    if not isinstance(proto, dict) or period is None:
        return None
    try:
        mean = float(proto["mean"])
        amp = float(proto["amplitude"])
        period = float(period)
    except (KeyError, TypeError, ValueError):
        return None
    if not (np.isfinite(mean) and np.isfinite(amp) and np.isfinite(period) and period > 0):
        return None
    t = np.asarray(recording.time_s if time is None else time, dtype=float)
    return mean + amp * np.sin(2.0 * np.pi * t / period)


def plot_recording(recording, path: str | PathLike | None = None, *, ax=None):
    """Plot flow, volume and mouth N2O of a recording on a shared time axis.

    Parameters
    ----------
    recording : Recording
        Signals ``time_s`` [s], ``flow_l_s`` [L/s], ``volume_l`` [L] and
        ``fn2o`` [fraction]. If ``meta`` carries the protocol's ``mean`` and
        ``amplitude`` and the ``period`` [s], the inspired sine is overlaid on
        the N2O panel.
    path : str or path-like, optional
        Also save the figure here, atomically; the format follows the
        extension (``.png``, ``.pdf``, ``.svg``).
    ax : sequence of three matplotlib Axes, or one Axes, optional
        Draw into these instead of a new figure: three Axes receive the flow,
        volume and N2O panels; a single Axes receives the N2O panel only.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn on (a new one unless ``ax`` is given). New figures use
        the non-interactive Agg canvas and are not registered with pyplot.

    Raises
    ------
    IstlungError
        Unsupported file extension, or ``ax`` neither one nor three Axes.
    OSError
        The file cannot be written.
    """
    if path is not None:
        plot_format(path)  # reject a bad extension before drawing
    t = np.asarray(recording.time_s, dtype=float)
    if ax is None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=(10.0, 7.5), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(3, 1, sharex=True)
    else:
        axes = list(ax) if isinstance(ax, Sequence) or isinstance(ax, np.ndarray) else [ax]
        if len(axes) not in (1, 3):
            raise IstlungError(f"ax must be one Axes or a sequence of three, got {len(axes)}")
        fig = axes[0].figure
    if len(axes) == 3:
        a_flow, a_vol, a_f = axes
        a_flow.plot(t, recording.flow_l_s, color="tab:blue", lw=0.6)
        a_flow.axhline(0.0, color="0.6", lw=0.5)
        a_flow.set_ylabel("flow [L/s]")
        a_vol.plot(t, recording.volume_l, color="tab:green", lw=0.6)
        a_vol.set_ylabel("volume [L]")
        title = _title(recording)
        if title:
            a_flow.set_title(title)
    else:
        (a_f,) = axes
    a_f.plot(t, recording.fn2o, color="tab:gray", lw=0.6, label="mouth")
    fi = inspired_sine(recording, t)
    if fi is not None:
        a_f.plot(t, fi, color="tab:orange", lw=1.2, label="inspired")
    t_et, f_et = end_tidal_points(t, recording.flow_l_s, recording.fn2o)
    if t_et.size:
        a_f.plot(t_et, f_et, ls="none", marker="o", ms=2.5, color="tab:red",
                 label="end-tidal")
    a_f.set_ylabel("N2O [fraction]")
    a_f.set_xlabel("time [s]")
    a_f.legend(loc="upper right", fontsize="small")
    if path is not None:
        save_figure(fig, path)
    return fig


def plot_format(path: str | PathLike) -> str:
    """matplotlib format for ``path`` by its extension; IstlungError if unsupported."""
    return by_extension(path, PLOT_FORMATS, "plot file")


def save_figure(fig, path: str | PathLike) -> None:
    """Save ``fig`` atomically (temporary file beside ``path``, then rename).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or path-like
        Target; ``.png``, ``.pdf`` or ``.svg``.

    Raises
    ------
    IstlungError
        Unsupported extension.
    OSError
        The file cannot be written.
    """
    fmt = plot_format(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=120 if fmt == "png" else "figure")


def _title(recording) -> str:
    meta = recording.meta or {}
    parts = []
    if meta.get("subject"):
        parts.append(f"subject {meta['subject']}")
    if recording.period is not None:
        parts.append(f"period {recording.period:g} s")
    return ", ".join(parts)
