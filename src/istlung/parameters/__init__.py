"""Validated parameter objects and built-in parameter sets."""

from istlung.parameters.loading import load_subject
from istlung.parameters.protocol import OSTWALD_N2O, Protocol
from istlung.parameters.sets import MORRIS_RANGES, SUBJECTS, builtin_subject, standard_body
from istlung.parameters.subject import (
    N_DEADSPACE,
    Body,
    BreathingPattern,
    Circulation,
    Lung,
    Subject,
)

__all__ = ["Body", "Lung", "Circulation", "BreathingPattern", "Subject", "Protocol",
           "load_subject", "builtin_subject", "standard_body", "SUBJECTS", "MORRIS_RANGES",
           "N_DEADSPACE", "OSTWALD_N2O"]
