"""The readings of the paper's Table 1 (parameters/sets/table1_readings.py, analysis.table1)."""

from __future__ import annotations

import pandas as pd
import pytest

from istlung.analysis import table1
from istlung.parameters.sets import SUBJECTS
from istlung.parameters.sets.table1_readings import ROLES


@pytest.mark.parametrize("name", ["emphysema", "embolism"])
def test_every_reading_is_listed_once(name):
    rs = table1.readings(name)
    # 6 assignments of the three fraction rows x 2 shunt readings x 2 blood-flow readings
    assert len(rs) == 24
    assert len({r["label"] for r in rs}) == 24
    base = SUBJECTS[name]
    for r in rs:
        p = r["params"]
        rows = {tuple(p[k]) for k in ROLES}
        assert rows == {tuple(base[k]) for k in ROLES}  # a permutation of the rows
        qp = p["cardiac_output"] - p["shunt"]
        if r["flow_as"] == "pulmonary blood flow":
            assert qp == pytest.approx(base["cardiac_output"], rel=1e-12)
        else:
            assert p["cardiac_output"] == base["cardiac_output"]
        if r["shunt_as"] == "L/min":
            assert p["shunt"] == base["shunt"]
        else:
            assert p["shunt"] / p["cardiac_output"] == pytest.approx(base["shunt"], rel=1e-12)


def test_the_labelled_reading_is_the_built_in_subject():
    first = table1.readings("emphysema")[0]
    assert first["label"].startswith("rows as labelled; shunt in L/min; blood flow as cardiac")
    built_in = {k: v for k, v in SUBJECTS["emphysema"].items() if k != "source"}
    assert first["params"] == built_in


def test_swapping_tidal_and_volume_rows_lowers_the_emphysema_elv_ratio():
    # as labelled, the slow compartment (58 % of the volume) gets 6.5 % of the
    # ventilation; swapped, 58 % of the ventilation goes to a fifth of the volume, a
    # stronger ventilation/volume mismatch: the 60 s test sees relatively less lung
    rs = {r["label"]: r for r in table1.readings("emphysema")}
    labelled = table1.reading_ratios(
        rs["rows as labelled; shunt in L/min; blood flow as cardiac output"]["params"])
    swapped = table1.reading_ratios(rs["volume row as tidal, tidal row as volume; shunt in "
                                       "L/min; blood flow as cardiac output"]["params"])
    assert swapped["elv_ratio"] < labelled["elv_ratio"] - 0.1


def test_verdict_names_the_readings_that_reach_the_paper():
    rows = []
    for name, _ratio, paper in table1.PAPER_RATIOS:
        for k, value in enumerate((paper * 1.02, paper * 2.0)):
            rows.append(dict(subject=name, reading=f"reading {k}", tidal_row="volume",
                             volume_row="tidal", blood_flow_row="blood flow", value=value,
                             reaches=abs(value / paper - 1) <= table1.REACH, error=""))
    lines = table1.verdict(pd.DataFrame(rows))
    assert len(lines) == 2
    assert "1 reach it" in lines[0] and "reading 0" in lines[0]
    rows = [dict(r, reaches=False, value=r["value"] * 3) for r in rows]
    assert "none reaches" in table1.verdict(pd.DataFrame(rows))[1]
