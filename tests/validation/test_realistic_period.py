"""The forcing period found from random stacks of realistic artefacts."""

from __future__ import annotations

import pytest

from istlung.analysis.period import check_period, estimate_period
from realistic.generator import random_combination


@pytest.mark.parametrize("seed", range(12))
def test_period_of_random_artefact_stacks(seed):
    case = random_combination(seed)
    est = estimate_period(case.recording)
    # the whole second is right for every stack; seeds 0-39 give estimates within
    # 0.076 % of the forcing period, so 0.2 % leaves room and stays well inside the
    # 0.5 % within which the whole second is taken
    assert est.period == case.period, est
    assert est.estimate == pytest.approx(case.period, rel=2e-3)
    # the period the user passes is not flagged
    assert check_period(case.recording, case.period) is None
