"""Awkward, realistic IST recordings with known truth, for acceptance tests.

Every case is built in three stages, all seeded:

1. **Physiology on a fine grid** (``FINE_FS``, 1 kHz unless stated): either
   the parametric simulator (``istlung.simulate``: constant-flow inspiration,
   fixed breath period, optional tidal-volume variability), or an irregular,
   realistic mouth-flow waveform of :mod:`flow` (smooth or decelerating
   inspiration, exponential-like expiration, variable tidal volume *and*
   breath duration, sighs, end-expiratory pauses) driven through the model with
   ``istlung.simulate_driven``. The mouth concentration is the inspired gas
   ``0.06 + 0.03 sin(2 pi t / T)`` whenever the flow is inspiratory (as an
   analyser at the mouth reads) and the first deadspace compartment otherwise.
2. **Measurement artefacts** (this module's own code, not the package's):
   analyser transport delay (an exact shift on the fine grid), first-order
   analyser response (exact step response, trapezoidal input hold) or a
   two-pole response of a given 10-90 % rise time, flowmeter gain, offset,
   drifting offset, expiratory leak, deadband; the exported volume is the
   running integral of the *measured* flow, as a spirometer computes it.
   Then sampling at the export rate (or at jittered instants), white noise on
   F and flow, quantisation of F to 0.0001, dropped rows, NaN dropouts.
3. **Export mistakes**: the file claims L/s, fraction, L and s, but holds
   L/min, mL/s, percent, mL, ms or expiration-positive flow.

Truth (``Case.truth``) is the subject's (times the flowmeter gain for the
gain-error cases, where nothing else is identifiable): ``vd_l`` = V_D, ``qp_l_min`` = Q_P
(= Q_T - Q_S) and ``elv_l`` = the relaxed alveolar volume V̄_A. For parametric
cases this is the published convention (the simulator starts at V̄_A; its
end-expiratory volume creeps slightly above it because expiration is
truncated by the next breath). For the
realistic waveforms the driven compartment volume is ``V̄_A + v(t) - v(0)``
(``simulate_driven`` adds the increments of ``volume_l`` to the relaxed
volume); ``v`` starts at 0 and returns exactly to 0 at the end of every
breath, so V̄_A is also the true end-expiratory lung volume of every breath.

Expectations (``Case.expect``):

* ``"recover"``: the default analysis must return values within tolerance.
* ``"refuse"``: no trustworthy answer exists; the analysis must stop (exit 2,
  one line naming the fix) or at least flag the result ``"unreliable"``.
* ``"recover-or-refuse"``: an export mistake that physiology identifies
  unambiguously (implied tidal volume 0.1-3 L, inspiration is when the mouth
  shows the inspired sine's larger amplitude, an N2O fraction is <= 1, breaths
  last seconds, not thousands of seconds). Correcting it with a loud warning
  and refusing with the fix are both right; a silent wrong answer is not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import brentq
from scipy.signal import lfilter, lfilter_zi

import istlung
from istlung import Protocol, Recording

from . import flow as flowmod

#: Rate of the fine grid on which physiology and analyser artefacts are computed [Hz].
FINE_FS = 1000.0

#: The subject every case uses (its truth: VD 0.15 L, V̄_A 2.5 L, Qp 5.0 L/min).
SUBJECT = "normal"

#: Inspired tracer: mean and amplitude of the forcing sine [fraction].
FI_MEAN, FI_AMP = 0.06, 0.03

EXPECTATIONS = ("recover", "refuse", "recover-or-refuse")


def _two_pole_rise_factor() -> float:
    """10-90 % rise time of two equal first-order stages, in units of their time constant."""
    step = lambda x, level: 1.0 - (1.0 + x) * math.exp(-x) - level  # noqa: E731
    return brentq(step, 1e-6, 50.0, args=(0.9,)) - brentq(step, 1e-6, 50.0, args=(0.1,))


#: 10-90 % rise of one first-order stage is ``ln 9`` time constants; of two
#: equal stages about 3.36 time constants.
RISE_FACTOR_1 = math.log(9.0)
RISE_FACTOR_2 = _two_pole_rise_factor()


@dataclass(frozen=True)
class Spec:
    """Everything that defines a case (see :func:`make_case`).

    Times in s, flows in L/s, concentrations as fractions; 0 / None = off.
    """

    description: str
    expect: str = "recover"
    period: float = 180.0
    duration: float = 540.0
    fs: float = 100.0
    n_samples: int | None = None
    pattern: str | None = None  # None: parametric simulator; else flow.PATTERNS key
    vt_cv: float = 0.0
    protocol_artefacts: dict = field(default_factory=dict)  # passed to Protocol
    fine_fs: float = FINE_FS
    delay: float = 0.0
    tau: float = 0.0
    rise: float = 0.0  # 10-90 % rise of a two-pole analyser
    gain: float = 0.0  # relative flow gain error
    leak: float = 0.0  # fraction of expired flow lost
    offset: float = 0.0
    drift: float = 0.0  # offset change over the recording [L/s]
    deadband: float = 0.0
    noise_f: float = 0.0
    noise_flow: float = 0.0
    quantum_f: float = 0.0
    jitter: float = 0.0  # sampling-instant jitter as a fraction of the interval
    lag_samples: int = 0  # take every sample this many fine-grid steps early
    drop_rows: int = 0
    nan_gap: tuple[float, float] | None = None
    forcing_amp: float = FI_AMP
    mistake: str | None = None
    user_options: dict = field(default_factory=dict)
    fix_words: tuple[str, ...] = ()
    slow: bool = False


@dataclass
class Case:
    """One recording with its truth and what the analysis should do with it.

    Attributes
    ----------
    name : str
        Case name (a key of :data:`CASES`).
    recording : istlung.Recording
        The signals as the file claims them (``flow_l_s`` [L/s], ``fn2o``
        [fraction], ``volume_l`` [L], ``time_s`` [s]); for export-mistake
        cases the arrays hold the mislabelled numbers. ``meta`` carries no
        period and no simulation parameters, like a laboratory file.
    truth : dict
        ``vd_l`` [L], ``elv_l`` [L], ``qp_l_min`` [L/min]: the subject's VD,
        relaxed alveolar volume and Qp (times ``1 + gain`` for the gain-error
        cases; module notes).
    period : float, [s]
        The forcing period the user passes.
    expect : {"recover", "refuse", "recover-or-refuse"}
        What the analysis must do (module notes).
    user_options : dict
        Options the user must give (e.g. ``{"flow_unit": "L/min"}`` when the
        file truly says so); passed to ``istlung.analyse`` and, as
        ``--flow-unit`` style flags, to the command line.
    fix_words : tuple of str
        A refusal message must contain one of these (case-insensitive): it
        names the fix.
    description : str
        What the case holds and why its expectation is what it is.
    slow : bool
        Long recording; tests mark it ``slow``.
    """

    name: str
    recording: Recording
    truth: dict
    period: float
    expect: str
    user_options: dict
    fix_words: tuple[str, ...]
    description: str
    slow: bool = False


def truth() -> dict:
    """The subject's VD [L], relaxed alveolar volume [L] and Qp [L/min]."""
    s = istlung.load_subject(SUBJECT)
    return dict(vd_l=float(s.vd), elv_l=float(s.va),
                qp_l_min=float(s.cardiac_output - s.shunt))


# ----------------------------------------------------------------------------- stage 1


def _inspired(t: np.ndarray, period: float, amp: float) -> np.ndarray:
    return FI_MEAN + amp * np.sin(2.0 * np.pi * t / period)


def _physiology(spec: Spec, seed: int) -> dict:
    """Fine-grid mouth flow, volume and concentration (no measurement artefacts)."""
    ffs = spec.fine_fs
    n = int(round(spec.duration * ffs)) + 1
    if spec.pattern is None:
        proto = Protocol(period=spec.period, duration=spec.duration, fs=ffs,
                         vt_cv=spec.vt_cv, amplitude=spec.forcing_amp,
                         **spec.protocol_artefacts)
        rec = istlung.simulate(SUBJECT, proto, seed=seed, truth=False)
        t = rec.time_s
        return dict(t=t, flow=rec.flow_l_s.copy(), vol=rec.volume_l.copy(),
                    f=rec.fn2o.copy())
    t = np.arange(n) / ffs
    rng = np.random.default_rng([seed, 7])
    q, v, _ = flowmod.waveform(flowmod.PATTERNS[spec.pattern], t, rng)
    fi = _inspired(t, spec.period, spec.forcing_amp)
    f, _ = istlung.simulate_driven(SUBJECT, t, q, fi, volume_l=v, initial_f=FI_MEAN)
    return dict(t=t, flow=q, vol=v, f=f)


# ----------------------------------------------------------------------------- stage 2


def first_order(x: np.ndarray, fs: float, tau: float) -> np.ndarray:
    """First-order lag ``tau dy/dt = x - y``, exact for an input linear between samples.

    Parameters
    ----------
    x : ndarray
        Input sampled at ``fs`` [Hz].
    fs : float, [Hz]
        Sampling rate.
    tau : float, [s]
        Time constant.

    Returns
    -------
    ndarray
        Output, starting in steady state at ``x[0]``.

    Notes
    -----
    With ``a = exp(-h / tau)`` and ``k = tau / h`` (``h = 1 / fs``) the exact
    solution over one interval for a linear input is
    ``y[n] = a y[n-1] + (1 - k (1 - a)) x[n] + (k (1 - a) - a) x[n-1]``.
    """
    h = 1.0 / fs
    a = math.exp(-h / tau)
    k = tau / h
    b = [1.0 - k * (1.0 - a), k * (1.0 - a) - a]
    den = [1.0, -a]
    y, _ = lfilter(b, den, x, zi=lfilter_zi(b, den) * x[0])
    return y


def _analyser(f: np.ndarray, spec: Spec) -> np.ndarray:
    ffs = spec.fine_fs
    out = f
    if spec.delay > 0:
        k = int(round(spec.delay * ffs))
        out = np.concatenate([np.full(k, f[0]), f[:-k]])
    if spec.tau > 0:
        out = first_order(out, ffs, spec.tau)
    if spec.rise > 0:
        tau2 = spec.rise / RISE_FACTOR_2
        out = first_order(first_order(out, ffs, tau2), ffs, tau2)
    return out


def _flowmeter(q: np.ndarray, t: np.ndarray, spec: Spec) -> np.ndarray:
    out = q * (1.0 + spec.gain)
    if spec.leak:
        out = np.where(out < 0, out * (1.0 - spec.leak), out)
    if spec.offset or spec.drift:
        span = t[-1] - t[0]
        # linear drift plus a slow wander (period 15 min) of a quarter of its size
        wander = 0.25 * spec.drift * np.sin(2.0 * np.pi * t / 900.0)
        out = out + spec.offset + spec.drift * (t - t[0]) / span + wander
    if spec.deadband:
        out = np.where(np.abs(out) < spec.deadband, 0.0, out)
    return out


def _integral(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    v = np.zeros_like(q)
    v[1:] = np.cumsum(0.5 * (q[1:] + q[:-1]) * np.diff(t))
    return v


def _flow_artefacts(spec: Spec) -> bool:
    return bool(spec.gain or spec.leak or spec.offset or spec.drift or spec.deadband)


def _sample(phys: dict, spec: Spec, rng: np.random.Generator) -> dict:
    """Analyser and flowmeter on the fine grid, then sampling at the export rate."""
    t = phys["t"]
    f = _analyser(phys["f"], spec)
    q = phys["flow"]
    v = phys["vol"]
    if _flow_artefacts(spec):
        q = _flowmeter(q, t, spec)
        v = _integral(q, t)
    step = spec.fine_fs / spec.fs
    if abs(step - round(step)) > 1e-9:
        raise ValueError(f"export rate {spec.fs} Hz must divide {spec.fine_fs} Hz")
    step = int(round(step))
    m = spec.n_samples or (len(t) - 1) // step + 1
    idx = np.maximum(np.arange(m) * step - spec.lag_samples, 0)
    if spec.jitter:
        j = rng.uniform(-spec.jitter, spec.jitter, m) * step
        idx = np.clip(idx + np.round(j).astype(int), 0, len(t) - 1)
        idx[0] = 0
        idx = np.maximum.accumulate(idx)
        keep = np.concatenate([[True], np.diff(idx) > 0])
        idx = idx[keep]
        ts = t[idx]
    else:
        ts = np.arange(idx.size) / spec.fs
    return dict(t=ts, flow=q[idx].copy(), vol=v[idx].copy(), f=f[idx].copy())


def _measurement(s: dict, spec: Spec, rng: np.random.Generator) -> dict:
    n = s["t"].size
    if spec.noise_f:
        s["f"] = s["f"] + spec.noise_f * rng.standard_normal(n)
    if spec.noise_flow:
        s["flow"] = s["flow"] + spec.noise_flow * rng.standard_normal(n)
    if spec.deadband:
        # the flowmeter zeroes what it measures, noise included
        s["flow"] = np.where(np.abs(s["flow"]) < spec.deadband, 0.0, s["flow"])
    if spec.quantum_f:
        s["f"] = np.round(s["f"] / spec.quantum_f) * spec.quantum_f
    if spec.nan_gap is not None:
        a, b = spec.nan_gap
        s["f"] = np.where((s["t"] >= a) & (s["t"] < b), np.nan, s["f"])
    if spec.drop_rows:
        # a few isolated rows and one run of five, inside the analysis window
        cand = np.flatnonzero((s["t"] > 200.0) & (s["t"] < s["t"][-1] - 20.0))
        lone = rng.choice(cand, size=spec.drop_rows - 5, replace=False)
        run = rng.choice(cand) + np.arange(5)
        keep = np.ones(n, dtype=bool)
        keep[np.concatenate([lone, run])] = False
        s = {k: x[keep] for k, x in s.items()}
    return s


# ----------------------------------------------------------------------------- stage 3


def _mistake(s: dict, spec: Spec) -> dict:
    """Apply an export mistake: the numbers change, the labels (L/s, fraction, L, s) do not."""
    m = spec.mistake
    if m is None:
        return s
    s = dict(s)
    scale = {"flow_l_min": 60.0, "flow_ml_s": 1000.0, "flow_x5": 5.0,
             "flow_l_min_sign": -60.0, "flow_sign": -1.0}
    if m in scale:
        # the exporting software integrated its own (mislabelled) flow for the
        # volume column, so volume and flow agree and cannot betray the mistake
        s["flow"] = s["flow"] * scale[m]
        s["vol"] = s["vol"] * scale[m]
    elif m == "declared_l_min":
        s["flow"] = s["flow"] * 60.0  # the user says so: user_options flow_unit="L/min"
    elif m == "n2o_percent":
        s["f"] = s["f"] * 100.0
    elif m == "volume_ml":
        s["vol"] = s["vol"] * 1000.0
    elif m == "time_ms":
        s["t"] = s["t"] * 1000.0
    else:
        raise ValueError(f"unknown mistake {m!r}")
    return s


# ----------------------------------------------------------------------------- cases

_MISTAKE_WORDS = {
    "flow": ("flow", "unit", "L/min", "mL/s"),
    "sign": ("sign", "inspiration", "expiration"),
    "percent": ("percent", "%", "fraction"),
    "volume": ("volume", "mL"),
    "time": ("time", "ms", "millisecond"),
}

_BEDSIDE = dict(delay=0.5, tau=0.15, noise_f=0.001, noise_flow=0.01, offset=0.01, fs=25.0,
                pattern="halfsine", quantum_f=1e-4)


def _specs() -> dict[str, Spec]:
    S = Spec
    c: dict[str, Spec] = {}
    # --- clean references and lengths
    c["clean_540"] = S("parametric, 540 s at 100 Hz, no artefacts: the reference case")
    c["clean_period60"] = S("parametric, forcing period 60 s, 540 s", period=60.0)
    c["len_400"] = S("parametric, 400 s: 220 s after discarding one period, i.e. more than "
                     "one whole period; must be analysed (a warning below two periods is "
                     "fine)", duration=400.0)
    c["len_9min_54000"] = S("exactly 9 minutes exported as 54,000 samples at 100 Hz "
                            "(t = 0 ... 539.99 s): must not be refused over one sample",
                            n_samples=54000)
    c["len_600"] = S("parametric, 600 s", duration=600.0)
    c["len_20min"] = S("parametric, 20 minutes (1200 s)", duration=1200.0, fine_fs=200.0)
    c["len_2h"] = S("parametric, 2 hours at 100 Hz with mild noise and tidal-volume "
                    "variability, for trend tests", duration=7200.0, fine_fs=100.0,
                    vt_cv=0.05, noise_f=0.0005, noise_flow=0.005, slow=True)
    c["len_330_short"] = S("330 s at period 180 s: after discarding one forcing period only "
                           "150 s (less than one period) remain, so there is no whole "
                           "period to analyse; refusing is the only right answer",
                           expect="refuse", duration=330.0,
                           fix_words=("period", "window", "discard", "longer", "short"))
    # --- analyser
    for d in (0.1, 0.3, 1.0):
        c[f"delay_{d:g}s"] = S(f"analyser transport delay {d:g} s (exact shift)", delay=d)
    for tau in (0.05, 0.1, 0.3):
        c[f"tau_{tau:g}s"] = S(f"first-order analyser response, time constant {tau:g} s "
                               f"(10-90 % rise {tau * RISE_FACTOR_1:.2f} s)", tau=tau)
    c["rise_0.25s"] = S("two-pole analyser (two equal first-order stages) with a 10-90 % "
                        "rise time of 0.25 s: not exactly first order", rise=0.25)
    c["delay_tau"] = S("analyser delay 0.4 s and time constant 0.1 s together",
                       delay=0.4, tau=0.1)
    c["noise_low"] = S("white noise on F (SD 0.0005) and flow (SD 0.005 L/s)",
                       noise_f=0.0005, noise_flow=0.005)
    c["noise_high"] = S("white noise on F (SD 0.002) and flow (SD 0.02 L/s)",
                        noise_f=0.002, noise_flow=0.02)
    c["quantised_f"] = S("F exported in steps of 0.0001 (0.01 %), as analysers do, with "
                         "noise SD 0.0003", quantum_f=1e-4, noise_f=0.0003)
    c["protocol_artefacts"] = S("the simulator's own artefacts: Protocol(delay 0.3 s, "
                                "response 0.1 s, noise F 0.001, flow 0.01 L/s)",
                                fine_fs=100.0,
                                protocol_artefacts=dict(delay=0.3, response_time=0.1,
                                                        noise_f=0.001, noise_flow=0.01))
    # --- flowmeter
    for off in (0.005, 0.03, -0.01):
        c[f"offset_{off:+g}"] = S(f"flowmeter zero offset {off:+g} L/s; volume column "
                                  "integrated from the offset flow (drifts)", offset=off)
    c["offset_drift"] = S("flowmeter offset drifting from 0 to +0.02 L/s over the recording "
                          "with a slow 15-min wander", drift=0.02)
    for g in (0.05, -0.05):
        c[f"gain_{100 * g:+.0f}pct"] = S(
            f"flowmeter gain error {g:+.0%} on both phases. A uniform flow scale is not "
            "identifiable from the signals (the mass balance is unchanged when every volume "
            "and flow scales together), so the target is the truth scaled by the gain: what "
            "a perfect analysis of these signals must give", gain=g)
    c["leak_5pct"] = S("expiratory leak: expired flow x 0.95", leak=0.05)
    c["leak_10pct"] = S("expiratory leak: expired flow x 0.90", leak=0.10)
    c["deadband"] = S("flowmeter deadband: |flow| < 0.02 L/s exported as 0", deadband=0.02)
    c["deadband_noise"] = S("flow noise SD 0.01 L/s, then a 0.02 L/s deadband: the zeroed "
                            "flow chatters around every phase switch", noise_flow=0.01,
                            deadband=0.02)
    c["deadband_0.05"] = S("flowmeter deadband: |flow| < 0.05 L/s exported as 0 (cuts the "
                           "end of every passive expiration)", deadband=0.05)
    # --- sampling and file defects
    c["fs10_switch"] = S("10 Hz with a sample exactly on every phase switch (ti 2 s, breath "
                         "5 s)", fs=10.0)
    c["fs10_switch_left"] = S("10 Hz, samples on the phase switches taken 1 ms early, so "
                              "each switch sample shows the ending phase (flow and gas) "
                              "instead of the starting one: the other convention an "
                              "independent sampler may use", fs=10.0, lag_samples=1)
    c["fs25"] = S("sampled at 25 Hz (a slow analyser export)", fs=25.0)
    c["fs200"] = S("sampled at 200 Hz (108,001 rows)", fs=200.0)
    c["fs1000"] = S("sampled at 1000 Hz (540,001 rows)", fs=1000.0)
    c["jitter"] = S("sampling instants jittered by up to +-30 % of the 10 ms interval; the "
                    "time column holds the true instants", jitter=0.3)
    c["dropped_rows"] = S("25 rows missing (20 isolated, one run of 5) in the window",
                          drop_rows=25)
    c["nan_gap_2s"] = S("analyser dropout: F is NaN for 2 s (300-302 s)", nan_gap=(300.0, 302.0))
    # --- realistic breathing (driven model)
    for p in flowmod.PATTERNS:
        c[f"wave_{p}"] = S(f"realistic breathing '{p}' ({_pattern_text(p)}) driven through the "
                           "model", pattern=p)
    c["wave_decel_delay_tau"] = S("decelerating-flow breathing with analyser delay 0.3 s and "
                                  "time constant 0.1 s", pattern="decel", delay=0.3, tau=0.1)
    c["wave_pauses_noise"] = S("breathing with end-expiratory pauses and flow noise SD 0.01 "
                               "L/s: the pauses chatter around zero flow", pattern="pauses",
                               noise_flow=0.01)
    c["wave_pauses_deadband"] = S("breathing with end-expiratory pauses and a 0.02 L/s "
                                  "flowmeter deadband", pattern="pauses", deadband=0.02)
    c["bedside"] = S("bedside: irregular breathing, delay 0.5 s, response 0.15 s, F noise "
                     "0.001, flow noise 0.01 L/s, offset +0.01 L/s, 25 Hz, F in 0.01 % steps",
                     **_BEDSIDE)
    c["bedside_20min"] = S("bedside artefacts over 20 minutes of slow irregular breathing",
                           **{**_BEDSIDE, "pattern": "slow_irregular"}, duration=1200.0,
                           slow=True)
    # --- the sine is absent
    c["no_tracer"] = S("the N2O sine is not running (flat 6 % with analyser noise SD 0.0005): "
                       "there is nothing to analyse; must be refused",
                       expect="refuse", forcing_amp=0.0, noise_f=0.0005,
                       fix_words=("sine", "forcing", "tracer", "n2o", "concentration",
                                  "amplitude"))
    # --- export mistakes (the file claims L/s, fraction, L, s)
    rr = "recover-or-refuse"
    c["mis_flow_l_min"] = S("flow in L/min under an L/s header (and volume integrated from "
                            "it): implied tidal volume 42 L, only L/min gives a plausible "
                            "0.7 L, so the unit is identifiable; correct loudly or refuse",
                            expect=rr, mistake="flow_l_min", fix_words=_MISTAKE_WORDS["flow"])
    c["mis_flow_ml_s"] = S("flow in mL/s under an L/s header: implied tidal volume 700 L, "
                           "only mL/s gives 0.7 L; correct loudly or refuse",
                           expect=rr, mistake="flow_ml_s", fix_words=_MISTAKE_WORDS["flow"])
    c["slow_line_60s"] = S("decelerating-flow breathing at period 60 s through a long "
                           "sampling line: delay 0.8 s, two-pole rise 0.4 s, flow offset "
                           "0.02 L/s; the unshifted breath phases see the inspired gas "
                           "mostly during expiration", pattern="decel", period=60.0,
                           delay=0.8, rise=0.4, offset=0.02)
    c["slow_line_60s_sign"] = S("as slow_line_60s, exported expiration-positive: the sign "
                                "must be read from the phases with the analyser's delay "
                                "allowed for; correct loudly or refuse", expect=rr,
                                pattern="decel", period=60.0, delay=0.8, rise=0.4,
                                offset=0.02, mistake="flow_sign",
                                fix_words=_MISTAKE_WORDS["sign"])
    c["mis_flow_sign"] = S("expiration-positive flow: the inspired sine (larger amplitude) "
                           "is seen while the flow is negative, which identifies the sign; "
                           "correct loudly or refuse", expect=rr, mistake="flow_sign",
                           fix_words=_MISTAKE_WORDS["sign"])
    c["mis_flow_l_min_sign"] = S("flow in L/min and expiration-positive: both identifiable "
                                 "as above", expect=rr, mistake="flow_l_min_sign",
                                 fix_words=_MISTAKE_WORDS["flow"] + _MISTAKE_WORDS["sign"])
    c["mis_n2o_percent"] = S("N2O in percent under a fraction header: values 3-9 > 1 cannot "
                             "be fractions; only percent fits; correct loudly or refuse",
                             expect=rr, mistake="n2o_percent",
                             fix_words=_MISTAKE_WORDS["percent"])
    c["mis_volume_ml"] = S("volume column in mL (flow correct): volume is 1000x the flow "
                           "integral; use the flow, or rescale, or refuse naming the volume",
                           expect=rr, mistake="volume_ml", fix_words=_MISTAKE_WORDS["volume"])
    c["mis_time_ms"] = S("time in ms under a seconds header: breaths would last 5000 s and "
                         "the 180 s forcing would take 180,000 s; only ms fits; correct "
                         "loudly or refuse", expect=rr, mistake="time_ms",
                         fix_words=_MISTAKE_WORDS["time"])
    c["mis_flow_x5"] = S("flow 5x too large under an L/s header (an uncalibrated export): "
                         "implied tidal volume 3.5 L, and no unit (L/min, mL/s) gives a "
                         "plausible one, so no correction is justified; must be refused "
                         "(or flagged unreliable)", expect="refuse", mistake="flow_x5",
                         fix_words=("flow", "unit", "scale", "calibrat", "tidal"))
    c["declared_flow_l_min"] = S("flow in L/min and the user says so (flow_unit='L/min')",
                                 mistake="declared_l_min",
                                 user_options={"flow_unit": "L/min"})
    return c


def _pattern_text(name: str) -> str:
    p = flowmod.PATTERNS[name]
    bits = [f"{p.shape} inspiration", f"VT {p.vt:g} L CV {p.vt_cv:.0%}",
            f"breath {p.period:g} s CV {p.period_cv:.0%}"]
    if p.sigh_every:
        bits.append(f"a 2xVT sigh every ~{p.sigh_every:g} breaths")
    if p.pause[1] > 0:
        bits.append(f"end-expiratory pauses {p.pause[0]:g}-{p.pause[1]:g} s")
    return ", ".join(bits)


SPECS: dict[str, Spec] = _specs()

#: Every case name.
CASES: tuple[str, ...] = tuple(SPECS)

#: Case names of the long recordings (tests mark them slow).
SLOW_CASES: tuple[str, ...] = tuple(n for n, s in SPECS.items() if s.slow)

for _n, _s in SPECS.items():
    if _s.expect not in EXPECTATIONS:
        raise AssertionError(f"{_n}: bad expectation {_s.expect!r}")


def make_case(name: str, seed: int = 0, **overrides) -> Case:
    """Build one case.

    Parameters
    ----------
    name : str
        A name from :data:`CASES`.
    seed : int
        Seed of the breathing pattern, noise, jitter and dropped rows.
    **overrides
        Fields of :class:`Spec` to change (e.g. ``duration``), for variants.

    Returns
    -------
    Case
    """
    spec = SPECS[name]
    if overrides:
        spec = replace(spec, **overrides)
    rng = np.random.default_rng([seed, 11])
    phys = _physiology(spec, seed)
    s = _sample(phys, spec, rng)
    s = _measurement(s, spec, rng)
    s = _mistake(s, spec)
    rec = Recording(time_s=s["t"], flow_l_s=s["flow"], volume_l=s["vol"], fn2o=s["f"],
                    meta={})
    # a uniform flow gain scales every volume and flow of the answer (see the gain cases)
    target = {k: v * (1.0 + spec.gain) for k, v in truth().items()}
    return Case(name=name, recording=rec, truth=target, period=spec.period,
                expect=spec.expect, user_options=dict(spec.user_options),
                fix_words=spec.fix_words, description=spec.description, slow=spec.slow)


# ----------------------------------------------------------------------------- combinations

#: Export mistakes a combination may carry, and what the analysis must do with them.
_COMBINATION_MISTAKES = {
    "flow_l_min": ("recover-or-refuse", _MISTAKE_WORDS["flow"]),
    "flow_l_min_sign": ("recover-or-refuse", _MISTAKE_WORDS["flow"]),
    "flow_sign": ("recover-or-refuse", _MISTAKE_WORDS["sign"]),
    "n2o_percent": ("recover-or-refuse", _MISTAKE_WORDS["percent"]),
    "volume_ml": ("recover-or-refuse", _MISTAKE_WORDS["volume"]),
}


def random_combination(seed: int) -> Case:
    """A recording with a random combination of the artefacts above.

    Drawn per seed: the breathing (parametric or one of the realistic
    waveforms), sampling rate (25-200 Hz), forcing period and length, an
    analyser delay (0.05-0.8 s), a first-order response (0.03-0.3 s) or a
    two-stage one (rise 0.15-0.4 s), a flow offset or an expiratory leak, a
    flowmeter gain error, noise on F and flow, a deadband, and (one time in
    three) an export mistake. Such stacks are what a bedside file holds; the
    single-artefact cases above isolate each.

    Parameters
    ----------
    seed : int
        Seed of the draw and of the recording.

    Returns
    -------
    Case
        Named ``combination_<seed>``; its description lists what was drawn.
    """
    rng = np.random.default_rng([seed, 2027])
    patterns = (None, None, "halfsine", "decel", "sighs", "pauses", "slow_irregular")
    ov: dict = {"pattern": patterns[rng.integers(len(patterns))],
                "fs": float(rng.choice([25.0, 50.0, 100.0, 100.0, 200.0])),
                "period": float(rng.choice([60.0, 180.0, 180.0]))}
    ov["duration"] = float(rng.choice([400.0, 540.0, 600.0])) if ov["period"] == 180.0 \
        else 540.0
    if rng.random() < 0.6:
        ov["delay"] = float(rng.choice([0.05, 0.1, 0.3, 0.5, 0.8]))
    r = rng.random()
    if r < 0.4:
        ov["tau"] = float(rng.choice([0.03, 0.05, 0.1, 0.15, 0.3]))
    elif r < 0.55:
        ov["rise"] = float(rng.choice([0.15, 0.25, 0.4]))
    if rng.random() < 0.3:
        ov["offset"] = float(rng.choice([-0.01, 0.005, 0.01, 0.02]))
    elif rng.random() < 0.3:
        ov["leak"] = float(rng.choice([0.03, 0.05, 0.1]))
    if rng.random() < 0.2:
        ov["gain"] = float(rng.choice([-0.05, 0.03, 0.05]))
    if rng.random() < 0.5:
        ov["noise_f"] = float(rng.choice([0.0002, 0.0005, 0.001]))
        ov["noise_flow"] = float(rng.choice([0.0, 0.005, 0.01]))
    if rng.random() < 0.15:
        ov["deadband"] = 0.02
    expect, words = "recover", ()
    if rng.random() < 1.0 / 3.0:
        names = sorted(_COMBINATION_MISTAKES)
        ov["mistake"] = names[rng.integers(len(names))]
        expect, words = _COMBINATION_MISTAKES[ov["mistake"]]
    text = ", ".join(f"{k} {v}" for k, v in ov.items() if v is not None)
    case = make_case("clean_540", seed=seed, expect=expect, fix_words=words,
                     description=f"combination: {text}", **ov)
    return replace(case, name=f"combination_{seed}")
