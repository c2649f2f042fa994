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
