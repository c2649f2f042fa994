"""Built-in parameter sets, as data with their sources (one module per set).

Subjects follow Table 1 of Tran et al., "A tidal lung simulation to quantify
lung heterogeneity with the Inspired Sinewave Test", whose heterogeneous sets
are taken from Yem et al. 2006. The body is the standard 70 kg man of
docs/model.md §5 (Eger 1974 tissue groups with N2O partition coefficients, as
used in Gas Man, Weber et al. 2021).
"""

from __future__ import annotations

from istlung.errors import IstlungError
from istlung.parameters.body import STANDARD_BODY, standard_body
from istlung.parameters.sets import embolism, emphysema, normal
from istlung.parameters.sets._paper import PAPER
from istlung.parameters.subject import Subject

#: The built-in subjects by name, one module each (``sets/normal.py``, ...).
SUBJECTS: dict[str, dict] = {
    "normal": normal.PARAMETERS,
    "emphysema": emphysema.PARAMETERS,
    "embolism": embolism.PARAMETERS,
}

#: Morris ranges of docs/model.md §9: normal column, uniform on mean +/- SD;
#: shunt 0-0.75 L/min; forcing period 60-180 s.
MORRIS_RANGES: dict[str, tuple[float, float]] = {
    "vd": (0.125, 0.175),
    "va": (1.75, 3.25),
    "vt": (0.4, 1.0),
    "ti": (1.5, 2.5),
    "rr": (7.0, 17.0),
    "gamma": (0.7, 1.3),
    "shunt": (0.0, 0.75),
    "cardiac_output": (3.5, 6.5),
    "period": (60.0, 180.0),
}


def builtin_subject(name: str) -> Subject:
    """Return a built-in subject by name (``normal``, ``emphysema``, ``embolism``)."""
    key = name.strip().lower()
    if key not in SUBJECTS:
        raise IstlungError(
            f"subject = {name!r} is invalid: built-in subjects are {', '.join(SUBJECTS)}, "
            "or give the path of a .toml file"
        )
    return Subject(**SUBJECTS[key], name=key)


__all__ = ["MORRIS_RANGES", "PAPER", "STANDARD_BODY", "SUBJECTS", "builtin_subject",
           "standard_body"]
