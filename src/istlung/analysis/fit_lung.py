"""Multi-compartment inverse: fit a lung of N alveolar compartments to IST recordings.

The model-based method (:mod:`istlung.analysis.model_fit`) fits one alveolar
compartment, so it cannot see heterogeneity. :func:`fit_lung` fits a lung of
N = 1-3 parallel alveolar compartments, each with its share of the relaxed
volume, of the ventilation and of the pulmonary blood flow, behind a common
serial deadspace and in front of the standard body, jointly to one or more
recordings of the same subject (for example a 60 s and a 180 s test). Every
recording drives the simulator with its own recorded flow, volume and
inspired concentration (as the model-based method does); the residuals are
its expiratory samples in its analysis window.

Choices (documented in ``docs/heterogeneity.md``):

* **Parameters.** ``log VD``, ``log ELV``, ``log Qp`` and, for each of the
  three fraction vectors, N - 1 stick-breaking proportions (``f_2 = s_2``,
  ``f_3 = (1 - f_2) s_3``, the first compartment the rest), bounded to
  [:data:`FRACTION_BOUND`, 1 - :data:`FRACTION_BOUND`]. Fractions are
  positive and sum to 1 by construction, bounds are boxes, and for N = 2 the
  parameters are the fractions themselves (a softmax logit flattens out
  towards a fraction of 0, where the optimiser would crawl). Compartments are
  reported in increasing order of specific ventilation (ventilation fraction
  over volume fraction), which removes label switching.
* **No shunt.** The pulmonary blood flow is the cardiac output of the fitted
  lung (a shunt is not identifiable from mouth signals).
* **Resolution.** The recordings are fitted at about :data:`FIT_FS` Hz: the
  drive is sampled every k-th sample and each fitted concentration is the mean
  of the k (even k: k + 1) recorded samples centred on it (within one
  expiration), which keeps the information of the full-rate data in a k times
  shorter residual vector. The drive keeps
  :data:`SWITCH_SAMPLES` samples on either side of every flow reversal, so
  the coarse drive stays within about 1e-5 of the full-rate one (uniform
  sampling alone is 4e-5 off at 25 Hz and 2e-4 at 12.5 Hz at the expiration
  fronts). At the expiration front (the first :data:`FRONT_DEADSPACES`
  deadspace volumes expired, deadspace from the tidal method) the
  concentration curves too much for a centred mean to stand for the centre
  value, so the sample itself is fitted there; a tiny, fast compartment would
  otherwise absorb that misfit.
* **Weights.** Each recording's residuals are divided by its noise level,
  estimated from the data alone (median absolute second difference of the
  expired concentration), so a noisier recording counts less; a common scale
  factor is then estimated from the residuals of the fit.
* **Starts.** Deterministic: the one-compartment fit starts from the tidal
  method; an N-compartment fit starts from the best ``n_starts`` of a fixed set of
  candidate distributions (the (N-1)-compartment solution with one
  compartment split in two, and spreads of specific ventilation with
  perfusion following volume, ventilation, or neither), ranked by cost
  (of the first recording).
* **Optimiser.** :func:`_levenberg_marquardt`, on three levels of the driven
  model (:class:`_Model`): the starts are ranked on one with steps of up to
  :data:`JACOBIAN_STEP`, fitted on one with steps of up to
  :data:`COARSE_STEP` and refined on the fitted model (the engine's 0.1 s
  steps) in a few runs; the Jacobians are finite differences of the first,
  secant-updated along the steps.
* **Intervals.** 95 % intervals in the natural coordinates (log VD, log ELV,
  log Qp and the fractions themselves), with a vague prior (SD
  :data:`PRIOR_SD` on each) so that unconstrained directions give wide,
  finite intervals rather than a singular matrix; the covariance is the
  sandwich with the cluster-robust variance of the score over expirations
  (:func:`_covariance`), which counts residuals correlated within an
  expiration once (the Gauss-Newton information alone counts them as
  independent, and its intervals were too narrow); derived quantities by the
  delta method; positive quantities on the log scale, fractions on their own
  scale clipped to [0, 1]. For N >= 2 every interval is then widened to hold
  the values at the ends of approximate profile-likelihood intervals of ELV
  and Qp (:func:`_profile_ends`): lungs the data do not reject, along the
  likelihood's flat, curved valleys, where the linearised intervals alone
  covered the truth in 88-89 % of random subjects. For ``compartments=1``
  the covariance also counts the noise of the recorded inspired
  concentration that drives the model (:func:`_drive_covariance`): it
  moves the fitted lung, and the residuals do not show it (the
  one-compartment fit of a larger call keeps the sandwich alone, and its
  notes point to the larger fit's intervals).
* **Model selection.** BIC on the weighted stacked residuals with unknown
  common scale, ``m log(RSS/m) + p log m``, over N = 1 .. ``compartments``.
* **Identifiability.** A fraction is identifiable when its 95 % interval lies
  within :data:`FRACTION_HALF_WIDTH` of it on both sides (so a lung at a
  profile's end whose fraction differs by more makes it not identifiable), no
  compartment lies at the
  edge of the fit (a fraction below :data:`EDGE_FRACTION`, where the
  linearised intervals fail) and the BIC supports N compartments;
  VD, ELV and Qp when the relative half-width is below
  :data:`RELATIVE_HALF_WIDTH`.
* **Paper ratios.** ELV60/ELV180 and Qp60/Qp180 of the fitted lung: it is
  simulated (noise-free, breathing pattern estimated from the recordings) at
  60 s and 180 s and analysed with the tidal method without recirculation
  (the paper's indices).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from istlung.analysis.api import (
    _as_recording,
    analyse,
    analysis_window,
    period_and_source,
    window_period,
)
from istlung.analysis.conditioning import analyser_time_constants, condition
from istlung.analysis.model_fit import BOUNDS as MODEL_FIT_BOUNDS
from istlung.analysis.model_fit import (
    JAC_FINAL,
    MAX_STEP,
    STEP_TOL,
    _bounded_step,
    _dot,
    _fd_jacobian,
    _normal_equations,
    clipped_step,
    prepare_drive,
    trial_step,
)
from istlung.analysis.period import check_period
from istlung.errors import IstlungError
from istlung.model.artefacts import analyser
from istlung.model.engine import DrivenSignals, simulate
from istlung.parameters import Protocol, Subject
from istlung.recording import Recording

#: Longest step of the driven model the starts are first fitted on [s].
COARSE_STEP = 0.5
#: ... and of the one whose finite differences give the Jacobian [s].
JACOBIAN_STEP = 1.0
#: Target sampling rate of the fit [Hz].
FIT_FS = 25.0
#: Samples kept on either side of every flow reversal in the fit's drive.
SWITCH_SAMPLES = 3
#: Deadspace volumes from the start of expiration fitted sample by sample (not averaged).
FRONT_DEADSPACES = 3.0
#: Bound of the stick-breaking proportions, [b, 1 - b] [-].
FRACTION_BOUND = 1e-3
#: SD of the vague prior on every natural coordinate (log total or fraction) [-].
PRIOR_SD = 10.0
#: Farthest the 95 % interval of an identifiable fraction reaches from it, each side [-]:
#: an error of 0.1 is then about 4 standard errors (docs/heterogeneity.md, Identifiability).
FRACTION_HALF_WIDTH = 0.05
#: Largest relative 95 % half-width of an identifiable VD, ELV or Qp [-].
RELATIVE_HALF_WIDTH = 0.1
#: Absolute cost tolerance of the optimiser [-]: the residuals are in units of their noise
#: SD, so the cost is half the chi-square, and 0.02 of it is statistically nothing
#: (a 95 % interval spans 3.84 units of chi-square).
COST_TOL = 0.02
#: Typical step of a stick-breaking proportion, against a unit of the log totals [-].
PROPORTION_SCALE = 0.5
#: Initial (and least after a failed step) Levenberg-Marquardt damping [-].
MU0 = 1e-3
#: Longest optimiser step, in those units [-].
TRUST = 1.0
#: The Jacobian's finite differences are taken again where the fit has moved this far
#: from where they were last taken, in those units (in between, secant updates) [-].
REFRESH = 1.0
#: Failed steps in a row after which a Jacobian not taken where the fit is is renewed
#: (before, the damping is raised) [-].
STALE_FAILURES = 2
#: A fraction below this puts its compartment at the edge of the fit [-].
EDGE_FRACTION = 0.005
#: Replicates of the inspired drive's noise whose effect a one-compartment fit's
#: intervals count (:func:`_drive_covariance`); the variance they estimate is within
#: about sqrt(2 / 16) = 35 % of its own value, and, being about a third of the total,
#: moves the intervals' width by about 6 % [-].
DRIVE_REPLICATES = 16
#: Seed of those replicates (a fit is deterministic) [-].
DRIVE_SEED = 20261224
#: Most compartments.
MAX_COMPARTMENTS = 3
#: Two-sided 95 % normal quantile.
Z95 = 1.959963984540054
#: Gauss-Newton steps of the other parameters at each point of a likelihood profile [-].
PROFILE_STEPS = 2
#: Model level (:class:`_Model`) of the profiles.
PROFILE_LEVEL = 1
#: Where the profile's stepped lung is taken, in units of the linearised half-width [-].
PROFILE_START = 0.5
#: Farthest a profile's end is extrapolated, in units of the linearised half-width [-].
PROFILE_REACH = 3.0
#: Bounds of VD [L], ELV [L] and Qp [L/min] (the Subject's physiological ranges).
BOUNDS = ((0.01, 0.1, 0.1), (1.0, 15.0, 40.0))

_FRACTIONS = ("volume_fraction", "ventilation_fraction", "perfusion_fraction")


# --------------------------------------------------------------------------- data


@dataclass
class _Data:
    """One recording prepared for the fit (at the fit's sampling rate)."""

    t: np.ndarray
    flow: np.ndarray
    vol: np.ndarray
    fi: np.ndarray
    fbar: float
    idx: np.ndarray          # fitted samples (indices into t)
    target: np.ndarray       # fitted concentrations [fraction]
    weight: np.ndarray       # 1 / noise SD of each fitted concentration [1/fraction]
    sigma: float             # noise SD of one recorded sample [fraction]
    tau: tuple               # time constants of the analyser stages modelled [s]
    fs: float                # fit sampling rate [Hz]
    period: float
    min_elv: float
    pattern: dict            # breathing pattern: vt [L], rr [1/min], ti [s], gamma [1/s]
    window: tuple[float, float]
    warnings: list = field(default_factory=list)
    _layouts: dict = field(default_factory=dict, repr=False, compare=False)
    _need: object = field(default=None, repr=False, compare=False)

    def signals(self, level: int = 0):
        """The drive's :class:`~istlung.model.engine.DrivenSignals` at a model level.

        Level 0 steps at most :data:`~istlung.analysis.model_fit.MAX_STEP` (the
        fitted model), 1 at most :data:`COARSE_STEP`, 2 at most
        :data:`JACOBIAN_STEP`; each laid out once.
        """
        if level not in self._layouts:
            step = (MAX_STEP, COARSE_STEP, JACOBIAN_STEP)[level]
            if level == 0:
                self._layouts[0] = DrivenSignals(self.t, self.flow, self.fi, volume_l=self.vol,
                                                 max_step=step)
            else:
                self._layouts[level] = self.signals(0).with_max_step(step)
        return self._layouts[level]

    @property
    def need(self) -> np.ndarray:
        """The fitted samples as a mask of the drive's samples."""
        if self._need is None:  # as the kernel takes it (no conversion per run)
            self._need = np.zeros(self.t.size, dtype=np.uint8)
            self._need[self.idx] = 1
        return self._need


def _noise_sd(f: np.ndarray, use: np.ndarray) -> float:
    """Noise SD of the recorded concentration from second differences within expirations."""
    ok = use[1:-1] & use[:-2] & use[2:]
    d2 = (f[2:] - 2.0 * f[1:-1] + f[:-2])[ok]
    if d2.size < 20:
        return float("nan")
    mad = float(np.median(np.abs(d2 - np.median(d2))))
    return 1.4826 * mad / math.sqrt(6.0)


def _pattern(t: np.ndarray, flow: np.ndarray, vol: np.ndarray, breaths, w0: float) -> dict:
    """Median breathing pattern of the window: vt [L], rr [1/min], ti [s], gamma [1/s]."""
    ii = breaths["i_insp"].to_numpy()
    ie = breaths["i_exp"].to_numpy()
    iend = breaths["i_end"].to_numpy()
    keep = t[ii] >= w0
    if keep.sum() >= 3:
        ii, ie, iend = ii[keep], ie[keep], iend[keep]
    vt = float(np.median(vol[ie] - vol[ii]))
    tb = float(np.median(t[iend] - t[ii]))
    ti = float(np.median(t[ie] - t[ii]))
    # passive expiration: |flow| decays as exp(-gamma t); least-squares slope of log|flow|
    # over the middle of each expiration (sums over each breath's samples at once)
    n = iend - ie
    lo, hi = ie + n // 5, ie + (4 * n) // 5
    ok = hi - lo >= 4
    slopes = np.empty(0)
    if ok.any():
        lo, hi = lo[ok], hi[ok]
        a, b = int(lo[0]), int(hi[-1])
        q = -np.asarray(flow[a:b + 1], dtype=float)  # one sample more: hi may be the end
        pos = q > 0
        y = np.log(np.where(pos, q, 1.0))
        tt = np.asarray(t[a:b + 1], dtype=float) - float(t[a])
        at = np.ravel(np.column_stack([lo - a, hi - a]))
        k, st, stt, sy, sty, bad = (np.add.reduceat(c, at)[::2] for c in (
            np.ones_like(tt), tt, tt * tt, y, tt * y, (~pos).astype(float)))
        sxx = stt - st * st / k
        good = (bad == 0) & (sxx > 0)
        slopes = -(sty - st * sy / k)[good] / sxx[good]
    gamma = float(np.median(slopes)) if slopes.size else 1.0
    return dict(vt=vt, rr=60.0 / tb if tb > 0 else float("nan"), ti=ti,
                gamma=float(np.clip(gamma, 0.05, 20.0)) if math.isfinite(gamma) else 1.0)


def _condition(recording, period: float, discard, window, options: dict):
    """Condition one recording; its full-rate drive, analyser response and pattern."""
    cond = condition(recording, period, delay=options.get("delay", "auto"),
                     response_time=options.get("response_time", "auto"),
                     flow_correction=options.get("flow_correction", "auto"))
    rec = cond.aligned
    # every stage of the analyser's response (one or two), modelled on the output
    tau = tuple(x for x in analyser_time_constants(cond.info) if x > 0.0)
    t_all = np.asarray(rec.time_s, dtype=float)
    w0, w1, _ = analysis_window(t_all, period, discard, window)
    t0 = float(t_all[0])
    d = prepare_drive(rec, w0 - t0, w1 - w0, tau)
    pattern = _pattern(d.t, d.flow, d.vol, d.breaths, w0)
    return dict(drive=d, tau=tau, period=float(period), pattern=pattern,
                warnings=cond.warnings + d.warnings, sigma=_noise_sd(d.f, d.use))


def _at_rate(c: dict, fit_fs: float, vd_guess: float) -> _Data:
    """A conditioned recording sampled down to about ``fit_fs`` [Hz] for the fit."""
    d = c["drive"]
    fs = 1.0 / float(np.median(np.diff(d.t)))
    k = max(1, int(round(fs / fit_fs)))
    h = k // 2                                # half-width of the centred mean
    n = d.t.size
    grid = np.arange(0, n, k)
    use = d.use
    # the drive also keeps SWITCH_SAMPLES samples on either side of every flow reversal
    # (placing the switch and resolving the expiration front: at 12.5 Hz the drive is
    # then within about 1e-5 of the full-rate one instead of 2e-4, at 25 Hz within
    # about 1e-5 instead of 4e-5); only the regular
    # grid is fitted, so no recorded sample counts twice
    insp = d.flow > 0
    sw = np.flatnonzero(insp[1:] != insp[:-1])
    near = (sw[:, None] + np.arange(1 - SWITCH_SAMPLES, SWITCH_SAMPLES + 1)[None, :]).ravel()
    keep = np.zeros(n, dtype=bool)
    keep[grid] = True
    keep[near[(near >= 0) & (near < n)]] = True
    sel = np.flatnonzero(keep)
    # centred mean of 2h+1 samples where they all lie in the same expiration (in `use`)
    cs_f = np.empty(n + 1)
    cs_f[0] = 0.0
    np.cumsum(d.f, out=cs_f[1:])
    cs_u = np.empty(n + 1, dtype=np.int64)
    cs_u[0] = 0
    np.cumsum(use, out=cs_u[1:])
    fit_idx = grid[use[grid]]
    lo = np.clip(fit_idx - h, 0, n)
    hi = np.clip(fit_idx + h + 1, 0, n)
    full = (cs_u[hi] - cs_u[lo]) == (2 * h + 1)
    # at the expiration front (the first FRONT_DEADSPACES deadspace volumes expired) the
    # concentration curves too much for a mean to stand for the centre value: the
    # recorded sample itself is fitted there (the start of each fitted sample's
    # expiration: the last sample at or before it that follows a non-expiration, else 0)
    begins = np.flatnonzero(~insp & np.concatenate([[True], insp[:-1]]))
    at = np.searchsorted(begins, fit_idx, side="right") - 1
    start = np.where(at >= 0, begins[np.maximum(at, 0)], 0) if begins.size else 0
    expired = d.vol[start] - d.vol[fit_idx]
    full &= ~(~insp[fit_idx] & (expired < FRONT_DEADSPACES * vd_guess))
    mean = np.where(full, (cs_f[hi] - cs_f[lo]) / (2 * h + 1), d.f[fit_idx])
    count = np.where(full, 2 * h + 1, 1)
    sigma = c["sigma"]
    if not math.isfinite(sigma) or sigma <= 0.0:
        sigma = 1e-7
    sigma = max(sigma, 1e-7)
    weight = np.sqrt(count) / sigma
    return _Data(t=d.t[sel], flow=d.flow[sel], vol=d.vol[sel], fi=d.fi[sel], fbar=d.fbar,
                 idx=np.searchsorted(sel, fit_idx), target=mean, weight=weight, sigma=sigma,
                 tau=c["tau"], fs=fs / k, period=c["period"], min_elv=d.min_elv,
                 pattern=c["pattern"], window=d.window, warnings=c["warnings"])


# --------------------------------------------------------------------------- model


def _fractions(s: np.ndarray) -> np.ndarray:
    """Fractions of N compartments from their N - 1 stick-breaking proportions.

    ``f_j = s_j (1 - f_2 - ... - f_{j-1})`` for j = 2 .. N, and the first
    compartment holds the rest: positive fractions summing to 1 for every
    ``s`` in the open unit box, and for N = 2 the parameter is the fraction.
    """
    out = np.empty(s.size + 1)
    rest = 1.0
    for j, v in enumerate(s):
        out[j + 1] = rest * float(v)
        rest -= out[j + 1]
    out[0] = rest
    return out


def _proportions(f: np.ndarray) -> np.ndarray:
    """Stick-breaking proportions of fractions 2 .. N (the inverse of :func:`_fractions`)."""
    out = np.empty(f.size - 1)
    rest = 1.0
    for j in range(1, f.size):
        out[j - 1] = float(f[j]) / rest if rest > 0.0 else 0.0
        rest -= float(f[j])
    return out


def _unpack(x: np.ndarray, n: int):
    """(vd, elv, qp, fV, fT, fQ) of a parameter vector (compartments unsorted)."""
    vd, elv, qp = (math.exp(float(v)) for v in x[:3])
    fr = [_fractions(x[3 + g * (n - 1): 3 + (g + 1) * (n - 1)]) for g in range(3)]
    return vd, elv, qp, fr[0], fr[1], fr[2]


def _pack(vd, elv, qp, fv, ft, fq) -> np.ndarray:
    out = [math.log(vd), math.log(elv), math.log(qp)]
    lo, hi = FRACTION_BOUND * 1.01, 1.0 - FRACTION_BOUND * 1.01
    for f in (fv, ft, fq):
        f = np.clip(np.asarray(f, dtype=float), 1e-6, None)
        out.extend(np.clip(_proportions(f / f.sum()), lo, hi))
    return np.array(out, dtype=float)


class _Model:
    """Weighted residuals of an N-compartment lung over all recordings.

    Three levels of the driven model: 0, the fitted one (the engine's longest
    step, :data:`~istlung.analysis.model_fit.MAX_STEP`); 1, longer steps
    (:data:`COARSE_STEP`, about a quarter of the cost), on which the starts are
    first fitted; 2, longer still (:data:`JACOBIAN_STEP`), on which the starts
    are ranked and whose finite differences give the Jacobian. Near a lung's solution the levels
    differ by about 1e-6 in the fraction, against a noise of 5e-4.
    """

    def __init__(self, data: list[_Data], n: int, body, ostwald: float):
        self.data, self.n, self.body, self.ostwald = data, n, body, ostwald
        self.nfev = 0
        self.runs = [0, 0, 0]  # residual evaluations per model level
        self.m = int(sum(d.target.size for d in data))
        self.ranked = 0  # starts ranked (runs of the first recording on level 2)
        self._last: dict = {}  # per level, the last two evaluations (a step and its trial)

    def subject(self, x):
        vd, elv, qp, fv, ft, fq = _unpack(x, self.n)
        return Subject(vd=vd, va=elv, vt=min(2.0 * vd + 0.1, 4.9), ti=0.5, rr=30.0, gamma=1.0,
                       shunt=0.0, cardiac_output=qp, tidal_fraction=tuple(ft),
                       volume_fraction=tuple(fv), perfusion_fraction=tuple(fq),
                       body=self.body, name="fit")

    def mouth(self, x, d: _Data, level: int = 0) -> np.ndarray:
        """Modelled mouth concentration of recording ``d`` (all samples, or the fitted ones)."""
        return self._mouth(_unpack(x, self.n), d, level)

    def _mouth(self, lung: tuple, d: _Data, level: int) -> np.ndarray:
        return self.run(lung, d, d.signals(level))

    def run(self, lung: tuple, d: _Data, sig: DrivenSignals) -> np.ndarray:
        """Mouth concentration of ``lung`` (:func:`_unpack`) on recording ``d`` driven by
        ``sig``, through its analyser response (the fitted samples only without one)."""
        vd, elv, qp, fv, ft, fq = lung
        fm = sig.run_lung(vd, elv, qp, body=self.body, ostwald=self.ostwald,
                          initial_f=d.fbar, fractions=(fv, ft, fq),
                          samples=d.need if not d.tau else None)
        for stage in d.tau:
            fm = analyser(fm, d.fs, 0.0, stage)
        return fm

    def fitted(self, x, level: int = 0) -> list[np.ndarray]:
        """Modelled concentration at each recording's fitted samples (the last ones kept)."""
        key = np.asarray(x, dtype=float).tobytes()
        last = self._last.setdefault(level, {})
        if key in last:
            return last[key]
        if level == 0:
            self.nfev += 1
        self.runs[level] += 1
        out = []
        lung = _unpack(x, self.n)
        for d in self.data:
            try:
                out.append(self._mouth(lung, d, level)[d.idx])
            except IstlungError:
                # the flow empties a compartment: a large, constant misfit the optimiser
                # steps back from
                out.append(d.target + 0.05)
        if len(last) >= 2:
            del last[next(iter(last))]
        last[key] = out
        return out

    def residual(self, x, level: int = 0) -> np.ndarray:
        out = np.empty(self.m)
        at = 0
        for d, f in zip(self.data, self.fitted(x, level), strict=True):
            seg = out[at:at + f.size]
            np.subtract(f, d.target, out=seg)
            seg *= d.weight
            at += f.size
        return out

    def rank_cost(self, x) -> float:
        """Weighted RSS of a start on level 2, on the first recording only (its ranking)."""
        d = self.data[0]
        self.ranked += 1
        try:
            f = self._mouth(_unpack(x, self.n), d, 2)[d.idx]
        except IstlungError:
            f = d.target + 0.05
        return _dot_self(d.weight * (f - d.target))

    def coarse_residual(self, x) -> np.ndarray:
        return self.residual(x, 1)

    def jacobian_residual(self, x) -> np.ndarray:
        return self.residual(x, 2)


def _bounds(n: int, data: list[_Data]):
    lo = [math.log(BOUNDS[0][0]), math.log(max(BOUNDS[0][1], max(d.min_elv for d in data))),
          math.log(BOUNDS[0][2])]
    hi = [math.log(BOUNDS[1][0]), math.log(BOUNDS[1][1]), math.log(BOUNDS[1][2])]
    k = 3 * (n - 1)
    return (np.array(lo + [FRACTION_BOUND] * k), np.array(hi + [1.0 - FRACTION_BOUND] * k))


def _candidates(n: int, base: tuple[float, float, float], prev=None) -> list[np.ndarray]:
    """Deterministic starting points of an n-compartment fit."""
    vd, elv, qp = base
    out = []
    if n == 1:
        return [_pack(vd, elv, qp, [1.0], [1.0], [1.0])]
    if prev is not None:
        # the (n-1)-compartment solution with each compartment split in two (one with a
        # lower, one with a higher specific ventilation): nested, so never worse
        pv, pt, pq = prev
        for j in range(n - 1):
            for s in (0.9, 0.6):
                fv = np.concatenate([pv[:j], [pv[j] / 2, pv[j] / 2], pv[j + 1:]])
                ft = np.concatenate([pt[:j], [pt[j] / 2 * s, pt[j] / 2 * (2 - s)], pt[j + 1:]])
                fq = np.concatenate([pq[:j], [pq[j] / 2, pq[j] / 2], pq[j + 1:]])
                out.append(_pack(vd, elv, qp, fv, ft, fq))
    fv = np.full(n, 1.0 / n)
    for spread in (3.0, 10.0):
        ft = spread ** np.linspace(-0.5, 0.5, n)
        ft = ft / ft.sum() * 1.0
        ft = ft / ft.sum()
        for fq in (fv, ft, (1.0 / ft) / np.sum(1.0 / ft)):
            out.append(_pack(vd, elv, qp, fv, ft, fq))
    # a small, poorly ventilated, well perfused compartment and the converse
    small = np.array([0.2] + [0.8 / (n - 1)] * (n - 1))
    for ft0, fq0 in ((0.05, 0.5), (0.4, 0.05)):
        ft = np.array([ft0] + [(1 - ft0) / (n - 1)] * (n - 1))
        fq = np.array([fq0] + [(1 - fq0) / (n - 1)] * (n - 1))
        out.append(_pack(vd, elv, qp, small, ft, fq))
    return out


@dataclass
class _Solution:
    n: int
    x: np.ndarray
    cost: float              # 0.5 * weighted RSS
    jac: np.ndarray
    m: int
    nfev: int
    message: str
    success: bool
    residual: np.ndarray = None   # weighted residuals at x
    clusters: np.ndarray = None   # first residual of each expiration (of every recording)
    runs: tuple = (0, 0, 0)       # residual evaluations per model level (all recordings)
    ranked: int = 0               # starts ranked (on the first recording)

    @property
    def p(self) -> int:
        return self.x.size

    @property
    def rss(self) -> float:
        return 2.0 * self.cost

    @property
    def bic(self) -> float:
        return self.m * math.log(max(self.rss, 1e-300) / self.m) + self.p * math.log(self.m)

    @property
    def aic(self) -> float:
        return self.m * math.log(max(self.rss, 1e-300) / self.m) + 2.0 * self.p


@dataclass
class _Fit:
    """Outcome of :func:`_levenberg_marquardt`."""

    x: np.ndarray
    cost: float              # 0.5 |fun(x)|^2
    r: np.ndarray            # fun(x)
    jac_t: np.ndarray        # Jacobian transposed (p, m), taken at `at` and secant-updated
    at: np.ndarray           # where its finite differences were taken
    nfev: int
    njev: int
    success: bool
    message: str


def _damped_step(a, g, mu: float, room_down, room_up) -> tuple[np.ndarray, float]:
    """Levenberg-Marquardt step, at most TRUST long and cut back to the box.

    The damping is raised until the step is at most :data:`TRUST` long; a step
    that would leave the box is shortened along its direction to where it
    meets the first bound (which it then lands on exactly), so it still lowers
    the damped model (clipping it component by component may not).
    """
    dz = _bounded_step(a, g, mu, room_down, room_up)
    while float(np.max(np.abs(dz))) > TRUST:
        mu = max(4.0 * mu, MU0)
        dz = _bounded_step(a, g, mu, room_down, room_up)
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(dz < 0.0, room_down / -dz, np.where(dz > 0.0, room_up / dz, np.inf))
    k = int(np.argmin(room))
    if room[k] < 1.0:
        dz = dz * room[k]
        dz[k] = -room_down[k] if dz[k] < 0.0 else room_up[k]
    return dz, mu


def _levenberg_marquardt(fun, x0, lo, hi, scale, max_nfev: int, jac_fun=None,
                         jac0=None, stale_failures: int = 1) -> _Fit:
    """Bounded least squares ``min 0.5 |fun(x)|^2``, ``lo <= x <= hi``, for a sloppy model.

    The building blocks of :func:`~istlung.analysis.model_fit.gauss_newton`
    (forward-difference Jacobians, of ``jac_fun`` when given, secant-updated
    along every step and recomputed where the fit has moved more than
    :data:`REFRESH` scales or after ``stale_failures`` failed steps in a row
    (the damping raised before; the coarse fit of :func:`_solve` uses
    :data:`STALE_FAILURES`); steps held at
    the bounds), with the damping a problem with nearly flat directions
    needs: steps at most :data:`TRUST` long (in units of ``scale``), and
    Nielsen's update of the damping from the ratio of the actual to the
    predicted decrease (so a valley that needs damping keeps it). Converged
    when the next step would lower the cost by less than :data:`COST_TOL`,
    moves no parameter by more than
    :data:`~istlung.analysis.model_fit.STEP_TOL` of its scale, or the last step
    gained less than :data:`COST_TOL`, with a Jacobian taken within
    :data:`~istlung.analysis.model_fit.JAC_FINAL` (else it is taken again and
    the fit goes on). ``jac0`` = (Jacobian transposed, where it was taken)
    starts from a Jacobian already at hand.
    """
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    r = np.ascontiguousarray(fun(x), dtype=float)
    cost = 0.5 * _dot_self(r)
    nfev, njev = 1, 0
    if jac0 is not None and np.max(np.abs(x - jac0[1]) / scale) <= JAC_FINAL:
        jac, at = np.array(jac0[0]), np.array(jac0[1])
    else:
        jac, at, njev = _fd_jacobian(fun, x, r, lo, hi, jac_fun), x.copy(), 1
    scratch = np.empty(r.size)
    mu, nu = MU0, 2.0
    fails = 0
    message, success = f"the evaluation budget ({max_nfev}) ran out", False

    def fresh() -> bool:
        return float(np.max(np.abs(x - at) / scale)) <= JAC_FINAL

    while True:
        a, g, _ = _normal_equations(jac, r, scale)
        try:
            dz, mu = _damped_step(a, g, mu, (x - lo) / scale, (hi - x) / scale)
        except np.linalg.LinAlgError:
            message = "the Jacobian is singular"
            break
        xn, dzn, predicted = clipped_step(x, dz, scale, lo, hi, a, g)
        if float(np.max(np.abs(dzn))) <= STEP_TOL or 0.0 <= predicted <= COST_TOL:
            if fresh():
                success, message = True, "converged: the next step would not lower the cost"
                break
            jac, at, njev = _fd_jacobian(fun, x, r, lo, hi, jac_fun), x.copy(), njev + 1
            continue
        if predicted < 0.0:  # round-off of a step held at the bounds: damp it
            mu, nu = max(mu, MU0) * nu, 2.0 * nu
            continue
        if nfev >= max_nfev:
            break
        rn, cost_n = trial_step(fun, jac, x, xn, r, dzn, scale, scratch)
        nfev += 1
        if cost_n < cost:
            gain = cost - cost_n
            x, r, cost = xn, rn, cost_n
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * gain / predicted - 1.0) ** 3)
            nu = 2.0
            if gain < COST_TOL and fresh():
                success, message = True, "converged: the last step lowered the cost by less " \
                                         "than the tolerance"
                break
            refresh = float(np.max(np.abs(x - at) / scale)) > REFRESH
            fails = 0
        else:
            # a Jacobian carried from elsewhere (secant-updated, also along this step) is
            # renewed only after `stale_failures` failed steps in a row; before, more damping
            fails += 1
            refresh = fails >= stale_failures and not np.array_equal(at, x)
            if not refresh:
                mu, nu = max(mu, MU0) * nu, 2.0 * nu
        if refresh:
            fails = 0
            jac, at, njev = _fd_jacobian(fun, x, r, lo, hi, jac_fun), x.copy(), njev + 1
    return _Fit(x=x, cost=cost, r=r, jac_t=jac, at=at, nfev=nfev, njev=njev, success=success,
                message=message)


def _step_scale(p: int) -> np.ndarray:
    """Typical steps of the ``p`` fit coordinates: a unit in the log totals,
    :data:`PROPORTION_SCALE` in the proportions."""
    return np.concatenate([np.ones(3), np.full(p - 3, PROPORTION_SCALE)])


def _solve(model: _Model, starts: list[np.ndarray], n_starts: int, max_nfev: int) -> _Solution:
    """Least squares from the best-ranked starts: on the coarse model, then the full one.

    Every start is ranked by its cost on level 2 of :class:`_Model` for the
    first recording (:meth:`_Model.rank_cost`; the candidates differ grossly,
    and the ranking by all recordings agreed in every one of 100 random
    subjects); the best
    ``n_starts`` are fitted on the coarse model (level 1)
    (:func:`_levenberg_marquardt`), and the best of those is refined on the
    full model (level 0), which near the solution differs by little, so that
    takes a few full runs. The Jacobians are finite differences of level 2,
    secant-updated along the steps.
    """
    lo, hi = _bounds(model.n, model.data)
    starts = [np.clip(s, lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo)) for s in starts]
    scale = _step_scale(lo.size)
    if len(starts) > n_starts:
        costs = [model.rank_cost(s) for s in starts]
        order = np.argsort(costs, kind="stable")[:n_starts]
        starts = [starts[i] for i in order]
    best = None
    for s in starts:
        sol = _levenberg_marquardt(model.coarse_residual, s, lo, hi, scale, max_nfev,
                                   jac_fun=model.jacobian_residual,
                                   stale_failures=STALE_FAILURES)
        if best is None or sol.cost < best.cost:
            best = sol
    sol = _levenberg_marquardt(model.residual, best.x, lo, hi, scale, max_nfev,
                               jac_fun=model.jacobian_residual, jac0=(best.jac_t, best.at))
    return _Solution(n=model.n, x=sol.x, cost=float(sol.cost), jac=sol.jac_t.T, m=model.m,
                     nfev=model.nfev, message=str(sol.message), success=bool(sol.success),
                     residual=sol.r, clusters=_expirations(model.data), runs=tuple(model.runs),
                     ranked=model.ranked)


def _expirations(data: list[_Data]) -> np.ndarray:
    """Index of the first stacked residual of each expiration of every recording.

    A recording's fitted samples lie on a regular grid; a gap of more than one
    grid interval is an inspiration (or left-out samples) between them.
    """
    starts, offset = [], 0
    for d in data:
        t = d.t[d.idx]
        new = np.concatenate([[True], np.diff(t) > 1.5 / d.fs])
        starts.append(offset + np.flatnonzero(new))
        offset += t.size
    return np.concatenate(starts)


def _dot_self(r: np.ndarray) -> float:
    return float(_dot(r, r))


# --------------------------------------------------------------------------- result


@dataclass
class LungFit:
    """A fitted lung of N alveolar compartments (see :func:`fit_lung`).

    Attributes
    ----------
    vd_l, elv_l, qp_l_min : float
        Deadspace [L], total relaxed alveolar volume ELV [L], pulmonary blood
        flow Qp [L/min].
    vd_ci, elv_ci, qp_ci : (float, float)
        Their 95 % intervals, same units.
    compartments : pandas.DataFrame
        One row per compartment in increasing specific ventilation:
        ``volume_fraction``, ``ventilation_fraction``, ``perfusion_fraction``
        [-] with ``*_ci_low`` / ``*_ci_high``, ``volume_l`` [L],
        ``ventilation_l_min`` and ``perfusion_l_min`` [L/min],
        ``specific_ventilation_per_min`` (V̇/V) [1/min] and ``vq`` (V̇/Q) [-].
    indices : dict
        ``sd_log_specific_ventilation`` (ventilation-weighted SD of log V̇/V),
        ``sd_log_vq`` (perfusion-weighted SD of log V̇/Q), ``elv_ratio``
        (ELV60/ELV180), ``qp_ratio`` (Qp60/Qp180) [-], each with ``*_ci``
        where available, and ``alveolar_ventilation_l_min`` [L/min].
    selected_compartments : int
        N of the smallest BIC among 1 .. ``n_compartments``.
    identifiable : dict of str to bool
        Per quantity (``vd_l``, ``elv_l``, ``qp_l_min``,
        ``volume_fraction_1``, ..., ``perfusion_fraction_N``).
    identifiability_notes : list of str
        The quantities the data do not constrain, in words; in a fit of fewer
        compartments than :func:`fit_lung` was asked for (in :attr:`fits`),
        also that its intervals assume that number, with the totals'
        intervals of the largest fit.
    models : pandas.DataFrame
        One row per N fitted: ``n_compartments``, ``n_parameters``,
        ``rss`` (weighted), ``bic``, ``aic``, ``nfev``.
    n_compartments : int
        N of this fit.
    periods : list of float
        Forcing period of each recording [s].
    period_sources : list of str
        Where each period came from: ``"given"``, ``"metadata"`` or the
        estimate from the inspired concentration (``"estimated from the
        inspired concentration: 59.98 +- 0.05 s"``, see
        :func:`~istlung.analysis.period.estimate_period`).
    diagnostics : dict
        Noise levels, residual RMS per recording, scale factor, evaluations
        (``nfev``: of the fitted model; ``model_runs``: of the fitted, coarse
        and Jacobian models, each of all recordings, see :class:`_Model`;
        ``ranked_starts``: starts ranked, each one run of the first
        recording's Jacobian model), ``profile_rise``: the cost rise over its
        threshold at each profile's stepped lung (:func:`_profile_ends`).
    warnings : list of str
    subject : Subject
        The fitted lung as a subject (breathing pattern placeholder, no shunt).
    traces : list of dict
        Per recording: ``time_s`` [s], ``measured`` and ``fitted`` expired
        concentration [fraction] at the fitted samples, ``period`` [s].
    fits : dict of int to LungFit
        The fit of every N from 1 to ``n_compartments`` (this one included;
        the others without the paper's ratios). :attr:`selected` is the one
        the BIC selects: its totals are the better estimate when the data do
        not support N compartments.
    """

    vd_l: float
    elv_l: float
    qp_l_min: float
    vd_ci: tuple[float, float]
    elv_ci: tuple[float, float]
    qp_ci: tuple[float, float]
    compartments: pd.DataFrame
    indices: dict
    selected_compartments: int
    identifiable: dict
    identifiability_notes: list
    models: pd.DataFrame
    n_compartments: int
    periods: list
    diagnostics: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    subject: object = None
    traces: list = field(default_factory=list, repr=False)
    fits: dict = field(default_factory=dict, repr=False)
    period_sources: list = field(default_factory=list)

    @property
    def selected(self) -> LungFit:
        """The fit with the BIC-selected number of compartments (its own LungFit)."""
        return self.fits.get(self.selected_compartments, self)

    def to_dict(self) -> dict:
        """JSON-ready summary (keys ``vd_l``, ``elv_l``, ``qp_l_min``, ``compartments``, ...)."""
        sel = self.selected
        comps = []
        for row in self.compartments.to_dict(orient="records"):
            c = {}
            for name in _FRACTIONS:
                c[name] = float(row[name])
                c[name + "_ci"] = [float(row[name + "_ci_low"]), float(row[name + "_ci_high"])]
            for name in ("volume_l", "ventilation_l_min", "perfusion_l_min",
                         "specific_ventilation_per_min", "vq"):
                c[name] = float(row[name])
            comps.append(c)
        return {
            "vd_l": self.vd_l, "vd_ci": list(self.vd_ci),
            "elv_l": self.elv_l, "elv_ci": list(self.elv_ci),
            "qp_l_min": self.qp_l_min, "qp_ci": list(self.qp_ci),
            "n_compartments": self.n_compartments,
            "compartments": comps,
            "indices": {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in self.indices.items()},
            "identifiable": dict(self.identifiable),
            "identifiability_notes": list(self.identifiability_notes),
            "selected_compartments": self.selected_compartments,
            "selected": {k: (list(v) if isinstance(v, tuple) else v) for k, v in (
                ("vd_l", sel.vd_l), ("vd_ci", sel.vd_ci), ("elv_l", sel.elv_l),
                ("elv_ci", sel.elv_ci), ("qp_l_min", sel.qp_l_min), ("qp_ci", sel.qp_ci))},
            "models": self.models.to_dict(orient="records"),
            "periods": list(self.periods),
            "period_sources": list(self.period_sources),
            "warnings": list(self.warnings),
        }


def _to_natural(x: np.ndarray, n: int) -> np.ndarray:
    """Natural coordinates of a parameter vector: log VD, log ELV, log Qp, fractions 2..N."""
    vd, elv, qp, fv, ft, fq = _unpack(x, n)
    return np.concatenate([[math.log(vd), math.log(elv), math.log(qp)], fv[1:], ft[1:], fq[1:]])


def _from_natural(u: np.ndarray, n: int) -> np.ndarray:
    out = [u[0], u[1], u[2]]
    for g in range(3):
        rest = u[3 + g * (n - 1): 3 + (g + 1) * (n - 1)]
        out.extend(_proportions(np.concatenate([[1.0 - float(np.sum(rest))], rest])))
    return np.array(out, dtype=float)


def _natural_fractions(u: np.ndarray, n: int):
    fr = []
    for g in range(3):
        rest = u[3 + g * (n - 1): 3 + (g + 1) * (n - 1)]
        fr.append(np.concatenate([[1.0 - float(np.sum(rest))], rest]))
    return fr


def _derived(u: np.ndarray, n: int, order: np.ndarray, va_dot: float) -> np.ndarray:
    """Quantities whose intervals are reported, as functions of the natural coordinates.

    log VD, log ELV, log Qp; each fraction (sorted compartments); log of each
    compartment's V̇/V and V̇/Q; the two SD indices.
    """
    elv, qp = math.exp(u[1]), math.exp(u[2])
    fv, ft, fq = (f[order] for f in _natural_fractions(u, n))
    out = [u[0], u[1], u[2]]
    for f in (fv, ft, fq):
        out.extend(f)
    fv_ = np.clip(fv, 1e-12, None)
    ft_ = np.clip(ft, 1e-12, None)
    out.extend(np.log(ft_ * va_dot / (fv_ * elv)))
    out.extend(np.log(ft_ * va_dot / np.clip(fq * qp, 1e-12, None)))
    out.extend(_sd_indices(fv_, ft_, np.clip(fq, 0.0, None)))
    return np.array(out, dtype=float)


def _sd_indices(fv, ft, fq) -> tuple[float, float]:
    ls = np.log(ft / fv)
    m = float(np.sum(ft * ls))
    sd_sv = math.sqrt(max(float(np.sum(ft * (ls - m) ** 2)), 0.0))
    lq = np.log(ft / np.clip(fq, 1e-12, None))
    mq = float(np.sum(fq * lq))
    sd_vq = math.sqrt(max(float(np.sum(fq * (lq - mq) ** 2)), 0.0))
    return sd_sv, sd_vq


def _covariance(sol: _Solution, model: _Model | None = None
                ) -> tuple[np.ndarray, np.ndarray, float]:
    """Natural coordinates at the solution and their covariance, and the scale s^2.

    Taken in the natural coordinates (log VD, log ELV, log Qp, fractions), not
    in the fit's proportions: at a fraction near 0 they would hide how the
    totals trade off against it. A vague prior (SD :data:`PRIOR_SD`) keeps
    unconstrained directions finite. The covariance is the sandwich
    ``H^-1 (B + P) H^-1`` with ``H = J^T J / s^2 + P`` (``P`` the prior's
    precision) and ``B`` the cluster-robust variance of the score: the sum
    over expirations of the outer products of each expiration's summed
    scores ``J_i r_i / s^2`` (times ``G / (G - 1)`` for G expirations). It
    equals the Gauss-Newton ``H^-1`` for independent residuals, and stays
    right where the residuals of one expiration are correlated: neighbouring
    fitted means share a recorded sample, the analyser smooths the signal and
    a misfit of the model lasts for a whole expiration; with correlated
    residuals the Gauss-Newton information counts more independent samples
    than there are, and its intervals are too narrow. Given the ``model`` of a
    one-compartment fit, the variance of the score from the noise of the inspired
    drive (:func:`_drive_covariance`, fit coordinates = natural ones for N = 1) is
    added to ``B``.
    """
    n = sol.n
    dof = max(sol.m - sol.p, 1)
    s2 = max(sol.rss / dof, 1e-300)
    u = _to_natural(sol.x, n)
    # J_u = J dx/du, formed through the narrow products only (J^T J compiled, the scores
    # summed per expiration first): a threaded BLAS is slow on tall, narrow matrices
    dxdu = (np.eye(sol.p) if n == 1 else
            _gradient(lambda v: _from_natural(v, n), u, h=1e-7))
    jtj = _gram(sol.jac)
    prior = np.eye(sol.p) / PRIOR_SD ** 2
    h_inv = np.linalg.inv(dxdu.T @ jtj @ dxdu / s2 + prior)
    if sol.residual is None or sol.clusters is None:
        return u, h_inv, s2
    scores = np.add.reduceat(sol.jac * (sol.residual / s2)[:, None], sol.clusters,
                             axis=0) @ dxdu
    g = scores.shape[0]
    meat = scores.T @ scores * (g / max(g - 1, 1)) + prior
    if model is not None and n == 1:
        meat = meat + _drive_covariance(sol, model, s2)
    return u, h_inv @ meat @ h_inv, s2


def _drive_sd(d: _Data) -> float:
    """Noise SD of the fit's inspired drive [fraction] (second differences in inspiration).

    The drive is the recorded (for a modelled analyser response, deconvolved)
    concentration of the inspirations, so it carries the analyser's noise.
    """
    sd = _noise_sd(d.fi, d.flow > 0)
    return sd if math.isfinite(sd) and sd > 0.0 else 0.0


def _drive_covariance(sol: _Solution, model: _Model, s2: float) -> np.ndarray:
    """Variance of the score from the noise of the inspired drive, not in the residuals.

    The model is driven by the recorded inspired concentration, whose noise
    moves the fitted lung as well: residual-based covariances miss most of
    it, since the lung's memory spreads one breath's inspired noise over the
    expirations of many breaths. It is estimated from
    :data:`DRIVE_REPLICATES` replicates of white noise of the drive's own
    noise SD (:func:`_drive_sd`) on each recording's inspired samples: the
    change ``dr`` of the weighted fitted concentrations at the solution (on
    the model of level 2 of :class:`_Model`, whose inspired gas per step is
    the drive's, as the fitted model's: the change is linear in the noise)
    gives the score ``J^T dr / s^2``, whose mean outer product over the
    replicates is returned, in fit coordinates (= natural ones for N = 1).
    (Less the part of it within expirations, which the cluster-robust meat
    of :func:`_covariance` might already count, it fell short of the spread
    of refits with new inspired noise by a third; whole, it is within the
    replicates' scatter of it.) One model run per recording and replicate. Without it the
    intervals of one-compartment lungs covered Qp in 87 % of random subjects,
    with the drive's noise taken away 93 % (docs/heterogeneity.md).
    """
    rng = np.random.default_rng(DRIVE_SEED)
    lung = _unpack(sol.x, model.n)
    base = model.fitted(sol.x, 2)
    jac = sol.jac / s2
    acc = np.zeros((sol.p, sol.p))
    sd = [np.where(d.flow > 0, _drive_sd(d), 0.0) for d in model.data]
    for _ in range(DRIVE_REPLICATES):
        dr = []
        for d, fb, sd_d in zip(model.data, base, sd, strict=True):
            e = rng.standard_normal(d.t.size) * sd_d
            sig = DrivenSignals(d.t, d.flow, d.fi + e, volume_l=d.vol, max_step=JACOBIAN_STEP)
            fm = model.run(lung, d, sig)
            dr.append((fm[d.idx] - fb) * d.weight)
        score = jac.T @ np.concatenate(dr)
        acc += np.outer(score, score)
    return acc / DRIVE_REPLICATES


def _gram(jac: np.ndarray) -> np.ndarray:
    """``J^T J`` of a tall Jacobian ``J`` (m, p) by the compiled normal equations."""
    jt = np.ascontiguousarray(jac.T)
    return _normal_equations(jt, np.zeros(jt.shape[1]), np.ones(jt.shape[0]))[0]


def _profile_ends(sol: _Solution, model: _Model, cov: np.ndarray, s2: float) -> tuple:
    """Lungs at the ends of the 95 % profile-likelihood intervals of ELV and Qp.

    On the model of level :data:`PROFILE_LEVEL` (:class:`_Model`), with the
    solution's Jacobian (secant-updated along the steps): the minimum of
    that level near the solution first (:data:`PROFILE_STEPS` damped
    Gauss-Newton steps; the levels' costs differ by a few units there).
    Then for ``k`` = log ELV and log Qp (fit coordinates 1 and 2) and each
    side, the lung :data:`PROFILE_START` of the way to the linearised end
    (``k`` moved by that part of 1.96 sandwich SE, the others along the
    linear profile trace ``C[:, k] / C[k, k]`` of the Gauss-Newton
    covariance ``C``) gets :data:`PROFILE_STEPS` steps of the other
    parameters with ``k`` held. Its cost rise ``D`` is compared with the
    adjusted likelihood-ratio threshold ``0.5 chi2_1(0.95) c s^2``, ``c``
    the ratio of the sandwich to the Gauss-Newton variance of ``k`` (at
    least 1: residuals correlated within an expiration make the rise of the
    cost ``c`` times its chi-square), so that for a quadratic cost the
    profile's end is the linearised one. The end is the lung on the line
    from the minimum through the stepped lung at ``sqrt(threshold / D)``
    times its distance (the signed root of the rise is linear in the
    distance for a quadratic cost), at most :data:`PROFILE_REACH` linearised
    half-widths: past the linearised end where the cost rises slower than
    its curvature at the solution says (a flat or curved valley), short of it
    where faster. Returns the four lungs (parameter vectors: ELV low, high,
    Qp low, high) and ``D`` over the threshold at each stepped lung.
    """
    lo, hi = _bounds(model.n, model.data)
    fun = model.coarse_residual if PROFILE_LEVEL == 1 else model.jacobian_residual
    jt = np.ascontiguousarray(sol.jac.T)
    jtj = _gram(sol.jac)
    # the profile's own minimum: the levels' costs differ by a few units near the solution
    x0, c0 = _profile_point(fun, sol.x, None, (jt, jtj), lo, hi)
    gn = np.linalg.inv(jtj + np.eye(sol.p) * (s2 / PRIOR_SD ** 2)) * s2
    ends, ratios = [], []
    for k in (1, 2):
        se = math.sqrt(max(float(cov[k, k]), 0.0))
        c = float(cov[k, k]) / float(gn[k, k])
        threshold = 0.5 * Z95 ** 2 * s2 * (c if math.isfinite(c) and c > 1.0 else 1.0)
        trace = gn[:, k] / gn[k, k]
        for side in (-1.0, 1.0):
            x = np.clip(x0 + trace * (side * PROFILE_START * Z95 * se), lo, hi)
            x, cost = _profile_point(fun, x, k, (jt, jtj), lo, hi)
            rise = cost - c0
            most = PROFILE_REACH / PROFILE_START
            # a cost that did not rise (or could not be evaluated): as far as allowed
            reach = (min(math.sqrt(threshold / rise), most)
                     if math.isfinite(rise) and rise > 0.0 else most)
            ends.append(np.clip(x0 + (x - x0) * reach, lo, hi))
            ratios.append(rise / threshold)
    return ends, ratios


def _profile_point(fun, x: np.ndarray, k: int | None, jac: tuple, lo, hi) -> tuple:
    """:data:`PROFILE_STEPS` damped Gauss-Newton steps of all parameters but ``k``.

    ``jac`` = (Jacobian transposed, ``J^T J``) at the solution, used for
    every step (a chord method: two steps from close to the valley's floor
    need no update). Returns the lung and its cost.
    """
    jt, jtj = jac
    free = np.arange(x.size) != (-1 if k is None else k)
    scale = _step_scale(x.size)
    a = (jtj * np.outer(scale, scale))[np.ix_(free, free)]
    lo_, hi_, sc = lo[free], hi[free], scale[free]
    x = x.copy()
    r = np.ascontiguousarray(fun(x), dtype=float)
    cost = 0.5 * _dot_self(r)
    mu = MU0
    for _ in range(PROFILE_STEPS):
        g = np.array([_dot(jt[i], r) for i in np.flatnonzero(free)]) * sc
        try:
            dz, mu = _damped_step(a, g, mu, (x[free] - lo_) / sc, (hi_ - x[free]) / sc)
        except np.linalg.LinAlgError:
            break
        yn, _, predicted = clipped_step(x[free], dz, sc, lo_, hi_, a, g)
        if predicted <= COST_TOL:
            break
        xn = x.copy()
        xn[free] = yn
        rn = np.ascontiguousarray(fun(xn), dtype=float)
        cost_n = 0.5 * _dot_self(rn)
        if cost_n < cost:
            x, r, cost = xn, rn, cost_n
        else:
            mu = max(mu, MU0) * 4.0
    return x, cost


def _profile_widen(sol: _Solution, model: _Model, cov_s2: tuple, fun, intervals) -> list:
    """Widen the linearised intervals (in place) to hold the lungs of :func:`_profile_ends`.

    ``intervals`` = (the totals' intervals, the fractions' intervals by name,
    the indices with the SD indices' intervals); ``fun`` maps natural
    coordinates to the quantities of :func:`_derived`. Every reported
    interval becomes the union of its linearised interval and the values at
    the four profile ends (lungs the data do not reject). Returns the cost
    rise over its threshold at each end's stepped lung.
    """
    cis, frac_ci, indices = intervals
    n = sol.n
    ends, rise = _profile_ends(sol, model, *cov_s2)
    vals = np.array([fun(_to_natural(x, n)) for x in ends])
    for i in range(3):
        cis[i] = _widen(cis[i], np.exp(vals[:, i]))
    for gi, name in enumerate(_FRACTIONS):
        for j in range(n):
            frac_ci[name][j] = _widen(frac_ci[name][j], np.clip(vals[:, 3 + gi * n + j], 0, 1))
    i_sd = 3 + 5 * n
    for off, key in enumerate(("sd_log_specific_ventilation_ci", "sd_log_vq_ci")):
        indices[key] = _widen(indices[key], np.clip(vals[:, i_sd + off], 0.0, None))
    return [float(v) for v in rise]


def _widen(ci: tuple, values) -> tuple:
    """The interval ``ci`` widened to hold ``values``."""
    return (min(ci[0], *values), max(ci[1], *values))


def _gradient(fun, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    f0 = fun(x)
    g = np.empty((f0.size, x.size))
    for i in range(x.size):
        xp = x.copy()
        xm = x.copy()
        xp[i] += h
        xm[i] -= h
        g[:, i] = (fun(xp) - fun(xm)) / (2 * h)
    return g


def _alveolar_ventilation(data: list[_Data], vd: float) -> float:
    """Alveolar ventilation RR (VT - VD) of the recordings [L/min] (mean over them)."""
    vals = [d.pattern["rr"] * (d.pattern["vt"] - vd) for d in data]
    return float(np.mean(vals))


def _paper_ratios(sub, data: list[_Data], warnings: list) -> dict:
    """ELV60/ELV180 and Qp60/Qp180 of the fitted lung (simulated, tidal method)."""
    pat = {k: float(np.median([d.pattern[k] for d in data]))
           for k in ("vt", "rr", "ti", "gamma")}
    try:
        lung = sub.replace(vt=pat["vt"], rr=pat["rr"], ti=pat["ti"], gamma=pat["gamma"],
                           name="fitted lung")
        res = {}
        for p in (60.0, 180.0):
            rec = simulate(lung, Protocol(period=p, fs=50.0), truth=False)
            res[p] = analyse(rec, method="tidal", delay=0.0, response_time=0.0,
                             flow_correction="none", strict=False, recirculation="none")
        return {"elv_ratio": res[60.0].elv / res[180.0].elv,
                "qp_ratio": res[60.0].qp / res[180.0].qp}
    except IstlungError as exc:
        warnings.append(f"the paper's ratios of the fitted lung could not be computed: {exc}")
        return {"elv_ratio": float("nan"), "qp_ratio": float("nan")}


def _ci_back(z: float, se: float) -> tuple[float, float]:
    """95 % interval of a quantity whose log is ``z`` with standard error ``se``."""
    return (math.exp(z - Z95 * se), math.exp(z + Z95 * se))


_WORDS = {"volume_fraction": "volume fraction", "ventilation_fraction": "ventilation fraction",
          "perfusion_fraction": "perfusion fraction"}


def _fraction_intervals(z, se, n: int) -> dict:
    """95 % interval of each fraction (clipped to [0, 1]) by name, per compartment."""
    frac_ci = {}
    for gi, name in enumerate(_FRACTIONS):
        rows = []
        for j in range(n):
            i = 3 + gi * n + j
            rows.append((1.0, 1.0) if n == 1 else
                        (max(z[i] - Z95 * se[i], 0.0), min(z[i] + Z95 * se[i], 1.0)))
        frac_ci[name] = rows
    return frac_ci


def _table(fr, frac_ci: dict, elv: float, qp: float, va_dot: float) -> pd.DataFrame:
    """The compartment table (compartments sorted by specific ventilation)."""
    fv, ft, fq = fr
    n = fv.size
    cols = {"compartment": np.arange(1, n + 1)}
    for name, vals in zip(_FRACTIONS, fr, strict=True):
        cols[name] = vals
        cols[name + "_ci_low"] = [c[0] for c in frac_ci[name]]
        cols[name + "_ci_high"] = [c[1] for c in frac_ci[name]]
    cols["volume_l"] = fv * elv
    cols["ventilation_l_min"] = ft * va_dot
    cols["perfusion_l_min"] = fq * qp
    cols["specific_ventilation_per_min"] = ft * va_dot / (fv * elv)
    cols["vq"] = ft * va_dot / np.clip(fq * qp, 1e-12, None)
    return pd.DataFrame(cols)


def _sd_index_intervals(z, se, n: int, va_dot: float) -> dict:
    i_sd = 3 + 5 * n
    sd_sv, sd_vq = float(z[i_sd]), float(z[i_sd + 1])
    return {
        "sd_log_specific_ventilation": sd_sv,
        "sd_log_specific_ventilation_ci": (max(sd_sv - Z95 * se[i_sd], 0.0),
                                           sd_sv + Z95 * se[i_sd]),
        "sd_log_vq": sd_vq,
        "sd_log_vq_ci": (max(sd_vq - Z95 * se[i_sd + 1], 0.0), sd_vq + Z95 * se[i_sd + 1]),
        "alveolar_ventilation_l_min": va_dot,
    }


def _identify_totals(totals, cis, ident: dict, notes: list) -> None:
    """Verdicts and words for VD, ELV and Qp (relative half-width)."""
    for (name, label, unit), value, ci in zip(
            (("vd_l", "deadspace VD", "L"), ("elv_l", "lung volume ELV", "L"),
             ("qp_l_min", "pulmonary blood flow Qp", "L/min")), totals, cis, strict=True):
        ok = (ci[1] - ci[0]) / 2.0 < RELATIVE_HALF_WIDTH * value
        ident[name] = bool(ok)
        if not ok:
            notes.append(f"the {label} is not constrained by these data: its 95 % interval "
                         f"spans {ci[0]:.3g}-{ci[1]:.3g} {unit}")


def _identify_fractions(fr, frac_ci: dict, selected: int, ident: dict, notes: list) -> None:
    """Verdicts and words for the fractions (half-width, edge of the fit, BIC support)."""
    n = fr[0].size
    # a compartment with a fraction at the edge of the fit (near 0) makes the
    # Fisher-information intervals of all fractions unreliable (the asymptotics fail at a
    # bound; a spurious tiny compartment can look sharply determined)
    edge = [j for j in range(n) if n > 1 and min(f[j] for f in fr) < EDGE_FRACTION]
    for j in edge:
        small = [f"{_WORDS[nm]} {f[j]:.3f}" for nm, f in zip(_FRACTIONS, fr, strict=True)
                 if f[j] < EDGE_FRACTION]
        notes.append(f"compartment {j + 1} lies at the edge of the fit ({', '.join(small)}): "
                     "the intervals of the fractions are not reliable there, and no "
                     "fraction is reported as identifiable")
    # a split the data do not support (fewer compartments have the smaller BIC) has no
    # identifiable fractions either
    unsupported = n > 1 and selected < n
    if unsupported:
        notes.append(f"the data do not support {n} compartments (BIC selects {selected}): "
                     "no fraction is reported as identifiable")
    for name in _FRACTIONS:
        for j in range(n):
            lo_, hi_ = frac_ci[name][j]
            f = fr[_FRACTIONS.index(name)][j]
            ok = max(f - lo_, hi_ - f) < FRACTION_HALF_WIDTH and not edge and not unsupported
            ident[f"{name}_{j + 1}"] = bool(ok)
            if not ok:
                notes.append(f"the {_WORDS[name]} of compartment {j + 1} is not constrained "
                             f"by these data: its 95 % interval spans {lo_:.2f}-{hi_:.2f}")


def _traces(sol: _Solution, model: _Model) -> tuple[list, list]:
    rms, traces = [], []
    for d, fm in zip(model.data, model.fitted(sol.x), strict=True):
        rms.append(float(np.sqrt(np.mean((fm - d.target) ** 2))))
        traces.append({"time_s": d.t[d.idx], "measured": d.target, "fitted": fm,
                       "period": d.period})
    return rms, traces


def _intervals(sol: _Solution, model: _Model, order: np.ndarray, va_dot: float,
               drive: bool = False) -> tuple:
    """The 95 % intervals of the totals, the fractions and the SD indices.

    Linearised (sandwich covariance, delta method), for N = 1 with ``drive``
    counting the inspired drive's noise (:func:`_drive_covariance`), for
    N >= 2 widened by :func:`_profile_widen`. Returns (the totals' intervals, the fractions'
    by name, the indices, the scale s^2, the profile's (cost rises over
    their threshold, its model runs per level)).
    """
    n = sol.n
    u, cov, s2 = _covariance(sol, model if drive else None)
    fun = lambda v: _derived(v, n, order, va_dot)  # noqa: E731
    z = fun(u)
    g = _gradient(fun, u, h=1e-7)
    se = np.sqrt(np.clip(np.einsum("ij,jk,ik->i", g, cov, g), 0.0, None))
    if n == 1:
        se[3:6] = 0.0
    cis = [_ci_back(z[i], se[i]) for i in range(3)]
    frac_ci = _fraction_intervals(z, se, n)
    indices = _sd_index_intervals(z, se, n, va_dot)
    runs0 = list(model.runs)
    rise = (_profile_widen(sol, model, (cov, s2), fun, (cis, frac_ci, indices))
            if n > 1 else [])
    runs = [b - a for a, b in zip(runs0, model.runs, strict=True)]
    return cis, frac_ci, indices, s2, (rise, runs)


def _diagnostics(sol: _Solution, sols: dict, data: list, rms: list, s2: float,
                 profile: tuple) -> dict:
    """The fit's diagnostics (see :class:`LungFit`)."""
    rise, profile_runs = profile
    return {"noise_sd": [d.sigma for d in data], "rms": rms, "scale": math.sqrt(s2),
            "nfev": int(sum(s.nfev for s in sols.values())),
            "model_runs": [int(v) for v in np.sum([s.runs for s in sols.values()]
                                                  + [profile_runs], axis=0)],
            "ranked_starts": int(sum(s.ranked for s in sols.values())),
            "profile_rise": rise,
            "fit_fs_hz": [d.fs for d in data], "n_samples": sol.m,
            "windows": [list(d.window) for d in data],
            "response_time_s": [d.tau[0] if d.tau else 0.0 for d in data],
            "response_time_2_s": [d.tau[1] if len(d.tau) > 1 else 0.0 for d in data]}


def _with_selected(cis: list, indices: dict, sel: LungFit) -> None:
    """Widen (in place) the totals' and the SD indices' intervals to hold the selected fit.

    When the BIC selects fewer compartments, the selected lung is itself a lung of
    more compartments (alike ones) that the data prefer: the intervals of the larger
    fit become the union with the selected fit's values and intervals.
    """
    for i, (v, ci) in enumerate(((sel.vd_l, sel.vd_ci), (sel.elv_l, sel.elv_ci),
                                 (sel.qp_l_min, sel.qp_ci))):
        cis[i] = _widen(cis[i], (v, *ci))
    for key in ("sd_log_specific_ventilation", "sd_log_vq"):
        indices[key + "_ci"] = _widen(indices[key + "_ci"],
                                      (sel.indices[key], *sel.indices[key + "_ci"]))


def _result(sol: _Solution, sols: dict, model: _Model, ratios: bool,
            smaller: dict | None = None, drive: bool = False) -> LungFit:
    """The LungFit of ``sol``; ``smaller``: the fits of fewer compartments by N, whose
    BIC-selected one the intervals are widened to hold (:func:`_with_selected`);
    ``drive``: a one-compartment fit's intervals count the inspired drive's noise."""
    n = sol.n
    data = model.data
    warnings: list[str] = list(dict.fromkeys(w for d in data for w in d.warnings))
    vd, elv, qp, fv, ft, fq = _unpack(sol.x, n)
    order = np.argsort(ft / fv, kind="stable")
    fr = (fv[order], ft[order], fq[order])
    va_dot = _alveolar_ventilation(data, vd)
    if not (va_dot > 0):
        va_dot = float("nan")
    cis, frac_ci, indices, s2, profile = _intervals(sol, model, order, va_dot, drive)
    if ratios:
        indices.update(_paper_ratios(model.subject(sol.x), data, warnings))
    models = pd.DataFrame([{"n_compartments": k, "n_parameters": s.p, "rss": s.rss,
                            "bic": s.bic, "aic": s.aic, "nfev": s.nfev}
                           for k, s in sorted(sols.items())])
    selected = int(models.loc[models["bic"].idxmin(), "n_compartments"])
    if smaller and selected in smaller:
        _with_selected(cis, indices, smaller[selected])
    ident: dict[str, bool] = {}
    notes: list[str] = []
    _identify_totals((vd, elv, qp), cis, ident, notes)
    _identify_fractions(fr, frac_ci, selected, ident, notes)
    rms, traces = _traces(sol, model)
    if not sol.success:
        warnings.append(f"the optimiser stopped without converging ({sol.message})")
    diagnostics = _diagnostics(sol, sols, data, rms, s2, profile)
    return LungFit(vd_l=vd, elv_l=elv, qp_l_min=qp, vd_ci=cis[0], elv_ci=cis[1],
                   qp_ci=cis[2], compartments=_table(fr, frac_ci, elv, qp, va_dot),
                   indices=indices, selected_compartments=selected, identifiable=ident,
                   identifiability_notes=notes, models=models, n_compartments=n,
                   periods=[d.period for d in data], diagnostics=diagnostics,
                   warnings=warnings, subject=model.subject(sol.x), traces=traces)


# --------------------------------------------------------------------------- entry point


def _as_list(recordings) -> list:
    if isinstance(recordings, Recording) or not isinstance(recordings, (list, tuple)):
        return [recordings]
    return list(recordings)


def _check_compartments(compartments) -> int:
    try:
        nmax = int(compartments)
    except (TypeError, ValueError):
        raise IstlungError(f"compartments = {compartments!r} is invalid: give 1, 2 or "
                           "3") from None
    if nmax != compartments or not 1 <= nmax <= MAX_COMPARTMENTS:
        raise IstlungError(f"compartments = {compartments!r} is invalid: give 1, 2 or 3")
    return nmax


def _recordings_and_periods(recordings, periods) -> tuple[list, list, list]:
    """The recordings as Recording objects, one forcing period [s] each and where
    it came from (``"given"``, ``"metadata"`` or the estimate from the inspired
    concentration, :func:`~istlung.analysis.api.period_and_source`)."""
    recs = [_as_recording(r, {}) for r in _as_list(recordings)]
    if not recs:
        raise IstlungError("recordings is empty: give at least one recording")
    if periods is None:
        plist = [None] * len(recs)
    elif isinstance(periods, (int, float)):
        plist = [float(periods)] * len(recs)
    else:
        plist = list(periods)
        if len(plist) == 1:
            plist = plist * len(recs)
        if len(plist) != len(recs):
            raise IstlungError(f"periods has {len(plist)} entries for {len(recs)} recordings: "
                               "give one period for all or one per recording")
    sources = []
    for i, (r, p) in enumerate(zip(recs, plist, strict=True)):
        if p is not None and not np.isscalar(p):    # the periods of a multi-forcing test
            sources.append("given")
            continue
        if p is None and len(r.periods or ()) > 1:
            sources.append("metadata")
            continue
        try:
            plist[i], source = period_and_source(r, p)
        except IstlungError as exc:
            raise IstlungError(f"recording {i + 1}: {exc}") from None
        sources.append(source)
    # the window unit: for a multi-forcing test the time its whole waveform repeats in
    return recs, [window_period(r, p) for r, p in zip(recs, plist, strict=True)], sources


def _period_warnings(recs, plist, sources, flow_correction: str) -> list[str]:
    """Warnings of given single periods the inspired concentration disagrees with
    (:func:`~istlung.analysis.period.check_period`)."""
    if flow_correction != "auto":
        return []
    out = []
    for i, (r, p, source) in enumerate(zip(recs, plist, sources, strict=True)):
        if source == "given" and len(r.periods or ()) <= 1:
            msg = check_period(r, p)
            if msg is not None:
                out.append(f"recording {i + 1}: {msg} (the period is {source})")
    return out


def fit_lung(recordings, compartments: int = 2, *, periods=None, discard=None, window=None,
             ostwald: float = 0.47, body=None, delay="auto", response_time="auto",
             flow_correction: str = "auto", fit_fs: float | None = None, n_starts: int = 1,
             max_nfev: int = 30, ratios: bool = True) -> LungFit:
    """Fit a lung of N alveolar compartments jointly to recordings of one subject.

    Parameters
    ----------
    recordings : Recording, path, or sequence of them
        Recordings of the same subject (for example a 60 s and a 180 s test).
        Paths and tables are read with :func:`istlung.io.read_recording`.
        Each is conditioned (:func:`~istlung.analysis.conditioning.condition`:
        units, sign, volume balance, analyser delay; the analyser response is
        modelled, not deconvolved). Ground truth is never used.
    compartments : int
        Most alveolar compartments N (1-3); every N from 1 up is fitted for
        the model selection and the result is the fit with N compartments.
    periods : float or sequence of float, optional, [s]
        Forcing period of each recording (one for all, or one each); default
        from each recording's metadata, or, without one there, found from its
        inspired concentration (:func:`~istlung.analysis.period.estimate_period`;
        :attr:`LungFit.period_sources` says which).
    discard, window : float, optional, [s]
        Analysis window of each recording, as in :func:`istlung.analyse`
        (default: discard one period, fit the whole periods left).
    ostwald : float, [-]
        Blood-gas partition coefficient of the tracer.
    body : Body, optional
        Body compartments (default: standard 70 kg man).
    delay, response_time : float or "auto", [s]
        Analyser transport delay and first-order time constant (estimated by
        default).
    flow_correction : {"auto", "none"}
        Flow checks and corrections of the conditioning.
    fit_fs : float, [Hz], optional
        Sampling rate of the fit (the recording is averaged down to it).
        Default: :data:`FIT_FS`, but the recording's own rate where an
        analyser response is modelled: a response applied to the model's
        output at the reduced rate smears the expiration front over the
        coarse interval (Qp 15-20 % high on the embolism subject with a
        0.1 s analyser at 25 Hz, within 0.5 % at the recorded 100 Hz).
    n_starts : int
        Optimiser runs per N, from the best-ranked deterministic candidates.
    max_nfev : int
        Most optimiser iterations of each run (each also evaluates the
        Jacobian, one residual evaluation per parameter).
    ratios : bool
        Compute the paper's ratios of the fitted lung (two simulations and
        tidal analyses).

    Returns
    -------
    LungFit

    Raises
    ------
    IstlungError
        Invalid arguments, a recording that cannot be conditioned or fitted.

    Examples
    --------
    >>> import istlung
    >>> recs = [istlung.simulate("embolism", istlung.Protocol(period=p, noise_f=5e-4),
    ...                          seed=1) for p in (60.0, 180.0)]
    >>> fit = istlung.fit_lung(recs, compartments=2)      # doctest: +SKIP
    >>> fit.compartments[["volume_fraction", "perfusion_fraction"]]  # doctest: +SKIP
    """
    nmax = _check_compartments(compartments)
    recs, plist, sources = _recordings_and_periods(recordings, periods)
    if fit_fs is not None and not (math.isfinite(fit_fs) and fit_fs > 0):
        raise IstlungError(f"fit_fs = {fit_fs!r} is invalid: must be a number > 0 [Hz]")
    conds = _conditioned(recs, plist, discard, window,
                         dict(delay=delay, response_time=response_time,
                              flow_correction=flow_correction))
    base = _start(recs[0], plist[0], conds, float(ostwald))
    data = [_at_rate(c, fit_fs if fit_fs is not None else
                     (math.inf if c["tau"] else FIT_FS), base[0]) for c in conds]
    sols: dict[int, _Solution] = {}
    models: dict[int, _Model] = {}
    prev = None
    for n in range(1, nmax + 1):
        model = _Model(data, n, body, float(ostwald))
        sol = _solve(model, _candidates(n, base, prev), n_starts if n > 1 else 1, max_nfev)
        sols[n], models[n] = sol, model
        vd, elv, qp, fv, ft, fq = _unpack(sol.x, n)
        base, prev = (vd, elv, qp), (fv, ft, fq)
    fits: dict[int, LungFit] = {}
    for n in sorted(sols):   # each fit's intervals hold a smaller BIC-selected one
        # the drive's noise is counted in the intervals of a returned one-compartment fit
        # (those of a larger fit allow for more, and the smaller fits' notes point to them)
        fits[n] = _result(sols[n], sols, models[n], ratios and n == nmax, dict(fits),
                          drive=nmax == 1)
    out = fits[nmax]
    out.fits = fits
    for n in range(1, nmax):
        # a fit of fewer compartments than the lung has gives intervals that are too narrow
        # (docs/heterogeneity.md: they covered the truth in 70-80 % of random lungs of more)
        out.fits[n].identifiability_notes.append(
            f"the intervals of this fit assume {n} compartment{'s' if n > 1 else ''}; those "
            f"of the {nmax}-compartment fit allow for more: ELV {out.elv_ci[0]:.3g}-"
            f"{out.elv_ci[1]:.3g} L, Qp {out.qp_ci[0]:.3g}-{out.qp_ci[1]:.3g} L/min")
    pwarns = _period_warnings(recs, plist, sources, flow_correction)
    for fit in out.fits.values():
        fit.period_sources = list(sources)
        fit.warnings = pwarns + fit.warnings
    return out


def _conditioned(recs: list, plist: list, discard, window, options: dict) -> list[dict]:
    """Every recording conditioned (:func:`_condition`); an error names the recording."""
    conds = []
    for i, (r, p) in enumerate(zip(recs, plist, strict=True)):
        try:
            conds.append(_condition(r, p, discard, window, options))
        except IstlungError as exc:
            raise IstlungError(f"recording {i + 1}: {exc}") from None
    return conds


def cramer_rao_bound(recordings, subject, noise_sd: float, *, periods=None, discard=None,
                     window=None, ostwald: float = 0.47, body=None, delay=0.0,
                     response_time=0.0, step: float = 1e-4) -> dict:
    """Cramer-Rao lower bound of the lung's parameters from recordings of a known lung.

    The Fisher information ``J^T J / noise_sd^2`` of the expiratory samples
    that :func:`fit_lung` fits (every recorded sample in each analysis window,
    at the recorded rate, independent white noise of SD ``noise_sd``), with
    ``J`` the Jacobian of the fitted model (the driven model of the engine's
    0.1 s steps, in :func:`fit_lung`'s parametrisation, by central
    differences) evaluated at the true lung ``subject``, inverted. No
    unbiased estimator of these parameters from these samples has a smaller
    variance; it is the bound of the N-compartment model with N the
    subject's own, so a fit that selects fewer compartments (a biased
    estimator) may come closer to the truth.

    Parameters
    ----------
    recordings : Recording, path, or sequence of them
        Recordings of ``subject`` (their drive: flow, volume, inspired
        concentration; the expired concentration is not used).
    subject : Subject
        The true lung (1-3 compartments). With a shunt the fitted model
        (which has none) is evaluated with Qp = the capillary flow.
    noise_sd : float, [fraction]
        SD of the white noise of one recorded concentration sample.
    periods, discard, window, ostwald, body
        As for :func:`fit_lung` [s], [s], [s], [-].
    delay, response_time : float or "auto", [s]
        Analyser transport delay and time constant (known: none by default).
    step : float, [-]
        Central-difference step in the fit's coordinates (log totals and
        stick-breaking proportions).

    Returns
    -------
    dict
        ``sd_log_vd``, ``sd_log_elv``, ``sd_log_qp`` (bounds of the SD of
        ln VD, ln ELV, ln Qp [-], ``inf`` where the information is singular),
        ``covariance`` (the inverse information in the natural coordinates of
        :func:`fit_lung`: ln VD, ln ELV, ln Qp, fractions 2..N of the volume,
        ventilation and perfusion, compartments in the subject's order),
        ``n_samples`` (samples in the information) and ``n_compartments``.

    Raises
    ------
    IstlungError
        ``noise_sd`` or ``step`` not a number > 0, a subject of more than 3
        compartments, or a recording that cannot be conditioned.
    """
    if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
        raise IstlungError(f"step = {step!r} is invalid: must be a number > 0")
    model, x = _bound_model(recordings, subject, noise_sd, periods=periods, discard=discard,
                            window=window, ostwald=ostwald, body=body, delay=delay,
                            response_time=response_time)
    n = model.n
    jac = np.empty((model.m, x.size))
    for i in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp[i] += step
        xm[i] -= step
        jac[:, i] = (model.residual(xp) - model.residual(xm)) / (2.0 * step)
    dxdu = (np.eye(x.size) if n == 1 else
            _gradient(lambda v: _from_natural(v, n), _to_natural(x, n), h=1e-7))
    ju = jac @ dxdu
    w, v = np.linalg.eigh(ju.T @ ju)
    # an information singular to round-off: no finite bound
    cov = ((v / w) @ v.T if w.min() > w.max() * 1e-14
           else np.full((x.size, x.size), np.inf))
    sd = np.sqrt(np.diag(cov)[:3])
    return {"sd_log_vd": float(sd[0]), "sd_log_elv": float(sd[1]),
            "sd_log_qp": float(sd[2]), "covariance": cov, "n_samples": int(model.m),
            "n_compartments": n}


def _bound_model(recordings, subject, noise_sd: float, *, periods=None, discard=None,
                 window=None, ostwald: float = 0.47, body=None, delay=0.0,
                 response_time=0.0) -> tuple[_Model, np.ndarray]:
    """The model of :func:`cramer_rao_bound` and the true lung's parameter vector.

    Every expiratory sample of each window at the recorded rate, each weighted by
    ``1 / noise_sd`` (the known noise, not the one estimated from the data).
    """
    if not (isinstance(noise_sd, (int, float)) and math.isfinite(noise_sd) and noise_sd > 0):
        raise IstlungError(f"noise_sd = {noise_sd!r} is invalid: must be a number > 0 "
                           "[fraction]")
    n = len(subject.volume_fraction)
    if not 1 <= n <= MAX_COMPARTMENTS:
        raise IstlungError(f"the subject has {n} compartments: the fitted model has 1-3")
    recs, plist, _ = _recordings_and_periods(recordings, periods)
    conds = _conditioned(recs, plist, discard, window,
                         dict(delay=delay, response_time=response_time,
                              flow_correction="none"))
    data = []
    for c in conds:
        d = _at_rate(c, math.inf, float(subject.vd))   # every sample, each on its own
        d.weight = np.full(d.target.size, 1.0 / float(noise_sd))
        data.append(d)
    x = _pack(subject.vd, subject.va, subject.qp, subject.volume_fraction,
              subject.tidal_fraction, subject.perfusion_fraction)
    return _Model(data, n, body, float(ostwald)), x


def _tidal_start(recording, period, discard, window, ostwald):
    """Starting point of the fit from the classic tidal analysis (fast)."""
    try:
        res = analyse(recording, period=period, method="tidal", discard=discard,
                      window=window, ostwald=ostwald, delay=0.0, response_time=0.0,
                      flow_correction="none", strict=False, recirculation="none")
        x = (res.vd, res.elv, res.qp)
    except IstlungError:
        return (0.15, 2.5, 5.0)

    lo, hi = MODEL_FIT_BOUNDS
    if not all(np.isfinite(v) and a < v < b for v, a, b in zip(x, lo, hi, strict=True)):
        return (0.15, 2.5, 5.0)
    return x


def _start(rec, period, conds: list[dict], ostwald: float) -> tuple[float, float, float]:
    """(VD, ELV, Qp) to start from: the tidal method on the first recording."""
    w0, w1 = conds[0]["drive"].window
    t0 = float(np.asarray(rec.time_s)[0])
    vd, elv, qp = _tidal_start(rec, period, w0 - t0, w1 - w0, ostwald)
    lo, hi = BOUNDS
    elv = max(elv, max(c["drive"].min_elv for c in conds) * 1.05)
    return (float(np.clip(vd, lo[0] * 1.1, hi[0] * 0.9)), float(np.clip(elv, lo[1] * 1.1,
                                                                         hi[1] * 0.9)),
            float(np.clip(qp, lo[2] * 1.1, hi[2] * 0.9)))
