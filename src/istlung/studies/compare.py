"""Group comparison of recorded ISTs from a manifest (paper Fig. 3c-d).

Manifest
--------
A CSV file with the columns ``subject, group, period, path`` (one row per
recording; ``period`` in s; ``path`` relative to the manifest's folder, or
absolute) and optionally ``delay_s``: the analyser transport delay of that
recording in seconds, or ``auto`` to estimate it from the recording
(default: the ``delay`` argument). Other columns are kept but not used.
Checked before anything is analysed, each failure one message:

* the file exists and has the four columns, at least one row and no empty cell;
* periods are numbers > 0 and there are exactly two distinct periods
  (ratios are short / long: ELV60/ELV180 and Qp60/Qp180 for the usual
  periods);
* there are exactly two groups (any two labels; the first to appear in the
  manifest is shown first);
* no (subject, group, period) appears twice;
* every recording file exists.

Analysis
--------
Each recording is read (:func:`istlung.read_recording`), conditioned as
:func:`istlung.analyse` conditions a recording (units, flow sign, volume
balance, the analyser delay, estimated unless the manifest or the ``delay``
argument gives it, and its response) and analysed at its manifest period with
``method`` over the default window. A
recording whose analysis fails is counted and listed; its subject then has no
ratio in that group. Ratios need both periods of a (subject, group).

Tests per ratio: when the two groups hold the same subjects in the manifest
(a repeated-measures design such as the same animals before and after
injury) a **paired** t-test (``scipy.stats.ttest_rel``) on the subjects with
a ratio in both groups; otherwise an **unpaired** Student t-test
(``scipy.stats.ttest_ind``, equal variances, as in the paper). Each group
(or the set of pairs) needs at least 2 subjects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from istlung.errors import IstlungError
from istlung.plotting.studies import p_stars, plot_ratios
from istlung.runner import Failure
from istlung.studies import _common as cm
from istlung.studies.engine import RunOptions, Study, StudyResult, run_study

MANIFEST_COLUMNS = ("subject", "group", "period", "path")

RATIOS = (("elv_ratio", "ELV ratio"), ("qp_ratio", "Qp ratio"))


def _fmt_list(values, limit: int = 5) -> str:
    vals = [str(v) for v in values]
    more = f" and {len(vals) - limit} more" if len(vals) > limit else ""
    return ", ".join(vals[:limit]) + more


def read_manifest(manifest_path) -> pd.DataFrame:
    """Read and validate a manifest (see module notes).

    Returns
    -------
    DataFrame
        Columns ``subject``, ``group`` (str), ``period`` (float, [s]),
        ``path`` (as written), ``file`` (resolved Path), ``row`` (line number
        in the file), ``delay_s`` (str or float, if the column exists).

    Raises
    ------
    IstlungError
        Any of the problems listed in the module notes.
    """
    p = Path(manifest_path)
    m = _read_table(p)
    _check_periods_and_groups(m, p.name)
    _check_duplicates(m, p.name)
    base = p.resolve().parent
    m["file"] = [Path(s) if Path(s).is_absolute() else base / s for s in m["path"]]
    lost = [f"{r.path} (line {r.row})" for r in m.itertuples() if not Path(r.file).is_file()]
    if lost:
        raise IstlungError(f"manifest {p.name!r}: {len(lost)} recording file(s) not found "
                           f"(paths are relative to {str(base)!r}): {_fmt_list(lost, 3)}")
    for r in m.itertuples() if "delay_s" in m.columns else ():
        d = str(r.delay_s).lower()
        if d not in ("", "auto") and not 0.0 <= _number(d) <= 10.0:
            raise IstlungError(f"manifest {p.name!r} line {r.row}: delay_s = "
                               f"{r.delay_s!r} is invalid: seconds in [0, 10] or 'auto'")
    return m.reset_index(drop=True)


def _number(text: str) -> float:
    """``float(text)``, NaN when it is not a finite number."""
    try:
        v = float(text)
    except ValueError:
        return math.nan
    return v if math.isfinite(v) else math.nan


def _read_table(p: Path) -> pd.DataFrame:
    """The manifest's cells as stripped text, the four columns present, a ``row`` column."""
    if not p.is_file():
        raise IstlungError(f"manifest {str(p)!r} does not exist")
    try:
        m = pd.read_csv(p, dtype=str, keep_default_na=False, skipinitialspace=True)
    except pd.errors.EmptyDataError:
        raise IstlungError(f"manifest {str(p)!r} is empty: it needs the header "
                           f"{','.join(MANIFEST_COLUMNS)} and one row per recording") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise IstlungError(f"manifest {str(p)!r} is not a readable CSV table "
                           f"({' '.join(str(exc).split())})") from None
    m.columns = [str(c).strip() for c in m.columns]
    missing = [c for c in MANIFEST_COLUMNS if c not in m.columns]
    if missing:
        raise IstlungError(f"manifest {p.name!r} lacks column(s) {', '.join(missing)}: "
                           f"required are {', '.join(MANIFEST_COLUMNS)} (found "
                           f"{', '.join(m.columns) or 'none'})")
    if len(m) == 0:
        raise IstlungError(f"manifest {p.name!r} has no rows: list one recording per row")
    m = m.copy()
    for c in m.columns:
        m[c] = m[c].astype(str).str.strip()
    m["row"] = np.arange(2, len(m) + 2)  # line numbers (line 1 is the header)
    for c in MANIFEST_COLUMNS:
        empty = m.loc[m[c] == "", "row"].tolist()
        if empty:
            raise IstlungError(f"manifest {p.name!r} has an empty {c!r} on line(s) "
                               f"{_fmt_list(empty)}")
    return m


def _check_periods_and_groups(m: pd.DataFrame, name: str) -> None:
    """Periods > 0 [s] (made floats), exactly two of them and exactly two groups."""
    periods = pd.to_numeric(m["period"], errors="coerce")
    bad = m.loc[~(np.isfinite(periods) & (periods > 0)), ["row", "period"]]
    if len(bad):
        r = bad.iloc[0]
        raise IstlungError(f"manifest {name!r} line {r['row']}: period = {r['period']!r} is "
                           "invalid: must be a number of seconds > 0")
    m["period"] = periods.astype(float)
    distinct = sorted(m["period"].unique())
    if len(distinct) != 2:
        raise IstlungError(f"manifest {name!r} has {len(distinct)} distinct period(s) "
                           f"({_fmt_list(f'{v:g} s' for v in distinct)}): it needs exactly "
                           "two (e.g. 60 and 180 s) to form the ratios")
    groups = list(dict.fromkeys(m["group"]))
    if len(groups) != 2:
        raise IstlungError(f"manifest {name!r} has {len(groups)} group(s) "
                           f"({_fmt_list(repr(g) for g in groups)}): it needs exactly two "
                           "groups (any two labels, e.g. control and injured)")


def _check_duplicates(m: pd.DataFrame, name: str) -> None:
    key = ["subject", "group", "period"]
    dup = m[m.duplicated(key, keep=False)]
    if len(dup):
        first = dup.iloc[0]
        rows = dup.loc[(dup[key] == first[key]).all(axis=1), "row"].tolist()
        raise IstlungError(f"manifest {name!r} has duplicate rows: subject "
                           f"{first['subject']!r}, group {first['group']!r}, period "
                           f"{first['period']:g} s appears on lines {_fmt_list(rows)} "
                           f"({len(dup)} duplicated row(s) in all); each (subject, group, "
                           "period) must appear once")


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
    from istlung.io import read_recording

    try:
        rec = read_recording(item["file"])
    except IstlungError as exc:
        return Failure(" ".join(str(exc).split()), "invalid")
    # a recording, not a simulated run: the conditioning of istlung.analyse (units,
    # sign, volume balance, the analyser response), with the manifest's delay
    opts = dict(item["analysis"], delay=item["delay"], response_time="auto",
                flow_correction="auto")
    return cm.analyse_one(rec, float(item["period"]), opts, keep=("delay_s",))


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
    TABLES = {"recordings": "recordings", "ratios": "ratios", "tests": "tests"}


def compare_study(manifest_path, out=None, method: str = "tidal", *, delay="auto",
                  overwrite: bool = False, n_workers: int | None = None,
                  progress: bool = True, discard: float = cm.DISCARD,
                  window: float = cm.WINDOW, chunk_size: int = 1,
                  scheduler: str | None = None, resume: bool = False,
                  executor=None) -> CompareResult:
    """Analyse a manifest of recordings and compare the heterogeneity ratios of two groups.

    Parameters
    ----------
    manifest_path : path-like
        The manifest CSV (see module notes).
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
    method, discard, window = cm.check_analysis(method, discard, window)
    if not (isinstance(delay, str) and delay.strip().lower() == "auto"):
        delay = cm.check_fraction("delay", delay, 0.0, 10.0)
    chunk_size = cm.check_count("chunk_size", chunk_size, 1)
    opts = RunOptions(out, overwrite, resume, n_workers, scheduler, chunk_size, progress,
                      executor).checked()
    m = read_manifest(manifest_path)
    analysis = dict(method=method, discard=discard, window=window)
    items = []
    for r in m.itertuples():
        d = str(getattr(r, "delay_s", "")).strip() if "delay_s" in m.columns else ""
        d = delay if d == "" else "auto" if d.lower() == "auto" else float(d)
        items.append(dict(file=str(r.file), period=float(r.period), delay=d,
                          analysis=analysis))
    settings = dict(manifest=str(Path(manifest_path)), method=method, delay=delay,
                    discard_s=discard, window_s=window)
    study = Study("compare", None,
                  lambda: dict(manifest=str(Path(manifest_path).resolve()), method=method,
                               delay=delay, discard=discard, window=window,
                               inputs_sha256=_inputs_sha256(manifest_path, m["file"])),
                  items, lambda results: _tabulate(results, m, settings), plot_compare,
                  "compare.png", f"Compare ({len(items)} recordings, {method})",
                  task=analyse_file)
    return run_study(study, opts)


def _inputs_sha256(manifest_path, files) -> str:
    """SHA-256 over the manifest and every recording it lists (in order)."""
    import hashlib

    h = hashlib.sha256()
    for f in [Path(manifest_path), *(Path(x) for x in files)]:
        h.update(str(f.name).encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda fh=fh: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def _tabulate(results, m: pd.DataFrame, settings: dict) -> CompareResult:
    """Tables and tests of the analysed recordings (everything after the runner)."""
    rows = []
    for r, v in zip(m.itertuples(), results.values, strict=True):
        row = dict(subject=r.subject, group=r.group, period=float(r.period), path=r.path,
                   delay_s=(v["delay_s"] if isinstance(v, dict) else math.nan))
        if isinstance(v, Failure):
            row.update(vd=math.nan, elv=math.nan, qp=math.nan, vd_se=math.nan,
                       elv_se=math.nan, qp_se=math.nan, n_breaths=0, status=v.kind,
                       message=v.message)
        else:
            row.update({k: v[k] for k in ("vd", "elv", "qp", "vd_se", "elv_se", "qp_se",
                                          "n_breaths")}, status="ok", message=v["warning"])
        rows.append(row)
    recs = pd.DataFrame(rows)
    groups = list(dict.fromkeys(m["group"]))
    short, long_ = sorted(m["period"].unique())
    ratios = ratio_table(recs, short, long_)
    same = {g: set(m.loc[m["group"] == g, "subject"]) for g in groups}
    paired = same[groups[0]] == same[groups[1]]
    tests = group_tests(ratios, groups, paired)
    summary = dict(
        study="compare", manifest=settings["manifest"], method=settings["method"],
        groups=groups, periods_s=[float(short), float(long_)],
        design="paired (same subjects in both groups)" if paired else
        "unpaired (different subjects)", paired=paired, delay=settings["delay"],
        discard_s=settings["discard_s"], window_s=settings["window_s"],
        n_recordings=len(recs), n_failed=results.n_failed,
        failures_by_kind=results.failure_counts(), failures=results.failure_messages(),
        n_ratios=len(ratios))
    return CompareResult(recordings=recs, ratios=ratios, tests=tests, summary=summary)


def ratio_table(recs: pd.DataFrame, short: float, long_: float) -> pd.DataFrame:
    """ELV and Qp ratios (short / long period) per (subject, group) with both periods."""
    ok = recs[recs["status"] == "ok"]
    rows = []
    for (subject, group), _g in recs.groupby(["subject", "group"], sort=False):
        a = ok[(ok["subject"] == subject) & (ok["group"] == group)]
        s, lg = a[a["period"] == short], a[a["period"] == long_]
        if len(s) != 1 or len(lg) != 1:
            continue
        s, lg = s.iloc[0], lg.iloc[0]
        er, qr = s["elv"] / lg["elv"], s["qp"] / lg["qp"]
        if not (np.isfinite(er) and np.isfinite(qr)):
            continue
        rows.append(dict(subject=subject, group=group, elv_short=s["elv"],
                         elv_long=lg["elv"], qp_short=s["qp"], qp_long=lg["qp"],
                         elv_ratio=er, qp_ratio=qr))
    cols = ["subject", "group", "elv_short", "elv_long", "qp_short", "qp_long", "elv_ratio",
            "qp_ratio"]
    return pd.DataFrame(rows, columns=cols)


def group_tests(ratios: pd.DataFrame, groups: list, paired: bool) -> pd.DataFrame:
    """Paired or unpaired t-tests of each ratio between the two groups.

    Raises
    ------
    IstlungError
        Fewer than 2 pairs (paired) or 2 subjects per group (unpaired).
    """
    from scipy.stats import ttest_ind, ttest_rel

    a_name, b_name = groups
    rows = []
    for col, label in RATIOS:
        a = ratios[ratios["group"] == a_name].set_index("subject")[col]
        b = ratios[ratios["group"] == b_name].set_index("subject")[col]
        if paired:
            common = [s for s in a.index if s in b.index]
            if len(common) < 2:
                raise IstlungError(f"the paired t-test of the {label} needs at least 2 subjects "
                                   f"with ratios in both groups; found {len(common)}")
            x, y = a.loc[common].to_numpy(float), b.loc[common].to_numpy(float)
            res = ttest_rel(x, y)
            df = len(common) - 1
        else:
            x, y = a.to_numpy(float), b.to_numpy(float)
            if x.size < 2 or y.size < 2:
                raise IstlungError(f"the t-test of the {label} needs at least 2 subjects per "
                                   f"group; found {x.size} ({a_name}) and {y.size} ({b_name})")
            res = ttest_ind(x, y, equal_var=True)
            df = x.size + y.size - 2
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise IstlungError(f"non-finite {label} values reached the t-test")
        rows.append(dict(ratio=col, label=label, test="paired" if paired else "unpaired",
                         scipy_function="ttest_rel" if paired else "ttest_ind",
                         group_a=a_name, group_b=b_name, n_a=int(x.size), n_b=int(y.size),
                         mean_a=float(x.mean()), mean_b=float(y.mean()),
                         mean_difference=float(x.mean() - y.mean()),
                         statistic=float(res.statistic), p_value=float(res.pvalue), df=df))
    return pd.DataFrame(rows)


def plot_compare(result: CompareResult):
    """Fig. 3c-d: ratios per group (paired subjects joined) with the t-test p-values."""
    groups, paired = result.summary["groups"], result.summary["paired"]
    short, long_ = result.summary["periods_s"]
    r, tests = result.ratios, result.tests.set_index("ratio")
    samples, pairs, titles, ylabels = [], [], [], []
    for (col, _), letter, q in zip(RATIOS, "cd", ("ELV", "Qp"), strict=True):
        samples.append([r.loc[r["group"] == g, col].to_numpy(float) for g in groups])
        a, b = (r[r["group"] == g].set_index("subject")[col] for g in groups)
        pairs.append([(a[s], b[s]) for s in a.index.intersection(b.index)] if paired else [])
        label, p = f"{q}{short:g}/{q}{long_:g}", float(tests.loc[col, "p_value"])
        titles.append(f"({letter}) {label}: {tests.loc[col, 'test']} t-test p = {p:.2g} "
                      f"{p_stars(p)}")
        ylabels.append(f"{label} [-]")
    return plot_ratios(samples, groups, titles, ylabels, width=9,
                       jitter=0.0 if paired else 0.12, pairs=pairs)
