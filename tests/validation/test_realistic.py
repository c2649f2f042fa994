"""Acceptance of the default analysis on awkward, realistic recordings.

Every case of :mod:`realistic.generator` (truth: the ``normal`` subject, VD
0.15 L, ELV 2.5 L, Qp 5.0 L/min) goes through what a user types:

* ``istlung.analyse(rec, period=P)`` with only the options a user must give
  (the default method: model-based, judged at 3 %),
* the same with ``method="tidal"`` (judged at 10 %),
* ``istlung analyze FILE --period P --json`` (the default, judged at 3 %),

and is judged by :mod:`realistic.acceptance`: within tolerance, or, where
refusing is right, an :class:`istlung.IstlungError` / exit 2 with one line
naming the fix. Independently of the expectation, no route may exit 0 with an
error over 25 % unless the result itself is flagged ``"unreliable"``.

Simulations and analyses are cached for the session, so the judgement tests,
the silent-answer tests and the matrix share one run per case and route. The
long recordings are marked ``slow``.

Cases the analysis does not yet meet are listed in :data:`KNOWN_FAILURES`
(expected failures that must keep failing until they are fixed).
"""

from __future__ import annotations

import functools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import istlung
from realistic import acceptance as acc
from realistic import layouts
from realistic.generator import (
    CASES,
    FI_AMP,
    FI_MEAN,
    RISE_FACTOR_2,
    SLOW_CASES,
    SPECS,
    first_order,
    make_case,
)

FAST = [n for n in CASES if n not in SLOW_CASES]

#: Cases also run through the command line in the default tier: every export
#: mistake (the reader's side), the refusals, the lengths that were refused
#: over a sample, the file defects and the combined bedside case. The others
#: run through it in the slow tier (the API tests cover their analysis).
CLI_FAST = [n for n in FAST if n.startswith(("mis_", "declared_", "no_", "clean_540", "len_400",
                                              "len_9min", "len_330", "bedside", "dropped",
                                              "nan_"))]


def _params(names, slow_names=()):
    return [pytest.param(n, marks=pytest.mark.slow) if n in slow_names else n for n in names]


@functools.cache
def _case(name: str):
    return make_case(name, seed=0)


@functools.cache
def _api(name: str, route: str) -> acc.Outcome:
    return acc.run_api(_case(name), None if route == "default" else route)


@pytest.fixture(scope="session")
def csv_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("realistic_csv")


_CLI: dict[str, acc.Outcome] = {}


def _cli(name: str, folder: Path) -> acc.Outcome:
    if name not in _CLI:
        case = _case(name)
        _CLI[name] = acc.run_cli(case, acc.write_case(case, folder))
    return _CLI[name]


#: Cases the analysis does not yet meet, by (route, case): each is an expected
#: failure that must fail (a known failure that passes is an error, so the list
#: only shrinks). Every one is flagged "check" or within 5 % (no silent wrong
#: answer: TestNoSilentWrongAnswer holds for all of them).
KNOWN_FAILURES: dict[tuple[str, str], str] = {}


def _check(case, outcome: acc.Outcome, strict_known: bool = True) -> None:
    ok, verdict = acc.judge(case, outcome)
    known = KNOWN_FAILURES.get((outcome.route, case.name))
    if known is not None and not (ok and not strict_known):
        assert not ok, f"{case.name} now passes on {outcome.route}: remove it from " \
                       "KNOWN_FAILURES"
        pytest.xfail(f"known: {known}")
    assert ok, f"{case.name} ({case.expect}; {case.description}): {verdict}"


# ----------------------------------------------------------------------------- generator


class TestGenerator:
    """The generator makes what it claims (checked without the analysis)."""

    def test_every_case_builds_with_its_truth_and_a_reasoned_expectation(self):
        for name in FAST:
            spec = SPECS[name]
            assert spec.expect in ("recover", "refuse", "recover-or-refuse")
            assert len(spec.description) > 10
            if spec.expect != "recover":
                assert spec.fix_words, f"{name}: a refusal must have words naming the fix"

    def test_deterministic_for_a_seed_and_different_across_seeds(self):
        a, b = make_case("bedside", seed=3), make_case("bedside", seed=3)
        c = make_case("bedside", seed=4)
        np.testing.assert_array_equal(a.recording.fn2o, b.recording.fn2o)
        np.testing.assert_array_equal(a.recording.flow_l_s, b.recording.flow_l_s)
        assert not np.array_equal(a.recording.flow_l_s[:1000], c.recording.flow_l_s[:1000])

    def test_lab_metadata_only(self):
        rec = _case("clean_540").recording
        assert rec.meta == {} and rec.truth is None  # the analysis gets nothing but signals

    @pytest.mark.parametrize("name", [n for n in FAST if n.startswith("wave_")
                                      and not (SPECS[n].deadband or SPECS[n].noise_flow)])
    def test_waveform_is_irregular_and_returns_to_the_relaxed_volume(self, name):
        rec = _case(name).recording
        t, q, v = rec.time_s, rec.flow_l_s, rec.volume_l
        assert v.min() >= -1e-9  # never below the relaxed volume
        starts = np.flatnonzero((q[1:] > 0) & (q[:-1] <= 0)) + 1
        vt = np.array([v[a:b].max() for a, b in zip(starts[:-1], starts[1:], strict=True)])
        tb = np.diff(t[starts])
        assert np.std(vt) / np.mean(vt) > 0.05, "tidal volume must vary from breath to breath"
        assert np.std(tb) / np.mean(tb) > 0.05, "breath duration must vary"
        # each breath starts at the relaxed volume: the end-expiratory lung volume is va
        # (the last sample before each inspiration is within 10 ms of its start)
        np.testing.assert_allclose(v[starts - 1], 0.0, atol=2e-4)
        # inspiratory flow is not constant (not the parametric square wave)
        ins = q > 0.05
        assert np.std(q[ins]) / np.mean(q[ins]) > 0.2

    def test_volume_is_the_integral_of_the_flow_on_clean_waveforms(self):
        rec = _case("wave_sighs").recording
        t, q, v = rec.time_s, rec.flow_l_s, rec.volume_l
        trap = 0.5 * (q[1:] + q[:-1]) * np.diff(t)
        mismatch = np.abs(trap - np.diff(v)) > 2e-5
        # the volume increments are the trapezoid of the smooth flow (error ~ q'' dt^3),
        # except on the intervals straddling the flow jumps at the phase switches (at
        # most two per breath)
        starts = np.flatnonzero((q[1:] > 0) & (q[:-1] <= 0))
        assert mismatch.sum() <= 2 * starts.size
        # and every breath expires what it inspired
        assert abs(v[starts[-1]]) < 2e-4

    @pytest.mark.parametrize("name", ["clean_540", "wave_halfsine", "wave_pauses"])
    def test_mouth_shows_the_inspired_sine_during_inspiration(self, name):
        case = _case(name)
        rec = case.recording
        ins = rec.flow_l_s > 0
        fi = FI_MEAN + FI_AMP * np.sin(2 * np.pi * rec.time_s / case.period)
        np.testing.assert_allclose(rec.fn2o[ins], fi[ins], atol=1e-12)
        # expired gas differs from the inspired one (it has been in the lung)
        exp_ = rec.flow_l_s < -0.1
        assert np.mean(np.abs(rec.fn2o[exp_] - fi[exp_])) > 1e-3

    def test_delay_is_an_exact_shift(self):
        clean, late = _case("clean_540").recording, _case("delay_0.3s").recording
        np.testing.assert_allclose(late.fn2o[30:], clean.fn2o[:-30], atol=1e-12)
        np.testing.assert_array_equal(late.flow_l_s, clean.flow_l_s)

    def test_first_order_step_response(self):
        fs, tau = 1000.0, 0.1
        y = first_order(np.r_[np.zeros(10), np.ones(2000)], fs, tau)
        t = (np.arange(y.size) - 10) / fs
        # a unit step between samples 9 and 10 is a 1 ms ramp: exact response of it
        expected = np.where(t >= 0, 1 - tau * fs * (1 - np.exp(-1 / (tau * fs)))
                            * np.exp(-np.maximum(t, 0) / tau), 0.0)
        np.testing.assert_allclose(y[10:], expected[10:], atol=1e-12)

    def test_two_pole_rise_time(self):
        fs, rise = 1000.0, 0.25
        tau = rise / RISE_FACTOR_2
        y = first_order(first_order(np.r_[0.0, np.ones(5000)], fs, tau), fs, tau)
        t10, t90 = (np.argmax(y >= lv) / fs for lv in (0.1, 0.9))
        assert abs((t90 - t10) - rise) < 2e-3

    def test_analyser_response_lags_the_clean_signal(self):
        clean, slow_ = _case("clean_540").recording, _case("tau_0.3s").recording
        d = slow_.fn2o - clean.fn2o
        assert np.max(np.abs(d)) > 0.005  # the inspiratory jump is smeared

    def test_nine_minutes_are_54000_samples(self):
        t = _case("len_9min_54000").recording.time_s
        assert t.size == 54000 and t[0] == 0.0 and abs(t[-1] - 539.99) < 1e-9

    def test_ten_hertz_samples_fall_on_the_phase_switches(self):
        t = _case("fs10_switch").recording.time_s
        assert np.diff(t).max() - 0.1 < 1e-12
        # normal subject: inspiration 2 s, breath 5 s
        for switch in (2.0, 5.0, 7.0, 100.0, 302.0):
            assert np.min(np.abs(t - switch)) < 1e-12

    def test_flowmeter_artefacts(self):
        clean = _case("clean_540").recording.flow_l_s
        off = _case("offset_+0.03").recording
        np.testing.assert_allclose(off.flow_l_s, clean + 0.03, atol=1e-12)
        assert off.volume_l[-1] > 10.0  # the integrated volume drifts, as a spirometer's does
        leak = _case("leak_10pct").recording.flow_l_s
        np.testing.assert_allclose(leak[clean < 0], 0.9 * clean[clean < 0], atol=1e-12)
        dead = _case("deadband").recording.flow_l_s
        assert np.all(dead[np.abs(clean) < 0.02] == 0.0)

    def test_noise_levels(self):
        clean = _case("clean_540").recording
        noisy = _case("noise_high").recording
        ins = clean.flow_l_s > 0
        assert abs(np.std(noisy.fn2o[ins] - clean.fn2o[ins]) - 0.002) < 1e-4
        assert abs(np.std(noisy.flow_l_s - clean.flow_l_s) - 0.02) < 1e-3
        q = _case("quantised_f").recording.fn2o
        np.testing.assert_allclose(q * 1e4, np.round(q * 1e4), atol=1e-6)

    def test_file_defects(self):
        assert len(_case("dropped_rows").recording) == 54001 - 25
        f = _case("nan_gap_2s").recording
        gap = np.isnan(f.fn2o)
        assert gap.sum() == 200 and np.all((f.time_s[gap] >= 300) & (f.time_s[gap] < 302))
        dt = np.diff(_case("jitter").recording.time_s)
        assert dt.min() > 0 and dt.std() > 1e-3

    def test_export_mistakes_are_the_clean_numbers_mislabelled(self):
        clean = _case("clean_540").recording
        np.testing.assert_allclose(_case("mis_flow_l_min").recording.flow_l_s,
                                   60 * clean.flow_l_s)
        np.testing.assert_allclose(_case("mis_flow_ml_s").recording.flow_l_s,
                                   1000 * clean.flow_l_s)
        np.testing.assert_allclose(_case("mis_flow_sign").recording.flow_l_s, -clean.flow_l_s)
        np.testing.assert_allclose(_case("mis_n2o_percent").recording.fn2o, 100 * clean.fn2o)
        np.testing.assert_allclose(_case("mis_volume_ml").recording.volume_l,
                                   1000 * clean.volume_l)
        np.testing.assert_allclose(_case("mis_time_ms").recording.time_s,
                                   1000 * clean.time_s)

    def test_gain_cases_target_the_scaled_truth(self):
        assert _case("gain_+5pct").truth["elv_l"] == pytest.approx(2.5 * 1.05)
        assert _case("clean_540").truth == {"vd_l": 0.15, "elv_l": 2.5, "qp_l_min": 5.0}


# ----------------------------------------------------------------------------- acceptance


class TestDefaultAnalysis:
    """``istlung.analyse(rec, period=P)``: model-based by default, 3 %."""

    @pytest.mark.parametrize("name", _params(CASES, SLOW_CASES))
    def test_case(self, name):
        _check(_case(name), _api(name, "default"))


class TestTidalMethod:
    """``istlung.analyse(rec, period=P, method="tidal")``: 10 %."""

    @pytest.mark.parametrize("name", _params(CASES, SLOW_CASES))
    def test_case(self, name):
        _check(_case(name), _api(name, "tidal"))


class TestCommandLine:
    """``istlung analyze FILE --period P --json``: the default analysis, 3 %."""

    @pytest.mark.parametrize("name", _params(CASES, [n for n in CASES if n not in CLI_FAST]))
    def test_case(self, name, csv_dir):
        _check(_case(name), _cli(name, csv_dir))


class TestNoSilentWrongAnswer:
    """Never exit 0 with an error over 25 % unless the result says it is unreliable."""

    @pytest.mark.parametrize("name", _params(CASES, SLOW_CASES))
    def test_api(self, name):
        case = _case(name)
        problems = [acc.silent_problem(case, _api(name, r)) for r in ("default", "tidal")]
        problems = [p for p in problems if p]
        assert not problems, f"{name} ({case.description}): " + "; ".join(problems)

    @pytest.mark.parametrize("name", _params(CASES, [n for n in CASES if n not in CLI_FAST]))
    def test_cli(self, name, csv_dir):
        case = _case(name)
        problem = acc.silent_problem(case, _cli(name, csv_dir))
        assert problem is None, f"{name} ({case.description}): {problem}"

    @pytest.mark.parametrize("name", FAST)
    def test_a_good_result_is_right(self, name):
        # a result the package itself calls "good" must be within the silent limit
        # on every route (the quality flag would otherwise mislead)
        case = _case(name)
        for route in ("default", "tidal"):
            out = _api(name, route)
            if out.status == "result" and out.quality == "good":
                assert acc.worst(acc.errors(out, case.truth)) <= acc.SILENT_LIMIT, (name, route)


class TestReporting:
    """The default JSON says what was done (keys promised for the quality report)."""

    @pytest.mark.parametrize("name", ["clean_540", "bedside", "delay_0.3s"])
    def test_json_keys(self, name, csv_dir):
        case = _case(name)
        from typer.testing import CliRunner

        from istlung.cli import app

        r = CliRunner().invoke(app, ["analyze", str(acc.write_case(case, csv_dir)),
                                     "--period", f"{case.period:g}", "--json"])
        assert r.exit_code == 0, r.output
        d = json.loads(r.stdout)
        for key in ("quality", "warnings", "delay_s", "response_time_s", "window_s",
                    "n_breaths"):
            assert key in d, f"JSON lacks {key!r}"
        assert d["quality"] in ("good", "check", "unreliable")
        if name == "delay_0.3s":
            # the analyser delay is estimated by default: 0.3 s within 2 samples
            assert d["delay_s"] == pytest.approx(0.3, abs=0.02)

    @pytest.mark.parametrize("name", ["mis_flow_l_min", "mis_flow_sign", "mis_n2o_percent",
                                      "mis_time_ms"])
    def test_a_corrected_mistake_is_said(self, name):
        # a corrected export mistake must be said (a warning naming it), never silent:
        # a result near the truth on a mislabelled file means it was corrected (or,
        # for N2O in percent, that the linear analysis did not care), and the user
        # must still learn that the file is mislabelled
        case = _case(name)
        out = _api(name, "default")
        if out.status == "result" and acc.worst(acc.errors(out, case.truth)) <= acc.TOL_TIDAL:
            text = " ".join(out.warnings).lower()
            assert any(w.lower() in text for w in case.fix_words), (
                f"{name}: corrected without a warning naming it: {out.warnings}")


class TestSubprocess:
    """A real process, as the corpus is run: exit 2 and one line, or a JSON result."""

    @pytest.mark.parametrize("name", ["clean_540", "mis_flow_l_min"])
    def test_process(self, name, csv_dir):
        case = _case(name)
        path = acc.write_case(case, csv_dir)
        src = str(Path(istlung.__file__).resolve().parents[1])
        env = dict(os.environ, PYTHONPATH=src + os.pathsep + os.environ.get("PYTHONPATH", ""))
        p = subprocess.run([sys.executable, "-c", "from istlung.cli import main; main()",
                            "analyze", str(path), "--period", f"{case.period:g}", "--json"],
                           capture_output=True, text=True, env=env, timeout=300)
        if p.returncode == 0:
            d = json.loads(p.stdout)
            out = acc.Outcome("cli", "result", values={k: d.get(k) for k in acc.KEYS},
                              quality=d.get("quality"), warnings=d.get("warnings") or [])
        else:
            assert p.returncode == 2, p.stderr[-500:]
            assert "Traceback" not in p.stderr
            out = acc.Outcome("cli", "refused", message=p.stderr.strip())
        _check(case, out)


# ----------------------------------------------------------------------------- long recordings


def _find_windows(obj) -> list[dict]:
    """Every dict in a JSON tree holding vd_l, elv_l and qp_l_min."""
    found = []
    if isinstance(obj, dict):
        if all(k in obj for k in acc.KEYS):
            found.append(obj)
        for v in obj.values():
            found += _find_windows(v)
    elif isinstance(obj, list):
        for v in obj:
            found += _find_windows(v)
    return found


@pytest.mark.slow
class TestLongRecordings:
    """Two hours: the window follows the data, and a trend can be followed."""

    def test_default_window_uses_the_recording(self):
        case = _case("len_2h")
        res = istlung.analyse(case.recording, period=case.period)
        w0, w1 = res.window
        # default: discard one forcing period, analyse the rest in whole periods
        assert w0 == pytest.approx(180.0, abs=1.0)
        assert w1 - w0 >= 7200.0 - 180.0 - case.period

    def test_sliding_windows_agree(self):
        # what a user can do by hand: 360 s windows every 900 s, tidal method
        case = _case("len_2h")
        for start in np.arange(180.0, 7200.0 - 360.0, 900.0):
            res = istlung.analyse(case.recording, period=case.period, method="tidal",
                                  discard=float(start), window=360.0)
            out = acc.Outcome("tidal", "result", values=dict(vd_l=res.vd, elv_l=res.elv,
                                                            qp_l_min=res.qp))
            _check(case, out)

    def test_trend_command(self, csv_dir):
        from typer.testing import CliRunner

        from istlung.cli import app

        case = _case("len_2h")
        path = acc.write_case(case, csv_dir)
        r = CliRunner().invoke(app, ["analyze", str(path), "--period", "180", "--trend",
                                     "--json"])
        assert r.exit_code == 0, r.output[-500:]
        rows = _find_windows(json.loads(r.stdout))
        assert len(rows) >= 10, "a 2 h trend at period 180 s has tens of windows"
        for row in rows:
            out = acc.Outcome("tidal", "result", values={k: row[k] for k in acc.KEYS})
            ok, verdict = acc.judge(case, out)
            assert ok, verdict


# ----------------------------------------------------------------------------- layouts

LAYOUT_CASE = "clean_540"


@pytest.fixture(scope="session")
def layout_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("realistic_layouts")


def _layout_file(name: str, layout: str, folder: Path) -> Path:
    path = folder / f"{name}{layouts.LAYOUTS[layout].suffix}"
    path = path.with_name(f"{name}-{layout}{path.suffix}")
    if not path.exists():
        layouts.write_layout(_case(name).recording, path, layout)
    return path


class TestLayouts:
    """Files as laboratories export them: read back exactly, analysed through the CLI.

    Run apart with ``-k TestLayouts``. The numbers in these files are CORRECT
    (a ``Flow (L/min)`` column holds L/min), so reading must recover the
    recording to the precision written, without options.
    """

    @pytest.mark.parametrize("layout", layouts.available())
    def test_read_back(self, layout, layout_dir):
        rec = _case(LAYOUT_CASE).recording
        path = _layout_file(LAYOUT_CASE, layout, layout_dir)
        got = istlung.read_recording(path)
        if layouts.LAYOUTS[layout].exact_length:
            assert len(got) == len(rec)
        else:  # EDF keeps whole one-second data records
            assert len(rec) - rec.fs <= len(got) <= len(rec)
            rec = _head(rec, len(got))
        # values are written with 7 significant digits or more (EDF: 16-bit
        # samples over the physical range, so a resolution of range / 65535)
        tol = layouts.LAYOUTS[layout].resolution
        np.testing.assert_allclose(got.time_s, rec.time_s, atol=max(tol["time_s"], 1e-6))
        np.testing.assert_allclose(got.flow_l_s, rec.flow_l_s, atol=tol["flow_l_s"])
        np.testing.assert_allclose(got.fn2o, rec.fn2o, atol=tol["fn2o"])

    @pytest.mark.parametrize("layout", layouts.available())
    def test_analyze(self, layout, layout_dir):
        case = _case(LAYOUT_CASE)
        path = _layout_file(LAYOUT_CASE, layout, layout_dir)
        # the tidal method keeps this class quick; accuracy of the default
        # analysis is tested on the istlung CSV above
        _check(case, _with_route(acc.run_cli(case, path, ["--method", "tidal"]), "tidal"))

    @pytest.mark.parametrize("layout", ["semicolon_decimal_comma", "labchart", "units_in_header"])
    def test_bedside_in_lab_layouts(self, layout, layout_dir):
        case = _case("bedside")
        path = _layout_file("bedside", layout, layout_dir)
        _check(case, acc.run_cli(case, path))


def _head(rec, n: int):
    return istlung.Recording(time_s=rec.time_s[:n], flow_l_s=rec.flow_l_s[:n],
                             volume_l=rec.volume_l[:n], fn2o=rec.fn2o[:n])


def _with_route(out: acc.Outcome, route: str) -> acc.Outcome:
    out.route = route
    return out


def test_case_list_is_complete():
    # every artefact family of the acceptance list has at least one case
    families = ("delay_", "tau_", "rise_", "noise_", "offset_", "gain_", "leak_", "deadband",
                "quantised", "fs10", "fs25", "fs200", "fs1000", "jitter", "dropped", "nan_gap",
                "len_400", "len_9min", "len_600", "len_20min", "len_2h", "wave_", "bedside",
                "mis_flow_l_min", "mis_flow_ml_s", "mis_flow_sign", "mis_n2o_percent",
                "mis_volume_ml", "mis_time_ms")
    for fam in families:
        assert any(n.startswith(fam) for n in CASES), fam
    assert math.isclose(SPECS["len_2h"].duration, 7200.0)


class TestInputs:
    """The same recording handed over as a DataFrame or as arrays (once a KeyError -1)."""

    @pytest.mark.parametrize("name", ["clean_540", "delay_0.3s"])
    def test_dataframe(self, name):
        case = _case(name)
        frame = case.recording.to_frame()
        for route in ("default", "tidal"):
            kw = {} if route == "default" else {"method": "tidal"}
            try:
                res = istlung.analyse(frame, period=case.period, **kw)
            except istlung.IstlungError as exc:
                pytest.fail(f"{name}: a DataFrame was refused: {exc}")
            out = acc.Outcome(route, "result", values=dict(vd_l=res.vd, elv_l=res.elv,
                                                          qp_l_min=res.qp))
            _check(case, out)

    def test_read_recording_of_a_dataframe(self):
        rec = _case("clean_540").recording
        got = istlung.read_recording(rec.to_frame())
        np.testing.assert_array_equal(got.flow_l_s, rec.flow_l_s)
        np.testing.assert_array_equal(got.fn2o, rec.fn2o)

    @pytest.mark.xfail(strict=True, reason="the 100 Hz trapezoid of this flow drifts "
                       "0.045 L over 540 s from the generator's 1 kHz integral")
    def test_from_arrays_without_volume(self):
        rec = _case("wave_sighs").recording
        got = istlung.Recording.from_arrays(rec.time_s, rec.flow_l_s, rec.fn2o)
        # volume integrated from the flow when absent
        assert np.max(np.abs(got.volume_l - rec.volume_l)) < 0.01


class TestBatch:
    """``istlung analyze FILES... --out results.csv``: a bad file is reported and skipped."""

    def test_one_bad_file(self, csv_dir, tmp_path):
        from typer.testing import CliRunner

        from istlung.cli import app

        good, bad = _case("clean_540"), _case("len_330_short")
        files = [str(acc.write_case(c, csv_dir)) for c in (good, bad)]
        out = tmp_path / "results.csv"
        r = CliRunner().invoke(app, ["analyze", *files, "--period", "180", "--out", str(out)])
        assert r.exit_code != 0, "exit 0 only if every file was analysed"
        assert "Traceback" not in r.output
        text = out.read_text(encoding="utf-8")
        assert "clean_540" in text and "len_330_short" in text


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("name", ["bedside", "noise_high", "wave_slow_irregular", "offset_drift"])
def test_other_seeds(name, seed):
    # the default analysis must not pass by the luck of seed 0
    case = make_case(name, seed=seed)
    # a known failure of seed 0 may pass with another seed (it is near its bound)
    _check(case, acc.run_api(case), strict_known=False)
