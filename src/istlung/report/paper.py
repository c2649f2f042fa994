"""The paper's reported values, typed in from the source, for the reproduction report.

Source: M.C. Tran, D.C. Crockett, P.A. Phan, S.J. Payne, A.D. Farmery, "A tidal
lung simulation to quantify lung heterogeneity with the Inspired Sinewave
Test" (IEEE EMBC conference paper): Table 2 ("Morris method results ...")
and the Results and Discussion sections. Values are as printed; see
:data:`NOTES` for inconsistencies in the source.
"""

from __future__ import annotations

SOURCE = ("Tran M.C., Crockett D.C., Phan P.A., Payne S.J., Farmery A.D., 'A tidal lung "
          "simulation to quantify lung heterogeneity with the Inspired Sinewave Test', "
          "IEEE EMBC: Table 2, Results, Discussion")

#: Table 2 as printed: factor -> output -> (rank, relationship, error % or None for "-").
#: Outputs: "vd" (VD), "elv" (the paper's VA column, i.e. the recovered ELV), "qp".
TABLE2 = {
    "vd": {"vd": (2, "L", 3), "elv": (7, "AM", None), "qp": (9, "M", None)},
    "va": {"vd": (3, "M", -2), "elv": (1, "L", -7), "qp": (4, "M", 4)},
    "vt": {"vd": (1, "NM", -3), "elv": (2, "NM", -5), "qp": (1, "AM", -4)},
    "ti": {"vd": (5, "NM", None), "elv": (9, "NM", None), "qp": (7, "NM", None)},
    "rr": {"vd": (8, "NM", None), "elv": (6, "M", None), "qp": (8, "AM", None)},
    "gamma": {"vd": (4, "NM", -4), "elv": (3, "NM", -2), "qp": (3, "NM", 1)},
    "shunt": {"vd": (6, "NM", None), "elv": (4, "M", -4), "qp": (5, "AM", 4)},
    "cardiac_output": {"vd": (5, "NM", 3), "elv": (5, "M", -3), "qp": (2, "L", 4)},
    "period": {"vd": (7, "AM", None), "elv": (8, "L", None), "qp": (6, "AM", None)},
}

#: Headline numbers of the text: key -> (value, where, what).
HEADLINE = {
    "va_slope_clean": (0.96, "Results, Fig. 2", "V_A regression slope without noise"),
    "va_slope_noise": (0.87, "Results, Fig. 2", "V_A regression slope with noise"),
    "qp_slope_clean": (0.70, "Results, Fig. 2", "Qp regression slope without noise"),
    "qp_slope_noise": (0.74, "Results, Fig. 2", "Qp regression slope with noise"),
    "r2": (1.0, "Results, Fig. 2", "R^2 of the regressions ('R^2 = 1')"),
    "error_pct": (-5.0, "Abstract, Results",
                  "IST error: 'underestimation of about 5 %', 'errors less than 5 %'"),
    "qp_bias_l_min": (-0.52, "Discussion", "IST Qp underestimates the true value by 0.52 L/min"),
    "elv_bias_l": (-0.2, "Discussion", "IST ELV underestimates V_A by only 0.2 L"),
    "emphysema_elv_ratio": (0.58, "Results, Fig. 3a", "emphysema ELV60/ELV180 (about 0.58)"),
    "embolism_qp_ratio": (5.8, "Results, Fig. 3b", "embolism Qp60/Qp180 (approximately 5.8)"),
    "anova_p": (1e-4, "Results, Fig. 3a-b", "groups differ, p < 0.0001 (one-way ANOVA)"),
    "pig_control_elv_ratio": (0.58, "Abstract", "pigs, control ELV60/ELV180 = 0.58"),
    "pig_injured_elv_ratio": (0.39, "Abstract", "pigs, injured ELV60/ELV180 = 0.39"),
    "pig_elv_p": (1e-4, "Abstract, Fig. 3c", "control vs injured ELV ratio, p < 0.0001"),
    "pig_qp_p": (0.05, "Results, Fig. 3d", "control vs injured Qp ratio not significant"),
}

#: Inconsistencies found in the source while typing it in.
NOTES = (
    "Table 2, VD column: rank 5 is printed twice (inhaled time and blood flow) and rank 9 "
    "never, so the printed VD ranks are not a permutation of 1-9.",
    "The abstract gives ELV60/ELV180 = 0.58 for the control pigs (0.39 injured), the Results "
    "give about 0.58 for simulated emphysema; the same number is attached to two different "
    "things.",
    "Table 2 labels the relationship of most inputs to VD as non-monotonic while the text "
    "says 'the input parameters of the simulation were linearly linked to the IST outputs'.",
    "The noise level of Fig. 2 ('Gaussian white noise was added') is not stated.",
)
