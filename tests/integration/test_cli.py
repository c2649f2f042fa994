"""The ``istlung`` command line: outputs, the subjects table and one-line errors."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from istlung import __version__, read_recording
from istlung.cli import app
from istlung.plotting import end_tidal_points, plot_recording
from istlung.recording import Recording

runner = CliRunner()

FAST = ["--duration", "20"]

VALID_TOML = """\
vd = 0.15
va = 2.5
vt = 0.7
ti = 2.0
rr = 12.0
gamma = 1.0
shunt = 0.0
cardiac_output = 5.0
"""


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def assert_clean_error(result, *words: str) -> None:
    """Exit 2, exactly one stderr line 'error: ...' naming ``words``, no traceback."""
    assert result.exit_code == 2, (result.exit_code, result.output)
    assert result.exception is None or isinstance(result.exception, SystemExit)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ")
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert "Traceback" not in result.output
    assert result.stdout == ""


# -- simulate --------------------------------------------------------------------------------


def test_simulate_csv_reads_back_with_requested_sampling(tmp_path):
    out = tmp_path / "run.csv"
    res = run("simulate", "--subject", "normal", "--period", "60", "--fs", "50", *FAST,
              "--out", out)
    assert res.exit_code == 0, res.output
    rec = read_recording(out)
    assert rec.fs == 50.0
    assert len(rec) == 20 * 50 + 1
    assert rec.time_s[0] == 0.0
    assert rec.time_s[-1] == pytest.approx(20.0)
    assert rec.period == 60.0
    assert rec.meta["subject"] == "normal"
    assert np.all(np.isfinite(rec.fn2o))
    # the summary names the subject, the samples, the balance and the file
    assert "normal" in res.stdout
    assert "1001" in res.stdout
    assert "imbalance" in res.stdout
    assert "run.csv" in res.stdout
    assert [p.name for p in tmp_path.iterdir()] == ["run.csv"]  # no temporary files left


def test_simulate_options_reach_the_protocol(tmp_path):
    out = tmp_path / "run.csv"
    res = run("simulate", "--subject", "emphysema", *FAST, "--fs", "25", "--noise", "0.001",
              "--flow-noise", "0.01", "--delay", "0.2", "--response-time", "0.1",
              "--vt-cv", "0.1", "--initial", "washin", "--mean", "0.1", "--amplitude", "0.02",
              "--seed", "7", "--out", out)
    assert res.exit_code == 0, res.output
    rec = read_recording(out)
    p = rec.meta["protocol"]
    assert (p["noise_f"], p["noise_flow"], p["delay"], p["response_time"], p["vt_cv"]) == (
        0.001, 0.01, 0.2, 0.1, 0.1)
    assert (p["initial"], p["mean"], p["amplitude"]) == ("washin", 0.1, 0.02)
    assert rec.meta["seed"] == 7
    assert rec.meta["subject"] == "emphysema"


def test_simulate_seed_is_deterministic(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    for out in (a, b):
        res = run("simulate", *FAST, "--fs", "20", "--noise", "0.001", "--seed", "3",
                  "--out", out)
        assert res.exit_code == 0, res.output
    np.testing.assert_array_equal(read_recording(a).fn2o, read_recording(b).fn2o)


def test_simulate_parquet(tmp_path):
    out = tmp_path / "run.parquet"
    res = run("simulate", *FAST, "--fs", "10", "--out", out)
    assert res.exit_code == 0, res.output
    rec = read_recording(out)
    assert len(rec) == 201
    assert rec.fs == 10.0


def test_simulate_plot_writes_png(tmp_path):
    out, png = tmp_path / "run.csv", tmp_path / "run.png"
    res = run("simulate", *FAST, "--fs", "20", "--out", out, "--plot", png)
    assert res.exit_code == 0, res.output
    assert out.is_file()
    data = png.read_bytes()
    assert len(data) > 1000
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert "run.png" in res.stdout


def test_simulate_toml_subject(tmp_path):
    toml = tmp_path / "me.toml"
    toml.write_text(VALID_TOML + 'name = "me"\n', encoding="utf-8")
    out = tmp_path / "run.csv"
    res = run("simulate", "--subject", toml, *FAST, "--fs", "10", "--out", out)
    assert res.exit_code == 0, res.output
    assert read_recording(out).meta["subject"] == "me"


# -- bad input: exit 2, one line, nothing written ----------------------------------------------


def _toml(tmp_path, text: str) -> Path:
    p = tmp_path / "subject.toml"
    p.write_text(text, encoding="utf-8")
    return p


BAD_CASES = {
    "unknown subject": (lambda d: ["--subject", "nobody"], ["subject", "nobody"]),
    "ti >= breath period": (
        lambda d: ["--subject", _toml(d, VALID_TOML.replace("ti = 2.0", "ti = 5.0"))],
        ["ti", "breath period"]),
    "malformed toml": (lambda d: ["--subject", _toml(d, "vd = = 0.15\n")],
                       ["subject.toml", "not valid TOML"]),
    "unknown toml key": (lambda d: ["--subject", _toml(d, VALID_TOML + "tidal = 1\n")],
                         ["unknown key", "tidal"]),
    "missing toml file": (lambda d: ["--subject", d / "absent.toml"],
                          ["absent.toml", "does not exist"]),
    "negative noise": (lambda d: ["--noise", "-0.01"], ["noise_f", "-0.01"]),
    "amplitude above mean": (lambda d: ["--mean", "0.05", "--amplitude", "0.06"],
                             ["amplitude", "0.06"]),
    "bad initial state": (lambda d: ["--initial", "warm"], ["initial", "warm"]),
    "fs out of range": (lambda d: ["--fs", "0.5"], ["fs", "0.5"]),
}


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail if the engine runs: bad input must be rejected before simulating."""
    import istlung.model

    def refuse(*args, **kwargs):
        raise AssertionError("simulate() ran on invalid input")

    monkeypatch.setattr(istlung.model, "simulate", refuse)


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, case, no_simulation):
    make_args, words = BAD_CASES[case]
    out, png = tmp_path / "run.csv", tmp_path / "run.png"
    res = run("simulate", *make_args(tmp_path), *FAST, "--out", out, "--plot", png)
    assert_clean_error(res, *words)
    assert not out.exists()
    assert not png.exists()
    assert not any(p.name.endswith(".part") for p in tmp_path.iterdir())


def test_unknown_output_extension(tmp_path, no_simulation):
    out = tmp_path / "run.xlsx"
    res = run("simulate", *FAST, "--out", out)
    assert_clean_error(res, "run.xlsx", ".xlsx")
    assert list(tmp_path.iterdir()) == []


def test_unknown_plot_extension_writes_no_recording(tmp_path, no_simulation):
    out, plot = tmp_path / "run.csv", tmp_path / "run.jpg"
    res = run("simulate", *FAST, "--out", out, "--plot", plot)
    assert_clean_error(res, "run.jpg", ".jpg")
    assert list(tmp_path.iterdir()) == []


def test_unwritable_plot_leaves_no_recording(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory", encoding="utf-8")
    out, plot = tmp_path / "run.csv", blocker / "run.png"  # parent is a file: cannot write
    res = run("simulate", *FAST, "--fs", "10", "--out", out, "--plot", plot)
    assert_clean_error(res, "cannot write", "run.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_out_is_required(tmp_path):
    res = run("simulate", *FAST)
    assert res.exit_code == 2
    assert "--out" in res.output


# -- subjects, version -------------------------------------------------------------------------


def test_subjects_lists_builtin_sets_and_body():
    res = run("subjects")
    assert res.exit_code == 0, res.output
    text = res.stdout
    for word in ("normal", "emphysema", "embolism", "cardiac_output", "perfusion_fraction",
                 "Standard body", "brain", "Tran et al.", "Eger 1974"):
        assert word in text, word
    rows = {line.split("│")[1].strip(): line for line in text.splitlines() if "│" in line}
    assert "0.33" in rows["vd"] and "0.157" in rows["vd"]  # emphysema, embolism deadspace
    assert "29" in rows["rr"] and "22" in rows["rr"]
    assert "0.74" in rows["shunt"]


def test_version():
    res = run("--version")
    assert res.exit_code == 0
    assert res.stdout.strip() == f"istlung {__version__}"


# -- end-tidal points and the plot ------------------------------------------------------------


def test_end_tidal_points_by_hand():
    # i:      0    1    2     3     4    5    6     7     8    9    10    11
    flow = [0.5, 0.5, -0.2, -0.1, 0.0, 0.4, 0.3, -0.3, -0.1, 0.2, -0.4, -0.2]
    f = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1]
    t = np.arange(12) * 0.5
    # expirations 2-4 (flow 0 counts as expiration) and 7-8 are followed by inspiration;
    # the run 10-11 is cut off by the end of the record and gives no point.
    t_et, f_et = end_tidal_points(t, flow, f)
    np.testing.assert_array_equal(t_et, [2.0, 4.0])
    np.testing.assert_array_equal(f_et, [0.4, 0.8])


def test_end_tidal_points_expiration_at_start_and_none():
    t_et, f_et = end_tidal_points([0.0, 1.0, 2.0], [-0.1, 0.2, 0.2], [0.3, 0.0, 0.0])
    np.testing.assert_array_equal(t_et, [0.0])
    np.testing.assert_array_equal(f_et, [0.3])
    t_et, f_et = end_tidal_points([0.0, 1.0], [0.1, 0.2], [0.0, 0.0])
    assert t_et.size == 0 and f_et.size == 0


def test_end_tidal_points_rejects_unequal_lengths():
    from istlung import IstlungError

    with pytest.raises(IstlungError, match="equal length"):
        end_tidal_points([0.0, 1.0], [0.1], [0.0, 0.0])


def _synthetic(meta: dict) -> Recording:
    t = np.arange(0.0, 10.0, 0.1)
    flow = np.where((t % 5.0) < 2.0, 0.3, -0.2)
    return Recording(time_s=t, flow_l_s=flow, volume_l=np.cumsum(flow) * 0.1,
                     fn2o=0.05 + 0.0 * t, meta=meta)


def test_plot_recording_panels_sine_and_end_tidal(tmp_path):
    rec = _synthetic({"period": 10.0, "protocol": {"mean": 0.06, "amplitude": 0.03}})
    svg = tmp_path / "r.svg"
    fig = plot_recording(rec, svg)
    assert svg.stat().st_size > 0
    a_flow, a_vol, a_f = fig.axes[:3]
    assert a_flow.get_ylabel() == "flow [L/s]" and a_vol.get_ylabel() == "volume [L]"
    labels = [line.get_label() for line in a_f.get_lines()]
    assert labels == ["mouth", "inspired", "end-tidal"]
    sine = a_f.get_lines()[1].get_ydata()
    np.testing.assert_allclose(sine, 0.06 + 0.03 * np.sin(2 * np.pi * rec.time_s / 10.0))
    et_t = a_f.get_lines()[2].get_xdata()
    np.testing.assert_allclose(et_t, [4.9])  # the expiration ending at 9.9 s is cut off


def test_plot_recording_without_protocol_skips_sine():
    fig = plot_recording(_synthetic({}))
    labels = [line.get_label() for line in fig.axes[2].get_lines()]
    assert labels == ["mouth", "end-tidal"]


# -- the installed console script ---------------------------------------------------------------


def _console_script() -> str:
    exe = Path(sys.executable).with_name("istlung")
    found = str(exe) if exe.is_file() else shutil.which("istlung")
    if not found:
        pytest.skip("istlung console script not installed")
    return found


def test_console_script(tmp_path):
    exe = _console_script()
    out = tmp_path / "run.csv"
    ok = subprocess.run([exe, "simulate", "--duration", "5", "--fs", "10", "--out", str(out)],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert len(read_recording(out)) == 51
    bad = subprocess.run([exe, "simulate", "--subject", "nobody", "--out",
                          str(tmp_path / "bad.csv")], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2
    assert bad.stdout == ""
    assert bad.stderr.count("\n") == 1 and bad.stderr.startswith("error: subject = 'nobody'")
    assert not (tmp_path / "bad.csv").exists()


def test_python_dash_m_istlung_is_the_command(tmp_path):
    """``python -m istlung`` runs the same command as the console script (and its errors)."""
    out = tmp_path / "run.csv"
    ok = subprocess.run([sys.executable, "-m", "istlung", "simulate", "--duration", "5",
                         "--fs", "10", "--out", str(out)], capture_output=True, text=True,
                        timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert len(read_recording(out)) == 51
    bad = subprocess.run([sys.executable, "-m", "istlung", "simulate", "--subject", "nobody",
                          "--out", str(tmp_path / "bad.csv")], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2
    assert "nobody" in bad.stderr + bad.stdout
