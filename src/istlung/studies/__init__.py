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

#: Where each public name is defined (imported lazily: the CLI imports this at start-up).
_HOME = dict(morris_study="morris", regression_study="regression",
             heterogeneity_study="heterogeneity", compare_study="compare", reproduce="reproduce",
             RunOptions="engine", Study="engine", run_study="engine")
__all__ = list(_HOME)


def __getattr__(name: str):
    if name in _HOME:
        return getattr(importlib.import_module(f"istlung.studies.{_HOME[name]}"), name)
    raise AttributeError(f"module 'istlung.studies' has no attribute {name!r}")
