"""Emphysema: the emphysema column of Table 1 of Tran et al., "A tidal lung
simulation to quantify lung heterogeneity with the Inspired Sinewave Test",
whose three compartments are taken from Yem et al. 2006 (ventilation
heterogeneity: a large, poorly ventilated compartment).

Values in the units of :class:`istlung.Subject` (L, s, breaths/min, 1/s,
L/min); docs/model.md §9.
"""

from istlung.parameters.sets._paper import PAPER

PARAMETERS = dict(
    vd=0.33, va=4.5, vt=0.54, ti=1.0, rr=22.0, gamma=1.0, shunt=0.015, cardiac_output=5.0,
    tidal_fraction=(0.102, 0.065, 0.833), volume_fraction=(0.196, 0.577, 0.227),
    perfusion_fraction=(0.889, 0.072, 0.039),
    source=PAPER + " (emphysema, after Yem et al. 2006)",
)
