"""Group comparison of recorded ISTs from a manifest (paper Fig. 3c-d; docs/studies.md, Compare).

Each recording of the manifest (:func:`~istlung.io.manifest.read_manifest`) is
read, conditioned as :func:`istlung.analyse` conditions a recording (the delay
from the manifest, the ``delay`` argument or estimated) and analysed at its
period; the ratios short / long per (subject, group) are compared by a paired
t-test when both groups hold the same subjects, else by Student's t-test.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from istlung.analysis import simulated as sim
from istlung.analysis.groups import group_tests, ratio_table
from istlung.errors import IstlungError
from istlung.io import read_recording
from istlung.io.manifest import inputs_sha256, read_manifest
from istlung.parameters import _checks as ck
from istlung.plotting.studies import plot_compare
from istlung.runner import Failure
from istlung.studies._common import analyse_one
from istlung.studies.engine import RunOptions, Study, StudyResult, run_study


def analyse_file(item: dict):
    """Read one recording, condition it as a recording, analyse it (a runner task).

    Parameters
    ----------
    item : dict
        ``file`` (path), ``period`` [s], ``delay`` (seconds or ``"auto"``) and
        ``analysis`` (``method``, ``discard``, ``window``).

    Returns
    -------
    dict or Failure
        The analysis result dict of :func:`~istlung.studies._common.analyse_one`
        plus ``delay_s`` (the delay removed); a Failure when the file cannot be
        read or analysed.
    """
    try:
        rec = read_recording(item["file"])
    except IstlungError as exc:
        return Failure(" ".join(str(exc).split()), "invalid")
    # a recording, not a simulated run: the conditioning of istlung.analyse (units,
    # sign, volume balance, the analyser response), with the manifest's delay
    opts = dict(item["analysis"], delay=item["delay"], response_time="auto",
                flow_correction="auto")
    return analyse_one(rec, float(item["period"]), opts, keep=("delay_s",))


@dataclass
class CompareResult(StudyResult):
    """Results of :func:`compare_study`.

    Attributes
    ----------
    recordings : DataFrame
        One row per manifest row: subject, group, period, path, delay used
        [s], recovered ``vd``, ``elv`` [L], ``qp`` [L/min], standard errors,
        breaths, status, message.
    ratios : DataFrame
        One row per (subject, group) with both periods: ``elv_short``,
        ``elv_long``, ``qp_short``, ``qp_long``, ``elv_ratio``, ``qp_ratio``.
    tests : DataFrame
        Per ratio: ``test`` (``paired`` or ``unpaired``), ``statistic``,
        ``p_value``, ``df``, group sizes and means.
    """

    recordings: pd.DataFrame
    ratios: pd.DataFrame
    tests: pd.DataFrame


def compare_study(manifest_path, out=None, method: str = "tidal", *, delay="auto",
                  overwrite: bool = False, n_workers: int | None = None,
                  progress: bool = True, discard: float = sim.DISCARD,
                  window: float = sim.WINDOW, chunk_size: int = 1,
                  scheduler: str | None = None, resume: bool = False,
                  executor=None) -> CompareResult:
    """Analyse a manifest of recordings and compare the heterogeneity ratios of two groups.

    Parameters
    ----------
    manifest_path : path-like
        The manifest CSV (:func:`~istlung.io.manifest.read_manifest`).
    method : {"tidal", "sinusoid", "model"}
        Analysis method.
    delay : float or "auto", [s]
        Analyser delay for rows without a ``delay_s`` value.
    out, overwrite, resume, n_workers, scheduler, chunk_size, progress, executor
        How the study runs (:class:`~istlung.studies.engine.RunOptions`); ``out``
        receives ``recordings``, ``ratios``, ``tests`` (CSV + Parquet),
        ``summary.json`` and ``compare.png``. ``chunk_size`` counts recordings
        (default 1); with ``scheduler`` every worker must see the recordings at
        the same paths; ``resume`` needs the manifest and every recording
        unchanged (their SHA-256 is recorded).
    discard, window : float, [s]
        Analysis window.

    Returns
    -------
    CompareResult

    Raises
    ------
    IstlungError
        A bad manifest, an unknown method, bad run options, or too few
        subjects with ratios for the test.
    RunError
        The Dask cluster cannot be reached or was lost (stored chunks are kept).
    """
    method, discard, window = sim.check_analysis(method, discard, window)
    if not (isinstance(delay, str) and delay.strip().lower() == "auto"):
        delay = ck.bounded("delay", delay, 0.0, 10.0)
    opts = RunOptions(out, overwrite, resume, n_workers, scheduler, chunk_size, progress, executor)
    m = read_manifest(manifest_path)
    analysis = dict(method=method, discard=discard, window=window)
    items, keys = [], []  # a key: the item without its absolute path (the folder may move)
    for r in m.itertuples():
        d = str(getattr(r, "delay_s", "")).strip() if "delay_s" in m.columns else ""
        d = delay if d == "" else "auto" if d.lower() == "auto" else float(d)
        key = dict(period=float(r.period), delay=d, analysis=analysis)
        items.append(dict(key, file=str(r.file)))
        keys.append(dict(key, path=str(r.path)))
    settings = dict(manifest=str(Path(manifest_path)), method=method, delay=delay,
                    discard_s=discard, window_s=window)
    study = Study("compare", None,
                  lambda: dict(manifest=os.path.relpath(Path(manifest_path).resolve(),
                                                        Path(out).resolve()), method=method,
                               delay=delay, discard=discard, window=window,
                               inputs_sha256=inputs_sha256(manifest_path, m["file"])),
                  items, lambda results: _tabulate(results, m, settings),
                  {"compare.png": lambda r: plot_compare(
                      r.ratios, r.tests, r.summary["groups"], r.summary["periods_s"],
                      r.summary["paired"], (("elv_ratio", "ELV"), ("qp_ratio", "Qp")))},
                  f"Compare ({len(items)} recordings, {method})", task=analyse_file, keys=keys)
    return run_study(study, opts)


def _tabulate(results, m: pd.DataFrame, settings: dict) -> CompareResult:
    """Tables and tests of the analysed recordings (everything after the runner)."""
    rows = []
    for r, v in zip(m.itertuples(), results.values, strict=True):
        row = dict(subject=r.subject, group=r.group, period=float(r.period), path=r.path,
                   delay_s=(v["delay_s"] if isinstance(v, dict) else math.nan))
        rows.append(dict(row, **sim.result_columns(v, None)))
    recs = pd.DataFrame(rows)
    groups = list(dict.fromkeys(m["group"]))
    short, long_ = sorted(m["period"].unique())
    ratios = ratio_table(recs, short, long_)
    same = {g: set(m.loc[m["group"] == g, "subject"]) for g in groups}
    paired = same[groups[0]] == same[groups[1]]
    tests = group_tests(ratios, groups, paired)
    summary = dict(
        study="compare", **settings, groups=groups, periods_s=[float(short), float(long_)],
        design="paired (same subjects in both groups)" if paired else
        "unpaired (different subjects)", paired=paired, n_recordings=len(recs),
        n_failed=results.n_failed, failures=results.failure_messages(), n_ratios=len(ratios))
    return CompareResult(recordings=recs, ratios=ratios, tests=tests, summary=summary)

