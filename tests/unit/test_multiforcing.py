"""Multi-forcing tests: a sum of sines in the protocol, the simulator, files and the CLI."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import istlung
from istlung.cli import expand_multi_value
from istlung.errors import IstlungError
from istlung.io import write_recording
from istlung.parameters.protocol import common_period


def test_protocol_accepts_several_periods():
    p = istlung.Protocol(period=(60.0, 180.0), amplitude=(0.02, 0.01))
    assert p.period == (60.0, 180.0)
    assert p.periods == (60.0, 180.0)
    assert p.amplitudes == (0.02, 0.01)
    assert p.common_period == 180.0
    t = np.array([0.0, 15.0, 45.0])
    expected = 0.06 + 0.02 * np.sin(2 * np.pi * t / 60) + 0.01 * np.sin(2 * np.pi * t / 180)
    np.testing.assert_allclose(p.inspired(t), expected, rtol=0, atol=1e-15)


def test_single_period_is_unchanged():
    p = istlung.Protocol(period=60.0)
    assert p.period == 60.0 and p.periods == (60.0,) and p.amplitudes == (0.03,)
    # a one-element sequence is the single sine
    assert istlung.Protocol(period=[60.0]) == p


def test_one_amplitude_is_shared_between_the_sines():
    # the documented choice: one number is the total, so F_I keeps its range
    p = istlung.Protocol(period=(60.0, 180.0))
    assert p.amplitudes == (0.015, 0.015)
    assert istlung.Protocol(period=(40.0, 60.0, 180.0), amplitude=0.03).amplitudes == \
        pytest.approx((0.01, 0.01, 0.01), abs=1e-15)


@pytest.mark.parametrize("kwargs,words", [
    (dict(period=(60.0, 60.0)), "must differ"),
    (dict(period=()), "at least one"),
    (dict(period=(60.0, 180.0), amplitude=(0.01,)), "one amplitude per period"),
    (dict(period=(60.0, 180.0), amplitude=(0.04, 0.04)), "sum to 0.08"),
    (dict(period=(60.0, 180000.0)), "period"),
])
def test_bad_forcing_is_refused(kwargs, words):
    with pytest.raises(IstlungError, match=words):
        istlung.Protocol(**kwargs)


def test_common_period():
    assert common_period([60.0]) == 60.0
    assert common_period([60.0, 180.0]) == 180.0
    assert common_period([40.0, 60.0]) == 120.0
    assert common_period([45.5, 91.0]) == 91.0


def test_multi_forcing_recording_round_trips(tmp_path):
    proto = istlung.Protocol(period=(60.0, 180.0), duration=200.0)
    rec = istlung.simulate("normal", proto)
    # the inspired waveform at the mouth during inspiration is the sum of sines
    insp = rec.flow_l_s > 0
    np.testing.assert_allclose(rec.fn2o[insp], proto.inspired(rec.time_s[insp]), atol=1e-12)
    np.testing.assert_allclose(rec.truth.fi, proto.inspired(rec.time_s), atol=0)
    # linear superposition conserves the tracer like a single run
    assert rec.truth.conservation["relative_imbalance"] < 1e-9
    path = tmp_path / "multi.csv"
    write_recording(rec, path)
    back = istlung.read_recording(path)
    assert back.periods == (60.0, 180.0)
    assert back.period == (60.0, 180.0)
    assert istlung.read_recording(path).meta["protocol"]["amplitude"] == [0.015, 0.015]


def test_from_arrays_takes_several_periods():
    t = np.arange(0.0, 10.0, 0.01)
    rec = istlung.Recording.from_arrays(t, np.sin(t), np.full_like(t, 0.06), period=(60, 180))
    assert rec.periods == (60.0, 180.0)
    with pytest.raises(IstlungError, match="period"):
        istlung.Recording.from_arrays(t, np.sin(t), np.full_like(t, 0.06), period=(60, -1))


@pytest.mark.parametrize("argv,expected", [
    (["simulate", "--period", "60", "180", "--out", "x.csv"],
     ["simulate", "--period", "60", "--period", "180", "--out", "x.csv"]),
    (["analyze", "a.csv", "--period", "60", "180", "b.csv"],
     ["analyze", "a.csv", "--period", "60", "--period", "180", "b.csv"]),
    (["fit", "--period=60", "180", "a.csv"], ["fit", "--period=60", "--period", "180", "a.csv"]),
    (["analyze", "--period", "60", "--", "180"], ["analyze", "--period", "60", "--", "180"]),
    (["simulate", "--duration", "60", "180"], ["simulate", "--duration", "60", "180"]),
])
def test_cli_multi_value_options(argv, expected):
    assert expand_multi_value(argv) == expected


def test_cli_simulates_a_multi_forcing_test(tmp_path):
    out = tmp_path / "mf.csv"
    # the console script's entry point, as installed (main() reads sys.argv)
    cmd = [sys.executable, "-c", "from istlung.cli import main; main()", "simulate",
           "--out", str(out), "--period", "60", "180", "--duration", "120"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "60, 180 s" in done.stdout
    assert istlung.read_recording(out).periods == (60.0, 180.0)


# ----------------------------------------------------------------------------- analysis


@pytest.fixture(scope="module")
def tests_of(request):
    """One 540 s multi-forcing test (60 s + 180 s) and the two single-period tests."""
    cache = {}

    def get(name):
        if name not in cache:
            multi = istlung.simulate(name, istlung.Protocol(period=(60.0, 180.0)), truth=False)
            single = {p: istlung.simulate(name, istlung.Protocol(period=p), truth=False)
                      for p in (60.0, 180.0)}
            cache[name] = multi, single
        return cache[name]
    return get


@pytest.mark.parametrize("name", ["normal", "emphysema", "embolism"])
@pytest.mark.parametrize("method", ["tidal", "sinusoid"])
def test_each_period_of_a_multi_forcing_test_reads_like_its_own_test(tests_of, name, method):
    multi, single = tests_of(name)
    got = istlung.analyse_periods(multi, method=method, strict=False)
    assert sorted(got["results"]) == [60.0, 180.0]
    ones = {p: istlung.analyse(single[p], method=method, strict=False) for p in (60.0, 180.0)}
    for p in (60.0, 180.0):
        one, res = ones[p], got["results"][p]
        # the sines of one test are separated by fitting both at once; what is left is
        # the breath-level content at other frequencies, which the single test's fit
        # sees too: measured <= 0.8 % (ELV) and <= 2.2 % (Qp, sinusoid at 60 s, where
        # the method itself is 28 % low) on the built-in subjects; 1.5 % / 3 % bounds
        assert res.elv == pytest.approx(one.elv, rel=0.015), p
        assert res.qp == pytest.approx(one.qp, rel=0.03), p
        # the Bohr deadspace does not depend on the forcing's shape: it lies between the
        # two single tests' values (0.1496 and 0.1521 L for normal), within 0.5 %
        lo, hi = sorted(o.vd for o in ones.values())
        assert lo * 0.995 <= res.vd <= hi * 1.005, p
    r = got["ratios"]
    assert r["periods"] == [60.0, 180.0]
    assert r["elv_ratio"] == pytest.approx(got["results"][60.0].elv / got["results"][180.0].elv)


def test_homogeneous_lung_ratios_from_one_test(tests_of):
    # a homogeneous lung has no frequency dependence: the tidal method with the
    # recirculation correction gives both ratios within 5 % of 1 (measured 1.003, 1.004)
    multi, _ = tests_of("normal")
    r = istlung.analyse_periods(multi, method="tidal")["ratios"]
    assert r["elv_ratio"] == pytest.approx(1.0, abs=0.05)
    assert r["qp_ratio"] == pytest.approx(1.0, abs=0.05)


def test_emphysema_shows_its_heterogeneity_in_one_test(tests_of):
    # the emphysematous lung's ELV falls and Qp rises at the shorter period; the
    # one-test ratios follow the two-test ones (0.962 and 1.584 with the tidal method)
    multi, single = tests_of("emphysema")
    r = istlung.analyse_periods(multi, method="tidal")["ratios"]
    two = {p: istlung.analyse(single[p], method="tidal") for p in (60.0, 180.0)}
    assert r["qp_ratio"] == pytest.approx(two[60.0].qp / two[180.0].qp, rel=0.02)
    assert r["qp_ratio"] > 1.3


def test_multi_forcing_needs_a_period_and_a_present_sine(tests_of):
    multi, single = tests_of("normal")
    with pytest.raises(IstlungError, match="multi-forcing test .*60, 180"):
        istlung.analyse(multi)
    with pytest.raises(IstlungError, match="one forcing period"):
        istlung.analyse(multi, period=(60.0, 180.0))
    # a single-sine test analysed as if it carried a 60 s sine is refused, not fitted
    with pytest.raises(IstlungError, match="no sine at 60 s"):
        istlung.analyse_periods(single[180.0], periods=(60.0, 180.0), method="tidal")
    # auto on a multi-forcing test reports the tidal result (the one-compartment model
    # cannot tell the periods apart) and says so
    res = istlung.analyse(multi, period=60.0)
    assert res.method == "tidal"
    assert any("multi-forcing" in n for n in res.notes)


def _cli(*args, timeout=300):
    cmd = [sys.executable, "-c", "from istlung.cli import main; main()", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_cli_analyses_a_multi_forcing_file(tmp_path, tests_of):
    import json

    multi, _ = tests_of("normal")
    path = tmp_path / "multi.csv"
    write_recording(multi, path)
    done = _cli("analyze", path, "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert sorted(out["periods"]) == ["180", "60"]
    want = istlung.analyse_periods(multi)["ratios"]
    # the file holds the signals to 7 significant digits, so the ratio agrees to ~1e-6
    assert out["ratios"]["elv_ratio"] == pytest.approx(want["elv_ratio"], rel=1e-4)
    # the periods can be given on the command line (a file without metadata)
    plain = tmp_path / "plain.csv"
    plain.write_text("time_s,flow_l_s,fn2o\n" + "\n".join(
        f"{t:.2f},{q:.6f},{f:.6f}" for t, q, f in zip(multi.time_s, multi.flow_l_s, multi.fn2o,
                                                        strict=True)))
    done = _cli("analyze", plain, "--period", "60", "180", "--method", "tidal")
    assert done.returncode == 0, done.stderr
    assert "ELV60/ELV180" in done.stdout
    bad = _cli("analyze", plain, "--period", "60", "180", "--trend")
    assert bad.returncode == 2
    assert "one --period" in bad.stderr and "Traceback" not in bad.stderr


def test_run_ist_with_one_multi_forcing_test(tests_of):
    multi, _ = tests_of("emphysema")
    run = istlung.run_ist("emphysema", (60.0, 180.0), multi_forcing=True, seed=None)
    want = istlung.analyse_periods(multi, method="tidal")["ratios"]
    # same subject, protocol and (noise-free) forcing: the same recording, bit for bit
    assert run.ratios["elv_ratio"] == want["elv_ratio"]
    assert run.ratios["qp_ratio"] == want["qp_ratio"]
    assert set(run.table["period_s"]) == {60.0, 180.0}


def test_cli_fits_a_lung_to_one_multi_forcing_file(tmp_path):
    import json

    rec = istlung.simulate("normal", istlung.Protocol(period=(60.0, 180.0), duration=600.0,
                                                      fs=25.0), truth=False)
    path = tmp_path / "plain.csv"
    path.write_text("time_s,flow_l_s,fn2o\n" + "\n".join(
        f"{t:.3f},{q:.7f},{f:.7f}" for t, q, f in zip(rec.time_s, rec.flow_l_s, rec.fn2o,
                                                        strict=True)))
    done = _cli("fit", path, "--period", "60", "180", "--compartments", "1", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    # noise-free homogeneous lung, one compartment: the totals of the truth (2.5 L,
    # 5 L/min) within the 3 % asked of the fits
    assert out["elv_l"] == pytest.approx(2.5, rel=0.03)
    assert out["qp_l_min"] == pytest.approx(5.0, rel=0.03)
    bad = _cli("fit", path, path, "--period", "60", "180", "30")
    assert bad.returncode == 2 and "3 --period values for 2 files" in bad.stderr
