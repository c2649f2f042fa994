"""Turn columns read from a file or table into a validated Recording, with units.

Every reader (text, Parquet, DataFrame, EDF, WFDB, LabChart) ends here: the
columns chosen for each role, the units the file states, and the options
decide the conversion to istlung's units (s, L/s positive on inspiration, L,
fraction), and what was decided is recorded in ``meta["read"]``.
"""

from __future__ import annotations

import importlib

import numpy as np

from istlung.errors import IstlungError, fail
from istlung.io import columns as C
from istlung.recording import Recording, _checked_signals

# kept for callers of the old module-level tables
FLOW_UNITS = {"L/s": 1.0, "l/s": 1.0, "L/min": 1.0 / 60.0, "l/min": 1.0 / 60.0,
              "mL/s": 1e-3, "ml/s": 1e-3, "mL/min": 1e-3 / 60.0, "ml/min": 1e-3 / 60.0}
CONCENTRATION_UNITS = {"fraction": 1.0, "percent": 0.01, "%": 0.01}

COLUMN_OPTIONS = ("time_col", "flow_col", "volume_col", "fn2o_col")
UNIT_OPTIONS = ("time_unit", "flow_unit", "volume_unit", "concentration", "inspiration_sign")
TABLE_OPTIONS = COLUMN_OPTIONS + UNIT_OPTIONS


def check_options(options: dict, allowed=TABLE_OPTIONS) -> dict:
    """Reject unknown option names; fill the defaults (None; ``volume_col`` "auto")."""
    unknown = [k for k in options if k not in allowed]
    if unknown:
        raise IstlungError(f"unknown reading option {unknown[0]!r}: allowed are "
                           f"{', '.join(allowed)}")
    out = {k: options.get(k) for k in allowed}
    if "volume_col" in out and "volume_col" not in options:
        out["volume_col"] = "auto"
    return out


def unit_options(options: dict) -> dict:
    """Validate the unit options; return role -> canonical unit (only those given)."""
    given = {}
    for role, key in C.UNIT_OPTION.items():
        value = options.get(key)
        if value is not None:
            given[role] = C.option_unit(role, value)
    sign = options.get("inspiration_sign")
    if sign is not None and sign not in (1, -1):
        raise fail("inspiration_sign", sign, "allowed are 1 and -1")
    return given


def frame_to_recording(frame, meta: dict | None = None, *, source: str = "recording",
                       read: dict | None = None, **options) -> Recording:
    """Validate a table of signals and convert it to a :class:`Recording`.

    Parameters
    ----------
    frame : pandas.DataFrame
        The table as read; extra columns are ignored.
    meta : dict, optional
        Metadata from the file.
    source : str
        File name for messages and ``meta["source"]``.
    read : dict, optional
        What the file reader detected, merged into ``meta["read"]``.
    time_col, flow_col, fn2o_col : str, optional
        Column names; by default detected from the header (``time_s``,
        ``Time (ms)``, ``Flow (L/min)``, ``V'``, ``N2O [%]``, ``FN2O`` ...).
    volume_col : str or None, optional
        Volume column; by default detected, and if there is none the volume is
        the running (trapezoidal) integral of flow. None: ignore any volume
        column and integrate.
    time_unit : {"s", "ms", "min"}, optional
        Default: from the header, else guessed from the sample interval.
    flow_unit : {"L/s", "L/min", "mL/s", "mL/min"}, optional
        Default: from the header or units row, else L/s.
    volume_unit : {"L", "mL"}, optional
        Default: from the header or units row, else the volume of the flow
        unit (mL for mL/s and mL/min, otherwise L).
    concentration : {"fraction", "percent"}, optional
        Default: from the header or units row, else percent if the values
        exceed 1 (a fraction cannot), else fraction.
    inspiration_sign : {1, -1}, optional
        Sign of inspiratory flow in the file (default 1, istlung's).

    Returns
    -------
    Recording
        Time [s], flow [L/s] positive on inspiration, volume [L], N2O
        [fraction]. Empty cells become NaN; time must be finite and strictly
        increasing.

    Raises
    ------
    IstlungError
        Missing or ambiguous columns, non-numeric cells, bad time axis,
        unknown units.
    """
    options = check_options(options)
    unit_options(options)
    names = [str(c).strip() for c in frame.columns]
    if frame.shape[1] == 0:
        raise IstlungError(f"{source}: the table has no columns; expected time, flow and N2O")
    found, file_units = C.map_columns(names, options, source=source)
    if len(frame) == 0:
        raise IstlungError(f"{source}: the table has a header but no data rows")
    data = {}
    for role, i in found.items():
        if i is not None:
            data[role] = numeric_column(frame.iloc[:, i], names[i], source)
    return build_recording(data, {r: names[i] for r, i in found.items() if i is not None},
                           file_units, options, source=source, meta=meta, read=read,
                           ignored=[n for j, n in enumerate(names) if j not in found.values()])


def numeric_column(col, name: str, source: str, decimal: str = ".") -> np.ndarray:
    """A column as float64; IstlungError naming the first non-numeric cell."""
    # deferred: pandas costs 380 ms at import
    import pandas as pd

    if col.dtype == np.float64:
        return col.to_numpy()
    if col.dtype.kind in "iufb":
        return col.to_numpy(dtype=np.float64)
    text = col.astype(str).str.strip()
    if decimal == ",":
        text = text.str.replace(",", ".", regex=False)
    num = pd.to_numeric(text.where(col.notna(), None), errors="coerce")
    bad = num.isna() & col.notna() & (text != "") & (text.str.lower() != "nan")
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise IstlungError(
            f"{source}: column {name!r} has a non-numeric cell {str(col.iloc[i])!r} at data "
            f"row {i + 1}; every cell must be a number (empty cells are read as gaps)")
    return num.to_numpy(dtype=np.float64)


def _resolve_units(data: dict, file_units: dict, given: dict, source: str):
    """role -> (unit, source of the unit, note or None)."""
    out = {}
    for role in data:
        if role in given:
            out[role] = (given[role], "option", None)
        elif role in file_units:
            out[role] = (file_units[role][0], file_units[role][1], None)
    if "time" not in out:
        t = data["time"]
        dt = float(np.median(np.diff(t[:20001]))) if t.size >= 2 else 0.0
        if 1.0 <= dt <= 100.0:
            out["time"] = ("ms", "guess",
                           f"time read in ms: the column gives no unit and its median sample "
                           f"interval is {dt:g}, which in ms is {1000.0 / dt:g} Hz (in s it "
                           f"would be {1.0 / dt:g} Hz); give time_unit='s' if it is in seconds")
        else:
            out["time"] = ("s", "default", None)
    if "flow" not in out:
        out["flow"] = ("L/s", "default", None)
    if "volume" in data and "volume" not in out:
        out["volume"] = ("mL" if out["flow"][0].startswith("mL") else "L", "default", None)
    if "fn2o" not in out:
        f = data["fn2o"]
        finite = f[np.isfinite(f)]
        if finite.size and float(np.max(finite)) > 1.0 and \
                float(np.quantile(finite, 0.95)) > 1.0:
            out["fn2o"] = ("percent", "guess",
                           f"N2O read in percent: the column gives no unit and its values reach "
                           f"{float(np.max(finite)):g}, impossible for a fraction; give "
                           "concentration='fraction' to refuse this")
        else:
            out["fn2o"] = ("fraction", "default", None)
    return out


def build_recording(data: dict, names: dict, file_units: dict, options: dict, *,
                    source: str, meta: dict | None = None, read: dict | None = None,
                    ignored: list | None = None, time_s: np.ndarray | None = None
                    ) -> Recording:
    """Convert role arrays in file units into a Recording and record what was done.

    Parameters
    ----------
    data : dict
        role -> float64 array in the file's units (``time`` may be absent if
        ``time_s`` is given).
    names : dict
        role -> column name or channel label as in the file.
    file_units : dict
        role -> (canonical unit, where it was found) for units the file states.
    options : dict
        The reading options (see :func:`frame_to_recording`).
    source : str
        File name.
    meta, read : dict, optional
        Metadata from the file; detection notes of the reader.
    ignored : list of str, optional
        Columns not used.
    time_s : ndarray, optional
        Time axis [s] built by the reader (EDF, WFDB).
    """
    given = unit_options(options)
    if time_s is not None:
        data = {"time": time_s, **data}
        file_units = {"time": ("s", "sample_rate"), **file_units}
        given.pop("time", None)
    units = _resolve_units(data, file_units, given, source)
    read = dict(read or {})
    warnings = list(read.get("warnings", []))
    for role in data:
        note = units[role][2]
        if note:
            warnings.append(note)
    t = data["time"]
    tf = C.TIME_UNITS[units["time"][0]]
    if tf != 1.0:
        t = t * tf
    flow = data["flow"]
    sign = options.get("inspiration_sign")
    scale = C.FLOW_UNITS[units["flow"][0]] * (1 if sign is None else sign)
    if scale != 1.0:
        flow = flow * scale
    fn2o = data["fn2o"]
    cf = C.CONCENTRATION_UNITS[units["fn2o"][0]]
    if cf != 1.0:
        fn2o = fn2o * cf
    vol = data.get("volume")
    if vol is not None:
        vscale = C.VOLUME_UNITS[units["volume"][0]] * (1 if sign is None else sign)
        if vscale != 1.0:
            vol = vol * vscale
    t, flow, vol, fn2o = _checked_signals(t, flow, fn2o, vol, source=source, where="data row")
    meta = dict(meta or {})
    meta["source"] = source
    read.update({
        "columns": {r: names.get(r) for r in C.ROLES},
        "units": {r: {"unit": units[r][0], "source": units[r][1]} for r in units},
        "inspiration_sign": {"value": 1 if sign is None else int(sign),
                             "source": "default" if sign is None else "option"},
        "volume": "column" if "volume" in data else "integrated from flow",
        "ignored_columns": list(ignored or []),
        "rows": int(t.size),
        "warnings": warnings,
    })
    if "volume" not in data:
        read["units"]["volume"] = {"unit": "L", "source": "integrated"}
    meta["read"] = read
    return Recording(time_s=t, flow_l_s=flow, volume_l=vol, fn2o=fn2o, meta=meta)


#: How to install the optional libraries of the EDF and WFDB readers.
INSTALL = "pip install 'istlung[formats]'"


def optional_library(module: str, what: str):
    """Import the optional library ``module`` that reading ``what`` (EDF, WFDB) needs.

    Raises
    ------
    IstlungError
        The library is not installed; the message says how to install it.
    """
    try:
        return importlib.import_module(module)
    except ImportError:
        raise IstlungError(f"reading {what} needs the optional extra: {INSTALL}") from None


def channels_to_recording(labels: list[str], dims: list[str], rates: list[float], load,
                          options: dict, *, source: str, meta: dict, read: dict) -> Recording:
    """Build a Recording from the channels of a biosignal file (EDF, WFDB).

    Parameters
    ----------
    labels, dims : list of str
        Channel labels and physical dimensions (units) as in the file.
    rates : list of float, [Hz]
        Sampling rate of each channel.
    load : callable
        ``load(k)`` returns channel ``k`` as a float64 array in its unit.
    options : dict
        Reading options; ``time_col`` and ``time_unit`` do not apply (the time
        axis comes from the flow channel's sampling rate).

    Notes
    -----
    Channels sampled at another rate than flow are interpolated linearly onto
    the flow's sample times (NaN past their last sample), and ``meta["read"]``
    says so.
    """
    options = check_options(options)
    for key in ("time_col", "time_unit"):
        if options.get(key) is not None:
            raise IstlungError(f"{source}: option {key} does not apply to {read['format']} "
                               "files (time comes from the sampling rate)")
    found, file_units = C.map_columns(labels, options, source=source, units_row=dims,
                                      roles=C.ROLES[1:])
    file_units = {r: (u, "header") for r, (u, _) in file_units.items()}
    kflow = found["flow"]
    fs = float(rates[kflow])
    if not np.isfinite(fs) or fs <= 0:
        raise IstlungError(f"{source}: channel {labels[kflow]!r} has sampling rate {fs:g} Hz; "
                           "expected a positive rate")
    data = {"flow": np.asarray(load(kflow), dtype=np.float64)}
    n = data["flow"].size
    t = np.arange(n, dtype=np.float64) / fs
    warnings = list(read.get("warnings", []))
    resampled = {}
    for role in ("volume", "fn2o"):
        k = found.get(role)
        if k is None:
            continue
        y = np.asarray(load(k), dtype=np.float64)
        rk = float(rates[k])
        if rk == fs and y.size == n:
            data[role] = y
            continue
        tk = np.arange(y.size, dtype=np.float64) / rk
        data[role] = np.interp(t, tk, y, right=np.nan)
        resampled[role] = {"channel": labels[k], "from_hz": rk, "to_hz": fs}
        warnings.append(f"channel {labels[k]!r} ({rk:g} Hz) was interpolated linearly onto the "
                        f"flow channel's {fs:g} Hz sample times")
    read = {**read, "warnings": warnings, "fs": fs, "resampled": resampled,
            "channels": list(labels)}
    meta = {**meta, "fs": fs}
    return build_recording(data, {r: labels[k] for r, k in found.items() if k is not None},
                           file_units, options, source=source, meta=meta, read=read,
                           ignored=[lab for j, lab in enumerate(labels)
                                    if j not in found.values()], time_s=t)
