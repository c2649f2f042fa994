"""The simulate-and-analyse task of most studies, and the warm-up of their workers.

:func:`simulate_analyse` is the picklable task: an item (a ``dict``) holds the
subject's parameters, the protocol, the artefact seed and one or more analyses
of the same recording (:func:`~istlung.analysis.simulated.run_values`). The subject
is built in the worker, so an invalid sampled combination becomes an
``"invalid"`` failure; an analysis that fails (``IstlungError``, a singular
system, a non-finite result) a :class:`~istlung.runner.Failure` of kind
``"analysis"``.
"""

from __future__ import annotations

import numpy as np

from istlung.analysis.simulated import run_values
from istlung.errors import IstlungError, described, one_line
from istlung.model import simulate
from istlung.parameters import Body, Protocol, Subject
from istlung.runner import Failure


def _subject(params):
    if isinstance(params, Subject):
        return params
    p = dict(params)
    body = p.pop("body", None)
    return Subject(**p, body=Body(**body) if isinstance(body, dict) else body)


def analyse_one(rec, period: float, opts: dict, keep: tuple = ()):
    """:func:`~istlung.analysis.simulated.run_values` of ``rec``, or a :class:`Failure` of kind
    ``"analysis"`` when the analysis fails (never raises for bad data)."""
    try:
        return run_values(rec, period, opts, keep)
    except (IstlungError, np.linalg.LinAlgError, ArithmeticError) as exc:
        msg = one_line(exc) if isinstance(exc, IstlungError) else described(exc)
        return Failure(f"analysis failed: {msg}", "analysis")


def simulate_analyse(item: dict):
    """Simulate one subject and analyse the recording once or several times.

    Parameters
    ----------
    item : dict
        ``subject`` (Subject or its keyword arguments, ``body`` as a dict
        allowed), ``protocol`` (Protocol keyword arguments), ``seed`` (int,
        list of ints or None; seeds the artefacts) and ``analyses``: a list of
        dicts with ``method``, ``discard`` [s], ``window`` [s] and any other
        :func:`~istlung.analysis.api.analyse` options.

    Returns
    -------
    dict or Failure or list
        With one analysis: its result dict (``vd``, ``elv`` [L], ``qp``
        [L/min], their ``*_se``, ``n_breaths``, ``n_warnings``, ``warning``)
        or a :class:`Failure`. With several: a list of those, in order.

    Raises
    ------
    IstlungError
        The subject or protocol is invalid (recorded by the runner as an
        ``"invalid"`` failure).
    """
    subject = _subject(item["subject"])
    protocol = Protocol(**item.get("protocol", {}))
    rec = simulate(subject, protocol, seed=item.get("seed"), truth=False)
    results = [analyse_one(rec, protocol.period, a) for a in item.get("analyses", [{}])]
    return results[0] if len(results) == 1 else results


def warm_up() -> None:
    """Run the model and the classic analyses once on a short recording (results discarded):
    the compiled kernels loaded (or compiled) here, so that worker processes forked
    afterwards start ready (:class:`~istlung.runner.WorkerPool` ``warm_up``; ~0.5 s)."""
    rec = simulate("normal", Protocol(period=60.0, duration=240.0), truth=False)
    for method in ("tidal", "sinusoid"):
        analyse_one(rec, 60.0, dict(method=method, discard=60.0, window=180.0))
