"""Validated subject parameters: breathing pattern, lung compartments, circulation."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from istlung.errors import IstlungError, fail
from istlung.parameters import _checks as ck

#: Number of serial deadspace compartments (docs/model.md §3).
N_DEADSPACE = 10

_ML = (1000.0, "mL")
#: Physiological ranges of the subject's scalars: (low, high, unit, likely unit
#: mistakes as (factor, unit given)). Wide enough for adults at the Morris
#: ranges ± 3 SD, the built-in emphysema and embolism subjects, children,
#: ventilated pigs and the heterogeneity study's populations (jitter up to
#: 0.45, truncated at 2 SD: every parameter of a built-in subject times 0.1 to
#: 1.9); not for neonates (tidal volumes below 40 mL).
RANGES: dict[str, tuple[float, float, str, tuple[tuple[float, str], ...]]] = {
    "vd": (0.01, 1.0, "L", (_ML,)),
    "va": (0.1, 15.0, "L", (_ML,)),
    "vt": (0.04, 5.0, "L", (_ML,)),
    "ti": (0.05, 10.0, "s", ((1000.0, "ms"),)),
    "rr": (1.0, 120.0, "breaths/min", ((1.0 / 60.0, "breaths/s"),)),
    "gamma": (0.05, 20.0, "1/s", ((60.0, "1/min"),)),
    "cardiac_output": (0.1, 40.0, "L/min",
                       ((1000.0, "mL/min"), (1.0 / 60.0, "L/s"), (1000.0 / 60.0, "mL/s"))),
    "shunt": (0.0, 40.0, "L/min",
              ((1000.0, "mL/min"), (1.0 / 60.0, "L/s"), (1000.0 / 60.0, "mL/s"))),
}


def _physiological(name: str, value: float) -> float:
    lo, hi, unit, mistakes = RANGES[name]
    return ck.physiological(name, value, lo, hi, unit, mistakes=mistakes)


@dataclass(frozen=True)
class Body:
    """Body (tissue) compartments that return tracer in the mixed venous blood.

    Parameters
    ----------
    names : tuple of str
        Compartment names.
    blood_volume : tuple of float, [L]
        Blood volume ``V_b,k`` of each compartment.
    tissue_volume : tuple of float, [L]
        Tissue volume ``V_t,k``.
    partition : tuple of float, [-]
        Tissue-blood partition coefficient ``kappa_k`` (tissue-gas / blood-gas).
    flow_fraction : tuple of float, [-]
        Share ``q_k`` of cardiac output; non-negative, sums to 1.
    source : str
        Where the numbers come from.
    """

    names: tuple[str, ...]
    blood_volume: tuple[float, ...]
    tissue_volume: tuple[float, ...]
    partition: tuple[float, ...]
    flow_fraction: tuple[float, ...]
    source: str = ""

    def __post_init__(self) -> None:
        n = len(self.names)
        if n < 1:
            raise IstlungError("body must have at least one compartment")
        object.__setattr__(self, "names", tuple(str(s) for s in self.names))
        object.__setattr__(self, "blood_volume", ck.vector("body.blood_volume", self.blood_volume,
                                                           length=n))
        object.__setattr__(self, "tissue_volume", ck.vector("body.tissue_volume",
                                                            self.tissue_volume, length=n))
        object.__setattr__(self, "partition", ck.vector("body.partition", self.partition,
                                                        length=n, strictly_positive=True))
        object.__setattr__(self, "flow_fraction", ck.vector("body.flow_fraction",
                                                            self.flow_fraction, length=n,
                                                            sums_to_one=True))
        for k in range(n):
            if self.effective_volume[k] <= 0.0:
                raise fail(f"body.blood_volume[{k}] + partition*tissue_volume",
                           float(self.effective_volume[k]), "must be > 0 [L]")

    @property
    def effective_volume(self) -> np.ndarray:
        """Blood-equivalent volume ``V*_k = V_b,k + kappa_k V_t,k`` [L]."""
        return (np.asarray(self.blood_volume)
                + np.asarray(self.partition) * np.asarray(self.tissue_volume))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Subject:
    """A validated virtual (or fitted) subject.

    Parameters
    ----------
    vd : float, [L]
        Serial (anatomical) deadspace ``V_D``; split into 10 equal compartments.
    va : float, [L]
        Relaxed (end-expiratory) alveolar volume ``V̄_A``.
    vt : float, [L]
        Tidal volume ``V_T``; must exceed ``vd``.
    ti : float, [s]
        Inspiratory time ``t_I``; must be shorter than the breath period ``60/rr``.
    rr : float, [breaths/min]
        Respiratory rate.
    gamma : float, [1/s]
        Passive expiratory rate constant.
    shunt : float, [L/min]
        Shunt flow ``Q_S``, ``0 <= Q_S < cardiac_output``.
    cardiac_output : float, [L/min]
        Cardiac output ``Q_T``.
    tidal_fraction, volume_fraction, perfusion_fraction : tuple of float, [-]
        Shares ``f_T``, ``f_V``, ``f_Q`` of tidal volume, relaxed volume and
        pulmonary capillary flow for each of the N alveolar compartments; each
        non-negative and summing to 1 (within 1e-6). Volume fractions must be
        strictly positive (a compartment needs gas to exist).
    body : Body
        Body compartments (default: standard 70 kg man, docs/model.md §5).
    name, source : str
        Label and citation.

    Raises
    ------
    IstlungError
        If any value is invalid; the message names the parameter, its value and
        the allowed range. Values far outside physiology (:data:`RANGES`) are
        refused naming the likely unit mistake, e.g. ``vt = 700 L is outside
        the physiological range 0.04–5 L: was it given in mL? (0.7 L)``.
    """

    vd: float
    va: float
    vt: float
    ti: float
    rr: float
    gamma: float
    shunt: float
    cardiac_output: float
    tidal_fraction: tuple[float, ...] = (1.0,)
    volume_fraction: tuple[float, ...] = (1.0,)
    perfusion_fraction: tuple[float, ...] = (1.0,)
    body: Body = field(default=None)  # type: ignore[assignment]
    name: str = "custom"
    source: str = ""

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "vd", ck.positive("vd", self.vd, "L"))
        s(self, "va", ck.positive("va", self.va, "L"))
        s(self, "vt", ck.positive("vt", self.vt, "L"))
        s(self, "ti", ck.positive("ti", self.ti, "s"))
        s(self, "rr", ck.positive("rr", self.rr, "breaths/min"))
        s(self, "gamma", ck.positive("gamma", self.gamma, "1/s"))
        s(self, "cardiac_output", ck.positive("cardiac_output", self.cardiac_output, "L/min"))
        s(self, "shunt", ck.nonnegative("shunt", self.shunt, "L/min"))
        for name in RANGES:
            _physiological(name, getattr(self, name))
        if self.vt <= self.vd:
            raise fail("vt", self.vt, f"must be greater than vd = {self.vd:g} [L]")
        tb = 60.0 / self.rr
        if self.ti >= tb:
            raise fail("ti", self.ti,
                       f"must be shorter than the breath period 60/rr = {tb:g} [s]")
        if self.shunt >= self.cardiac_output:
            raise fail("shunt", self.shunt,
                       f"must be below cardiac_output = {self.cardiac_output:g} [L/min]")
        s(self, "tidal_fraction", ck.vector("tidal_fraction", self.tidal_fraction,
                                            sums_to_one=True))
        n = len(self.tidal_fraction)
        s(self, "volume_fraction", ck.vector("volume_fraction", self.volume_fraction, length=n,
                                             strictly_positive=True, sums_to_one=True))
        s(self, "perfusion_fraction", ck.vector("perfusion_fraction", self.perfusion_fraction,
                                                length=n, sums_to_one=True))
        if self.body is None:
            from istlung.parameters.sets import standard_body

            s(self, "body", standard_body())
        elif not isinstance(self.body, Body):
            raise IstlungError(f"body must be a Body, got {type(self.body).__name__}")

    # -- derived quantities -------------------------------------------------
    @property
    def n_compartments(self) -> int:
        """Number of parallel alveolar compartments N."""
        return len(self.tidal_fraction)

    @property
    def breath_period(self) -> float:
        """Breath period ``T_b = 60 / RR`` [s]."""
        return 60.0 / self.rr

    @property
    def te(self) -> float:
        """Expiratory time ``T_E = T_b - t_I`` [s]."""
        return self.breath_period - self.ti

    @property
    def qp(self) -> float:
        """Pulmonary capillary blood flow ``Q_P = Q_T - Q_S`` [L/min] (the IST's Qp)."""
        return self.cardiac_output - self.shunt

    @property
    def periodic_eev(self) -> float:
        """Periodic end-expiratory alveolar volume (docs/model.md §2) [L].

        ``V̄_A + V_T e^(-γ T_E) / (1 - e^(-γ T_E))``, summed over compartments
        (all share γ, so the sum is the single-compartment closed form).
        """
        e = np.exp(-self.gamma * self.te)
        return self.va + self.vt * e / (1.0 - e)

    def replace(self, **changes) -> Subject:
        """Return a copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain dictionary in user units (JSON/TOML friendly)."""
        d = dataclasses.asdict(self)
        d["tidal_fraction"] = list(self.tidal_fraction)
        d["volume_fraction"] = list(self.volume_fraction)
        d["perfusion_fraction"] = list(self.perfusion_fraction)
        d["body"] = {k: (list(v) if isinstance(v, tuple) else v)
                     for k, v in self.body.to_dict().items()}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Subject:
        d = dict(d)
        body = d.pop("body", None)
        if isinstance(body, dict):
            body = Body(**body)
        return cls(**d, body=body)
