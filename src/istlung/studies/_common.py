"""Shared pieces of the studies: checks, the simulate-and-analyse task and truth.

:func:`simulate_analyse` is the picklable task of most studies: an item (a
``dict``) holds the subject's parameters, the protocol, the artefact seed and
one or more analyses of the same recording. The subject is built in the worker,
so an invalid sampled combination becomes an ``"invalid"`` failure; an analysis
that fails (``IstlungError``, a singular system, a non-finite result) a
:class:`~istlung.runner.Failure` of kind ``"analysis"``. The tidal and sinusoid
analyses take the mixed-venous level as constant (:data:`RECIRCULATION`, the
paper's method) unless an analysis asks for the correction.
"""

from __future__ import annotations

import math

import numpy as np

from istlung.analysis.api import analyse
from istlung.errors import IstlungError, fail
from istlung.model import simulate
from istlung.parameters import Body, Protocol, Subject
from istlung.runner import Failure
from istlung.runner import check_scheduler as check

#: Analysis methods a study accepts.
METHODS = ("tidal", "sinusoid", "model")

#: Default analysis window of docs/model.md §10.10: discard [s], window [s].
DISCARD = 180.0
WINDOW = 360.0

#: Mixed-venous model of the classic methods in the studies: the paper's, a constant
#: level (no recirculation), so that the studies keep reproducing its method. An
#: analysis dict may ask for ``recirculation="standard"`` explicitly.
RECIRCULATION = "none"

#: Recovered quantities, the Subject attribute that is their truth, and the unit.
QUANTITIES = (("vd", "vd", "L"), ("elv", "va", "L"), ("qp", "qp", "L/min"))


# ------------------------------------------------------------------------------ checks


def check_count(name: str, value, minimum: int = 1) -> int:
    """Return ``value`` as an int >= ``minimum`` or raise a clear IstlungError."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if not (isinstance(value, float) and value.is_integer()):
            raise fail(name, value, f"must be a whole number >= {minimum}")
    v = int(value)
    if v < minimum:
        raise fail(name, v, f"must be >= {minimum}")
    return v


def check_seed(seed) -> int:
    """A seed is a non-negative whole number."""
    return check_count("seed", seed, 0)


def check_fraction(name: str, value, lo: float = 0.0, hi: float = math.inf) -> float:
    """A finite float in [lo, hi]."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise fail(name, value, "must be a number") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise fail(name, v, f"must be a finite number in [{lo:g}, {hi:g}]")
    return v


def check_analysis(method: str, discard, window) -> tuple[str, float, float]:
    """A study's analysis checked: ``method``, ``discard`` [s] >= 0, ``window`` [s] > 0."""
    m = str(method).strip().lower()
    if m not in METHODS:
        raise fail("method", method, "allowed methods are " + ", ".join(METHODS))
    return m, check_fraction("discard", discard, 0.0), check_fraction("window", window, 1e-9)


def check_scheduler(scheduler) -> str | None:
    """``None``, or a valid Dask scheduler address ``tcp://HOST:PORT``."""
    if scheduler is None:
        return None

    return check(scheduler)


# ------------------------------------------------------------------------------ the task


def _subject(params):
    if isinstance(params, Subject):
        return params
    p = dict(params)
    body = p.pop("body", None)
    if isinstance(body, dict):
        body = Body(**body)
    return Subject(**p, body=body)


def _analysis_failure(exc: BaseException) -> Failure:
    msg = " ".join(str(exc).split())
    if not isinstance(exc, IstlungError):
        msg = f"{type(exc).__name__}: {msg}"
    return Failure(f"analysis failed: {msg}", "analysis")


def analyse_one(rec, period: float, opts: dict, keep: tuple = ()):
    """Analyse ``rec``; a dict of results or a :class:`Failure` (never raises for bad data).

    The tidal and sinusoid methods get ``recirculation =`` :data:`RECIRCULATION`
    and the sinusoid method ``lung_model="continuous"`` (the paper's method)
    unless ``opts`` says otherwise. ``keep`` names keys of the result's
    ``conditioning`` to return as well (e.g. ``"delay_s"``).
    """

    opts = dict(opts)
    method = opts.pop("method", "tidal")
    if method in ("tidal", "sinusoid"):
        opts.setdefault("recirculation", RECIRCULATION)
    if method == "sinusoid":
        opts.setdefault("lung_model", "continuous")  # the published sinusoid method
    discard = opts.pop("discard", DISCARD)
    window = opts.pop("window", WINDOW)
    # simulated runs are analysed as they are: the conditioning for real
    # recordings (delay and response estimation, flow checks) is opt-in here
    opts.setdefault("delay", 0.0)
    opts.setdefault("response_time", 0.0)
    opts.setdefault("flow_correction", "none")
    try:
        res = analyse(rec, period=period, method=method, discard=discard, window=window,
                      **opts)
    except (IstlungError, np.linalg.LinAlgError, ArithmeticError) as exc:
        return _analysis_failure(exc)
    vals = {k: float(getattr(res, k)) for k in ("vd", "elv", "qp")}
    if not all(math.isfinite(v) for v in vals.values()):
        bad = ", ".join(k for k, v in vals.items() if not math.isfinite(v))
        return Failure(f"analysis failed: non-finite {bad}", "analysis")
    out = dict(vals)
    out.update({f"{k}_se": float(getattr(res, f"{k}_se")) for k in ("vd", "elv", "qp")})
    out["n_breaths"] = int(res.n_breaths)
    out["n_warnings"] = len(res.warnings)
    out["warning"] = res.warnings[0] if res.warnings else ""
    out.update({k: float(res.conditioning.get(k, math.nan)) for k in keep})
    return out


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


def truth_of(params) -> dict:
    """Truth of docs/model.md §10.8 from subject parameters: vd, va [L], qp [L/min]."""
    p = params.to_dict() if hasattr(params, "to_dict") else params
    return {"vd": float(p["vd"]), "va": float(p["va"]),
            "qp": float(p["cardiac_output"]) - float(p["shunt"])}


def result_columns(value, truth: dict | None, prefix: str = "") -> dict:
    """Flatten one analysis outcome into table columns (NaN and a message on failure);
    the errors in % against ``truth`` unless it is None."""
    failed = isinstance(value, Failure)
    cols = {prefix + k: math.nan if failed else value[k]
            for k in ("vd", "elv", "qp", "vd_se", "elv_se", "qp_se")}
    for name, tkey, _ in QUANTITIES if truth is not None else ():
        cols[f"{prefix}{name}_error_pct"] = (
            math.nan if failed else 100.0 * (value[name] - truth[tkey]) / truth[tkey])
    cols[prefix + "n_breaths"] = 0 if failed else value["n_breaths"]
    cols[prefix + "status"] = value.kind if failed else "ok"
    cols[prefix + "message"] = value.message if failed else value.get("warning", "")
    return cols
