"""Validation of Subject, Body, Protocol and load_subject (docs/model.md §5 and §9)."""

from __future__ import annotations

import math

import pytest

import istlung
from istlung import Body, IstlungError, Protocol, Subject, load_subject, standard_body
from istlung.parameters import _checks as ck

# The normal column of docs/model.md §9, typed here from the spec.
NORMAL = dict(vd=0.15, va=2.5, vt=0.7, ti=2.0, rr=12.0, gamma=1.0, shunt=0.0,
              cardiac_output=5.0)

# Two compartments, so that length and per-entry checks can be exercised.
TWO = dict(NORMAL, tidal_fraction=(0.4, 0.6), volume_fraction=(0.3, 0.7),
           perfusion_fraction=(0.5, 0.5))

NAN = float("nan")
INF = float("inf")


def _raises(fragments, **kwargs):
    """Build a Subject from ``kwargs``; assert IstlungError containing every fragment."""
    with pytest.raises(IstlungError) as info:
        Subject(**kwargs)
    msg = str(info.value)
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in message {msg!r}"
    return msg


# --------------------------------------------------------------------------- Subject


@pytest.mark.parametrize(
    ("changes", "fragments"),
    [
        # t_I must be shorter than T_b = 60/RR (= 5 s at 12 /min); equality is rejected
        (dict(ti=5.0), ["ti = 5 ", "60/rr = 5"]),
        (dict(ti=6.5), ["ti = 6.5 ", "60/rr = 5"]),
        (dict(ti=2.0, rr=30.0), ["ti = 2 ", "60/rr = 2"]),
        # V_T must exceed V_D; equality is rejected
        (dict(vt=0.15), ["vt = 0.15 ", "vd = 0.15"]),
        (dict(vt=0.1), ["vt = 0.1 ", "vd = 0.15"]),
        # shunt must be below cardiac output; equality is rejected
        (dict(shunt=5.0), ["shunt = 5 ", "cardiac_output = 5"]),
        (dict(shunt=7.5), ["shunt = 7.5 ", "cardiac_output = 5"]),
        (dict(shunt=-0.1), ["shunt = -0.1 ", ">= 0"]),
        # volumes must be > 0
        (dict(vd=0.0), ["vd = 0 ", "> 0"]),
        (dict(vd=-0.15), ["vd = -0.15 ", "> 0"]),
        (dict(va=0.0), ["va = 0 ", "> 0"]),
        (dict(va=-2.5), ["va = -2.5 ", "> 0"]),
        (dict(vt=0.0), ["vt = 0 ", "> 0"]),
        (dict(vt=-0.7), ["vt = -0.7 ", "> 0"]),
        # rates must be > 0
        (dict(gamma=0.0), ["gamma = 0 ", "> 0"]),
        (dict(gamma=-1.0), ["gamma = -1 ", "> 0"]),
        (dict(rr=0.0), ["rr = 0 ", "> 0"]),
        (dict(rr=-12.0), ["rr = -12 ", "> 0"]),
        (dict(cardiac_output=0.0), ["cardiac_output = 0 ", "> 0"]),
        (dict(ti=0.0), ["ti = 0 ", "> 0"]),
        # non-finite values
        (dict(vd=NAN), ["vd = nan ", "finite"]),
        (dict(va=INF), ["va = inf ", "finite"]),
        (dict(vt=NAN), ["vt = nan ", "finite"]),
        (dict(ti=INF), ["ti = inf ", "finite"]),
        (dict(rr=NAN), ["rr = nan ", "finite"]),
        (dict(gamma=-INF), ["gamma = -inf ", "finite"]),
        (dict(shunt=NAN), ["shunt = nan ", "finite"]),
        (dict(cardiac_output=INF), ["cardiac_output = inf ", "finite"]),
        # not a number at all
        (dict(va="2.5"), ["va = '2.5' ", "number"]),
        (dict(rr="twelve"), ["rr = 'twelve' ", "number"]),
        (dict(gamma=None), ["gamma = None ", "number"]),
        (dict(vd=True), ["vd = True ", "number"]),
    ],
)
def test_invalid_scalar_is_rejected(changes, fragments):
    msg = _raises(fragments, **dict(NORMAL, **changes))
    # the standard message shape: "name = value is invalid: allowed"
    assert "is invalid:" in msg


@pytest.mark.parametrize(
    ("changes", "fragments"),
    [
        # not summing to 1 within 1e-6
        (dict(tidal_fraction=(0.5, 0.4)), ["tidal_fraction = [0.5, 0.4]", "sum to 1", "0.9"]),
        (dict(volume_fraction=(0.3, 0.700002)), ["volume_fraction = [0.3, 0.700002]",
                                                  "sum to 1", "1e-06"]),
        (dict(perfusion_fraction=(0.5, 0.499998)), ["perfusion_fraction", "sum to 1"]),
        (dict(tidal_fraction=(0.6, 0.6)), ["tidal_fraction", "sum to 1", "1.2"]),
        # a single compartment must also have fraction 1
        (dict(tidal_fraction=(0.9,), volume_fraction=(1.0,), perfusion_fraction=(1.0,)),
         ["tidal_fraction = [0.9]", "sum to 1"]),
        # lengths differ from tidal_fraction (N = 2)
        (dict(volume_fraction=(1.0,)), ["volume_fraction", "1 values", "must have 2"]),
        (dict(perfusion_fraction=(0.2, 0.3, 0.5)), ["perfusion_fraction", "3 values",
                                                      "must have 2"]),
        # negative entry (the pair still sums to 1)
        (dict(perfusion_fraction=(1.5, -0.5)), ["perfusion_fraction[1] = -0.5", ">= 0"]),
        (dict(tidal_fraction=(-0.2, 1.2)), ["tidal_fraction[0] = -0.2", ">= 0"]),
        # zero volume fraction: a compartment needs gas to exist
        (dict(volume_fraction=(0.0, 1.0)), ["volume_fraction[0] = 0", "> 0"]),
        # non-finite and non-numeric entries
        (dict(tidal_fraction=(NAN, 1.0)), ["tidal_fraction[0] = nan", "finite"]),
        (dict(perfusion_fraction=(0.5, INF)), ["perfusion_fraction[1] = inf", "finite"]),
        (dict(volume_fraction=("0.3", 0.7)), ["volume_fraction[0] = '0.3'", "number"]),
        # not a list at all, or empty
        (dict(tidal_fraction="1"), ["tidal_fraction = '1'", "list"]),
        (dict(tidal_fraction=()), ["tidal_fraction", "at least one"]),
    ],
)
def test_invalid_fractions_are_rejected(changes, fragments):
    _raises(fragments, **dict(TWO, **changes))


@pytest.mark.parametrize("offset", [5e-7, -5e-7])
def test_fraction_sum_within_tolerance_is_accepted(offset):
    # docs/model.md §9: fractions must sum to 1 within 1e-6; 5e-7 off is inside
    s = Subject(**dict(TWO, tidal_fraction=(0.4, 0.6 + offset),
                       perfusion_fraction=(0.5 + offset, 0.5)))
    assert s.n_compartments == 2
    assert s.tidal_fraction[1] == pytest.approx(0.6 + offset, abs=1e-15)


def test_just_valid_boundaries_are_accepted():
    # shunt = 0 is allowed (0 <= Q_S), t_I just below T_b, V_T just above V_D
    s = Subject(**dict(NORMAL, ti=4.999, vt=0.1501, shunt=0.0))
    assert s.ti == 4.999 and s.vt == 0.1501 and s.shunt == 0.0
    # integers are accepted and stored as floats
    s = Subject(vd=1, va=3, vt=2, ti=1, rr=10, gamma=1, shunt=0, cardiac_output=5)
    assert isinstance(s.rr, float) and s.rr == 10.0


def test_replace_revalidates():
    s = load_subject("normal")
    with pytest.raises(IstlungError, match="vt"):
        s.replace(vt=0.1)


def test_subject_derived_quantities():
    s = Subject(**dict(NORMAL, shunt=0.5))
    assert s.breath_period == pytest.approx(5.0)
    assert s.te == pytest.approx(3.0)
    assert s.qp == pytest.approx(4.5)


@pytest.mark.parametrize(
    "subject",
    [
        "normal",
        "emphysema",
        "embolism",
        Subject(vd=0.2, va=3.0, vt=0.9, ti=1.2, rr=20.0, gamma=0.4, shunt=0.1,
                cardiac_output=4.0),
    ],
)
def test_periodic_eev(subject):
    s = load_subject(subject)
    # docs/model.md §2: V_A + V_T e / (1 - e), e = exp(-gamma T_E), T_E = 60/RR - t_I
    e = math.exp(-s.gamma * (60.0 / s.rr - s.ti))
    expected = s.va + s.vt * e / (1.0 - e)
    assert s.periodic_eev == pytest.approx(expected, rel=1e-12)
    assert s.periodic_eev > s.va


def test_periodic_eev_known_number():
    # normal: T_E = 3 s, gamma = 1/s -> 2.5 + 0.7 e^-3 / (1 - e^-3)
    assert load_subject("normal").periodic_eev == pytest.approx(2.5366770, rel=1e-7)


# --------------------------------------------------------------------------- Body


BODY2 = dict(names=("a", "b"), blood_volume=(1.0, 2.0), tissue_volume=(3.0, 4.0),
             partition=(1.0, 2.0), flow_fraction=(0.25, 0.75))


@pytest.mark.parametrize(
    ("changes", "fragments"),
    [
        (dict(blood_volume=(-1.0, 2.0)), ["body.blood_volume[0] = -1", ">= 0"]),
        (dict(tissue_volume=(3.0, NAN)), ["body.tissue_volume[1] = nan", "finite"]),
        (dict(partition=(0.0, 2.0)), ["body.partition[0] = 0", "> 0"]),
        (dict(flow_fraction=(0.3, 0.3)), ["body.flow_fraction", "sum to 1"]),
        (dict(flow_fraction=(1.0,)), ["body.flow_fraction", "1 values", "must have 2"]),
        (dict(blood_volume=(0.0, 2.0), tissue_volume=(0.0, 4.0)), ["> 0"]),
    ],
)
def test_invalid_body_is_rejected(changes, fragments):
    with pytest.raises(IstlungError) as info:
        Body(**dict(BODY2, **changes))
    for frag in fragments:
        assert frag in str(info.value)


def test_body_without_compartments_is_rejected():
    with pytest.raises(IstlungError, match="at least one"):
        Body(names=(), blood_volume=(), tissue_volume=(), partition=(), flow_fraction=())


def test_body_effective_volume():
    b = Body(**BODY2)
    # V*_k = V_b,k + kappa_k V_t,k
    assert list(b.effective_volume) == pytest.approx([1.0 + 1.0 * 3.0, 2.0 + 2.0 * 4.0])


def test_subject_rejects_non_body():
    with pytest.raises(IstlungError, match="Body"):
        Subject(**NORMAL, body={"names": ["x"]})


# --------------------------------------------------------------------------- Protocol


@pytest.mark.parametrize(
    ("changes", "fragments"),
    [
        (dict(amplitude=0.07), ["amplitude = 0.07 ", "0.06"]),
        (dict(mean=0.02, amplitude=0.03), ["amplitude = 0.03 ", "0.02"]),
        (dict(amplitude=-0.01), ["amplitude = -0.01 "]),
        (dict(mean=0.6, amplitude=0.5), ["amplitude = 0.5 ", "exceed 1"]),
        (dict(mean=1.5), ["mean = 1.5 ", "0–1", "percent? (0.015)"]),
        (dict(noise_f=-0.001), ["noise_f = -0.001 ", ">= 0"]),
        (dict(noise_flow=-0.1), ["noise_flow = -0.1 ", ">= 0"]),
        (dict(noise_f=NAN), ["noise_f = nan ", "finite"]),
        (dict(initial="warm"), ["initial = 'warm' ", "equilibrated", "washin"]),
        (dict(initial="Equilibrated"), ["initial = 'Equilibrated' "]),
        (dict(fs=0.5), ["fs = 0.5 ", "[1, 10000]"]),
        (dict(fs=20000.0), ["fs = 20000 ", "[1, 10000]"]),
        (dict(fs=0.0), ["fs = 0 ", "[1, 10000]"]),
        (dict(fs=INF), ["fs = inf ", "finite"]),
        (dict(vt_cv=0.31), ["vt_cv = 0.31 ", "[0, 0.3]"]),
        (dict(vt_cv=-0.1), ["vt_cv = -0.1 ", "[0, 0.3]"]),
        (dict(period=0.0), ["period = 0 ", "> 0"]),
        (dict(period=NAN), ["period = nan ", "finite"]),
        (dict(duration=-1.0), ["duration = -1 ", "> 0"]),
        (dict(duration="60"), ["duration = '60' ", "number"]),
        (dict(max_step=1.0), ["max_step = 1 "]),
        (dict(delay=-0.5), ["delay = -0.5 "]),
        (dict(response_time=11.0), ["response_time = 11 "]),
        (dict(ostwald=0.0), ["ostwald = 0 ", "> 0"]),
        (dict(duration=1e6, fs=100.0), ["duration", "5e7"]),
    ],
)
def test_invalid_protocol_is_rejected(changes, fragments):
    with pytest.raises(IstlungError) as info:
        Protocol(**changes)
    msg = str(info.value)
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in message {msg!r}"


def test_protocol_boundaries_are_accepted():
    p = Protocol(amplitude=0.06, mean=0.06, vt_cv=0.3, fs=1.0, noise_f=0.0, initial="washin")
    assert p.amplitude == p.mean == 0.06 and p.vt_cv == 0.3
    assert Protocol(fs=10000.0, duration=1.0).fs == 10000.0


def test_protocol_defaults_follow_model_md():
    # docs/model.md §6 and §7: F_I mean 0.06, amplitude 0.03, fs 100 Hz, equilibrated
    p = Protocol()
    assert (p.mean, p.amplitude, p.fs, p.initial) == (0.06, 0.03, 100.0, "equilibrated")
    assert p.ostwald == 0.47
    assert not p.has_artefacts
    assert Protocol(duration=20.0, fs=100.0).n_samples == 2001


def test_protocol_replace_revalidates():
    with pytest.raises(IstlungError, match="vt_cv"):
        Protocol().replace(vt_cv=0.5)


# --------------------------------------------------------------------------- built-ins

# docs/model.md §9 (paper Table 1), typed from the spec.
TABLE1 = {
    "normal": dict(vd=0.15, va=2.5, vt=0.7, ti=2.0, rr=12.0, gamma=1.0, shunt=0.0,
                   cardiac_output=5.0, tidal_fraction=[1.0], volume_fraction=[1.0],
                   perfusion_fraction=[1.0]),
    "emphysema": dict(vd=0.33, va=4.5, vt=0.54, ti=1.0, rr=22.0, gamma=1.0, shunt=0.015,
                      cardiac_output=5.0, tidal_fraction=[0.102, 0.065, 0.833],
                      volume_fraction=[0.196, 0.577, 0.227],
                      perfusion_fraction=[0.889, 0.072, 0.039]),
    "embolism": dict(vd=0.157, va=2.813, vt=0.46, ti=0.75, rr=29.0, gamma=1.0, shunt=0.74,
                     cardiac_output=3.7, tidal_fraction=[0.334, 0.666],
                     volume_fraction=[0.333, 0.667], perfusion_fraction=[0.507, 0.493]),
}

# docs/model.md §5: (V_b, V_t, kappa, q) of the standard 70 kg man.
STANDARD_BODY = [
    (0.15, 1.4, 1.1, 0.14),
    (2.0, 4.6, 1.0, 0.61),
    (1.2, 33.0, 1.2, 0.18),
    (0.4, 14.5, 2.3, 0.055),
    (0.25, 12.0, 1.0, 0.015),
]


@pytest.mark.parametrize("name", sorted(TABLE1))
def test_builtin_subject_has_table1_values(name):
    s = load_subject(name)
    assert isinstance(s, Subject)
    assert s.name == name
    for key, value in TABLE1[name].items():
        got = getattr(s, key)
        if isinstance(value, list):
            assert list(got) == pytest.approx(value, abs=1e-12), key
        else:
            assert got == pytest.approx(value, abs=1e-12), key
    assert isinstance(s.source, str) and s.source.strip()
    assert s.body == standard_body()


@pytest.mark.parametrize("name", ["Normal", " emphysema ", "EMBOLISM"])
def test_builtin_name_is_case_and_space_insensitive(name):
    assert load_subject(name).name == name.strip().lower()


def test_standard_body_has_model_md_values():
    b = standard_body()
    assert len(b.names) == 5
    assert b.names[0] == "brain"
    assert list(b.blood_volume) == pytest.approx([r[0] for r in STANDARD_BODY], abs=1e-12)
    assert list(b.tissue_volume) == pytest.approx([r[1] for r in STANDARD_BODY], abs=1e-12)
    assert list(b.partition) == pytest.approx([r[2] for r in STANDARD_BODY], abs=1e-12)
    assert list(b.flow_fraction) == pytest.approx([r[3] for r in STANDARD_BODY], abs=1e-12)
    # docs/model.md §5: blood volumes apportion 4 L of a 5 L blood volume
    assert sum(b.blood_volume) == pytest.approx(4.0)
    assert b.source.strip()


def test_unknown_subject_lists_builtins():
    with pytest.raises(IstlungError) as info:
        load_subject("asthma")
    msg = str(info.value)
    assert "'asthma'" in msg
    for name in ("normal", "emphysema", "embolism"):
        assert name in msg


def test_load_subject_returns_subject_unchanged():
    s = Subject(**NORMAL)
    assert load_subject(s) is s


def test_package_exports():
    assert istlung.IstlungError is IstlungError
    assert issubclass(IstlungError, ValueError)


# --------------------------------------------------------------------------- TOML

NORMAL_TOML = """\
vd = 0.15
va = 2.5
vt = 0.7
ti = 2.0
rr = 12
gamma = 1.0
shunt = 0.0
cardiac_output = 5.0
tidal_fraction = [1.0]
volume_fraction = [1.0]
perfusion_fraction = [1.0]
"""


def _write(tmp_path, text, name="subject.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_toml_round_trips_to_builtin_normal(tmp_path):
    builtin = load_subject("normal")
    path = _write(tmp_path, NORMAL_TOML + f'name = "normal"\nsource = "{builtin.source}"\n')
    s = load_subject(path)
    assert s == builtin
    # str path works too
    assert load_subject(str(path)) == builtin


def test_toml_default_name_and_source(tmp_path):
    path = _write(tmp_path, NORMAL_TOML, name="patient7.toml")
    s = load_subject(path)
    assert s.name == "patient7"
    assert str(path) in s.source
    assert s == load_subject("normal").replace(name=s.name, source=s.source)


def test_toml_fractions_default_to_one_compartment(tmp_path):
    text = "\n".join(line for line in NORMAL_TOML.splitlines() if "fraction" not in line)
    s = load_subject(_write(tmp_path, text + "\n"))
    assert s.n_compartments == 1
    assert s.tidal_fraction == s.volume_fraction == s.perfusion_fraction == (1.0,)


def test_toml_with_body_table(tmp_path):
    text = NORMAL_TOML + """
[body]
names = ["core", "periphery"]
blood_volume = [3.0, 1.0]
tissue_volume = [10.0, 40.0]
partition = [1.0, 1.5]
flow_fraction = [0.8, 0.2]
"""
    s = load_subject(_write(tmp_path, text))
    assert s.body.names == ("core", "periphery")
    assert s.body.blood_volume == (3.0, 1.0)
    assert s.body.tissue_volume == (10.0, 40.0)
    assert s.body.partition == (1.0, 1.5)
    assert s.body.flow_fraction == (0.8, 0.2)
    assert list(s.body.effective_volume) == pytest.approx([13.0, 61.0])
    assert s.body != standard_body()


def test_toml_body_without_names_gets_default_names(tmp_path):
    text = NORMAL_TOML + """
[body]
blood_volume = [4.0]
tissue_volume = [50.0]
partition = [1.0]
flow_fraction = [1.0]
"""
    s = load_subject(_write(tmp_path, text))
    assert len(s.body.names) == 1


def test_toml_multicompartment(tmp_path):
    text = NORMAL_TOML.replace("[1.0]\nvolume_fraction = [1.0]\nperfusion_fraction = [1.0]",
                               "[0.4, 0.6]\nvolume_fraction = [0.3, 0.7]\n"
                               "perfusion_fraction = [0.5, 0.5]")
    s = load_subject(_write(tmp_path, text))
    assert s.tidal_fraction == (0.4, 0.6)
    assert s.volume_fraction == (0.3, 0.7)


def test_malformed_toml(tmp_path):
    path = _write(tmp_path, "vd = 0.15\nva = = 2.5\n[unclosed\n")
    with pytest.raises(IstlungError, match="TOML"):
        load_subject(path)


def test_toml_not_utf8(tmp_path):
    path = tmp_path / "bin.toml"
    path.write_bytes(b"\xff\xfe\x00garbage\x80")
    with pytest.raises(IstlungError, match="TOML"):
        load_subject(path)


def test_toml_unknown_top_level_key(tmp_path):
    path = _write(tmp_path, NORMAL_TOML + "tidal_volume = 0.7\n")
    with pytest.raises(IstlungError) as info:
        load_subject(path)
    assert "'tidal_volume'" in str(info.value)
    # the allowed keys are listed
    assert "cardiac_output" in str(info.value)


def test_toml_unknown_body_key(tmp_path):
    text = NORMAL_TOML + """
[body]
blood_volume = [4.0]
tissue_volume = [50.0]
partition = [1.0]
flow_fraction = [1.0]
kappa = [1.0]
"""
    with pytest.raises(IstlungError) as info:
        load_subject(_write(tmp_path, text))
    assert "kappa" in str(info.value)


def test_toml_body_not_a_table(tmp_path):
    with pytest.raises(IstlungError, match="body"):
        load_subject(_write(tmp_path, NORMAL_TOML + "body = 3\n"))


@pytest.mark.parametrize("key", ["vd", "gamma", "cardiac_output", "shunt"])
def test_toml_missing_required_key(tmp_path, key):
    text = "\n".join(line for line in NORMAL_TOML.splitlines()
                     if not line.startswith(f"{key} ")) + "\n"
    with pytest.raises(IstlungError) as info:
        load_subject(_write(tmp_path, text))
    assert f"'{key}'" in str(info.value)
    assert "missing" in str(info.value)


def test_toml_missing_body_key(tmp_path):
    text = NORMAL_TOML + """
[body]
blood_volume = [4.0]
tissue_volume = [50.0]
flow_fraction = [1.0]
"""
    with pytest.raises(IstlungError) as info:
        load_subject(_write(tmp_path, text))
    assert "partition" in str(info.value)


def test_toml_invalid_value(tmp_path):
    path = _write(tmp_path, NORMAL_TOML.replace("vt = 0.7", "vt = 0.1"))
    with pytest.raises(IstlungError) as info:
        load_subject(path)
    assert "vt = 0.1 " in str(info.value)
    assert "vd = 0.15" in str(info.value)


def test_toml_invalid_type(tmp_path):
    path = _write(tmp_path, NORMAL_TOML.replace("va = 2.5", 'va = "2.5"'))
    with pytest.raises(IstlungError, match="va = '2.5'"):
        load_subject(path)


def test_toml_path_that_does_not_exist(tmp_path):
    path = tmp_path / "missing.toml"
    with pytest.raises(IstlungError) as info:
        load_subject(path)
    assert "missing.toml" in str(info.value)
    assert "does not exist" in str(info.value)


# --------------------------------------------------------------------------- physiological ranges


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        # the brief's example, in the full message shape: value, range, likely unit
        (dict(vt=700.0), "vt = 700 L is outside the physiological range 0.04–5 L: was it "
                         "given in mL? (0.7 L)"),
        (dict(vd=150.0), "vd = 150 L is outside the physiological range 0.01–1 L: was it "
                         "given in mL? (0.15 L)"),
        (dict(va=2500.0), "va = 2500 L is outside the physiological range 0.1–15 L: was it "
                          "given in mL? (2.5 L)"),
        (dict(ti=2000.0), "ti = 2000 s is outside the physiological range 0.05–10 s: was it "
                          "given in ms? (2 s)"),
        (dict(rr=0.2), "rr = 0.2 breaths/min is outside the physiological range 1–120 "
                       "breaths/min: was it given in breaths/s? (12 breaths/min)"),
        (dict(gamma=60.0), "gamma = 60 1/s is outside the physiological range 0.05–20 1/s: "
                           "was it given in 1/min? (1 1/s)"),
        (dict(cardiac_output=5000.0), "cardiac_output = 5000 L/min is outside the "
                                      "physiological range 0.1–40 L/min: was it given in "
                                      "mL/min? (5 L/min)"),
        (dict(cardiac_output=0.08), "cardiac_output = 0.08 L/min is outside the "
                                    "physiological range 0.1–40 L/min: was it given in L/s? "
                                    "(4.8 L/min)"),
        (dict(shunt=500.0), "shunt = 500 L/min is outside the physiological range 0–40 "
                            "L/min: was it given in mL/min? (0.5 L/min)"),
        # no unit explains it: the range alone
        (dict(vd=0.001), "vd = 0.001 L is outside the physiological range 0.01–1 L"),
        (dict(rr=500.0), "rr = 500 breaths/min is outside the physiological range 1–120 "
                         "breaths/min"),
    ],
)
def test_values_far_outside_physiology_name_the_unit_mistake(changes, message):
    with pytest.raises(IstlungError) as info:
        Subject(**dict(NORMAL, **changes))
    assert str(info.value) == message


def test_tidal_volume_in_ml_is_refused_before_the_cross_checks():
    # all volumes in mL: the first one checked is named, not "vt must exceed vd"
    with pytest.raises(IstlungError, match=r"vd = 150 L .* mL\? \(0.15 L\)"):
        Subject(**dict(NORMAL, vd=150.0, va=2500.0, vt=700.0))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (dict(mean=6.0, amplitude=3.0), "mean = 6 is outside the range of a fraction 0–1: "
                                        "was it given in percent? (0.06)"),
        (dict(amplitude=3.0), "amplitude = 3 is outside the range of a fraction 0–1: was it "
                              "given in percent? (0.03)"),
        (dict(period=3.0), "period = 3 s is outside the plausible range 10–3600 s: was it "
                           "given in minutes? (180 s)"),
        (dict(period=180000.0), "period = 180000 s is outside the plausible range 10–3600 "
                                "s: was it given in ms? (180 s)"),
        (dict(noise_f=0.5), "noise_f = 0.5 is outside the plausible range of a fraction "
                            "0–0.1: was it given in percent? (0.005)"),
        (dict(delay=300.0), "delay = 300 s is outside the plausible range 0–10 s: was it "
                            "given in ms? (0.3 s)"),
        (dict(noise_flow=5.0), "noise_flow = 5 L/s is outside the plausible range 0–1 L/s: "
                               "was it given in mL/s? (0.005 L/s)"),
    ],
)
def test_protocol_unit_mistakes_are_named(changes, message):
    with pytest.raises(IstlungError) as info:
        Protocol(**changes)
    assert str(info.value) == message


def test_range_edges_are_accepted():
    from istlung.parameters.subject import RANGES

    # every range edge is accepted (inclusive bounds), one parameter at a time
    for name in ("vd", "va", "vt", "gamma", "cardiac_output"):
        lo, hi, *_ = RANGES[name]
        base = dict(NORMAL, vd=0.01, vt=0.7, shunt=0.0)
        for v in (lo, hi):
            if name == "vt" and v <= base["vd"]:
                continue
            if name == "vd" and v >= base["vt"]:
                base["vt"] = 5.0
            Subject(**dict(base, **{name: v}))
    Subject(**dict(NORMAL, rr=1.0, ti=10.0))
    Subject(**dict(NORMAL, rr=120.0, ti=0.05))
    Protocol(period=10.0, duration=20.0)
    Protocol(period=3600.0, noise_f=0.1, noise_flow=1.0, delay=10.0, response_time=10.0)


def test_toml_subject_gets_the_same_ranges(tmp_path):
    path = _write(tmp_path, NORMAL_TOML.replace("vt = 0.7", "vt = 700"))
    with pytest.raises(IstlungError, match=r"vt = 700 L .* was it given in mL\? \(0.7 L\)"):
        load_subject(path)


def test_study_samplers_stay_inside_the_ranges():
    """The studies' virtual subjects are never refused for being unphysiological.

    Morris and regression draw uniformly from MORRIS_RANGES; the heterogeneity
    populations scale every scalar of a built-in subject by 1 + jitter e with
    |e| <= TRUNCATION and jitter at most 0.45 (its check); the synthetic pigs
    are built by datasets.animal."""
    from istlung import datasets
    from istlung.parameters import MORRIS_RANGES, SUBJECTS
    from istlung.parameters import populations as pop
    from istlung.parameters import protocol as pr
    from istlung.parameters import subject as sj
    from istlung.studies import heterogeneity

    for name, (lo, hi) in MORRIS_RANGES.items():
        rlo, rhi = (pr.RANGES if name == "period" else sj.RANGES)[name][:2]
        assert rlo <= lo <= hi <= rhi, name
    extremes = (1.0 - 0.45 * pop.TRUNCATION, 1.0 + 0.45 * pop.TRUNCATION)
    for subject in SUBJECTS.values():
        for name in pop.SCALARS:
            rlo, rhi = sj.RANGES[name][:2]
            for f in extremes:
                assert rlo <= subject[name] * f <= rhi, (name, subject[name], f)
    # the jitter bound the extremes above assume
    with pytest.raises(IstlungError, match="jitter"):
        heterogeneity.heterogeneity_study(per_group=2, jitter=0.46)
    for i in range(20):  # 2024: the seed of the shipped dataset
        a = datasets.animal(i, 2024)
        for g in datasets.GROUPS:
            p = dict(a[g])
            body = p.pop("body")
            Subject(**p, body=Body(**body))
    for k, v in datasets.PROTOCOL.items():
        if k in pr.RANGES:
            assert pr.RANGES[k][0] <= v <= pr.RANGES[k][1], k


@pytest.mark.parametrize(("call", "message"), [
    (lambda: ck.count("trajectories", 1, 2), "trajectories = 1 is invalid: must be >= 2"),
    (lambda: ck.count("seed", 1.5, 0), "seed = 1.5 is invalid: must be a whole number >= 0"),
    (lambda: ck.count("samples", True), "samples = True is invalid: must be a whole number >= 1"),
    (lambda: ck.bounded("noise", 0.6, 0.0, 0.5),
     r"noise = 0.6 is invalid: must be a finite number in \[0, 0.5\]"),
    (lambda: ck.bounded("discard", "x"), "discard = 'x' is invalid: must be a number"),
])
def test_study_validators_name_what_is_wrong(call, message):
    with pytest.raises(IstlungError, match=message):
        call()


def test_study_validators_return_the_converted_value():
    assert ck.count("samples", 3.0) == 3 and type(ck.count("samples", 3.0)) is int
    assert ck.bounded("window", "360", 1e-9) == 360.0
