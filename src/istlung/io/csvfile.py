"""Text tables: the istlung CSV format and what laboratories export.

istlung writes optional leading metadata lines ``# key: value`` (value as JSON
or plain text), then the header ``time_s,flow_l_s,volume_l,fn2o`` and one row
per sample. It reads that and the usual exports: comma, semicolon, tab or
space separated, decimal point or comma, free-text lines above the header, a
units row under it, BOM and CRLF, LabChart text exports. The layout is found
from the first 32 KB (:mod:`istlung.io.sniff`); the numbers are parsed by
pandas' C parser, only the columns needed.
"""

from __future__ import annotations

import io as _io
from os import PathLike
from pathlib import Path

import numpy as np

from istlung.errors import IstlungError, fail
from istlung.io import columns as C
from istlung.io._atomic import atomic_path
from istlung.io.metadata import decode, encode, normalise_keys
from istlung.io.sniff import LABCHART_KEYS, WHITESPACE, _is_num, sniff, split_line
from istlung.io.tables import (
    TABLE_OPTIONS,
    build_recording,
    check_options,
    numeric_column,
    unit_options,
)
from istlung.recording import COLUMNS, Recording


def write_csv(rec: Recording, path: str | PathLike) -> None:
    """Write ``rec`` in the istlung CSV format (atomically).

    Values are written with 10 significant digits.
    """
    data = np.column_stack([np.asarray(getattr(rec, c), dtype=float) for c in COLUMNS])
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        for key, text in encode(rec.meta):
            fh.write(f"# {key}: {text}\n")
        fh.write(",".join(COLUMNS) + "\n")
        buf = _io.StringIO()
        np.savetxt(buf, data, fmt="%.10g", delimiter=",")
        fh.write(buf.getvalue())


def metadata_from_preamble(lines: list[str]) -> dict:
    """Parse the ``# key: value`` lines of a preamble into a dict (JSON values)."""
    meta: dict = {}
    for line in lines:
        if not line.startswith("#"):
            continue
        body = line[1:].strip()
        if ":" in body:
            k, v = body.split(":", 1)
            meta[k.strip()] = decode(v)
    return normalise_keys(meta)


TEXT_OPTIONS = ("delimiter", "decimal")


def read_csv(path: str | PathLike, **options) -> Recording:
    """Read a text table; options as :func:`istlung.io.tables.frame_to_recording`.

    Also ``delimiter`` (``','``, ``';'``, ``'tab'``, ``'whitespace'``) and
    ``decimal`` (``'.'`` or ``','``) override the detection.
    """
    p = Path(path)
    options = check_options(options, TABLE_OPTIONS + TEXT_OPTIONS)
    unit_options(options)
    dec = options.pop("decimal")
    if dec not in (None, ".", ","):
        raise fail("decimal", dec, "allowed are '.' and ','")
    lay = sniff(p, delimiter=options.pop("delimiter"), decimal=dec)
    meta = metadata_from_preamble(lay.preamble)
    lab = lay.labchart
    header = lay.header
    found, units = _map_columns(p, lay, options)
    if lab is not None:
        meta.setdefault("fs", 1.0 / lab["interval_s"])
    warnings: list[str] = []
    roles = [r for r, i in found.items() if i is not None]
    idx = [found[r] for r in roles]
    data = _parse(p, lay, roles, idx, header, warnings)
    read = _read_record(lay, warnings)
    time_s = None
    if lab is not None:
        read["labchart"] = lab
        time_s = _labchart_time(lab, data, warnings)
    ignored = [h for j, h in enumerate(header) if j not in idx]
    if lay.clock_time and found.get("time") == 0:
        units["time"] = ("s", "clock_time")
    return build_recording(data, {r: header[found[r]] for r in roles}, units, options,
                           source=p.name, meta=meta, read=read, ignored=ignored, time_s=time_s)


def _map_columns(p: Path, lay, options: dict) -> tuple[dict, dict]:
    """The columns of the roles and their units (:func:`istlung.io.columns.map_columns`).

    In a LabChart export the units come from its ``UnitName=`` line, and a time
    column without one is in the unit of its ``Interval=`` line.
    """
    lab = lay.labchart
    if lab is None:
        return C.map_columns(lay.header, options, source=p.name, units_row=lay.units_row)
    if not lab["time_column"] and options["time_col"] is not None:
        raise IstlungError(f"{p.name}: this LabChart export has no time column (time comes "
                           "from Interval=); leave out time_col")
    found, units = C.map_columns(lay.header, options, source=p.name, units_row=lay.units_row,
                                 roles=C.ROLES if lab["time_column"] else C.ROLES[1:])
    units = {r: (u, "header") for r, (u, _) in units.items()}
    if found.get("time") is not None and "time" not in units:
        # the time column is in the unit of the Interval= line
        units["time"] = (lab["interval_unit"], "header")
    return found, units


def _read_record(lay, warnings: list[str]) -> dict:
    """What was detected, for ``meta["read"]`` (``warnings`` is filled later)."""
    lab = lay.labchart
    return {
        "format": "labchart" if lab else "text",
        "encoding": lay.encoding,
        "delimiter": "whitespace" if lay.delimiter == WHITESPACE else lay.delimiter,
        "decimal": lay.decimal,
        "header_line": lay.header_line + 1,
        "data_line": lay.first_data_line + 1,
        "header": lay.header,
        "units_row": lay.units_row if lab is None else None,
        "preamble_lines": len(lay.preamble),
        "preamble": [line[:200] for line in lay.preamble[:50]],
        "warnings": warnings,
    }


def _labchart_time(lab: dict, data: dict, warnings: list[str]):
    """Sample times [s] of a LabChart export without a time column (from ``Interval=``);
    None when it has one."""
    if not lab["time_column"]:
        n = next(iter(data.values())).size
        return np.arange(n, dtype=np.float64) * lab["interval_s"]
    if lab["time_format"] and lab["time_format"] != "StartOfBlock":
        warnings.append(f"LabChart TimeFormat={lab['time_format']}: the time column is read "
                        "as seconds")
    return None


def _parse(p: Path, lay, roles: list[str], idx: list[int], header: list[str],
           warnings: list[str]) -> dict:
    """Parse the needed columns as float64 with pandas' C parser."""
    # deferred: pandas costs 380 ms at import
    import pandas as pd

    # pandas' C parser is fastest without usecols, names or skipinitialspace: read every
    # column, needed ones as float64; rows with extra fields need usecols (slower).
    kw = dict(sep=lay.delimiter, decimal=lay.decimal, header=None, skiprows=lay.first_data_line,
              encoding=lay.encoding, engine="c", skip_blank_lines=True, quotechar='"')
    for r, i in zip(roles, idx, strict=True):
        if i >= lay.n_fields:
            raise IstlungError(
                f"{p.name}: column {header[i]!r} ({r}) is field {i + 1} of the header but the "
                f"data rows have {lay.n_fields} fields; check the delimiter "
                "(delimiter=...) or the header")
    clock = lay.clock_time and "time" in roles and idx[roles.index("time")] == 0
    dtypes = {i: (str if clock and i == 0 else np.float64) for i in idx}
    try:
        try:
            frame = pd.read_csv(p, dtype=dtypes, **kw)
        except pd.errors.ParserError:
            kw["usecols"] = idx
            frame = pd.read_csv(p, dtype=dtypes, **kw)
    except ValueError as exc:
        if isinstance(exc, pd.errors.EmptyDataError):
            raise IstlungError(f"{p.name}: the table has a header but no data rows") from None
        if isinstance(exc, pd.errors.ParserError):
            raise IstlungError(f"{p.name}: not a readable table "
                               f"({str(exc).strip()})".replace("\n", " ")) from None
        kw["usecols"] = sorted(set(idx) | {0})
        frame = _parse_slow(p, lay, roles, idx, header, warnings, kw)
    except UnicodeDecodeError as exc:
        raise IstlungError(f"{p.name}: not readable as {lay.encoding} text ({exc.reason} at "
                           f"byte {exc.start})") from None
    if len(frame) == 0:
        raise IstlungError(f"{p.name}: the table has a header but no data rows")
    if _last_line_short(p, lay):
        frame = frame.iloc[:-1]
        warnings.append(f"the last line has fewer than {lay.n_fields} fields (a truncated "
                        "export?) and was dropped")
        if len(frame) == 0:
            raise IstlungError(f"{p.name}: the table has a header but no complete data rows")
    out = {r: frame[i].to_numpy(dtype=np.float64, copy=False)
           for r, i in zip(roles, idx, strict=True) if not (clock and i == 0)}
    if clock:
        out["time"] = _clock_seconds(frame[0], p.name, header[0], warnings)
    return out


def _clock_seconds(col, source: str, name: str, warnings: list[str]) -> np.ndarray:
    """Clock times ``hh:mm:ss.fff`` (or ``mm:ss.fff``) as seconds from the first sample."""
    # deferred: pandas costs 380 ms at import
    import pandas as pd

    text = col.astype(str).str.strip().str.replace(",", ".", regex=False)
    short = text.str.count(":") == 1
    if short.any():
        text = text.where(~short, "00:" + text)
    td = pd.to_timedelta(text, errors="coerce")
    bad = td.isna() & col.notna()
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise IstlungError(f"{source}: column {name!r} has a cell {str(col.iloc[i])!r} at data "
                           f"row {i + 1} that is not a clock time hh:mm:ss.fff")
    secs = td.dt.total_seconds().to_numpy(dtype=np.float64)
    t = secs - secs[0]
    back = np.flatnonzero(np.diff(t) < -43200.0)  # past midnight
    for k in back:
        t[k + 1:] += 86400.0
    warnings.append(f"time read from clock times in column {name!r}, as seconds from the "
                    f"first sample ({str(col.iloc[0]).strip()})")
    return t


def _parse_slow(p, lay, roles, idx, header, warnings, kw):
    """Re-read as text to name the first non-numeric cell (or a second LabChart block)."""
    # deferred: pandas costs 380 ms at import
    import pandas as pd

    frame = pd.read_csv(p, dtype=str, keep_default_na=False, **kw)
    if lay.labchart is not None:
        first = frame[0].astype(str)
        block = first.str.startswith(LABCHART_KEYS)
        if block.any():
            k = int(np.flatnonzero(block.to_numpy())[0])
            warnings.append(f"the LabChart export holds more than one block; only block 1 "
                            f"({k} samples) was read, the next starts at data row {k + 1}")
            frame = frame.iloc[:k]
    out = {}
    for i in idx:
        col = frame[i].replace("", None)
        out[i] = numeric_column(col, header[i], p.name, lay.decimal)
    return pd.DataFrame(out)


def _last_line_short(p: Path, lay) -> bool:
    """True if the file's last non-empty line has fewer fields than the data rows."""
    with open(p, "rb") as fh:
        fh.seek(0, 2)
        size = fh.tell()
        fh.seek(max(0, size - 4096))
        tail = fh.read()
    enc = "utf-16" if lay.encoding == "utf-16" else lay.encoding
    if enc == "utf-16":
        return False
    text = tail.decode(enc.replace("-sig", ""), errors="replace")
    lines = [line for line in text.splitlines() if line.strip()]
    if len(lines) < 2:
        return False
    cells = split_line(lines[-1], lay.delimiter)
    if len(cells) >= lay.n_fields:
        return False
    return bool(cells) and _is_num(cells[0], lay.decimal)
