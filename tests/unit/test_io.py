"""Recording files: CSV and Parquet round trips, read errors, unit options, atomic writes."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import istlung
from istlung import IstlungError, Recording, read_recording, write_recording
from istlung.io.tables import frame_to_recording

COLUMNS = ("time_s", "flow_l_s", "volume_l", "fn2o")
HEADER = "time_s,flow_l_s,volume_l,fn2o"
SEED = 11


@pytest.fixture(scope="module")
def rec() -> Recording:
    return istlung.simulate("normal", istlung.Protocol(duration=20.0), seed=SEED)


def _write_csv(path, text):
    path.write_text(text, encoding="utf-8")
    return path


def _message(path, **options) -> str:
    with pytest.raises(IstlungError) as info:
        read_recording(path, **options)
    return str(info.value)


# --------------------------------------------------------------------------- round trips


def test_simulated_recording_is_nontrivial(rec):
    # guard for the round trips below: every column varies, and there are 2001 samples
    assert len(rec) == 2001
    for c in COLUMNS:
        assert np.ptp(getattr(rec, c)) > 0, c


def test_csv_round_trip(rec, tmp_path):
    path = tmp_path / "run.csv"
    rec.to_csv(path)
    back = read_recording(path)
    assert len(back) == len(rec)
    for c in COLUMNS:
        # The CSV stores 10 significant digits (%.10g): rounding the 10th digit changes a
        # value by at most 5e-10 of itself, so rtol 1e-9 has a factor 2 margin; atol 1e-12
        # only matters for values at or near 0 (e.g. flow at a switch, volume at t = 0).
        np.testing.assert_allclose(getattr(back, c), getattr(rec, c), rtol=1e-9, atol=1e-12,
                                   err_msg=c)
        assert getattr(back, c).dtype == np.float64
    for key in ("period", "fs", "subject", "seed", "version"):
        assert back.meta[key] == rec.meta[key], key
    assert back.meta["seed"] == SEED
    assert back.meta["subject"] == "normal"
    assert back.period == 180.0 and back.fs == 100.0
    # nested metadata survives as JSON
    assert back.meta["protocol"] == rec.meta["protocol"]
    assert back.meta["subject_params"] == json.loads(json.dumps(rec.meta["subject_params"]))


def test_csv_layout(rec, tmp_path):
    path = tmp_path / "run.csv"
    rec.to_csv(path)
    lines = path.read_text(encoding="utf-8").splitlines()
    i = 0
    while lines[i].startswith("#"):
        assert lines[i].startswith("# ") and ": " in lines[i], lines[i]
        i += 1
    assert i >= 5  # at least period, fs, subject, seed, version
    meta_keys = {line[2:].split(":", 1)[0] for line in lines[:i]}
    assert {"period", "fs", "subject", "seed", "version"} <= meta_keys
    assert "# subject: normal" in lines[:i]
    assert lines[i] == HEADER
    assert len(lines) == i + 1 + len(rec)
    # first data row: t = 0, and four comma-separated numbers
    first = lines[i + 1].split(",")
    assert len(first) == 4 and float(first[0]) == 0.0
    # 10 significant digits at most
    for cell in lines[i + 1 + 123].split(","):
        digits = cell.lstrip("-").split("e")[0].replace(".", "").lstrip("0")
        assert len(digits) <= 10, cell


def test_parquet_round_trip_is_exact(rec, tmp_path):
    path = tmp_path / "run.parquet"
    rec.to_parquet(path)
    back = read_recording(path)
    for c in COLUMNS:
        a, b = getattr(back, c), getattr(rec, c)
        assert a.dtype == np.float64
        # bit-identical, not merely close
        assert a.tobytes() == np.asarray(b, dtype=float).tobytes(), c
    for key in ("period", "fs", "subject", "seed", "version", "protocol"):
        assert back.meta[key] == rec.meta[key], key


@pytest.mark.parametrize("ext", [".csv", ".txt", ".parquet", ".pq"])
def test_write_recording_by_extension(rec, tmp_path, ext):
    path = tmp_path / f"run{ext}"
    write_recording(rec, path)
    back = read_recording(path)
    np.testing.assert_allclose(back.fn2o, rec.fn2o, rtol=1e-9, atol=1e-12)
    assert back.meta["seed"] == SEED


def test_save_method_and_upper_case_extension(rec, tmp_path):
    path = tmp_path / "RUN.CSV"
    rec.save(path)
    assert read_recording(path).meta["subject"] == "normal"


def test_recording_writes_without_importing_the_readers_itself(tmp_path):
    # istlung.recording imports nothing of istlung.io; a fresh interpreter that imports
    # only istlung.recording still writes, through the writers istlung.io registers
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from istlung.recording import Recording\n"
            "r = Recording.from_arrays([0.0, 0.5], [0.1, 0.2], [0.0, 0.03], fs=2.0)\n"
            "r.to_csv(sys.argv[1] + '/a.csv'); r.to_parquet(sys.argv[1] + '/b.parquet')\n"
            "r.save(sys.argv[1] + '/c.txt')\n")
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True)
    for name in ("a.csv", "b.parquet", "c.txt"):
        back = read_recording(tmp_path / name)
        np.testing.assert_array_equal(back.flow_l_s, [0.1, 0.2])
        assert back.meta["fs"] == 2.0


def test_an_unregistered_writer_is_a_lookup_error():
    from istlung import _writers

    with pytest.raises(LookupError, match=r"^no recording writer 'hdf5' is registered "
                                          r"\(registered: 'csv', 'parquet', 'path'\)$"):
        _writers.writer("hdf5")


@pytest.mark.parametrize("value", ["1", "12.5", "true", "null", "[1, 2]", '"quoted"',
                                   " padded ", "plain text"])
@pytest.mark.parametrize("ext", [".csv", ".parquet"])
def test_string_metadata_round_trips_as_string(tmp_path, value, ext):
    # a string that happens to look like JSON (a subject loaded from "1.toml" is named
    # "1") must come back as the same string, not as a number, bool or None
    r = Recording(time_s=np.array([0.0, 0.01]), flow_l_s=np.zeros(2), volume_l=np.zeros(2),
                  fn2o=np.zeros(2), meta={"subject": value, "n": 3, "x": 0.5})
    path = tmp_path / f"m{ext}"
    r.save(path)
    back = read_recording(path)
    assert back.meta["subject"] == value
    assert back.meta["n"] == 3 and back.meta["x"] == 0.5


# --------------------------------------------------------------------------- read errors


def test_missing_file(tmp_path):
    msg = _message(tmp_path / "absent.csv")
    assert "absent.csv" in msg and "does not exist" in msg


def test_unknown_extension(tmp_path):
    path = _write_csv(tmp_path / "run.xlsx", HEADER + "\n0,0,0,0\n")
    msg = _message(path)
    assert "'.xlsx'" in msg
    assert ".csv" in msg and ".parquet" in msg


def test_no_extension(tmp_path):
    path = _write_csv(tmp_path / "run", HEADER + "\n0,0,0,0\n")
    assert "(none)" in _message(path)


def test_missing_column(tmp_path):
    path = _write_csv(tmp_path / "bad.csv", "time_s,flow_l_s,volume_l,co2\n0,0.1,0,0.05\n")
    msg = _message(path)
    assert "missing column 'fn2o'" in msg
    assert "time_s, flow_l_s, volume_l, co2" in msg
    assert "bad.csv" in msg


def test_non_numeric_cell(tmp_path):
    path = _write_csv(tmp_path / "bad.csv",
                      "# fs: 100\n" + HEADER + "\n0,0.1,0,0.05\n0.01,abc,0.001,0.05\n")
    msg = _message(path)
    assert "'flow_l_s'" in msg
    assert "'abc'" in msg
    assert "row 2" in msg


@pytest.mark.parametrize(
    ("times", "row"),
    [(["0", "0.01", "0.01", "0.03"], 3), (["0", "0.02", "0.01"], 3), (["1", "0"], 2)],
)
def test_time_not_increasing(tmp_path, times, row):
    body = "".join(f"{t},0.1,0,0.05\n" for t in times)
    msg = _message(_write_csv(tmp_path / "bad.csv", HEADER + "\n" + body))
    assert "strictly increasing" in msg
    assert f"row {row}" in msg


def test_time_missing(tmp_path):
    msg = _message(_write_csv(tmp_path / "bad.csv", HEADER + "\n0,0.1,0,0.05\n,0.1,0,0.05\n"))
    assert "time" in msg and "row 2" in msg


def test_header_only(tmp_path):
    msg = _message(_write_csv(tmp_path / "empty.csv", "# fs: 100\n" + HEADER + "\n"))
    assert "no data rows" in msg


def test_empty_file(tmp_path):
    msg = _message(_write_csv(tmp_path / "empty.csv", ""))
    assert "empty.csv" in msg


def test_garbage_parquet(tmp_path):
    path = tmp_path / "junk.parquet"
    path.write_bytes(bytes(range(256)) * 8)
    msg = _message(path)
    assert "junk.parquet" in msg and "Parquet" in msg


def test_parquet_missing_column(tmp_path):
    path = tmp_path / "cols.parquet"
    pd.DataFrame({"time_s": [0.0, 0.01], "flow_l_s": [0.1, 0.2]}).to_parquet(path)
    assert "missing column 'fn2o'" in _message(path)


def test_empty_cells_are_nan(tmp_path):
    path = _write_csv(tmp_path / "gaps.csv",
                      HEADER + "\n0,0.1,0,0.05\n0.01,,0.001,\n0.02,0.3,0.003,0.07\n")
    back = read_recording(path)
    assert np.isnan(back.flow_l_s[1]) and np.isnan(back.fn2o[1])
    assert back.flow_l_s[[0, 2]].tolist() == [0.1, 0.3]
    assert back.fn2o[[0, 2]].tolist() == [0.05, 0.07]
    assert back.volume_l.tolist() == [0.0, 0.001, 0.003]


def test_spaces_after_commas_are_tolerated(tmp_path):
    path = _write_csv(tmp_path / "sp.csv", "time_s, flow_l_s, volume_l, fn2o\n0, 0.1, 0, 0.05\n")
    assert read_recording(path).fn2o.tolist() == [0.05]


# --------------------------------------------------------------------------- table options

T = np.array([0.0, 0.1, 0.3, 0.35, 0.6])  # non-uniform on purpose
FLOW = np.array([0.2, 0.5, -0.1, -0.4, 0.0])  # L/s
FN2O = np.array([0.05, 0.06, 0.07, 0.065, 0.06])  # fraction


def _trapezoid(t, y):
    out = [0.0]
    for k in range(1, len(t)):
        out.append(out[-1] + 0.5 * (y[k] + y[k - 1]) * (t[k] - t[k - 1]))
    return np.array(out)


def _frame(**cols):
    return pd.DataFrame(cols)


@pytest.mark.parametrize(("unit", "scale"), [("L/min", 60.0), ("mL/s", 1000.0), ("L/s", 1.0)])
def test_flow_unit_conversion(unit, scale):
    r = frame_to_recording(_frame(time_s=T, flow_l_s=FLOW * scale, fn2o=FN2O), flow_unit=unit)
    np.testing.assert_allclose(r.flow_l_s, FLOW, rtol=1e-14, atol=1e-15)


def test_percent_concentration():
    r = frame_to_recording(_frame(time_s=T, flow_l_s=FLOW, fn2o=FN2O * 100.0),
                           concentration="percent")
    np.testing.assert_allclose(r.fn2o, FN2O, rtol=1e-14)


def test_inspiration_sign_flips_flow():
    r = frame_to_recording(_frame(time_s=T, flow_l_s=-FLOW, fn2o=FN2O), inspiration_sign=-1)
    np.testing.assert_array_equal(r.flow_l_s, FLOW)
    # the integrated volume follows the istlung sign (rises on inspiration)
    np.testing.assert_allclose(r.volume_l, _trapezoid(T, FLOW), rtol=1e-14, atol=1e-15)


def test_other_column_names_and_volume_from_flow():
    r = frame_to_recording(_frame(t=T, q=FLOW, c=FN2O, spare=np.ones(5)), time_col="t",
                           flow_col="q", fn2o_col="c")
    np.testing.assert_array_equal(r.time_s, T)
    np.testing.assert_array_equal(r.flow_l_s, FLOW)
    np.testing.assert_array_equal(r.fn2o, FN2O)
    # no volume column: trapezoidal running integral of flow from 0
    expected = _trapezoid(T, FLOW)
    assert expected[2] == pytest.approx(0.5 * 0.7 * 0.1 + 0.5 * 0.4 * 0.2)  # hand check
    np.testing.assert_allclose(r.volume_l, expected, rtol=1e-14, atol=1e-15)


def test_volume_from_flow_in_litres_per_minute():
    r = frame_to_recording(_frame(time_s=T, flow_l_s=FLOW * 60.0, fn2o=FN2O),
                           flow_unit="L/min")
    np.testing.assert_allclose(r.volume_l, _trapezoid(T, FLOW), rtol=1e-13, atol=1e-15)


def test_volume_col_none_ignores_volume_column():
    r = frame_to_recording(_frame(time_s=T, flow_l_s=FLOW, volume_l=np.full(5, 9.0), fn2o=FN2O),
                           volume_col=None)
    np.testing.assert_allclose(r.volume_l, _trapezoid(T, FLOW), rtol=1e-14, atol=1e-15)


def test_volume_column_is_used_when_present():
    vol = np.array([0.0, 0.1, 0.2, 0.1, 0.0])
    r = frame_to_recording(_frame(time_s=T, flow_l_s=FLOW, volume_l=vol, fn2o=FN2O))
    np.testing.assert_array_equal(r.volume_l, vol)


def test_options_pass_through_read_recording(tmp_path):
    path = _write_csv(tmp_path / "device.csv",
                      "t,flow_lpm,conc_pct\n0,60,6\n0.01,120,6.5\n0.02,-30,7\n")
    r = read_recording(path, time_col="t", flow_col="flow_lpm", fn2o_col="conc_pct",
                       flow_unit="L/min", concentration="percent")
    np.testing.assert_allclose(r.flow_l_s, [1.0, 2.0, -0.5], rtol=1e-14)
    np.testing.assert_allclose(r.fn2o, [0.06, 0.065, 0.07], rtol=1e-14)
    np.testing.assert_allclose(r.volume_l, [0.0, 0.015, 0.0225], rtol=1e-12)
    assert r.meta["source"] == "device.csv"
    # no fs in the file: taken from the median sample interval
    assert r.fs == pytest.approx(100.0)


@pytest.mark.parametrize(
    ("options", "fragment"),
    [
        (dict(flow_unit="m3/s"),
         "^flow_unit = 'm3/s' is invalid: allowed are L/s, L/min, mL/s, mL/min$"),
        (dict(concentration="ppm"),
         "^concentration = 'ppm' is invalid: allowed are fraction, percent$"),
        (dict(inspiration_sign=0), "^inspiration_sign = 0 is invalid: allowed are 1 and -1$"),
    ],
)
def test_invalid_options(options, fragment):
    with pytest.raises(IstlungError, match=fragment):
        frame_to_recording(_frame(time_s=T, flow_l_s=FLOW, fn2o=FN2O), **options)


# --------------------------------------------------------------------------- atomic writes


@pytest.mark.parametrize("ext", [".csv", ".parquet"])
def test_write_leaves_no_part_file(rec, tmp_path, ext):
    out = tmp_path / "sub" / f"run{ext}"  # parent directory is created
    write_recording(rec, out)
    write_recording(rec, out)  # overwriting works too
    names = sorted(p.name for p in out.parent.iterdir())
    assert names == [out.name]
    assert not list(out.parent.glob("*.part")) and not list(out.parent.glob(".*.part"))


@pytest.mark.parametrize("ext", [".csv", ".parquet"])
def test_failed_write_leaves_old_file_and_no_part_file(rec, tmp_path, ext):
    out = tmp_path / f"run{ext}"
    write_recording(rec, out)
    before = out.read_bytes()
    bad = Recording(time_s=rec.time_s, flow_l_s=rec.flow_l_s, volume_l=rec.volume_l,
                    fn2o=rec.fn2o, meta={"unserialisable": object()})
    with pytest.raises(TypeError):
        write_recording(bad, out)
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]


def test_atomic_path_with_fsync_flushes_before_the_rename(tmp_path, monkeypatch):
    import os

    from istlung.io._atomic import atomic_path

    out = tmp_path / "data.bin"
    synced = []
    real = os.fsync

    def spy(fd):
        synced.append(os.fstat(fd).st_size)
        assert not out.exists()  # before the rename
        real(fd)

    monkeypatch.setattr(os, "fsync", spy)
    with atomic_path(out, fsync=True) as tmp:
        tmp.write_bytes(b"12345")
    assert synced == [5] and out.read_bytes() == b"12345"
    with atomic_path(out) as tmp:
        tmp.write_bytes(b"67")
    assert synced == [5] and out.read_bytes() == b"67"  # no fsync by default


def test_unknown_extensions_are_refused_with_the_allowed_ones(rec, tmp_path):
    from istlung.plotting.signals import plot_format

    with pytest.raises(IstlungError) as info:
        write_recording(rec, tmp_path / "run.xlsx")
    assert str(info.value) == (f"file {str(tmp_path / 'run.xlsx')!r} has extension '.xlsx': "
                               "allowed are .csv, .parquet, .pq, .txt")
    assert _message(tmp_path / "run") == (f"file {str(tmp_path / 'run')!r} has extension "
                                          "'(none)': allowed are .csv, .dat, .edf, .hea, "
                                          ".parquet, .pq, .tsv, .txt")
    assert plot_format("fig.PNG") == "png"
    with pytest.raises(IstlungError, match=r"^plot file 'fig\.jpg' has extension '\.jpg': "
                                           r"allowed are \.pdf, \.png, \.svg$"):
        plot_format("fig.jpg")
