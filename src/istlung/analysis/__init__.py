"""The Inspired Sinewave Test analysis (backward model, docs/model.md §10).

A pipeline of small named steps, each usable alone::

    detect_breaths -> breath_table -> bohr_deadspace -> tidal_fit | sinusoid_fit

and :func:`analyse` (alias :func:`analyze`), which runs them on a
:class:`~istlung.recording.Recording` and returns an :class:`ISTResult`
(:func:`analyse_periods`: one for each period of a multi-forcing test);
:func:`fit_lung` fits a lung of several alveolar compartments to one or more
recordings of a subject; :func:`estimate_period` finds the forcing period
of a recording that does not carry it.
"""

from istlung.analysis.api import METHODS, analyse, analyse_periods, analyze
from istlung.analysis.breaths import breath_table, detect_breaths, fresh_inspired_integral
from istlung.analysis.deadspace import bohr_deadspace
from istlung.analysis.fit_lung import LungFit, fit_lung
from istlung.analysis.period import PeriodEstimate, estimate_period
from istlung.analysis.result import ISTResult
from istlung.analysis.sinusoid import fit_sine, sinusoid_fit
from istlung.analysis.tidal import tidal_fit

__all__ = [
    "analyse", "analyze", "analyse_periods", "ISTResult", "METHODS", "detect_breaths",
    "breath_table", "fresh_inspired_integral", "bohr_deadspace", "tidal_fit", "sinusoid_fit",
    "fit_sine", "fit_lung", "LungFit", "estimate_period", "PeriodEstimate",
]
