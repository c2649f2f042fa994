"""The ``istlung`` command line: simulate a recording, list the built-in subjects.

Thin by design: parse the options, call the library, print. Heavy modules (the
numba engine, pandas, matplotlib) are imported inside the commands so that
``istlung --help`` stays fast. Any :class:`~istlung.errors.IstlungError` (or an
OSError while writing) is printed as one line ``error: <message>`` on stderr
with exit status 2; nothing is written in that case. A batch (``analyze`` of
several files, or with ``--out``) is the exception: a file that fails is one
line ``error: FILE: <reason>`` and a row of the CSV, the others are analysed,
and the exit status is 2 unless every file was analysed.
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Annotated

import typer

from istlung._json import dumps
from istlung._version import __version__
from istlung.cli import _process
from istlung.errors import EXIT_BAD_INPUT, IstlungError, one_line
from istlung.io import _format as recording_format
from istlung.io import read_recording
from istlung.io._atomic import atomic_path

app = typer.Typer(
    name="istlung",
    help="Tidal lung simulation for the Inspired Sinewave Test (IST).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

def _fail(exc: BaseException) -> typer.Exit:
    """Print ``error: <message>`` as one line on stderr; return the Exit to raise."""
    typer.echo(f"error: {one_line(exc)}", err=True)
    return typer.Exit(code=EXIT_BAD_INPUT)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"istlung {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Tidal lung simulation for the Inspired Sinewave Test (IST)."""
    # every figure of a command goes to a file through the Agg canvas: name that backend,
    # unless the user chose one, so that matplotlib does not resolve one (importing pyplot
    # and probing GUI toolkits, 20-40 ms) when a figure reads its settings (box plots do)
    os.environ.setdefault("MPLBACKEND", "agg")


@app.command()
def simulate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output recording, .csv or .parquet.",
                                      show_default=False)],
    subject: Annotated[str, typer.Option(help="Built-in subject (normal, emphysema, "
                                              "embolism) or the path of a TOML file.")]
    = "normal",
    period: Annotated[list[float], typer.Option(
        help="Forcing period of the inspired sine [s]; several (--period 60 180) for a "
             "multi-forcing test, a sum of sines.")] = [180.0],  # noqa: B006
    duration: Annotated[float, typer.Option(help="Recording length [s].")] = 540.0,
    fs: Annotated[float, typer.Option(help="Sampling rate [Hz].")] = 100.0,
    noise: Annotated[float, typer.Option(help="SD of noise on the N2O fraction [fraction].")]
    = 0.0,
    flow_noise: Annotated[float, typer.Option(help="SD of noise on the flow [L/s].")] = 0.0,
    delay: Annotated[float, typer.Option(help="Analyser transport delay [s].")] = 0.0,
    response_time: Annotated[float, typer.Option(help="Analyser first-order time constant "
                                                      "[s].")] = 0.0,
    vt_cv: Annotated[float, typer.Option(help="Breath-to-breath coefficient of variation "
                                              "of tidal volume [-].")] = 0.0,
    initial: Annotated[str, typer.Option(help="Initial state: equilibrated or washin.")]
    = "equilibrated",
    mean: Annotated[float | None, typer.Option(help="Mean inspired N2O [fraction] "
                                                    "(default 0.06).", show_default=False)]
    = None,
    amplitude: Annotated[list[float] | None, typer.Option(
        help="Amplitude of the inspired sine [fraction] (default 0.03); with several "
             "periods one per period, or one total shared equally.",
        show_default=False)] = None,
    seed: Annotated[int, typer.Option(help="Seed of the artefacts' random numbers.")] = 0,
    plot: Annotated[Path | None, typer.Option(help="Also plot the recording (.png, .pdf, "
                                                   ".svg).", show_default=False)] = None,
) -> None:
    """Simulate an Inspired Sinewave Test and write the recording."""
    # deferred: istlung.parameters costs 160 ms at import
    from istlung.parameters import Protocol, load_subject

    try:
        subj = load_subject(subject)
        amps = None if not amplitude else amplitude[0] if len(amplitude) == 1 else amplitude
        extra = {k: v for k, v in (("mean", mean), ("amplitude", amps)) if v is not None}
        proto = Protocol(period=period[0] if len(period) == 1 else tuple(period),
                         duration=duration, fs=fs, noise_f=noise,
                         noise_flow=flow_noise, delay=delay, response_time=response_time,
                         vt_cv=vt_cv, initial=initial, **extra)
        fmt = recording_format(out)
        if plot is not None:
            from istlung.plotting.signals import plot_format

            plot_format(plot)
    except IstlungError as exc:
        raise _fail(exc) from None

    # deferred: istlung.model costs 380 ms at import
    from istlung.model import simulate as run

    try:
        rec = run(subj, proto, seed=seed)
        _write(rec, out, fmt, plot)
    except (IstlungError, OSError) as exc:  # OSError: the final rename of a file
        raise _fail(exc) from None
    _summary(rec, out, plot)


def _write(rec, out: Path, fmt: str, plot: Path | None) -> None:
    """Write the recording (and plot) so that either every file appears or none does."""
    # deferred: istlung.io.csvfile costs 190 ms at import
    from istlung.io.csvfile import write_csv
    from istlung.io.parquetfile import write_parquet

    with contextlib.ExitStack() as stack:
        with _naming(out):
            tmp = stack.enter_context(atomic_path(out))
            (write_csv if fmt == "csv" else write_parquet)(rec, tmp)
        if plot is not None:
            from istlung.plotting.signals import plot_format, plot_recording

            with _naming(plot):
                tmp_plot = stack.enter_context(atomic_path(plot))
                plot_recording(rec).savefig(tmp_plot, format=plot_format(plot), dpi=120)


@contextlib.contextmanager
def _naming(target: Path):
    """Re-raise an OSError as an IstlungError naming ``target`` (not its temporary file)."""
    try:
        yield
    except OSError as exc:
        raise IstlungError(f"cannot write {str(target)!r}: {exc.strerror or exc}") from None


def _summary(rec, out: Path, plot: Path | None) -> None:
    # deferred: rich.console costs 30 ms at import
    from rich.console import Console
    from rich.markup import escape

    cons = rec.truth.conservation if rec.truth is not None else rec.meta.get("conservation", {})
    console = Console()
    console.print(f"[bold]subject[/]      {escape(str(rec.meta.get('subject')))}")
    console.print(f"[bold]period[/]       {', '.join(f'{p:g}' for p in rec.periods)} s")
    console.print(f"[bold]samples[/]      {len(rec)} at {rec.fs:g} Hz "
                  f"({rec.time_s[-1]:g} s)")
    console.print(f"[bold]conservation[/] relative imbalance "
                  f"{cons.get('relative_imbalance', float('nan')):.2e}")
    console.print(f"[bold]wrote[/]        {escape(str(out))}")
    if plot is not None:
        console.print(f"[bold]plot[/]         {escape(str(plot))}")


def _print_json(obj) -> None:
    typer.echo(dumps(obj))


@app.command()
def analyze(
    recordings: Annotated[list[Path], typer.Argument(
        help="Recording file(s) (.csv .tsv .txt .dat, .parquet, .edf, .hea); several files "
             "are analysed one by one (batch).", show_default=False)],
    period: Annotated[list[float] | None, typer.Option(
        help="Forcing period [s] (default: from the file's metadata, else found from the "
             "inspired concentration and reported); several (--period 60 "
             "180) for a multi-forcing test, analysed at each period with the ratios "
             "ELV60/ELV180 and Qp60/Qp180.", show_default=False)] = None,
    method: Annotated[str | None, typer.Option(
        help="auto (model-based with a tidal cross-check; the default), model, tidal or "
             "sinusoid. With --trend the default is tidal.", show_default=False)] = None,
    discard: Annotated[float | None, typer.Option(help="Seconds discarded at the start [s] "
                                                       "(default one forcing period).",
                                                  show_default=False)] = None,
    window: Annotated[float | None, typer.Option(
        help="Length of the analysis window [s] (default: the whole periods left; with "
             "--trend: the length of each window, whole periods, default two periods).",
        show_default=False)] = None,
    trend: Annotated[bool, typer.Option(
        "--trend", help="VD, ELV and Qp in sliding windows of whole forcing periods over "
                        "the recording.")] = False,
    step: Annotated[float | None, typer.Option(help="With --trend: distance between window "
                                                    "starts [s] (default one period).",
                                               show_default=False)] = None,
    out: Annotated[Path | None, typer.Option(
        "--out", "-o", help="Write the results as CSV: one row per file (batch), or one row "
                            "per window with --trend.", show_default=False)] = None,
    report: Annotated[Path | None, typer.Option(
        help="Write a self-contained HTML report: a .html file for one recording, a folder "
             "(one page per recording) for several.", show_default=False)] = None,
    delay: Annotated[str, typer.Option(help="Analyser delay [s], or 'auto' to estimate it.")]
    = "auto",
    response_time: Annotated[str, typer.Option(help="Analyser first-order time constant "
                                                    "[s], or 'auto' to estimate it.")]
    = "auto",
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object (a list "
                                                          "for several files).")] = False,
    plot: Annotated[Path | None, typer.Option(
        help="Plot breath series and fitted sinusoids (with --trend: VD, ELV and Qp over "
             "time) (.png, .pdf, .svg).", show_default=False)] = None,
    time_col: Annotated[str | None, typer.Option(help="Name of the time column (default: "
                                                      "detected).", show_default=False)]
    = None,
    flow_col: Annotated[str | None, typer.Option(help="Name of the flow column.",
                                                 show_default=False)] = None,
    volume_col: Annotated[str | None, typer.Option(help="Name of the volume column.",
                                                   show_default=False)] = None,
    fn2o_col: Annotated[str | None, typer.Option(help="Name of the N2O column.",
                                                 show_default=False)] = None,
    time_unit: Annotated[str | None, typer.Option(help="Time unit: s or ms (default: from "
                                                       "the header, else detected).",
                                                  show_default=False)] = None,
    flow_unit: Annotated[str | None, typer.Option(help="Flow unit: L/s, L/min, mL/s or "
                                                       "mL/min (default: from the header, "
                                                       "else L/s).", show_default=False)]
    = None,
    concentration: Annotated[str | None, typer.Option(help="N2O unit: fraction or percent "
                                                           "(default: detected).",
                                                      show_default=False)] = None,
    inspiration_sign: Annotated[int | None, typer.Option(help="Sign of inspiratory flow in "
                                                              "the file: 1 or -1 (default: "
                                                              "detected).",
                                                         show_default=False)] = None,
) -> None:
    """Analyse recorded (or simulated) ISTs: deadspace, lung volume, pulmonary blood flow.

    One file: the result on the console (or --json), exit 0 with its quality
    (good, check or unreliable), or 2 with one line naming what is wrong
    (including a result that cannot be a lung's). Several files, or --out: one
    row per file in the CSV, a bad file reported as 'error: FILE: reason' and
    recorded with its reason; exit 0 only if every file was analysed. --trend:
    one row per window.
    """
    reader = {k: v for k, v in dict(time_col=time_col, flow_col=flow_col,
                                    volume_col=volume_col, fn2o_col=fn2o_col,
                                    time_unit=time_unit, flow_unit=flow_unit,
                                    concentration=concentration,
                                    inspiration_sign=inspiration_sign).items()
              if v is not None}
    periods = list(period or [])
    opts = dict(period=periods[0] if len(periods) == 1 else None, discard=discard, delay=delay,
                response_time=response_time)
    try:
        _check_analyze(recordings, periods, trend, step, out, report, plot)
        if trend:
            _analyze_trend(recordings[0], reader, opts, method or "tidal", window, step, out,
                           plot, report, json_out)
            return
        if len(recordings) > 1 or out is not None:
            code = _analyze_batch(recordings, reader, dict(opts, window=window),
                                  method or "auto", out, report, json_out, plot)
            raise typer.Exit(code=code)
    except (IstlungError, OSError) as exc:
        raise _fail(exc) from None
    _analyze_one(recordings[0], reader, dict(opts, window=window), method or "auto", plot,
                 report, json_out, periods)


def _check_analyze(recordings: list[Path], periods: list, trend: bool, step, out, report,
                   plot) -> None:
    """Refuse the combinations of ``analyze`` options it cannot honour (IstlungError)."""
    batch = len(recordings) > 1 or out is not None
    if len(periods) > 1 and (trend or batch or report is not None or plot is not None):
        raise IstlungError("several --period values (a multi-forcing test) are analysed "
                           "for one recording on the console or with --json; --trend, "
                           "--out, --report, --plot and batches take one --period")
    _check_targets(recordings, trend, step, out, plot)
    if report is not None and (trend or not batch):
        _check_html(report, "" if trend else " for one recording")


def _check_targets(recordings: list[Path], trend: bool, step, out, plot) -> None:
    """Refuse a bad --plot, --out or --step, or --trend of several files (IstlungError)."""
    if plot is not None:
        from istlung.plotting.signals import plot_format

        plot_format(plot)
    if out is not None and out.is_dir():
        raise IstlungError(f"--out {str(out)!r} is a folder: give a .csv file")
    if step is not None and not trend:
        raise IstlungError("--step needs --trend")
    if trend and len(recordings) != 1:
        raise IstlungError(f"--trend analyses one recording; got {len(recordings)} files")
    if not trend and plot is not None and len(recordings) > 1:
        raise IstlungError("--plot takes one recording: with several files use "
                           "--report FOLDER for the figures of each")


def _check_html(report: Path, what: str) -> None:
    """Refuse a ``--report`` target that is not an .html file (IstlungError)."""
    if report.suffix.lower() not in (".html", ".htm"):
        raise IstlungError(f"--report {str(report)!r}: give an .html file{what}")


def _analyze_one(path: Path, reader: dict, opts: dict, method: str, plot: Path | None,
                 report: Path | None, json_out: bool, periods: list | None = None) -> None:
    """One recording: the result table (or JSON), figure and report."""
    # deferred: istlung.analysis.api costs 1940 ms at import
    from istlung.analysis.api import analyse

    try:
        rec = read_recording(path, **reader)
        if len(periods or []) > 1 or (not periods and len(rec.periods or ()) > 1):
            if plot is not None or report is not None:
                raise IstlungError("a multi-forcing test is analysed on the console or with "
                                   "--json; for --plot or --report give one --period")
            _analyze_periods(path, rec, opts, method, periods or None, json_out)
            return
        res = analyse(rec, method=method, **opts)
        if plot is not None:
            from istlung.plotting.analysis import plot_ist

            with _naming(plot):
                plot_ist(res, plot)
        if report is not None:
            # deferred: istlung.report.recording costs 1910 ms at import
            from istlung.report.recording import write_report

            write_report(res, rec, report, title=path.name)
    except (IstlungError, OSError) as exc:
        raise _fail(exc) from None
    if json_out:
        _print_json(res.to_dict())
        return
    # deferred: rich.console costs 30 ms at import
    from rich.console import Console

    console = Console()
    console.print(_result_table(res))
    console.print(f"period {res.period:g} s: {res.period_source}")
    c = res.conditioning
    console.print(f"quality {res.quality}; window {res.window[0]:g}-{res.window[1]:g} s; "
                  f"{res.n_breaths} breaths; analyser delay {res.delay_s:.3f} s, response "
                  f"time {res.response_time_s:.3f} s; volume balance "
                  f"{c.get('volume_balance_pct', float('nan')):+.2f} %")
    for m, summ in res.methods.items():
        if m != res.method:
            console.print(f"cross-check ({m}): VD {summ['vd_l']:.4g} L, ELV "
                          f"{summ['elv_l']:.4g} L, Qp {summ['qp_l_min']:.4g} L/min")
    if report is not None:
        console.print(f"report {report}")
    for n in res.notes:
        typer.echo(f"note: {n}", err=True)
    for w in res.warnings:
        typer.echo(f"warning: {w}", err=True)


def _analyze_periods(path: Path, rec, opts: dict, method: str, periods, json_out: bool):
    """A multi-forcing recording: one result per forcing period and the ratios."""
    # deferred: rich.console costs 30 ms at import
    from rich.console import Console

    # deferred: istlung.analysis.api costs 1940 ms at import
    from istlung.analysis.api import analyse_periods

    opts = {k: v for k, v in opts.items() if k != "period"}
    try:
        out = analyse_periods(rec, periods, method=method, **opts)
    except (IstlungError, OSError) as exc:
        raise _fail(exc) from None
    results, ratios = out["results"], out["ratios"]
    if json_out:
        _print_json({"file": str(path), "periods": {f"{p:g}": r.to_dict()
                                                    for p, r in results.items()},
                     "ratios": ratios})
        return
    console = Console()
    for res in results.values():
        console.print(_result_table(res))
        console.print(f"quality {res.quality}; window {res.window[0]:g}-{res.window[1]:g} s")
    if ratios:
        p1, p2 = ratios["periods"]
        console.print(f"ELV{p1:g}/ELV{p2:g} = {ratios['elv_ratio']:.3f}    "
                      f"Qp{p1:g}/Qp{p2:g} = {ratios['qp_ratio']:.3f}")
    for p, res in results.items():
        for n in res.notes:
            typer.echo(f"note ({p:g} s): {n}", err=True)
        for w in res.warnings:
            typer.echo(f"warning ({p:g} s): {w}", err=True)


def _progress():
    """A Rich progress bar on stderr (stdout stays clean for --json)."""
    # deferred: rich.console costs 30 ms at import
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    console=Console(stderr=True), transient=False)


def _report_pages(folder: Path, paths: list[Path]) -> dict:
    """One report page per recording (by position) in ``folder``: ``<file stem>.html``,
    made unique with ``-2``, ``-3``, ... when two files share a stem."""
    pages: dict = {}
    used: set = set()
    for i, p in enumerate(paths):
        stem = p.stem or "recording"
        name, k = f"{stem}.html", 1
        while name in used:
            k += 1
            name = f"{stem}-{k}.html"
        used.add(name)
        pages[i] = folder / name
    return pages


def _without_name(reason: str, path) -> str:
    """``reason`` without a leading ``FILE:`` (the error line names the file already)."""
    for prefix in (str(path), Path(path).name, repr(str(path))):
        if reason.startswith(prefix + ":"):
            return reason[len(prefix) + 1:].strip()
    return reason


def _analyze_batch(paths: list[Path], reader: dict, opts: dict, method: str,
                   out: Path | None, report: Path | None, json_out: bool,
                   plot: Path | None = None) -> int:
    """Several recordings (or one with --out): one row each; returns the exit status
    (0: all analysed). ``plot``: the figure of the only recording."""
    # deferred: istlung.analysis.batch costs 1660 ms at import
    from istlung.analysis.batch import analyse_files, write_table

    if out is not None and out.parent.exists() and not out.parent.is_dir():
        raise IstlungError(f"cannot write {str(out)!r}: {str(out.parent)!r} is not a folder")
    pages = {}
    if report is not None:
        if len(paths) == 1 and report.suffix.lower() in (".html", ".htm"):
            pages = {0: report}
        else:
            if report.exists() and not report.is_dir():
                raise IstlungError(f"--report {str(report)!r} with several files must be a "
                                   "folder (one page per recording)")
            pages = _report_pages(report, paths)
    failed: list[str] = []
    with _progress() as bar:
        task = bar.add_task("analysing", total=len(paths))

        def on_result(k, path, res, rec, error):
            if error is not None:
                failed.append(str(path))
                bar.console.print(f"error: {path}: {_without_name(error, path)}",
                                  markup=False, highlight=False, soft_wrap=True)
            else:
                try:
                    if k in pages:
                        # deferred: istlung.report.recording costs 1910 ms at import
                        from istlung.report.recording import write_report

                        write_report(res, rec, pages[k], title=Path(path).name)
                    if plot is not None:
                        from istlung.plotting.analysis import plot_ist

                        with _naming(plot):
                            plot_ist(res, plot)
                except (IstlungError, OSError) as exc:
                    bar.console.print(f"error: {path}: figure or report not written: "
                                      f"{' '.join(str(exc).split())}", markup=False,
                                      highlight=False, soft_wrap=True)
                    failed.append(str(path))
            bar.advance(task)

        df = analyse_files(paths, method=method, read_options=reader, on_result=on_result,
                           **opts)
    if out is not None:
        write_table(df, out)
    if json_out:
        _print_json(df.to_dict(orient="records"))
    else:
        _print_batch(df, out, report if pages else None)
    return 0 if not failed else EXIT_BAD_INPUT


def _print_batch(df, out: Path | None, report: Path | None) -> None:
    # deferred: rich.console costs 30 ms at import
    from rich.console import Console
    from rich.markup import escape

    # deferred: rich.table costs 20 ms at import
    from rich.table import Table

    table = Table(title=f"IST of {len(df)} recording(s)")
    for col in ("file", "quality", "VD [L]", "ELV [L]", "Qp [L/min]", "breaths"):
        table.add_column(col, justify="left" if col in ("file", "quality") else "right")
    for r in df.itertuples():
        table.add_row(escape(Path(r.file).name), r.quality, f"{r.vd_l:.4g}",
                      f"{r.elv_l:.4g}", f"{r.qp_l_min:.4g}", str(r.n_breaths))
    console = Console()
    console.print(table)
    n_bad = int((df["quality"] == "failed").sum())
    console.print(f"{len(df) - n_bad} of {len(df)} recording(s) analysed"
                  + (f"; wrote {escape(str(out))}" if out is not None else "")
                  + (f"; reports in {escape(str(report))}" if report is not None else ""))


def _analyze_trend(path: Path, reader: dict, opts: dict, method: str, window, step,
                   out: Path | None, plot: Path | None, report: Path | None,
                   json_out: bool) -> None:
    """One recording in sliding windows: the trend table, CSV, figure and report."""
    # deferred: istlung.analysis.batch costs 1660 ms at import
    from istlung.analysis.batch import write_table
    from istlung.analysis.trend import analyse_trend

    rec = read_recording(path, **reader)
    # the bar appears once the recording is conditioned and the first window is done:
    # a refusal of the whole recording stays one line on stderr
    with contextlib.ExitStack() as stack:
        state: dict = {}

        def progress(done, total):
            if "bar" not in state:
                state["bar"] = stack.enter_context(_progress())
                state["task"] = state["bar"].add_task("windows", total=total)
            state["bar"].update(state["task"], completed=done, total=total)

        df = analyse_trend(rec, window=window, step=step, method=method, progress=progress,
                           **opts)
    if (df["quality"] == "failed").all():
        raise IstlungError(f"no window of the trend could be analysed; the first: "
                           f"{df['warning'].iloc[0]}")
    if out is not None:
        write_table(df, out)
    if plot is not None:
        from istlung.plotting.trend import plot_trend

        with _naming(plot):
            plot_trend(df, plot)
    if report is not None:
        # deferred: istlung.report.recording costs 1910 ms at import
        from istlung.report.recording import write_trend_report

        write_trend_report(df, rec, report, title=path.name)
    a = df.attrs
    if json_out:
        _print_json({"file": str(path), "method": a["method"], "period_s": a["period_s"],
                     "period_source": a["period_source"], "window_length_s": a["window_s"],
                     "step_s": a["step_s"],
                     "delay_s": a["delay_s"], "response_time_s": a["response_time_s"],
                     "conditioning": a["conditioning"], "notes": a["notes"],
                     "warnings": a["warnings"], "trend": df.to_dict(orient="records")})
        return
    # deferred: rich.console costs 30 ms at import
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"IST trend, {a['method']} method, period {a['period_s']:g} s, "
                        f"windows of {a['window_s']:g} s every {a['step_s']:g} s")
    for col in ("window [s]", "VD [L]", "ELV [L]", "Qp [L/min]", "breaths", "quality"):
        table.add_column(col, justify="left" if col == "quality" else "right")
    for r in df.itertuples():
        table.add_row(f"{r.t_start:g}-{r.t_end:g}", f"{r.vd_l:.4g} ± {r.vd_se_l:.2g}",
                      f"{r.elv_l:.4g} ± {r.elv_se_l:.2g}",
                      f"{r.qp_l_min:.4g} ± {r.qp_se_l_min:.2g}", str(r.n_breaths), r.quality)
    console = Console()
    console.print(table)
    n_bad = int((df["quality"] == "failed").sum())
    console.print(f"{len(df) - n_bad} of {len(df)} window(s) analysed; analyser delay "
                  f"{a['delay_s']:.3f} s, response time {a['response_time_s']:.3f} s")
    for n in a["notes"]:
        typer.echo(f"note: {n}", err=True)
    for w in a["warnings"]:
        typer.echo(f"warning: {w}", err=True)


def _result_table(res):
    # deferred: rich.table costs 20 ms at import
    from rich.table import Table

    table = Table(title=f"IST, {res.method} method, period {res.period:g} s, "
                        f"{res.n_breaths} breaths")
    for col in ("quantity", "value", "SE", "unit"):
        table.add_column(col, justify="right" if col in ("value", "SE") else "left")
    for name, label, unit in (("vd", "deadspace VD", "L"), ("elv", "lung volume ELV", "L"),
                              ("qp", "pulmonary blood flow Qp", "L/min")):
        table.add_row(label, f"{getattr(res, name):.4g}", f"{getattr(res, name + '_se'):.2g}",
                      unit)
    return table


@app.command()
def ist(
    more_periods: Annotated[list[float] | None, typer.Argument(
        help="Further forcing periods (so that --periods 60 180 works).",
        show_default=False)] = None,
    subject: Annotated[str, typer.Option(help="Built-in subject or TOML path.")] = "normal",
    periods: Annotated[list[float] | None, typer.Option(
        help="Forcing periods [s] (default 60 180); the ratios use the first two.",
        show_default=False)] = None,
    method: Annotated[str, typer.Option(help="tidal, sinusoid or model.")] = "tidal",
    noise: Annotated[float, typer.Option(help="SD of noise on the N2O fraction.")] = 0.0,
    seed: Annotated[int, typer.Option(help="Seed of the noise.")] = 0,
    multi: Annotated[bool, typer.Option(
        "--multi", help="One multi-forcing test (the sum of the periods' sines) instead "
                        "of one test per period.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Simulate a subject at each forcing period, analyse, compare with the truth."""
    # deferred: istlung.analysis.ist costs 2740 ms at import
    from istlung.analysis.ist import run_ist
    from istlung.parameters import Protocol

    plist = list(periods or []) + list(more_periods or [])
    plist = plist or [60.0, 180.0]
    try:
        run = run_ist(subject, plist, method=method, protocol=Protocol(noise_f=noise),
                      seed=seed, multi_forcing=multi)
    except IstlungError as exc:
        raise _fail(exc) from None
    if json_out:
        _print_json(run.to_dict())
        return
    _print_ist(run)


def _print_ist(run) -> None:
    # deferred: rich.console costs 30 ms at import
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"IST of {run.subject.name}, {run.method} method")
    for col in ("period [s]", "quantity", "truth", "recovered", "SE", "error [%]"):
        table.add_column(col, justify="right")
    for r in run.table.to_dict(orient="records"):
        table.add_row(f"{r['period_s']:g}", f"{r['quantity']} [{r['unit']}]",
                      f"{r['truth']:.4g}", f"{r['recovered']:.4g}", f"{r['se']:.2g}",
                      f"{r['error_pct']:+.2f}")
    console = Console()
    console.print(table)
    if run.ratios:
        p1, p2 = run.ratios["periods"]
        console.print(f"ELV{p1:g}/ELV{p2:g} = {run.ratios['elv_ratio']:.3f}    "
                      f"Qp{p1:g}/Qp{p2:g} = {run.ratios['qp_ratio']:.3f}")
    for p, res in run.results.items():
        for w in res.warnings:
            typer.echo(f"warning ({p:g} s): {w}", err=True)


@app.command()
def demo(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the recording and figures.")]
    = Path("demo-output"),
) -> None:
    """Simulate the standard subject, analyse it, print the result, write the figures."""
    # deferred: istlung.analysis.api costs 1940 ms at import
    from istlung.analysis.api import analyse
    from istlung.model import simulate as run

    # deferred: istlung.parameters costs 160 ms at import
    from istlung.parameters import Protocol, load_subject

    subject = load_subject("normal")
    try:
        rec = run(subject, Protocol(), seed=0)
        csv, png = out / "normal_180s.csv", out / "normal_180s.png"
        _write(rec, csv, "csv", png)
        results = [analyse(rec, method=m) for m in ("tidal", "sinusoid", "model")]
        from istlung.plotting.analysis import plot_ist

        fig_path = out / "normal_180s_ist.png"
        with _naming(fig_path):
            plot_ist(results[0], fig_path)
    except (IstlungError, OSError) as exc:
        raise _fail(exc) from None
    _summary(rec, csv, png)
    # deferred: rich.console costs 30 ms at import
    from rich.console import Console
    from rich.table import Table

    table = Table(title="IST of the standard subject (normal, 180 s forcing, noise-free)")
    for col in ("quantity", "truth", *(r.method for r in results), "unit"):
        table.add_column(col, justify="left" if col in ("quantity", "unit") else "right")
    for name, attr, label, unit in (("vd", "vd", "VD", "L"), ("elv", "va", "ELV", "L"),
                                    ("qp", "qp", "Qp", "L/min")):
        truth = getattr(subject, attr)
        cells = [f"{getattr(r, name):.3f} ({100 * (getattr(r, name) / truth - 1):+.1f}%)"
                 for r in results]
        table.add_row(label, f"{truth:.3f}", *cells, unit)
    console = Console()
    console.print(table)
    console.print(f"[bold]figure[/]       {fig_path}")


_ROWS = (
    ("vd", "L"), ("va", "L"), ("vt", "L"), ("ti", "s"), ("rr", "breaths/min"),
    ("gamma", "1/s"), ("shunt", "L/min"), ("cardiac_output", "L/min"),
    ("tidal_fraction", "-"), ("volume_fraction", "-"), ("perfusion_fraction", "-"),
)


def _fmt(value) -> str:
    if isinstance(value, (tuple, list)):
        return ", ".join(f"{v:g}" for v in value)
    return f"{value:g}"


@app.command()
def subjects() -> None:
    """List the built-in subjects and the standard body, with their sources."""
    # deferred: rich.console costs 30 ms at import
    from rich.console import Console
    from rich.markup import escape

    # deferred: rich.table costs 20 ms at import
    from rich.table import Table

    # deferred: istlung.parameters.sets costs 290 ms at import
    from istlung.parameters.sets import STANDARD_BODY, SUBJECTS

    console = Console()
    table = Table(title="Built-in subjects")
    table.add_column("parameter")
    table.add_column("unit")
    for name in SUBJECTS:
        table.add_column(name, justify="right")
    for key, unit in _ROWS:
        table.add_row(key, escape(unit), *(_fmt(SUBJECTS[s][key]) for s in SUBJECTS))
    console.print(table)
    for name, d in SUBJECTS.items():
        console.print(f"  {name}: {escape(d['source'])}")
    console.print()

    body = Table(title="Standard body")
    body.add_column("compartment")
    for col in ("blood volume [L]", "tissue volume [L]", "partition [-]", "flow share [-]"):
        body.add_column(escape(col), justify="right")
    for k, name in enumerate(STANDARD_BODY["names"]):
        body.add_row(name, *(f"{STANDARD_BODY[c][k]:g}" for c in
                             ("blood_volume", "tissue_volume", "partition", "flow_fraction")))
    console.print(body)
    console.print(f"  source: {escape(STANDARD_BODY['source'])}")


from istlung.cli.studies import register as _register_studies  # noqa: E402

_register_studies(app)
from istlung.fit_cli import register as _register_fit  # noqa: E402

_register_fit(app)


#: Options that take several values after one flag (``--period 60 180``).
MULTI_VALUE_OPTIONS = ("--period", "--amplitude")


def expand_multi_value(argv: list[str]) -> list[str]:
    """Let ``--period 60 180`` mean ``--period 60 --period 180``.

    Numbers that follow the value of an option of :data:`MULTI_VALUE_OPTIONS`
    are further values of that option (a file cannot be named by a bare
    number there; write ``./180`` for that).

    Parameters
    ----------
    argv : list of str
        Command-line arguments after the program name.

    Returns
    -------
    list of str
        The arguments with each further value preceded by its option.
    """
    out: list[str] = []
    option = None  # the multi-value option whose values are being read
    pending = False  # its first value is still to come
    for i, tok in enumerate(argv):
        if tok == "--" and not pending:
            return out + list(argv[i:])
        if pending:
            out.append(tok)
            pending = False
            continue
        if option is not None and _is_number(tok):
            out += [option, tok]
            continue
        option = None
        if tok in MULTI_VALUE_OPTIONS:
            option, pending = tok, True
            out.append(tok)
        else:
            if tok.partition("=")[0] in MULTI_VALUE_OPTIONS and "=" in tok:
                option = tok.partition("=")[0]
            out.append(tok)
    return out


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return not text.startswith("-")


def main() -> None:
    """Console-script entry point (``istlung``, ``python -m istlung``): the command runs
    in a process of its own (:func:`istlung.cli._process.own`)."""
    _process.own()
    app(args=expand_multi_value(sys.argv[1:]), prog_name="istlung")

