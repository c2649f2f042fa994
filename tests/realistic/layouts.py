"""Write a recording the ways laboratories export signals.

Every layout here is *correct*: when a header says ``Flow (L/min)`` the
numbers are in L/min, when it says ``N2O [%]`` they are percent. A reader that
follows the header must get the recording back to the precision written.

    write_layout(recording, path, layout)

Layouts (:data:`LAYOUTS`): ``istlung_csv`` (``Recording.to_csv``), ``tsv``,
``txt_tab``, ``semicolon_decimal_comma``, ``whitespace_dat``, ``preamble``
(four free-text lines above the header), ``units_row`` (a units row under the
header), ``units_in_header`` (``Time (ms)``, ``Flow (L/min)``,
``Volume (mL)``, ``N2O [%]``), ``bom_crlf``, ``extra_columns`` (CO2 %, O2 %,
Paw cmH2O and a text marker column), ``labchart`` (LabChart text export:
``Interval=``, ``ChannelTitle=``, ``UnitName=`` lines, tab-separated) and
``edf`` (EDF through ``edfio``) and ``wfdb`` (a WFDB header ``.hea`` and its
``.dat``, through ``wfdb``), each when its library is installed.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

#: Text precision: 10 significant digits, like ``Recording.to_csv``.
FMT = "%.10g"
_TEXT_RES = {"time_s": 1e-6, "flow_l_s": 1e-8, "fn2o": 1e-10}


@dataclass(frozen=True)
class Layout:
    """One export layout.

    Attributes
    ----------
    suffix : str
        File extension the layout uses.
    resolution : dict
        Absolute resolution of ``time_s``, ``flow_l_s`` and ``fn2o`` as written.
    exact_length : bool
        Whether every sample is written (EDF keeps whole data records only).
    needs : str or None
        Module that must be importable.
    """

    suffix: str
    resolution: dict = field(default_factory=lambda: dict(_TEXT_RES))
    exact_length: bool = True
    needs: str | None = None


LAYOUTS = {
    "istlung_csv": Layout(".csv"),
    "tsv": Layout(".tsv"),
    "txt_tab": Layout(".txt"),
    "semicolon_decimal_comma": Layout(".csv"),
    "whitespace_dat": Layout(".dat"),
    "preamble": Layout(".csv"),
    "units_row": Layout(".csv"),
    "units_in_header": Layout(".csv"),
    "bom_crlf": Layout(".csv"),
    "extra_columns": Layout(".csv"),
    "labchart": Layout(".txt"),
    "edf": Layout(".edf", resolution={"time_s": 1e-6, "flow_l_s": 1e-4, "fn2o": 1e-5},
                  exact_length=False, needs="edfio"),
    "wfdb": Layout(".hea", resolution={"time_s": 1e-6, "flow_l_s": 1e-4, "fn2o": 1e-5},
                   needs="wfdb"),
}


def available() -> list[str]:
    """Layouts whose writing library is importable here."""
    return [k for k, v in LAYOUTS.items()
            if v.needs is None or importlib.util.find_spec(v.needs) is not None]


def _columns(rec) -> dict[str, np.ndarray]:
    return dict(time_s=np.asarray(rec.time_s, float), flow_l_s=np.asarray(rec.flow_l_s, float),
                volume_l=np.asarray(rec.volume_l, float), fn2o=np.asarray(rec.fn2o, float))


def _text(path: Path, header: list[str], data: list[np.ndarray], *, sep: str = ",",
          pre: list[str] = (), units: list[str] | None = None, decimal: str = ".",
          newline: str = "\n", bom: bool = False, text_cols: dict | None = None) -> None:
    """Write a delimited table; ``text_cols`` maps a header name to a string array."""
    cols = [np.char.mod(FMT, d) for d in data]
    if decimal != ".":
        cols = [np.char.replace(c, ".", decimal) for c in cols]
    cols = [np.where(np.char.find(c, "nan") >= 0, "", c) for c in cols]  # gaps: empty cells
    names = list(header)
    for name, values in (text_cols or {}).items():
        names.append(name)
        cols.append(np.asarray(values, dtype=str))
    rows = cols[0]
    for c in cols[1:]:
        rows = np.char.add(np.char.add(rows, sep), c)
    with open(path, "w", encoding="utf-8-sig" if bom else "utf-8", newline="") as fh:
        for line in pre:
            fh.write(line + newline)
        fh.write(sep.join(names) + newline)
        if units is not None:
            fh.write(sep.join(units) + newline)
        fh.write(newline.join(rows.tolist()) + newline)


def _extra(c: dict[str, np.ndarray]) -> tuple[dict, dict]:
    """CO2, O2 and airway pressure channels and a marker column, plausible but unused."""
    t, q, f = c["time_s"], c["flow_l_s"], c["fn2o"]
    expiring = q < 0
    co2 = np.where(expiring, 5.0, 0.04)
    o2 = 100.0 * (0.95 - np.nan_to_num(f, nan=0.06)) * 0.22 / 0.95
    paw = 2.0 * q
    marker = np.full(t.size, "", dtype=object)
    marker[np.searchsorted(t, 180.0)] = "start IST"
    marker[np.searchsorted(t, t[-1] - 1.0)] = "end"
    return ({"CO2 (%)": co2, "O2 (%)": o2, "Paw (cmH2O)": paw},
            {"Marker": marker.astype(str)})


def write_layout(recording, path: str | PathLike, layout: str) -> Path:
    """Write ``recording`` in a laboratory layout.

    Parameters
    ----------
    recording : istlung.Recording
        Signals in istlung units (s, L/s, L, fraction).
    path : str or path-like
        Output file (its suffix is kept as given).
    layout : str
        A key of :data:`LAYOUTS`.

    Returns
    -------
    pathlib.Path
        The path written.
    """
    p = Path(path)
    c = _columns(recording)
    names = list(c)
    data = list(c.values())
    if layout == "istlung_csv":
        recording.to_csv(p)
    elif layout in ("tsv", "txt_tab"):
        _text(p, names, data, sep="\t")
    elif layout == "semicolon_decimal_comma":
        _text(p, names, data, sep=";", decimal=",")
    elif layout == "whitespace_dat":
        _text(p, names, data, sep="    ")
    elif layout == "preamble":
        pre = ["Lung function laboratory - IST export",
               "Subject: 0042   Operator: AB",
               "Recorded: 2026-03-14 09:12:05",
               "Device: flowmeter + N2O analyser, sampled 100 Hz"]
        _text(p, names, data, pre=pre)
    elif layout == "units_row":
        _text(p, ["time", "flow", "volume", "n2o"], data, units=["s", "L/s", "L", "fraction"])
    elif layout == "units_in_header":
        _text(p, ["Time (ms)", "Flow (L/min)", "Volume (mL)", "N2O [%]"],
              [c["time_s"] * 1000.0, c["flow_l_s"] * 60.0, c["volume_l"] * 1000.0,
               c["fn2o"] * 100.0])
    elif layout == "bom_crlf":
        _text(p, names, data, newline="\r\n", bom=True)
    elif layout == "extra_columns":
        num, txt = _extra(c)
        _text(p, ["time_s", "CO2 (%)", "flow_l_s", "O2 (%)", "volume_l", "fn2o", "Paw (cmH2O)"],
              [c["time_s"], num["CO2 (%)"], c["flow_l_s"], num["O2 (%)"], c["volume_l"],
               c["fn2o"], num["Paw (cmH2O)"]], text_cols=txt)
    elif layout == "labchart":
        _labchart(p, c)
    elif layout == "edf":
        _edf(p, c)
    elif layout == "wfdb":
        _wfdb(p, c)
    else:
        raise ValueError(f"unknown layout {layout!r}; known: {', '.join(LAYOUTS)}")
    return p


def _labchart(p: Path, c: dict[str, np.ndarray]) -> None:
    dt = float(np.median(np.diff(c["time_s"])))
    pre = [f"Interval=\t{dt:g} s",
           "ExcelDateTime=\t4.600012345678e+04\t14/03/2026 09:12:05.000000",
           "TimeFormat=\tStartOfBlock",
           "DateFormat=\t",
           "ChannelTitle=\tFlow\tVolume\tN2O",
           "Range=\t2.000 L/s\t5.000 L\t20.00 %",
           "UnitName=\tL/s\tL\t%",
           "TopValue=\t2.000\t5.000\t20.00",
           "BottomValue=\t-2.000\t-5.000\t0.000"]
    data = [c["time_s"], c["flow_l_s"], c["volume_l"], 100.0 * c["fn2o"]]
    cols = [np.char.mod(FMT, d) for d in data]
    rows = cols[0]
    for col in cols[1:]:
        rows = np.char.add(np.char.add(rows, "\t"), np.where(np.char.find(col, "nan") >= 0,
                                                             "NaN", col))
    with open(p, "w", encoding="utf-8", newline="") as fh:
        fh.write("\n".join(pre) + "\n")
        fh.write("\n".join(rows.tolist()) + "\n")


def _edf(p: Path, c: dict[str, np.ndarray]) -> None:
    """EDF with one-second data records (whole records only, gaps written as 0)."""
    import edfio

    dt = float(np.median(np.diff(c["time_s"])))
    fs = round(1.0 / dt)
    n = (c["time_s"].size // fs) * fs
    sigs = []
    for label, unit, x in (("Flow", "L/s", c["flow_l_s"]), ("Volume", "L", c["volume_l"]),
                           ("N2O", "%", 100.0 * c["fn2o"])):
        x = np.nan_to_num(x[:n])
        lo, hi = float(x.min()), float(x.max())
        pad = 0.01 * (hi - lo) + 1e-6
        sigs.append(edfio.EdfSignal(x, sampling_frequency=fs, label=label,
                                    physical_dimension=unit,
                                    physical_range=(lo - pad, hi + pad)))
    edfio.Edf(sigs, data_record_duration=1.0).write(p)


def _wfdb(p: Path, c: dict[str, np.ndarray]) -> None:
    """WFDB record ``p.stem`` (``.hea`` + ``.dat``, format 16) beside ``p``."""
    import wfdb

    dt = float(np.median(np.diff(c["time_s"])))
    sig = np.column_stack([c["flow_l_s"], c["volume_l"], 100.0 * c["fn2o"]])
    wfdb.wrsamp(p.stem, fs=round(1.0 / dt), units=["L/s", "L", "%"],
                sig_name=["Flow", "Volume", "N2O"], p_signal=np.nan_to_num(sig),
                fmt=["16", "16", "16"], write_dir=str(p.parent))
