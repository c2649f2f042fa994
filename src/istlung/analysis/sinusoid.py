"""Continuous-ventilation sinusoid method, with or without venous recirculation."""

from __future__ import annotations

import math

import numpy as np

from istlung.analysis import _fit_kernels, _kernels
from istlung.analysis.breaths import fresh_per_row
from istlung.analysis.recirculation import (
    _SCALAR_COMPARTMENTS,
    _body,
    _flowing,
    body_transfer_slope,
    check_mode,
    solve_with_recirculation,
    transfer_diagnostics,
)
from istlung.errors import IstlungError
from istlung.parameters.protocol import OSTWALD_N2O


def resolve_body(body):
    """The Body of the recirculation correction: None for the standard one (built once),
    a Body or dict as :func:`~istlung.analysis.recirculation.body_transfer` takes it."""
    return _body(body)


def n_coefficients(drift: bool, others: int = 0) -> int:
    """Number of fitted coefficients per series (mean, sine, cosine, drift, and a sine
    and a cosine for each of ``others`` further forcing frequencies)."""
    return (4 if drift else 3) + 2 * int(others)


def _cond_sym(a: np.ndarray) -> float:
    """Condition number of a symmetric positive semi-definite matrix (eigenvalue
    ratio; infinite when singular)."""
    ev = np.linalg.eigvalsh(a)
    return float(ev[-1] / ev[0]) if ev[0] > 0.0 else float("inf")


#: Frobenius condition bound ``|A|_F |A⁻¹|_F`` below which :func:`_conditioned_inverse`
#: takes a matrix as conditioned without its eigenvalues (100 times below the
#: limit of 1e12: the computed inverse is accurate to far better than that); the
#: compiled fit's (:data:`istlung.analysis._fit_kernels.FROBENIUS_BOUND`).
FROBENIUS_BOUND = _fit_kernels.FROBENIUS_BOUND


def _conditioned_inverse(a: np.ndarray, limit: float = 1e12) -> np.ndarray | None:
    """``numpy.linalg.inv(a)`` of a symmetric positive semi-definite matrix whose
    condition number (:func:`_cond_sym`) is at most ``limit``, None when it is above.

    The eigenvalue ratio (the 2-norm condition number) is at most the Frobenius
    one, ``|A|_F |A⁻¹|_F``: when that, from the inverse, is below
    :data:`FROBENIUS_BOUND` the eigenvalues are not computed (a fit's design is
    far from singular); otherwise the decision is :func:`_cond_sym`'s.
    """
    try:
        unit = np.linalg.inv(a)
    except np.linalg.LinAlgError:
        unit = None
    if unit is not None:
        bound = math.sqrt(float(np.vdot(a, a)) * float(np.vdot(unit, unit)))
        if bound < FROBENIUS_BOUND:
            return unit
    if _cond_sym(a) > limit:
        return None
    return np.linalg.inv(a) if unit is None else unit


def fit_sine(t, y, omega: float, *, drift: bool = True, others=()) -> dict:
    """Least-squares fit of ``M + a sin ωt + b cos ωt (+ c (t - t̄))``.

    With ``others`` (the further angular frequencies of a multi-forcing
    test), a sine and a cosine at each are fitted too, after the drift, so
    that the other sines do not leak into ``a`` and ``b``.

    Parameters
    ----------
    t : array, [s]
        Times of the values (absolute: the phase refers to ``t = 0``).
    y : array
        Values.
    omega : float, [rad/s]
        Angular frequency.
    drift : bool
        Include a linear drift, centred on the mean time ``t̄``.
    others : sequence of float, [rad/s]
        Further forcing frequencies fitted beside ``omega``.

    Returns
    -------
    dict
        ``coef`` (M, a, b[, c], then sine and cosine of each other frequency),
        ``cov`` (``s² (XᵀX)⁻¹`` with ``s² = RSS / (n - p)``), ``amplitude``
        ``sqrt(a² + b²)``, ``phase`` ``atan2(b, a)`` [rad] (so the sine part is
        ``A sin(ωt + phase)``), ``r2`` (centred), ``rmse``, ``n``.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    p = n_coefficients(drift, len(others))
    if (_fit_kernels.AVAILABLE and t.ndim == 1 and y.shape == t.shape
            and t.flags.c_contiguous and y.flags.c_contiguous):
        # compiled: one call instead of some twenty small NumPy operations, the same
        # numbers; where it finds too few values or a design it cannot take as
        # conditioned, the NumPy code below decides (and raises)
        status, coef, unit, rss, sst = _fit_kernels.sine_fit(
            _fit_kernels.BLAS, t, y, float(omega), bool(drift),
            np.asarray(others, dtype=float).reshape(-1))
        if status == _fit_kernels.OK:
            return _sine_result(coef, unit, rss, sst, t.size, p)
    cols = [np.ones_like(t), np.sin(omega * t), np.cos(omega * t)]
    if drift:
        cols.append(t - t.mean())
    for w in others:
        cols += [np.sin(w * t), np.cos(w * t)]
    x = np.column_stack(cols)
    xtx = x.T @ x
    unit = None if t.size <= p else _conditioned_inverse(xtx)
    if unit is None:
        raise IstlungError(f"the sinusoid fit needs more than {p} breaths spread over the "
                           f"forcing period; got {t.size}")
    coef = unit @ (x.T @ y)
    resid = y - x @ coef
    return _sine_result(coef, unit, float(resid @ resid), float(np.sum((y - y.mean()) ** 2)),
                        t.size, p)


def _sine_result(coef: np.ndarray, unit: np.ndarray, rss: float, sst: float, n: int,
                 p: int) -> dict:
    """The dict of :func:`fit_sine` from its coefficients, ``(XᵀX)⁻¹`` and the
    residual and centred sums of squares of ``n`` values and ``p`` coefficients."""
    s2 = rss / (n - p)
    a, b = float(coef[1]), float(coef[2])
    return dict(coef=coef, cov=s2 * unit, amplitude=math.hypot(a, b), phase=math.atan2(b, a),
                r2=1.0 - rss / sst if sst > 0.0 else float("nan"),
                rmse=math.sqrt(rss / n), n=int(n))


def _lu_2x2(a00: float, a01: float, a10: float, a11: float):
    """LU with partial pivoting of ``[[a00, a01], [a10, a11]]`` as LAPACK's
    ``dgetrf`` computes it: ``(swap, u00, u01, multiplier, u11)``, the rows
    swapped when ``|a10| > |a00|``; a zero pivot raises
    :class:`numpy.linalg.LinAlgError`."""
    a00, a01, a10, a11 = float(a00), float(a01), float(a10), float(a11)
    swap = abs(a10) > abs(a00)
    if swap:
        a00, a01, a10, a11 = a10, a11, a00, a01
    if a00 == 0.0:
        raise np.linalg.LinAlgError("Singular matrix")
    lo = a10 * (1.0 / a00)
    u11 = a11 - lo * a01
    if u11 == 0.0:
        raise np.linalg.LinAlgError("Singular matrix")
    return swap, a00, a01, lo, u11


def solve_2x2(a00: float, a01: float, a10: float, a11: float, b0: float,
              b1: float) -> tuple[float, float]:
    """Solution ``(x0, x1)`` of ``[[a00, a01], [a10, a11]] x = [b0, b1]``.

    LAPACK's ``dgesv`` (what :func:`numpy.linalg.solve` runs) in scalar
    arithmetic, operation for operation: the LU of :func:`_lu_2x2`, then the
    two triangular solves. The same bits as ``numpy.linalg.solve`` in a
    microsecond instead of ten; a zero pivot raises
    :class:`numpy.linalg.LinAlgError` as it does.
    """
    swap, u00, u01, lo, u11 = _lu_2x2(a00, a01, a10, a11)
    b0, b1 = (float(b1), float(b0)) if swap else (float(b0), float(b1))
    x1 = (b1 - lo * b0) / u11
    return (b0 - u01 * x1) / u00, x1


def inverse_2x2(a00: float, a01: float, a10: float, a11: float) -> np.ndarray:
    """Inverse of ``[[a00, a01], [a10, a11]]`` with the bits of
    :func:`numpy.linalg.inv`: the LU of :func:`_lu_2x2`, the triangular
    solves of both unit columns by products with the pivots' reciprocals (as
    the BLAS solve of several right-hand sides does). A zero pivot raises
    :class:`numpy.linalg.LinAlgError`."""
    swap, u00, u01, lo, u11 = _lu_2x2(a00, a01, a10, a11)
    d0, d1 = 1.0 / u00, 1.0 / u11
    cols = []
    for b0, b1 in ((0.0, 1.0), (1.0, 0.0)) if swap else ((1.0, 0.0), (0.0, 1.0)):
        x1 = (b1 - lo * b0) * d1
        cols.append(((b0 - u01 * x1) * d0, x1))
    return np.array([[cols[0][0], cols[1][0]], [cols[0][1], cols[1][1]]])


#: The compartments of no body (``recirculation="none"``).
_NO_BODY = np.zeros(0)

#: Allowed time stamps of the inspired series.
INSPIRED_TIMES = ("mid_breath", "mid_inspiration")

#: Lung models of the sinusoid method: the continuous-ventilation formulas
#: (the method as published, default) or the per-breath recurrence of a
#: balloon on a straw (see :func:`sinusoid_fit`, Notes).
LUNG_MODELS = ("continuous", "per_breath")


def sinusoid_fit(table, period: float, vd: float, *, ostwald: float = OSTWALD_N2O,
                 drift: bool = True, vd_se: float = 0.0,
                 inspired_time: str = "mid_breath", recirculation: str = "standard",
                 body=None, others=(), lung_model: str = "continuous",
                 fresh=None) -> dict:
    """ELV and Qp from the amplitude ratio and phase lag of the end-tidal sine.

    The end-tidal series (``fet`` at each breath's end, ``t_end``) and the
    inspired series (``fi_mean``, the flow-weighted mean inspired F of each
    breath) are fitted with ``M + a sin ωt + b cos ωt (+ linear drift)``.
    With ``R = A_E / A_I`` and the lag ``φ = phase_I - phase_E`` (wrapped to
    (-π, π]), the continuous-ventilation model gives

    .. math::

        \\dot V_A = RR (V_T - V_D), \\quad
        Q_P = \\frac{\\dot V_A (\\cos φ / R - 1)}{λ (1 - \\mathrm{Re}\\,H)}, \\quad
        ELV = \\frac{\\dot V_A \\sin φ / R + λ Q_P \\mathrm{Im}\\,H}{ω}
              - \\frac{V_T + V_D}{2}

    (the last term is the Sainsbury correction), with ``RR`` the mean breath
    rate (1 / mean breath duration), ``V_T`` the mean inspired volume of the
    valid breaths and ``H`` the body transfer function:

    * ``recirculation="standard"`` (default): ``H = H(ω; Q_P)`` of
      :func:`~istlung.analysis.recirculation.body_transfer`, the tracer that
      comes back from the body in the mixed-venous blood. ``H`` depends on
      ``Q_P``: solved from ``H = 0`` with ``H`` at the last ``Q_P`` until
      ``Q_P`` changes by less than 1e-6 L/min;
    * ``recirculation="none"``: ``H = 0``, a constant mixed-venous level, the
      classic ``Q_P = V̇_A (cos φ / R - 1) / λ`` and
      ``ELV = V̇_A sin φ / (ω R) - (V_T + V_D) / 2``.

    *Derivation.* With the alveolar gas ``ELV dF_A/dt = V̇_A (F_I - F_A) +
    λ Q_P (F_v̄ - F_A)`` and, in sinusoidal steady state, complex amplitudes
    (convention ``e^{iωt}``) ``a_I``, ``a_A`` and ``a_v̄ = H a_A``:
    ``iω ELV a_A = V̇_A (a_I - a_A) + λ Q_P (H - 1) a_A``. The sine fits give
    ``a_I / a_A = e^{iφ} / R`` (``φ > 0``: the alveolar sine lags the
    inspired one). The real part gives
    ``0 = V̇_A (cos φ / R - 1) - λ Q_P (1 - Re H)``, the imaginary part
    ``ω ELV = V̇_A sin φ / R + λ Q_P Im H``. The venous return lags
    (``Im H < 0``), so it lowers the ELV that the phase lag alone implies,
    and ``Re H > 0`` raises ``Q_P``: without the correction, a recirculating
    body reads as a larger lung with less blood flow.

    Parameters
    ----------
    table : DataFrame
        :func:`~istlung.analysis.breaths.breath_table` of the analysis window;
        invalid breaths are ignored.
    period : float, [s]
        Forcing period ``T_f``; ``ω = 2π / T_f``.
    vd : float, [L]
        Serial deadspace.
    ostwald : float, [-]
        Blood-gas partition coefficient ``λ``.
    drift : bool
        Fit a linear drift in both series.
    vd_se : float, [L]
        Standard error of ``vd``, propagated into the results.
    inspired_time : {"mid_breath", "mid_inspiration"}
        Time stamp of a breath's inspired value: the middle of the breath,
        ``(t_start + t_end) / 2`` (default), or the middle of its inspiration,
        ``(t_start + t_exp) / 2``. See Notes.
    recirculation : {"standard", "none"}
        Mixed-venous model, see above.
    body : Body, optional
        Body compartments of the transfer function; default the standard
        70 kg man.
    others : sequence of float, [s]
        The other forcing periods of a multi-forcing test: their sines are
        fitted beside this period's in both series (:func:`fit_sine`), and
        the formulas above, which hold frequency by frequency for a linear
        lung, give this period's ELV and Qp.
    lung_model : {"continuous", "per_breath"}
        ``"continuous"`` (default): the formulas above. ``"per_breath"``: the
        per-breath recurrence of Notes, *Per-breath lung model*, which needs
        ``fresh``.
    fresh : array, [L], optional
        :func:`~istlung.analysis.breaths.fresh_inspired_integral` per row of
        ``table`` (for ``lung_model="per_breath"``).

    Returns
    -------
    dict
        ``elv`` [L], ``qp`` [L/min], ``elv_se`` [L], ``qp_se`` [L/min],
        ``ratio`` R, ``phase_lag`` φ [rad], ``va_dot`` [L/min], ``rr``
        [breaths/min], ``vt`` [L], ``r2_et``, ``r2_insp``, ``rmse_et``,
        ``n`` (breaths used), ``amplitude_et``, ``amplitude_insp`` [fraction],
        ``recirculation``, ``h_abs``, ``h_phase_deg`` (``arg H`` [deg]),
        ``recirculation_iterations`` (evaluations of the formulas) and
        ``warnings`` (list of str: an incomplete correction).

    Notes
    -----
    *Time stamp of the inspired series.* The continuous-ventilation equations
    describe a lung whose concentration moves continuously; the tidal lung
    is sampled once per breath. For a balloon-on-a-straw lung without blood
    (end-tidal ``F'_n`` after inspired ``F_I,n``, volumes ``V_A``, ``V_D``,
    ``V_T``) the recurrence ``(V_A + V_T) F'_n = (V_A + V_D) F'_{n-1} +
    (V_T - V_D) F_I,n`` gives, with the inspired value stamped ``Δ`` before
    the end-tidal value and ``θ = ω T_b``,
    ``e^{iφ}/R = e^{iωΔ} [1 + (V_A + V_D)(1 - e^{-iθ}) / (V_T - V_D)]``.
    With ``Δ = T_b / 2`` (the inspired value at mid-breath) this is
    ``e^{iθ/2} + 2i sin(θ/2) (V_A + V_D) / (V_T - V_D)``: the lung-volume
    term is purely imaginary, ``cos φ / R = cos(θ/2) ≈ 1`` (no spurious
    ``Q_P``), and ``V̇_A sin φ / (ω R) ≈ V_A + (V_T + V_D) / 2``, which is
    exactly what the Sainsbury correction removes. Any other stamp shifts the
    phase by ``ω (Δ - T_b/2)``, which adds about ``(V̇_A + λ Q_P)(Δ - T_b/2)``
    to ELV and biases ``Q_P``: mid-inspiration (``Δ = T_b - t_I/2``) adds
    about 0.2 L for the ``normal`` subject and drives ``Q_P`` negative at a
    60 s period. Hence the default ``"mid_breath"``.
    For a sine, the flow-weighted mean over a constant-flow inspiration equals
    the value at mid-inspiration up to ``sinc(ω t_I / 2)`` (1 - 2e-3 at
    ``t_I`` = 2 s, 60 s period); its amplitude is used as the inspired one.

    *Per-breath lung model* (``lung_model="per_breath"``). The tidal lung is
    a balloon on a straw sampled once per breath: with the end-tidal value
    ``F'_n`` at the end ``t_n`` of breath ``n``, the fresh gas of the breath
    (its last ``V_T - V_D`` litres, mean concentration ``F_f,n`` from the
    fresh-gas integral) and the uptake over the breath,
    ``(V_A + V_T) F'_n = (V_A + V_D) F'_{n-1} + (V_T - V_D) F_f,n +
    λ Q_P T (F_v̄,n - F'_n)``, the recurrence the tidal method fits breath
    by breath. In sinusoidal steady state, with the complex amplitudes ``A``
    of the end-tidal fit and ``I`` of the fresh-gas series (stamped at the
    middle of the fresh inflow, ``t_start + t_I (1 + V_D / V_T) / 2`` for a
    constant flow), ``θ = ω T`` and ``δ`` the mean time from that stamp to
    the breath's end,

    .. math::

        V_A (1 - e^{-iθ}) + λ Q_P T (1 - H e^{-iθ/2})
        = (V_T - V_D) \\frac{I}{A} e^{-iωδ} - V_T + V_D e^{-iθ}

    (the venous level at mid-breath, as in the tidal method), two real
    equations for ``(V_A, Q_P)``; ``ELV = V_A`` (the recurrence accounts for
    the deadspace itself: no Sainsbury term). It removes the once-per-breath
    sampling bias of the continuous formulas (at 60 s, ``normal``: Qp
    -28 % becomes +1.5 %). Standard errors by central differences of the
    solution in the same five parameters as below.

    Standard errors are first order: the gradients of Qp and ELV with respect
    to the sine and cosine coefficients of both fits, and to ``V_D``, are
    combined with their covariance (the two fits' ``s² (XᵀX)⁻¹`` blocks, taken
    as independent, and ``vd_se²``), with the dependence of ``H`` on ``Q_P``
    (:func:`~istlung.analysis.recirculation.body_transfer_slope`) included.
    ``RR`` and ``V_T`` are treated as exact.

    *Short periods.* At a 60 s period a 5 s breath is ``θ = ω T_b`` = 30° of
    forcing, and ``Q_P`` (from the small difference ``cos φ / R - 1``) comes
    out about 28 % low for the ``normal`` subject, with or without the
    recirculation correction (the body returns only 5 % of the oscillation
    at 60 s, ``Re H`` ≈ 0.004). Two approximations of the continuous model
    add up to it: the lung is sampled once per breath (the per-breath
    recurrence of the balloon on a straw gives ``cos φ / R ≈ cos(θ/2)
    (1 + λ Q_P / V̇_A)``), and the alveoli receive only the first
    ``V_T - V_D`` of each inspiration, whose centre is ``ω t_I V_D / (2 V_T)``
    (1.3° at 60 s) earlier than the mid-inspiration value the inspired series
    holds; ``Q_P`` is so sensitive to the phase that this small lag matters.
    For the ``normal`` recording at 60 s, solving the per-breath recurrence
    in sinusoidal steady state instead of the continuous model removes about
    12 of the 28 percentage points, and taking the fresh-gas integral of each
    breath as the inspired series the remaining 17 (Qp +1.4 %). Both effects
    vanish as ``ω T_b → 0``: at 180 s the bias is within the 5 % asked of the
    method.

    References
    ----------
    Hahn C.E.W. et al., J Appl Physiol 1993; Gavaghan D.J. & Hahn C.E.W.,
    Respir Physiol 1995; Sainsbury M.C. et al., Br J Anaesth 1997.
    """
    period = float(period)
    if not (math.isfinite(period) and period > 0.0):
        raise IstlungError(f"period = {period!r} is invalid: must be > 0 [s]")
    if inspired_time not in INSPIRED_TIMES:
        raise IstlungError(f"inspired_time = {inspired_time!r} is invalid: allowed are "
                           + ", ".join(repr(x) for x in INSPIRED_TIMES))
    if lung_model not in LUNG_MODELS:
        raise IstlungError(f"lung_model = {lung_model!r} is invalid: allowed are "
                           + ", ".join(repr(x) for x in LUNG_MODELS))
    if lung_model == "per_breath":
        return _per_breath_fit(table, fresh, period, vd, ostwald=ostwald, drift=drift,
                               vd_se=vd_se, recirculation=recirculation, body=body,
                               others=others)
    ok = np.asarray(table["valid"], dtype=bool)
    cols = ("t_start", "t_exp", "t_end", "fet", "fi_mean", "vi_l", "duration_s")
    v = {c: np.asarray(table[c], dtype=float)[ok] for c in cols}
    fin = np.all([np.isfinite(x) for x in v.values()], axis=0)
    v = {c: x[fin] for c, x in v.items()}
    omega = 2.0 * math.pi / period
    ws = tuple(2.0 * math.pi / float(x) for x in others)
    fe = fit_sine(v["t_end"], v["fet"], omega, drift=drift, others=ws)
    t_insp = v["t_end"] if inspired_time == "mid_breath" else v["t_exp"]
    fi = fit_sine(0.5 * (v["t_start"] + t_insp), v["fi_mean"], omega, drift=drift, others=ws)
    if fi["amplitude"] <= 0.0 or fe["amplitude"] <= 0.0:
        raise IstlungError("the sinusoid fit found no oscillation at the forcing period")
    ratio = fe["amplitude"] / fi["amplitude"]
    phi = (fi["phase"] - fe["phase"] + math.pi) % (2.0 * math.pi) - math.pi
    tb = float(np.mean(v["duration_s"]))
    vt = float(np.mean(v["vi_l"]))
    va_dot = (vt - vd) / tb  # [L/s]
    u, w = math.cos(phi) / ratio, math.sin(phi) / ratio
    mode = check_mode(recirculation)
    if mode == "standard":
        body = resolve_body(body)

    def qp_of(h: complex) -> float:  # [L/s]
        return va_dot * (u - 1.0) / ostwald / (1.0 - h.real)

    _, h, iterations, warning = solve_with_recirculation(lambda h: 60.0 * qp_of(h), omega,
                                                         body, mode)
    qp = qp_of(h)
    # dH/dQ_P [1/(L/s)]: Q_P (1 - Re H(Q_P)) = V̇_A (u - 1) / λ is solved for Q_P
    hp = 60.0 * body_transfer_slope(omega, 60.0 * qp, body) if h != 0j else 0j
    scale = 1.0 / (1.0 - h.real - qp * hp.real)
    elv = (va_dot * w + ostwald * qp * h.imag) / omega - 0.5 * (vt + vd)

    # first-order propagation: parameters (aE, bE, aI, bI, vd)
    ae, be = fe["coef"][1], fe["coef"][2]
    ai, bi = fi["coef"][1], fi["coef"][2]
    a2e, a2i = ae * ae + be * be, ai * ai + bi * bi
    d_ratio = np.array([ratio * ae / a2e, ratio * be / a2e, -ratio * ai / a2i,
                        -ratio * bi / a2i, 0.0])
    d_phi = np.array([be / a2e, -ae / a2e, -bi / a2i, ai / a2i, 0.0])
    d_va = np.array([0.0, 0.0, 0.0, 0.0, -1.0 / tb])
    g_qp = scale * (-va_dot * u / ratio * d_ratio - va_dot * w * d_phi
                    + (u - 1.0) * d_va) / ostwald
    g_elv = (-va_dot * w / (omega * ratio) * d_ratio + va_dot * u / omega * d_phi
             + w / omega * d_va + ostwald * (h.imag + qp * hp.imag) / omega * g_qp)
    g_elv[4] -= 0.5
    cov = np.zeros((5, 5))
    cov[0:2, 0:2] = fe["cov"][1:3, 1:3]
    cov[2:4, 2:4] = fi["cov"][1:3, 1:3]
    cov[4, 4] = float(vd_se) ** 2
    return dict(
        elv=float(elv),
        qp=float(qp) * 60.0,
        elv_se=float(np.sqrt(g_elv @ cov @ g_elv)),
        qp_se=float(np.sqrt(g_qp @ cov @ g_qp)) * 60.0,
        ratio=float(ratio),
        phase_lag=float(phi),
        va_dot=float(va_dot) * 60.0,
        rr=60.0 / tb,
        vt=vt,
        r2_et=fe["r2"],
        r2_insp=fi["r2"],
        rmse_et=fe["rmse"],
        n=fe["n"],
        amplitude_et=fe["amplitude"],
        amplitude_insp=fi["amplitude"],
        lung_model="continuous",
        **transfer_diagnostics(mode, h, iterations),
        warnings=[warning] if warning else [],
    )


def _per_breath_fit(table, fresh, period: float, vd: float, *, ostwald: float, drift: bool,
                    vd_se: float, recirculation: str, body, others) -> dict:
    """The sinusoid method with the per-breath lung model (see :func:`sinusoid_fit`)."""
    if fresh is None:
        raise IstlungError("lung_model='per_breath' needs the fresh-gas integral of each "
                           "breath (fresh=...)")
    fresh = fresh_per_row(fresh, table)
    cols = ("t_start", "t_exp", "t_end", "fet", "vi_l", "duration_s")
    v = {c: np.asarray(table[c], dtype=float) for c in cols}
    if not others and _fit_kernels.AVAILABLE:
        out = _compiled_per_breath(np.asarray(table["valid"], dtype=bool), v, fresh, period, vd,
                                   ostwald=ostwald, drift=drift, vd_se=vd_se,
                                   recirculation=recirculation, body=body)
        if out is not None:
            return out
    # the valid, finite breaths with vi > vd, the time and level of their fresh gas
    rows, t_fresh, f_fresh = _kernels.per_breath_rows(
        np.asarray(table["valid"], dtype=bool), *v.values(), fresh, float(vd))
    v = {c: v[c][rows] for c in ("t_end", "fet", "vi_l", "duration_s")}
    omega = 2.0 * math.pi / period
    ws = tuple(2.0 * math.pi / float(x) for x in others)
    fe = fit_sine(v["t_end"], v["fet"], omega, drift=drift, others=ws)
    ff = fit_sine(t_fresh, f_fresh, omega, drift=drift, others=ws)
    if fe["amplitude"] <= 0.0 or ff["amplitude"] <= 0.0:
        raise IstlungError("the sinusoid fit found no oscillation at the forcing period")
    tb = float(np.mean(v["duration_s"]))
    vt = float(np.mean(v["vi_l"]))
    delta = float(np.mean(v["t_end"] - t_fresh))
    theta = omega * tb
    back = complex(math.cos(theta), -math.sin(theta))  # e^{-iθ}
    half = complex(math.cos(theta / 2), -math.sin(theta / 2))
    mode = check_mode(recirculation)

    c0 = 1.0 - back
    shift = complex(math.cos(omega * delta), -math.sin(omega * delta))  # e^{-iωδ}

    def rhs_of(params) -> complex:
        """Right-hand side of the recurrence for (aE, bE, aI, bI, vd); not of H."""
        ae, be, ai, bi, d = params
        z = complex(bi, -ai) / complex(be, -ae) * shift
        return (vt - d) * z - vt + d * back

    def solution(rhs: complex, h: complex) -> tuple[float, float]:
        c1 = ostwald * tb * (1.0 - h * half)
        return solve_2x2(c0.real, c1.real, c0.imag, c1.imag, rhs.real, rhs.imag)  # [L], [L/s]

    p0 = np.array([fe["coef"][1], fe["coef"][2], ff["coef"][1], ff["coef"][2], vd])
    rhs0 = rhs_of(p0)
    _, h, iterations, warning = solve_with_recirculation(
        lambda h: 60.0 * solution(rhs0, h)[1], omega, body, mode)
    elv, qp = solution(rhs0, h)
    # first-order errors: central differences in (aE, bE, aI, bI, vd), H held
    grads = np.zeros((2, 5))
    for k in range(5):
        step = 1e-6 * max(abs(p0[k]), 1e-6)
        up, dn = p0.copy(), p0.copy()
        up[k] += step
        dn[k] -= step
        (ua, ub), (da, db) = solution(rhs_of(up), h), solution(rhs_of(dn), h)
        grads[0, k] = (ua - da) / (2 * step)
        grads[1, k] = (ub - db) / (2 * step)
    cov = np.zeros((5, 5))
    cov[0:2, 0:2] = fe["cov"][1:3, 1:3]
    cov[2:4, 2:4] = ff["cov"][1:3, 1:3]
    cov[4, 4] = float(vd_se) ** 2
    ratio = fe["amplitude"] / ff["amplitude"]
    phi = (ff["phase"] - fe["phase"] + math.pi) % (2.0 * math.pi) - math.pi
    return dict(
        elv=elv, qp=qp * 60.0,
        elv_se=float(np.sqrt(grads[0] @ cov @ grads[0])),
        qp_se=float(np.sqrt(grads[1] @ cov @ grads[1])) * 60.0,
        ratio=float(ratio), phase_lag=float(phi), va_dot=(vt - vd) / tb * 60.0,
        rr=60.0 / tb, vt=vt, r2_et=fe["r2"], r2_insp=ff["r2"], rmse_et=fe["rmse"],
        n=fe["n"], amplitude_et=fe["amplitude"], amplitude_insp=ff["amplitude"],
        lung_model="per_breath",
        **transfer_diagnostics(mode, h, iterations),
        warnings=[warning] if warning else [],
    )


def _compiled_per_breath(valid: np.ndarray, v: dict, fresh: np.ndarray, period: float,
                         vd: float, *, ostwald: float, drift: bool, vd_se: float,
                         recirculation: str, body) -> dict | None:
    """:func:`_per_breath_fit` of one forcing period in one compiled call
    (:func:`istlung.analysis._fit_kernels.per_breath_kernel`), or None where the
    Python code must decide (and raise or warn in its order): a degenerate fit, no
    oscillation, a singular solution, an option or body it refuses, a ``Q_P <= 0``
    or no convergence of the correction."""
    frac = vstar = _NO_BODY
    try:
        mode = check_mode(recirculation)
        if mode == "standard":
            frac, vstar = _flowing(_body(body))
        var_vd, lam = float(vd_se) ** 2, float(ostwald)
    except (IstlungError, TypeError, ValueError):
        return None
    # the kernel reads every column at the table's rows (no bounds checks): columns
    # of other shapes are for the NumPy code to refuse
    if frac.size > _SCALAR_COMPARTMENTS or any(
            x.shape != valid.shape for x in (*v.values(), np.asarray(fresh))):
        return None
    status, res = _fit_kernels.per_breath_kernel(
        _fit_kernels.BLAS, valid, v["t_start"], v["t_exp"], v["t_end"], v["fet"], v["vi_l"],
        v["duration_s"], fresh, float(vd), 2.0 * math.pi / period, lam, bool(drift),
        var_vd, mode == "standard", frac, vstar)
    if status != _fit_kernels.OK:
        return None
    (elv, qp, elv_se, qp_se, hr, hi, iterations, ae, be, ai, bi, tb, vt, _,
     rss_e, sst_e, n_e, rss_f, sst_f, _) = res.tolist()
    amp_e, amp_f = math.hypot(ae, be), math.hypot(ai, bi)
    phi = (math.atan2(bi, ai) - math.atan2(be, ae) + math.pi) % (2.0 * math.pi) - math.pi
    return dict(
        elv=elv, qp=qp * 60.0, elv_se=elv_se, qp_se=qp_se,
        ratio=amp_e / amp_f, phase_lag=phi, va_dot=(vt - vd) / tb * 60.0,
        rr=60.0 / tb, vt=vt, r2_et=1.0 - rss_e / sst_e if sst_e > 0.0 else float("nan"),
        r2_insp=1.0 - rss_f / sst_f if sst_f > 0.0 else float("nan"),
        rmse_et=math.sqrt(rss_e / n_e), n=int(n_e), amplitude_et=amp_e,
        amplitude_insp=amp_f, lung_model="per_breath",
        **transfer_diagnostics(mode, complex(hr, hi), int(iterations)),
        warnings=[],
    )
