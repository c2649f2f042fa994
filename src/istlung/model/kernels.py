"""Compiled kernels of the forward model (docs/model.md §2-8).

Numerical scheme
----------------
The model is linear in the tracer, and each step lies inside one breathing
phase: each inspiration and each expiration is cut into equal steps of at
most ``max_step``, so no step straddles a switch (a switch within 1e-9 s of a
sample is put on it, so that half-open phases hold exactly).

* **Serial deadspace.** Written against the number of compartment turnovers
  ``z = s / V_M`` (``s`` = gas volume that has flowed through the chain), the
  upwind chain has constant coefficients, ``dy/dz = (S - I) y + e_head u(z)``,
  whatever the flow does in time. With the chain's input taken quadratic in
  ``s`` across the step (the inspired sine at 0, 1/2 and 1 of the step's
  volume during inspiration; the alveolar mixture during expiration) the step
  is solved exactly: the propagator is ``e^{-D} sum_m D^m/m! S^m`` (``S`` is
  nilpotent) and the input response is a sum of regularised incomplete gamma
  functions of ``D``. What leaves the chain's far end is its input minus its
  change of content, so the chain conserves tracer to round-off. The chain is
  stored in flow order and reversed at each change of direction.
* **Alveolar and body compartments** are integrated in tracer *amounts*
  (``V_j F_A,j`` and ``V*_k C_k``) by the implicit trapezoidal rule, each term
  against its own measure: the alveolar outflow of expiration over the volume
  that left (Simpson's rule in volume, the mid-volume concentration
  interpolated in time, matching the chain's quadratic input), the blood
  exchange over time. The inspiratory inflow is the chain's exact outflow. The
  implicit system collapses to a 2x2 solve for ``(C_a, C_v)``, so a step costs
  O(N + K). The scheme is A-stable, second order in the slow terms, and
  conserves tracer exactly: the blood exchange terms sum to zero, and the gas
  passing between chain and alveoli is counted once.
* **Samples** inside a step need no extra step: during inspiration the mouth
  reads the inspired sine; during expiration the mouth compartment is the
  closed-form solution of the same step cut at the sample, written once per
  step as ``K(z) + e^-z P(z)`` (a quadratic and a polynomial of degree 11 in
  the turnovers ``z``) so that a sample costs one exponential and a dozen
  multiply-adds; where that form would cancel badly (a step moving almost no
  gas, late in a long expiration) the series with summed tails is used.
* **Every breath repeats the same steps.** The per-step time coefficients of
  a phase (step ends, tidal fractions, expiratory decay factors, the time at
  which half a step's volume has left) are tabulated once per phase kind and
  rebuilt only when a phase's length changes by more than 1e-10 s (the first
  and last breaths, switches snapped to samples); the gamma coefficients are
  kept per step index while the step's ``D`` repeats (always, once the
  end-expiratory volume has settled, unless tidal volumes vary per breath).
  The inspired sine at the step points is a rotation re-seeded at each
  inspiration (and every 64 points), at the samples a rotation re-seeded at
  each phase's first sample: the error does not grow with the run's length.
  Reciprocal volumes are carried from step to step; the step functions take
  their arrays packed in a few blocks, because a call with twenty array
  arguments costs more than a small step's arithmetic.

* **Driven steps** (:func:`driven_schedule`, :func:`simulate_driven`). A
  sampled flow is cut into pieces of constant flow (a sample interval, or its
  two parts around a switch); a step gathers consecutive pieces that move gas
  the same way, up to ``max_step``, so it spans about ten samples at 100 Hz
  instead of one. The step's inspired input is the quadratic in volume
  through the concentration at its ends whose integral is the tracer the
  pieces carry; the time at which half its volume has moved (for the
  alveolar outflow) follows from the pieces. Samples inside an expiratory
  step read the mouth from the step's closed form as above. The layout is a
  function of the signals alone and is built once per recording.

Accuracy at the default ``max_step = 0.1 s``: mouth concentration within
1.3e-7 of a solve_ivp RK45 (rtol 1e-10) reference at every sample for the
built-in subjects (tests/validation/test_reference_agreement.py); within
4e-8 for a 28 s expiration (RR 2/min), where the flow falls to 1e-12 L/s.

Time is in s, volumes in L, flows in L/s inside the kernels.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

ND = 10  # serial deadspace compartments (docs/model.md §3)
_TAIL = 26  # extra Poisson terms for the incomplete gamma tail when D <= 2

# strict IEEE arithmetic, no fast-math flags at all: even "contract" (fusing a * b + c)
# lets LLVM fuse differently when a kernel is compiled afresh than when it is loaded
# from the cache, and the same call then differs in the last bits between processes
# (tests/integration/test_determinism.py)
_FMA: set = set()

STATUS_OK = 0
STATUS_NEGATIVE_VOLUME = 1


_INV = 1.0 / np.arange(1.0, ND + 4 + _TAIL)  # 1/(k+1): no divisions in the hot loops

# The step functions take their arrays packed in a few 2-D blocks (calls with
# dozens of array arguments cost more than the arithmetic of a small step).
# Gamma coefficients of one D: c (ND), p (ND + 3), terms (ND + 4, last = D).
_CO = 0
_PO = ND
_TO = 2 * ND + 3
_KEY = _TO + ND + 3
_NCOEF = _TO + ND + 4
# rows of the alveolar block (N columns)
_IV0, _IV1, _DV, _GAIN, _QJ, _R, _DD, _EJ0, _EJ1, _EJ2 = range(10)
_NWK = 10
# rows of the body block (K + 1 columns; the last column of _EB caches h)
_QK, _IVS, _RB, _EB = range(4)
_NBK = 4


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _gamma_coefficients(d, c, p, terms):
    """Poisson weights ``c_k = e^-D D^k/k!`` (k < ND) and tails ``p_n = P(n, D)``.

    ``p[n]`` for n = 0..ND+2 is the regularised lower incomplete gamma function
    ``P(n, D) = sum_{k >= n} c_k`` (``p[0] = 1``).
    """
    term = math.exp(-d)
    for k in range(ND + 3):
        terms[k] = term
        term = term * d * _INV[k]
    if d <= 2.0:
        # tail sums by backward accumulation of the series: no cancellation; terms
        # below 1e-18 are dropped (the tails multiply concentrations <= 1)
        tail = 0.0
        k = ND + 3
        while k < ND + 3 + _TAIL and term > 1e-18:
            tail += term
            term = term * d * _INV[k]
            k += 1
        acc = tail
        for k in range(ND + 2, -1, -1):
            acc += terms[k]
            p[k] = acc
    else:
        cum = 0.0
        for k in range(ND + 2):
            cum += terms[k]
            p[k + 1] = 1.0 - cum
    p[0] = 1.0
    for k in range(ND):
        c[k] = terms[k]


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _chain_step(y, ds, vm, u0, um, u1, coef, w):
    """Advance the deadspace chain exactly over a step that passes ``ds`` litres.

    Parameters
    ----------
    y : array (ND,)
        Compartment concentrations ordered along the flow: index 0 is where gas
        enters (the mouth compartment during inspiration, the alveolar-end
        compartment during expiration); updated in place.
    ds : float, [L]
        Volume that flows through the chain during the step (>= 0).
    vm : float, [L]
        Volume of one compartment.
    u0, um, u1 : float
        Input concentration when 0, ds/2 and ds litres have entered; the input
        is the quadratic in volume through these three values.
    coef : array (_NCOEF,)
        Gamma coefficients of :func:`_gamma_coefficients` (``c``, ``p``,
        ``terms`` at offsets ``_CO``, ``_PO``, ``_TO``); ``coef[_KEY]`` holds
        the ``D`` they were computed for, and they are recomputed only when
        ``D = ds / vm`` differs from it.
    w : array (ND,)
        Scratch.

    Returns
    -------
    float, [L]
        Tracer amount leaving the far end of the chain during the step.

    Notes
    -----
    With ``z`` in compartment turnovers and input ``u(z)`` a polynomial, the
    response of compartment i (0-based from the entry) after ``D`` turnovers
    is ``sum_k (-1)^k u^(k)(D) (i+k)!/i! P(i+k+1, D)`` plus the propagated
    initial state ``sum_m c_m y[i-m]``.
    """
    if ds <= 0.0:
        return 0.0
    d = ds / vm
    if d != coef[_KEY]:  # coefficients are reused while D repeats
        _gamma_coefficients(d, coef[_CO:_CO + ND], coef[_PO:_PO + ND + 3],
                            coef[_TO:_TO + ND + 4])
        coef[_KEY] = d
    # u(z) = u0 + b z + cq z^2 on [0, d]
    id_ = 1.0 / d
    cq = 2.0 * (u1 - 2.0 * um + u0) * (id_ * id_)
    du1 = (u1 - u0) * id_ + cq * d  # u'(d)
    # out of place, one diagonal at a time: each compartment sums its terms in the
    # same order as a row-by-row loop would, and the diagonals vectorise
    for i in range(ND):
        w[i] = (u1 * coef[_PO + i + 1] - du1 * (i + 1) * coef[_PO + i + 2]
                + cq * (i + 1) * (i + 2) * coef[_PO + i + 3])
    for mm in range(ND):
        cm = coef[_CO + mm]
        for i in range(mm, ND):
            w[i] += cm * y[i - mm]
    before = 0.0
    after = 0.0
    for i in range(ND):
        before += y[i]
        after += w[i]
        y[i] = w[i]
    return ds * (u0 + 4.0 * um + u1) / 6.0 - vm * (after - before)


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _reverse(y):
    """Flip the chain's orientation at a change of flow direction."""
    for i in range(ND // 2):
        t = y[i]
        y[i] = y[ND - 1 - i]
        y[ND - 1 - i] = t


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _core_step(m, b, wk, bk, h, wb, iqt, qs, lam):
    """Implicit trapezoidal step of the alveolar and body compartments.

    ``m`` (alveolar amounts, L) and ``b`` (body amounts, L) are updated in
    place. ``wk`` (``_NWK``, N) holds per compartment ``1 / V_j`` at the
    step's ends [1/L] (rows ``_IV0``, ``_IV1``), the volume change
    ``V_j(t1) - V_j(t0)`` [L] (``_DV``), the tracer inflow over the step
    (inspiration) [L] (``_GAIN``), the capillary flows [L/s] (``_QJ``) and
    scratch. ``bk`` (``_NBK``, K + 1) holds the body flows [L/s] (``_QK``),
    ``1 / V*_k`` (``_IVS``) and scratch. Where ``dv < 0`` the compartment is
    emptying and loses ``|dv| ((1 - wb) F0 + wb F1)``: Simpson's rule in
    volume with the mid-volume concentration interpolated in time,
    ``wb = (1 + 4 theta) / 6`` where ``theta`` is the time fraction at which
    half of ``|dv|`` has left. ``iqt`` is ``1 / Q_T``. The coefficients that
    depend on the step length ``h`` only are cached for the ``h`` stored in
    ``bk[_EB, K]``. Returns the tracer amount that left the alveoli through
    the airway [L].
    """
    n = m.shape[0]
    nk = b.shape[0]
    hh = 0.5 * h
    if bk[_EB, nk] != h:
        for k in range(nk):
            bk[_EB, k] = 1.0 / (1.0 + hh * bk[_QK, k] * bk[_IVS, k])
        for j in range(n):
            wk[_EJ0, j] = wk[_QJ, j] * lam  # capillary clearance [L/s]
            wk[_EJ1, j] = hh * wk[_QJ, j]
            wk[_EJ2, j] = hh * lam * wk[_QJ, j]
        bk[_EB, nk] = h
    # explicit half at the start of the step
    cv0 = 0.0
    for k in range(nk):
        cv0 += bk[_QK, k] * b[k] * bk[_IVS, k]
    cv0 *= iqt
    ca0 = qs * cv0
    alpha = 0.0
    beta = qs
    wa = 1.0 - wb
    for j in range(n):
        f0 = m[j] * wk[_IV0, j]
        ca0 += wk[_EJ0, j] * f0
        dvj = wk[_DV, j]
        dout = -dvj if dvj < 0.0 else 0.0
        rj = m[j] + wk[_GAIN, j] - wa * dout * f0 + wk[_EJ1, j] * (cv0 - lam * f0)
        idj = 1.0 / (1.0 + (wb * dout + wk[_EJ2, j]) * wk[_IV1, j])
        wk[_R, j] = rj
        wk[_DD, j] = idj
        w = wk[_EJ0, j] * idj * wk[_IV1, j]
        alpha += w * rj
        beta += w * wk[_EJ1, j]
    ca0 *= iqt
    alpha *= iqt
    beta *= iqt
    g0 = 0.0
    delta = 0.0
    for k in range(nk):
        rk = b[k] + hh * bk[_QK, k] * (ca0 - b[k] * bk[_IVS, k])
        bk[_RB, k] = rk
        w = bk[_QK, k] * bk[_EB, k] * bk[_IVS, k]
        g0 += w * rk
        delta += w * hh * bk[_QK, k]
    g0 *= iqt
    delta *= iqt
    # the denominator depends on the coefficients only: off the state's critical path
    cv1 = (g0 + delta * alpha) * (1.0 / (1.0 - delta * beta))
    ca1 = alpha + beta * cv1
    out = 0.0
    for j in range(n):
        m1 = (wk[_R, j] + wk[_EJ1, j] * cv1) * wk[_DD, j]
        dvj = wk[_DV, j]
        if dvj < 0.0:
            out -= dvj * (wa * m[j] * wk[_IV0, j] + wb * m1 * wk[_IV1, j])
        m[j] = m1
    for k in range(nk):
        b[k] = (bk[_RB, k] + hh * bk[_QK, k] * ca1) * bk[_EB, k]
    return out


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _phase_step(y, m, b, v0, v1, ds, fi0, fim, fi1, theta, h, vm, wk, bk, iqt, qs, lam, coef,
                w, cons):
    """One step of the whole model inside one phase; accumulates mouth fluxes.

    ``ds > 0`` with ``v1 > v0`` is inspiration of ``ds`` litres at inspired
    concentration ``fi0``, ``fim``, ``fi1`` after 0, ds/2, ds litres; ``ds > 0``
    with ``v1 < v0`` is expiration, half of ``ds`` having left at the time
    fraction ``theta`` of the step. ``wk``, ``bk`` are the blocks of
    :func:`_core_step` (its volume rows are filled here), ``coef`` and ``w``
    those of :func:`_chain_step`. ``cons[0]`` gathers tracer inspired,
    ``cons[1]`` tracer expired [L]; ``cons[4:7]`` keep the step's expiratory
    chain input.
    """
    n = m.shape[0]
    inspiring = False
    for j in range(n):
        wk[_GAIN, j] = 0.0
        wk[_IV0, j] = 1.0 / v0[j]
        wk[_IV1, j] = 1.0 / v1[j]
        wk[_DV, j] = v1[j] - v0[j]
        if v1[j] > v0[j]:
            inspiring = True
    if ds > 0.0 and inspiring:
        through = _chain_step(y, ds, vm, fi0, fim, fi1, coef, w)
        cons[0] += ds * (fi0 + 4.0 * fim + fi1) / 6.0
        tot = 0.0
        for j in range(n):
            tot += wk[_DV, j]
        itot = 1.0 / tot
        for j in range(n):
            wk[_GAIN, j] = through * wk[_DV, j] * itot
        _core_step(m, b, wk, bk, h, 0.5, iqt, qs, lam)
    elif ds > 0.0:
        wb = (1.0 + 4.0 * theta) / 6.0
        f0 = 0.0
        for j in range(n):
            f0 -= wk[_DV, j] * m[j] * wk[_IV0, j]
        out = _core_step(m, b, wk, bk, h, wb, iqt, qs, lam)
        # chain input quadratic in volume: u0, u1 the mixtures at the step ends, the
        # middle value interpolated in time; its integral is exactly what left
        u0 = f0 / ds
        u1 = (out / ds - (1.0 - wb) * u0) / wb
        um = (1.0 - theta) * u0 + theta * u1
        cons[4] = u0  # kept for evaluating samples inside the step
        cons[5] = um
        cons[6] = u1
        cons[1] += _chain_step(y, ds, vm, u0, um, u1, coef, w)
    else:
        for j in range(n):
            wk[_DV, j] = 0.0
            wk[_IV1, j] = wk[_IV0, j]
        _core_step(m, b, wk, bk, h, 0.5, iqt, qs, lam)


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _record_truth(n, fa, b, qj, qk, ivstar, iqt, qs, lam, truth_fa, truth_blood):
    """Write sample ``n`` of the truth from alveolar concentrations ``fa`` and amounts ``b``."""
    nc = fa.shape[0]
    nk = b.shape[0]
    cv = 0.0
    for k in range(nk):
        ck = b[k] * ivstar[k]
        cv += qk[k] * ck
        truth_blood[n, 2 + k] = ck
    cv *= iqt
    ca = qs * cv
    for j in range(nc):
        truth_fa[n, j] = fa[j]
        ca += qj[j] * lam * fa[j]
    truth_blood[n, 0] = ca * iqt
    truth_blood[n, 1] = cv


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _content(y, m, b, vm):
    tot = 0.0
    for i in range(y.shape[0]):
        tot += vm * y[i]
    for j in range(m.shape[0]):
        tot += m[j]
    for k in range(b.shape[0]):
        tot += b[k]
    return tot


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _initial_state(y, m, b, vbar, vstar, fbar, lam, washin):
    f = 0.0 if washin else fbar
    for i in range(y.shape[0]):
        y[i] = f
    for j in range(m.shape[0]):
        m[j] = f * vbar[j]
    for k in range(b.shape[0]):
        b[k] = lam * f * vstar[k]


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _snap(t, fs):
    """A switch within 1e-9 s of a sample time is put on it.

    Phases are half-open, so a sample on a switch belongs to the new phase;
    snapping makes that hold when round-off puts ``k * T_b`` a hair off a
    sample that it equals exactly (e.g. 29 * (60 / 29) = 60).
    """
    ts = round(t * fs) / fs
    return ts if abs(t - ts) < 1e-9 else t


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _mouth_in_expiration(y0, z, uz, duz, cq):
    """Mouth concentration after ``z`` turnovers of expiration, in closed form.

    ``y0`` is the chain at the start of the step in expiration order (index 0
    at the alveolar end, the mouth last); the input is quadratic in turnovers
    with value ``uz``, slope ``duz`` and curvature ``2 cq`` at ``z``. This is
    the mouth row of :func:`_chain_step`'s exact solution. For ``z <= 2`` the
    tails ``P(n, z)`` are summed as series (relative accuracy), so that a
    large slope or curvature (a step that moves almost no gas while the
    alveolar mixture still changes) multiplies nothing but round-off of its
    own size; beyond, as complements (absolute round-off ~1e-16).
    """
    term = math.exp(-z)
    acc = 0.0
    cum = 0.0
    for mm in range(ND):
        # distance mm from the mouth: compartment ND-1-mm in expiration order
        acc += term * y0[ND - 1 - mm]
        cum += term
        term = term * z * _INV[mm]
    t10 = term
    t11 = t10 * z * _INV[ND]
    if z <= 2.0:
        term = t11 * z * _INV[ND + 1]
        p12 = 0.0
        k = ND + 2
        while k < ND + 2 + _TAIL and term > 1e-300:
            p12 += term
            term = term * z * _INV[k]
            k += 1
        p11 = p12 + t11
        p10 = p11 + t10
    else:
        p10 = 1.0 - cum
        p11 = p10 - t10
        p12 = p11 - t11
    return acc + uz * p10 - duz * ND * p11 + cq * ND * (ND + 1) * p12


_NPOLY = 12  # degree + 1 of the expiratory mouth polynomial (see _mouth_polynomial)
# the polynomial form is used while its quadratic part stays below this [fraction]
# over the step, so that its cancellation costs at most ~1e-16 absolute
_POLY_SAFE = 1.0


def _mouth_basis() -> np.ndarray:
    """Rows Y, U, B, C: ``P``'s coefficient k is ``Y_k y0[ND-1-k] + U_k u0 + B_k bq + C_k cq``.

    From ``P = A - u S_10 + ND u' S_11 - ND (ND + 1) cq S_12`` with
    ``S_n = sum_{m<n} z^m / m!``, ``u = u0 + bq z + cq z^2``, ``u' = bq + 2 cq z``.
    """
    e = np.array([1.0 / math.factorial(k) for k in range(_NPOLY)])
    basis = np.zeros((4, _NPOLY))
    for k in range(_NPOLY):
        s0 = e[k] if k < ND else 0.0  # S_10
        s1 = e[k - 1] if 1 <= k <= ND else 0.0  # z S_10
        s2 = e[k - 2] if 2 <= k <= ND + 1 else 0.0  # z^2 S_10
        t0 = e[k] if k <= ND else 0.0  # S_11
        t1 = e[k - 1] if 1 <= k <= ND + 1 else 0.0  # z S_11
        basis[0, k] = e[k] if k < ND else 0.0
        basis[1, k] = -s0
        basis[2, k] = -s1 + ND * t0
        basis[3, k] = -s2 + 2.0 * ND * t1 - ND * (ND + 1) * e[k]
    return basis


_MBASIS = _mouth_basis()


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _mouth_polynomial(y0, u0, bq, cq, a):
    """Coefficients of :func:`_mouth_in_expiration` as ``K(z) + e^-z P(z)``.

    With the chain at the step start ``y0`` (expiration order) and the input
    ``u(z) = u0 + bq z + cq z^2``, the mouth concentration after ``z``
    turnovers is ``K(z) + e^-z P(z)``: ``K`` is the quadratic
    ``u - 10 u' + 110 cq`` (``a[12:15]``, constant term first) and ``P`` the
    polynomial of degree 11 in ``a[0:12]`` (see :func:`_mouth_basis`).
    Evaluating it per sample costs one exponential and a few multiply-adds
    instead of a ten-term series. ``K`` and ``e^-z P`` cancel to the result,
    so the form is accurate to ~1e-16 times the size of ``K`` over the step:
    the caller keeps to the series where that is not small (``_POLY_SAFE``).
    """
    for k in range(_NPOLY):
        yk = y0[ND - 1 - k] if k < ND else 0.0
        a[k] = (_MBASIS[0, k] * yk + _MBASIS[1, k] * u0) + (_MBASIS[2, k] * bq
                                                             + _MBASIS[3, k] * cq)
    a[_NPOLY] = u0 - ND * bq + ND * (ND + 1) * cq
    a[_NPOLY + 1] = bq - 2.0 * ND * cq
    a[_NPOLY + 2] = cq


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _mouth_poly_ok(a, dz):
    """Whether :func:`_mouth_eval` is accurate over a step of ``dz`` turnovers.

    ``K`` and ``e^-z P`` cancel to the result: while ``|K|`` stays below
    ``_POLY_SAFE`` on ``[0, dz]`` the cancellation costs ~1e-16 absolute.
    """
    size = abs(a[_NPOLY]) + (abs(a[_NPOLY + 1]) + abs(a[_NPOLY + 2]) * dz) * dz
    return size <= _POLY_SAFE


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _mouth_eval(a, z, e):
    """``K(z) + e P(z)`` of :func:`_mouth_polynomial`, ``e = exp(-z)`` (Estrin's scheme)."""
    z2 = z * z
    z4 = z2 * z2
    z8 = z4 * z4
    q0 = (a[0] + a[1] * z) + (a[2] + a[3] * z) * z2
    q1 = (a[4] + a[5] * z) + (a[6] + a[7] * z) * z2
    q2 = (a[8] + a[9] * z) + (a[10] + a[11] * z) * z2
    poly = q0 + q1 * z4 + q2 * z8
    return (a[12] + (a[13] + a[14] * z) * z) + e * poly


@njit(cache=True, error_model="numpy", fastmath=_FMA)
def _blocks(qj, qk, vstar):
    """The packed blocks of :func:`_core_step` for one run, caches empty."""
    n = qj.shape[0]
    nk = qk.shape[0]
    wk = np.zeros((_NWK, n))
    bk = np.zeros((_NBK, nk + 1))
    for j in range(n):
        wk[_QJ, j] = qj[j]
    for k in range(nk):
        bk[_QK, k] = qk[k]
        bk[_IVS, k] = 1.0 / vstar[k]
    bk[_EB, nk] = -1.0  # cached step length of the body coefficients (none yet)
    return wk, bk


_QCAP = 4096  # steps per phase whose coefficients are tabulated (longer phases: per step)
_RESEED = 64  # inspired-sine points between direct evaluations within a phase
_SAME_PHASE = 1e-10  # [s] phases whose lengths agree this closely share their step tables


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def inspired_points(pa, length, nmac, omega, fbar, famp, out):
    """Inspired concentration at the quarter-step points of one inspiration.

    ``out[k] = fbar + famp sin(omega (pa + k length / (2 nmac)))`` for
    k = 0..2 nmac (step ends and midpoints), by rotating ``(sin, cos)``
    through the constant half-step angle. The rotation is seeded with a
    direct evaluation at ``pa`` (every breath) and again every ``_RESEED``
    points, so its error, about ``k`` ulps after ``k`` rotations, stays
    below ~1e-14 of ``famp`` however long the run.

    Parameters
    ----------
    pa : float, [s]
        Start of the inspiration.
    length : float, [s]
        Its duration.
    nmac : int
        Number of equal steps.
    omega : float, [rad/s]
        Angular frequency of the forcing.
    fbar, famp : float, [fraction]
        Mean and amplitude of the inspired sine.
    out : array (>= 2 nmac + 1,)
        Filled with the concentrations [fraction].
    """
    half = length / (2 * nmac)
    rc = math.cos(omega * half)
    rs = math.sin(omega * half)
    sn = 0.0
    cs = 1.0
    for k in range(2 * nmac + 1):
        if k % _RESEED == 0:
            arg = omega * (pa + k * half)
            sn = math.sin(arg)
            cs = math.cos(arg)
        else:
            sn, cs = sn * rc + cs * rs, cs * rc - sn * rs
        out[k] = fbar + famp * sn


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _grid_row(insp, length, nmac, q, ti, gamma, row):
    """Time coefficients of step ``q`` of a phase (see :func:`_breathing_loop`).

    ``row``: end offset ``x_q`` [s]; inspiration: tidal fraction in at
    ``x_q`` and its increment over the step, theta 0.5, wb 0.5; expiration:
    ``exp(-gamma x_q)``, its decrement over the step, ``theta`` (time
    fraction at which half the step's volume has left) and
    ``wb = (1 + 4 theta) / 6``; last ``1 / wb``.
    """
    x0 = length * q / nmac
    x1 = length if q == nmac - 1 else length * (q + 1) / nmac
    row[0] = x1
    if insp:
        f0 = x0 / ti
        f1 = x1 / ti
        row[1] = f1
        row[2] = f1 - f0
        row[3] = 0.5
        row[4] = 0.5
    else:
        d0 = math.exp(-gamma * x0)
        d1 = math.exp(-gamma * x1)
        row[1] = d1
        row[2] = d0 - d1
        theta = 0.5
        if x1 > x0:
            # the excess volume decays as exp(-gamma t): half of this step's volume
            # has left when the decay factor is the mean of its ends
            theta = (-math.log(0.5 * (d0 + d1)) / gamma - x0) / (x1 - x0)
        row[3] = theta
        row[4] = (1.0 + 4.0 * theta) / 6.0
    row[5] = 1.0 / row[4]


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _samples_before(t1, fs, start, ns, last):
    """One past the last sample ``k >= start`` with ``k / fs < t1``.

    With ``last``, samples up to ``t1 + 1e-9`` count too (the run's final
    sample at its end). The guess ``ceil(t1 fs)`` is corrected by the exact
    comparisons, so the split is the one a sample-by-sample test gives.
    """
    k = int(math.ceil(t1 * fs)) if t1 * fs < ns else ns
    if k < start:
        k = start
    while k > start and (k - 1) / fs >= t1:
        k -= 1
    while k < ns and k / fs < t1:
        k += 1
    if last:
        while k < ns and k / fs <= t1 + 1e-9:
            k += 1
    return k


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _phase_span(breath, tb, ti, insp, fs, duration, before_end):
    """Start and end [s] of a breath's inspiration or expiration on the sample grid,
    whether the run ends in it, and whether it has any part to simulate."""
    pa = _snap(breath * tb if insp else breath * tb + ti, fs)
    pb = _snap(breath * tb + ti if insp else breath * tb + tb, fs)
    # the run's last sample belongs to the phase the run ends in (phases
    # are half-open, so a run ending on a switch ends in a zero-length phase)
    ends_here = pb > duration + 1e-9
    if pb > duration:
        pb = duration
    if pb <= pa:
        if not (ends_here and before_end and pa <= duration + 1e-9):
            return pa, pb, ends_here, False
        pb = pa
    return pa, pb, ends_here, True


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _refresh_table(grid, gkey, phase, insp, length, nmac, ti, gamma):
    """Whether the phase's steps fit the step table, which is rebuilt when the phase
    length changed: every breath repeats the same steps, so the table is built once
    per phase kind."""
    tab = nmac <= grid.shape[1] - 1
    if tab and not (gkey[phase, 0] == nmac and abs(gkey[phase, 1] - length) <= _SAME_PHASE):
        for q in range(nmac):
            _grid_row(insp, length, nmac, q, ti, gamma, grid[phase, q])
        gkey[phase, 0] = nmac
        gkey[phase, 1] = length
    return tab


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _phase_excess(vstart, vbar, ex):
    """The volume at the phase start and each compartment's excess over its relaxed
    volume (``ex``); returns (total start volume, total excess) [L]."""
    sv_start = 0.0
    xs = 0.0
    for j in range(vstart.shape[0]):
        sv_start += vstart[j]
        ex[j] = vstart[j] - vbar[j]
        xs += ex[j]
    return sv_start, xs


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _step_volumes(insp, vt, xs, row, vstart, vbar, ft, ex, v1, dv, iv1, y, y0):
    """The compartments' volumes at the step's end, their changes and inverses; the
    chain at the start of an expiratory step (``y0``). Returns the volume moved [L]."""
    n = vstart.shape[0]
    if insp:
        ds = vt * row[2]
        for j in range(n):
            v1[j] = vstart[j] + ft[j] * vt * row[1]
            dv[j] = ft[j] * vt * row[2]
            iv1[j] = 1.0 / v1[j]
        return ds
    ds = xs * row[2]
    for j in range(n):
        v1[j] = vbar[j] + ex[j] * row[1]
        dv[j] = -ex[j] * row[2]
        iv1[j] = 1.0 / v1[j]
    for i in range(ND):
        y0[i] = y[i]
    return ds


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _snapshot(m, iv0, b, m0, b0):
    """Alveolar concentrations and body contents at a step's start (for the truth)."""
    for j in range(m.shape[0]):
        m0[j] = m[j] * iv0[j]
    for k in range(b.shape[0]):
        b0[k] = b[k]


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _advance_step(insp, ds, q, row, y, vm, fipts, coef, w, cons, gain, ft, m, b, wk, bk,
                  h, iqt, qs, lam, dv, iv0, iv1):
    """One step of the chain and the alveolar and body state. Returns the chain
    input of an expiratory step at its start, middle and end (0 otherwise)."""
    n = ft.shape[0]
    u0 = 0.0
    um = 0.0
    u1 = 0.0
    if ds > 0.0 and insp:
        fi0 = fipts[2 * q]
        fim = fipts[2 * q + 1]
        fi1 = fipts[2 * q + 2]
        through = _chain_step(y, ds, vm, fi0, fim, fi1, coef, w)
        cons[0] += ds * (fi0 + 4.0 * fim + fi1) / 6.0
        for j in range(n):
            gain[j] = through * ft[j]
        _core_step(m, b, wk, bk, h, 0.5, iqt, qs, lam)
    elif ds > 0.0:
        wb = row[4]
        f0 = 0.0
        for j in range(n):
            f0 -= dv[j] * m[j] * iv0[j]
        out = _core_step(m, b, wk, bk, h, wb, iqt, qs, lam)
        # chain input quadratic in volume: u0, u1 the mixtures at the step
        # ends, the middle value interpolated in time; its integral is
        # exactly what left
        ids = 1.0 / ds
        u0 = f0 * ids
        u1 = (out * ids - (1.0 - wb) * u0) * row[5]
        um = (1.0 - row[3]) * u0 + row[3] * u1
        cons[1] += _chain_step(y, ds, vm, u0, um, u1, coef, w)
    else:
        for j in range(n):
            gain[j] = 0.0
            dv[j] = 0.0
            iv1[j] = iv0[j]
        _core_step(m, b, wk, bk, h, 0.5, iqt, qs, lam)
    return u0, um, u1


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _expiration_mouth(insp, ds, ivm, u0, um, u1, y0, apoly):
    """The mouth polynomial of an expiratory step and whether it may be used; returns
    (use it, the input's slope and curvature per turnover)."""
    if not (ds > 0.0 and not insp):
        return False, 0.0, 0.0
    dz = ds * ivm
    idz = 1.0 / dz  # depends on the volumes only
    cq = 2.0 * (u1 - 2.0 * um + u0) * (idz * idz)
    bq = (u1 - u0) * idz - cq * dz
    _mouth_polynomial(y0, u0, bq, cq, apoly)
    # K and e^-z P cancel where the input's slope or curvature per
    # turnover is large (little volume moving, late in a long
    # expiration): there the series keeps its accuracy
    return _mouth_poly_ok(apoly, dz), bq, cq


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _inspiration_samples(sample, s_end, fs, first, sn, cs, omega, rot_c, rot_s, flow_in,
                         fbar, famp, exs, pa, out_t, out_flow, out_f, out_vol):
    """The samples of an inspiratory step; returns the sine's recurrence state."""
    for s in range(sample, s_end):
        ts = s / fs
        out_t[s] = ts
        # sin(omega t) advances by a constant rotation from sample to
        # sample, seeded at the phase's first sample
        if first:
            first = False
            sn = math.sin(omega * ts)
            cs = math.cos(omega * ts)
        else:
            sn, cs = sn * rot_c + cs * rot_s, cs * rot_c - sn * rot_s
        out_flow[s] = flow_in
        out_f[s] = fbar + famp * sn
        out_vol[s] = exs + flow_in * (ts - pa)
    return first, sn, cs


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _expiration_samples(sample, s_end, fs, first, dec, gamma, pa, dec_step, exs, xs, dprev,
                        ivm, ds, use_poly, apoly, y0, u0, bq, cq, out_t, out_flow, out_f,
                        out_vol, sbuf):
    """The samples of an expiratory step; returns the decay's recurrence state."""
    # three passes: the recurrences, the exponentials, then the mouth
    # polynomial (a loop without calls, which vectorises)
    for s in range(sample, s_end):
        ts = s / fs
        out_t[s] = ts
        if first:
            first = False
            dec = math.exp(-gamma * (ts - pa))
        else:
            dec *= dec_step
        xv = exs * dec  # volume above relaxed
        out_flow[s] = -gamma * xv
        out_vol[s] = xv
        sbuf[0, s - sample] = dec
        # turnovers since the step start, from the same decay factors
        # as the step's volume (no cancellation of whole volumes)
        sbuf[1, s - sample] = xs * (dprev - dec) * ivm
    cnt = s_end - sample
    if ds > 0.0 and use_poly:
        for k in range(cnt):
            sbuf[2, k] = math.exp(-sbuf[1, k])
        for k in range(cnt):
            out_f[sample + k] = _mouth_eval(apoly, sbuf[1, k], sbuf[2, k])
    elif ds > 0.0:
        for k in range(cnt):
            z = sbuf[1, k]
            out_f[sample + k] = _mouth_in_expiration(
                y0, z, u0 + (bq + cq * z) * z, bq + 2.0 * cq * z, cq)
    else:
        for k in range(cnt):
            out_f[sample + k] = y0[ND - 1]
    return first, dec


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _truth_in_step(sample, s_end, out_t, t0, t1, insp, vt, pa, iti, vstart, vbar, ft, ex,
                   sbuf, m0, m, iv1, b0, b, vi, fa_s, b_s, qj, qk, ivs, iqt, qs, lam, truth_fa,
                   truth_blood):
    """The truth at the samples of one step."""
    n = vstart.shape[0]
    for s in range(sample, s_end):
        ts = out_t[s]
        w1 = (ts - t0) / (t1 - t0) if t1 > t0 else 0.0
        if w1 > 1.0:
            w1 = 1.0
        for j in range(n):
            if insp:
                vi[j] = vstart[j] + ft[j] * vt * ((ts - pa) * iti)
            else:
                vi[j] = vbar[j] + ex[j] * sbuf[0, s - sample]
        # concentrations (not amounts) interpolated, so a constant
        # state reads constant whatever the volume does
        for j in range(n):
            fa_s[j] = m0[j] + (m[j] * iv1[j] - m0[j]) * w1
        for k in range(b.shape[0]):
            b_s[k] = b0[k] + (b[k] - b0[k]) * w1
        _record_truth(s, fa_s, b_s, qj, qk, ivs, iqt, qs, lam, truth_fa, truth_blood)


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _phase_steps(length, max_step):
    """Steps of a phase of ``length`` [s]: at most ``max_step`` [s] each, at least one."""
    nmac = int(math.ceil(length / max_step - 1e-9))
    return nmac if nmac >= 1 else 1


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _phase_inputs(insp, pa, length, nmac, omega, fbar, famp, fipts, gain):
    """An inspiration's inspired concentrations at its step points; no gain into the
    compartments during an expiration."""
    if insp and length > 0.0:
        inspired_points(pa, length, nmac, omega, fbar, famp, fipts)
    if not insp:
        for j in range(gain.shape[0]):
            gain[j] = 0.0


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _step_row(grid, phase, q, tab, insp, length, nmac, ti, gamma):
    """The step table's row of step ``q`` (built in the spare row when the phase has
    more steps than the table)."""
    if tab:
        return grid[phase, q]
    row = grid[phase, grid.shape[1] - 1]
    _grid_row(insp, length, nmac, q, ti, gamma, row)
    return row


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False, inline="always")
def _end_step(v0, v1, iv0, iv1):
    """The step's end volumes (and inverses) become the next step's start."""
    for j in range(v0.shape[0]):
        v0[j] = v1[j]
        iv0[j] = iv1[j]


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _breathing_loop(vm, tb, ti, gamma, qt, qs, lam, fbar, famp, omega, vbar, ft, qj, qk, vstar,
                    vt_breath, fs, max_step, washin, out_t, out_f, out_flow, out_vol, truth_fa,
                    truth_blood, cons,
                    y, y0, m, b, m0, b0, wk, bk, v0, v1, ex, vstart, vi, fa_s, b_s, grid, gkey,
                    coefs, fipts, apoly, w, sbuf):
    """The time loop of :func:`simulate_breathing` (no allocation, no reference counting).

    Per phase kind (0 inspiration, 1 expiration) ``grid`` holds the step
    table of :func:`_grid_row`, valid for the ``(nmac, length)`` in ``gkey``,
    and ``coefs`` the gamma coefficients per step index, each for the ``D``
    it holds (row ``cap`` of both is the per-step slot of phases longer than
    the table). ``wk``, ``bk`` are the blocks of :func:`_core_step`.
    """
    n = vbar.shape[0]
    ns = out_f.shape[0]
    cap = grid.shape[1] - 1
    rec_truth = truth_fa.shape[0] == ns
    duration = (ns - 1) / fs
    iv0 = wk[_IV0]
    iv1 = wk[_IV1]
    dv = wk[_DV]
    gain = wk[_GAIN]
    ivs = bk[_IVS]
    iqt = 1.0 / qt
    ivm = 1.0 / vm
    iti = 1.0 / ti
    _initial_state(y, m, b, vbar, vstar, fbar, lam, washin)
    vabar = 0.0
    for j in range(n):
        vstart[j] = vbar[j]
        v0[j] = vbar[j]
        iv0[j] = 1.0 / vbar[j]
        vabar += vbar[j]
    cons[0] = 0.0
    cons[1] = 0.0
    cons[2] = _content(y, m, b, vm)
    rot_c = math.cos(omega / fs)
    rot_s = math.sin(omega / fs)
    dec_step = math.exp(-gamma / fs)
    sample = 0
    breath = 0
    along_inspiration = True  # y is ordered mouth first (see _chain_step)
    while sample < ns:
        vt = vt_breath[breath]
        flow_in = vt / ti
        for phase in range(2):
            insp = phase == 0
            pa, pb, ends_here, keep = _phase_span(breath, tb, ti, insp, fs, duration,
                                                  sample < ns)
            if not keep:
                continue
            if insp != along_inspiration:
                _reverse(y)
                along_inspiration = insp
            length = pb - pa
            nmac = _phase_steps(length, max_step)
            # step tables: every breath repeats the same steps, so they are built
            # once per phase kind (again only when the phase length changes)
            tab = _refresh_table(grid, gkey, phase, insp, length, nmac, ti, gamma)
            h = (gkey[phase, 1] if tab else length) / nmac
            sv_start, xs = _phase_excess(vstart, vbar, ex)
            exs = sv_start - vabar
            _phase_inputs(insp, pa, length, nmac, omega, fbar, famp, fipts, gain)
            first = True
            sn = 0.0
            cs = 1.0
            dec = 1.0
            dprev = 1.0  # expiration: decay factor at the step's start
            t0 = pa
            for q in range(nmac):
                row = _step_row(grid, phase, q, tab, insp, length, nmac, ti, gamma)
                t1 = pb if q == nmac - 1 else pa + row[0]
                slot = q if tab else cap
                ds = _step_volumes(insp, vt, xs, row, vstart, vbar, ft, ex, v1, dv, iv1, y,
                                   y0)
                if rec_truth:
                    _snapshot(m, iv0, b, m0, b0)  # concentrations at the step start
                # gamma coefficients of this step index, kept while its D repeats
                u0, um, u1 = _advance_step(insp, ds, q, row, y, vm, fipts, coefs[phase, slot],
                                           w, cons, gain, ft, m, b, wk, bk, h, iqt, qs, lam,
                                           dv, iv0, iv1)
                use_poly, bq, cq = _expiration_mouth(insp, ds, ivm, u0, um, u1, y0, apoly)
                # samples in [t0, t1) (and the very last sample at the end of the run)
                last = q == nmac - 1 and ends_here
                s_end = _samples_before(t1, fs, sample, ns, last)
                if insp:
                    first, sn, cs = _inspiration_samples(
                        sample, s_end, fs, first, sn, cs, omega, rot_c, rot_s, flow_in, fbar,
                        famp, exs, pa, out_t, out_flow, out_f, out_vol)
                else:
                    first, dec = _expiration_samples(
                        sample, s_end, fs, first, dec, gamma, pa, dec_step, exs, xs, dprev,
                        ivm, ds, use_poly, apoly, y0, u0, bq, cq, out_t, out_flow, out_f,
                        out_vol, sbuf)
                if rec_truth:
                    _truth_in_step(sample, s_end, out_t, t0, t1, insp, vt, pa, iti, vstart, vbar,
                                   ft, ex, sbuf, m0, m, iv1, b0, b, vi, fa_s, b_s, qj, qk, ivs,
                                   iqt, qs, lam, truth_fa, truth_blood)
                sample = s_end
                _end_step(v0, v1, iv0, iv1)
                t0 = t1
                dprev = row[1]
            for j in range(n):
                vstart[j] = v0[j]
        breath += 1
        if breath * tb > duration + 1e-9 and sample >= ns:
            break
    cons[3] = _content(y, m, b, vm)
    return STATUS_OK


@njit(cache=True, error_model="numpy", fastmath=_FMA, nogil=True)
def simulate_breathing(vm, tb, ti, gamma, qt, qs, lam, fbar, famp, omega,
                       vbar, ft, qj, qk, vstar, vt_breath, fs, max_step, washin,
                       out_t, out_f, out_flow, out_vol, truth_fa, truth_blood, cons):
    """Run the parametric breathing pattern of docs/model.md §2.

    Each phase is cut into equal steps of at most ``max_step``; the state is
    advanced step by step (see the module notes). Samples inside a step are
    evaluated without extra steps: during inspiration the mouth reads the
    inspired sine; during expiration the mouth compartment is evaluated in
    closed form from the chain at the step start and the step's (quadratic)
    input, which is the exact solution of the same step cut at the sample.
    Ground truth at samples inside a step is interpolated linearly in time
    between the step ends (alveolar concentrations and body contents).

    Parameters
    ----------
    vm : float, [L]
        Volume of one deadspace compartment ``V_D / 10``.
    tb, ti : float, [s]
        Breath period and inspiratory time.
    gamma : float, [1/s]
        Expiratory rate constant.
    qt, qs : float, [L/s]
        Cardiac output and shunt.
    lam : float
        Blood-gas partition coefficient.
    fbar, famp, omega : float
        Inspired mean, amplitude [fraction] and angular frequency [rad/s].
    vbar, ft, qj : arrays (N,)
        Relaxed volumes [L], tidal fractions, capillary flows [L/s].
    qk, vstar : arrays (K,)
        Body flows [L/s] and blood-equivalent volumes [L].
    vt_breath : array
        Tidal volume of each breath [L] (at least as many as breaths started).
    fs : float, [Hz]
        Sampling rate; outputs at ``n / fs``.
    max_step : float, [s]
        Longest internal step.
    washin : bool
        Start from zero tracer instead of equilibrium.
    out_t, out_f, out_flow, out_vol : arrays (n_samples,)
        Sample times [s], mouth concentration, mouth flow [L/s], volume above
        relaxed [L].
    truth_fa : array (n_samples or 0, N)
        Alveolar concentrations (recorded when it has n_samples rows).
    truth_blood : array (n_samples or 0, 2 + K)
        Columns C_a, C_v, C_k.
    cons : array (7,)
        Out: tracer inspired, expired, initial and final content [L]; three
        scratch slots.
    """
    n = vbar.shape[0]
    nk = qk.shape[0]
    y = np.empty(ND)
    y0 = np.empty(ND)
    m = np.empty(n)
    b = np.empty(nk)
    m0 = np.empty(n)
    b0 = np.empty(nk)
    wk, bk = _blocks(qj, qk, vstar)
    v0 = np.empty(n)
    v1 = np.empty(n)
    ex = np.empty(n)
    vstart = np.empty(n)  # volumes at the start of the current phase
    vi = np.empty(n)
    fa_s = np.empty(n)
    b_s = np.empty(nk)
    # the longest phase has at most this many steps (switches move by < 1e-9 s)
    longest = max(ti, tb - ti) + 2e-9
    cap = min(int(math.ceil(longest / max_step)) + 1, _QCAP)
    grid = np.empty((2, cap + 1, 6))
    gkey = np.full((2, 2), -1.0)
    coefs = np.empty((2, cap + 1, _NCOEF))
    coefs[:, :, _KEY] = -1.0  # no D yet
    fipts = np.empty(2 * (int(math.ceil((ti + 2e-9) / max_step)) + 1) + 1)
    apoly = np.zeros(_NPOLY + 3)
    return _breathing_loop(vm, tb, ti, gamma, qt, qs, lam, fbar, famp, omega, vbar, ft, qj, qk,
                           vstar, vt_breath, fs, max_step, washin, out_t, out_f, out_flow,
                           out_vol, truth_fa, truth_blood, cons,
                           y, y0, m, b, m0, b0, wk, bk, v0, v1, ex, vstart, vi, fa_s, b_s, grid,
                           gkey, coefs, fipts, apoly, np.empty(ND),
                           np.empty((3, int(math.ceil(max_step * fs)) + 3)))


# Driven steps (docs/model.md §2, driven breathing). The sampled flow is cut into
# pieces of constant flow (one per sample interval, two where it changes sign);
# consecutive pieces that move gas the same way form one step of at most max_step,
# laid out once per signal by driven_schedule (it depends on the signals only, so a
# fit that runs the model many times builds it once). Columns of a step row:
_SC_T1, _SC_H, _SC_DV, _SC_THETA, _SC_FI0, _SC_FIM, _SC_FI1 = range(7)
_NSC = 7
_DCAP = 256  # pieces per step (a step with more ends early)
@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _schedule_row(steps, k, pcs, npc, t0, f0, sdir, cum):
    """Write row ``k`` of the schedule: the step from ``t0`` over pieces ``pcs[:, :npc]``.

    ``pcs`` holds per piece its end time [s], the volume moved since ``t0``
    [L], the inspired concentration at its end and the integral of the
    inspired concentration over the volume moved since ``t0`` [L]; ``sdir`` is the sign of
    the step's flow (0: no gas moves), ``cum`` the volume it moves [L].
    """
    t1 = pcs[0, npc - 1]
    f1 = pcs[2, npc - 1]
    theta = 0.5
    fim = 0.5 * (f0 + f1)
    if cum > 0.0:
        # time (and inspired concentration) at which half of the step's volume has
        # moved: the volume is linear in time within a piece
        half = 0.5 * cum
        i = 0
        while i < npc - 1 and pcs[1, i] < half:
            i += 1
        tp = t0 if i == 0 else pcs[0, i - 1]
        cp = 0.0 if i == 0 else pcs[1, i - 1]
        dc = pcs[1, i] - cp
        frac = (half - cp) / dc if dc > 0.0 else 0.5
        th = tp + (pcs[0, i] - tp) * frac
        theta = (th - t0) / (t1 - t0)
        # the middle point of the quadratic input makes its integral (Simpson's
        # rule) the tracer the pieces carry, so no inspired sample is lost
        fim = (6.0 * pcs[3, npc - 1] / cum - f0 - f1) * 0.25
    steps[k, _SC_T1] = t1
    steps[k, _SC_H] = t1 - t0
    steps[k, _SC_DV] = sdir * cum
    steps[k, _SC_THETA] = theta
    steps[k, _SC_FI0] = f0
    steps[k, _SC_FIM] = fim
    steps[k, _SC_FI1] = f1



@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _switch(ta, dt, qa, qb, dv):
    """Switch time [s] inside a sample interval and the volume [L] moved before it.

    When the sampled flows ``qa``, ``qb`` share a sign (no switch) the whole
    interval is one piece: returns ``(ta + dt, dv)``. Otherwise the flow is
    ``qa`` until the switch and ``qb`` after it, the switch placed so the
    interval moves ``dv`` (where no such place exists: at the linear
    interpolation's zero, the volume shared in proportion).
    """
    if not ((qa > 0.0 and qb <= 0.0) or (qa < 0.0 and qb >= 0.0)):
        return ta + dt, dv
    frac = (dv / dt - qb) / (qa - qb)
    if 0.0 <= frac <= 1.0:
        return ta + frac * dt, qa * frac * dt
    tz = ta + dt * qa / (qa - qb)
    return tz, (dv * (tz - ta) / dt if dv * qa > 0.0 else 0.0)


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _sign(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _add_piece(pcs, i, e1, cum, fe, f0, vol):
    """Piece ``i`` of the open step: end [s], volume since the start [L], fi there.

    ``pcs[3]`` accumulates the tracer the pieces carry [L] (fi is linear in
    volume within a piece); ``f0`` is fi at the step's start.
    """
    fprev = f0 if i == 0 else pcs[2, i - 1]
    pcs[0, i] = e1
    pcs[1, i] = cum
    pcs[2, i] = fe
    pcs[3, i] = (0.0 if i == 0 else pcs[3, i - 1]) + 0.5 * vol * (fprev + fe)


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _close_step(steps, send, scum, k, pcs, npc, t0, f0, sdir, cum, last, at_end):
    """Write the open step as row ``k``; returns ``k + 1`` and the next step's start and fi.

    ``last`` is the last sample placed (it ends the step when ``at_end``).
    """
    _schedule_row(steps, k, pcs, npc, t0, f0, sdir, cum)
    send[k] = last
    if at_end:
        scum[last] = -1.0  # the sample is the step's end
    return k + 1, pcs[0, npc - 1], pcs[2, npc - 1]


@njit(cache=True, error_model="numpy", fastmath=_FMA)
def driven_schedule(time, flow, dvol, fi, max_step):
    """Lay out the steps of the driven model (see :func:`simulate_driven`).

    Parameters
    ----------
    time : array (ns,), [s]
        Strictly increasing sample times.
    flow : array (ns,), [L/s]
        Mouth flow at the samples, positive on inspiration.
    dvol : array (ns - 1,), [L]
        Volume moved between consecutive samples.
    fi : array (ns,), [fraction]
        Inspired concentration at the samples (linear in time between them).
    max_step : float, [s]
        Longest step.

    Returns
    -------
    steps : array (n_steps, 7)
        Per step: end time [s], length [s], signed volume moved [L] (positive
        inspired), time fraction at which half of it has moved, inspired
        concentration after 0, half and all of the volume.
    send : array (n_steps,) of int
        Last sample at or before the step's end (-1 before the first sample's
        step).
    scum : array (ns,), [L]
        Per sample, the volume moved since the start of its step; -1 for a
        sample at its step's end.

    Notes
    -----
    Between samples ``n`` and ``n+1`` the flow is piecewise constant and moves
    ``dvol[n]``: one piece when the sampled flows share a sign, otherwise flow
    ``flow[n]`` until a switch and ``flow[n+1]`` after it, the switch placed to
    match ``dvol[n]``. A piece longer than ``max_step`` is cut into equal
    parts. A step gathers consecutive pieces that move gas the same way (or
    none) and ends at a change of direction, when it would pass ``max_step``,
    and at a sample that reads the deadspace (flow <= 0) unless the step is
    an expiration, whose samples are evaluated inside it.
    """
    ns = time.shape[0]
    span = time[ns - 1] - time[0]
    cap = 2 * ns + int(math.ceil(span / max_step)) * 2 + 4
    steps = np.empty((cap, _NSC))
    send = np.empty(cap, dtype=np.int64)
    scum = np.zeros(ns)
    pcs = np.empty((4, _DCAP))
    lim = max_step * (1.0 + 1e-9)
    k = 0
    t0 = time[0]  # the open step: start, inspired concentration there, direction,
    f0 = fi[0]  # volume moved, pieces
    sdir = 0.0
    cum = 0.0
    npc = 0
    last = 0  # the last sample placed, and whether it ends the open step
    at_end = True
    for s in range(1, ns):
        ta = time[s - 1]
        dt = time[s] - ta
        tz, va_ = _switch(ta, dt, flow[s - 1], flow[s], dvol[s - 1])
        for piece in range(2):
            p0 = ta if piece == 0 else tz
            p1 = tz if piece == 0 else time[s]
            if p1 <= p0:
                continue
            vpiece = va_ if piece == 0 else dvol[s - 1] - va_
            nsub = 1
            if p1 - p0 > max_step:
                nsub = int(math.ceil((p1 - p0) / max_step - 1e-9))
            vol = vpiece / nsub
            d = _sign(vol)
            for q in range(nsub):
                e1 = p1 if q == nsub - 1 else p0 + (p1 - p0) * (q + 1) / nsub
                if npc > 0 and (d * sdir < 0.0 or e1 - t0 > lim or npc == _DCAP):
                    k, t0, f0 = _close_step(steps, send, scum, k, pcs, npc, t0, f0, sdir, cum,
                                            last, at_end)
                    sdir = 0.0
                    cum = 0.0
                    npc = 0
                at_end = False
                if d != 0.0:
                    sdir = d
                cum += abs(vol)
                _add_piece(pcs, npc, e1, cum, fi[s - 1] + (fi[s] - fi[s - 1]) * ((e1 - ta) / dt),
                           f0, abs(vol))
                npc += 1
        scum[s] = cum
        last = s
        at_end = True
        # a sample that reads the deadspace ends any step but an expiration
        if flow[s] <= 0.0 and sdir >= 0.0 and npc > 0:
            k, t0, f0 = _close_step(steps, send, scum, k, pcs, npc, t0, f0, sdir, cum, s, True)
            sdir = 0.0
            cum = 0.0
            npc = 0
    if npc > 0:
        k, t0, f0 = _close_step(steps, send, scum, k, pcs, npc, t0, f0, sdir, cum, last, at_end)
    return steps[:k], send[:k], scum


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _closed_form_wanted(flow, scum, need, every, s0, s1):
    """Whether a sample in ``[s0, s1)`` reads the mouth inside its (expiration) step."""
    for s in range(s0, s1):
        if flow[s] <= 0.0 and scum[s] >= 0.0 and (every or need[s]):
            return True
    return False


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _mouth_setup(y0, cons, dz, apoly):
    """Mouth closed form of an expiration step of ``dz`` turnovers, chain ``y0`` at its start.

    ``cons[4:7]`` hold the step's chain input after 0, half and all of its
    volume (:func:`_phase_step`). Fills ``apoly`` with the coefficients of
    :func:`_mouth_polynomial` and, after them, the input's ``u0``, slope and
    curvature per turnover and whether the polynomial form is accurate.
    """
    u0 = cons[4]
    um = cons[5]
    u1 = cons[6]
    idz = 1.0 / dz
    cq = 2.0 * (u1 - 2.0 * um + u0) * (idz * idz)
    bq = (u1 - u0) * idz - cq * dz
    _mouth_polynomial(y0, u0, bq, cq, apoly)
    apoly[_NPOLY + 3] = u0
    apoly[_NPOLY + 4] = bq
    apoly[_NPOLY + 5] = cq
    apoly[_NPOLY + 6] = 1.0 if _mouth_poly_ok(apoly, dz) else 0.0


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _step_mouth(out_f, flow, fi, scum, need, every, s0, s1, inner, apoly, y0, ivm, mouth):
    """Mouth concentration at the samples ``[s0, s1)`` of a step.

    ``fi`` where the flow is positive; inside an expiration step (``inner``)
    the closed form set up by :func:`_mouth_setup` at the sample's turnovers;
    else ``mouth``, the mouth compartment at the step's end. Samples not in
    ``need`` (unless ``every``) are NaN.
    """
    use_poly = apoly[_NPOLY + 6] != 0.0
    u0 = apoly[_NPOLY + 3]
    bq = apoly[_NPOLY + 4]
    cq = apoly[_NPOLY + 5]
    for s in range(s0, s1):
        if not (every or need[s]):
            out_f[s] = np.nan
        elif flow[s] > 0.0:
            out_f[s] = fi[s]
        elif inner and scum[s] >= 0.0:
            z = scum[s] * ivm
            if use_poly:
                out_f[s] = _mouth_eval(apoly, z, math.exp(-z))
            else:
                out_f[s] = _mouth_in_expiration(y0, z, u0 + (bq + cq * z) * z,
                                                bq + 2.0 * cq * z, cq)
        else:
            out_f[s] = mouth


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _advance_volumes(v0, v1, ft, dsg):
    """Each compartment's volume after the step's volume ``dsg`` [L] (``v1``); False
    when one would empty."""
    for j in range(v0.shape[0]):
        v1[j] = v0[j] + ft[j] * dsg
        if v1[j] <= 0.0:
            return False
    return True


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _truth_snapshot(m, v0, b, m0, b0):
    """The alveolar concentrations and body contents at a step's start (for the truth)."""
    for j in range(m.shape[0]):
        m0[j] = m[j] / v0[j]
    for kk in range(b.shape[0]):
        b0[kk] = b[kk]


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _truth_between(first, stop, time, scum, t0, h, m0, m, v1, b0, b, fa_s, b_s, qj, qk, ivs,
                   iqt, qs, lam, truth_fa, truth_blood):
    """The truth at the samples ``first .. stop - 1`` inside a step of ``h`` [s] from
    ``t0``: concentrations (not amounts) interpolated, as the parametric kernel."""
    for s in range(first, stop):
        w1 = (time[s] - t0) / h if h > 0.0 else 1.0
        if w1 > 1.0 or scum[s] < 0.0:
            w1 = 1.0
        for j in range(m.shape[0]):
            fa_s[j] = m0[j] + (m[j] / v1[j] - m0[j]) * w1
        for kk in range(b.shape[0]):
            b_s[kk] = b0[kk] + (b[kk] - b0[kk]) * w1
        _record_truth(s, fa_s, b_s, qj, qk, ivs, iqt, qs, lam, truth_fa, truth_blood)


@njit(cache=True, error_model="numpy", fastmath=_FMA, _nrt=False)
def _driven_loop(vm, qt, qs, lam, vbar, ft, qj, qk, vstar, time, flow, fi, steps, send, scum,
                 need, init_f, out_f, truth_fa, truth_blood, cons, y, y0, m, b, m0, b0, wk, bk,
                 coef, v0, v1, fa_s, b_s, apoly, w):
    """The step loop of :func:`simulate_driven` (no allocation, no reference counting)."""
    n = vbar.shape[0]
    ns = time.shape[0]
    rec_truth = truth_fa.shape[0] == ns
    every = need.shape[0] != ns
    iqt = 1.0 / qt
    ivm = 1.0 / vm
    ivs = bk[_IVS]
    _initial_state(y, m, b, vbar, vstar, init_f, lam, False)
    for j in range(n):
        v0[j] = vbar[j]
    cons[0] = 0.0
    cons[1] = 0.0
    cons[2] = _content(y, m, b, vm)
    along_inspiration = True  # y is ordered mouth first (see _chain_step)
    out_f[0] = np.nan if not (every or need[0]) else (fi[0] if flow[0] > 0.0 else y[0])
    if rec_truth:
        for j in range(n):
            fa_s[j] = m[j] / v0[j]
        _record_truth(0, fa_s, b, qj, qk, ivs, iqt, qs, lam, truth_fa, truth_blood)
    done = 0
    t0 = time[0]
    for k in range(steps.shape[0]):
        t1 = steps[k, _SC_T1]
        h = steps[k, _SC_H]
        dsg = steps[k, _SC_DV]
        se = send[k]
        if not _advance_volumes(v0, v1, ft, dsg):
            return STATUS_NEGATIVE_VOLUME
        if dsg != 0.0 and (dsg > 0.0) != along_inspiration:
            _reverse(y)
            along_inspiration = dsg > 0.0
        # samples inside an expiration read the mouth from the step's closed form
        inner = dsg < 0.0 and _closed_form_wanted(flow, scum, need, every, done + 1, se + 1)
        if inner:
            for i in range(ND):
                y0[i] = y[i]
        if rec_truth:
            _truth_snapshot(m, v0, b, m0, b0)
        ds = abs(dsg)
        _phase_step(y, m, b, v0, v1, ds, steps[k, _SC_FI0], steps[k, _SC_FIM],
                    steps[k, _SC_FI1], steps[k, _SC_THETA], h, vm, wk, bk, iqt, qs, lam, coef,
                    w, cons)
        if inner:
            _mouth_setup(y0, cons, ds * ivm, apoly)
        _step_mouth(out_f, flow, fi, scum, need, every, done + 1, se + 1, inner, apoly, y0,
                    ivm, y[0] if along_inspiration else y[ND - 1])
        if rec_truth:
            _truth_between(done + 1, se + 1, time, scum, t0, h, m0, m, v1, b0, b, fa_s, b_s,
                           qj, qk, ivs, iqt, qs, lam, truth_fa, truth_blood)
        if se > done:
            done = se
        for j in range(n):
            v0[j] = v1[j]
        t0 = t1
    cons[3] = _content(y, m, b, vm)
    return STATUS_OK


@njit(cache=True, error_model="numpy", fastmath=_FMA)
def simulate_driven(vm, qt, qs, lam, vbar, ft, qj, qk, vstar, time, flow, fi, steps, send, scum,
                    need, init_f, out_f, truth_fa, truth_blood, cons):
    """Drive the model with a sampled mouth flow and inspired concentration.

    The steps are those of :func:`driven_schedule` (``steps``, ``send``,
    ``scum``). Within a step the chain is solved exactly for an input
    quadratic in volume (the inspired concentration at 0, half and all of the
    step's volume during inspiration; the alveolar mixture during
    expiration), and the alveolar and body compartments by the implicit
    trapezoidal rule (see the module notes), as in the parametric kernel. The
    mouth concentration is ``fi`` while the flow is positive and the mouth
    compartment otherwise: at a sample inside an expiration step from the
    closed-form solution of the step cut at the sample's volume. Ground
    truth at samples inside a step is interpolated linearly in time between
    the step ends. Compartment ``j`` starts at ``vbar[j]``, the flow is shared
    among compartments by ``ft``. ``init_f`` is the initial gas concentration
    (blood at ``lam * init_f``). ``need`` (uint8, one per sample, or empty
    for all samples) marks the samples whose mouth concentration is wanted;
    the others are NaN. Returns a status code.
    """
    n = vbar.shape[0]
    nk = qk.shape[0]
    wk, bk = _blocks(qj, qk, vstar)
    coef = np.empty(_NCOEF)
    coef[_KEY] = -1.0  # no D yet
    return _driven_loop(vm, qt, qs, lam, vbar, ft, qj, qk, vstar, time, flow, fi, steps, send,
                        scum, need, init_f, out_f, truth_fa, truth_blood, cons,
                        np.empty(ND), np.empty(ND), np.empty(n), np.empty(nk), np.empty(n),
                        np.empty(nk), wk, bk, coef, np.empty(n), np.empty(n), np.empty(n),
                        np.empty(nk), np.zeros(_NPOLY + 7), np.empty(ND))
