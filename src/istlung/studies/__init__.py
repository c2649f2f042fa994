"""Studies built from many simulate-and-analyse runs (docs/model.md §12).

Each study is a library function returning its tables as pandas DataFrames
(and writing CSV + Parquet + figures when given an output folder):

* :func:`~istlung.studies.morris.morris_study` - Morris screening (paper Table 2);
* :func:`~istlung.studies.regression.regression_study` - recovered vs input (Fig. 2);
* :func:`~istlung.studies.heterogeneity.heterogeneity_study` - populations (Fig. 3a-b);
* :func:`~istlung.studies.compare.compare_study` - recorded groups (Fig. 3c-d);
* :func:`~istlung.studies.reproduce.reproduce` - all of them and the HTML report.

Every study runs through :func:`istlung.runner.run_tasks`.
"""

from __future__ import annotations

__all__ = ["morris_study", "regression_study", "heterogeneity_study", "compare_study",
           "reproduce"]


def __getattr__(name: str):
    # lazy: importing istlung.studies stays cheap (the CLI imports it at start-up)
    mods = {"morris_study": "morris", "regression_study": "regression",
            "heterogeneity_study": "heterogeneity", "compare_study": "compare",
            "reproduce": "reproduce"}
    if name in mods:
        import importlib

        return getattr(importlib.import_module(f"istlung.studies.{mods[name]}"), name)
    raise AttributeError(f"module 'istlung.studies' has no attribute {name!r}")
