"""Analyse many recordings: one row per file, a bad file recorded with its reason.

:func:`analyse_files` is what ``istlung analyze FILE [FILE ...] --out
results.csv`` runs: every file is read and analysed with the same options;
a file that cannot be read or analysed, or whose result cannot be a lung's
(:class:`~istlung.analysis.api.ImplausibleResult`), is a row with
``quality = "failed"`` and the reason in ``error``, and the others are still
analysed.
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from istlung.analysis.api import analyse
from istlung.errors import IstlungError
from istlung.io import read_recording
from istlung.io._atomic import atomic_path

#: Columns of the batch table, in order.
BATCH_COLUMNS = ("file", "quality", "vd_l", "vd_se_l", "elv_l", "elv_se_l", "qp_l_min",
                 "qp_se_l_min", "method", "delay_s", "response_time_s", "window_start_s",
                 "window_end_s", "n_breaths", "warnings", "error")

#: Separator of several warnings in one ``warnings`` cell.
WARNING_SEPARATOR = " | "


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def result_row(path, res) -> dict:
    """The batch row of one analysed file (see :data:`BATCH_COLUMNS`)."""
    return dict(file=str(path), quality=str(res.quality), vd_l=float(res.vd),
                vd_se_l=float(res.vd_se), elv_l=float(res.elv), elv_se_l=float(res.elv_se),
                qp_l_min=float(res.qp), qp_se_l_min=float(res.qp_se), method=str(res.method),
                delay_s=float(res.delay_s), response_time_s=float(res.response_time_s),
                window_start_s=float(res.window[0]), window_end_s=float(res.window[1]),
                n_breaths=int(res.n_breaths),
                warnings=WARNING_SEPARATOR.join(_one_line(w) for w in res.warnings),
                error="")


def failed_row(path, reason: str) -> dict:
    """The batch row of a file that was not analysed."""
    nan = math.nan
    return dict(file=str(path), quality="failed", vd_l=nan, vd_se_l=nan, elv_l=nan,
                elv_se_l=nan, qp_l_min=nan, qp_se_l_min=nan, method="", delay_s=nan,
                response_time_s=nan, window_start_s=nan, window_end_s=nan, n_breaths=0,
                warnings="", error=_one_line(reason))


def analyse_files(paths, period: float | None = None, *, method: str = "auto",
                  read_options: dict | None = None, on_result=None,
                  **analyse_options) -> pd.DataFrame:
    """Analyse each recording file; one row per file, failures included.

    Parameters
    ----------
    paths : iterable of path-like
        Recording files (any format :func:`istlung.io.read_recording` reads).
    period : float, optional, [s]
        Forcing period of every file; default each file's ``meta['period']``,
        else found from its inspired concentration
        (:func:`~istlung.analysis.period.estimate_period`).
    method : str
        As for :func:`~istlung.analysis.api.analyse` (default ``"auto"``).
    read_options : dict, optional
        Options of :func:`istlung.io.read_recording` (column names, units).
    on_result : callable, optional
        Called as ``on_result(index, path, result, recording, error)`` after
        each file: ``result`` and ``recording`` are None and ``error`` the
        reason (str) for a failed file. The command line draws its progress
        bar, prints the errors and writes the reports from it.
    **analyse_options
        Further options of :func:`~istlung.analysis.api.analyse` (``discard``,
        ``window``, ``delay``, ``response_time``, ...).

    Returns
    -------
    pandas.DataFrame
        Columns :data:`BATCH_COLUMNS`: ``file``, ``quality`` (``good`` |
        ``check`` | ``unreliable`` | ``failed``), ``vd_l``, ``vd_se_l``,
        ``elv_l``, ``elv_se_l`` [L], ``qp_l_min``, ``qp_se_l_min`` [L/min],
        ``method``, ``delay_s``, ``response_time_s`` [s], ``window_start_s``,
        ``window_end_s`` [s], ``n_breaths``, ``warnings`` (joined by
        :data:`WARNING_SEPARATOR`) and ``error`` (empty unless failed).
    """
    rows = []
    for k, path in enumerate(paths):
        rec = res = None
        error = None
        try:
            rec = read_recording(Path(path), **(read_options or {}))
            res = analyse(rec, period=period, method=method, **analyse_options)
            rows.append(result_row(path, res))
        except (IstlungError, OSError) as exc:
            error = _one_line(str(exc) or type(exc).__name__)
            rows.append(failed_row(path, error))
            res = None
        if on_result is not None:
            on_result(k, path, res, rec if res is not None else None, error)
    out = pd.DataFrame(rows, columns=list(BATCH_COLUMNS))
    out["n_breaths"] = out["n_breaths"].astype(int)
    return out


analyze_files = analyse_files


def write_table(df: pd.DataFrame, path) -> None:
    """Write a result table as CSV atomically: the file appears complete or not at all.

    Raises
    ------
    IstlungError
        The file cannot be written (naming ``path``).
    """
    target = Path(path)
    try:
        with atomic_path(target) as tmp:
            df.to_csv(tmp, index=False, float_format="%.6g")
    except OSError as exc:
        raise IstlungError(f"cannot write {str(target)!r}: {exc.strerror or exc}") from None
