"""Studies built from many simulate-and-analyse runs (docs/studies.md).

Each study is a library function returning its tables as pandas DataFrames
(and writing CSV + Parquet + figures when given an output folder): Morris
screening (paper Table 2), recovered against input (Fig. 2), heterogeneity of
populations (Fig. 3a-b), recorded groups (Fig. 3c-d) and :func:`reproduce`
(all of them and the HTML report). Each is a :class:`~istlung.studies.engine.Study`
run by :func:`~istlung.studies.engine.run_study` with the caller's
:class:`~istlung.studies.engine.RunOptions`.
"""

from __future__ import annotations

import importlib

__all__ = ["morris_study", "regression_study", "heterogeneity_study", "compare_study",
           "reproduce", "RunOptions", "Study", "run_study"]


def __getattr__(name: str):
    # lazy: importing istlung.studies stays cheap (the CLI imports it at start-up)
    mods = {"morris_study": "morris", "regression_study": "regression",
            "heterogeneity_study": "heterogeneity", "compare_study": "compare",
            "reproduce": "reproduce", "RunOptions": "engine", "Study": "engine",
            "run_study": "engine"}
    if name in mods:
        return getattr(importlib.import_module(f"istlung.studies.{mods[name]}"), name)
    raise AttributeError(f"module 'istlung.studies' has no attribute {name!r}")
