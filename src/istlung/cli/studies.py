"""Study commands of the ``istlung`` CLI: morris, regression, heterogeneity, compare, reproduce.

Thin, like the rest of the CLI: each command validates its options, calls one
library function of :mod:`istlung.studies` and prints a short summary. Heavy
modules are imported inside the commands. Every study keeps its runs in
``--out/chunks/`` as they complete and writes its tables, then its summary,
last; an existing ``--out`` is refused unless ``--resume`` (continue the
study stored in it) or ``--overwrite`` (replace it, only after success).
``--scheduler tcp://HOST:PORT`` runs the chunks on a Dask cluster instead of
the local process pool (``--workers``). Any
:class:`~istlung.errors.IstlungError` (or OSError) is printed as one line
``error: <message>`` on stderr with exit status 2.
"""

from __future__ import annotations

import functools
import inspect
from pathlib import Path
from typing import Annotated

import typer

from istlung.cli import _process
from istlung.errors import IstlungError

EXIT_BAD_INPUT = 2

#: The options the study commands share, declared once: name -> (type, default, flags, help).
SHARED = {
    "seed": (int, 1, ("--seed",), "Seed of the study's random draws."),
    "method": (str, "tidal", ("--method",), "Analysis method: tidal, sinusoid or model."),
    "out": (Path, inspect.Parameter.empty, ("--out", "-o"),
            "Output folder (must not exist unless --resume or --overwrite)."),
    "overwrite": (bool, False, ("--overwrite",),
                  "Replace an existing output folder (after success)."),
    "workers": (int | None, None, ("--workers",), "Local worker processes (default: all cores)."),
    "scheduler": (str | None, None, ("--scheduler",),
                  "Run on a Dask cluster: scheduler address tcp://HOST:PORT."),
    "resume": (bool, False, ("--resume",),
               "Continue the study stored in --out (compute only missing chunks)."),
    "chunk_size": (int | None, None, ("--chunk-size",),
                   "Runs per chunk (one task, one stored file; default: automatic)."),
}


def _shared_parameter(name: str) -> inspect.Parameter:
    typ, default, flags, text = SHARED[name]
    option = typer.Option(*flags, help=text,
                          show_default=default not in (None, inspect.Parameter.empty))
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY,
                             annotation=Annotated[typ, option], default=default)


def _run_options(out: Path, overwrite: bool = False, workers: int | None = None,
                 scheduler: str | None = None, resume: bool = False,
                 chunk_size: int | None = None, **science) -> dict:
    """The shared options checked, as keyword arguments of the study functions."""
    # deferred: istlung.studies.folder costs 300 ms at import (the study engine 2540 ms),
    # istlung.runner 90 ms and istlung.parameters 80 ms
    from istlung.parameters._checks import count
    from istlung.runner import check_scheduler
    from istlung.studies.folder import check_output

    if workers is not None:
        count("workers", workers, 1)
    if chunk_size is not None:
        count("chunk_size", chunk_size, 1)
    if scheduler is not None:
        check_scheduler(scheduler)
        if workers is not None:
            raise IstlungError("--workers sets the local process pool; with --scheduler the "
                               "Dask cluster's workers are used (start them with "
                               "`dask worker`): give one of the two")
    check_output(out, overwrite, resume)
    kw = dict(science, out=out, overwrite=overwrite, n_workers=workers, scheduler=scheduler,
              resume=resume)
    return kw if chunk_size is None else dict(kw, chunk_size=chunk_size)


def study_command(app: typer.Typer, *, without: tuple = ()):
    """Register a study command: its own options, then those of :data:`SHARED` (bar ``without``).

    The decorated function takes the checked shared options as its first argument
    (a dict of keyword arguments of the study functions) and its own options after.
    """
    names = [n for n in SHARED if n not in without]

    def decorate(fn):
        own = list(inspect.signature(fn, eval_str=True).parameters.values())[1:]
        shared = [_shared_parameter(n) for n in names]

        @functools.wraps(fn)
        def command(**kw):
            opts = _run(lambda: _run_options(**{n: kw.pop(n) for n in names}))
            return fn(opts, **kw)

        command.__signature__ = inspect.Signature(own + shared)
        command.__annotations__ = {p.name: p.annotation for p in own + shared}
        return app.command(name=fn.__name__)(command)

    return decorate


def _run(call):
    """Run a study call (its modules imported: :func:`~istlung.cli._process.settle`);
    IstlungError/OSError become the one-line error and exit 2."""
    _process.settle()
    try:
        return call()
    except IstlungError as exc:
        msg = str(exc)
    except OSError as exc:
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        msg = f"cannot write output: {exc.strerror or exc}{where}"
    typer.echo("error: " + " ".join(msg.split()), err=True)
    raise typer.Exit(code=EXIT_BAD_INPUT)


def _print_table(title: str, columns, rows, left=1) -> None:
    """A Rich table on stdout: ``columns``, the first ``left`` aligned left, the others right."""
    # deferred: rich.markup costs 40 ms at import
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=escape(title))
    for k, col in enumerate(columns):
        t.add_column(escape(str(col)), justify="left" if k < left else "right")
    for row in rows:
        t.add_row(*(escape(str(cell)) for cell in row))
    _console().print(t)


def _console():
    # deferred: rich.console costs 30 ms at import
    from rich.console import Console

    return Console()


def _done(out: Path, summary: dict, extra: str = "") -> None:
    # deferred: rich.markup costs 40 ms at import
    from rich.markup import escape

    c = _console()
    n_failed = summary.get("n_failed", summary.get("n_failed_runs", 0))
    kinds = summary.get("failures_by_kind") or {}
    detail = f" ({', '.join(f'{k}: {v}' for k, v in kinds.items())})" if kinds else ""
    c.print(f"[bold]failed runs[/]  {n_failed}{escape(detail)}")
    if extra:
        c.print(extra)
    r = summary.get("runner")
    if r:
        resumed = f", {r['chunks_loaded']} resumed" if r["chunks_loaded"] else ""
        c.print(f"[bold]runner[/]       {r['backend']}, {r['n_workers']} worker(s), "
                f"{r['chunks_computed']} chunk(s) of {r['chunk_size']} computed{resumed}")
    c.print(f"[bold]elapsed[/]      {summary.get('elapsed_s', float('nan')):.1f} s")
    c.print(f"[bold]wrote[/]        {escape(str(out))}")


def register(app: typer.Typer) -> None:
    """Add the study commands to the main ``istlung`` Typer app."""

    @study_command(app)
    def morris(
        opts: dict,
        trajectories: Annotated[int, typer.Option(help="Morris trajectories (runs = 10 x "
                                                       "trajectories).")] = 1000,
    ) -> None:
        """Morris sensitivity analysis (paper Table 2): ranks, classes, errors."""
        # deferred: istlung.studies.morris costs 3110 ms at import
        from istlung.studies.morris import morris_study

        res = _run(lambda: morris_study(trajectories, **opts))
        by = res.table.set_index(["output", "factor"])
        _print_table(f"Morris, {opts['method']} method: rank (class) by output",
                     ("factor", "VD", "ELV", "Qp"),
                     [(f, *(f"{int(by.loc[(o, f), 'rank'])} ({by.loc[(o, f), 'relationship']})"
                            for o in ("vd", "elv", "qp"))) for f in res.table["factor"].unique()])
        s = res.summary
        _done(opts["out"], s, f"[bold]trajectories[/] {s['trajectories_kept']} kept, "
                              f"{s['trajectories_dropped']} dropped")

    @study_command(app)
    def regression(
        opts: dict,
        samples: Annotated[int, typer.Option(help="Number of sampled subjects.")] = 1000,
        noise: Annotated[float, typer.Option(help="SD of the noise on the N2O fraction in "
                                                  "the noisy condition [fraction].")] = 0.002,
    ) -> None:
        """Recovered against input VD, VA, Qp with and without noise (paper Fig. 2)."""
        # deferred: istlung.studies.regression costs 3430 ms at import
        from istlung.studies.regression import regression_study

        res = _run(lambda: regression_study(samples, noise, **opts))
        _print_table(f"Regression of recovered on input ({opts['method']}, period 180 s)",
                     ("quantity", "condition", "n", "slope", "intercept", "R²"),
                     [(r.quantity, r.condition, r.n, f"{r.slope:.3f}", f"{r.intercept:.3g}",
                       f"{r.r2:.3f}") for r in res.fits.itertuples()], left=2)
        _done(opts["out"], res.summary)

    @study_command(app)
    def heterogeneity(
        opts: dict,
        per_group: Annotated[int, typer.Option("--per-group", help="Subjects per "
                                                                   "population.")] = 100,
        jitter: Annotated[float, typer.Option(help="Relative SD of the parameter jitter "
                                                   "[-].")] = 0.1,
        fit_compartments: Annotated[int, typer.Option(
            "--fit-compartments", help="Also fit every subject's lung with this many "
            "compartments (1-3; 0: no fit): table lung_fits and lung_fits.png.")] = 0,
    ) -> None:
        """ELV60/ELV180 and Qp60/Qp180 of normal, emphysema, embolism populations (Fig. 3a-b)."""
        # deferred: istlung.studies.heterogeneity costs 2560 ms at import
        from istlung.studies.heterogeneity import heterogeneity_study

        res = _run(lambda: heterogeneity_study(per_group, jitter, **opts,
                                               fit_compartments=fit_compartments))
        g = res.groups.set_index(["ratio", "group"])
        _print_table(f"Heterogeneity ratios ({opts['method']}), mean ± SD",
                     ("group", "ELV60/ELV180", "Qp60/Qp180"),
                     [(grp, *(f"{g.loc[(r, grp), 'mean']:.3f} ± {g.loc[(r, grp), 'sd']:.3f}"
                              for r in ("elv_ratio", "qp_ratio")))
                      for grp in res.summary["groups"]])
        a = res.anova.set_index("ratio")
        s = res.summary
        _done(opts["out"], s,
              f"[bold]ANOVA[/]        ELV ratio p = {a.loc['elv_ratio', 'p_value']:.3g}, "
              f"Qp ratio p = {a.loc['qp_ratio', 'p_value']:.3g}\n"
              f"[bold]redraws[/]      {s['redraws_total']} (invalid combinations)")

    @study_command(app, without=("seed",))
    def compare(
        opts: dict,
        manifest: Annotated[Path, typer.Argument(help="Manifest CSV: subject,group,period,path "
                                                      "(paths relative to its folder).",
                                                 show_default=False)],
        delay: Annotated[str, typer.Option(help="Analyser delay [s] or 'auto', for rows "
                                                "without a delay_s column value.")] = "auto",
    ) -> None:
        """Compare heterogeneity ratios of two groups of recordings (paper Fig. 3c-d)."""
        # deferred: istlung.studies.compare costs 2670 ms at import
        from istlung.studies.compare import compare_study

        def call():
            d = delay.strip()
            if d.lower() != "auto":
                try:
                    d = float(d)
                except ValueError:
                    raise IstlungError(f"delay = {delay!r} is invalid: give seconds (>= 0) "
                                       "or 'auto'") from None
            return compare_study(manifest, delay=d, **opts)

        res = _run(call)
        s = res.summary
        _print_table(f"{s['groups'][0]} vs {s['groups'][1]}: {s['design']}",
                     ("ratio", "test", *s["groups"], "p"),
                     [(r.label, r.test, f"{r.mean_a:.3f}", f"{r.mean_b:.3f}",
                       f"{r.p_value:.3g}") for r in res.tests.itertuples()], left=2)
        _done(opts["out"], s)

    @study_command(app, without=("method", "chunk_size"))
    def reproduce(
        opts: dict,
        quick: Annotated[bool, typer.Option("--quick", help="Small sizes (a first look, "
                                                            "tests).")] = False,
    ) -> None:
        """Run every study (paper sizes, or --quick) and write report.html beside them."""
        # deferred: rich.markup costs 40 ms at import
        from rich.markup import escape

        # deferred: istlung.studies.reproduce costs 3750 ms at import
        from istlung.studies.reproduce import reproduce as run

        res = _run(lambda: run(quick=quick, **opts))
        _print_table("Paper vs istlung", ("quantity", "paper", "ours", "verdict"),
                     [(r.quantity, *(v if isinstance(v, str) else f"{v:.3g}"
                                     for v in (r.paper, r.ours)), r.verdict)
                      for r in res.comparison.itertuples()])
        c = _console()
        c.print(f"[bold]run time[/]     {res.provenance['run_time_s']:.1f} s")
        c.print(f"[bold]report[/]       {escape(str(Path(opts['out']) / 'report.html'))}")
