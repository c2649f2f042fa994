"""The normal subject: the mean values of the normal column of Table 1 of
Tran et al., "A tidal lung simulation to quantify lung heterogeneity with the
Inspired Sinewave Test" (one homogeneous alveolar compartment).

Values in the units of :class:`istlung.Subject` (L, s, breaths/min, 1/s,
L/min); docs/model.md §9.
"""

from istlung.parameters.sets._paper import PAPER

PARAMETERS = dict(
    vd=0.15, va=2.5, vt=0.7, ti=2.0, rr=12.0, gamma=1.0, shunt=0.0, cardiac_output=5.0,
    tidal_fraction=(1.0,), volume_fraction=(1.0,), perfusion_fraction=(1.0,),
    source=PAPER + " (normal column, mean values)",
)
