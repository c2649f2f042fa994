"""A self-contained HTML report: inline CSS, figures as base64 PNG, no scripts, no URLs."""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path

import numpy as np

from istlung.report.paper import NOTES, SOURCE

FIGURES = (
    ("morris/morris_mu_sigma.png", "Morris μ*–σ plot (Table 2 equivalent), tidal method."),
    ("regression/regression.png", "Fig. 2 equivalent: recovered against input, with and "
                                  "without noise."),
    ("heterogeneity/heterogeneity.png", "Fig. 3a–b equivalent: heterogeneity ratios of the "
                                        "three virtual populations."),
    ("compare/compare.png", "Fig. 3c–d equivalent on the SYNTHETIC pig dataset (not the "
                            "paper's animals)."),
)

CSS = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1150px; color: #222; line-height: 1.4; padding: 0 1em; }
h1 { font-size: 1.7em; border-bottom: 2px solid #345; padding-bottom: .2em; }
h2 { font-size: 1.3em; margin-top: 1.8em; color: #234; border-bottom: 1px solid #ccd; }
table { border-collapse: collapse; margin: .6em 0 1.2em; font-size: .86em; }
th, td { border: 1px solid #ccd; padding: .25em .55em; text-align: right; }
th { background: #eef1f6; }
td.l, th.l { text-align: left; }
tr.differs td { background: #fdecea; }
tr.agrees td { background: #eaf6ec; }
tr.nc td { background: #f4f4f4; }
.verdict-differs { color: #a12; font-weight: bold; }
.verdict-agrees { color: #175; font-weight: bold; }
figure { margin: 1em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: .85em; color: #555; }
.box { background: #f6f8fb; border: 1px solid #dde; padding: .6em 1em; }
code { background: #f0f0f0; padding: 0 .2em; }
"""


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        x = float(v)
        if not math.isfinite(x):
            return "–"
        if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e5):
            return f"{x:.2e}"
        if x == 0:
            return "0"
        if abs(x) >= 1:
            return f"{x:.{digits + 1}g}"
        return f"{x:.{digits}f}".rstrip("0").rstrip(".")
    return html.escape(str(v))


def _table(df, columns=None, *, left=(), row_class=None, headers=None) -> str:
    cols = list(columns or df.columns)
    heads = headers or {}
    out = ["<table><thead><tr>"]
    for c in cols:
        cls = ' class="l"' if c in left else ""
        out.append(f"<th{cls}>{html.escape(str(heads.get(c, c)))}</th>")
    out.append("</tr></thead><tbody>")
    for _, r in df.iterrows():
        rc = row_class(r) if row_class else ""
        out.append(f'<tr class="{rc}">' if rc else "<tr>")
        for c in cols:
            cls = ' class="l"' if c in left else ""
            out.append(f"<td{cls}>{_fmt(r[c])}</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _img(path: Path, caption: str) -> str:
    if not path.is_file():
        return f"<p><em>figure {html.escape(path.name)} missing</em></p>"
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _verdict_class(r) -> str:
    v = str(r.get("verdict", ""))
    return {"agrees": "agrees", "differs": "differs"}.get(v, "nc")


def render_report(result, figures_from) -> str:
    """HTML text of the reproduction report.

    Parameters
    ----------
    result : ReproduceResult
        From :func:`istlung.studies.reproduce.reproduce`.
    figures_from : path-like
        Folder holding the studies' sub-folders with their PNG figures.

    Returns
    -------
    str
        A complete HTML document with no external resources.
    """
    figs = Path(figures_from)
    prov = result.provenance
    st = result.studies
    comp = result.comparison
    n_diff = int((comp["verdict"] == "differs").sum())
    n_agree = int((comp["verdict"] == "agrees").sum())
    quick_note = ("<b>QUICK run (small sizes): numbers are indicative only.</b><br>"
                  if prov.get("quick") else "")
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<title>istlung: reproduction of the tidal-lung IST paper</title>",
        f"<style>{CSS}</style></head><body>",
        "<h1>Reproduction report: tidal lung simulation and the Inspired Sinewave Test</h1>",
        f"<p class='box'>Paper: {html.escape(SOURCE)}.<br>"
        f"{quick_note}"
        f"Of the {n_agree + n_diff} headline values that can be compared, <b>{n_agree} agree"
        f"</b> and <b>{n_diff} differ</b> from the paper (criteria in the notes column); the "
        "animal results are not comparable because our pig data are synthetic.</p>",
        "<h2>Headline comparison</h2>",
        _table(comp, ["section", "quantity", "paper", "paper_source", "ours", "verdict", "note"],
               left=("section", "quantity", "paper_source", "verdict", "note"),
               row_class=_verdict_class,
               headers={"paper_source": "where in the paper"}),
        "<p>Verdict criteria: slopes within ±0.05; R² ≥ 0.98; mean errors within ±5 %; Qp "
        "bias within ±0.2 L/min of the paper's −0.52 L/min; ELV bias within ±0.1 L of "
        "−0.2 L; heterogeneity ratios within ±15 % (relative); ANOVA p &lt; 0.0001.</p>",
        _differences(result),
        "<h2>Provenance</h2>",
        _provenance(prov),
        "<h2>Morris sensitivity analysis (Table 2)</h2>",
        f"<p>{st['morris'].summary['trajectories']} trajectories × 10 runs, 4 levels, "
        f"tidal method; {st['morris'].summary['n_failed']} failed runs "
        f"({_fmt_counts(st['morris'].summary['failures_by_kind'])}); "
        f"{st['morris'].summary['trajectories_dropped']} trajectories dropped "
        "(a trajectory with any failed run is dropped as a whole).</p>",
        _morris_wide(result.morris_comparison, result.labels),
        _img(figs / FIGURES[0][0], FIGURES[0][1]),
        "<h2>Regression (Fig. 2)</h2>",
        f"<p>{st['regression'].summary['samples']} subjects drawn uniformly from the Morris "
        f"ranges, period 180 s; noise SD {st['regression'].summary['noise_f']:g} on the N2O "
        f"fraction; {st['regression'].summary['n_failed']} failed runs.</p>",
        _table(st["regression"].fits, ["quantity", "condition", "unit", "n", "n_failed",
                                        "slope", "intercept", "r2", "bias",
                                        "mean_error_pct"],
               left=("quantity", "condition", "unit")),
        _img(figs / FIGURES[1][0], FIGURES[1][1]),
        "<h2>Heterogeneity populations (Fig. 3a–b)</h2>",
        f"<p>{st['heterogeneity'].summary['per_group']} subjects per group, jitter "
        f"{st['heterogeneity'].summary['jitter']:g} (rule: "
        f"{html.escape(st['heterogeneity'].summary['rule'])}); "
        f"{st['heterogeneity'].summary['redraws_total']} redraws of invalid combinations, "
        f"{st['heterogeneity'].summary['n_subjects_failed']} subjects without ratios.</p>",
        _table(st["heterogeneity"].groups, ["label", "group", "n", "mean", "sd", "median",
                                             "min", "max"], left=("label", "group")),
        _table(st["heterogeneity"].anova, ["label", "F", "p_value", "df_between", "df_within",
                                            "n"], left=("label",)),
        _table(st["heterogeneity"].tukey, ["label", "group_a", "group_b", "mean_difference",
                                            "p_value", "ci_low", "ci_high"],
               left=("label", "group_a", "group_b")),
        _img(figs / FIGURES[2][0], FIGURES[2][1]),
        "<h2>Group comparison on the synthetic pig dataset (Fig. 3c–d)</h2>",
        "<p><b>SYNTHETIC data</b>: five simulated 28 kg pigs, control (near-homogeneous lung) "
        "and injured (lavage-like heterogeneous lung), made by "
        "<code>istlung.datasets</code> (the files of "
        "<code>examples/compare</code>). They show that the command works; they are not the "
        f"paper's animals. Design: {html.escape(st['compare'].summary['design'])}.</p>",
        _table(st["compare"].tests, ["label", "test", "group_a", "group_b", "n_a", "n_b",
                                      "mean_a", "mean_b", "statistic", "p_value", "df"],
               left=("label", "test", "group_a", "group_b")),
        _img(figs / FIGURES[3][0], FIGURES[3][1]),
        "<h2>Investigation: which unstated choices move the result</h2>",
        "<p>The same sampled subjects at 180 s (noise-free unless stated) and the nominal "
        "emphysema and embolism subjects at 60 and 180 s, analysed under each variant. "
        "Paper: VA slope 0.96, Qp slope 0.70, Qp bias −0.52 L/min, emphysema ELV60/ELV180 "
        "≈ 0.58, embolism Qp60/Qp180 ≈ 5.8.</p>",
        _table(result.investigation, ["variant", "available", "n", "n_failed", "vd_error_pct",
                                      "elv_error_pct", "qp_error_pct", "elv_bias_l",
                                      "qp_bias_l_min", "va_slope", "qp_slope",
                                      "emphysema_elv_ratio", "embolism_qp_ratio", "note"],
               left=("variant", "note")),
        *_table1_section(result),
        "<h2>Notes on the paper's source</h2><ul>",
        *(f"<li>{html.escape(n)}</li>" for n in NOTES),
        "</ul>",
        "</body></html>",
    ]
    return "\n".join(parts)


def _table1_section(result) -> list[str]:
    """The readings of Table 1 and, in words, which reach the paper's ratios."""
    readings = getattr(result, "table1", None)
    if readings is None or readings.empty:
        return []
    return [
        "<h2>Readings of Table 1: can its ratios be reached?</h2>",
        "<p>Every reading the table leaves open, simulated at 60 and 180 s and analysed "
        "with the paper's method (tidal, constant mixed-venous level): the three fraction "
        "rows assigned to the tidal, volume and blood-flow fractions in each of the 6 "
        "orders, the shunt row as L/min or as a fraction of cardiac output, and the "
        "“Blood flow” row as cardiac output or as pulmonary blood flow. A reading reaches "
        f"the paper when its ratio lies within {100 * result.table1_reach:g} % of the "
        "paper's.</p><ul>",
        *(f"<li>{html.escape(line)}</li>" for line in result.table1_verdict),
        "</ul>",
        _table(readings, ["subject", "reading", "cardiac_output", "shunt", "elv_ratio",
                          "qp_ratio", "paper_value", "reaches", "error"],
               left=("subject", "reading", "error")),
    ]


def _fmt_counts(d: dict) -> str:
    return ", ".join(f"{k}: {v}" for k, v in d.items()) if d else "none"


def _differences(result) -> str:
    comp = result.comparison
    diff = comp[comp["verdict"] == "differs"]
    if diff.empty:
        return "<p>Every comparable headline value agrees with the paper.</p>"
    items = []
    for _, r in diff.iterrows():
        items.append(f"<li><b>{html.escape(str(r['quantity']))}</b>: paper "
                     f"{_fmt(r['paper'])}, ours {_fmt(r['ours'])}. "
                     f"{html.escape(str(r['note']))}</li>")
    reach = result.reach
    hint = ""
    if len(reach):
        hit = reach[reach["reaches_paper"].fillna(False).astype(bool)]
        miss = reach[~reach["reaches_paper"].fillna(False).astype(bool)]
        hint = ("<p>Can an unstated choice explain a difference? Over the investigated "
                "variants (table below), "
                + (("these numbers come within tolerance of the paper's under some variant: "
                    + ", ".join(f"{html.escape(r.metric)} ({html.escape(r.closest_variant)}: "
                                f"{_fmt(r.closest)})" for r in hit.itertuples()) + "; ")
                   if len(hit) else "")
                + (("these do not under any variant: "
                    + ", ".join(f"{html.escape(r.metric)} (range {_fmt(r.min)} to "
                                f"{_fmt(r.max)}, paper {_fmt(r.paper)})"
                                for r in miss.itertuples()) + ". ") if len(miss) else ". ")
                + "Our forward model follows docs/model.md, which states the choices the paper "
                "leaves open; it is not the paper's Simulink implementation.</p>"
                + _table(reach, ["metric", "paper", "baseline", "min", "max",
                                 "closest_variant", "closest", "reaches_paper"],
                         left=("metric", "closest_variant")))
    return ("<h2>Where our numbers differ from the paper's</h2><ul>" + "".join(items)
            + "</ul>" + hint)


def _provenance(prov: dict) -> str:
    rows = []
    keys = ("istlung", "numpy", "scipy", "SALib", "python", "platform", "date", "started",
            "run_time_s", "seed", "example_seed", "quick", "sizes", "method",
            "regression_noise_f", "heterogeneity_jitter", "window", "n_workers", "failures",
            "timings_s")
    for k in keys:
        if k not in prov:
            continue
        v = prov[k]
        if isinstance(v, dict):
            v = ", ".join(f"{a}: {_fmt(b) if not isinstance(b, str) else b}"
                          for a, b in v.items())
        elif isinstance(v, float):
            v = f"{v:.1f}" if k.endswith("_s") else _fmt(v)
        rows.append(f"<tr><th class='l'>{html.escape(k)}</th><td class='l'>"
                    f"{html.escape(str(v))}</td></tr>")
    return "<table>" + "".join(rows) + "</table>"


def _morris_wide(mc, labels: dict) -> str:
    factor_labels, output_labels = labels["factors"], labels["outputs"]
    by = mc.set_index(["factor", "output"])
    head = ["<table><thead><tr><th class='l' rowspan='2'>factor</th>"]
    for o in output_labels:
        head.append(f"<th colspan='5'>{output_labels[o]}</th>")
    head.append("</tr><tr>")
    for _ in output_labels:
        head.append("<th>rank paper</th><th>rank ours</th><th>class paper</th>"
                    "<th>class ours</th><th>error % paper / ours</th>")
    head.append("</tr></thead><tbody>")
    body = []
    for f in factor_labels:
        cells = [f"<td class='l'>{html.escape(factor_labels[f])}</td>"]
        for o in output_labels:
            r = by.loc[(f, o)]
            rs = "" if r["rank_agrees"] else " style='background:#fdecea'"
            cs = "" if r["class_agrees"] else " style='background:#fdecea'"
            cells.append(f"<td>{int(r['paper_rank'])}</td><td{rs}>{int(r['ours_rank'])}</td>"
                         f"<td>{html.escape(r['paper_class'])}</td>"
                         f"<td{cs}>{html.escape(str(r['ours_class']))}</td>"
                         f"<td>{_fmt(r['paper_error_pct'], 2)} / "
                         f"{_fmt(r['ours_mean_error_pct'], 2)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return ("".join(head) + "".join(body) + "</tbody></table><p>Rank: 1 = most influential "
            "(by μ*). Class by σ/μ*: L &lt; 0.1 ≤ M &lt; 0.5 ≤ AM &lt; 1 ≤ NM. Shaded: differs "
            "from the paper. Error %: the paper's column as printed ('–' = negligible), ours "
            "is the mean error of that output at the points reached by moving the factor.</p>")


def write_report(result, path, figures_from) -> None:
    """Write :func:`render_report` to ``path`` (UTF-8)."""
    Path(path).write_text(render_report(result, figures_from), encoding="utf-8")
