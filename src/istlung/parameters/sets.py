"""Built-in parameter sets, as data with their sources.

Subjects follow Table 1 of Tran et al., "A tidal lung simulation to quantify
lung heterogeneity with the Inspired Sinewave Test", whose heterogeneous sets
are taken from Yem et al. 2006. The body is the standard 70 kg man of
docs/model.md §5 (Eger 1974 tissue groups with N2O partition coefficients, as
used in Gas Man, Weber et al. 2021).
"""

from __future__ import annotations

from istlung.parameters.subject import Body, Subject

PAPER = "Tran et al., tidal lung simulation for the IST, Table 1"

STANDARD_BODY = dict(
    names=("brain", "vessel-rich viscera", "muscle and skin", "fat", "vessel-poor"),
    blood_volume=(0.15, 2.0, 1.2, 0.4, 0.25),
    tissue_volume=(1.4, 4.6, 33.0, 14.5, 12.0),
    partition=(1.1, 1.0, 1.2, 2.3, 1.0),
    flow_fraction=(0.14, 0.61, 0.18, 0.055, 0.015),
    source="standard 70 kg man: Eger 1974 tissue groups, N2O partition coefficients "
           "(Gas Man, Weber et al. 2021); docs/model.md §5",
)

SUBJECTS: dict[str, dict] = {
    "normal": dict(
        vd=0.15, va=2.5, vt=0.7, ti=2.0, rr=12.0, gamma=1.0, shunt=0.0, cardiac_output=5.0,
        tidal_fraction=(1.0,), volume_fraction=(1.0,), perfusion_fraction=(1.0,),
        source=PAPER + " (normal column, mean values)",
    ),
    "emphysema": dict(
        vd=0.33, va=4.5, vt=0.54, ti=1.0, rr=22.0, gamma=1.0, shunt=0.015, cardiac_output=5.0,
        tidal_fraction=(0.102, 0.065, 0.833), volume_fraction=(0.196, 0.577, 0.227),
        perfusion_fraction=(0.889, 0.072, 0.039),
        source=PAPER + " (emphysema, after Yem et al. 2006)",
    ),
    "embolism": dict(
        vd=0.157, va=2.813, vt=0.46, ti=0.75, rr=29.0, gamma=1.0, shunt=0.74,
        cardiac_output=3.7, tidal_fraction=(0.334, 0.666), volume_fraction=(0.333, 0.667),
        perfusion_fraction=(0.507, 0.493),
        source=PAPER + " (pulmonary embolism, after Yem et al. 2006)",
    ),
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


def standard_body() -> Body:
    """The standard 70 kg man body compartments (docs/model.md §5)."""
    return Body(**STANDARD_BODY)


def builtin_subject(name: str) -> Subject:
    """Return a built-in subject by name (``normal``, ``emphysema``, ``embolism``)."""
    from istlung.errors import IstlungError

    key = name.strip().lower()
    if key not in SUBJECTS:
        raise IstlungError(
            f"subject = {name!r} is invalid: built-in subjects are {', '.join(SUBJECTS)}, "
            "or give the path of a .toml file"
        )
    return Subject(**SUBJECTS[key], name=key)
