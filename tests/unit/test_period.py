"""estimate_period: the forcing period found from the inspired concentration."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

import istlung
from istlung import IstlungError, Protocol
from istlung.analysis.period import (
    MAX_SECOND_SHARE,
    MIN_PERIOD_R2,
    check_period,
    estimate_period,
)
from istlung.io import read_recording
from istlung.io.metadata import normalise_keys
from realistic.generator import make_case

REFUSED = "the forcing period could not be found from the data"


# the realistic generator's artefacts: analyser delay and response, noise, quantisation,
# flow offset and leak, irregular breathing, expiration-positive flow, N2O in percent
@pytest.mark.parametrize(("name", "period"), [
    ("bedside", 60.0), ("bedside", 120.0), ("bedside", 180.0),
    ("slow_line_60s", 60.0), ("slow_line_60s_sign", 60.0), ("delay_1s", 180.0),
    ("noise_high", 120.0), ("leak_10pct", 60.0), ("offset_+0.03", 180.0),
    ("wave_slow_irregular", 120.0), ("mis_flow_sign", 180.0), ("mis_n2o_percent", 60.0),
    ("mis_flow_l_min", 120.0), ("nan_gap_2s", 180.0),
])
def test_period_of_realistic_recordings(name, period):
    case = make_case(name, period=period)
    est = estimate_period(case.recording)
    assert est.period == period
    # the estimates of these recordings lie within 0.05 % of the forcing period; 0.2 %
    # leaves room for the seed and stays inside the 0.5 % within which the whole
    # second is taken
    assert est.estimate == pytest.approx(period, rel=2e-3)
    assert 0.0 < est.se < 1e-3 * period
    assert est.r2 >= MIN_PERIOD_R2 and est.second_share <= MAX_SECOND_SHARE
    assert est.source.startswith("estimated from the inspired concentration: ")
    assert f"taken as {period:g} s" in est.source or est.estimate == period
    # expiration-positive flow: the negative phases carry the inspired sine
    assert est.inspiration_sign == (-1 if "sign" in name else 1)


def test_simulated_periods_and_their_standard_error():
    s = istlung.load_subject("embolism")
    for p in (60.0, 120.0, 180.0):
        ests = [estimate_period(istlung.simulate(s, Protocol(period=p, noise_f=2e-3),
                                                 seed=k, truth=False)) for k in range(4)]
        for e in ests:
            assert e.period == p
        errors = np.array([e.estimate - p for e in ests])
        se = np.array([e.se for e in ests])
        # the standard error describes the scatter: no error beyond 5 of its SEs (noise
        # alone, so the estimate has no bias a SE would not cover)
        assert np.all(np.abs(errors) < 5.0 * se), (errors, se)


def test_a_period_off_the_whole_second_is_kept():
    rec = istlung.simulate("normal", Protocol(period=61.0 * 1.01), truth=False)
    est = estimate_period(rec)
    # 1 % from 61 s: beyond the 0.5 % within which a whole second is taken
    assert est.period == est.estimate
    assert est.estimate == pytest.approx(61.61, abs=0.05)
    assert "taken as" not in est.source


@pytest.mark.parametrize("amplitudes", [(0.03, 0.03), (0.03, 0.006)])
def test_a_multi_forcing_recording_is_not_taken_for_one_period(amplitudes):
    rec = istlung.simulate("normal", Protocol(period=(60.0, 180.0), amplitude=amplitudes),
                           truth=False)
    rec.meta = {}
    with pytest.raises(IstlungError, match="more than one sine") as info:
        estimate_period(rec)
    msg = str(info.value)
    assert REFUSED in msg and "--period 60 180" in msg
    # both periods are named, fitted together (noise-free: to the 4 digits printed)
    found = [float(v) for v in re.findall(r"about ([\d.]+) s and ([\d.]+) s", msg)[0]]
    assert found == pytest.approx([60.0, 180.0], rel=1e-3)
    for call in (istlung.analyse, istlung.analyse_periods):
        with pytest.raises(IstlungError, match="more than one sine"):
            call(rec)


def test_too_short_a_recording_is_refused():
    case = make_case("len_330_short")       # 330 s at 180 s: less than two periods
    with pytest.raises(IstlungError, match="at least two whole periods") as info:
        estimate_period(case.recording)
    assert REFUSED in str(info.value) and "--period" in str(info.value)
    rec = istlung.simulate("normal", Protocol(period=60.0, duration=30.0), truth=False)
    with pytest.raises(IstlungError, match=REFUSED):
        estimate_period(rec)


def test_a_time_axis_in_milliseconds_is_refused_as_the_analysis_refuses_it():
    case = make_case("mis_time_ms")
    with pytest.raises(IstlungError, match="time column in milliseconds"):
        estimate_period(case.recording)


def test_no_forcing_is_refused():
    case = make_case("no_tracer")
    with pytest.raises(IstlungError, match="explains") as info:
        estimate_period(case.recording)
    assert REFUSED in str(info.value) and "--period" in str(info.value)


def test_too_few_breaths_are_refused():
    rec = istlung.simulate("normal", Protocol(period=60.0), truth=False)
    still = dataclasses.replace(rec, flow_l_s=np.zeros_like(rec.flow_l_s))
    with pytest.raises(IstlungError, match="breaths"):
        estimate_period(still)


def test_check_period_flags_a_period_the_data_disagree_with():
    rec = istlung.simulate("normal", Protocol(period=180.0), truth=False)
    assert check_period(rec, 180.0) is None
    assert check_period(rec, 179.0) is None      # 0.6 %: within the 2 % allowed
    msg = check_period(rec, 60.0)
    assert msg is not None and "60 s disagrees" in msg and "180.00" in msg
    res = istlung.analyse(rec, period=60.0, method="tidal", strict=False)
    assert res.quality == "unreliable"
    assert any(w.startswith("unreliable:") and "disagrees" in w for w in res.warnings)
    # a right period leaves the result alone; the metadata's is the system's own
    assert not any("disagrees" in w for w in istlung.analyse(rec, period=180.0,
                                                             method="tidal").warnings)
    wrong_meta = dataclasses.replace(rec, meta=dict(rec.meta, period=60.0))
    assert istlung.analyse(wrong_meta, method="tidal", strict=False).period_source == \
        "metadata"


@pytest.mark.parametrize("key", ["period", "Period [s]", "period_s", "forcing_period",
                                 "FORCING_PERIOD_S", "forcing period (s)"])
def test_period_spellings_in_csv_metadata(tmp_path, key):
    path = tmp_path / "rec.csv"
    path.write_text(f"# {key}: 60\n# subject: x\ntime,flow,n2o\n0,0.1,0.06\n0.01,0.1,0.06\n"
                    "0.02,0.1,0.06\n")
    rec = read_recording(path)
    assert rec.periods == (60.0,) and rec.meta["subject"] == "x"


def test_period_key_normalisation_keeps_other_keys():
    assert normalise_keys({"sample_period": 0.01}) == {"sample_period": 0.01}
    assert normalise_keys({"period": 60, "period_s": 180}) == {"period": 60, "period_s": 180}
    assert normalise_keys({"a": 1, "Period [s]": 60}) == {"a": 1, "period": 60}


def test_trend_finds_the_period_too():
    from istlung.analysis.trend import analyse_trend

    rec = istlung.simulate("normal", Protocol(period=60.0, duration=360.0), truth=False)
    rec.meta = {}
    df = analyse_trend(rec, method="tidal")
    assert df.attrs["period_s"] == 60.0
    assert df.attrs["period_source"].startswith("estimated from the inspired concentration")
    assert df.attrs["notes"][0].startswith("forcing period 60 s, estimated")
