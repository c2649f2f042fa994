"""Recirculation of the tracer through the body: the venous return of an oscillation.

The classic IST equations take the mixed-venous tracer level as constant. In a
sinusoidal steady state it is not: the arterial oscillation, filtered by the
body's tissue stores, comes back in the mixed-venous blood, damped and late.
For the body compartments ``k`` (blood-equivalent volume
``V*_k = V_b,k + κ_k V_t,k`` [L], share ``q_k`` of the blood flow), with no
shunt (the total flow equals the pulmonary capillary flow ``Q_P``; a shunt
cannot be identified from mouth signals), each compartment is a first-order
mixer, ``V*_k dC_k/dt = q_k Q_P (C_a - C_k)``, and the mixed-venous content is
``C_v̄ = Σ_k q_k C_k``. For ``C_a = Re{c_a e^{iωt}}`` this gives
``C_v̄ = Re{H(ω) c_a e^{iωt}}`` with the transfer function

.. math::

    H(ω) = \\sum_k \\frac{q_k}{1 + i ω τ_k}, \\qquad τ_k = \\frac{V^*_k}{q_k Q_P}.

The phase convention is ``e^{+iωt}``: a lag is a negative argument of ``H``
(``Im H < 0``). For the standard 70 kg man at ``Q_P`` = 5 L/min and a 180 s
period, ``|H|`` ≈ 0.16 and the venous return lags the arterial oscillation by
about 78°; at 60 s, ``|H|`` ≈ 0.05.

:func:`solve_with_recirculation` is the fixed-point iteration both classic
methods use: the correction depends on ``Q_P`` through ``τ_k``, so the fit is
solved with ``H = 0``, then again with ``H`` at the new ``Q_P``, until ``Q_P``
changes by less than :data:`QP_TOL`.
"""

from __future__ import annotations

import cmath
import functools
import math
from collections.abc import Callable

import numpy as np

from istlung.errors import IstlungError, fail
from istlung.parameters import Body, standard_body

#: Allowed values of the ``recirculation`` option.
RECIRCULATION_MODES = ("standard", "none")

#: Convergence tolerance of the Q_P iteration [L/min].
QP_TOL = 1e-6

#: Most fits of the Q_P iteration (the first, with H = 0, included).
MAX_ITERATIONS = 50


def check_mode(recirculation) -> str:
    """Return the normalised ``recirculation`` option or raise naming the allowed values."""
    mode = recirculation.strip().lower() if isinstance(recirculation, str) else recirculation
    if mode not in RECIRCULATION_MODES:
        raise fail("recirculation", recirculation,
                   "allowed are " + ", ".join(repr(m) for m in RECIRCULATION_MODES))
    return mode


@functools.lru_cache(maxsize=1)
def _standard_body():
    """The standard body, built once (a Body is immutable)."""
    return standard_body()


def _body(body):
    if body is None:
        return _standard_body()
    if isinstance(body, Body):
        return body
    if isinstance(body, dict):
        return Body(**body)
    raise IstlungError(f"body must be an istlung Body (or its keyword arguments as a dict); "
                       f"got {type(body).__name__}")


def body_transfer(omega: float, qp: float, body=None) -> complex:
    """Transfer function from arterial to mixed-venous tracer content.

    Parameters
    ----------
    omega : float, [rad/s]
        Angular frequency ``ω = 2π / T_f`` (``ω = 0`` gives ``H = 1``).
    qp : float, [L/min]
        Pulmonary capillary blood flow ``Q_P``, taken as the total blood flow
        through the body (no shunt); must be > 0.
    body : Body, optional
        Body compartments (:class:`istlung.Body`, or its keyword arguments as
        a dict); default the standard 70 kg man
        (:func:`istlung.parameters.standard_body`).

    Returns
    -------
    complex
        ``H(ω) = Σ_k q_k / (1 + iω τ_k)``, ``τ_k = V*_k / (q_k Q_P)`` [s]
        (``Q_P`` in L/s here), phase convention ``e^{+iωt}`` (``Im H < 0``:
        the venous return lags). A compartment with ``q_k = 0`` contributes
        nothing.

    Raises
    ------
    IstlungError
        ``omega`` negative or not finite, ``qp`` not a finite number > 0, or
        ``body`` not a Body.

    Examples
    --------
    >>> import math
    >>> h = body_transfer(2 * math.pi / 180.0, 5.0)
    >>> round(abs(h), 2)
    0.16
    """
    w, q, b = _checked(omega, qp, body)
    return _transfer(w, q, *_flowing_floats(b))


def _checked(omega, qp, body) -> tuple[float, float, Body]:
    """``omega`` [rad/s] and ``qp`` [L/min] as floats and the Body, or the errors
    of :func:`body_transfer`."""
    w = float(omega)
    if not (math.isfinite(w) and w >= 0.0):
        raise fail("omega", omega, "must be a finite number >= 0 [rad/s]")
    q = float(qp)
    if not (math.isfinite(q) and q > 0.0):
        raise fail("qp", qp, "must be a finite number > 0 [L/min]")
    return w, q, _body(body)


#: Most compartments whose transfer function is summed in scalar arithmetic (beyond,
#: NumPy's sum does it; the order of the additions below is NumPy's up to here).
_SCALAR_COMPARTMENTS = 64


def _transfer(omega: float, qp: float, frac: tuple, vstar: tuple) -> complex:
    """:func:`body_transfer` of checked arguments, from the compartments' flow
    fractions and volumes as floats (:func:`_flowing_floats`).

    Scalar arithmetic, a few microseconds: the terms ``q_k / (1 + iωτ_k)`` by
    Smith's division and their sum in the order of NumPy's pairwise sum, so
    that ``H`` has the same bits as ``np.sum(frac / (1 + 1j * ω * τ))``.
    """
    m = len(frac)
    if m > _SCALAR_COMPARTMENTS:
        f, v = np.asarray(frac), np.asarray(vstar)
        return complex(np.sum(f / (1.0 + 1j * omega * (v / (f * (qp / 60.0))))))
    s = qp / 60.0
    re, im = [], []
    for q, v in zip(frac, vstar, strict=True):
        r, i = _quotient(q, 0.0, 1.0, omega * (v / (q * s)))   # q_k / (1 + i ω τ_k)
        re.append(r)
        im.append(i)
    return complex(_pairwise(re), _pairwise(im))


def _pairwise(x: list) -> float:
    """Sum of up to :data:`_SCALAR_COMPARTMENTS` floats in the order of NumPy's
    pairwise sum of a complex array's parts: sequential below 4 terms, else 4
    running sums combined as ``(r0 + r1) + (r2 + r3)``, then the rest in turn."""
    m = len(x)
    if m < 4:
        tot = -0.0
        for v in x:
            tot += v
        return tot
    r0, r1, r2, r3 = x[0], x[1], x[2], x[3]
    i = 4
    stop = m - m % 4
    while i < stop:
        r0 += x[i]
        r1 += x[i + 1]
        r2 += x[i + 2]
        r3 += x[i + 3]
        i += 4
    tot = (r0 + r1) + (r2 + r3)
    while i < m:
        tot += x[i]
        i += 1
    return tot


def _time_constants(qp: float, body) -> tuple[np.ndarray, np.ndarray]:
    """Flow fractions ``q_k`` > 0 and time constants ``τ_k = V*_k / (q_k Q_P)`` [s]."""
    frac, vstar = _flowing(_body(body))
    return frac, vstar / (frac * (qp / 60.0))


@functools.lru_cache(maxsize=64)
def _flowing(b) -> tuple[np.ndarray, np.ndarray]:
    """Flow fractions ``q_k`` and volumes ``V*_k`` [L] of the compartments with flow
    (a compartment without flow returns nothing), per body (read-only arrays)."""
    frac = np.asarray(b.flow_fraction, dtype=float)
    vstar = np.asarray(b.effective_volume, dtype=float)
    keep = frac > 0.0
    frac, vstar = frac[keep], vstar[keep]
    frac.setflags(write=False)
    vstar.setflags(write=False)
    return frac, vstar


@functools.lru_cache(maxsize=64)
def _flowing_floats(b) -> tuple[tuple, tuple]:
    """:func:`_flowing` as tuples of floats (for :func:`_transfer`)."""
    frac, vstar = _flowing(b)
    return tuple(float(x) for x in frac), tuple(float(x) for x in vstar)


def body_transfer_slope(omega: float, qp: float, body=None) -> complex:
    """Derivative ``dH/dQ_P`` of :func:`body_transfer` [1/(L/min)].

    With ``dτ_k/dQ_P = -τ_k / Q_P``:
    ``dH/dQ_P = Σ_k q_k iωτ_k / (Q_P (1 + iωτ_k)²)``. Used to propagate the
    uncertainty of ``Q_P`` through ``H``.

    Parameters
    ----------
    omega : float, [rad/s]
    qp : float, [L/min]
    body : Body, optional

    Returns
    -------
    complex, [1/(L/min)]
    """
    w, q, b = _checked(float(omega), float(qp), body)  # the checks of body_transfer
    frac, vstar = _flowing_floats(b)
    if len(frac) > _SCALAR_COMPARTMENTS:
        frac, tau = _time_constants(q, b)
        x = 1j * w * tau
        return complex(np.sum(frac * x / (1.0 + x) ** 2)) / q
    # np.sum(frac * x / (1 + x)**2), x = iωτ_k, operation for operation (as _transfer)
    s = q / 60.0
    re, im = [], []
    for fk, vk in zip(frac, vstar, strict=True):
        wt = w * (vk / (fk * s))
        r, i = _quotient(0.0, fk * wt, 1.0 - wt * wt, wt + wt)
        re.append(r)
        im.append(i)
    return complex(_pairwise(re), _pairwise(im)) / q


def _quotient(ar: float, ai: float, br: float, bi: float) -> tuple[float, float]:
    """``(ar + i ai) / (br + i bi)`` by Smith's method as NumPy divides complex
    arrays (the reciprocal of the scaled denominator, then products); the
    denominator is not zero (here ``1 + iωτ`` and ``(1 + iωτ)²``)."""
    if abs(br) >= abs(bi):
        rat = bi / br
        scl = 1.0 / (br + bi * rat)
        return (ar + ai * rat) * scl, (ai - ar * rat) * scl
    rat = br / bi
    scl = 1.0 / (bi + br * rat)
    return (ar * rat + ai) * scl, (ai * rat - ar) * scl


def solve_with_recirculation(solve: Callable[[complex], float], omega: float, body=None,
                             mode: str = "standard") -> tuple[float, complex, int, str]:
    """Fixed-point iteration of a fit whose venous correction depends on its own ``Q_P``.

    Parameters
    ----------
    solve : callable
        ``solve(h) -> qp``: runs the fit with transfer function ``h`` and
        returns its ``Q_P`` [L/min].
    omega : float, [rad/s]
        Angular forcing frequency.
    body : Body, optional
        Body of :func:`body_transfer`.
    mode : {"standard", "none"}
        ``"none"``: one fit with ``h = 0``.

    Returns
    -------
    qp : float, [L/min]
        ``Q_P`` of the last fit.
    h : complex
        ``H`` used by the last fit (0 for ``"none"``).
    iterations : int
        Fits run (1 for ``"none"``).
    warning : str
        Empty, or why the correction is incomplete: no convergence within
        :data:`MAX_ITERATIONS` fits, or a ``Q_P <= 0`` for which the body has
        no transfer function (the last fit then used ``h = 0``).

    Notes
    -----
    Starting from ``h = 0``, each step fits with ``h = H(ω; Q_P)`` at the
    previous ``Q_P``, and stops when ``|ΔQ_P| <`` :data:`QP_TOL` L/min. ``H``
    varies slowly with ``Q_P`` (``|H|`` ≈ 0.16 at 180 s), so the map is a
    strong contraction and 3-5 fits suffice.
    """
    mode = check_mode(mode)
    h = 0j
    qp = float(solve(h))
    if mode == "none":
        return qp, h, 1, ""
    b = _body(body)
    flowing = None
    for it in range(2, MAX_ITERATIONS + 1):
        if not (math.isfinite(qp) and qp > 0.0):
            if h != 0j:  # the last fit used a correction: fall back to the uncorrected fit
                qp, it = float(solve(0j)), it
            else:
                it -= 1
            return qp, 0j, it, (
                f"recirculation correction not applied: the fit gives Qp = {qp:.4g} L/min, "
                "for which the body has no transfer function (Qp must be > 0)")
        if flowing is None:
            h = body_transfer(omega, qp, b)      # checks omega and the body once
            flowing = _flowing_floats(b)
        else:
            h = _transfer(float(omega), qp, *flowing)
        new = float(solve(h))
        if abs(new - qp) < QP_TOL:
            return new, h, it, ""
        qp = new
    return qp, h, MAX_ITERATIONS, (
        f"recirculation correction did not converge in {MAX_ITERATIONS} fits (last change "
        f"of Qp above {QP_TOL:g} L/min): the result is the last iterate")


def transfer_diagnostics(mode: str, h: complex, iterations: int) -> dict:
    """The diagnostics keys of a recirculation-corrected fit.

    Returns
    -------
    dict
        ``recirculation`` (the mode), ``h_abs`` (``|H|``), ``h_phase_deg``
        (``arg H`` [deg], negative for a lag), ``recirculation_iterations``.
    """
    return dict(recirculation=mode, h_abs=abs(h),
                h_phase_deg=math.degrees(cmath.phase(h)) if h != 0j else 0.0,
                recirculation_iterations=int(iterations))
