"""Model-based IST: fit the forward model to the recording (method ``"model"``).

The classic IST equations ignore the mixing in the serial deadspace and the
tracer that returns in the mixed venous blood. Here the simulator itself,
driven by the *recorded* flow, volume and inspired concentration, is fitted to
the recorded expired concentration by nonlinear least squares in
(V_D, ELV, Q_P): one alveolar compartment, no shunt (Q_T = Q_P, shunt is not
separately identifiable from mouth signals), and the standard body of
docs/model.md §5. The solver is :func:`gauss_newton` (Levenberg-Marquardt
with a secant-updated finite-difference Jacobian of a coarser-stepped model,
docs/model.md §10.7); standard errors come from its Jacobian, taken within 5 %
of the solution.

Choices (documented in the user docs):

* The compartment volume is ``ELV + v(t) - v_ref``, where ``v`` is the
  recorded volume with any linear drift of its end-expiratory level removed
  and ``v_ref`` its value at the first end-expiration of the recording. For a
  recording that starts at the relaxed volume (as simulated ones do) ELV is
  the relaxed alveolar volume V̄_A of docs/model.md §2.
* The inspired concentration is the recorded concentration while the flow is
  inspiratory, interpolated across expirations (where the model does not use
  it).
* The model starts equilibrated at the mean inspired concentration.
* Residuals are the expiratory samples (flow <= 0) inside the analysis
  window, less the last one before each inspiration; inspiratory samples carry
  no information (the model reads back the inspired gas). The inspired
  concentration is taken from the inner samples of each inspiration. Both keep
  a delay correction, which interpolates across the concentration jump at the
  start of inspiration, from blending expired and inspired gas. Breaths
  holding a gap (NaN) are left out; the gap itself is bridged by linear
  interpolation to drive the model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from istlung.analysis.breaths import breath_table, detect_breaths, fresh_inspired_integral
from istlung.analysis.conditioning import deconvolve
from istlung.analysis.deadspace import bohr_deadspace
from istlung.analysis.result import ISTResult
from istlung.analysis.tidal import MIN_EQUATIONS, tidal_fit
from istlung.errors import IstlungError
from istlung.model.artefacts import analyser
from istlung.model.engine import DrivenSignals
from istlung.recording import Recording

#: Parameter bounds of the fit: V_D [L], ELV [L], Q_P [L/min].
BOUNDS = ((0.01, 0.1, 0.1), (2.0, 20.0, 40.0))

#: Largest residual delay the fit adds to the recording's alignment [s]
#: (``fit_analyser``), and largest response time [s].
DELAY_ADJUST_S = 0.08
MAX_RESPONSE_FIT_S = 1.0


def _fill_gaps(x: np.ndarray) -> np.ndarray:
    ok = np.isfinite(x)
    if ok.all():
        return x
    idx = np.arange(x.size)
    return np.interp(idx, idx[ok], x[ok])


@njit(cache=True, error_model="numpy")
def _bridge(support, x):
    """``x`` on the ``support`` samples, linear in the sample index between them.

    Constant before the first and after the last support sample (as
    ``np.interp(idx, idx[support], x[support])``, in one pass).
    """
    n = x.shape[0]
    out = np.empty(n)
    prev = -1
    for i in range(n):
        if not support[i]:
            continue
        if prev < 0:
            for k in range(i):
                out[k] = x[i]
        else:
            slope = (x[i] - x[prev]) / (i - prev)
            for k in range(prev + 1, i):
                out[k] = slope * (k - prev) + x[prev]
        out[i] = x[i]
        prev = i
    for k in range(prev + 1, n):
        out[k] = x[prev] if prev >= 0 else np.nan
    return out


@dataclass
class Drive:
    """The signals that drive the one- or multi-compartment model, and the fitted samples.

    Attributes
    ----------
    t : ndarray, [s]
        Sample times up to the end of the analysis window.
    flow, vol, fi : ndarray, [L/s], [L], [fraction]
        Mouth flow (gaps bridged), volume relative to the first end-expiration
        (drift removed) and inspired concentration (interpolated from the
        inner inspiratory samples) that drive the model.
    f, f_raw, flow_raw : ndarray
        Recorded concentration (gaps bridged / as recorded) and recorded flow.
    fbar : float, [fraction]
        Initial (equilibrated) concentration of the model.
    use : ndarray of bool
        Samples compared with the model (expiration inside the window).
    target : ndarray, [fraction]
        ``f[use]``.
    window : (float, float), [s]
        Analysis window.
    breaths : pandas.DataFrame
        Breaths of the (gap-bridged) flow.
    min_elv : float, [L]
        Smallest lung volume that holds the recorded volume excursions.
    warnings : list of str
    """

    t: np.ndarray
    flow: np.ndarray
    vol: np.ndarray
    fi: np.ndarray
    f: np.ndarray
    f_raw: np.ndarray
    flow_raw: np.ndarray
    fbar: float
    use: np.ndarray
    target: np.ndarray
    window: tuple[float, float]
    breaths: object
    min_elv: float
    warnings: list = field(default_factory=list)


def time_constants(response_time) -> tuple:
    """The analyser's time constants [s] as a tuple of the positive ones.

    Parameters
    ----------
    response_time : float or sequence of float, [s]
        One first-order time constant, or the time constants of first-order
        stages in series (0: no response).

    Raises
    ------
    IstlungError
        A time constant that is negative or not finite.
    """
    values = np.atleast_1d(np.asarray(response_time, dtype=float)).ravel()
    if not np.all(np.isfinite(values)) or np.any(values < 0.0):
        raise IstlungError(f"response_time = {response_time!r} is invalid: give one or more "
                           "time constants in seconds (>= 0)")
    return tuple(float(x) for x in values if x > 0.0)


def prepare_drive(recording: Recording, discard: float, window: float,
                  response_time=0.0) -> Drive:
    """Drive signals and fitted samples of a recording (see the module notes).

    Parameters
    ----------
    recording : Recording
        Conditioned recording (aligned; not deconvolved when ``response_time``
        is modelled).
    discard, window : float, [s]
        The fitted samples lie in ``[t0 + discard, t0 + discard + window]``.
    response_time : float or sequence of float, [s]
        Analyser time constant (or those of its stages in series): the
        inspired concentration is taken from the deconvolved recording.

    Returns
    -------
    Drive

    Raises
    ------
    IstlungError
        Window outside the recording, constant concentration, too few
        breaths, no inspiratory flow or too few expiratory samples.
    """
    t = recording.time_s
    t0 = float(t[0])
    w0, w1 = t0 + discard, t0 + discard + window
    if w0 >= t[-1]:
        raise IstlungError(f"discarding {discard:g} s leaves nothing of the recording, "
                           f"which is {t[-1] - t0:g} s long")
    end = int(np.searchsorted(t, w1, side="right"))
    t = t[:end]
    flow_raw = recording.flow_l_s[:end]
    f_raw = recording.fn2o[:end]
    gap = ~(np.isfinite(flow_raw) & np.isfinite(f_raw))
    flow = _fill_gaps(flow_raw)
    f = _fill_gaps(f_raw)
    vol = _fill_gaps(recording.volume_l[:end])
    warnings: list[str] = []

    if float(np.nanmax(f_raw[t >= w0]) - np.nanmin(f_raw[t >= w0])) <= 1e-9:
        raise IstlungError("fn2o is constant in the analysis window: the IST needs a "
                           "sinusoidally forced inspired concentration")
    breaths = detect_breaths(t, flow)
    ends = np.unique(np.concatenate([breaths["i_insp"].to_numpy(),
                                     breaths["i_end"].to_numpy()])).astype(int)
    if ends.size < 3:
        raise IstlungError(f"the recording has {ends.size} complete breaths before the end "
                           "of the window; the model fit needs at least 3")
    # remove a linear drift of the end-expiratory level (flow-meter offset)
    in_w = ends[(t[ends] >= w0)]
    if in_w.size >= 3:
        slope = np.polyfit(t[in_w], vol[in_w], 1)[0]
        vol = vol - slope * (t - t0)
        if abs(slope) * window > 0.05:
            warnings.append(f"volume drifts by {slope * window * 1000:.0f} mL over the window; "
                            "the drift was removed before the fit")
    vref = vol[ends[0]]

    insp = flow > 0
    if insp.sum() < 2:
        raise IstlungError("the recording has no inspiratory flow (flow must be positive on "
                           "inspiration; see the inspiration-sign option)")
    idx = np.arange(t.size)
    # the first and last sample of an inspiration may mix in expired gas (a delay
    # correction interpolates across the jump at the switch): the inspired
    # concentration, a slow sine, is taken from the inner samples
    edge = insp & ~(np.concatenate([[False], insp[:-1]]) & np.concatenate([insp[1:], [False]]))
    support = insp & ~edge
    if support.sum() < 2:
        support = insp
    f_in = f
    for tau in time_constants(response_time):
        f_in = deconvolve(t, f_in, tau)
    fi = _bridge(support, np.ascontiguousarray(f_in, dtype=float))
    fbar = float(np.mean(fi[t >= w0])) if np.any(t >= w0) else float(np.mean(fi))

    # residual samples: expiration, inside the window, in breaths without gaps
    # residuals: expiration in the window, except the last sample before each
    # inspiration (which a delay correction blends with inspired gas)
    last_exp = (~insp) & np.concatenate([insp[1:], [False]])
    use = (~insp) & ~last_exp & (t >= w0)
    if gap.any():
        breath_of = np.searchsorted(ends, idx, side="right")
        bad = np.unique(breath_of[gap])
        n_bad = int(np.sum(np.isin(bad, np.unique(breath_of[use]))))
        use &= ~np.isin(breath_of, bad)
        if n_bad:
            warnings.append(f"{n_bad} breath(s) with gaps (NaN) left out of the fit")
    if use.sum() < 50:
        raise IstlungError(f"only {int(use.sum())} expiratory samples in the window; the "
                           "model fit needs at least 50")
    target = f[use]
    return Drive(t=t, flow=flow, vol=vol - vref, fi=fi, f=f, f_raw=f_raw, flow_raw=flow_raw,
                 fbar=fbar, use=use, target=target, window=(w0, w1), breaths=breaths,
                 min_elv=float(np.max(vref - vol)) + 0.05, warnings=warnings)


#: Relative finite-difference step of the Jacobian (of ``max(1, |x|)``).
DIFF_STEP = 1e-5
#: Longest step of the driven model [s] that is fitted (the engine's default) ...
MAX_STEP = 0.1
#: ... and of the one whose finite differences give the Jacobian [s]: about a
#: third of the cost, and its columns within ~3e-4 of the fitted model's (2 %
#: for the deadspace's with a noisy inspired concentration, whose noise the
#: longer steps smooth), far below what the steps and standard errors need.
#: Not with ``fit_analyser``: the delay and response time move the output by
#: less than a sample interval, which such steps do not resolve.
JAC_MAX_STEP = 0.5
#: The fit has converged when the next Gauss-Newton step moves no parameter by
#: more than this fraction of its starting value (or, for the analyser
#: parameters, of their scales); that last step is taken without evaluating
#: the model (the linear model is exact to ~1e-8 there).
STEP_TOL = 1e-4
#: The Jacobian is recomputed by finite differences where the fit has moved
#: more than this fraction of a starting value from where it was last computed;
#: in between it follows the steps (Broyden's update).
JAC_REFRESH = 0.1
#: ... and the fit has not converged while its Jacobian was last computed more
#: than this fraction away (of a starting value).
JAC_FINAL = 0.05
#: The fit has also converged when the next step would lower the cost by less
#: than this fraction of it (scipy's ``ftol``).
COST_TOL = 1e-8


def _table_start(t, flow, f, table, ostwald):
    """Starting point from the classic equations on the fit's own breath table (fast).

    The Bohr deadspace of the table and the tidal breath-pair regression
    without the recirculation correction (as the start of
    :func:`~istlung.analysis.fit_lung.fit_lung`); the
    breaths and their table are the ones the fit reports, so the estimate
    costs the regressions only. Falls back to (0.15, 2.5, 5) where they fail
    or leave the bounds.
    """
    default = (0.15, 2.5, 5.0)
    if int(table["valid"].sum()) < MIN_EQUATIONS + 1:
        return default
    try:
        vd = float(bohr_deadspace(table)[0])
        fresh = fresh_inspired_integral(t, flow, f, table, vd)
        fit = tidal_fit(table, fresh, vd, ostwald=ostwald, recirculation="none")
        x = (vd, float(fit["elv"]), float(fit["qp"]))
    except (IstlungError, ValueError, np.linalg.LinAlgError):
        return default
    lo, hi = BOUNDS
    if not all(np.isfinite(v) and a < v < b for v, a, b in zip(x, lo, hi, strict=True)):
        return default
    return x


@dataclass
class Solution:
    """Outcome of :func:`gauss_newton` (the fields of scipy's ``OptimizeResult`` it needs).

    Attributes
    ----------
    x : ndarray
        Solution, in the units of the parameters.
    cost : float
        ``0.5 |fun(x)|^2`` (the linear model's prediction after a last step
        taken without a model run).
    jac : ndarray (m, p)
        Jacobian of ``fun`` at (near) ``x``, in residual units per parameter unit.
    nfev, njev : int
        Evaluations of ``fun`` for steps, and Jacobians by finite differences.
    success : bool
        Whether a convergence test was met.
    message : str
        Why the solver stopped.
    """

    x: np.ndarray
    cost: float
    jac: np.ndarray
    nfev: int
    njev: int
    success: bool
    message: str


def _fd_jacobian(fun, x, r, lo, hi, jac_fun=None):
    """Jacobian (transposed) by forward differences, step ``DIFF_STEP * max(1, |x|)``.

    Backward differences where the forward step would pass an upper bound.
    With ``jac_fun`` the differences are those of ``jac_fun`` (its own value
    at ``x`` the base) instead of ``fun``'s from ``r``.
    """
    if jac_fun is not None:
        fun = jac_fun
        r = fun(x)
    jac = np.empty((x.size, r.size))  # transposed: one row per parameter
    for i in range(x.size):
        h = DIFF_STEP * max(1.0, abs(x[i]))
        if x[i] + h > hi[i]:
            h = -h
        xh = x.copy()
        xh[i] += h
        jac[i] = (fun(xh) - r) / h
    return jac


# sums over the residuals may be reordered (vectorised): they are dot products; no
# "contract", which fuses differently in a fresh compile than in a cached one
_SUMS = {"reassoc"}


@njit(cache=True, error_model="numpy", fastmath=_SUMS)
def _dot(x, y):
    acc = 0.0
    for i in range(x.shape[0]):
        acc += x[i] * y[i]
    return acc


@njit(cache=True, error_model="numpy", fastmath=_SUMS)
def _normal_equations(jt, r, scale):
    """``(J S)^T (J S)``, ``(J S)^T r`` and ``r^T r`` with ``S = diag(scale)``.

    ``jt`` is the Jacobian transposed (one row per parameter). A compiled loop:
    the residuals are long (tens of thousands of samples) and the matrices
    narrow, where a threaded BLAS costs more than the arithmetic.
    """
    p = jt.shape[0]
    a = np.zeros((p, p))
    g = np.zeros(p)
    for k in range(p):
        g[k] = _dot(jt[k], r) * scale[k]
        for c in range(k + 1):
            a[k, c] = _dot(jt[k], jt[c]) * (scale[k] * scale[c])
            a[c, k] = a[k, c]
    return a, g, _dot(r, r)


@njit(cache=True, error_model="numpy", fastmath=_SUMS)
def _secant_update(jt, rn, r, dx, w, u):
    """Broyden's update in place: ``J += (rn - r - J dx) w^T`` (``jt`` = J transposed).

    ``u`` is scratch of the residuals' length. Returns ``rn^T rn``.
    """
    p, m = jt.shape
    for i in range(m):
        u[i] = rn[i] - r[i]
    for k in range(p):
        for i in range(m):
            u[i] -= jt[k, i] * dx[k]
    for k in range(p):
        for i in range(m):
            jt[k, i] += u[i] * w[k]
    return _dot(rn, rn)


def _bounded_step(a, g, mu, room_down, room_up):
    """Damped Gauss-Newton step ``(A + mu diag A) dz = -g`` with parameters held at bounds.

    A parameter at a bound (no ``room`` left, in units of its scale) whose step
    would leave the box is held and the step of the others solved without it,
    until no held parameter would move back inside.
    """
    p = g.size
    m = a + mu * np.diag(np.diag(a)) if mu else a
    if np.all(room_down > 1e-12) and np.all(room_up > 1e-12):
        return np.linalg.solve(m, -g)  # nothing at a bound
    free = np.ones(p, dtype=bool)
    dz = np.zeros(p)
    for _ in range(p + 1):
        dz = np.zeros(p)
        idx = np.flatnonzero(free)
        if idx.size:
            dz[idx] = np.linalg.solve(m[np.ix_(idx, idx)], -g[idx])
        out = free & (((dz < 0.0) & (room_down <= 1e-12)) | ((dz > 0.0) & (room_up <= 1e-12)))
        if not out.any():
            return dz
        free &= ~out
    return dz


def clipped_step(x, dz, scale, lo, hi, a, g):
    """The step ``dz`` (in scaled parameters) from ``x`` held inside the bounds: the
    new point, the step taken (scaled) and the cost decrease the quadratic model
    ``a``, ``g`` predicts for it."""
    xn = np.clip(x + dz * scale, lo, hi)
    dzn = (xn - x) / scale
    return xn, dzn, -float(g @ dzn + 0.5 * dzn @ a @ dzn)


def trial_step(fun, jac, x, xn, r, dzn, scale, scratch):
    """The residual at the trial point ``xn`` and its cost, with the Jacobian
    secant-updated (Broyden) along the step in place, whether or not the step
    is taken."""
    rn = np.ascontiguousarray(fun(xn), dtype=float)
    cost_n = 0.5 * _secant_update(jac, rn, r, xn - x, dzn / scale / float(dzn @ dzn), scratch)
    return rn, cost_n


def gauss_newton(fun, x0, lo, hi, scale, max_nfev, jac_fun=None):
    """Bounded least squares by Levenberg-Marquardt steps with a secant-updated Jacobian.

    Minimises ``0.5 |fun(x)|^2`` for ``lo <= x <= hi``. The Jacobian comes from
    forward differences at the start, wherever the fit has moved more than
    :data:`JAC_REFRESH` (in units of ``scale``) from the last such point, and
    after a step that did not lower the cost; in between it follows each step
    by Broyden's rank-one update, so a fit that starts close (the classic
    estimate) costs one model run per step after the first Jacobian. Steps
    that would leave the box are clipped to it; a step that does not lower the
    cost with a fresh Jacobian is retried with more damping. The fit has
    converged when the next step moves no parameter by more than
    :data:`STEP_TOL` of its scale (the step is then taken without a model run:
    the linear model is exact to about the step squared, and the cost
    reported is its prediction), or would lower the cost by less than
    :data:`COST_TOL` of it, with a Jacobian whose finite differences lie
    within :data:`JAC_FINAL` of the solution (else they are taken there and
    the fit goes on); that Jacobian is returned.

    Parameters
    ----------
    fun : callable
        Residual vector of the parameters.
    x0, lo, hi, scale : ndarray
        Start, bounds and typical magnitudes (positive) of the parameters.
    max_nfev : int
        Most evaluations of ``fun`` for steps (those of the finite differences
        not counted, as scipy's ``least_squares``).
    jac_fun : callable, optional
        A cheaper approximation of ``fun`` whose finite differences stand for
        ``fun``'s (default: ``fun`` itself).

    Returns
    -------
    Solution
    """
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    scale = np.asarray(scale, dtype=float)
    r = np.ascontiguousarray(fun(x), dtype=float)
    jac = _fd_jacobian(fun, x, r, lo, hi, jac_fun)
    scratch = np.empty(r.size)
    nfev, njev = 1, 1
    at = x.copy()  # where the Jacobian's finite differences were taken
    mu = 0.0
    message = f"the evaluation budget ({max_nfev}) ran out"
    success = False
    a, g, rr = _normal_equations(jac, r, scale)
    cost = 0.5 * rr
    while True:
        try:
            dz = _bounded_step(a, g, mu, (x - lo) / scale, (hi - x) / scale)
        except np.linalg.LinAlgError:
            message = "the Jacobian is singular"
            break
        xn, dzn, predicted = clipped_step(x, dz, scale, lo, hi, a, g)
        small = float(np.max(np.abs(dzn))) <= STEP_TOL and predicted >= 0.0
        if small or predicted <= COST_TOL * cost:
            if small:
                # the linear model is exact to ~ the step squared: take it unevaluated
                x, cost = xn, max(cost - predicted, 0.0)
            if float(np.max(np.abs(x - at) / scale)) <= JAC_FINAL:
                success = True
                message = ("converged: the last step is below the step tolerance" if small
                           else "converged: the next step would not lower the cost")
                break
            # a Jacobian carried from afar: converge again with the point's own
            if small:
                r = np.ascontiguousarray(fun(x), dtype=float)
                cost = 0.5 * _dot(r, r)
                nfev += 1
            jac = _fd_jacobian(fun, x, r, lo, hi, jac_fun)
            njev += 1
            at = x.copy()
            a, g, _ = _normal_equations(jac, r, scale)
            continue
        if nfev >= max_nfev:
            break
        rn, cost_n = trial_step(fun, jac, x, xn, r, dzn, scale, scratch)
        nfev += 1
        if cost_n < cost:
            x, r, cost = xn, rn, cost_n
            mu = 0.0 if mu < 1e-4 else mu * 0.1
            refresh = float(np.max(np.abs(x - at) / scale)) > JAC_REFRESH
        elif np.array_equal(at, x):
            mu = max(10.0 * mu, 1e-3)  # the Jacobian is this point's own: damp the step
            refresh = False
        else:
            refresh = True  # a Jacobian carried from elsewhere: recompute it first
        if refresh:
            jac = _fd_jacobian(fun, x, r, lo, hi, jac_fun)
            njev += 1
            at = x.copy()
        a, g, _ = _normal_equations(jac, r, scale)
    return Solution(x=x, cost=cost, jac=jac.T, nfev=nfev, njev=njev, success=success,
                    message=message)


def model_fit(recording: Recording, period: float | None = None, discard: float = 180.0,
              window: float = 360.0, *, ostwald: float = 0.47, x0=None, body=None,
              max_nfev: int = 60, response_time=0.0, fit_analyser: bool = False):
    """Fit V_D, ELV and Q_P of a one-compartment lung to a recording.

    Parameters
    ----------
    recording : Recording
        Recorded (or simulated) signals; ground truth is never used.
    period : float, [s], optional
        Forcing period (only reported; the model is driven by the recorded
        inspired concentration).
    discard, window : float, [s]
        The fit uses expiratory samples in ``[t0 + discard, t0 + discard + window]``.
    ostwald : float
        Blood-gas partition coefficient of the tracer.
    x0 : sequence of 3 floats, optional
        Starting (V_D [L], ELV [L], Q_P [L/min]); default: the tidal method's
        equations on the fit's breath table, or (0.15, 2.5, 5) where they fail.
    body : Body, optional
        Body compartments (default: standard 70 kg man).
    max_nfev : int
        Most model evaluations of the optimiser.
    response_time : float or sequence of float, [s]
        First-order time constant of the analyser (or the time constants of
        its first-order stages in series, each applied). The model's mouth
        concentration passes through the same response before it is compared
        with the recording (so the recording is not deconvolved and its noise
        not amplified); the inspired concentration that drives the model is
        taken from the deconvolved recording
        (:func:`~istlung.analysis.conditioning.deconvolve`).
    fit_analyser : bool
        Also fit a residual analyser delay (within :data:`DELAY_ADJUST_S` of
        the alignment already applied) and the response time, from
        ``response_time``: the expired waveform pins both better than the
        inspiratory steps of a noisy or coarsely sampled recording. They are
        applied to the simulated output, so they cost no extra simulation.
        The fitted values are in ``diagnostics`` (``delay_adjust_s``,
        ``response_time_s``).

    Returns
    -------
    ISTResult
        ``vd`` [L], ``elv`` [L], ``qp`` [L/min] with standard errors; the
        diagnostics hold the residual RMS, the number of evaluations and the
        parameter correlation matrix.

    Raises
    ------
    IstlungError
        Window outside the recording, too few expiratory samples, or a flow
        that empties the model lung.

    Notes
    -----
    The driven model's step layout is built once for the recording
    (:class:`~istlung.model.engine.DrivenSignals`); without a response time
    to apply only the fitted samples are evaluated. The solver is
    :func:`gauss_newton`.
    """
    taus = time_constants(response_time)
    d = prepare_drive(recording, discard, window, taus)
    t, use, target = d.t, d.use, d.target
    w0, w1 = d.window
    tol = 1e-9 * max(1.0, abs(w1))  # round-off of sample times, as the classic methods
    inside = ((t[d.breaths["i_insp"].to_numpy()] >= w0 - tol)
              & (t[d.breaths["i_end"].to_numpy()] <= w1 + tol))
    table = breath_table(t, d.flow_raw, d.f_raw, d.breaths[inside].reset_index(drop=True))
    period = period if period is not None else recording.period
    # the model, and a coarser one whose finite differences give the Jacobian
    signals = DrivenSignals(t, d.flow, d.fi, volume_l=d.vol, max_step=MAX_STEP)
    models = {MAX_STEP: signals}
    if not fit_analyser:
        models[JAC_MAX_STEP] = signals.with_max_step(JAC_MAX_STEP)
    # only the fitted samples are needed unless the output is filtered or shifted
    samples = use if (not taus and not fit_analyser) else None
    fs = 1.0 / float(np.median(np.diff(t)))

    cache: dict = {}

    def simulated(x3, step) -> np.ndarray:
        key = (step, *(float(v) for v in x3))
        if key not in cache:
            if len(cache) > 1:  # the last two: a step's point and the Jacobian's base
                cache.pop(next(iter(cache)))
            cache[key] = models[step].run_lung(*key[1:], body=body, ostwald=ostwald,
                                               initial_f=d.fbar, samples=samples)
        return cache[key]

    def residual(x, step=MAX_STEP):
        fm = simulated(x[:3], step)
        # a fitted response replaces the first (largest) time constant
        shift, stages = (float(x[3]), (float(x[4]),) + taus[1:]) if fit_analyser else (0.0, taus)
        if shift != 0.0:
            fm = np.interp(t - shift, t, fm)
        for tau in stages:
            if tau > 0.0:
                fm = analyser(fm, fs, 0.0, tau)
        return fm[use] - target

    if x0 is None:
        x0 = _table_start(t, d.flow_raw, d.f_raw, table, ostwald)
    tau0 = taus[0] if taus else 0.0
    x_start, lo, hi, scale = _start_and_bounds(x0, d.min_elv, tau0, fit_analyser)
    try:
        # the analyser's delay and response move the output by a fraction of a sample
        # interval, which the coarse steps do not resolve: their fit keeps its own model
        coarse = None if fit_analyser else (lambda x: residual(x, JAC_MAX_STEP))
        sol = gauss_newton(residual, x_start, lo, hi, scale, max_nfev, jac_fun=coarse)
    except IstlungError as exc:
        raise IstlungError(f"model fit failed: {exc}") from None
    return _result(sol, d, table, lo, hi, period, fit_analyser, tau0)


def _start_and_bounds(x0, min_elv, response_time, fit_analyser):
    """Start, bounds and scales of the fit's parameters."""
    x_start = np.array(x0, dtype=float)
    lo, hi = np.array(BOUNDS[0]), np.array(BOUNDS[1])
    x_start = np.clip(x_start, lo * 1.01, hi * 0.99)
    # the model lung must hold the recorded volume excursions
    lo[1] = max(lo[1], min_elv)
    x_start[1] = max(x_start[1], lo[1] * 1.05)
    scale = x_start.copy()
    if fit_analyser:
        lo = np.concatenate([lo, [-DELAY_ADJUST_S, 0.0]])
        hi = np.concatenate([hi, [DELAY_ADJUST_S, MAX_RESPONSE_FIT_S]])
        x_start = np.concatenate([x_start, [0.0, min(max(float(response_time), 0.003),
                                                     0.9 * MAX_RESPONSE_FIT_S)]])
        scale = np.concatenate([scale, [0.01, max(float(response_time), 0.02)]])
    return x_start, lo, hi, scale


def _result(sol, d: Drive, table, lo, hi, period, fit_analyser, response_time):
    """The ISTResult of a solved fit: standard errors, warnings, breath table."""
    warnings = d.warnings
    x = sol.x
    m = d.target.size
    dof = max(m - x.size, 1)
    s2 = 2.0 * sol.cost / dof
    jtj = _normal_equations(np.ascontiguousarray(sol.jac.T), np.zeros(m), np.ones(x.size))[0]
    try:
        cov = s2 * np.linalg.inv(jtj)
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        sd = np.sqrt(np.diag(cov))
        corr = cov / np.outer(sd, sd)
    except np.linalg.LinAlgError:
        se = np.full(x.size, np.nan)
        corr = np.full((x.size, x.size), np.nan)
        warnings.append("unreliable: the Jacobian is singular: the data do not determine "
                        "all three parameters")
    rms = float(np.sqrt(2.0 * sol.cost / m))
    span = float(np.ptp(d.target)) if m else 0.0
    if span > 0 and rms > 0.05 * span:
        warnings.append(f"unreliable: poor fit: residual RMS {rms:.2g} is "
                        f"{100 * rms / span:.0f} % of the expired concentration range")
    if not sol.success:
        warnings.append(f"unreliable: the optimiser stopped without converging "
                        f"({sol.message})")
    at_bound = (np.isclose(x, lo, rtol=1e-3) | np.isclose(x, hi, rtol=1e-3))[:3]
    for name, hit in zip(("vd", "elv", "qp"), at_bound, strict=True):
        if hit:
            warnings.append(f"unreliable: {name} is at the bound of the fit")
    return ISTResult(
        vd=float(x[0]), elv=float(x[1]), qp=float(x[2]),
        vd_se=float(se[0]), elv_se=float(se[1]), qp_se=float(se[2]),
        method="model", period=float(period) if period is not None else float("nan"),
        n_breaths=int(table["valid"].sum()),
        window=d.window, breaths=table,
        diagnostics={"rms": rms, "nfev": int(sol.nfev),
                     "njev": int(sol.njev), "cost": float(sol.cost),
                     "correlation": corr[:3, :3].tolist(), "n_samples": int(m),
                     "optimizer": str(sol.message),
                     "delay_adjust_s": float(x[3]) if fit_analyser else 0.0,
                     "response_time_s": float(x[4]) if fit_analyser else float(response_time)},
        warnings=warnings,
    )
