"""Morris statistics, ranking and classification (analysis/sensitivity.py) and the study."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from SALib.sample import morris as salib_sample

from istlung.analysis.sensitivity import (
    CLASSES,
    classify,
    morris_statistics,
    rank_by_mu_star,
    sigma_ratio,
)
from istlung.errors import IstlungError
from istlung.studies.morris import FACTORS, morris_study

PROBLEM3 = {"num_vars": 3, "names": ["x1", "x2", "x3"], "bounds": [[0.0, 1.0]] * 3}


def _sample(problem, n=50, seed=3):
    return salib_sample.sample(problem, n, num_levels=4, seed=seed)


def test_known_linear_function_gives_known_ranking_and_linear_class():
    X = _sample(PROBLEM3)
    y = 10 * X[:, 0] + 3 * X[:, 1] + 0.1 * X[:, 2]
    t = morris_statistics(PROBLEM3, X, {"y": y}, seed=1)
    t = t.set_index("factor")
    # for a linear function every elementary effect equals the coefficient (unit ranges)
    np.testing.assert_allclose(t["mu_star"], [10, 3, 0.1], rtol=1e-9)
    np.testing.assert_allclose(t["mu"], [10, 3, 0.1], rtol=1e-9)
    assert np.all(t["sigma"] < 1e-9)
    assert t["rank"].tolist() == [1, 2, 3]
    assert t["relationship"].tolist() == ["L", "L", "L"]


def test_ranges_scale_the_effects_but_not_the_ranking():
    problem = dict(PROBLEM3, bounds=[[0.0, 2.0], [10.0, 20.0], [-1.0, 1.0]])
    X = _sample(problem)
    y = 10 * X[:, 0] + 3 * X[:, 1] + 0.1 * X[:, 2]
    t = morris_statistics(problem, X, {"y": y}).set_index("factor")
    # effect over the factor's whole range: coefficient * range width
    np.testing.assert_allclose(t["mu_star"], [20, 30, 0.2], rtol=1e-9)
    assert t["rank"].tolist() == [2, 1, 3]


def test_monotonic_and_non_monotonic_effects_are_classified():
    problem = {"num_vars": 3, "names": ["lin", "quad", "prod"], "bounds": [[0.0, 1.0]] * 3}
    X = _sample(problem, n=200)
    y = 5 * X[:, 0] + 8 * (X[:, 1] - 0.5) ** 2 + 2 * X[:, 2] * X[:, 0]
    t = morris_statistics(problem, X, {"y": y}, seed=2).set_index("factor")
    assert t.loc["lin", "relationship"] in ("L", "M")  # 5 + 2 x3: nearly constant
    assert t.loc["quad", "relationship"] == "NM"  # effect changes sign across the range
    assert t.loc["prod", "relationship"] in ("M", "AM")  # one-signed, size varies
    assert sorted(t["rank"]) == [1, 2, 3]


def test_classify_boundaries_and_degenerate_cases():
    sigma = np.array([0.0, 0.0999, 0.1, 0.4999, 0.5, 0.9999, 1.0, 5.0, 0.0, 1.0])
    mu_star = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0])
    assert classify(sigma, mu_star).tolist() == ["L", "L", "M", "M", "AM", "AM", "NM", "NM",
                                                 "L", "NM"]
    assert sigma_ratio(0.0, 0.0) == 0.0 and np.isinf(sigma_ratio(1.0, 0.0))
    ratio = np.random.default_rng(0).uniform(0, 2, 100)
    expect = np.select([ratio < 0.1, ratio < 0.5, ratio < 1.0], ["L", "M", "AM"], "NM")
    assert classify(ratio, np.ones(100)).tolist() == expect.tolist()
    assert set(expect) == set(CLASSES)  # the draw reaches every class


def test_rank_is_a_permutation_even_with_ties():
    assert rank_by_mu_star([0.5, 2.0, 0.5, 3.0]).tolist() == [3, 2, 4, 1]
    assert rank_by_mu_star([1.0, 1.0, 1.0]).tolist() == [1, 2, 3]


def test_nan_never_reaches_salib():
    X = _sample(PROBLEM3, n=4)
    y = X[:, 0].copy()
    y[3] = np.nan
    with pytest.raises(IstlungError, match="non-finite"):
        morris_statistics(PROBLEM3, X, {"y": y})
    with pytest.raises(IstlungError, match="at least 2 complete trajectories"):
        morris_statistics(PROBLEM3, X[:4], {"y": X[:4, 0]})


def test_study_drops_trajectories_with_failed_runs_and_reports_them():
    # vt on [0.12, 0.6]: the lowest level 0.12 is below every deadspace -> invalid runs
    r = morris_study(6, seed=1, ranges={"vt": (0.12, 0.6)}, n_workers=1, progress=False)
    s = r.summary
    assert s["n_runs"] == 60 and len(r.runs) == 60
    assert s["n_failed"] == len(r.failures) > 0
    assert s["failures_by_kind"] == {"invalid": s["n_failed"]}
    bad = set(r.failures["trajectory"])
    assert s["trajectories_dropped"] == len(bad) > 0
    assert s["trajectories_kept"] == 6 - len(bad)
    assert r.failures["message"].str.contains("vt").all()
    assert isinstance(r.table, pd.DataFrame)
    for o in ("vd", "elv", "qp"):
        sub = r.table[r.table["output"] == o]
        assert sorted(sub["factor"]) == sorted(FACTORS)
        assert sorted(sub["rank"]) == list(range(1, 10))
        ratio = sub["sigma"] / sub["mu_star"]
        expect = np.select([ratio < 0.1, ratio < 0.5, ratio < 1.0], ["L", "M", "AM"], "NM")
        assert sub["relationship"].tolist() == expect.tolist()
        assert np.all(np.isfinite(sub[["mu", "mu_star", "sigma", "mu_star_conf"]]))


def test_study_refuses_when_too_few_trajectories_survive():
    with pytest.raises(IstlungError, match="only 1 of 6 Morris trajectories are complete"):
        morris_study(6, seed=2, ranges={"vt": (0.12, 0.6)}, n_workers=1, progress=False)


def test_study_is_deterministic_across_worker_counts():
    a = morris_study(3, seed=5, n_workers=1, progress=False)
    b = morris_study(3, seed=5, n_workers=2, chunk_size=4, progress=False)
    pd.testing.assert_frame_equal(a.table, b.table)
    pd.testing.assert_frame_equal(a.runs, b.runs)


@pytest.mark.parametrize("bad", [0, 1, -3, 2.5])
def test_study_size_must_be_at_least_two(bad):
    with pytest.raises(IstlungError, match="trajectories"):
        morris_study(bad, progress=False)


@pytest.mark.slow
def test_dominant_factors_at_reduced_size():
    """At 40 trajectories (paper: 1000) the obvious first ranks are already stable."""
    r = morris_study(40, seed=1, progress=False)
    t = r.table.set_index(["output", "factor"])
    assert t.loc[("vd", "vd"), "rank"] == 1
    assert t.loc[("elv", "va"), "rank"] == 1
    assert t.loc[("qp", "cardiac_output"), "rank"] == 1
    assert t.loc[("elv", "va"), "relationship"] == "L"


def test_the_mu_sigma_figure_labels_its_decades_in_plain_text():
    # mathtext labels (matplotlib's default on log axes) cost 0.2-0.3 s to parse per process
    import pandas as pd

    from istlung.plotting.studies import plot_mu_sigma
    from istlung.studies.morris import CLASS_BOUNDS, OUTPUT_LABELS, OUTPUTS

    table = pd.DataFrame([dict(output=o, factor=f, mu_star=m, sigma=0.3 * m)
                          for o in OUTPUTS for f, m in (("vd", 1e-3), ("va", 0.2), ("rr", 5.0))])
    fig = plot_mu_sigma(table, OUTPUTS, OUTPUT_LABELS, CLASS_BOUNDS)
    fig.canvas.draw()
    labels = [t.get_text() for ax in fig.axes
              for t in ax.get_xticklabels() + ax.get_yticklabels() if t.get_text()]
    assert labels and not any("$" in t for t in labels), labels
    assert {"0.001", "0.01", "0.1", "1"} <= set(labels)  # the decades, as numbers
