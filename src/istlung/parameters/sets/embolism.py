"""Pulmonary embolism: the embolism column of Table 1 of Tran et al., "A tidal
lung simulation to quantify lung heterogeneity with the Inspired Sinewave
Test", whose two compartments are taken from Yem et al. 2006 (perfusion
heterogeneity, with a large shunt).

Values in the units of :class:`istlung.Subject` (L, s, breaths/min, 1/s,
L/min); docs/model.md §9.
"""

from istlung.parameters.sets._paper import PAPER

PARAMETERS = dict(
    vd=0.157, va=2.813, vt=0.46, ti=0.75, rr=29.0, gamma=1.0, shunt=0.74,
    cardiac_output=3.7, tidal_fraction=(0.334, 0.666), volume_fraction=(0.333, 0.667),
    perfusion_fraction=(0.507, 0.493),
    source=PAPER + " (pulmonary embolism, after Yem et al. 2006)",
)
