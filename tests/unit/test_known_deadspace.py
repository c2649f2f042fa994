"""A known deadspace given to the classic methods (option ``vd``)."""

from __future__ import annotations

import pytest

import istlung
from istlung.errors import IstlungError


@pytest.fixture(scope="module")
def rec():
    return istlung.simulate("normal", truth=False)


@pytest.mark.parametrize("method", ["tidal", "sinusoid"])
def test_known_deadspace_replaces_bohr(rec, method):
    bohr = istlung.analyse(rec, method=method)
    known = istlung.analyse(rec, method=method, vd=0.15)
    assert known.vd == 0.15 and known.vd_se == 0.0
    assert bohr.vd != pytest.approx(0.15, abs=1e-4)  # the Bohr value differs (0.1521 L)
    # the deadspace enters both fits: a different one gives a different ELV and Qp
    assert known.elv != pytest.approx(bohr.elv, rel=1e-4)
    assert known.qp != pytest.approx(bohr.qp, rel=1e-4)
    # and the true deadspace moves the tidal ELV towards the truth (2.5 L)
    if method == "tidal":
        assert abs(known.elv - 2.5) < abs(bohr.elv - 2.5)


@pytest.mark.parametrize("value,words", [
    (0.9, "vd = 0.9 is invalid: must be below the mean tidal volume of the window (0.7 L)"),
    (-1.0, "vd = -1 is invalid: must be a finite number > 0 [L]"),
    ("x", "vd = 'x' is invalid: must be a number [L]"),
])
def test_bad_known_deadspace_is_refused(rec, value, words):
    with pytest.raises(IstlungError) as info:
        istlung.analyse(rec, method="tidal", vd=value)
    assert words in str(info.value)


def test_model_method_does_not_take_a_deadspace(rec):
    with pytest.raises(IstlungError, match="unknown option"):
        istlung.analyse(rec, method="model", vd=0.15)
