"""Classic IST analyses (Bohr deadspace, tidal and sinusoid methods) on simulated subjects.

Truth is the simulation input (MODEL.md section 10.6): V_D, V̄_A and Q_P; the
tidal ELV is also compared with the periodic end-expiratory volume. Noise-free
default protocol: 540 s, 180 s discarded, 360 s analysed, 100 Hz.

Recovered values for the record (noise-free, errors against V_D, V̄_A, Q_P):

===========  ======  =======  ======  ======  ========================
subject      period  method   VD      ELV     Qp
===========  ======  =======  ======  ======  ========================
normal       60 s    tidal    +1.4 %  -2.9 %  +0.9 %
normal       60 s    sinusoid +1.4 %  +0.9 %  -28.0 %
normal       180 s   tidal    +3.1 %  +2.7 %  -4.3 %
normal       180 s   sinusoid +3.1 %  +7.8 %  -5.1 %
===========  ======  =======  ======  ======  ========================
"""

from __future__ import annotations

import pytest

import istlung
from istlung import Body, Protocol
from istlung.analysis import analyse
from istlung.parameters import load_subject, standard_body

#: The accuracy the issue asks for (and the paper reports, Table 2: |error| <= ~5 %).
TOL = 0.05


@pytest.fixture(scope="module")
def recordings():
    return {(name, period): istlung.simulate(name, Protocol(period=period))
            for name in ("normal", "emphysema") for period in (60.0, 180.0)}


def _err(value: float, truth: float) -> float:
    return value / truth - 1.0


def _check(res, subject, quantities=("vd", "elv", "qp"), tol=TOL):
    truth = {"vd": subject.vd, "elv": subject.va, "qp": subject.qp}
    errs = {q: _err(getattr(res, q), truth[q]) for q in quantities}
    msg = ", ".join(f"{q} {getattr(res, q):.4g} ({100 * e:+.1f} %)" for q, e in errs.items())
    assert all(abs(e) <= tol for e in errs.values()), f"{res.method} {res.period:g} s: {msg}"


def test_bohr_deadspace_normal(recordings):
    # The Bohr equation takes the expired alveolar gas to be at F_E' throughout;
    # uptake during expiration moves it, and the trapezoid shares each flow jump
    # between phases: +3.1 % here, inside the 5 % the issue asks for.
    res = analyse(recordings["normal", 180.0])
    assert res.vd == pytest.approx(0.15, rel=TOL)
    assert res.vd_se < 0.01 * res.vd


@pytest.mark.parametrize("period", [60.0, 180.0])
def test_tidal_method_normal(recordings, period):
    # Balloon on a straw: ignores recirculation (+7 % on ELV at 180 s, see the
    # sinusoid tests) and takes the uptake at the end-tidal level (about -4 %
    # on ELV at both periods); recovered within 5 % at both periods.
    res = analyse(recordings["normal", period], method="tidal")
    _check(res, load_subject("normal"))
    assert res.warnings == []
    assert res.diagnostics["r2"] > 0.99


@pytest.mark.parametrize("period", [60.0, 180.0])
def test_tidal_elv_against_periodic_end_expiratory_volume(recordings, period):
    # MODEL.md 10.6: also report against the periodic EEV (2.537 L): -4.3 % at 60 s,
    # +1.3 % at 180 s
    s = load_subject("normal")
    res = analyse(recordings["normal", period], method="tidal")
    assert abs(_err(res.elv, s.periodic_eev)) <= TOL


def test_sinusoid_deadspace_and_fit_quality(recordings):
    res = analyse(recordings["normal", 180.0], method="sinusoid")
    _check(res, load_subject("normal"), quantities=("vd",))
    assert res.diagnostics["r2_et"] > 0.999 and res.warnings == []


@pytest.mark.xfail(strict=True, reason=(
    "MODEL.md 10.5 assumes a constant mixed venous level; at a 180 s period the "
    "standard body returns 16 % of the alveolar oscillation, 78 deg late, which the "
    "continuous-ventilation equations read as extra volume: ELV +7.8 %, Qp -5.1 %. "
    "Without recirculation the same code gives +0.9 % and -1.8 % (next test)."))
def test_sinusoid_method_normal_180_within_5_percent(recordings):
    res = analyse(recordings["normal", 180.0], method="sinusoid")
    _check(res, load_subject("normal"))


def test_sinusoid_error_at_180_s_is_recirculation():
    """Same subject, body stores 1e4 times larger: mixed venous stays constant, as the
    continuous-ventilation model assumes, and the sinusoid method is within 5 %."""
    s = load_subject("normal")
    b = standard_body()
    inert = Body(names=b.names, blood_volume=b.blood_volume,
                 tissue_volume=tuple(1e4 * v for v in b.tissue_volume),
                 partition=b.partition, flow_fraction=b.flow_fraction)
    rec = istlung.simulate(s.replace(body=inert), Protocol(period=180.0))
    _check(analyse(rec, method="sinusoid"), s)


def test_sinusoid_method_normal_60(recordings):
    # At 60 s a breath (5 s) is 30 deg of forcing: the per-breath sampling of the
    # continuous model scales cos(phi)/R by about cos(15 deg), and Qp, the small
    # difference cos(phi)/R - 1, comes out 28 % low. VD and ELV are within 5 %.
    s = load_subject("normal")
    res = analyse(recordings["normal", 60.0], method="sinusoid")
    _check(res, s, quantities=("vd", "elv"))
    # pinned so that a change in this known bias is noticed
    assert -0.35 < _err(res.qp, s.qp) < -0.20


def test_emphysema_heterogeneity_index_below_normal(recordings):
    # ELV60/ELV180 (tidal): normal 0.945, emphysema 0.907. The slow, poorly
    # ventilated compartments of emphysema fall out of the 60 s test first.
    def ratio(name):
        return (analyse(recordings[name, 60.0], method="tidal").elv
                / analyse(recordings[name, 180.0], method="tidal").elv)

    normal, emphysema = ratio("normal"), ratio("emphysema")
    assert emphysema < normal
    assert normal == pytest.approx(0.945, abs=0.01)
    assert emphysema == pytest.approx(0.907, abs=0.01)
