"""Studies built from many simulate-and-analyse runs (docs/model.md §12).

Each study is a library function returning its tables as pandas DataFrames
(and writing CSV + Parquet + figures when given an output folder):

* :func:`~istlung.studies.morris.morris_study` - Morris screening (paper Table 2);
* :func:`~istlung.studies.regression.regression_study` - recovered vs input (Fig. 2);
* :func:`~istlung.studies.heterogeneity.heterogeneity_study` - populations (Fig. 3a-b);
* :func:`~istlung.studies.compare.compare_study` - recorded groups (Fig. 3c-d);
* :func:`~istlung.studies.reproduce.reproduce` - all of them and the HTML report.

Each describes its runs and tables as a :class:`~istlung.studies.engine.Study`
and runs it with :func:`~istlung.studies.engine.run_study` and the caller's
:class:`~istlung.studies.engine.RunOptions` (folder, resume, workers, chunks);
every run goes through :func:`istlung.runner.run_tasks`.
"""

from __future__ import annotations

__all__ = ["morris_study", "regression_study", "heterogeneity_study", "compare_study",
           "reproduce", "RunOptions", "Study", "run_study"]


def __getattr__(name: str):
    # lazy: importing istlung.studies stays cheap (the CLI imports it at start-up)
    mods = {"morris_study": "morris", "regression_study": "regression",
            "heterogeneity_study": "heterogeneity", "compare_study": "compare",
            "reproduce": "reproduce", "RunOptions": "engine", "Study": "engine",
            "run_study": "engine"}
    if name in mods:
        import importlib

        return getattr(importlib.import_module(f"istlung.studies.{mods[name]}"), name)
    raise AttributeError(f"module 'istlung.studies' has no attribute {name!r}")
