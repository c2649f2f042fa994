"""The parts of a subject: the lung, the circulation and the breathing pattern.

A :class:`~istlung.parameters.subject.Subject` is these three together. Each
part validates its own values (finite, sign, the physiological ranges of
:data:`RANGES` with the likely unit mistake named, and its own consistency:
fractions that sum to 1, a shunt below the cardiac output, an inspiration
shorter than the breath); the subject adds what ties them (a tidal volume
above the deadspace). Code that needs only one part takes only that part:
the driven model and the fits need the lung and the circulation, never a
breathing pattern, since the recorded flow drives them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from istlung.errors import IstlungError, fail
from istlung.parameters import _checks as ck
from istlung.parameters.body import Body, standard_body

#: Number of serial deadspace compartments (docs/model.md §3).
N_DEADSPACE = 10

_ML = (1000.0, "mL")
_FLOW = ((1000.0, "mL/min"), (1.0 / 60.0, "L/s"), (1000.0 / 60.0, "mL/s"))
#: Physiological ranges of the scalars: (low, high, unit, likely unit mistakes
#: as (factor, unit given)). Wide enough for adults at the Morris ranges ± 3 SD,
#: the built-in emphysema and embolism subjects, children, ventilated pigs and
#: the heterogeneity study's populations (jitter up to 0.45, truncated at 2 SD:
#: every parameter of a built-in subject times 0.1 to 1.9); not for neonates
#: (tidal volumes below 40 mL).
RANGES: dict[str, tuple[float, float, str, tuple[tuple[float, str], ...]]] = {
    "vd": (0.01, 1.0, "L", (_ML,)),
    "va": (0.1, 15.0, "L", (_ML,)),
    "vt": (0.04, 5.0, "L", (_ML,)),
    "ti": (0.05, 10.0, "s", ((1000.0, "ms"),)),
    "rr": (1.0, 120.0, "breaths/min", ((1.0 / 60.0, "breaths/s"),)),
    "gamma": (0.05, 20.0, "1/s", ((60.0, "1/min"),)),
    "cardiac_output": (0.1, 40.0, "L/min", _FLOW),
    "shunt": (0.0, 40.0, "L/min", _FLOW),
}


def _scalar(name: str, value, unit: str, *, positive: bool = True) -> float:
    """A finite scalar of the right sign inside its physiological range."""
    v = ck.positive(name, value, unit) if positive else ck.nonnegative(name, value, unit)
    lo, hi, u, mistakes = RANGES[name]
    return ck.physiological(name, v, lo, hi, u, mistakes=mistakes)


@dataclass(frozen=True)
class Lung:
    """Serial deadspace and N parallel alveolar compartments (docs/model.md §3-4).

    Parameters
    ----------
    vd : float, [L]
        Serial (anatomical) deadspace ``V_D``; split into 10 equal compartments.
    va : float, [L]
        Relaxed (end-expiratory) alveolar volume ``V̄_A`` of all compartments.
    tidal_fraction, volume_fraction, perfusion_fraction : tuple of float, [-]
        Shares ``f_T``, ``f_V``, ``f_Q`` of tidal volume, relaxed volume and
        pulmonary capillary flow for each compartment; each non-negative and
        summing to 1 (within 1e-6); volume fractions strictly positive (a
        compartment needs gas to exist).
    """

    vd: float
    va: float
    tidal_fraction: tuple[float, ...] = (1.0,)
    volume_fraction: tuple[float, ...] = (1.0,)
    perfusion_fraction: tuple[float, ...] = (1.0,)

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "vd", _scalar("vd", self.vd, "L"))
        s(self, "va", _scalar("va", self.va, "L"))
        s(self, "tidal_fraction", ck.vector("tidal_fraction", self.tidal_fraction,
                                            sums_to_one=True))
        n = len(self.tidal_fraction)
        s(self, "volume_fraction", ck.vector("volume_fraction", self.volume_fraction, length=n,
                                             strictly_positive=True, sums_to_one=True))
        s(self, "perfusion_fraction", ck.vector("perfusion_fraction", self.perfusion_fraction,
                                                length=n, sums_to_one=True))

    @property
    def n_compartments(self) -> int:
        """Number of parallel alveolar compartments N."""
        return len(self.tidal_fraction)

    def to_dict(self) -> dict:
        """Plain dictionary (JSON/TOML friendly)."""
        return {k: (list(v) if isinstance(v, tuple) else v)
                for k, v in dataclasses.asdict(self).items()}


@dataclass(frozen=True)
class Circulation:
    """Cardiac output, shunt and the body that returns tracer (docs/model.md §5).

    Parameters
    ----------
    cardiac_output : float, [L/min]
        Cardiac output ``Q_T``.
    shunt : float, [L/min]
        Shunt flow ``Q_S``, ``0 <= Q_S < cardiac_output``.
    body : Body
        Body compartments (default: the standard 70 kg man).
    """

    cardiac_output: float
    shunt: float = 0.0
    body: Body = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "cardiac_output", _scalar("cardiac_output", self.cardiac_output, "L/min"))
        s(self, "shunt", _scalar("shunt", self.shunt, "L/min", positive=False))
        if self.shunt >= self.cardiac_output:
            raise fail("shunt", self.shunt,
                       f"must be below cardiac_output = {self.cardiac_output:g} [L/min]")
        if self.body is None:
            s(self, "body", standard_body())
        elif not isinstance(self.body, Body):
            raise IstlungError(f"body must be a Body, got {type(self.body).__name__}")

    @property
    def qp(self) -> float:
        """Pulmonary capillary blood flow ``Q_P = Q_T - Q_S`` [L/min]."""
        return self.cardiac_output - self.shunt


@dataclass(frozen=True)
class BreathingPattern:
    """The parametric breathing pattern of docs/model.md §2.

    Parameters
    ----------
    vt : float, [L]
        Tidal volume ``V_T``.
    ti : float, [s]
        Inspiratory time ``t_I``; shorter than the breath period ``60/rr``.
    rr : float, [breaths/min]
        Respiratory rate.
    gamma : float, [1/s]
        Passive expiratory rate constant.
    """

    vt: float
    ti: float
    rr: float
    gamma: float = 1.0

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "vt", _scalar("vt", self.vt, "L"))
        s(self, "ti", _scalar("ti", self.ti, "s"))
        s(self, "rr", _scalar("rr", self.rr, "breaths/min"))
        s(self, "gamma", _scalar("gamma", self.gamma, "1/s"))
        if self.ti >= self.breath_period:
            raise fail("ti", self.ti, "must be shorter than the breath period 60/rr = "
                       f"{self.breath_period:g} [s]")

    @property
    def breath_period(self) -> float:
        """Breath period ``T_b = 60 / RR`` [s]."""
        return 60.0 / self.rr

    @property
    def te(self) -> float:
        """Expiratory time ``T_E = T_b - t_I`` [s]."""
        return self.breath_period - self.ti
