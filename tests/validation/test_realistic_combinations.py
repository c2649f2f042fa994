"""The default analysis on random stacks of realistic artefacts.

Each case (:func:`realistic.generator.random_combination`) stacks what a
bedside file holds: a realistic waveform or the parametric one, 25-200 Hz,
an analyser delay and a first-order or two-stage response, a flow offset or
a leak, a gain error, noise, a deadband, and sometimes an export mistake.
The default route (``istlung.analyse(rec, period=P)``, what ``istlung
analyze FILE --period P`` runs) must return VD, ELV and Qp within
:data:`TOL` of the truth, or refuse in one line naming the fix where the case
allows it; and never an error over 25 % unless the result says
``"unreliable"``. Size from ``ISTLUNG_COMBINATIONS`` (default 16; the seeds
are 0, 1, ...).
"""

from __future__ import annotations

import dataclasses
import functools
import os

import pytest

from realistic import acceptance as acc
from realistic.generator import random_combination

N = int(os.environ.get("ISTLUNG_COMBINATIONS", "16"))

#: Stacked artefacts are judged at the bound asked of the independent
#: recordings (12 %), not the 3 % of a single corrected artefact: each
#: correction leaves a residual of up to a few percent and they add.
TOL = acc.TOL_COMBINATION


@functools.cache
def _outcome(seed: int):
    case = random_combination(seed)
    return case, acc.run_api(case, None)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(N))
def test_default_route_within_12_percent_or_refuses(seed):
    case, out = _outcome(seed)
    ok, verdict = acc.judge(case, dataclasses.replace(out, route="combination"))
    assert ok, f"{case.name} ({case.description}): {verdict}"
    assert acc.silent_problem(case, out) is None


def test_combinations_are_deterministic_and_varied():
    a, b = random_combination(3), random_combination(3)
    assert a.description == b.description
    assert (a.recording.fn2o == b.recording.fn2o).all()
    assert len({random_combination(k).description for k in range(6)}) == 6
