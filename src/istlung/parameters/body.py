"""Body (tissue) compartments, and the standard 70 kg man.

The standard body is the five Eger (1974) tissue groups with N2O partition
coefficients, as used in Gas Man (Weber et al. 2021); docs/model.md §5.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from istlung.errors import IstlungError, fail
from istlung.parameters import _checks as ck

STANDARD_BODY = dict(
    names=("brain", "vessel-rich viscera", "muscle and skin", "fat", "vessel-poor"),
    blood_volume=(0.15, 2.0, 1.2, 0.4, 0.25),
    tissue_volume=(1.4, 4.6, 33.0, 14.5, 12.0),
    partition=(1.1, 1.0, 1.2, 2.3, 1.0),
    flow_fraction=(0.14, 0.61, 0.18, 0.055, 0.015),
    source="standard 70 kg man: Eger 1974 tissue groups, N2O partition coefficients "
           "(Gas Man, Weber et al. 2021); docs/model.md §5",
)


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


def standard_body() -> Body:
    """The standard 70 kg man body compartments (docs/model.md §5)."""
    return Body(**STANDARD_BODY)
