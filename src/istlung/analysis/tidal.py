"""Tidal ("balloon on a straw") ELV and Qp, with or without venous recirculation."""

from __future__ import annotations

import math

import numpy as np

from istlung.analysis import _fit_kernels, _kernels
from istlung.analysis.breaths import fresh_per_row
from istlung.analysis.recirculation import (
    _SCALAR_COMPARTMENTS,
    _flowing,
    body_transfer_slope,
    check_mode,
    solve_with_recirculation,
    transfer_diagnostics,
)
from istlung.analysis.sinusoid import fit_sine, inverse_2x2, resolve_body
from istlung.errors import IstlungError, fail
from istlung.parameters.protocol import OSTWALD_N2O

#: The compartments of no body (``recirculation="none"``).
_NO_BODY = np.zeros(0)

#: Fewest breath-pair equations the tidal fit accepts (2 unknowns + 1 residual dof).
MIN_EQUATIONS = 3


def _det_2x2(s00: float, s01: float, s11: float) -> float:
    """Determinant of the normal matrix ``AᵀA = [[s00, s01], [s01, s11]]`` of a
    two-column design; refuses a singular one: condition number (eigenvalue
    ratio, the matrix being symmetric positive semi-definite) above 1e14."""
    half = 0.5 * (s00 + s11)
    disc = math.hypot(0.5 * (s00 - s11), s01)
    lo = half - disc
    if not (lo > 0.0 and (half + disc) / lo <= 1e14):
        raise IstlungError("the tidal fit is singular: the end-tidal concentration does "
                           "not vary within the window")
    return s00 * s11 - s01 * s01


def tidal_pairs(table) -> np.ndarray:
    """Row positions n whose breath and predecessor (row n-1) are valid and contiguous.

    Contiguous means the predecessor ends where breath n starts
    (``i_end[n-1] == i_insp[n]``), so no breath was lost between them.
    """
    valid = np.asarray(table["valid"], dtype=bool)
    i_end = np.asarray(table["i_end"])
    i_insp = np.asarray(table["i_insp"])
    if (valid.ndim == 1 and i_end.shape == i_insp.shape == valid.shape
            and i_end.dtype.kind in "iuf" and i_insp.dtype.kind in "iuf"):
        return _fit_kernels.contiguous_pairs(valid, i_end, i_insp)  # compiled, the same rows
    if valid.size < 2:
        return np.zeros(0, dtype=np.int64)
    ok = valid[1:] & valid[:-1] & (i_end[:-1] == i_insp[1:])
    return np.flatnonzero(ok) + 1


def mixed_venous_levels(table, period: float, h: complex, others=()) -> dict:
    """Mixed-venous tracer level of each breath from the end-tidal sine.

    The end-tidal series (``fet`` at ``t_end`` of the valid breaths) is fitted
    with ``M_A + a sin ωt + b cos ωt + c (t - t̄)``
    (:func:`~istlung.analysis.sinusoid.fit_sine` with its drift term); with
    the complex amplitude ``â_A = b - i a`` (so the sine part is
    ``Re{â_A e^{iωt}}``) the mixed-venous level of breath ``n`` is

    .. math::

        F_{\\bar v,n} = M_A + \\mathrm{Re}\\{H(ω)\\, \\hat a_A e^{iω t_n}\\},
        \\qquad t_n = (t_{start,n} + t_{end,n}) / 2 .

    Parameters
    ----------
    table : DataFrame
        Breath table (``valid``, ``t_start``, ``t_end``, ``fet``).
    period : float, [s]
        Forcing period; ``ω = 2π / period``.
    h : complex
        Body transfer function ``H(ω)``
        (:func:`~istlung.analysis.recirculation.body_transfer`).
    others : sequence of float, [s]
        The other periods of a multi-forcing test, fitted beside ``period``
        and left out of ``fv`` (which holds this period's oscillation only).

    Returns
    -------
    dict
        ``fv`` (array [fraction], one value per row of ``table``, NaN where
        the times are not finite), ``mean`` ``M_A`` [fraction],
        ``amplitude`` (complex ``â_A`` [fraction]), ``fit`` (the sine fit).

    Notes
    -----
    *Drift.* The drift term is fitted (as in the sinusoid method) so that a
    slow trend of the end-tidal level does not leak into ``â_A`` over a
    window of only a few periods, but it is not passed to the venous blood:
    the body's mean transit time (about 15 min for the standard body) is much
    longer than any window, so a trend of the last minutes has not yet come
    back. ``M_A`` is the fitted level at the mean time of the series. On the
    built-in subjects (noise-free, default window) the fitted ``M_A`` and the
    arithmetic mean of the end-tidal values give the same ELV and Qp to
    0.001 %, and a fit without the drift term moves them by at most 0.04 %.

    *Time of the breath.* The tidal equation needs the uptake over the whole
    breath, ``λ Q_P ∫ (F_v̄ - F_A) dt``: the mean of ``F_v̄`` over the breath
    is its value at mid-breath up to ``sinc(ω T_n / 2)`` (0.989 for a 5 s
    breath at a 60 s period; 0.9987 at 180 s, applied to the small
    oscillation ``|H â_A|`` only), hence ``t_n`` at mid-breath.
    """
    m_a, amp, phasor, fit = _venous_sine(table, period, others)
    return dict(fv=m_a + np.real(h * phasor), mean=m_a, amplitude=amp, phasor=phasor, fit=fit)


def _venous_sine(table, period: float, others=()) -> tuple[float, complex, np.ndarray, dict]:
    """``M_A``, ``â_A``, the phasors ``â_A e^{iω t_n}`` of every row and the sine fit
    of :func:`mixed_venous_levels` (which adds ``H`` to them)."""
    omega = 2.0 * math.pi / float(period)
    fet = np.asarray(table["fet"], dtype=float)
    ts = np.asarray(table["t_start"], dtype=float)
    te = np.asarray(table["t_end"], dtype=float)
    ok = np.asarray(table["valid"], dtype=bool) & np.isfinite(fet) & np.isfinite(te)
    fit = fit_sine(te[ok], fet[ok], omega, drift=True,
                   others=tuple(2.0 * math.pi / float(x) for x in others))
    m_a, a, b = (float(x) for x in fit["coef"][:3])
    amp = complex(b, -a)
    t_mid = 0.5 * (ts + te)
    return m_a, amp, amp * np.exp(1j * omega * t_mid), fit


def tidal_fit(table, fresh, vd: float, *, ostwald: float = OSTWALD_N2O,
              period: float | None = None, recirculation: str = "standard",
              body=None, others=()) -> dict:
    """Effective lung volume and pulmonary blood flow from breath-by-breath mass balance.

    For each consecutive pair of breaths (n-1, n) the lung is a balloon
    (volume ``V_A`` at end expiration, uniform concentration, read as the
    end-tidal value ``F_E'``) on a straw (the deadspace ``V_D``, holding
    alveolar gas of the previous breath at the start of inspiration):

    .. math::

        V_A (F_{E'(n-1)} - F_{E'n}) + \\lambda Q_P T_n (F_{\\bar v,n} - F_{E'n})
        = V_{E,n} F_{E'n} - V_D F_{E'(n-1)} - \\int_{fresh} \\dot V F_I dt

    solved for ``(V_A, Q_P)`` by linear least squares.

    The mixed-venous level ``F_v̄,n``:

    * ``recirculation="none"``: a constant, the arithmetic mean of the
      end-tidal values of the table's valid breaths (the classic choice,
      which ignores the tracer returning from the body);
    * ``recirculation="standard"`` (default): the recirculating estimate
      ``M_A + Re{H(ω) â_A e^{iω t_n}}`` of :func:`mixed_venous_levels`, with
      ``H`` the body transfer function at the fitted ``Q_P``
      (:func:`~istlung.analysis.recirculation.body_transfer`). ``H``
      depends on ``Q_P``, so the fit is repeated from ``H = 0`` with ``H`` at
      the last ``Q_P`` until ``Q_P`` changes by less than 1e-6 L/min
      (:func:`~istlung.analysis.recirculation.solve_with_recirculation`).
      Its ``M_A`` is the fitted sine level, not the arithmetic mean: over
      whole forcing periods the two differ by the sine's projection on the
      constant, which is small for an evenly breathed window.

    Parameters
    ----------
    table : DataFrame
        :func:`~istlung.analysis.breaths.breath_table` of the analysis window,
        in breath order. Equations use the pairs of :func:`tidal_pairs`.
    fresh : array, [L]
        :func:`~istlung.analysis.breaths.fresh_inspired_integral` per row.
    vd : float, [L]
        Serial deadspace (e.g. from :func:`~istlung.analysis.deadspace.bohr_deadspace`).
    ostwald : float, [-]
        Blood-gas partition coefficient ``λ``.
    period : float, [s]
        Forcing period ``T_f`` (``ω = 2π / T_f``); required with
        ``recirculation="standard"``.
    recirculation : {"standard", "none"}
        Mixed-venous model, see above; ``body`` (default the standard 70 kg
        man) gives the compartments of its transfer function.
    body : Body, optional
    others : sequence of float, [s]
        The other forcing periods of a multi-forcing test. The breath
        equations then mix the sines, so the fit is made frequency by
        frequency: each of the three series (the two columns and the
        right-hand side, stamped at mid-breath) is fitted with the sines of
        every period (:func:`~istlung.analysis.sinusoid.fit_sine`, with
        drift), and the complex amplitudes at this ``period``,
        ``Y = V_A X_0 + Q_P X_1``, give two real equations for ``(V_A,
        Q_P)``. Standard errors come from the right-hand side's fit only
        (the columns are taken as exact, as in the regression); ``r2`` is
        the share of the right-hand side's variance that the sines explain.
        Requires ``period``.

    Returns
    -------
    dict
        ``elv`` [L], ``qp`` [L/min] (fitted in L/s), ``elv_se`` [L], ``qp_se``
        [L/min]: standard errors from ``s² (JᵀJ)⁻¹`` with the residual
        variance ``s² = RSS / (n - 2)`` and ``J`` the Jacobian of the
        right-hand side model in ``(V_A, Q_P)`` (the design matrix, plus the
        dependence of ``F_v̄,n`` on ``Q_P`` through ``H``); ``r2`` (1 - RSS /
        Σ (y - ȳ)², the centred coefficient of determination of the
        right-hand side), ``rmse`` [L tracer], ``n`` (equations), ``fv`` (the
        mean ``F_v̄`` of the equations used), ``recirculation``, ``h_abs``,
        ``h_phase_deg`` (``arg H`` [deg]), ``recirculation_iterations`` (fits
        run) and ``warnings`` (list of str: an incomplete correction).

    Raises
    ------
    IstlungError
        Fewer than :data:`MIN_EQUATIONS` usable pairs, a singular system, an
        unknown ``recirculation``, or no ``period`` for the standard
        correction.

    References
    ----------
    Clifton L. et al., IEEE J Transl Eng Health Med 2013 (breath-by-breath
    tidal IST); Hahn C.E.W. & Farmery A.D., Br J Anaesth 2003.
    """
    mode = check_mode(recirculation)
    fresh = fresh_per_row(fresh, table)
    omega = _omega(period) if mode == "standard" or others else float("nan")
    fet = np.asarray(table["fet"], dtype=float)
    dur = np.asarray(table["duration_s"], dtype=float)
    valid = np.asarray(table["valid"], dtype=bool)
    if not others and _fit_kernels.AVAILABLE:
        out = _compiled_fit(table, valid, fresh, fet, dur, vd, ostwald, omega, body, mode)
        if out is not None:
            return out
    # the tidal_pairs with finite values, their right-hand side and first column
    n, y, col0 = _kernels.tidal_rows(
        tidal_pairs(table).astype(np.int64), np.asarray(fresh, dtype=float), fet,
        np.asarray(table["ve_l"], dtype=float), float(vd))
    if n.size < MIN_EQUATIONS:
        raise IstlungError(f"the tidal fit has {n.size} usable pairs of consecutive valid "
                           f"breaths: it needs at least {MIN_EQUATIONS}")
    if mode == "none":
        fv_const = float(np.mean(fet[valid & np.isfinite(fet)]))
    else:
        # the end-tidal sine does not depend on H: fitted once, F_v̄,n = M_A + Re{H z_n}
        m_a, _, phasor, _ = _venous_sine(table, float(period), others)
        z = phasor[n]
    if others:
        t_mid = 0.5 * (np.asarray(table["t_start"], dtype=float)[n]
                       + np.asarray(table["t_end"], dtype=float)[n])
        ws = tuple(2.0 * math.pi / float(x) for x in others)
        y_fit = fit_sine(t_mid, y, omega, drift=True, others=ws)
        # the first column's amplitude does not depend on H: fitted once
        x0 = _amplitude(fit_sine(t_mid, col0, omega, drift=True, others=ws))

    lam_dur = ostwald * dur[n]
    fet_n = fet[n]
    # the first column and its sums do not depend on H
    s00 = float(col0 @ col0)
    r0 = float(col0 @ y)

    last: dict = {}

    def solve_qp(h: complex) -> float:
        """Least squares with the design ``[col0, col1(h)]`` from its normal sums (a
        multi-forcing test: the amplitudes at this period, :func:`_solve_at_frequency`)."""
        fv = fv_const if mode == "none" else m_a + (h * z).real
        col1 = lam_dur * (fv - fet_n)
        if others:
            last.update(_solve_at_frequency(x0, col1, y_fit, t_mid, omega, ws),
                        fv=float(np.mean(fv)))
            return float(last["coef"][1]) * 60.0
        s01, s11, r1 = float(col0 @ col1), float(col1 @ col1), float(col1 @ y)
        det = _det_2x2(s00, s01, s11)
        coef = np.array([(s11 * r0 - s01 * r1) / det, (s00 * r1 - s01 * r0) / det])
        last.update(coef=coef, col1=col1, fv=fv, s01=s01, s11=s11, det=det)
        return float(coef[1]) * 60.0

    body = resolve_body(body) if mode == "standard" else body
    # the iteration's fits from the normal sums of the design's parts (a few scalar
    # operations each); the last one again on the arrays, for its residuals
    fast = solve_qp if others or mode == "none" else _normal_sums_solver(
        col0, lam_dur * (m_a - fet_n), lam_dur * z.real, lam_dur * z.imag, y)
    _, h, iterations, warning = solve_with_recirculation(fast, omega, body, mode)
    if fast is not solve_qp:
        solve_qp(h)
    if others:
        return _projected_result(last, n.size, mode, h, iterations, warning)
    coef, col1 = last["coef"], last["col1"]
    cov_unit = np.array([[last["s11"], -last["s01"]], [-last["s01"], s00]]) / last["det"]
    resid = y - (col0 * coef[0] + col1 * coef[1])
    if h != 0j:
        # F_v̄ depends on Q_P through H: the Gauss-Newton covariance uses the Jacobian
        # d(model)/dQ_P = λ T_n (F_v̄,n - F_E'n) + Q_P λ T_n Re{H'(Q_P) z_n}
        qp_l_s = float(coef[1])
        hp = 60.0 * body_transfer_slope(omega, 60.0 * qp_l_s, body)  # [1/(L/s)]
        jac1 = col1 + qp_l_s * ostwald * dur[n] * np.real(hp * z)
        s0j = float(col0 @ jac1)
        cov_unit = inverse_2x2(s00, s0j, s0j, float(jac1 @ jac1))
    rss = float(resid @ resid)
    dof = n.size - 2
    s2 = rss / dof
    cov = s2 * cov_unit
    sst = float(np.sum((y - y.mean()) ** 2))
    out = dict(
        elv=float(coef[0]),
        qp=float(coef[1]) * 60.0,
        elv_se=float(np.sqrt(cov[0, 0])),
        qp_se=float(np.sqrt(cov[1, 1])) * 60.0,
        r2=1.0 - rss / sst if sst > 0.0 else float("nan"),
        rmse=float(np.sqrt(rss / n.size)),
        n=int(n.size),
        fv=float(np.mean(last["fv"])),
    )
    out.update(transfer_diagnostics(mode, h, iterations))
    out["warnings"] = [warning] if warning else []
    return out


def _omega(period) -> float:
    """``ω = 2π / period`` [rad/s] of the recirculation correction (or a
    multi-forcing fit), or the error of a missing or invalid period."""
    if period is None:
        raise IstlungError("tidal_fit with recirculation='standard' needs the forcing "
                           "period [s]; pass period=..., or recirculation='none'")
    omega = 2.0 * math.pi / float(period)
    if not (math.isfinite(omega) and omega > 0.0):
        raise fail("period", period, "must be a finite number > 0 [s]")
    return omega


def _compiled_fit(table, valid: np.ndarray, fresh: np.ndarray, fet: np.ndarray,
                  dur: np.ndarray, vd: float, ostwald: float, omega: float,
                  body, mode: str) -> dict | None:
    """:func:`tidal_fit` at one forcing period in one compiled call
    (:func:`istlung.analysis._fit_kernels.tidal_kernel`), or None where the Python
    code must decide (and raise or warn in its order): too few pairs, a degenerate
    sine fit or singular system, a body it refuses, a ``Q_P <= 0`` or no convergence
    of the correction."""
    frac = vstar = _NO_BODY
    try:
        lam = float(ostwald)
        if mode == "standard":
            frac, vstar = _flowing(resolve_body(body))
        i_end, i_insp = np.asarray(table["i_end"]), np.asarray(table["i_insp"])
        ve, ts, te = (np.asarray(table[c], dtype=float) for c in ("ve_l", "t_start", "t_end"))
    except (IstlungError, TypeError, ValueError, KeyError):
        return None
    if frac.size > _SCALAR_COMPARTMENTS or not (i_end.dtype.kind in "iuf"
                                               and i_insp.dtype.kind in "iuf"):
        return None
    # the kernel reads every column at the table's rows (no bounds checks): columns
    # of other shapes are for the NumPy code to refuse
    if any(x.shape != valid.shape for x in (i_end, i_insp, fresh, fet, ve, ts, te, dur)):
        return None
    status, res = _fit_kernels.tidal_kernel(
        _fit_kernels.BLAS, valid, i_end, i_insp, fresh, fet, ve, ts, te, dur, float(vd), lam,
        omega, frac, vstar, mode == "standard")
    if status != _fit_kernels.OK:
        return None
    elv, qp, elv_se, qp_se, r2, rmse, n, fv, hr, hi, iterations = res.tolist()
    out = dict(elv=elv, qp=qp, elv_se=elv_se, qp_se=qp_se, r2=r2, rmse=rmse, n=int(n), fv=fv)
    out.update(transfer_diagnostics(mode, complex(hr, hi), int(iterations)))
    out["warnings"] = []
    return out


def _normal_sums_solver(col0: np.ndarray, base: np.ndarray, zr: np.ndarray, zi: np.ndarray,
                        y: np.ndarray):
    """``solve(h) -> Q_P`` [L/min] of the two-column least squares of :func:`tidal_fit`
    with ``col1(h) = base + Re(h) zr - Im(h) zi``, from the Gram matrix of
    ``[col0, base, zr, zi, y]`` computed once: each call is a few scalar operations
    instead of passes over the breaths. The same solution as on the arrays up to
    rounding (relative 1e-15 on the built-in subjects)."""
    g = np.column_stack((col0, base, zr, zi, y))
    g = (g.T @ g).tolist()
    s00, r0 = g[0][0], g[0][4]
    c01, c02, c03 = g[0][1], g[0][2], g[0][3]
    b11, b12, b13, b22, b23, b33 = g[1][1], g[1][2], g[1][3], g[2][2], g[2][3], g[3][3]
    y1, y2, y3 = g[1][4], g[2][4], g[3][4]

    def solve(h: complex) -> float:
        a, b = h.real, -h.imag          # col1 = base + a zr + b zi
        s01 = c01 + a * c02 + b * c03
        s11 = b11 + a * a * b22 + b * b * b33 + 2.0 * (a * b12 + b * b13 + a * b * b23)
        r1 = y1 + a * y2 + b * y3
        det = _det_2x2(s00, s01, s11)
        return (s00 * r1 - s01 * r0) / det * 60.0

    return solve


def _amplitude(fit: dict) -> complex:
    """Complex amplitude ``b - i a`` of a sine fit (sine part ``Re{A e^{iωt}}``)."""
    return complex(float(fit["coef"][2]), -float(fit["coef"][1]))


def _solve_at_frequency(x0: complex, col1: np.ndarray, y_fit: dict, t: np.ndarray,
                        omega: float, others: tuple) -> dict:
    """``(V_A, Q_P)`` from the complex amplitudes at ``omega`` of the first column
    (``x0``), of the second (``col1``, fitted here) and of the right-hand side (whose
    fit is ``y_fit``): see :func:`tidal_fit`."""
    x1 = _amplitude(fit_sine(t, col1, omega, drift=True, others=others))
    yk = _amplitude(y_fit)
    m = np.array([[x0.real, x1.real], [x0.imag, x1.imag]])
    if np.linalg.cond(m) > 1e12:
        raise IstlungError("the tidal fit is singular at this forcing period: the end-tidal "
                           "concentration shows no oscillation at it")
    minv = np.linalg.inv(m)
    coef = minv @ np.array([yk.real, yk.imag])
    # covariance of (Re Y, Im Y) = (b, -a) from the fit's covariance of (a, b)
    c = y_fit["cov"]
    cov_y = np.array([[c[2, 2], -c[1, 2]], [-c[1, 2], c[1, 1]]])
    return dict(coef=coef, cov=minv @ cov_y @ minv.T, r2=y_fit["r2"], rmse=y_fit["rmse"])


def _projected_result(last: dict, n: int, mode: str, h: complex, iterations: int,
                      warning) -> dict:
    """The result dict of :func:`tidal_fit` for a frequency-by-frequency fit."""
    coef, cov = last["coef"], last["cov"]
    out = dict(elv=float(coef[0]), qp=float(coef[1]) * 60.0,
               elv_se=float(np.sqrt(cov[0, 0])), qp_se=float(np.sqrt(cov[1, 1])) * 60.0,
               r2=float(last["r2"]), rmse=float(last["rmse"]), n=int(n), fv=last["fv"])
    out.update(transfer_diagnostics(mode, h, iterations))
    out["warnings"] = [warning] if warning else []
    return out
