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

from istlung.errors import IstlungError

EXIT_BAD_INPUT = 2

OutOpt = Annotated[Path, typer.Option("--out", "-o", help="Output folder (must not exist "
                                                          "unless --resume or --overwrite).",
                                      show_default=False)]
OverwriteOpt = Annotated[bool, typer.Option("--overwrite", help="Replace an existing output "
                                                                "folder (after success).")]
WorkersOpt = Annotated[int | None, typer.Option("--workers", help="Local worker processes "
                                                                  "(default: all cores).",
                                                show_default=False)]
SchedulerOpt = Annotated[str | None, typer.Option("--scheduler", help="Run on a Dask cluster: "
                                                                     "scheduler address "
                                                                     "tcp://HOST:PORT.",
                                                  show_default=False)]
ResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue the study stored in --out "
                                                          "(compute only missing chunks).")]
ChunkOpt = Annotated[int | None, typer.Option("--chunk-size", help="Runs per chunk (one task, "
                                                                   "one stored file; default: "
                                                                   "automatic).",
                                              show_default=False)]
MethodOpt = Annotated[str, typer.Option("--method", help="Analysis method: tidal, sinusoid "
                                                         "or model.")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Seed of the study's random draws.")]


def _fail(exc: BaseException) -> typer.Exit:
    """Print ``error: <message>`` as one line on stderr; return the Exit to raise."""
    msg = " ".join(str(exc).split())
    if isinstance(exc, OSError) and not isinstance(exc, IstlungError):
        msg = f"cannot write output: {exc.strerror or exc}"
        if getattr(exc, "filename", None):
            msg += f" ({exc.filename})"
    typer.echo(f"error: {msg}", err=True)
    return typer.Exit(code=EXIT_BAD_INPUT)


#: The options every study command shares, declared once: name -> (annotation, default).
SHARED = {"out": (OutOpt, inspect.Parameter.empty), "overwrite": (OverwriteOpt, False),
          "workers": (WorkersOpt, None), "scheduler": (SchedulerOpt, None),
          "resume": (ResumeOpt, False), "chunk_size": (ChunkOpt, None)}


def _run_options(out: Path, overwrite: bool = False, workers: int | None = None,
                 scheduler: str | None = None, resume: bool = False,
                 chunk_size: int | None = None) -> dict:
    """The shared options checked, as keyword arguments of the study functions."""
    from istlung.studies import _common as cm
    from istlung.studies.engine import check_output

    if workers is not None:
        cm.check_count("workers", workers, 1)
    if chunk_size is not None:
        cm.check_count("chunk_size", chunk_size, 1)
    if scheduler is not None:
        cm.check_scheduler(scheduler)
        if workers is not None:
            raise IstlungError("--workers sets the local process pool; with --scheduler the "
                               "Dask cluster's workers are used (start them with "
                               "`dask worker`): give one of the two")
    check_output(out, overwrite, resume)
    kw = dict(out=out, overwrite=overwrite, n_workers=workers, scheduler=scheduler,
              resume=resume)
    return kw if chunk_size is None else dict(kw, chunk_size=chunk_size)


def study_command(app: typer.Typer, *, chunked: bool = True):
    """Register a study command: its own options, then the shared ones of :data:`SHARED`.

    The decorated function takes the checked shared options as its first argument
    (a dict of keyword arguments of the study functions) and its own options after.
    """
    names = [n for n in SHARED if chunked or n != "chunk_size"]

    def decorate(fn):
        own = list(inspect.signature(fn, eval_str=True).parameters.values())[1:]
        shared = [inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY,
                                    annotation=SHARED[n][0], default=SHARED[n][1])
                  for n in names]

        @functools.wraps(fn)
        def command(**kw):
            opts = _run(lambda: _run_options(**{n: kw.pop(n) for n in names}))
            return fn(opts, **kw)

        command.__signature__ = inspect.Signature(own + shared)
        command.__annotations__ = {p.name: p.annotation for p in own + shared}
        return app.command(name=fn.__name__)(command)

    return decorate


def _run(call):
    """Run a study call; IstlungError/OSError become the one-line error and exit 2."""
    try:
        return call()
    except (IstlungError, OSError) as exc:
        raise _fail(exc) from None


def _console():
    from rich.console import Console

    return Console()


def _done(out: Path, summary: dict, extra: str = "") -> None:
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
        seed: SeedOpt = 1,
        method: MethodOpt = "tidal",
    ) -> None:
        """Morris sensitivity analysis (paper Table 2): ranks, classes, errors."""
        from istlung.studies.morris import morris_study

        res = _run(lambda: morris_study(trajectories, seed, method, **opts))
        from rich.table import Table

        t = Table(title=f"Morris, {method} method: rank (class) by output")
        t.add_column("factor")
        for o in ("VD", "ELV", "Qp"):
            t.add_column(o, justify="right")
        by = res.table.set_index(["output", "factor"])
        for f in res.table["factor"].unique():
            t.add_row(f, *(f"{int(by.loc[(o, f), 'rank'])} ({by.loc[(o, f), 'relationship']})"
                           for o in ("vd", "elv", "qp")))
        _console().print(t)
        s = res.summary
        _done(opts["out"], s, f"[bold]trajectories[/] {s['trajectories_kept']} kept, "
                              f"{s['trajectories_dropped']} dropped")

    @study_command(app)
    def regression(
        opts: dict,
        samples: Annotated[int, typer.Option(help="Number of sampled subjects.")] = 1000,
        noise: Annotated[float, typer.Option(help="SD of the noise on the N2O fraction in "
                                                  "the noisy condition [fraction].")] = 0.002,
        seed: SeedOpt = 1,
        method: MethodOpt = "tidal",
    ) -> None:
        """Recovered against input VD, VA, Qp with and without noise (paper Fig. 2)."""
        from istlung.studies.regression import regression_study

        res = _run(lambda: regression_study(samples, noise, seed, method, **opts))
        from rich.table import Table

        t = Table(title=f"Regression of recovered on input ({method}, period 180 s)")
        for col in ("quantity", "condition", "n", "slope", "intercept", "R²"):
            t.add_column(col, justify="left" if col in ("quantity", "condition") else "right")
        for r in res.fits.itertuples():
            t.add_row(r.quantity, r.condition, str(r.n), f"{r.slope:.3f}",
                      f"{r.intercept:.3g}", f"{r.r2:.3f}")
        _console().print(t)
        _done(opts["out"], res.summary)

    @study_command(app)
    def heterogeneity(
        opts: dict,
        per_group: Annotated[int, typer.Option("--per-group", help="Subjects per "
                                                                   "population.")] = 100,
        jitter: Annotated[float, typer.Option(help="Relative SD of the parameter jitter "
                                                   "[-].")] = 0.1,
        seed: SeedOpt = 1,
        method: MethodOpt = "tidal",
    ) -> None:
        """ELV60/ELV180 and Qp60/Qp180 of normal, emphysema, embolism populations (Fig. 3a-b)."""
        from istlung.studies.heterogeneity import heterogeneity_study

        res = _run(lambda: heterogeneity_study(per_group, jitter, seed, method, **opts))
        from rich.table import Table

        t = Table(title=f"Heterogeneity ratios ({method}), mean ± SD")
        t.add_column("group")
        for _, label in (("elv_ratio", "ELV60/ELV180"), ("qp_ratio", "Qp60/Qp180")):
            t.add_column(label, justify="right")
        g = res.groups.set_index(["ratio", "group"])
        for grp in res.summary["groups"]:
            t.add_row(grp, *(f"{g.loc[(r, grp), 'mean']:.3f} ± {g.loc[(r, grp), 'sd']:.3f}"
                             for r in ("elv_ratio", "qp_ratio")))
        _console().print(t)
        a = res.anova.set_index("ratio")
        s = res.summary
        _done(opts["out"], s,
              f"[bold]ANOVA[/]        ELV ratio p = {a.loc['elv_ratio', 'p_value']:.3g}, "
              f"Qp ratio p = {a.loc['qp_ratio', 'p_value']:.3g}\n"
              f"[bold]redraws[/]      {s['redraws_total']} (invalid combinations)")

    @study_command(app)
    def compare(
        opts: dict,
        manifest: Annotated[Path, typer.Argument(help="Manifest CSV: subject,group,period,path "
                                                      "(paths relative to its folder).",
                                                 show_default=False)],
        method: MethodOpt = "tidal",
        delay: Annotated[str, typer.Option(help="Analyser delay [s] or 'auto', for rows "
                                                "without a delay_s column value.")] = "auto",
    ) -> None:
        """Compare heterogeneity ratios of two groups of recordings (paper Fig. 3c-d)."""
        from istlung.studies.compare import compare_study

        def call():
            d = delay.strip()
            if d.lower() != "auto":
                try:
                    d = float(d)
                except ValueError:
                    raise IstlungError(f"delay = {delay!r} is invalid: give seconds (>= 0) "
                                       "or 'auto'") from None
            return compare_study(manifest, method=method, delay=d, **opts)

        res = _run(call)
        from rich.table import Table

        s = res.summary
        t = Table(title=f"{s['groups'][0]} vs {s['groups'][1]}: {s['design']}")
        for col in ("ratio", "test", s["groups"][0], s["groups"][1], "p"):
            t.add_column(col, justify="left" if col in ("ratio", "test") else "right")
        for r in res.tests.itertuples():
            t.add_row(r.label, r.test, f"{r.mean_a:.3f}", f"{r.mean_b:.3f}", f"{r.p_value:.3g}")
        _console().print(t)
        _done(opts["out"], s)

    @study_command(app, chunked=False)
    def reproduce(
        opts: dict,
        quick: Annotated[bool, typer.Option("--quick", help="Small sizes (a first look, "
                                                            "tests).")] = False,
        seed: SeedOpt = 1,
    ) -> None:
        """Run every study (paper sizes, or --quick) and write report.html beside them."""
        from istlung.studies.reproduce import reproduce as run

        res = _run(lambda: run(quick=quick, seed=seed, **opts))
        from rich.markup import escape
        from rich.table import Table

        t = Table(title="Paper vs istlung")
        for col in ("quantity", "paper", "ours", "verdict"):
            t.add_column(col, justify="right" if col in ("paper", "ours") else "left")
        for r in res.comparison.itertuples():
            paper = r.paper if isinstance(r.paper, str) else f"{r.paper:.3g}"
            ours = r.ours if isinstance(r.ours, str) else f"{r.ours:.3g}"
            t.add_row(escape(str(r.quantity)), escape(paper), escape(ours), r.verdict)
        c = _console()
        c.print(t)
        c.print(f"[bold]run time[/]     {res.provenance['run_time_s']:.1f} s")
        c.print(f"[bold]report[/]       {escape(str(Path(opts['out']) / 'report.html'))}")
