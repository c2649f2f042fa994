"""The parts of a subject: Lung, Circulation, BreathingPattern."""

from __future__ import annotations

import pickle

import pytest

import istlung
from istlung.errors import IstlungError
from istlung.parameters import BreathingPattern, Circulation, Lung, Subject, standard_body


def test_a_subject_is_its_three_parts():
    s = istlung.load_subject("emphysema")
    assert s.lung == Lung(vd=0.33, va=4.5, tidal_fraction=(0.102, 0.065, 0.833),
                          volume_fraction=(0.196, 0.577, 0.227),
                          perfusion_fraction=(0.889, 0.072, 0.039))
    assert s.circulation == Circulation(cardiac_output=5.0, shunt=0.015)
    assert s.breathing == BreathingPattern(vt=0.54, ti=1.0, rr=22.0, gamma=1.0)
    assert s.lung.n_compartments == 3
    assert s.circulation.qp == pytest.approx(4.985, abs=1e-12)
    assert s.breathing.breath_period == pytest.approx(60.0 / 22.0, abs=1e-12)
    assert s.breathing.te == pytest.approx(s.te, abs=1e-15)


def test_compose_gives_the_same_subject():
    s = istlung.load_subject("embolism")
    back = Subject.compose(s.lung, s.circulation, s.breathing, name=s.name, source=s.source)
    assert back == s
    assert hash(back) == hash(s)
    assert back.to_dict() == s.to_dict()


def test_parts_are_not_fields():
    # to_dict, equality and TOML keys see the flat values only; pickling keeps the parts
    s = istlung.load_subject("normal")
    assert set(s.to_dict()) == {"vd", "va", "vt", "ti", "rr", "gamma", "shunt",
                                "cardiac_output", "tidal_fraction", "volume_fraction",
                                "perfusion_fraction", "body", "name", "source"}
    again = pickle.loads(pickle.dumps(s))
    assert again == s and again.lung == s.lung
    changed = s.replace(vd=0.2)
    assert changed.lung.vd == 0.2 and s.lung.vd == 0.15


def test_default_circulation_has_the_standard_body():
    assert Circulation(cardiac_output=5.0).body == standard_body()
    assert Circulation(cardiac_output=5.0).shunt == 0.0


@pytest.mark.parametrize("make,words", [
    (lambda: Lung(vd=150.0, va=2.5), "vd = 150 L is outside the physiological range "
                                     "0.01–1 L: was it given in mL? (0.15 L)"),
    (lambda: Lung(vd=0.15, va=2.5, tidal_fraction=(0.5, 0.4), volume_fraction=(0.5, 0.5),
                  perfusion_fraction=(0.5, 0.5)), "tidal_fraction"),
    (lambda: Lung(vd=0.15, va=2.5, tidal_fraction=(0.5, 0.5), volume_fraction=(1.0,)),
     "volume_fraction has 1 values but must have 2"),
    (lambda: Circulation(cardiac_output=5.0, shunt=5.0), "must be below cardiac_output"),
    (lambda: Circulation(cardiac_output=5000.0), "was it given in mL/min"),
    (lambda: Circulation(cardiac_output=5.0, body="standard"), "body must be a Body"),
    (lambda: BreathingPattern(vt=0.7, ti=5.0, rr=12.0), "shorter than the breath period"),
    (lambda: BreathingPattern(vt=700.0, ti=2.0, rr=12.0), "was it given in mL"),
    (lambda: BreathingPattern(vt=0.7, ti=2.0, rr=12.0, gamma=-1.0), "gamma"),
])
def test_each_part_validates_itself(make, words):
    with pytest.raises(IstlungError, match=words if "(" not in words else None) as info:
        make()
    assert words in str(info.value)


def test_the_subject_checks_what_ties_the_parts():
    lung = Lung(vd=0.5, va=2.5)
    with pytest.raises(IstlungError, match="vt = 0.4 is invalid: must be greater than vd"):
        Subject.compose(lung, Circulation(cardiac_output=5.0),
                        BreathingPattern(vt=0.4, ti=2.0, rr=12.0))
