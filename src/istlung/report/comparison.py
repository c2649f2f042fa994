"""The reproduction against the paper: its published values beside ours, with verdicts.

The tables of :func:`~istlung.studies.reproduce.reproduce` that compare with
:mod:`istlung.report.paper`: the headline comparison, the Morris ranks and
classes, and how far the investigated choices move each headline number.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.stats import spearmanr

from istlung.report.paper import HEADLINE, TABLE2

#: Agreement with a headline value of the paper: key -> (tolerance, relative or absolute).
TOLERANCES = {"va_slope_clean": (0.05, False), "va_slope_noise": (0.05, False),
              "qp_slope_clean": (0.05, False), "qp_slope_noise": (0.05, False),
              "qp_bias_l_min": (0.2, False), "elv_bias_l": (0.1, False),
              "emphysema_elv_ratio": (0.15, True), "embolism_qp_ratio": (0.15, True)}


def _verdict(ok: bool) -> str:
    return "agrees" if ok else "differs"


def _close(key: str, value: float) -> bool:
    """``value`` within :data:`TOLERANCES` of the paper's headline ``key``."""
    tol, rel = TOLERANCES[key]
    paper = HEADLINE[key][0]
    return (abs(value / paper - 1.0) if rel else abs(value - paper)) <= tol


def morris_comparison(table: pd.DataFrame) -> pd.DataFrame:
    """Paper's Table 2 rank and class beside ours, per factor and output (in its order)."""
    by = table.set_index(["output", "factor"])
    rows = []
    for f, paper in TABLE2.items():
        for o, (pr, pc, pe) in paper.items():
            r = by.loc[(o, f)]
            rows.append(dict(factor=f, output=o, paper_rank=pr, ours_rank=int(r["rank"]),
                             paper_class=pc, ours_class=r["relationship"],
                             paper_error_pct=np.nan if pe is None else float(pe),
                             ours_mean_error_pct=float(r["mean_error_pct"]),
                             rank_agrees=pr == int(r["rank"]),
                             class_agrees=pc == r["relationship"]))
    return pd.DataFrame(rows)


def headline_comparison(morris, regression, het, compare, inv) -> pd.DataFrame:
    """The report's headline table: paper value, ours, verdict and a note."""
    rows = []

    def add(section, key, ours, ok, note="", paper=None, quantity=None):
        val, where, what = HEADLINE[key] if key else (paper, "", quantity)
        rows.append(dict(section=section, quantity=quantity or what, paper=val,
                         paper_source=where, ours=ours, verdict=ok if isinstance(ok, str)
                         else _verdict(ok), note=note))

    mc = morris_comparison(morris.table)
    for o, label in (("vd", "VD"), ("elv", "ELV (paper: VA)"), ("qp", "Qp")):
        sub = mc[mc["output"] == o]
        rho = float(spearmanr(sub["paper_rank"], sub["ours_rank"]).statistic)
        top_p = sub.loc[sub["paper_rank"] == 1, "factor"].tolist()
        top_o = sub.loc[sub["ours_rank"] == 1, "factor"].iloc[0]
        rows.append(dict(section="Morris (Table 2)", quantity=f"{label}: most influential factor",
                         paper=", ".join(top_p), paper_source="Table 2", ours=top_o,
                         verdict=_verdict(top_o in top_p),
                         note=f"{int(sub['rank_agrees'].sum())}/9 ranks and "
                              f"{int(sub['class_agrees'].sum())}/9 classes identical; "
                              f"Spearman rank correlation {rho:.2f}"))
    f = regression.fits.set_index(["quantity", "condition"])
    conds = regression.summary["conditions"]
    noise_note = (f"our noise: SD {regression.summary['noise_f']:g} on the N2O fraction "
                  "(the paper does not state its level)")
    for key, q, c in (("va_slope_clean", "VA", conds[0]), ("va_slope_noise", "VA", conds[1]),
                      ("qp_slope_clean", "Qp", conds[0]), ("qp_slope_noise", "Qp", conds[1])):
        s = float(f.loc[(q, c), "slope"])
        add("Regression (Fig. 2)", key, s, _close(key, s),
            noise_note if "noise" in key else f"{regression.summary['samples']} subjects, 180 s")
    r2 = float(f.loc[("VA", conds[0]), "r2"])
    r2_all = ", ".join(f"{q} {float(f.loc[(q, conds[0]), 'r2']):.3f}" for q in ("VD", "VA", "Qp"))
    add("Regression (Fig. 2)", "r2", r2, r2 >= 0.98, f"R² without noise: {r2_all}")
    me = morris.summary["mean_error_pct"]
    worst = max(me.values(), key=abs)
    add("Accuracy", "error_pct", worst, abs(worst) <= 5.0,
        "mean error % over the Morris runs: " + ", ".join(f"{k.upper()} {v:+.1f} %"
                                                           for k, v in me.items())
        + ("; ours overestimates on average" if worst > 0 else "")
        + "; mean |error|: " + ", ".join(f"{k.upper()} {v:.1f} %" for k, v in
                                         morris.summary["mean_abs_error_pct"].items()))
    qb = morris.summary["qp_bias_l_min"]
    add("Accuracy", "qp_bias_l_min", qb, _close("qp_bias_l_min", qb),
        "mean recovered - true Qp over the Morris runs [L/min]")
    eb = morris.summary["elv_bias_l"]
    add("Accuracy", "elv_bias_l", eb, _close("elv_bias_l", eb),
        "mean recovered ELV - V̄_A over the Morris runs [L]")
    g = het.groups.set_index(["ratio", "group"])
    emph = float(g.loc[("elv_ratio", "emphysema"), "mean"])
    emb = float(g.loc[("qp_ratio", "embolism"), "mean"])
    base = inv[inv["variant"] == "baseline"].iloc[0]
    add("Heterogeneity (Fig. 3a-b)", "emphysema_elv_ratio", emph,
        _close("emphysema_elv_ratio", emph),
        f"population mean (n = {int(g.loc[('elv_ratio', 'emphysema'), 'n'])}); nominal "
        f"subject {base['emphysema_elv_ratio']:.3f}")
    add("Heterogeneity (Fig. 3a-b)", "embolism_qp_ratio", emb,
        _close("embolism_qp_ratio", emb),
        f"population mean (n = {int(g.loc[('qp_ratio', 'embolism'), 'n'])}); nominal "
        f"subject {base['embolism_qp_ratio']:.3f}")
    a = het.anova.set_index("ratio")
    pmax = float(max(a.loc["elv_ratio", "p_value"], a.loc["qp_ratio", "p_value"]))
    add("Heterogeneity (Fig. 3a-b)", "anova_p", pmax, pmax < 1e-4,
        f"one-way ANOVA p: ELV ratio {a.loc['elv_ratio', 'p_value']:.2g}, Qp ratio "
        f"{a.loc['qp_ratio', 'p_value']:.2g}")
    t = compare.tests.set_index("ratio")
    syn = "SYNTHETIC pigs (examples/compare), not the paper's animals: not a reproduction"
    add("Animals (Fig. 3c-d)", "pig_control_elv_ratio", float(t.loc["elv_ratio", "mean_a"]),
        "not comparable", syn)
    add("Animals (Fig. 3c-d)", "pig_injured_elv_ratio", float(t.loc["elv_ratio", "mean_b"]),
        "not comparable", syn)
    add("Animals (Fig. 3c-d)", "pig_elv_p", float(t.loc["elv_ratio", "p_value"]),
        "not comparable", f"{t.loc['elv_ratio', 'test']} t-test; " + syn)
    add("Animals (Fig. 3c-d)", "pig_qp_p", float(t.loc["qp_ratio", "p_value"]),
        "not comparable", f"{t.loc['qp_ratio', 'test']} t-test; " + syn)
    return pd.DataFrame(rows)


#: Investigation metrics compared with the paper: column, headline key.
REACH = (("va_slope", "va_slope_clean"), ("qp_slope", "qp_slope_clean"),
         ("qp_bias_l_min", "qp_bias_l_min"), ("elv_bias_l", "elv_bias_l"),
         ("emphysema_elv_ratio", "emphysema_elv_ratio"),
         ("embolism_qp_ratio", "embolism_qp_ratio"))


def investigation_reach(inv: pd.DataFrame) -> pd.DataFrame:
    """How close each investigated choice brings a headline number to the paper's.

    Returns
    -------
    DataFrame
        Per metric: paper value, baseline, min and max over the variants, the
        variant closest to the paper, its value, and whether any variant lies
        within the verdict tolerance (``reaches_paper``).
    """
    rows = []
    avail = inv[inv["available"].astype(bool)]
    for col, key in REACH:
        paper = HEADLINE[key][0]
        tol, rel = TOLERANCES[key]
        vals = avail[["variant", col]].dropna()
        base = inv.loc[inv["variant"] == "baseline", col]
        row = dict(metric=col, paper=paper,
                   baseline=float(base.iloc[0]) if len(base) else np.nan)
        if len(vals):
            x = vals[col].to_numpy(float)
            dist = np.abs(x / paper - 1.0) if rel else np.abs(x - paper)
            k = int(np.argmin(dist))
            row.update(min=float(x.min()), max=float(x.max()),
                       closest_variant=str(vals["variant"].iloc[k]), closest=float(x[k]),
                       reaches_paper=bool(dist[k] <= tol))
        rows.append(row)
    return pd.DataFrame(rows)
