"""The IST protocol: tracer forcing, sampling, initial state and recording artefacts."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from istlung.errors import fail
from istlung.parameters import _checks as ck

INITIAL_STATES = ("equilibrated", "washin")

#: Blood-gas Ostwald coefficient of N2O at 37 degC (docs/model.md §1).
OSTWALD_N2O = 0.47

_PERCENT = ((100.0, "percent"),)
_MS = ((1000.0, "ms"),)
#: Plausible ranges of the protocol's settings: (low, high, unit, likely unit
#: mistakes as (factor, unit given)), checked after the basic checks (finite,
#: sign). Concentrations are fractions (0.06 = 6 %).
RANGES: dict[str, tuple[float, float, str, tuple[tuple[float, str], ...]]] = {
    "period": (10.0, 3600.0, "s", ((1.0 / 60.0, "minutes"), (1000.0, "ms"))),
    "mean": (0.0, 1.0, "", _PERCENT),
    "amplitude": (0.0, 1.0, "", _PERCENT),
    "noise_f": (0.0, 0.1, "", _PERCENT),
    "noise_flow": (0.0, 1.0, "L/s", ((1000.0, "mL/s"), (60.0, "L/min"))),
    "delay": (0.0, 10.0, "s", _MS),
    "response_time": (0.0, 10.0, "s", _MS),
}


def common_period(periods: Sequence[float]) -> float:
    """Least common multiple of forcing periods [s], each read to 1 ms.

    Parameters
    ----------
    periods : sequence of float, [s]
        Forcing periods.

    Returns
    -------
    float, [s]
        The shortest time that holds a whole number of every period.
    """
    return math.lcm(*(max(1, round(float(p) * 1000)) for p in periods)) / 1000.0


def _forcing(period, amplitude) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Periods (validated) and amplitudes (one per period, checked later) as tuples."""
    many = isinstance(period, (Sequence, np.ndarray)) and not isinstance(period, str)
    periods = tuple(period) if many else (period,)
    if not periods:
        raise fail("period", period, "give at least one forcing period [s]")
    periods = tuple(_plausible("period", ck.positive("period", p, "s")) for p in periods)
    if len(set(round(p, 6) for p in periods)) != len(periods):
        raise fail("period", period, "the forcing periods must differ")
    if isinstance(amplitude, (Sequence, np.ndarray)) and not isinstance(amplitude, str):
        amplitudes = tuple(amplitude)
        if len(amplitudes) != len(periods):
            raise fail("amplitude", amplitude,
                       f"give one amplitude per period ({len(periods)}), or one number (the "
                       "total, shared equally)")
    else:
        amplitudes = (amplitude,) if len(periods) == 1 else \
            (ck.number("amplitude", amplitude, "fraction") / len(periods),) * len(periods)
    return periods, amplitudes


def _plausible(name: str, value: float) -> float:
    lo, hi, unit, mistakes = RANGES[name]
    what = "range" if name in ("mean", "amplitude") else "plausible range"
    if not unit:
        what += " of a fraction"
    return ck.physiological(name, value, lo, hi, unit, mistakes=mistakes, what=what)


@dataclass(frozen=True)
class Protocol:
    """How the test is run and recorded.

    Values outside the plausible ranges of :data:`RANGES` (e.g. a period of
    10-3600 s, concentrations as fractions) are refused naming the likely unit
    mistake: ``mean = 6 is outside the range of a fraction 0–1: was it given
    in percent? (0.06)``.

    Parameters
    ----------
    period : float or tuple of float, [s]
        Forcing period ``T_f`` of the inspired sine, or several periods for a
        multi-forcing test whose inspired concentration is a sum of sines
        (``period=(60.0, 180.0)``); the periods must differ.
    duration : float, [s]
        Length of the simulated recording.
    fs : float, [Hz]
        Sampling rate of the recorded signals (samples at ``n / fs``).
    mean, amplitude : float, [fraction]
        Inspired tracer ``F_I(t) = mean + amplitude sin(2 pi t / period)``;
        ``0 <= amplitude <= mean`` and ``mean + amplitude <= 1``. With several
        periods, ``F_I(t) = mean + sum_k amplitude_k sin(2 pi t / period_k)``:
        ``amplitude`` is a tuple of one amplitude per period, or one number,
        the total, shared equally between the sines (so the default keeps
        ``F_I`` within ``mean +- 0.03``); the amplitudes' sum obeys the bounds
        above.
    initial : {"equilibrated", "washin"}
        Initial state (docs/model.md §6).
    ostwald : float, [-]
        Blood-gas partition coefficient lambda of the tracer (N2O: 0.47).
    max_step : float, [s]
        Longest internal step of the engine; steps are further cut at every
        sample and every inspiration/expiration switch.
    noise_f : float, [fraction]
        SD of Gaussian white noise added to the recorded concentration.
    noise_flow : float, [L/s]
        SD of Gaussian white noise added to the recorded flow.
    delay : float, [s]
        Analyser transport delay of the recorded concentration.
    response_time : float, [s]
        Time constant of a first-order analyser response (0: ideal).
    vt_cv : float, [-]
        Coefficient of variation of the tidal volume from breath to breath
        (Gaussian, truncated at 3 SD); in [0, 0.3].
    """

    period: float = 180.0
    duration: float = 540.0
    fs: float = 100.0
    mean: float = 0.06
    amplitude: float = 0.03
    initial: str = "equilibrated"
    ostwald: float = OSTWALD_N2O
    max_step: float = 0.1
    noise_f: float = 0.0
    noise_flow: float = 0.0
    delay: float = 0.0
    response_time: float = 0.0
    vt_cv: float = 0.0

    def __post_init__(self) -> None:
        s = object.__setattr__
        periods, amplitudes = _forcing(self.period, self.amplitude)
        s(self, "period", periods[0] if len(periods) == 1 else periods)
        s(self, "duration", ck.positive("duration", self.duration, "s"))
        s(self, "fs", ck.in_range("fs", self.fs, 1.0, 10000.0, "Hz"))
        s(self, "mean", _plausible("mean", ck.nonnegative("mean", self.mean, "fraction")))
        amplitudes = tuple(_plausible("amplitude", ck.nonnegative("amplitude", a, "fraction"))
                           for a in amplitudes)
        total = sum(amplitudes)
        if len(amplitudes) == 1:
            total = _plausible("amplitude", ck.nonnegative("amplitude", total, "fraction"))
            ck.in_range("amplitude", total, 0.0, self.mean, "fraction (at most mean)")
        elif total > self.mean:
            raise fail("amplitude", self.amplitude,
                       f"the amplitudes sum to {total:g}, more than mean = {self.mean:g}: "
                       "the inspired concentration would go negative")
        s(self, "amplitude", amplitudes[0] if len(amplitudes) == 1 else amplitudes)
        if self.mean + total > 1.0:
            raise fail("amplitude", self.amplitude, "mean + amplitude must not exceed 1")
        if self.initial not in INITIAL_STATES:
            raise fail("initial", self.initial, f"must be one of {', '.join(INITIAL_STATES)}")
        s(self, "ostwald", ck.positive("ostwald", self.ostwald))
        s(self, "max_step", ck.in_range("max_step", self.max_step, 1e-5, 0.1, "s"))
        s(self, "noise_f", ck.nonnegative("noise_f", self.noise_f, "fraction"))
        s(self, "noise_flow", ck.nonnegative("noise_flow", self.noise_flow, "L/s"))
        s(self, "delay", ck.nonnegative("delay", self.delay, "s"))
        s(self, "response_time", ck.nonnegative("response_time", self.response_time, "s"))
        for name in ("noise_f", "noise_flow", "delay", "response_time"):
            _plausible(name, getattr(self, name))
        s(self, "vt_cv", ck.in_range("vt_cv", self.vt_cv, 0.0, 0.3))
        if self.duration * self.fs > 5e7:
            raise fail("duration", self.duration,
                       f"duration*fs must not exceed 5e7 samples (fs = {self.fs:g} Hz)")

    @property
    def periods(self) -> tuple[float, ...]:
        """The forcing periods [s] (one for a single sine)."""
        return self.period if isinstance(self.period, tuple) else (self.period,)

    @property
    def amplitudes(self) -> tuple[float, ...]:
        """The amplitude of each sine [fraction], in the order of :attr:`periods`."""
        return self.amplitude if isinstance(self.amplitude, tuple) else (self.amplitude,)

    @property
    def common_period(self) -> float:
        """Shortest time after which the whole inspired waveform repeats [s].

        The period itself for one sine; for several, their least common
        multiple (60 s and 180 s: 180 s), periods read to 1 ms.
        """
        return common_period(self.periods)

    def inspired(self, t) -> np.ndarray:
        """Inspired concentration ``F_I(t)`` [fraction] at times ``t`` [s]."""
        t = np.asarray(t, dtype=float)
        out = np.full(t.shape, self.mean)
        for p, a in zip(self.periods, self.amplitudes, strict=True):
            out += a * np.sin(2.0 * np.pi * t / p)
        return out

    @property
    def n_samples(self) -> int:
        """Number of recorded samples, ``floor(duration * fs) + 1`` (t = 0 included)."""
        return int(math.floor(self.duration * self.fs + 1e-9)) + 1

    @property
    def has_artefacts(self) -> bool:
        return any((self.noise_f, self.noise_flow, self.delay, self.response_time, self.vt_cv))

    def replace(self, **changes) -> Protocol:
        """Return a copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
