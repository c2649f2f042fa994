"""The sinusoid method with the per-breath lung model (lung_model="per_breath")."""

from __future__ import annotations

import pytest

import istlung
from istlung.analysis.sinusoid import sinusoid_fit
from istlung.errors import IstlungError


@pytest.fixture(scope="module")
def recordings():
    return {(n, p): istlung.simulate(n, istlung.Protocol(period=p), truth=False)
            for n in ("normal", "emphysema") for p in (60.0, 180.0)}


def _fit(rec, **kw):
    return istlung.analyse(rec, method="sinusoid", lung_model="per_breath", **kw)


def test_homogeneous_lung_ratios_are_one(recordings):
    # one compartment cannot depend on the forcing period: both ratios within the 5 %
    # asked of every classic method (measured 1.008 and 1.015; the continuous formulas
    # give Qp60/Qp180 = 0.74 because they sample the sine once per breath)
    r = {p: _fit(recordings["normal", p]) for p in (60.0, 180.0)}
    assert r[60.0].elv / r[180.0].elv == pytest.approx(1.0, abs=0.05)
    assert r[60.0].qp / r[180.0].qp == pytest.approx(1.0, abs=0.05)
    continuous = {p: istlung.analyse(recordings["normal", p], method="sinusoid",
                                     lung_model="continuous") for p in (60.0, 180.0)}
    assert continuous[60.0].qp / continuous[180.0].qp < 0.8  # the bias this model removes


def test_per_breath_is_the_default_and_inspired_time_selects_the_continuous_model(recordings):
    rec = recordings["normal", 60.0]
    default = istlung.analyse(rec, method="sinusoid")
    assert default.diagnostics["lung_model"] == "per_breath"
    assert default.qp == _fit(rec).qp
    timed = istlung.analyse(rec, method="sinusoid", inspired_time="mid_breath")
    assert timed.diagnostics["lung_model"] == "continuous"
    with pytest.raises(IstlungError, match="inspired_time applies to lung_model='continuous'"):
        _fit(rec, inspired_time="mid_breath")


@pytest.mark.parametrize("period", [60.0, 180.0])
def test_normal_subject_within_5_percent(recordings, period):
    # the accuracy asked of the classic methods (the paper's ~5 %): the per-breath model
    # is the tidal method's balloon on a straw, with its known ELV bias of -3.8 % at 180 s
    res = _fit(recordings["normal", period])
    s = istlung.load_subject("normal")
    assert res.elv == pytest.approx(s.va, rel=0.05)
    assert res.qp == pytest.approx(s.qp, rel=0.05)
    assert res.diagnostics["lung_model"] == "per_breath"
    assert 0 < res.elv_se < 0.05 and 0 < res.qp_se < 0.2


def test_emphysema_ratio_follows_the_tidal_method(recordings):
    # same lung model as the tidal method, so the heterogeneity index agrees with it
    # (tidal 0.962 and 1.584, per-breath sinusoid 0.960 and 1.582): within 1 %
    per = {p: _fit(recordings["emphysema", p]) for p in (60.0, 180.0)}
    tidal = {p: istlung.analyse(recordings["emphysema", p], method="tidal")
             for p in (60.0, 180.0)}
    assert per[60.0].qp / per[180.0].qp == pytest.approx(tidal[60.0].qp / tidal[180.0].qp,
                                                          rel=0.01)
    assert per[60.0].elv / per[180.0].elv == pytest.approx(
        tidal[60.0].elv / tidal[180.0].elv, rel=0.01)


def test_bad_lung_model_is_refused(recordings):
    with pytest.raises(IstlungError, match="lung_model = 'tidal' is invalid"):
        istlung.analyse(recordings["normal", 180.0], method="sinusoid", lung_model="tidal")
    table = istlung.analyse(recordings["normal", 180.0], method="sinusoid").breaths
    with pytest.raises(IstlungError, match="fresh-gas integral"):
        sinusoid_fit(table, 180.0, 0.15, lung_model="per_breath")
