"""Virtual populations of subjects: drawn from ranges, or jittered around a built-in one.

Uniform draws
-------------
:func:`sample_subjects` draws every factor of :data:`SUBJECT_FACTORS`
uniformly and independently from the Morris ranges of docs/model.md §9
(:data:`~istlung.parameters.MORRIS_RANGES`) with
``numpy.random.default_rng([seed, 2])``; the lung is one homogeneous
compartment.

Jittered populations
--------------------
:func:`draw_population` draws subjects around a built-in subject by this rule:

* every scalar parameter ``x`` (:data:`SCALARS`) becomes ``x (1 + jitter e)``
  with ``e ~ N(0, 1)`` truncated at ±:data:`TRUNCATION` (redrawn until
  ``|e| <= 2``), one ``e`` per parameter and subject. A zero parameter (the
  normal subject's shunt) stays zero;
* every entry of each fraction vector (tidal, volume, perfusion) is jittered
  the same way and the vector renormalised to sum to 1 (a single-compartment
  ``[1]`` stays ``[1]``);
* a draw the :class:`~istlung.Subject` rejects (e.g. ``ti`` not shorter than
  the breath period) is redrawn, at most :data:`MAX_REDRAWS` times per
  subject; the redraws are counted per subject. A subject still invalid after
  that has no parameters.

The generator of subject ``i`` around built-in subject number ``g`` (in the
order of :data:`~istlung.parameters.SUBJECTS`) is
``numpy.random.default_rng([seed, g, i])``: enlarging a population never
changes the subjects already drawn.
"""

from __future__ import annotations

import numpy as np

from istlung.errors import IstlungError
from istlung.parameters.sets import MORRIS_RANGES, SUBJECTS
from istlung.parameters.subject import Subject

#: Scalar parameters: sampled uniformly (the Morris factors without the period) or
#: jittered multiplicatively.
SCALARS = ("vd", "va", "vt", "ti", "rr", "gamma", "shunt", "cardiac_output")
SUBJECT_FACTORS = SCALARS
FRACTIONS = ("tidal_fraction", "volume_fraction", "perfusion_fraction")

#: Redraws allowed per subject when a draw is an invalid combination.
MAX_REDRAWS = 100

#: Truncation of the standard normal jitter [SD].
TRUNCATION = 2.0

#: The rule of :func:`draw_population`, in words.
RULE = ("x * (1 + jitter * e), e ~ N(0,1) truncated at +/-2; fractions jittered the same way "
        f"and renormalised; invalid draws redrawn (at most {MAX_REDRAWS} times per subject)")


def sample_subjects(samples: int, seed: int, ranges: dict | None = None) -> list[dict]:
    """Draw subject parameters uniformly from the Morris ranges (seeded).

    Parameters
    ----------
    samples : int
        Number of subjects.
    seed : int
        Seed of ``numpy.random.default_rng``.
    ranges : dict, optional
        Override ranges ``{factor: (lo, hi)}``.

    Returns
    -------
    list of dict
        Subject keyword arguments (one-compartment lung).
    """
    r = dict(MORRIS_RANGES)
    r.update(ranges or {})
    rng = np.random.default_rng([int(seed), 2])
    draws = {f: rng.uniform(*r[f], size=samples) for f in SUBJECT_FACTORS}
    return [{f: float(draws[f][i]) for f in SUBJECT_FACTORS} | {"name": f"sample{i}"}
            for i in range(samples)]


def _truncated_normal(rng: np.random.Generator, size: int) -> np.ndarray:
    e = rng.standard_normal(size)
    bad = np.abs(e) > TRUNCATION
    while bad.any():
        e[bad] = rng.standard_normal(int(bad.sum()))
        bad = np.abs(e) > TRUNCATION
    return e


def jitter_subject(centre: dict, jitter: float, rng: np.random.Generator) -> dict:
    """One draw of the population rule around ``centre`` (module notes).

    Parameters
    ----------
    centre : dict
        Subject keyword arguments (scalars and fraction tuples).
    jitter : float, [-]
        Relative SD of the multiplicative jitter.
    rng : numpy.random.Generator
        Random numbers.

    Returns
    -------
    dict
        Jittered subject keyword arguments (not yet validated).
    """
    e = _truncated_normal(rng, len(SCALARS))
    out = {k: float(centre[k]) * (1.0 + jitter * e[j]) for j, k in enumerate(SCALARS)}
    for k in FRACTIONS:
        f = np.asarray(centre[k], dtype=float)
        f = f * (1.0 + jitter * _truncated_normal(rng, f.size))
        out[k] = tuple(float(v) for v in f / f.sum())
    return out


def draw_population(group: str, n: int, jitter: float, seed: int) -> list[dict]:
    """Draw ``n`` valid subjects around the built-in ``group`` subject.

    Returns
    -------
    list of dict
        Per subject: ``params`` (Subject keyword arguments, or None when no
        valid draw was found), ``redraws`` (int) and ``message``.
    """
    g = tuple(SUBJECTS).index(group)
    centre = {k: v for k, v in SUBJECTS[group].items() if k != "source"}
    pop = []
    for i in range(n):
        rng = np.random.default_rng([int(seed), g, i])
        message = ""
        params = None
        redraws = 0
        while True:
            p = jitter_subject(centre, jitter, rng)
            try:
                Subject(**p, name=f"{group}{i}")
            except IstlungError as exc:
                message = str(exc)
                if redraws == MAX_REDRAWS:
                    break
                redraws += 1
                continue
            params = dict(p, name=f"{group}{i}")
            break
        pop.append(dict(params=params, redraws=redraws,
                        message="" if params is not None else
                        f"no valid draw in {MAX_REDRAWS + 1} attempts (last: {message})"))
    return pop


def check_groups(groups) -> tuple[str, ...]:
    """``groups`` as a tuple of at least 2 built-in subject names (IstlungError if not)."""
    groups = tuple(groups)
    unknown = [g for g in groups if g not in SUBJECTS]
    if unknown:
        raise IstlungError(f"group {unknown[0]!r} is not a built-in subject: allowed are "
                           f"{', '.join(SUBJECTS)}")
    if len(groups) < 2:
        raise IstlungError("heterogeneity_study needs at least 2 groups")
    return groups
