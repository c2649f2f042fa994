"""Morris elementary-effects statistics: ranks and relationship classes (docs/studies.md).

The analysis step of the Morris study, on SALib (``SALib.analyze.morris``):
``mu``, ``mu_star``, ``sigma`` and ``mu_star_conf`` of each output with respect
to each factor, the rank by ``mu_star`` and the class by ``sigma / mu_star``
(Garcia Sanchez et al. 2014).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from SALib.analyze import morris as salib_morris

from istlung.errors import IstlungError

#: Relationship classes by sigma / mu_star (docs/model.md §12).
CLASS_BOUNDS = ((0.1, "L"), (0.5, "M"), (1.0, "AM"))
CLASSES = ("L", "M", "AM", "NM")


def classify(sigma, mu_star) -> np.ndarray:
    """Relationship class from ``sigma / mu_star`` (Garcia Sanchez et al. 2014).

    Parameters
    ----------
    sigma, mu_star : array_like
        Morris statistics (same units as the output per unit factor range).

    Returns
    -------
    ndarray of str
        ``"L"`` (ratio < 0.1, linear), ``"M"`` (< 0.5, monotonic), ``"AM"``
        (< 1, almost monotonic), ``"NM"`` otherwise (non-monotonic). A factor
        with ``mu_star = sigma = 0`` (no effect at all) has ratio 0: ``"L"``.
    """
    s = np.atleast_1d(np.asarray(sigma, dtype=float))
    m = np.atleast_1d(np.asarray(mu_star, dtype=float))
    ratio = sigma_ratio(s, m)
    out = np.full(ratio.shape, "NM", dtype=object)
    for bound, label in reversed(CLASS_BOUNDS):
        out[ratio < bound] = label
    return out


def sigma_ratio(sigma, mu_star) -> np.ndarray:
    """``sigma / mu_star`` with 0/0 = 0 and x/0 = inf."""
    s = np.asarray(sigma, dtype=float)
    m = np.asarray(mu_star, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(m > 0, s / np.where(m > 0, m, 1.0), np.where(s > 0, np.inf, 0.0))
    return r


def rank_by_mu_star(mu_star) -> np.ndarray:
    """Ranks 1..k by decreasing ``mu_star`` (1 = most influential); ties keep factor order."""
    m = np.asarray(mu_star, dtype=float)
    order = np.argsort(-m, kind="stable")
    ranks = np.empty(m.size, dtype=int)
    ranks[order] = np.arange(1, m.size + 1)
    return ranks


def morris_statistics(problem: dict, X: np.ndarray, outputs: dict, *, seed: int | None = None,
                      num_levels: int = 4, num_resamples: int = 1000) -> pd.DataFrame:
    """Morris statistics, ranks and classes of several outputs (the study's analysis step).

    Parameters
    ----------
    problem : dict
        SALib problem (``num_vars``, ``names``, ``bounds``).
    X : ndarray (r (k + 1), k)
        Complete trajectories as sampled by SALib.
    outputs : dict of str -> ndarray (r (k + 1),)
        Output values at the rows of ``X``; must be finite.
    seed : int, optional
        Seed of the bootstrap of ``mu_star_conf``.
    num_levels : int
        Levels of the Morris grid.
    num_resamples : int
        Bootstrap resamples of ``mu_star_conf``.

    Returns
    -------
    DataFrame
        One row per (output, factor): ``mu``, ``mu_star``, ``sigma``,
        ``mu_star_conf``, ``sigma_over_mu_star``, ``rank``, ``relationship``.

    Raises
    ------
    IstlungError
        Non-finite outputs (NaN never reaches SALib) or fewer than 2 trajectories.
    """
    k = int(problem["num_vars"])
    if X.shape[0] % (k + 1) or X.shape[0] // (k + 1) < 2:
        raise IstlungError(f"the Morris analysis needs at least 2 complete trajectories of "
                           f"{k + 1} points; got {X.shape[0]} points")
    rows = []
    for name, y in outputs.items():
        y = np.asarray(y, dtype=float)
        if y.shape != (X.shape[0],) or not np.all(np.isfinite(y)):
            raise IstlungError(f"output {name!r} has non-finite values or the wrong length: "
                               "failed runs must be dropped before the Morris analysis")
        res = salib_morris.analyze(problem, X, y, num_resamples=num_resamples,
                                   conf_level=0.95, num_levels=num_levels, seed=seed)
        mu = np.asarray(res["mu"], dtype=float)
        mu_star = np.asarray(res["mu_star"], dtype=float)
        sigma = np.asarray(res["sigma"], dtype=float)
        conf = np.asarray(res["mu_star_conf"], dtype=float)
        ranks = rank_by_mu_star(mu_star)
        classes = classify(sigma, mu_star)
        ratio = sigma_ratio(sigma, mu_star)
        for j, fac in enumerate(problem["names"]):
            rows.append(dict(output=name, factor=fac, mu=mu[j], mu_star=mu_star[j],
                             sigma=sigma[j], mu_star_conf=conf[j],
                             sigma_over_mu_star=ratio[j], rank=int(ranks[j]),
                             relationship=classes[j]))
    return pd.DataFrame(rows)
