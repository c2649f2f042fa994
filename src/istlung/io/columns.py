"""Column names and units: map what a laboratory calls a signal to an istlung role.

A header cell such as ``Flow (L/min)``, ``flow [mL/s]``, ``Flow L/s``, ``V'``,
``time_ms`` or ``N2O [%]`` is split into a name and a unit; the name gives the
role (time, flow, volume, N2O) and the unit the scale to istlung's units
(s, L/s, L, fraction).
"""

from __future__ import annotations

import re

from istlung.errors import IstlungError, fail

ROLES = ("time", "flow", "volume", "fn2o")
OPTION = {"time": "time_col", "flow": "flow_col", "volume": "volume_col", "fn2o": "fn2o_col"}
UNIT_OPTION = {"time": "time_unit", "flow": "flow_unit", "volume": "volume_unit",
               "fn2o": "concentration"}
LABEL = {"time": "time", "flow": "flow", "volume": "volume", "fn2o": "N2O"}
# the istlung names: an exact match wins over any other candidate
ISTLUNG_NAMES = {"time": "time_s", "flow": "flow_l_s", "volume": "volume_l", "fn2o": "fn2o"}

# canonical unit -> factor to the istlung unit
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "min": 60.0, "h": 3600.0}
FLOW_UNITS = {"L/s": 1.0, "L/min": 1.0 / 60.0, "mL/s": 1e-3, "mL/min": 1e-3 / 60.0}
VOLUME_UNITS = {"L": 1.0, "mL": 1e-3}
CONCENTRATION_UNITS = {"fraction": 1.0, "percent": 0.01}
UNITS = {"time": TIME_UNITS, "flow": FLOW_UNITS, "volume": VOLUME_UNITS,
         "fn2o": CONCENTRATION_UNITS}

# spellings (after :func:`_squash`) -> canonical unit, per role
_SPELLINGS = {
    "time": {"s": "s", "sec": "s", "secs": "s", "second": "s", "seconds": "s",
             "ms": "ms", "msec": "ms", "msecs": "ms", "millisecond": "ms",
             "milliseconds": "ms", "min": "min", "mins": "min", "minute": "min",
             "minutes": "min", "h": "h", "hr": "h", "hrs": "h", "hour": "h", "hours": "h"},
    "flow": {"l/s": "L/s", "lps": "L/s", "l/min": "L/min", "lpm": "L/min", "l/m": "L/min",
             "ml/s": "mL/s", "ccs": "mL/s", "cc/s": "mL/s", "ml/min": "mL/min",
             "mlpm": "mL/min", "cc/min": "mL/min"},
    "volume": {"l": "L", "ml": "mL", "cc": "mL"},
    "fn2o": {"%": "percent", "percent": "percent", "pct": "percent", "vol%": "percent",
             "%vol": "percent", "fraction": "fraction", "frac": "fraction",
             "l/l": "fraction", "ml/ml": "fraction", "1": "fraction"},
}
# recognised but refused: unit -> why
_REFUSED = {
    "fn2o": {"ppm": "ppm", "mmhg": "a partial pressure (mmHg)",
             "kpa": "a partial pressure (kPa)"},
}
# the options accept the canonical units and these aliases
_OPTION_ALIASES = {
    "time": {"s": "s", "ms": "ms", "min": "min", "h": "h"},
    "flow": {"L/s": "L/s", "l/s": "L/s", "L/min": "L/min", "l/min": "L/min",
             "mL/s": "mL/s", "ml/s": "mL/s", "mL/min": "mL/min", "ml/min": "mL/min"},
    "volume": {"L": "L", "l": "L", "mL": "mL", "ml": "mL"},
    "fn2o": {"fraction": "fraction", "percent": "percent", "%": "percent"},
}

_BRACKETED = re.compile(r"^(?P<name>.*?)\s*[\(\[\{<](?P<unit>[^\)\]\}>]*)[\)\]\}>]\s*$")


def _squash(unit: str) -> str:
    """Lower-case a unit and write it in one spelling: ``L·min⁻¹`` -> ``l/min``."""
    u = unit.strip().strip("()[]{}").strip().lower().replace("µ", "u").replace("μ", "u")
    u = re.sub(r"litres?|liters?", "l", u)
    u = re.sub(r"\bsecs?\b|\bseconds?\b", "s", u)
    u = re.sub(r"\bminutes?\b|\bmins\b", "min", u)
    u = re.sub(r"\s*(\^|\*\*)?\s*(-1|⁻¹)", "-1", u)
    u = re.sub(r"[·\.\*\s]+(?=[a-z]+-1)", " ", u)
    u = re.sub(r"\s*([a-z]+)-1", r"/\1", u)
    u = re.sub(r"\s*/\s*", "/", u)
    u = re.sub(r"\s+per\s+", "/", u)
    return u.replace(" ", "")


def parse_unit(role: str, text: str) -> str | None:
    """Canonical unit of ``role`` spelled ``text``, or None if not recognised.

    Raises
    ------
    IstlungError
        A unit istlung recognises but does not read (N2O in ppm or as a
        partial pressure).
    """
    u = _squash(text)
    if u in _REFUSED.get(role, {}):
        raise IstlungError(
            f"the N2O column is in {_REFUSED[role][u]}: istlung reads N2O as a fraction or in "
            "percent; convert the column, or name another with fn2o_col=... and "
            "concentration='fraction' or 'percent'")
    return _SPELLINGS[role].get(u)


def option_unit(role: str, value: str) -> str:
    """Canonical unit of an explicit unit option; IstlungError if not allowed."""
    aliases = _OPTION_ALIASES[role]
    if value not in aliases:
        raise fail(UNIT_OPTION[role], value,
                   f"allowed are {', '.join(dict.fromkeys(aliases.values()))}")
    return aliases[value]


def split_header(text: str) -> tuple[str, str | None]:
    """Split a header cell into (name, unit text or None).

    ``Flow (L/min)`` -> ("Flow", "L/min"); ``time [s]`` -> ("time", "s");
    ``Flow L/s`` -> ("Flow", "L/s"); ``N2O %`` -> ("N2O", "%");
    ``flow_l_s`` -> ("flow", "l_s"); other cells -> (text, None).
    """
    t = str(text).strip()
    m = _BRACKETED.match(t)
    if m and m.group("name"):
        return m.group("name").strip(), m.group("unit").strip()
    parts = t.rsplit(None, 1)
    if len(parts) == 2 and any(_squash(parts[1]) in s or _squash(parts[1]) in _REFUSED.get(r, {})
                               for r, s in _SPELLINGS.items()):
        return parts[0].strip(), parts[1].strip()
    tokens = re.split(r"[_\s]+", t)
    if len(tokens) >= 2:
        for k in (2, 1):
            if len(tokens) > k:
                tail = "/".join(tokens[-k:]) if k == 2 else tokens[-1]
                sq = _squash(tail)
                if any(sq in s for s in _SPELLINGS.values()) or sq in _REFUSED["fn2o"]:
                    return "_".join(tokens[:-k]), tail
    return t, None


def _key(name: str) -> str:
    return re.sub(r"[^a-z0-9'₂]", "", name.lower().replace("₂", "2"))


def role_of(name: str) -> str | None:
    """Role of a column name without its unit: time, flow, volume, fn2o or None."""
    k = _key(name)
    raw = name.strip().lower()
    if not k:
        return None
    if "n2o" in k or "nitrous" in k:
        return "fn2o"
    if "flow" in k or k in ("v'", "vdot", "v̇", "q", "qdot", "q'") or raw in ("v'", "v̇"):
        return "flow"
    if k in ("t", "time", "tijd", "zeit", "temps", "tiempo", "elapsed", "elapsedtime",
             "relativetime", "timefromstart", "sec", "seconds", "timestamp") \
            or k.startswith("time"):
        return "time"
    if "volume" in k or k in ("v", "vol", "vt", "lungvolume"):
        return "volume"
    return None


def describe(headers: list[str]) -> str:
    return ", ".join(str(h) for h in headers) or "(none)"


def map_columns(headers: list[str], options: dict, *, source: str,
                units_row: list[str] | None = None, roles=ROLES,
                unit_key: str = "header") -> tuple[dict, dict]:
    """Choose the column of each role and the unit the file gives it.

    Parameters
    ----------
    headers : list of str
        Column names as in the file.
    options : dict
        ``time_col``, ``flow_col``, ``volume_col``, ``fn2o_col`` (None: detect;
        ``volume_col`` None means "do not use a volume column", "auto" detect).
    source : str
        File name for messages.
    units_row : list of str, optional
        A row of units under the header, aligned with ``headers``.
    unit_key : str
        What a unit found in a name is called in the record ("header").

    Returns
    -------
    columns : dict
        role -> column index, or None for an absent volume.
    units : dict
        role -> (canonical unit, where found) for units the file states.
    """
    names = [str(h).strip() for h in headers]
    split = [split_header(h) for h in names]
    found = {role: _choose(role, options.get(OPTION[role]), names, split, source)
             for role in roles}
    units: dict[str, tuple[str, str]] = {}
    for role, i in found.items():
        if i is not None:
            unit = _stated_unit(role, i, names, split, units_row, unit_key, source)
            if unit is not None:
                units[role] = unit
    _check_distinct(found, names, source)
    return found, units


def _choose(role: str, opt, names: list[str], split, source: str) -> int | None:
    """Index of the column of ``role``: named by its option, else detected."""
    if role == "volume" and opt is None:
        return None
    if opt is not None and opt != "auto":
        return _explicit(role, str(opt), names, split, source)
    exact = [i for i, n in enumerate(names) if n == ISTLUNG_NAMES[role]]
    if exact:
        return exact[0]
    cands = [i for i, (n, _) in enumerate(split) if role_of(n) == role]
    if len(cands) > 1:
        shown = ", ".join(repr(names[i]) for i in cands)
        raise IstlungError(
            f"{source}: more than one {LABEL[role]} column ({shown}); choose one with "
            f"{OPTION[role]}=...")
    if cands:
        return cands[0]
    if role == "volume":
        return None
    raise IstlungError(
        f"{source}: missing column {ISTLUNG_NAMES[role]!r} (no {LABEL[role]} column "
        f"recognised); found columns {describe(names)}; name it with {OPTION[role]}=...")


def _stated_unit(role: str, i: int, names: list[str], split, units_row, unit_key: str,
                 source: str) -> tuple[str, str] | None:
    """(unit, where found) the file states for column ``i``: its name, else the units row."""
    unit = _unit_from(role, split[i][1], names[i], source)
    where = unit_key
    if units_row is not None and i < len(units_row) and str(units_row[i]).strip():
        row_unit = _unit_from(role, str(units_row[i]), names[i], source)
        if unit is not None and row_unit is not None and row_unit != unit:
            raise IstlungError(
                f"{source}: column {names[i]!r} says {unit} but the units row says "
                f"{row_unit}; give the unit with {UNIT_OPTION[role]}=...")
        if unit is None and row_unit is not None:
            unit, where = row_unit, "units_row"
    return None if unit is None else (unit, where)


def _check_distinct(found: dict, names: list[str], source: str) -> None:
    """Refuse one column chosen for two roles."""
    used = [i for i in found.values() if i is not None]
    if len(set(used)) != len(used):
        dup = next(i for i in used if used.count(i) > 1)
        raise IstlungError(f"{source}: column {names[dup]!r} was chosen for two roles; "
                           "name each with time_col=, flow_col=, fn2o_col=")


def _unit_from(role: str, text: str | None, column: str, source: str) -> str | None:
    if text is None:
        return None
    try:
        unit = parse_unit(role, text)
    except IstlungError as exc:
        raise IstlungError(f"{source}: column {column!r}: {exc}") from None
    if unit is None and _unitlike(text):
        allowed = ", ".join(UNITS[role])
        raise IstlungError(
            f"{source}: column {column!r} has unit {text!r}, which istlung does not know for "
            f"{LABEL[role]}: allowed are {allowed}; give the unit with {UNIT_OPTION[role]}=...")
    return unit


def _unitlike(text: str) -> bool:
    """True if ``text`` reads as a unit (``m3/h``, ``ft^3``), not a qualifier (``BTPS``)."""
    u = _squash(text)
    return bool(u) and u != "*" and (any(ch in u for ch in "/%^³") or bool(
        re.fullmatch(r"(u|m|c|d|k)?(l|m3|cm3|ft3|cfm|s|ms|min|h|hz)", u)))


def _explicit(role: str, opt: str, names: list[str], split, source: str) -> int:
    for match in (lambda i: names[i] == opt,
                  lambda i: names[i].lower() == opt.strip().lower(),
                  lambda i: split[i][0].lower() == opt.strip().lower()):
        hits = [i for i in range(len(names)) if match(i)]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise IstlungError(f"{source}: {OPTION[role]}={opt!r} matches several columns "
                               f"({', '.join(repr(names[i]) for i in hits)}); give the full name")
    raise IstlungError(
        f"{source}: missing column {opt!r} ({OPTION[role]}); found columns {describe(names)}")
