"""Reading what laboratories export: layouts, column and unit detection, other inputs, formats."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import istlung
from istlung import IstlungError, Recording, read_recording
from istlung.io import as_recording

N = 200
FS = 100.0
T = np.arange(N) / FS
FLOW = 0.5 * np.sin(2 * np.pi * T / 4.0)  # L/s
FN2O = 0.06 + 0.03 * np.sin(2 * np.pi * T / 1.5)  # fraction
CO2 = np.full(N, 0.05)


def _trapezoid(t, y):
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])


VOL = _trapezoid(T, FLOW)


def _table(columns, *, sep=",", decimal=".", preamble=(), units=None, eol="\n", fmt="%.10g"):
    """Text of a table: preamble lines, header, optional units row, rows of ``columns``."""
    names = list(columns)
    data = np.column_stack([columns[n] for n in names])
    lines = list(preamble) + [sep.join(names)]
    if units is not None:
        lines.append(sep.join(units))
    for row in data:
        cells = [fmt % v for v in row]
        if decimal == ",":
            cells = [c.replace(".", ",") for c in cells]
        lines.append(sep.join(cells))
    return eol.join(lines) + eol


def _write(path, text, encoding="utf-8"):
    path.write_bytes(text.encode(encoding))
    return path


def _check(rec, *, flow=FLOW, fn2o=FN2O, vol=VOL, t=T):
    np.testing.assert_allclose(rec.time_s, t, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rec.flow_l_s, flow, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(rec.fn2o, fn2o, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(rec.volume_l, vol, rtol=1e-9, atol=1e-9)
    for c in ("time_s", "flow_l_s", "volume_l", "fn2o"):
        assert getattr(rec, c).dtype == np.float64


def _message(obj, **options) -> str:
    with pytest.raises(IstlungError) as info:
        read_recording(obj, **options)
    msg = str(info.value)
    assert "\n" not in msg and "Traceback" not in msg
    return msg


# --------------------------------------------------------------------------- layouts


def test_european_export_with_preamble(tmp_path):
    # four free-text lines, ';' separator, decimal comma, time in ms, flow in L/min, N2O in %
    text = _table({"Time (ms)": T * 1000, "Flow (L/min)": FLOW * 60, "N2O (%)": FN2O * 100,
                   "CO2 (%)": CO2 * 100},
                  sep=";", decimal=",", preamble=["Subject: pig 3", "Date: 12/03/2024",
                                                  "Device: Acme FlowLab, v1.2", "Operator: AB"])
    rec = read_recording(_write(tmp_path / "eu.csv", text))
    _check(rec)
    r = rec.meta["read"]
    assert r["delimiter"] == ";" and r["decimal"] == ","
    assert r["header_line"] == 5 and r["preamble_lines"] == 4
    assert r["preamble"][0] == "Subject: pig 3"
    assert r["columns"] == {"time": "Time (ms)", "flow": "Flow (L/min)", "volume": None,
                            "fn2o": "N2O (%)"}
    assert r["units"]["time"] == {"unit": "ms", "source": "header"}
    assert r["units"]["flow"] == {"unit": "L/min", "source": "header"}
    assert r["units"]["fn2o"] == {"unit": "percent", "source": "header"}
    assert r["volume"] == "integrated from flow"
    assert r["ignored_columns"] == ["CO2 (%)"]
    assert rec.meta["source"] == "eu.csv"
    json.dumps(rec.meta)  # JSON-able


@pytest.mark.parametrize("ext", [".tsv", ".txt", ".dat"])
def test_tab_separated(tmp_path, ext):
    text = _table({"time [s]": T, "flow [mL/s]": FLOW * 1000, "Volume (mL)": VOL * 1000,
                   "FN2O": FN2O}, sep="\t")
    rec = read_recording(_write(tmp_path / f"run{ext}", text))
    _check(rec)
    r = rec.meta["read"]
    assert r["delimiter"] == "\t" and r["volume"] == "column"
    assert r["units"]["volume"] == {"unit": "mL", "source": "header"}
    assert r["units"]["fn2o"] == {"unit": "fraction", "source": "default"}


def test_whitespace_separated_and_short_names(tmp_path):
    text = _table({"t": T, "V'": FLOW, "n2o_fraction": FN2O}, sep="   ")
    rec = read_recording(_write(tmp_path / "run.dat", text))
    _check(rec)
    r = rec.meta["read"]
    assert r["delimiter"] == "whitespace"
    assert r["columns"]["flow"] == "V'"
    assert r["units"]["fn2o"] == {"unit": "fraction", "source": "header"}
    assert r["units"]["flow"] == {"unit": "L/s", "source": "default"}


def test_whitespace_with_decimal_comma(tmp_path):
    text = _table({"Time": T, "Flow": FLOW, "N2O": FN2O}, sep=" ", decimal=",")
    rec = read_recording(_write(tmp_path / "run.txt", text))
    _check(rec)
    assert rec.meta["read"]["decimal"] == ","


def test_units_row_and_marker_column(tmp_path):
    text = _table({"Time": T, "Flow": FLOW * 60, "Volume": VOL, "N2O": FN2O * 100},
                  units=["s", "L/min", "L", "%"])
    lines = text.splitlines()
    # an events column with text on some rows
    lines[0] += ",Event"
    lines[1] += ","
    lines = [line + ("," if i > 1 else "") for i, line in enumerate(lines)]
    lines[10] += "start"
    rec = read_recording(_write(tmp_path / "u.csv", "\n".join(lines) + "\n"))
    _check(rec)
    r = rec.meta["read"]
    assert r["units_row"][:4] == ["s", "L/min", "L", "%"]
    assert r["header_line"] == 1
    assert r["units"]["flow"] == {"unit": "L/min", "source": "units_row"}
    assert r["units"]["volume"] == {"unit": "L", "source": "units_row"}
    assert "Event" in r["ignored_columns"]


def test_bom_crlf_and_hash_preamble(tmp_path):
    text = _table({"Time (s)": T, "Flow L/s": FLOW, "N2O [%]": FN2O * 100},
                  preamble=["# period: 180", "# Subject: pig 3"], eol="\r\n")
    rec = read_recording(_write(tmp_path / "bom.csv", "\ufeff" + text))
    _check(rec)
    assert rec.meta["read"]["encoding"] == "utf-8-sig"
    assert rec.period == 180.0 and rec.meta["Subject"] == "pig 3"


def test_latin1_header(tmp_path):
    text = _table({"Zeit (s)": T, "Flow (L/s)": FLOW, "N2O (%)": FN2O * 100, "Temp (°C)": CO2})
    rec = read_recording(_write(tmp_path / "l1.csv", text, encoding="latin-1"))
    _check(rec)
    assert rec.meta["read"]["encoding"] == "latin-1"


def test_utf16_with_bom(tmp_path):
    text = _table({"Time (s)": T, "Flow (L/s)": FLOW, "N2O (%)": FN2O * 100}, sep="\t")
    rec = read_recording(_write(tmp_path / "u16.txt", text, encoding="utf-16"))
    _check(rec)


def test_quoted_cells(tmp_path):
    text = _table({'"Time (s)"': T, '"Flow (L/s)"': FLOW, '"N2O (%)"': FN2O * 100})
    rec = read_recording(_write(tmp_path / "q.csv", text))
    _check(rec)
    assert rec.meta["read"]["columns"]["flow"] == "Flow (L/s)"


def test_truncated_last_line_is_dropped_with_a_warning(tmp_path):
    text = _table({"Time (s)": T, "Flow (L/s)": FLOW, "N2O (%)": FN2O * 100}) + "2.00,0.12"
    rec = read_recording(_write(tmp_path / "cut.csv", text))
    _check(rec)
    (w,) = rec.meta["read"]["warnings"]
    assert "last line" in w and "dropped" in w


def test_explicit_delimiter_and_decimal(tmp_path):
    text = _table({"Time": T, "Flow": FLOW, "N2O": FN2O}, sep=";", decimal=",")
    rec = read_recording(_write(tmp_path / "x.csv", text), delimiter=";", decimal=",")
    _check(rec)
    assert _message(tmp_path / "x.csv", delimiter="|") == (
        "delimiter = '|' is invalid: allowed are ',', ';', 'tab', 'whitespace'")
    assert _message(tmp_path / "x.csv", decimal=":") == (
        "decimal = ':' is invalid: allowed are '.' and ','")


# --------------------------------------------------------------------------- units


@pytest.mark.parametrize(("header", "scale"), [
    ("Flow (L/s)", 1.0), ("Flow (L/min)", 60.0), ("flow [mL/s]", 1000.0),
    ("Flow (mL/min)", 60000.0), ("Flow (l/min)", 60.0), ("Flow (L·s⁻¹)", 1.0),
    ("Flow (L min-1)", 60.0), ("flow_lpm", 60.0), ("flow_ml_s", 1000.0), ("Flow lps", 1.0),
])
def test_flow_units_from_header(header, scale):
    rec = read_recording(pd.DataFrame({"time_s": T, header: FLOW * scale, "fn2o": FN2O}))
    np.testing.assert_allclose(rec.flow_l_s, FLOW, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(rec.volume_l, VOL, rtol=1e-9, atol=1e-12)
    assert rec.meta["read"]["units"]["flow"]["source"] == "header"


@pytest.mark.parametrize(("header", "scale"), [
    ("Time (s)", 1.0), ("time [ms]", 1000.0), ("Time (min)", 1 / 60), ("time_ms", 1000.0),
    ("Time sec", 1.0),
])
def test_time_units_from_header(header, scale):
    rec = read_recording({header: T * scale, "flow_l_s": FLOW, "fn2o": FN2O})
    np.testing.assert_allclose(rec.time_s, T, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("header", "scale", "unit"), [
    ("N2O (%)", 100.0, "percent"), ("N2O [%]", 100.0, "percent"), ("FN2O", 1.0, "fraction"),
    ("n2o_fraction", 1.0, "fraction"), ("n2o_pct", 100.0, "percent"),
    ("N2O (vol%)", 100.0, "percent"),
])
def test_concentration_units_from_header(header, scale, unit):
    rec = read_recording({"time_s": T, "flow_l_s": FLOW, header: FN2O * scale})
    np.testing.assert_allclose(rec.fn2o, FN2O, rtol=1e-12)
    assert rec.meta["read"]["units"]["fn2o"]["unit"] == unit


@pytest.mark.parametrize(("header", "scale"), [("Volume (mL)", 1000.0), ("Vol [L]", 1.0),
                                               ("volume_ml", 1000.0), ("V (cc)", 1000.0)])
def test_volume_units_from_header(header, scale):
    rec = read_recording({"Time (s)": T, "Flow (L/min)": FLOW * 60, header: VOL * scale,
                          "N2O (%)": FN2O * 100})
    np.testing.assert_allclose(rec.volume_l, VOL, rtol=1e-12, atol=1e-15)
    assert rec.meta["read"]["volume"] == "column"


def test_volume_follows_the_flow_unit_when_unstated():
    # volume without a unit next to flow in mL/s is read in mL (the file's volume unit)
    rec = read_recording({"time_s": T, "Flow (mL/s)": FLOW * 1000, "Volume": VOL * 1000,
                          "fn2o": FN2O})
    np.testing.assert_allclose(rec.volume_l, VOL, rtol=1e-12, atol=1e-15)
    assert rec.meta["read"]["units"]["volume"] == {"unit": "mL", "source": "default"}


def test_time_in_ms_guessed_from_the_sample_interval():
    rec = read_recording({"Time": T * 1000, "Flow": FLOW, "N2O": FN2O})
    np.testing.assert_allclose(rec.time_s, T, rtol=1e-12, atol=1e-12)
    r = rec.meta["read"]
    assert r["units"]["time"] == {"unit": "ms", "source": "guess"}
    assert any("ms" in w and "time_unit" in w for w in r["warnings"])
    # an option wins over the guess
    rec = read_recording({"Time": T * 1000, "Flow": FLOW, "N2O": FN2O}, time_unit="s")
    np.testing.assert_allclose(rec.time_s, T * 1000)
    assert rec.meta["read"]["units"]["time"] == {"unit": "s", "source": "option"}


def test_seconds_not_guessed_as_ms():
    rec = read_recording({"Time": T, "Flow": FLOW, "N2O": FN2O})
    assert rec.meta["read"]["units"]["time"] == {"unit": "s", "source": "default"}
    assert rec.meta["read"]["warnings"] == []


def test_percent_guessed_when_values_exceed_one():
    rec = read_recording({"Time": T, "Flow": FLOW, "N2O": FN2O * 100})
    np.testing.assert_allclose(rec.fn2o, FN2O, rtol=1e-12)
    assert rec.meta["read"]["units"]["fn2o"] == {"unit": "percent", "source": "guess"}
    assert any("percent" in w for w in rec.meta["read"]["warnings"])
    # explicit fraction wins: the values are left as they are
    rec = read_recording({"Time": T, "Flow": FLOW, "N2O": FN2O * 100}, concentration="fraction")
    np.testing.assert_allclose(rec.fn2o, FN2O * 100)


def test_explicit_options_beat_the_header():
    frame = pd.DataFrame({"Time (s)": T, "Flow (L/s)": FLOW * 60, "Flow2": FLOW,
                          "N2O (%)": FN2O})
    rec = read_recording(frame, flow_col="Flow (L/s)", flow_unit="L/min",
                         concentration="fraction")
    np.testing.assert_allclose(rec.flow_l_s, FLOW, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(rec.fn2o, FN2O)
    r = rec.meta["read"]
    assert r["units"]["flow"] == {"unit": "L/min", "source": "option"}
    assert r["units"]["fn2o"] == {"unit": "fraction", "source": "option"}
    # a column option may name the column without its unit
    rec = read_recording(frame, flow_col="flow2", fn2o_col="N2O")
    np.testing.assert_allclose(rec.flow_l_s, FLOW)
    assert rec.meta["read"]["columns"]["flow"] == "Flow2"


def test_inspiration_sign_option_is_recorded():
    rec = read_recording({"Time (s)": T, "Flow (L/min)": -FLOW * 60, "N2O (%)": FN2O * 100},
                         inspiration_sign=-1)
    _check(rec)
    assert rec.meta["read"]["inspiration_sign"] == {"value": -1, "source": "option"}


def test_volume_unit_option():
    rec = read_recording({"time_s": T, "flow_l_s": FLOW, "Volume": VOL * 1000, "fn2o": FN2O},
                         volume_unit="mL")
    np.testing.assert_allclose(rec.volume_l, VOL, rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------- other inputs


def test_dataframe_dict_and_recording_inputs():
    frame = pd.DataFrame({"time_s": T, "flow_l_s": FLOW, "fn2o": FN2O})
    a = read_recording(frame)
    b = read_recording({"time_s": T, "flow_l_s": FLOW, "fn2o": list(FN2O)})
    c = as_recording(frame)
    for r in (a, b, c):
        _check(r)
    assert a.meta["source"] == "DataFrame" and b.meta["source"] == "arrays"
    assert as_recording(a) is a and read_recording(a) is a
    assert "does not apply" in _message(a, flow_unit="L/min")
    assert "cannot read a recording from int" in _message(3)


def test_dict_of_unequal_arrays():
    msg = _message({"time_s": T, "flow_l_s": FLOW[:-1], "fn2o": FN2O})
    assert "equal length" in msg


def test_from_arrays():
    rec = Recording.from_arrays(T, FLOW, FN2O, period=180, fs=100)
    _check(rec)
    assert rec.period == 180.0 and rec.fs == 100.0
    vol = np.linspace(0, 1, N)
    rec = Recording.from_arrays(T.tolist(), FLOW, FN2O, volume_l=vol, meta={"subject": "x"})
    np.testing.assert_array_equal(rec.volume_l, vol)
    assert rec.meta == {"subject": "x"}
    # NaN gaps are allowed in flow and N2O
    q = FLOW.copy()
    q[5] = np.nan
    f = FN2O.copy()
    f[7] = np.nan
    rec = Recording.from_arrays(T, q, f)
    assert np.isnan(rec.flow_l_s[5]) and np.isnan(rec.fn2o[7])
    assert np.isfinite(rec.volume_l).all()


@pytest.mark.parametrize(("args", "kwargs", "fragment"), [
    ((T, FLOW[:-1], FN2O), {}, "samples but time has"),
    ((T.reshape(20, 10), FLOW, FN2O), {}, "1-D"),
    ((T[::-1], FLOW, FN2O), {}, "strictly increasing at index 1"),
    ((np.where(T == T[3], np.nan, T), FLOW, FN2O), {}, "not finite at index 3"),
    ((T, np.where(T == T[4], np.inf, FLOW), FN2O), {}, "infinite at index 4"),
    ((T, FLOW, FN2O), {"period": -1.0}, "period = -1 is invalid"),
    ((T, FLOW, FN2O), {"fs": 0}, "fs = 0 is invalid"),
    (([], [], []), {}, "no samples"),
])
def test_from_arrays_validation(args, kwargs, fragment):
    with pytest.raises(IstlungError, match=fragment):
        Recording.from_arrays(*args, **kwargs)


# --------------------------------------------------------------------------- errors


def test_ambiguous_flow_columns():
    msg = _message({"Time (s)": T, "Flow (L/s)": FLOW, "Flow BTPS (L/s)": FLOW, "N2O": FN2O})
    assert "'Flow (L/s)'" in msg and "'Flow BTPS (L/s)'" in msg and "flow_col=" in msg


def test_no_n2o_column_names_what_was_found():
    msg = _message({"Time": T, "Flow": FLOW, "CO2": CO2})
    assert "found columns Time, Flow, CO2" in msg and "fn2o_col=" in msg


def test_non_numeric_cell_in_a_lab_export(tmp_path):
    text = _table({"Time (s)": T, "Flow (L/min)": FLOW, "N2O (%)": FN2O}, sep=";", decimal=",")
    lines = text.splitlines()
    cells = lines[17].split(";")
    cells[1] = "abc"
    lines[17] = ";".join(cells)
    msg = _message(_write(tmp_path / "bad.csv", "\n".join(lines) + "\n"))
    assert msg == ("bad.csv: column 'Flow (L/min)' has a non-numeric cell 'abc' at data row 17; "
                   "every cell must be a number (empty cells are read as gaps)")


def test_unknown_unit_in_header():
    msg = _message({"Time (s)": T, "Flow (m3/h)": FLOW, "N2O (%)": FN2O})
    assert "'m3/h'" in msg and "L/s" in msg and "flow_unit=" in msg


def test_ppm_is_refused():
    msg = _message({"Time (s)": T, "Flow (L/s)": FLOW, "N2O (ppm)": FN2O * 1e6})
    assert "ppm" in msg and "concentration=" in msg


def test_header_and_units_row_disagree(tmp_path):
    text = _table({"Time": T, "Flow (L/s)": FLOW, "N2O": FN2O}, units=["s", "L/min", "%"])
    msg = _message(_write(tmp_path / "d.csv", text))
    assert "units row says L/min" in msg


def test_unknown_option():
    assert "unknown reading option 'flowunit'" in _message({"a": T}, flowunit="L/s")


def test_no_header_line(tmp_path):
    text = "".join(f"{t},{q},{f}\n" for t, q, f in zip(T, FLOW, FN2O, strict=True))
    msg = _message(_write(tmp_path / "nohdr.csv", text))
    assert "no header line" in msg


def test_no_numbers(tmp_path):
    msg = _message(_write(tmp_path / "words.txt", "hello\nworld\n"))
    assert "words.txt" in msg and "no rows of numbers" in msg


def test_binary_file_with_text_extension(tmp_path):
    path = tmp_path / "junk.dat"
    path.write_bytes(bytes(range(256)) * 4)
    msg = _message(path)
    assert "junk.dat" in msg and "binary" in msg


def test_header_longer_than_rows(tmp_path):
    path = _write(tmp_path / "w.csv", "Time,Flow,N2O\n0;0.1;0.05\n0.01;0.1;0.05\n0.02;0.1;0.05\n")
    msg = _message(path)
    assert "w.csv" in msg


# --------------------------------------------------------------------------- LabChart


def _labchart(titles, units, rows, interval="0.01 s"):
    head = [f"Interval=\t{interval}",
            "ExcelDateTime=\t4.5855649139942347e+04\t07/17/25 15:34:45.691019",
            "TimeFormat=\tStartOfBlock", "DateFormat=",
            "ChannelTitle=\t" + "\t".join(titles),
            "Range=\t" + "\t".join("10.000 V" for _ in titles),
            "UnitName=\t" + "\t".join(units),
            "TopValue=\t" + "\t".join("*" for _ in titles),
            "BottomValue=\t" + "\t".join("*" for _ in titles)]
    return "\n".join(head + ["\t".join(f"{v:.10g}" for v in r) for r in rows]) + "\n"


def test_labchart_text_export(tmp_path):
    rows = np.column_stack([T, FLOW * 60, FN2O * 100, CO2])
    text = _labchart(["Flow", "N2O", "CO2"], ["L/min", "%", "%"], rows)
    rec = read_recording(_write(tmp_path / "lab.txt", text))
    _check(rec)
    r = rec.meta["read"]
    assert r["format"] == "labchart"
    assert r["units"]["flow"] == {"unit": "L/min", "source": "header"}
    assert r["labchart"]["interval_s"] == 0.01 and rec.fs == 100.0
    assert r["ignored_columns"] == ["CO2"]


def test_labchart_without_time_column_and_star_units(tmp_path):
    rows = np.column_stack([FLOW, FN2O])
    rec = read_recording(_write(tmp_path / "lab.txt", _labchart(["Flow", "FN2O"], ["*", "*"],
                                                                rows, "10 ms")))
    _check(rec)
    assert rec.meta["read"]["units"]["time"]["source"] == "sample_rate"
    assert rec.meta["read"]["units"]["flow"] == {"unit": "L/s", "source": "default"}


def test_labchart_comment_column_and_second_block(tmp_path):
    rows = np.column_stack([T, FLOW, FN2O * 100])
    text = _labchart(["Flow", "N2O"], ["L/s", "%"], rows)
    lines = text.splitlines()
    lines[20] += "\t#* start of test"
    text = "\n".join(lines) + "\n" + _labchart(["Flow", "N2O"], ["L/s", "%"], rows[:10])
    rec = read_recording(_write(tmp_path / "lab.txt", text))
    _check(rec)
    assert any("more than one block" in w for w in rec.meta["read"]["warnings"])


# --------------------------------------------------------------------------- EDF, WFDB


def test_edf_round_trip(tmp_path):
    edfio = pytest.importorskip("edfio")
    sig = [edfio.EdfSignal(FLOW * 60, sampling_frequency=FS, label="Flow",
                           physical_dimension="L/min"),
           edfio.EdfSignal(FN2O * 100, sampling_frequency=FS, label="N2O",
                           physical_dimension="%"),
           edfio.EdfSignal(CO2, sampling_frequency=FS, label="CO2", physical_dimension="%")]
    edfio.Edf(sig).write(tmp_path / "x.edf")
    rec = read_recording(tmp_path / "x.edf")
    # EDF stores 16-bit integers: resolution range / 65535
    np.testing.assert_allclose(rec.flow_l_s, FLOW, atol=2 * 1.0 / 65535)
    np.testing.assert_allclose(rec.fn2o, FN2O, atol=2 * 0.06 / 65535)
    np.testing.assert_allclose(rec.time_s, T, atol=1e-12)
    r = rec.meta["read"]
    assert r["format"] == "edf" and r["columns"]["flow"] == "Flow"
    assert r["units"]["flow"] == {"unit": "L/min", "source": "header"}
    assert rec.fs == FS and r["resampled"] == {}


def test_edf_channels_at_different_rates(tmp_path):
    edfio = pytest.importorskip("edfio")
    sig = [edfio.EdfSignal(FLOW, sampling_frequency=FS, label="Flow", physical_dimension="L/s"),
           edfio.EdfSignal(FN2O[::4], sampling_frequency=FS / 4, label="FN2O",
                           physical_dimension="")]
    edfio.Edf(sig).write(tmp_path / "x.edf")
    rec = read_recording(tmp_path / "x.edf")
    assert len(rec) == N
    # linear interpolation of the 25 Hz samples onto the 100 Hz times
    expected = np.interp(T, T[::4], FN2O[::4], right=np.nan)
    np.testing.assert_allclose(rec.fn2o, expected, atol=2 * 0.06 / 65535)
    assert np.isnan(rec.fn2o[-1])
    assert rec.meta["read"]["resampled"]["fn2o"]["from_hz"] == 25.0
    assert any("interpolated" in w for w in rec.meta["read"]["warnings"])


def test_edf_choose_channel_by_label(tmp_path):
    edfio = pytest.importorskip("edfio")
    sig = [edfio.EdfSignal(FLOW, sampling_frequency=FS, label="Pneumo A", physical_dimension="L/s"),
           edfio.EdfSignal(FN2O, sampling_frequency=FS, label="Gas 1", physical_dimension="")]
    edfio.Edf(sig).write(tmp_path / "x.edf")
    msg = _message(tmp_path / "x.edf")
    assert "Pneumo A" in msg and "flow_col" in msg
    rec = read_recording(tmp_path / "x.edf", flow_col="Pneumo A", fn2o_col="Gas 1")
    np.testing.assert_allclose(rec.flow_l_s, FLOW, atol=2 * 1.0 / 65535)
    assert "does not apply" in _message(tmp_path / "x.edf", time_col="t")


def test_garbage_edf(tmp_path):
    pytest.importorskip("edfio")
    path = tmp_path / "junk.edf"
    path.write_bytes(b"0       " + bytes(300))
    msg = _message(path)
    assert "junk.edf" in msg and "EDF" in msg


def test_missing_library_message(tmp_path, monkeypatch):
    import sys

    path = tmp_path / "x.edf"
    path.write_bytes(b"0")
    monkeypatch.setitem(sys.modules, "edfio", None)
    assert "pip install 'istlung[formats]'" in _message(path)
    hea = tmp_path / "r.hea"
    hea.write_text("r 2 100 10\n")
    monkeypatch.setitem(sys.modules, "wfdb", None)
    msg = _message(hea)
    assert "WFDB" in msg and "istlung[formats]" in msg


def test_wfdb_round_trip(tmp_path):
    wfdb = pytest.importorskip("wfdb")
    wfdb.wrsamp("rec", fs=FS, units=["mL/s", "%", "L"], sig_name=["Flow", "N2O", "Volume"],
                p_signal=np.column_stack([FLOW * 1000, FN2O * 100, VOL]),
                fmt=["16", "16", "16"], write_dir=str(tmp_path))
    for name in ("rec.hea", "rec.dat"):
        rec = read_recording(tmp_path / name)
        np.testing.assert_allclose(rec.flow_l_s, FLOW, atol=1e-3)
        np.testing.assert_allclose(rec.fn2o, FN2O, atol=1e-5)
        np.testing.assert_allclose(rec.volume_l, VOL, atol=1e-4)
        r = rec.meta["read"]
        assert r["format"] == "wfdb" and r["volume"] == "column"
        assert r["units"]["flow"] == {"unit": "mL/s", "source": "header"}


def test_wfdb_multi_rate(tmp_path):
    wfdb = pytest.importorskip("wfdb")
    n2o = FN2O.reshape(-1, 2).mean(axis=1)  # one N2O sample per two flow samples
    wfdb.wrsamp("mr", fs=FS / 2, units=["L/s", "%"], sig_name=["Flow", "N2O"],
                e_p_signal=[FLOW, n2o * 100], samps_per_frame=[2, 1], fmt=["16", "16"],
                write_dir=str(tmp_path))
    rec = read_recording(tmp_path / "mr.hea")
    assert len(rec) == N and rec.fs == FS
    assert rec.meta["read"]["resampled"]["fn2o"]["from_hz"] == FS / 2


def test_simulated_recording_still_round_trips(tmp_path):
    rec = istlung.simulate("normal", istlung.Protocol(duration=5.0), seed=1)
    rec.to_csv(tmp_path / "s.csv")
    back = read_recording(tmp_path / "s.csv")
    r = back.meta["read"]
    assert r["columns"] == {"time": "time_s", "flow": "flow_l_s", "volume": "volume_l",
                            "fn2o": "fn2o"}
    assert r["units"]["flow"] == {"unit": "L/s", "source": "header"}
    assert r["units"]["fn2o"] == {"unit": "fraction", "source": "default"}
    np.testing.assert_allclose(back.fn2o, rec.fn2o, rtol=1e-9, atol=1e-12)
    # a re-written file carries the old read record, which the new read replaces
    back.to_csv(tmp_path / "s2.csv")
    assert read_recording(tmp_path / "s2.csv").meta["read"]["rows"] == len(rec)


def test_units_row_with_an_unknown_unit(tmp_path):
    text = _table({"Time": T, "Flow": FLOW, "N2O": FN2O * 100, "HR": CO2},
                  units=["(s)", "(L/s)", "(%)", "(beats)"])
    rec = read_recording(_write(tmp_path / "u.csv", text))
    _check(rec)
    assert rec.meta["read"]["header"] == ["Time", "Flow", "N2O", "HR"]
    assert rec.meta["read"]["units"]["fn2o"] == {"unit": "percent", "source": "units_row"}


def test_clock_time_column_with_midnight(tmp_path):
    start = 23 * 3600 + 59 * 60 + 59.5  # 23:59:59.50, so the recording passes midnight
    clock = []
    for t in T:
        s = (start + t) % 86400
        clock.append(f"{int(s // 3600):02d}:{int(s % 3600 // 60):02d}:{s % 60:05.2f}")
    lines = ["Time;Flow (L/s);N2O (%)"] + [
        f"{c.replace('.', ',')};{q:.10g};{f * 100:.10g}".replace(".", ",")
        for c, q, f in zip(clock, FLOW, FN2O, strict=True)]
    rec = read_recording(_write(tmp_path / "clock.csv", "\n".join(lines) + "\n"))
    np.testing.assert_allclose(rec.time_s, T, atol=1e-9)
    np.testing.assert_allclose(rec.flow_l_s, FLOW, rtol=1e-9)
    assert rec.meta["read"]["units"]["time"] == {"unit": "s", "source": "clock_time"}
    assert any("clock" in w for w in rec.meta["read"]["warnings"])


@pytest.mark.parametrize(("text", "delimiter"), [
    ("  Time   Flow   N2O\n  0.00   0.5   0.06\n  0.01   0.4   0.061\n  0.02   0.3   0.062\n",
     "whitespace"),
    ("Time,Flow,N2O\r0,0.5,0.06\r0.01,0.4,0.061\r0.02,0.3,0.062\r", ","),
    ("Time,Flow,N2O,\n0,0.5,0.06,\n0.01,0.4,0.061,\n0.02,0.3,0.062,\n", ","),
    ("Time,Flow,N2O\n0,0.5,0.06\n0.01,0.4,0.061,a comment\n\n0.02,0.3,0.062\n", ","),
])
def test_odd_but_valid_layouts(tmp_path, text, delimiter):
    path = tmp_path / "odd.txt"
    path.write_bytes(text.encode())
    rec = read_recording(path)
    np.testing.assert_allclose(rec.time_s, [0, 0.01, 0.02])
    np.testing.assert_allclose(rec.flow_l_s, [0.5, 0.4, 0.3])
    np.testing.assert_allclose(rec.fn2o, [0.06, 0.061, 0.062])
    assert rec.meta["read"]["delimiter"] == delimiter


def test_gaps_in_a_decimal_comma_file(tmp_path):
    path = _write(tmp_path / "g.csv", "Time;Flow;N2O\n0;0,5;0,06\n0,01;;0,061\n0,02;0,3;\n")
    rec = read_recording(path)
    np.testing.assert_allclose(rec.flow_l_s, [0.5, np.nan, 0.3])
    np.testing.assert_allclose(rec.fn2o, [0.06, 0.061, np.nan])


def test_bracketed_qualifier_is_not_a_unit():
    rec = read_recording({"Time (h)": T / 3600, "Flow (BTPS)": FLOW, "N2O (mouth)": FN2O})
    np.testing.assert_allclose(rec.time_s, T, atol=1e-9)
    np.testing.assert_allclose(rec.flow_l_s, FLOW)
    r = rec.meta["read"]
    assert r["units"]["time"] == {"unit": "h", "source": "header"}
    assert r["units"]["flow"] == {"unit": "L/s", "source": "default"}


@pytest.mark.parametrize(("column", "fragment"), [
    ("Flow (L)", "'L'"), ("Flow (m3/h)", "'m3/h'"), ("Flow (cfm)", "'cfm'")])
def test_unit_of_the_wrong_kind_is_refused(column, fragment):
    msg = _message({"Time (s)": T, column: FLOW, "N2O (%)": FN2O})
    assert fragment in msg and "flow_unit=" in msg


def test_semicolon_file_whose_first_rows_are_integers(tmp_path):
    # the sniffer sees only integers; the decimal commas come later
    rows = [f"{k};{k % 3};6" for k in range(400)] + ["400;0,5;6,5"]
    rec = read_recording(_write(tmp_path / "int.csv", "Time (ms);Flow;N2O (%)\n"
                                + "\n".join(rows) + "\n"))
    assert rec.meta["read"]["decimal"] == ","
    assert rec.flow_l_s[-1] == 0.5 and rec.fn2o[-1] == pytest.approx(0.065)


def test_truncated_edf_is_read_with_a_warning(tmp_path):
    edfio = pytest.importorskip("edfio")
    sig = [edfio.EdfSignal(FLOW, sampling_frequency=FS, label="Flow", physical_dimension="L/s"),
           edfio.EdfSignal(FN2O, sampling_frequency=FS, label="N2O", physical_dimension="")]
    edf = edfio.Edf(sig, data_record_duration=0.5)
    edf.write(tmp_path / "x.edf")
    raw = (tmp_path / "x.edf").read_bytes()
    (tmp_path / "cut.edf").write_bytes(raw[:-150])  # the last data record is incomplete
    rec = read_recording(tmp_path / "cut.edf")
    assert len(rec) == N - 50
    assert any("EDF" in w for w in rec.meta["read"]["warnings"])
