"""Validated subject parameters: a lung, a circulation and a breathing pattern."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from istlung.errors import fail
from istlung.parameters.body import Body
from istlung.parameters.components import (
    N_DEADSPACE,
    RANGES,
    BreathingPattern,
    Circulation,
    Lung,
)

__all__ = ["Body", "BreathingPattern", "Circulation", "Lung", "N_DEADSPACE", "RANGES",
           "Subject"]


def _part(part: str, name: str, doc: str) -> property:
    """A read-only property of ``Subject`` that reads ``name`` of one of its parts."""
    return property(lambda self: getattr(getattr(self, part), name), doc=doc)


@dataclass(frozen=True)
class Subject:
    """A validated virtual (or fitted) subject.

    The fields are those of its three parts, each validated there:
    :class:`Lung` (``vd``, ``va`` and the fractions), :class:`BreathingPattern`
    (``vt``, ``ti``, ``rr``, ``gamma``) and :class:`Circulation` (``shunt``,
    ``cardiac_output``, ``body``); the subject adds that ``vt`` must exceed
    ``vd``.

    Parameters
    ----------
    vd, va : float, [L]
        Serial deadspace ``V_D`` and relaxed alveolar volume ``V̄_A``.
    vt : float, [L]
        Tidal volume ``V_T``, greater than ``vd``.
    ti : float, [s]
        Inspiratory time ``t_I``.
    rr : float, [breaths/min]
        Respiratory rate.
    gamma : float, [1/s]
        Passive expiratory rate constant.
    shunt, cardiac_output : float, [L/min]
        Shunt flow ``Q_S`` and cardiac output ``Q_T``.
    tidal_fraction, volume_fraction, perfusion_fraction : tuple of float, [-]
        Shares ``f_T``, ``f_V``, ``f_Q`` of the N alveolar compartments.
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
        lung = Lung(self.vd, self.va, self.tidal_fraction, self.volume_fraction,
                    self.perfusion_fraction)
        breathing = BreathingPattern(self.vt, self.ti, self.rr, self.gamma)
        circulation = Circulation(self.cardiac_output, self.shunt, self.body)
        if breathing.vt <= lung.vd:
            raise fail("vt", breathing.vt, f"must be greater than vd = {lung.vd:g} [L]")
        for part in (lung, breathing, circulation):
            for f in dataclasses.fields(part):
                s(self, f.name, getattr(part, f.name))
        # the parts, kept beside the fields (not fields themselves: equality, hashing
        # and to_dict see the flat values only)
        s(self, "_lung", lung)
        s(self, "_breathing", breathing)
        s(self, "_circulation", circulation)

    @classmethod
    def compose(cls, lung: Lung, circulation: Circulation, breathing: BreathingPattern, *,
                name: str = "custom", source: str = "") -> Subject:
        """A subject from its three parts.

        Parameters
        ----------
        lung : Lung
            Deadspace, alveolar volume and compartment fractions.
        circulation : Circulation
            Cardiac output [L/min], shunt [L/min] and body.
        breathing : BreathingPattern
            Tidal volume [L], inspiratory time [s], rate [breaths/min] and
            expiratory rate constant [1/s].
        name, source : str
            Label and citation.

        Returns
        -------
        Subject
        """
        values = {}
        for part in (lung, circulation, breathing):
            values.update({f.name: getattr(part, f.name) for f in dataclasses.fields(part)})
        return cls(**values, name=name, source=source)

    @property
    def lung(self) -> Lung:
        """The lung: deadspace, alveolar volume and compartment fractions."""
        return self._lung

    @property
    def circulation(self) -> Circulation:
        """The circulation: cardiac output, shunt and body."""
        return self._circulation

    @property
    def breathing(self) -> BreathingPattern:
        """The parametric breathing pattern: vt, ti, rr, gamma."""
        return self._breathing

    # -- derived quantities -------------------------------------------------
    n_compartments = _part("_lung", "n_compartments", "Number of parallel alveolar "
                           "compartments N (:attr:`Lung.n_compartments`).")
    breath_period = _part("_breathing", "breath_period",
                          "Breath period [s] (:attr:`BreathingPattern.breath_period`).")
    te = _part("_breathing", "te", "Expiratory time [s] (:attr:`BreathingPattern.te`).")
    qp = _part("_circulation", "qp", "Pulmonary capillary blood flow [L/min], the IST's Qp "
               "(:attr:`Circulation.qp`).")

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
