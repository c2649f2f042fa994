"""Realistic mouth-flow waveforms that the parametric simulator cannot make.

The parametric engine breathes with constant inspiratory flow, a fixed breath
period and a passive exponential expiration truncated at the next breath. Real
subjects do not: inspiratory flow rises and falls smoothly (or, on a
ventilator, decelerates from a peak), breath duration and tidal volume vary
from breath to breath, there are sighs and end-expiratory pauses.

Every waveform here is built breath by breath in closed form, so that the
volume is the exact integral of the flow and every breath expires exactly the
volume it inspired. The volume therefore starts at 0 (the relaxed volume) and
returns to 0 at the end of every breath: the end-expiratory lung volume is the
relaxed alveolar volume throughout, with no dynamic hyperinflation.

Shapes of one breath (inspiratory time ``ti``, active expiratory time ``tea``,
end-expiratory pause ``pause``, tidal volume ``vt``, rate constant ``g``):

* ``"halfsine"`` inspiration: ``q = vt pi / (2 ti) sin(pi tau / ti)``,
  ``v = vt (1 - cos(pi tau / ti)) / 2``.
* ``"decel"`` (ventilator decelerating ramp): ``q = 2 vt / ti (1 - tau / ti)``,
  ``v = vt (2 tau / ti - (tau / ti)**2)``.
* expiration (passive, exponential-like, reaching zero flow at ``tea``):
  ``q = -vt (exp(-g s) - exp(-g tea)) / D`` with
  ``D = (1 - exp(-g tea)) / g - tea exp(-g tea)``, so that the expired volume is
  exactly ``vt``; ``s`` is the time since the end of inspiration.
* pause: ``q = 0`` at the relaxed volume.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Shortest inspiratory and active expiratory times allowed by the generator [s].
MIN_TI = 0.8
MIN_TE = 1.2


@dataclass(frozen=True)
class Pattern:
    """Statistics of an irregular breathing pattern.

    Parameters
    ----------
    vt : float, [L]
        Mean tidal volume.
    period : float, [s]
        Mean breath duration (inspiration + expiration + pause).
    ti_fraction : float, [-]
        Mean inspiratory time as a fraction of the breath duration.
    vt_cv, period_cv, ti_cv : float, [-]
        Breath-to-breath coefficients of variation (Gaussian, truncated at 2.5 SD).
    shape : {"halfsine", "decel", "mixed"}
        Inspiratory flow shape; ``"mixed"`` draws one of the two per breath.
    gamma : float, [1/s]
        Rate constant of the passive expiration.
    sigh_every : float
        Mean number of breaths between sighs (0: no sighs). A sigh has twice the
        tidal volume and a 1.5 times longer breath.
    pause : tuple of float, [s]
        Range of the end-expiratory zero-flow pause, drawn uniformly per breath
        (``(0, 0)``: no pause).
    """

    vt: float = 0.7
    period: float = 5.0
    ti_fraction: float = 0.4
    vt_cv: float = 0.12
    period_cv: float = 0.12
    ti_cv: float = 0.05
    shape: str = "halfsine"
    gamma: float = 1.2
    sigh_every: float = 0.0
    pause: tuple[float, float] = (0.0, 0.0)


PATTERNS = {
    "halfsine": Pattern(),
    "decel": Pattern(shape="decel", vt_cv=0.1, period_cv=0.1),
    "sighs": Pattern(shape="mixed", sigh_every=15.0),
    "pauses": Pattern(period=5.5, ti_fraction=0.35, pause=(0.4, 1.4)),
    "slow_irregular": Pattern(vt=1.0, period=8.0, ti_fraction=0.35, vt_cv=0.2,
                              period_cv=0.25, ti_cv=0.1, shape="mixed", gamma=0.8,
                              pause=(0.0, 1.5)),
}


def _draw(rng: np.random.Generator, n: int, cv: float) -> np.ndarray:
    return 1.0 + cv * np.clip(rng.standard_normal(n), -2.5, 2.5)


def breath_table(pattern: Pattern, duration: float, rng: np.random.Generator) -> dict:
    """Draw the breaths covering ``[0, duration]``.

    Parameters
    ----------
    pattern : Pattern
        Breathing statistics.
    duration : float, [s]
        Length to cover (a little more is drawn).
    rng : numpy.random.Generator
        Seeded generator.

    Returns
    -------
    dict
        Arrays ``start`` [s], ``ti``, ``tea``, ``pause`` [s], ``vt`` [L],
        ``decel`` (bool) and ``gamma`` [1/s], one entry per breath.
    """
    n = int(duration / (pattern.period * 0.6)) + 4
    vt = pattern.vt * _draw(rng, n, pattern.vt_cv)
    tb = pattern.period * _draw(rng, n, pattern.period_cv)
    tif = pattern.ti_fraction * _draw(rng, n, pattern.ti_cv)
    if pattern.sigh_every > 0:
        sigh = rng.random(n) < 1.0 / pattern.sigh_every
        sigh[:3] = False
        vt = np.where(sigh, 2.0 * pattern.vt, vt)
        tb = np.where(sigh, 1.5 * pattern.period, tb)
    lo, hi = pattern.pause
    pause = rng.uniform(lo, hi, n) if hi > 0 else np.zeros(n)
    active = tb - pause
    ti = np.maximum(tif * active, MIN_TI)
    tea = np.maximum(active - ti, MIN_TE)
    if pattern.shape == "mixed":
        decel = rng.random(n) < 0.5
    else:
        decel = np.full(n, pattern.shape == "decel")
    gamma = np.full(n, pattern.gamma)
    start = np.concatenate([[0.0], np.cumsum(ti + tea + pause)[:-1]])
    if start[-1] < duration:
        raise AssertionError("breath table too short")  # n is chosen generously
    return dict(start=start, ti=ti, tea=tea, pause=pause, vt=vt, decel=decel, gamma=gamma)


def waveform(pattern: Pattern, time_s: np.ndarray, rng: np.random.Generator
             ) -> tuple[np.ndarray, np.ndarray, dict]:
    """Flow and volume of an irregular breathing pattern at the given times.

    Parameters
    ----------
    pattern : Pattern
        Breathing statistics.
    time_s : ndarray, [s]
        Sample times, starting at 0 (start of the first inspiration).
    rng : numpy.random.Generator
        Seeded generator for the breath-to-breath variation.

    Returns
    -------
    flow : ndarray, [L/s]
        Mouth flow, positive on inspiration.
    volume : ndarray, [L]
        Exact integral of ``flow`` from 0; 0 at the end of every breath.
    breaths : dict
        The breath table of :func:`breath_table`.
    """
    t = np.asarray(time_s, dtype=float)
    b = breath_table(pattern, float(t[-1]), rng)
    k = np.searchsorted(b["start"], t, side="right") - 1
    tau = t - b["start"][k]
    ti, tea, vt, g = b["ti"][k], b["tea"][k], b["vt"][k], b["gamma"][k]
    decel = b["decel"][k]
    flow = np.zeros_like(t)
    vol = np.zeros_like(t)

    ins = tau < ti
    x = tau[ins] / ti[ins]
    q_sine = vt[ins] * np.pi / (2.0 * ti[ins]) * np.sin(np.pi * x)
    v_sine = vt[ins] * 0.5 * (1.0 - np.cos(np.pi * x))
    q_dec = 2.0 * vt[ins] / ti[ins] * (1.0 - x)
    v_dec = vt[ins] * (2.0 * x - x * x)
    flow[ins] = np.where(decel[ins], q_dec, q_sine)
    vol[ins] = np.where(decel[ins], v_dec, v_sine)

    exp_ = (~ins) & (tau < ti + tea)
    s = tau[exp_] - ti[exp_]
    ge, te, v = g[exp_], tea[exp_], vt[exp_]
    tail = np.exp(-ge * te)
    d = (1.0 - tail) / ge - te * tail
    flow[exp_] = -v * (np.exp(-ge * s) - tail) / d
    vol[exp_] = v - v * ((1.0 - np.exp(-ge * s)) / ge - s * tail) / d
    # the pause (tau >= ti + tea) keeps flow 0 at volume 0
    return flow, vol, b
