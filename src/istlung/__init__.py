"""istlung: tidal lung simulation and Inspired Sinewave Test analysis.

The public API is imported lazily (PEP 562) so that the command line starts
quickly; ``import istlung`` then ``istlung.simulate`` works as usual.
"""

from __future__ import annotations

import importlib

from istlung import io as _io  # noqa: F401  (light; registers Recording's writers)
from istlung._version import __version__
from istlung.errors import IstlungError

_EXPORTS = {
    "Body": "istlung.parameters",
    "Subject": "istlung.parameters",
    "Protocol": "istlung.parameters",
    "load_subject": "istlung.parameters",
    "standard_body": "istlung.parameters",
    "Recording": "istlung.recording",
    "Truth": "istlung.recording",
    "simulate": "istlung.model",
    "simulate_many": "istlung.model",
    "simulate_driven": "istlung.model",
    "read_recording": "istlung.io",
    "write_recording": "istlung.io",
    "analyse": "istlung.analysis.api",
    "analyze": "istlung.analysis.api",
    "analyse_periods": "istlung.analysis.api",
    "estimate_period": "istlung.analysis.period",
    "PeriodEstimate": "istlung.analysis.period",
    "ISTResult": "istlung.analysis.result",
    "run_ist": "istlung.analysis.ist",
    "fit_lung": "istlung.analysis.fit_lung",
    "LungFit": "istlung.analysis.fit_lung",
}

__all__ = ["__version__", "IstlungError", *_EXPORTS]


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'istlung' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
