"""Figure of lungs fitted over a population: recovered against true."""

from __future__ import annotations

import numpy as np

from istlung.analysis.compartments import FIT_FRACTIONS


def plot_lung_fits(fits, n: int, groups):
    """Recovered against true fractions and spread indices over a population.

    Parameters
    ----------
    fits : pandas.DataFrame
        The ``lung_fits`` table of :func:`~istlung.studies.heterogeneity_study`
        (``fit_*`` and ``true_*`` columns, ``*_identifiable``, ``group``,
        ``status``).
    n : int
        Compartments fitted.
    groups : sequence of str
        The groups, in their colour order.

    Returns
    -------
    matplotlib.figure.Figure
        Five panels: each fraction of every compartment (filled where the
        fit calls it identifiable) and the two spread indices, recovered
        against true, with the identity line.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ok = fits[fits["status"] == "ok"]
    fig = Figure(figsize=(16.0, 3.8))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 5)
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.16, top=0.86, wspace=0.35)
    panels = [(name, name.replace("_", " ")) for name, _ in FIT_FRACTIONS]
    panels += [("sd_log_sv", "SD log specific ventilation"), ("sd_log_vq", "SD log V/Q")]
    for ax, (key, label) in zip(axes, panels, strict=True):
        for g_i, g in enumerate(groups):
            rows = ok[ok["group"] == g]
            colour = f"C{g_i}"
            if key.startswith("sd_"):
                ax.scatter(rows[f"true_{key}"], rows[f"fit_{key}"], s=10, color=colour,
                           label=g)
                continue
            for j in range(1, n + 1):
                known = rows[f"{key}_{j}_identifiable"].astype(bool)
                x, y = rows[f"true_{key}_{j}"], rows[f"fit_{key}_{j}"]
                ax.scatter(x[known], y[known], s=10, color=colour,
                           label=g if j == 1 else None)
                ax.scatter(x[~known], y[~known], s=10, facecolors="none",
                           edgecolors=colour)
        lims = [0.0, 1.0] if not key.startswith("sd_") else [0.0, max(
            1e-3, float(np.nanmax(ok[[f"true_{key}", f"fit_{key}"]].to_numpy(float))))]
        ax.plot(lims, lims, color="0.5", lw=0.8)
        ax.set_xlabel(f"true {label}")
        ax.set_ylabel(f"recovered {label}")
    axes[0].legend(fontsize=8, frameon=False)
    fig.suptitle(f"Lungs fitted with {n} compartments (filled: identifiable; fractions "
                 f"only for subjects with {n} true compartments)", fontsize=10)
    return fig
