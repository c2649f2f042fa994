"""Figures of the studies (docs/studies.md): Morris, regression and group ratios; and
the Markdown of the Morris Table 2 (:func:`table2_markdown`).

Each takes the study's tables and the study's labels as arguments; the panels
have fixed margins (:func:`panel_figure`) and fixed title positions, so that
saving a figure measures no text.
"""

from __future__ import annotations

import numpy as np

from istlung.parameters.morris import FACTOR_LABELS, FACTORS


def panel_figure(width: float, height: float, ncols: int, *, left: float = 0.75,
                 right: float = 0.2, bottom: float = 0.6, top: float = 0.4,
                 gap: float = 0.9):
    """A figure of ``ncols`` panels side by side, with fixed margins (not measured from the
    drawn labels at every save, as ``layout="constrained"`` does: about 0.3 s a figure).

    Parameters
    ----------
    width, height : float, [in]
        Figure size.
    ncols : int
        Panels in the row.
    left, right, bottom, top, gap : float, [in]
        Margins around the row of panels (y label and ticks on the left, x label
        at the bottom, title on top) and the space between two panels.

    Returns
    -------
    fig : matplotlib.figure.Figure
    axes : numpy.ndarray of Axes
        The ``ncols`` panels, left to right.
    """
    from matplotlib.figure import Figure

    panel = (width - left - right - (ncols - 1) * gap) / ncols
    fig = Figure(figsize=(width, height))
    fig.subplots_adjust(left=left / width, right=1.0 - right / width, bottom=bottom / height,
                        top=1.0 - top / height, wspace=gap / panel)
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    return fig, axes


def plot_mu_sigma(table, outputs, labels: dict, bounds):
    """The mu*-sigma plot: one panel per output, log-log axes, factors labelled.

    Parameters
    ----------
    table : pandas.DataFrame
        Morris statistics: ``output``, ``factor``, ``mu_star``, ``sigma``.
    outputs : sequence of str
        Outputs, one panel each (``"qp"`` in [L/min], the others in [L]).
    labels : dict
        Output -> label for the panel titles.
    bounds : sequence of (float, str)
        Class boundaries ``sigma / mu*`` and the class below each, drawn as
        dashed lines (parallel on log-log axes).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    fig, axes = panel_figure(13, 4.6, len(outputs), left=0.95, right=0.6, gap=1.05)
    for ax, o in zip(axes, outputs, strict=True):
        t = table[table["output"] == o]
        ms, sg = t["mu_star"].to_numpy(float), t["sigma"].to_numpy(float)
        pos = np.concatenate([ms[ms > 0], sg[sg > 0]])
        top = float(pos.max()) * 3.0 if pos.size else 1.0
        bottom = max(float(pos.min()) / 3.0 if pos.size else 1e-6, top * 1e-6)
        ms_p, sg_p = np.clip(ms, bottom, None), np.clip(sg, bottom, None)
        xs = np.array([bottom, top])
        for bound, label in bounds:
            ax.plot(xs, bound * xs, lw=0.8, ls="--", color="0.6")
            ax.text(top / 1.1, bound * top / 1.1, f"σ/μ* = {bound:g}\n({label} below)",
                    ha="right", va="top", fontsize=7, color="0.45")
        ax.scatter(ms_p, sg_p, s=28, color="C0", zorder=3)
        for f, x, y in zip(t["factor"], ms_p, sg_p, strict=True):
            ax.annotate(f, (x, y), xytext=(3, 3), textcoords="offset points", fontsize=8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(bottom, top)
        ax.set_ylim(bottom, top)
        unit = "L" if o != "qp" else "L/min"
        ax.set_xlabel(f"μ* [{unit} per factor range]")
        ax.set_ylabel(f"σ [{unit} per factor range]")
        ax.set_title(f"recovered {labels[o]}", y=1.01)
        for axis in (ax.xaxis, ax.yaxis):  # minor ticks at 2 and 5 only (each tick costs)
            axis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
            axis.set_minor_formatter(NullFormatter())
            # decades as plain text ("0.01", "1e-05"): the default labels are mathtext,
            # whose parser costs 0.2-0.3 s to build in each process
            axis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
    return fig


def plot_regression(runs, fits, targets):
    """Recovered against input per quantity, every condition with its fitted line (Fig. 2).

    Parameters
    ----------
    runs : pandas.DataFrame
        One row per run: ``condition``, ``status`` and the columns of ``targets``.
    fits : pandas.DataFrame
        ``quantity``, ``condition``, ``slope``, ``intercept`` [unit], ``r2``.
    targets : sequence of (name, recovered column, input column, unit)
        One panel each.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, axes = panel_figure(13, 4.4, len(targets))
    conds = list(dict.fromkeys(runs["condition"]))
    for ax, (name, col, tcol, unit) in zip(axes, targets, strict=True):
        lo = hi = None
        for k, label in enumerate(conds):
            sub = runs[(runs["condition"] == label) & (runs["status"] == "ok")]
            x, y = sub[tcol].to_numpy(float), sub[col].to_numpy(float)
            f = fits[(fits["quantity"] == name) & (fits["condition"] == label)].iloc[0]
            ax.scatter(x, y, s=6, alpha=0.45, color=f"C{k}",
                       label=f"{label}: slope {f['slope']:.3f}, R² {f['r2']:.3f}")
            xs = np.array([x.min(), x.max()])
            ax.plot(xs, f["intercept"] + f["slope"] * xs, color=f"C{k}", lw=1.5)
            lo = min(x.min(), y.min()) if lo is None else min(lo, x.min(), y.min())
            hi = max(x.max(), y.max()) if hi is None else max(hi, x.max(), y.max())
        ax.plot([lo, hi], [lo, hi], color="0.3", lw=0.8, ls="--", label="identity")
        ax.set_xlabel(f"input {name} [{unit}]")
        ax.set_ylabel(f"recovered {name} [{unit}]")
        ax.set_title(name, y=1.01)
        ax.legend(fontsize=7, loc="upper left")
    return fig


def p_stars(p: float) -> str:
    """GraphPad-style significance: ``****`` p < 1e-4, ``***`` < 1e-3, ``**`` < 0.01,
    ``*`` < 0.05, ``ns`` otherwise."""
    for bound, s in ((1e-4, "****"), (1e-3, "***"), (1e-2, "**"), (0.05, "*")):
        if p < bound:
            return s
    return "ns"


def plot_ratios(samples, groups, titles, ylabels, *, width: float, jitter: float = 0.12,
                pairs=None):
    """One panel per ratio: a box plot per group with its points on top (Fig. 3).

    Parameters
    ----------
    samples : sequence of sequences of arrays
        Per panel, the ratio values [-] of each group.
    groups : sequence of str
        Group labels, in the order of each panel's samples.
    titles, ylabels : sequence of str
        Per panel.
    width : float, [in]
        Figure width.
    jitter : float
        Horizontal jitter of the points (0: paired subjects in a column).
    pairs : sequence of sequences of (float, float), optional
        Per panel, the values of each subject in the two groups, joined by a line.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, axes = panel_figure(width, 4.4, len(samples), bottom=0.45)
    for k, ax in enumerate(axes):
        rng = np.random.default_rng(0)
        ax.boxplot(samples[k], showfliers=False, widths=0.5)
        ax.set_xticks(range(1, len(groups) + 1), groups)
        for j, x in enumerate(samples[k], start=1):
            ax.scatter(j + rng.uniform(-jitter, jitter, size=len(x)), x, s=10, alpha=0.6,
                       color=f"C{j - 1}", zorder=3)
        for a, b in pairs[k] if pairs else ():
            ax.plot([1, 2], [a, b], color="0.6", lw=0.7, zorder=1)
        ax.set_title(titles[k], fontsize=10, y=1.01)
        ax.set_ylabel(ylabels[k])
    return fig


def plot_heterogeneity(subjects, anova, groups, ratios):
    """Fig. 3a-b: each ratio per group with the ANOVA p-value.

    Parameters
    ----------
    subjects : pandas.DataFrame
        One row per subject: ``group``, ``status`` and the ratio columns [-].
    anova : pandas.DataFrame
        ``ratio`` and ``p_value`` per ratio.
    groups : sequence of str
        The groups, in order.
    ratios : sequence of (column, label)
        One panel each.

    Returns
    -------
    matplotlib.figure.Figure
    """
    ok = subjects[subjects["status"] == "ok"]
    p = [float(anova.set_index("ratio").loc[col, "p_value"]) for col, _ in ratios]
    return plot_ratios([[ok.loc[ok["group"] == g, col].to_numpy(float) for g in groups]
                        for col, _ in ratios], groups,
                       [f"({letter}) {label}: ANOVA p = {pv:.2g} {p_stars(pv)}"
                        for (_, label), letter, pv in zip(ratios, "ab", p, strict=True)],
                       [f"{label} [-]" for _, label in ratios], width=10)


def plot_compare(ratios, tests, groups, periods, paired: bool, columns):
    """Fig. 3c-d: each ratio per group (paired subjects joined) with the t-test p-value.

    Parameters
    ----------
    ratios : pandas.DataFrame
        One row per (subject, group): ``subject``, ``group`` and ``columns`` [-].
    tests : pandas.DataFrame
        ``ratio``, ``test`` and ``p_value`` per ratio.
    groups : sequence of str
        The two groups, in order.
    periods : (float, float), [s]
        The short and the long period.
    paired : bool
        The same subjects in both groups: their two values are joined.
    columns : sequence of (column, quantity)
        One panel each (e.g. ``("elv_ratio", "ELV")``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    short, long_ = periods
    tests = tests.set_index("ratio")
    samples, pairs, titles, ylabels = [], [], [], []
    for (col, q), letter in zip(columns, "cd", strict=True):
        samples.append([ratios.loc[ratios["group"] == g, col].to_numpy(float) for g in groups])
        a, b = (ratios[ratios["group"] == g].set_index("subject")[col] for g in groups)
        pairs.append([(a[s], b[s]) for s in a.index.intersection(b.index)] if paired else [])
        label, p = f"{q}{short:g}/{q}{long_:g}", float(tests.loc[col, "p_value"])
        titles.append(f"({letter}) {label}: {tests.loc[col, 'test']} t-test p = {p:.2g} "
                      f"{p_stars(p)}")
        ylabels.append(f"{label} [-]")
    return plot_ratios(samples, groups, titles, ylabels, width=9,
                       jitter=0.0 if paired else 0.12, pairs=pairs)


def table2_markdown(table, output_labels: dict, summary: dict | None = None) -> str:
    """Markdown of the Morris study's Table 2 (a wide summary, then the long table).

    Parameters
    ----------
    table : DataFrame
        :attr:`~istlung.studies.morris.MorrisResult.table`.
    output_labels : dict
        Output -> label, in the order of the columns.
    summary : dict, optional
        The study's summary (method, counts, seed) for the heading.

    Returns
    -------
    str
    """
    lines = ["# Morris sensitivity analysis (Table 2 equivalent)", ""]
    if summary:
        lines += [f"Method `{summary['method']}`, {summary['trajectories']} trajectories "
                  f"({summary['trajectories_kept']} complete, "
                  f"{summary['trajectories_dropped']} dropped), {summary['n_runs']} runs, "
                  f"{summary['n_failed']} failed, seed {summary['seed']}.", ""]
    head = "| Factor |" + "".join(f" {output_labels[o]} rank | {output_labels[o]} class | "
                                  f"{output_labels[o]} mean error (%) |" for o in output_labels)
    lines += [head, "|---|" + "---:|---|---:|" * len(output_labels)]
    by = table.set_index(["output", "factor"])
    for f in FACTORS:
        cells = [FACTOR_LABELS[f]]
        for o in output_labels:
            r = by.loc[(o, f)]
            cells += [str(int(r["rank"])), str(r["relationship"]), f"{r['mean_error_pct']:+.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "L: linear (sigma/mu* < 0.1), M: monotonic (< 0.5), AM: almost monotonic "
              "(< 1), NM: non-monotonic.", "", "## All statistics", "",
              "| output | factor | mu | mu* | sigma | mu* conf | sigma/mu* | rank | class | "
              "mean error (%) | mu of error (%) |",
              "|---|---|---:|---:|---:|---:|---:|---:|---|---:|---:|"]
    for r in table.itertuples():
        lines.append(f"| {output_labels[r.output]} | {r.factor} | {r.mu:.4g} | {r.mu_star:.4g} "
                     f"| {r.sigma:.4g} | {r.mu_star_conf:.3g} | {r.sigma_over_mu_star:.3g} | "
                     f"{r.rank} | {r.relationship} | {r.mean_error_pct:+.2f} | "
                     f"{r.error_mu_pct:+.3g} |")
    return "\n".join(lines) + "\n"
