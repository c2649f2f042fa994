"""The factors of the Morris screening (docs/model.md §9) and its SALib problem.

The nine factors of the paper's Table 2, with labels and units, uniform on
:data:`~istlung.parameters.MORRIS_RANGES` (or ranges given instead).
"""

from __future__ import annotations

import math

from istlung.errors import IstlungError
from istlung.parameters.sets import MORRIS_RANGES

#: The Morris factors (docs/model.md §9), in the paper's Table 2 order.
FACTORS = ("vd", "va", "vt", "ti", "rr", "gamma", "shunt", "cardiac_output", "period")

#: Factor labels with units.
FACTOR_LABELS = {
    "vd": "Deadspace volume [L]", "va": "Alveolar volume [L]", "vt": "Tidal volume [L]",
    "ti": "Inhaled time [s]", "rr": "Respiratory rate [1/min]",
    "gamma": "Expiratory flow coefficient [1/s]", "shunt": "Shunt [L/min]",
    "cardiac_output": "Blood flow [L/min]", "period": "IST forcing period [s]",
}


def problem_spec(ranges: dict | None = None) -> dict:
    """SALib problem dict over :data:`FACTORS` with the Morris ranges (or ``ranges``)."""
    r = dict(MORRIS_RANGES)
    if ranges:
        unknown = sorted(set(ranges) - set(FACTORS))
        if unknown:
            raise IstlungError(f"ranges has unknown factor {unknown[0]!r}: factors are "
                               f"{', '.join(FACTORS)}")
        r.update(ranges)
    bounds = []
    for f in FACTORS:
        lo, hi = (float(v) for v in r[f])
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise IstlungError(f"range of {f} = [{lo:g}, {hi:g}] is invalid: need lo < hi")
        bounds.append([lo, hi])
    return {"num_vars": len(FACTORS), "names": list(FACTORS), "bounds": bounds}
