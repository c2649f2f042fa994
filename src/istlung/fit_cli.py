"""The ``istlung fit`` command: a lung of N compartments fitted to IST recordings.

Thin, like the rest of the CLI: it reads the files, calls
:func:`istlung.analysis.fit_lung.fit_lung` and prints a table (or one JSON
object with ``--json``). Any :class:`~istlung.errors.IstlungError` (or
OSError) is printed as one line ``error: <message>`` on stderr with exit
status 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from istlung._json import dumps
from istlung.errors import EXIT_BAD_INPUT, IstlungError, one_line
from istlung.io import read_recording


def _fail(exc: BaseException) -> typer.Exit:
    """Print ``error: <message>`` as one line on stderr; return the Exit to raise."""
    typer.echo(f"error: {one_line(exc, oserror='cannot read or write a file')}", err=True)
    return typer.Exit(code=EXIT_BAD_INPUT)


def _print_json(obj) -> None:
    typer.echo(dumps(obj))


def _print_table(fit) -> None:
    # deferred: rich.console costs 30 ms at import
    from rich.console import Console
    from rich.table import Table

    console = Console()
    t = Table(title=f"Lung of {fit.n_compartments} compartment(s), periods "
                    f"{', '.join(f'{p:g}' for p in fit.periods)} s")
    for col in ("quantity", "value", "95 % interval", "unit"):
        t.add_column(col, justify="right" if col != "quantity" else "left")
    for label, v, ci, unit in (("deadspace VD", fit.vd_l, fit.vd_ci, "L"),
                               ("lung volume ELV", fit.elv_l, fit.elv_ci, "L"),
                               ("pulmonary blood flow Qp", fit.qp_l_min, fit.qp_ci, "L/min")):
        t.add_row(label, f"{v:.4g}", f"{ci[0]:.4g}-{ci[1]:.4g}", unit)
    console.print(t)
    c = Table(title="Compartments (increasing specific ventilation)")
    for col in ("#", "volume", "ventilation", "perfusion", "V'/V [1/min]", "V'/Q"):
        c.add_column(col, justify="right")
    for r in fit.compartments.to_dict(orient="records"):
        cells = [f"{r[k]:.3f} ({r[k + '_ci_low']:.2f}-{r[k + '_ci_high']:.2f})"
                 for k in ("volume_fraction", "ventilation_fraction", "perfusion_fraction")]
        c.add_row(str(r["compartment"]), *cells, f"{r['specific_ventilation_per_min']:.3g}",
                  f"{r['vq']:.3g}")
    console.print(c)
    ind = fit.indices
    console.print(f"SD log V'/V {ind['sd_log_specific_ventilation']:.3f}; SD log V'/Q "
                  f"{ind['sd_log_vq']:.3f}; ELV60/ELV180 {ind.get('elv_ratio', float('nan')):.3f};"
                  f" Qp60/Qp180 {ind.get('qp_ratio', float('nan')):.3f}")
    bic = ", ".join(f"N={int(r['n_compartments'])}: {r['bic']:.1f}"
                    for r in fit.models.to_dict(orient="records"))
    console.print(f"selected compartments (BIC) {fit.selected_compartments} ({bic})")
    for i, (p, source) in enumerate(zip(fit.periods, fit.period_sources, strict=False)):
        console.print(f"recording {i + 1}: period {p:g} s, {source}")
    for note in fit.identifiability_notes:
        typer.echo(f"note: {note}", err=True)
    for w in fit.warnings:
        typer.echo(f"warning: {w}", err=True)


def plot_fit(fit, path) -> None:
    """Measured and fitted expired concentration per recording, and the compartments.

    Parameters
    ----------
    fit : LungFit
    path : str or Path
        Figure file (.png, .pdf, .svg).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # deferred: numpy costs 170 ms at import
    import numpy as np

    from istlung.plotting.signals import save_figure

    n = len(fit.traces)
    fig, axes = plt.subplots(n + 1, 1, figsize=(8.0, 2.4 * (n + 1)), squeeze=False)
    for ax, tr in zip(axes[:n, 0], fit.traces, strict=True):
        ax.plot(tr["time_s"], tr["measured"], ".", ms=1.5, color="0.6", label="measured")
        ax.plot(tr["time_s"], tr["fitted"], ".", ms=1.0, color="C0", label="fitted")
        ax.set_ylabel("expired F [-]")
        ax.set_title(f"period {tr['period']:g} s", fontsize=9)
        ax.legend(loc="upper right", fontsize=7, markerscale=6)
    axes[n - 1, 0].set_xlabel("time [s]")
    ax = axes[n, 0]
    c = fit.compartments
    x = np.arange(len(c))
    for i, (name, label) in enumerate((("volume_fraction", "volume"),
                                       ("ventilation_fraction", "ventilation"),
                                       ("perfusion_fraction", "perfusion"))):
        v = c[name].to_numpy()
        err = np.vstack([v - c[name + "_ci_low"].to_numpy(), c[name + "_ci_high"].to_numpy() - v])
        ax.bar(x + (i - 1) * 0.25, v, 0.25, yerr=np.clip(err, 0, None), capsize=2, label=label)
    ax.set_xticks(x, [f"compartment {j + 1}" for j in x])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("fraction [-]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def register(app: typer.Typer) -> None:
    """Add the ``fit`` command to the main ``istlung`` Typer app."""

    @app.command()
    def fit(
        files: Annotated[list[Path], typer.Argument(help="Recordings of one subject (.csv "
                                                        ".tsv .txt .dat, .parquet, .edf, "
                                                        ".hea).", show_default=False)],
        period: Annotated[list[float] | None, typer.Option(
            "--period", help="Forcing period [s]: one for all files or one per file "
                             "(default: from each file's metadata, else found from its "
                             "inspired concentration and reported).",
            show_default=False)] = None,
        compartments: Annotated[int, typer.Option(help="Alveolar compartments N (1-3); "
                                                       "N = 1 .. N are compared.")] = 2,
        json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")]
        = False,
        plot: Annotated[Path | None, typer.Option(help="Plot measured and fitted expired "
                                                       "concentration and the compartments "
                                                       "(.png, .pdf, .svg).",
                                                  show_default=False)] = None,
    ) -> None:
        """Fit a lung of N alveolar compartments (volume, ventilation and perfusion
        fractions) jointly to recordings of one subject; intervals, model selection,
        identifiability.
        """
        # deferred: istlung.analysis.fit_lung costs 2480 ms at import
        from istlung.analysis.fit_lung import fit_lung

        try:
            if plot is not None:
                from istlung.plotting.signals import plot_format

                plot_format(plot)
            periods = list(period) if period else None
            if periods is not None and len(files) == 1 and len(periods) > 1:
                periods = [tuple(periods)]  # one multi-forcing test
            if periods is not None and len(periods) not in (1, len(files)):
                raise IstlungError(f"{len(periods)} --period values for {len(files)} files: "
                                   "give one period for all files, one per file, or the "
                                   "periods of one multi-forcing file")
            recs = [read_recording(f) for f in files]
            res = fit_lung(recs, compartments=compartments, periods=periods)
            if plot is not None:
                plot_fit(res, plot)
        except (IstlungError, OSError) as exc:
            raise _fail(exc) from None
        if json_out:
            _print_json(res.to_dict())
            return
        _print_table(res)
