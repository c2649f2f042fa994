"""Classic IST analyses (Bohr deadspace, tidal and sinusoid methods) on simulated subjects.

Truth is the simulation input (docs/model.md §10.8): V_D, V̄_A and Q_P; the
tidal ELV is also compared with the periodic end-expiratory volume. Noise-free
default protocol: 540 s, 180 s discarded, 360 s analysed, 100 Hz.

Recovered values for the record (noise-free, errors against V_D, V̄_A, Q_P),
with the venous recirculation of the standard body corrected
(``recirculation="standard"``, the default) and ignored (``"none"``, the
classic methods); the sinusoid method with its default per-breath lung model
(``pb``) and the published continuous-ventilation one (``cont.``):

===========  ======  ==============  ========  ======  =======  ========
subject      period  method          recirc.   VD      ELV      Qp
===========  ======  ==============  ========  ======  =======  ========
normal       60 s    tidal           standard  -0.3 %  -2.9 %   +3.2 %
normal       60 s    tidal           none      -0.3 %  -2.0 %   +2.7 %
normal       60 s    sinusoid pb     standard  -0.3 %  -3.0 %   +4.4 %
normal       60 s    sinusoid pb     none      -0.3 %  -2.1 %   +3.9 %
normal       60 s    sinusoid cont.  standard  -0.3 %  +1.3 %   -27.0 %
normal       60 s    sinusoid cont.  none      -0.3 %  +1.7 %   -27.1 %
normal       180 s   tidal           standard  +1.4 %  -3.8 %   +1.7 %
normal       180 s   tidal           none      +1.4 %  +3.6 %   -1.9 %
normal       180 s   sinusoid pb     standard  +1.4 %  -3.8 %   +2.8 %
normal       180 s   sinusoid pb     none      +1.4 %  +3.8 %   -0.9 %
normal       180 s   sinusoid cont.  standard  +1.4 %  +1.9 %   -1.2 %
normal       180 s   sinusoid cont.  none      +1.4 %  +8.8 %   -4.5 %
===========  ======  ==============  ========  ======  =======  ========
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import istlung
from istlung import Body, Protocol
from istlung.analysis import analyse
from istlung.parameters import load_subject, standard_body

#: The accuracy required (and the paper reports, Table 2: |error| <= ~5 %).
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
    # between phases: +3.1 % here, inside the required 5 %.
    res = analyse(recordings["normal", 180.0])
    assert res.vd == pytest.approx(0.15, rel=TOL)
    assert res.vd_se < 0.01 * res.vd


@pytest.mark.parametrize("recirculation", ["standard", "none"])
@pytest.mark.parametrize("period", [60.0, 180.0])
def test_tidal_method_normal(recordings, period, recirculation):
    # Balloon on a straw: takes the uptake at the end-tidal level (about -4 % on
    # ELV at both periods). Ignoring recirculation adds about +7 % on ELV at 180 s
    # (less at 60 s), which happens to offset that bias; either way within 5 %.
    res = analyse(recordings["normal", period], method="tidal", recirculation=recirculation)
    _check(res, load_subject("normal"))
    assert res.warnings == []
    assert res.diagnostics["r2"] > 0.99
    assert res.diagnostics["recirculation"] == recirculation


@pytest.mark.parametrize(("recirculation", "tol"), [("none", TOL), ("standard", 0.06)])
@pytest.mark.parametrize("period", [60.0, 180.0])
def test_tidal_elv_against_periodic_end_expiratory_volume(recordings, period, recirculation,
                                                          tol):
    # Also reported against the periodic EEV (2.537 L, 1.5 % above
    # V̄_A). Without the correction: -4.3 % at 60 s, +1.3 % at 180 s. With it the
    # -4 % bias of the method against V̄_A is left alone at both periods, hence
    # -5.2 % and -5.7 % against the EEV: 6 % bounds it.
    s = load_subject("normal")
    res = analyse(recordings["normal", period], method="tidal", recirculation=recirculation)
    assert abs(_err(res.elv, s.periodic_eev)) <= tol


def test_sinusoid_deadspace_and_fit_quality(recordings):
    res = analyse(recordings["normal", 180.0], method="sinusoid")
    _check(res, load_subject("normal"), quantities=("vd",))
    assert res.diagnostics["r2_et"] > 0.999 and res.warnings == []


@pytest.mark.parametrize("lung_model", [None, "continuous"])
def test_sinusoid_method_normal_180_within_5_percent(recordings, lung_model):
    # At a 180 s period the standard body returns 16 % of the alveolar oscillation,
    # 78 deg late; corrected for it, ELV -3.8 %, Qp +2.8 % (default, per-breath lung
    # model) and ELV +1.9 %, Qp -1.2 % (the published continuous model).
    kw = {} if lung_model is None else {"lung_model": lung_model}
    res = analyse(recordings["normal", 180.0], method="sinusoid", **kw)
    assert res.diagnostics["recirculation"] == "standard"
    assert res.diagnostics["lung_model"] == (lung_model or "per_breath")
    _check(res, load_subject("normal"))
    # the transfer function at the recovered Qp (4.9 L/min), a few fits to converge
    assert res.diagnostics["h_abs"] == pytest.approx(0.16, abs=0.005)
    assert res.diagnostics["h_phase_deg"] == pytest.approx(-78.0, abs=1.0)
    assert 2 <= res.diagnostics["recirculation_iterations"] <= 10


def test_sinusoid_method_normal_180_without_correction_is_off(recordings):
    # The classic equations assume a constant mixed venous level and read the
    # returning tracer as extra volume: ELV +8.8 % (outside 5 %), Qp -4.5 %.
    res = analyse(recordings["normal", 180.0], method="sinusoid", recirculation="none",
                  lung_model="continuous")
    assert _err(res.elv, 2.5) > TOL
    assert res.diagnostics["h_abs"] == 0.0


def _inert_body() -> Body:
    b = standard_body()
    return Body(names=b.names, blood_volume=b.blood_volume,
                tissue_volume=tuple(1e4 * v for v in b.tissue_volume),
                partition=b.partition, flow_fraction=b.flow_fraction)


def test_sinusoid_error_at_180_s_is_recirculation():
    """Same subject, body stores 1e4 times larger: mixed venous stays constant, as the
    classic continuous-ventilation model assumes, and the uncorrected sinusoid
    method is within 5 %; so is the corrected one told about this body, while the
    standard body's correction (16 % returned, not the 0.002 % of this body) would
    now be wrong."""
    s = load_subject("normal")
    inert = _inert_body()
    rec = istlung.simulate(s.replace(body=inert), Protocol(period=180.0))
    cont = {"lung_model": "continuous"}
    _check(analyse(rec, method="sinusoid", recirculation="none", **cont), s)
    told = analyse(rec, method="sinusoid", body=inert, **cont)
    _check(told, s)
    assert told.diagnostics["h_abs"] < 1e-3
    wrong = analyse(rec, method="sinusoid", **cont)
    assert _err(wrong.elv, s.va) < -TOL  # over-corrected by about 7 %


def test_sinusoid_method_normal_60(recordings):
    # At 60 s a breath (5 s) is 30 deg of forcing: the per-breath sampling of the
    # continuous model scales cos(phi)/R by about cos(15 deg), and Qp, the small
    # difference cos(phi)/R - 1, comes out 28 % low. VD and ELV are within 5 %.
    s = load_subject("normal")
    res = analyse(recordings["normal", 60.0], method="sinusoid", lung_model="continuous")
    _check(res, s, quantities=("vd", "elv"))
    # pinned so that a change in this known bias is noticed
    assert -0.35 < _err(res.qp, s.qp) < -0.20


@pytest.mark.parametrize(("recirculation", "expect_normal", "expect_emphysema"),
                         [("none", 0.945, 0.907), ("standard", 1.005, 0.962)])
def test_emphysema_heterogeneity_index_below_normal(recordings, recirculation, expect_normal,
                                                    expect_emphysema):
    # ELV60/ELV180 (tidal). The slow, poorly ventilated compartments of emphysema
    # fall out of the 60 s test first. Without the correction the homogeneous lung
    # reads 0.945, because recirculation inflates ELV at 180 s more than at 60 s;
    # corrected, it reads 1 (within 1 %: the remaining per-period differences of the
    # method) and the emphysema index stays 4 % below it.
    def ratio(name):
        return (analyse(recordings[name, 60.0], method="tidal",
                        recirculation=recirculation).elv
                / analyse(recordings[name, 180.0], method="tidal",
                          recirculation=recirculation).elv)

    normal, emphysema = ratio("normal"), ratio("emphysema")
    assert emphysema < normal - 0.03
    assert normal == pytest.approx(expect_normal, abs=0.01)
    assert emphysema == pytest.approx(expect_emphysema, abs=0.01)
    if recirculation == "standard":
        assert normal == pytest.approx(1.0, abs=0.01)


# ------------------------------------------------------------------ heterogeneity indices


@pytest.mark.parametrize("method", ["tidal", "sinusoid"])
def test_homogeneous_lung_qp_ratio_is_one_with_standard_recirculation(recordings, method):
    # One compartment: Qp cannot depend on the forcing period, so Qp60/Qp180 and
    # ELV60/ELV180 must be 1; 5 % is the bound asked of every classic method.
    r = {p: analyse(recordings["normal", p], method=method) for p in (60.0, 180.0)}
    assert r[60.0].elv / r[180.0].elv == pytest.approx(1.0, abs=TOL)
    assert r[60.0].qp / r[180.0].qp == pytest.approx(1.0, abs=TOL)


def test_sinusoid_per_breath_60_within_5_percent(recordings):
    # The per-breath lung model (the default) carries no once-per-breath sampling
    # bias: at 60 s, where the continuous model reads Qp 27 % low, all three within
    # the 5 % of every classic method (ELV -3.0 %, Qp +4.4 %).
    _check(analyse(recordings["normal", 60.0], method="sinusoid"), load_subject("normal"))


def test_continuous_sinusoid_qp_ratio_of_a_homogeneous_lung_is_biased(recordings):
    # The published continuous model: the per-breath sampling bias at 60 s (Qp -27 %,
    # test_sinusoid_method_normal_60) is not a recirculation effect: at 60 s the body
    # returns only 5 % of the oscillation (Re H = 0.004), so the correction moves Qp60
    # by 0.4 % and the ratio stays near 0.74. Pinned so that a change is noticed.
    r = {p: analyse(recordings["normal", p], method="sinusoid", lung_model="continuous")
         for p in (60.0, 180.0)}
    assert r[60.0].qp / r[180.0].qp == pytest.approx(0.74, abs=0.03)


# ------------------------------------------------------------------ classic regression


def _classic_tidal(res) -> tuple[float, float]:
    """ELV [L] and Qp [L/min] re-solved from the result's breath table, F_v̄ = mean F_E'."""
    tab = res.breaths
    fet, ve = tab["fet"].to_numpy(), tab["ve_l"].to_numpy()
    dur, fresh = tab["duration_s"].to_numpy(), tab["fresh_l"].to_numpy()
    valid = tab["valid"].to_numpy()
    n = np.flatnonzero(valid[1:] & valid[:-1]
                       & (tab["i_end"].to_numpy()[:-1] == tab["i_insp"].to_numpy()[1:])) + 1
    fv = fet[valid].mean()
    a = np.column_stack((fet[n - 1] - fet[n], 0.47 * dur[n] * (fv - fet[n])))
    y = ve[n] * fet[n] - res.vd * fet[n - 1] - fresh[n]
    coef = np.linalg.lstsq(a, y, rcond=None)[0]
    return float(coef[0]), float(coef[1]) * 60.0


def _classic_sinusoid(res) -> tuple[float, float]:
    """ELV [L] and Qp [L/min] of the classic continuous-ventilation formulas."""
    tab = res.breaths[res.breaths["valid"]]
    w = 2 * math.pi / res.period

    def sine(t, y):
        x = np.column_stack((np.ones_like(t), np.sin(w * t), np.cos(w * t), t - t.mean()))
        c = np.linalg.lstsq(x, y, rcond=None)[0]
        return complex(c[2], -c[1])  # complex amplitude, convention e^{iwt}

    t_end = tab["t_end"].to_numpy()
    a_e = sine(t_end, tab["fet"].to_numpy())
    a_i = sine(0.5 * (tab["t_start"].to_numpy() + t_end), tab["fi_mean"].to_numpy())
    z = a_i / a_e  # = e^{i phi} / R
    vt, tb = tab["vi_l"].mean(), tab["duration_s"].mean()
    va_dot = (vt - res.vd) / tb
    qp = va_dot * (z.real - 1.0) / 0.47
    elv = va_dot * z.imag / w - 0.5 * (vt + res.vd)
    return float(elv), float(qp) * 60.0


#: Errors [%] of the classic methods, from the table of this module's notes
#: (recorded before the recirculation correction existed).
# ELV and Qp errors [%] of the classic methods, normal subject, 180 s discarded and
# 360 s analysed. Breath volumes come from the volume signal (the square
# inspiratory flow integrated by trapezoid once gave V_I 0.6986 L and V_E
# 0.7021 L for V_T 0.7 L; now both are 0.7 L), which moved ELV by +0.9 points
# and Qp by up to +1.9 points from the earlier (-2.9, 0.9), (0.9, -28.0),
# (2.7, -4.3), (7.8, -5.1).
CLASSIC_ERRORS = {
    (60.0, "tidal"): (-2.0, 2.8), (60.0, "sinusoid"): (1.8, -28.0),
    (180.0, "tidal"): (3.6, -1.9), (180.0, "sinusoid"): (8.8, -4.5),
}


@pytest.mark.parametrize(("period", "method"), sorted(CLASSIC_ERRORS))
def test_recirculation_none_is_the_classic_method(recordings, period, method):
    # recirculation="none" is the classic method: an independent re-solution of its
    # equations from the same breath table agrees to round-off, and the errors are
    # the recorded ones (to the 0.05 percentage points of their rounding).
    kw = {"lung_model": "continuous"} if method == "sinusoid" else {}
    res = analyse(recordings["normal", period], method=method, recirculation="none",
                  discard=180.0, window=360.0, **kw)
    elv, qp = (_classic_tidal if method == "tidal" else _classic_sinusoid)(res)
    assert res.elv == pytest.approx(elv, rel=1e-9)
    assert res.qp == pytest.approx(qp, rel=1e-9)
    e_elv, e_qp = CLASSIC_ERRORS[period, method]
    assert 100 * _err(res.elv, 2.5) == pytest.approx(e_elv, abs=0.05)
    assert 100 * _err(res.qp, 5.0) == pytest.approx(e_qp, abs=0.05)
