"""Readings of the paper's Table 1: which ones give its heterogeneity ratios?

The paper reports ELV60/ELV180 of about 0.58 for its emphysema subject and
Qp60/Qp180 of about 5.8 for its pulmonary-embolism subject; the built-in
subjects, read from its Table 1 the natural way, give 0.8-0.96 and 1.0-1.1.
Table 1 leaves three things open; every combination of them is a reading
(:func:`~istlung.parameters.sets.table1_readings.readings`). Each reading is
simulated at 60 s and 180 s (540 s, the default protocol) and analysed with
the paper's method (tidal, constant mixed-venous level, discard 180 s, window
360 s), and the two ratios are compared with the paper's. A reading that is
not a valid subject (e.g. a shunt of 74 % of a cardiac output leaving less
pulmonary flow than the model allows) is listed with its reason.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from istlung.analysis.api import analyse
from istlung.analysis.simulated import DISCARD, WINDOW
from istlung.errors import IstlungError
from istlung.model import simulate
from istlung.parameters import Protocol, Subject
from istlung.parameters.sets.table1_readings import readings

#: The ratios the paper reports: (subject, ratio, value).
PAPER_RATIOS = (("emphysema", "elv_ratio", 0.58), ("embolism", "qp_ratio", 5.8))

#: A reading reaches the paper's ratio when it lies within this relative distance.
REACH = 0.10


def reading_ratios(params: dict, method: str = "tidal", recirculation: str = "none",
                   name: str = "reading") -> dict:
    """ELV60/ELV180 and Qp60/Qp180 of one reading (Subject keyword arguments).

    Parameters
    ----------
    params : dict
        Subject keyword arguments (one of :func:`readings`' ``params``).
    method : {"tidal", "sinusoid", "model"}
        Analysis method (the paper's: tidal).
    recirculation : {"none", "standard"}
        Mixed-venous model of the classic methods (the paper's: none).
    name : str
        Name of the subject.

    Returns
    -------
    dict
        ``elv_ratio``, ``qp_ratio`` [-].

    Raises
    ------
    IstlungError
        The reading is not a valid subject, or an analysis fails.
    """
    subject = Subject(**params, name=name)
    extra = {"recirculation": recirculation} if method != "model" else {}
    res = {p: analyse(simulate(subject, Protocol(period=p), truth=False), period=p,
                      method=method, discard=DISCARD, window=WINDOW, delay=0.0,
                      response_time=0.0, flow_correction="none", strict=False, **extra)
           for p in (60.0, 180.0)}
    return {"elv_ratio": res[60.0].elv / res[180.0].elv,
            "qp_ratio": res[60.0].qp / res[180.0].qp}


def investigate_table1(method: str = "tidal", recirculation: str = "none") -> pd.DataFrame:
    """Simulate and analyse every reading of Table 1 and compare with the paper.

    Parameters
    ----------
    method : {"tidal", "sinusoid", "model"}
        Analysis method (the paper's: tidal).
    recirculation : {"none", "standard"}
        Mixed-venous model of the classic methods (the paper's: none).

    Returns
    -------
    DataFrame
        One row per subject and reading: ``subject``, ``reading``,
        ``tidal_row``, ``volume_row``, ``blood_flow_row`` (the table row read
        as each model fraction), ``shunt_as``, ``flow_as``, ``cardiac_output``
        and ``shunt`` [L/min], ``elv_ratio``, ``qp_ratio`` (ELV60/ELV180 and
        Qp60/Qp180), ``paper_ratio`` (the ratio the paper reports for the
        subject), ``paper_value``, ``value`` (this reading's), ``reaches``
        (within :data:`REACH` of the paper's) and ``error`` (why a reading
        could not be run, else empty).
    """
    out = []
    for name, ratio_name, paper in PAPER_RATIOS:
        for r in readings(name):
            row = dict(subject=name, reading=r["label"], tidal_row=r["rows"]["tidal"],
                       volume_row=r["rows"]["volume"], blood_flow_row=r["rows"]["blood flow"],
                       shunt_as=r["shunt_as"], flow_as=r["flow_as"],
                       cardiac_output=r["params"]["cardiac_output"],
                       shunt=r["params"]["shunt"], paper_ratio=ratio_name, paper_value=paper,
                       elv_ratio=math.nan, qp_ratio=math.nan, value=math.nan, reaches=False,
                       error="")
            try:
                row.update(reading_ratios(r["params"], method, recirculation,
                                          f"{name} ({r['label']})"))
            except IstlungError as exc:
                row["error"] = str(exc)
                out.append(row)
                continue
            row["value"] = row[ratio_name]
            row["reaches"] = bool(abs(row["value"] / paper - 1.0) <= REACH)
            out.append(row)
    return pd.DataFrame(out)


def verdict(table: pd.DataFrame) -> list[str]:
    """The investigation in plain words: per paper ratio, which readings reach it.

    Parameters
    ----------
    table : DataFrame
        :func:`investigate_table1`'s result.

    Returns
    -------
    list of str
        One sentence per ratio the paper reports.
    """
    lines = []
    for name, ratio_name, paper in PAPER_RATIOS:
        sub = table[table["subject"] == name]
        ran = sub[sub["error"] == ""]
        label = "ELV60/ELV180" if ratio_name == "elv_ratio" else "Qp60/Qp180"
        if ran.empty:
            lines.append(f"{name}: no reading of Table 1 could be simulated.")
            continue
        best = ran.iloc[int(np.argmin(np.abs(ran["value"].to_numpy() / paper - 1.0)))]
        hits = ran[ran["reaches"]]
        head = (f"{name}, {label} (paper {paper:g}): {len(ran)} of {len(sub)} readings "
                f"simulated, values {ran['value'].min():.3g}-{ran['value'].max():.3g}; ")
        if hits.empty:
            lines.append(head + f"none reaches {paper:g} within {100 * REACH:g} % (closest "
                         f"{best['value']:.3g}: {best['reading']}).")
            continue
        groups = []
        for (tr, vr, br), g in hits.groupby(["tidal_row", "volume_row", "blood_flow_row"],
                                            sort=False):
            groups.append(f"the {tr} row as tidal, the {vr} row as volume and the {br} row "
                          f"as blood-flow fractions ({g['value'].min():.3g}-"
                          f"{g['value'].max():.3g}, whatever the shunt and blood-flow "
                          "readings)" if len(g) == 4 else
                          f"{'; '.join(g['reading'])} ({g['value'].min():.3g}-"
                          f"{g['value'].max():.3g})")
        lines.append(head + f"{len(hits)} reach it within {100 * REACH:g} %: "
                     + "; ".join(groups) + ".")
    return lines
