"""The manifest of a group comparison: which recording is which subject, group and period.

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
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pandas as pd

from istlung.errors import IstlungError

MANIFEST_COLUMNS = ("subject", "group", "period", "path")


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


def inputs_sha256(manifest_path, files) -> str:
    """SHA-256 [hex] over the manifest and every recording it lists (in order): what a
    resumed comparison must find unchanged."""
    h = hashlib.sha256()
    for f in [Path(manifest_path), *(Path(x) for x in files)]:
        h.update(str(f.name).encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda fh=fh: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()
