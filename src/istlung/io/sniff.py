"""Find the layout of a text export from its first few kilobytes.

Encoding (UTF-8 with or without BOM, UTF-16 with BOM, else Latin-1), line ends,
delimiter (comma, semicolon, tab, whitespace), decimal mark (point or comma),
free-text preamble lines, the header line, an optional units row under it, and
whether the file is a LabChart text export.
"""

from __future__ import annotations

import codecs
import re
from dataclasses import dataclass, field
from pathlib import Path

from istlung.errors import IstlungError, fail
from istlung.io import columns

SAMPLE_BYTES = 32 * 1024
MAX_LINES = 300  # lines of the sample scored per candidate layout
WHITESPACE = r"\s+"
# (delimiter, decimal) pairs in order of preference on a tie
# (a ';' file whose sample holds only integers most likely uses the decimal comma)
_CANDIDATES = ((",", "."), (";", ","), (";", "."), ("\t", "."), ("\t", ","),
               (WHITESPACE, "."), (WHITESPACE, ","))
_NAN = {"nan", "na", "n/a", "-", "--", "*", "null", "none", "inf", "-inf", "+inf"}
_NUM = {d: re.compile(r"^[+-]?(\d+(" + re.escape(d) + r"\d*)?|" + re.escape(d)
                      + r"\d+)([eE][+-]?\d+)?$") for d in (".", ",")}
LABCHART_KEYS = ("Interval=", "ChannelTitle=", "UnitName=", "TimeFormat=", "ExcelDateTime=",
                 "DateFormat=", "Range=", "TopValue=", "BottomValue=")


@dataclass
class Layout:
    """What :func:`sniff` found; line numbers are 0-based physical lines."""

    encoding: str
    delimiter: str
    decimal: str
    header_line: int
    header: list[str]
    units_row: list[str] | None
    first_data_line: int
    n_fields: int
    preamble: list[str] = field(default_factory=list)
    labchart: dict | None = None
    clock_time: bool = False


def read_sample(path: Path) -> tuple[str, str, bool]:
    """Return (decoded text of the first bytes, encoding, whole file read)."""
    with open(path, "rb") as fh:
        raw = fh.read(SAMPLE_BYTES)
        whole = len(fh.read(1)) == 0
    if raw.startswith(codecs.BOM_UTF8):
        enc = "utf-8-sig"
    elif raw.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        enc = "utf-16"
    else:
        enc = "utf-8"
    if b"\x00" in raw and enc != "utf-16":
        raise IstlungError(f"{path.name}: not a text file (it holds binary data); allowed are "
                           "text tables (.csv .tsv .txt .dat), Parquet, EDF and WFDB")
    try:
        text = raw.decode(enc, errors="strict")
    except UnicodeDecodeError as exc:
        if enc == "utf-8" and exc.start >= len(raw) - 4 and not whole:
            text = raw[:exc.start].decode(enc)  # a character cut by the sample's end
        elif enc == "utf-8":
            enc = "latin-1"
            text = raw.decode(enc)
        else:
            raise IstlungError(f"{path.name}: not readable as {enc} text") from None
    if enc == "utf-16":
        text = text.lstrip("\ufeff")
    return text, enc, whole


_CLOCK = re.compile(r"^\d{1,2}:\d{2}(:\d{2})?([.,]\d+)?$")


def is_clock(cell: str) -> bool:
    """True for a clock time ``hh:mm:ss(.fff)`` or ``mm:ss(.fff)``."""
    return bool(_CLOCK.match(cell))


def _is_num(cell: str, dec: str) -> bool:
    return bool(_NUM[dec].match(cell))


def split_line(line: str, delim: str) -> list[str]:
    if delim == WHITESPACE:
        return line.split()
    return [c.strip().strip('"') for c in line.split(delim)]


def _row_kind(cells: list[str], dec: str) -> tuple[bool, int]:
    """(is a data row, number of numeric cells)."""
    nnum = nbad = 0
    for c in cells:
        if not c or c.lower() in _NAN:
            continue
        if _is_num(c, dec):
            nnum += 1
        else:
            nbad += 1
    first = cells[0] if cells else ""
    if first and is_clock(first):  # a clock time in the first column
        return (nnum >= 1 and nbad <= 2), nnum + 1
    return (nnum >= 2 and nbad <= 1 and _is_num(first, dec)), nnum


def sniff(path: Path, *, delimiter: str | None = None, decimal: str | None = None) -> Layout:
    """Detect the layout of the text table at ``path`` (first 32 KB, at most 300 lines).

    Raises
    ------
    IstlungError
        Empty file, no numeric rows, no header line above them.
    """
    lines, enc, whole = _sample_lines(path)
    if sum(line.startswith(LABCHART_KEYS) for line in lines[:40]) >= 3:
        return _labchart(path, lines, enc, decimal)
    ndata, delim, dec, kinds = _best_layout(lines, _candidates(delimiter, decimal))
    if ndata == 0:
        raise _no_data_rows(path, lines, whole)
    first = _first_run(kinds)
    above = [i for i in range(first) if lines[i].strip()]
    if not above:
        raise IstlungError(
            f"{path.name}: no header line above the first row of numbers (line {first + 1}); "
            "add a line naming the columns, e.g. Time (s),Flow (L/s),N2O (%)")
    n_fields = _modal_width(lines, kinds, delim, first)
    hdr_i, header, units_row = _header_and_units(lines, above, delim)
    preamble = [lines[i] for i in range(hdr_i) if lines[i].strip()]
    clock = is_clock(split_line(lines[first], delim)[0])
    return Layout(encoding=enc, delimiter=delim, decimal=dec, header_line=hdr_i, header=header,
                  units_row=units_row, first_data_line=first, n_fields=n_fields,
                  preamble=preamble, clock_time=clock)


def _sample_lines(path: Path) -> tuple[list[str], str, bool]:
    """(the whole lines of the sample, at most :data:`MAX_LINES`, encoding, whole file read).

    Raises IstlungError for an empty file.
    """
    text, enc, whole = read_sample(path)
    lines = text.splitlines()
    if not whole and lines:
        lines = lines[:-1]  # the sample may cut the last line
    lines = lines[:MAX_LINES]
    if not any(line.strip() for line in lines):
        raise IstlungError(f"{path.name}: the file is empty; expected a header line naming "
                           "the columns and one row of numbers per sample")
    return lines, enc, whole


def _candidates(delimiter: str | None, decimal: str | None) -> list[tuple[str, str]]:
    """The (delimiter, decimal) pairs to score, the options fixing either."""
    if delimiter is None and decimal is None:
        return list(_CANDIDATES)
    cands = [(d if delimiter is None else _delim_option(delimiter),
              c if decimal is None else decimal)
             for d, c in _CANDIDATES]
    return list(dict.fromkeys(c for c in cands if c[0] != "," or c[1] != ","))


def _best_layout(lines: list[str], cands) -> tuple[int, str, str, list]:
    """(number of data rows, delimiter, decimal, kind of each line) of the best candidate:
    the most data rows, then the widest median data row; the first on a tie."""
    best = None
    for delim, dec in cands:
        kinds = [_row_kind(split_line(line, delim), dec) if line.strip() else (False, 0)
                 for line in lines]
        ndata = sum(k[0] for k in kinds)
        width = sorted(k[1] for k in kinds if k[0])
        score = (ndata, width[len(width) // 2] if width else 0)
        if best is None or score > best[0]:
            best = (score, delim, dec, kinds)
    (ndata, _), delim, dec, kinds = best
    return ndata, delim, dec, kinds


def _no_data_rows(path: Path, lines: list[str], whole: bool) -> IstlungError:
    """The error for a sample without rows of numbers (a lone header, or no table)."""
    text_lines = [i for i, line in enumerate(lines)
                  if line.strip() and not line.startswith("#")]
    if len(text_lines) == 1 and whole and max(len(split_line(lines[text_lines[-1]], d))
                                    for d, _ in _CANDIDATES) >= 2:
        return IstlungError(f"{path.name}: the table has a header (line "
                            f"{text_lines[-1] + 1}) but no data rows")
    return IstlungError(
        f"{path.name}: no rows of numbers found (looked for comma, semicolon, tab or "
        "space separated values with a decimal point or comma); expected a header line "
        "and one row of numbers per sample")


def _header_and_units(lines: list[str], above: list[int], delim: str):
    """(header line, header cells, units row or None) from the non-empty lines
    ``above`` the data: the last one, or the one before it when the last is units."""
    hdr_i = above[-1]
    header = split_line(lines[hdr_i], delim)
    if len(above) >= 2 and _looks_like_units(header):
        prev = split_line(lines[above[-2]], delim)
        if abs(len(prev) - len(header)) <= 1 and not _looks_like_units(prev):
            return above[-2], prev, header
    return hdr_i, header, None


def _delim_option(value: str) -> str:
    names = {"comma": ",", "semicolon": ";", "tab": "\t", "\\t": "\t", "space": WHITESPACE,
             "whitespace": WHITESPACE, " ": WHITESPACE}
    value = names.get(value, value)
    if value not in (",", ";", "\t", WHITESPACE):
        raise fail("delimiter", value, "allowed are ',', ';', 'tab', 'whitespace'")
    return value


def _first_run(kinds) -> int:
    """First line of the first run of data rows (three in a row, or all there are)."""
    data = [i for i, k in enumerate(kinds) if k[0]]
    need = min(3, len(data))
    for j in range(len(data) - need + 1):
        if data[j + need - 1] - data[j] == need - 1:
            return data[j]
    return data[0]


def _modal_width(lines, kinds, delim, first) -> int:
    widths: dict[int, int] = {}
    for i in range(first, len(lines)):
        if kinds[i][0]:
            n = len(split_line(lines[i], delim))
            widths[n] = widths.get(n, 0) + 1
    return max(widths, key=lambda n: (widths[n], n))


def _looks_like_units(cells: list[str]) -> bool:
    """True if the cells read as a units row: two or more units, at most one other cell."""
    seen = other = 0
    for c in cells:
        c = c.strip().strip("()[]{}")
        if not c:
            continue
        sq = columns._squash(c)
        if any(sq in s for s in columns._SPELLINGS.values()) or sq in (
                "ppm", "mmhg", "kpa", "cmh2o", "hpa", "v", "mv", "*", "a.u.", "au", "degc",
                "°c", "bpm", "1/min", "mbar", "pa"):
            seen += 1
        else:
            other += 1
    return seen >= 2 and other <= 1


def _labchart(path: Path, lines: list[str], enc: str, decimal: str | None) -> Layout:
    """Layout of a LabChart text export (tab-delimited, ``Key=`` header block)."""
    info, i = _labchart_info(lines)
    if "ChannelTitle" not in info:
        raise IstlungError(f"{path.name}: LabChart text export without a ChannelTitle= line; "
                           "export with channel titles")
    if i >= len(lines):
        raise IstlungError(f"{path.name}: LabChart text export without data rows")
    titles = info["ChannelTitle"]
    units = info.get("UnitName", [""] * len(titles))
    dec = _labchart_decimal(lines[i]) if decimal is None else decimal
    first_cells = [c.strip() for c in lines[i].split("\t")]
    nnum = sum(_is_num(c, dec) for c in first_cells if c)
    has_time = nnum >= len(titles) + 1
    interval_s, iunit = _labchart_interval(path, info.get("Interval", [""])[0])
    header = (["Time"] if has_time else []) + titles
    unit_cells = ([""] if has_time else []) + [u if u != "*" else "" for u in units]
    fmt = info.get("TimeFormat", [""])[0]
    lab = {"interval_s": interval_s, "interval_unit": iunit, "channels": titles,
           "units": units, "time_column": has_time, "time_format": fmt,
           "excel_date_time": info.get("ExcelDateTime", [None])[-1]}
    preamble = [line for line in lines[:i] if line.strip()]
    return Layout(encoding=enc, delimiter="\t", decimal=dec, header_line=i - 1, header=header,
                  units_row=unit_cells, first_data_line=i, n_fields=len(first_cells),
                  preamble=preamble, labchart=lab)


def _labchart_info(lines: list[str]) -> tuple[dict, int]:
    """The ``Key=`` block of a LabChart export: (key -> list of cells, first line after it)."""
    info: dict = {}
    i = 0
    while i < len(lines) and (not lines[i].strip() or "=" in lines[i].split("\t", 1)[0]):
        line = lines[i]
        if line.strip():
            key, _, rest = line.partition("=")
            info[key.strip()] = [c.strip() for c in rest.split("\t")[1:]] if "\t" in rest \
                else [rest.strip()]
        i += 1
    return info, i


def _labchart_decimal(line: str) -> str:
    """Decimal mark of a LabChart data row: a comma when its first two cells read as numbers
    with one and a cell holds a comma, else a point."""
    cells = line.split("\t")
    return "," if all(_is_num(c.strip(), ",") for c in cells[:2] if c.strip()) and \
        any("," in c for c in cells) else "."


def _labchart_interval(path: Path, interval: str) -> tuple[float, str]:
    """(sample interval [s], its unit as written) from the text of ``Interval=``."""
    m = re.match(r"^\s*([0-9.,eE+-]+)\s*(\w+)?", interval)
    if not m:
        raise IstlungError(f"{path.name}: LabChart export without a readable Interval= line "
                           f"({interval!r}); expected e.g. 'Interval=\\t0.01 s'")
    try:
        value = float(m.group(1).replace(",", "."))
    except ValueError:
        value = float("nan")
    iunit = (m.group(2) or "s").lower()
    scale = {"s": 1.0, "ms": 1e-3, "min": 60.0}.get(iunit)
    if scale is None or not value > 0 or value == float("inf"):
        raise IstlungError(f"{path.name}: LabChart Interval= {interval!r} is invalid: expected a "
                           "positive interval in s, ms or min")
    return value * scale, iunit
