"""The readings of the paper's Table 1: every way its heterogeneous columns can be read.

Table 1 of Tran et al. leaves three things open, and :func:`readings` lists
every combination as the keyword arguments of a :class:`~istlung.Subject`:

* **which fraction row is which**: the three rows of fractions ("Tidal
  fraction", "Lung volume fraction", "Blood flow fraction") assigned to the
  model's tidal, volume and perfusion fractions in each of the 3! = 6 orders;
* **the shunt row** (0.015 and 0.74 "L/min"): read as L/min, or as a fraction
  of the cardiac output;
* **the "Blood flow" row** (5 and 3.7 L/min): read as the cardiac output
  (pulmonary blood flow = cardiac output - shunt) or as the pulmonary blood
  flow itself (cardiac output = blood flow + shunt).

:mod:`istlung.analysis.table1` simulates and analyses each of them.
"""

from __future__ import annotations

import itertools

from istlung.parameters.sets import SUBJECTS

ROLES = ("tidal_fraction", "volume_fraction", "perfusion_fraction")
ROW_NAMES = {"tidal_fraction": "tidal", "volume_fraction": "volume",
             "perfusion_fraction": "blood flow"}


def readings(name: str) -> list[dict]:
    """Every reading of the Table 1 column ``name`` as Subject keyword arguments.

    Parameters
    ----------
    name : {"emphysema", "embolism"}
        A heterogeneous column of Table 1.

    Returns
    -------
    list of dict
        ``label`` (str), ``rows`` (the table row read as each model fraction),
        ``shunt_as`` ("L/min" or "fraction of cardiac output"), ``flow_as``
        ("cardiac output" or "pulmonary blood flow") and ``params`` (the
        Subject's keyword arguments).
    """
    base = SUBJECTS[name]
    rows = {role: tuple(base[role]) for role in ROLES}
    out = []
    for order in itertools.permutations(ROLES):
        fractions = {role: rows[src] for role, src in zip(ROLES, order, strict=True)}
        for shunt_as, flow_as in itertools.product(("L/min", "fraction of cardiac output"),
                                                   ("cardiac output", "pulmonary blood flow")):
            flow = float(base["cardiac_output"])
            shunt = float(base["shunt"])
            if flow_as == "cardiac output":
                co = flow
                shunt_l_min = shunt * co if shunt_as != "L/min" else shunt
            else:  # the row is Qp: cardiac output = Qp + shunt
                if shunt_as == "L/min":
                    co = flow + shunt
                    shunt_l_min = shunt
                else:  # shunt = s * CO and CO - shunt = Qp
                    co = flow / (1.0 - shunt)
                    shunt_l_min = shunt * co
            params = {k: v for k, v in base.items() if k not in ROLES + ("source",)}
            params.update(fractions, cardiac_output=co, shunt=shunt_l_min)
            mapping = ", ".join(f"{ROW_NAMES[src]} row as {ROW_NAMES[role]}"
                                for role, src in zip(ROLES, order, strict=True)
                                if role != src)
            label = (mapping or "rows as labelled") + f"; shunt in {shunt_as}; blood flow " \
                f"as {flow_as}"
            out.append(dict(label=label, rows={ROW_NAMES[r]: ROW_NAMES[s]
                                               for r, s in zip(ROLES, order, strict=True)},
                            shunt_as=shunt_as, flow_as=flow_as, params=params))
    return out
