"""One simulated run analysed as the studies analyse it: its values, columns and truth.

:func:`run_values` analyses a recording with the studies' defaults (the
paper's method: the mixed-venous level taken as constant, :data:`RECIRCULATION`;
no conditioning of a real recording) and returns the recovered values as a
flat dict; :func:`result_columns` turns such a dict, or a failure, into table
columns with the errors against :func:`truth_of`.
"""

from __future__ import annotations

import math

from istlung.analysis.api import analyse
from istlung.errors import IstlungError, fail
from istlung.parameters import _checks as ck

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


def check_analysis(method: str, discard, window) -> tuple[str, float, float]:
    """A study's analysis checked: ``method``, ``discard`` [s] >= 0, ``window`` [s] > 0."""
    m = str(method).strip().lower()
    if m not in METHODS:
        raise fail("method", method, "allowed methods are " + ", ".join(METHODS))
    return m, ck.bounded("discard", discard, 0.0), ck.bounded("window", window, 1e-9)


def run_values(rec, period: float, opts: dict, keep: tuple = ()) -> dict:
    """Analyse ``rec`` [s for ``period``]: the recovered values as a flat dict.

    The tidal and sinusoid methods get ``recirculation =`` :data:`RECIRCULATION`
    and the sinusoid method ``lung_model="continuous"`` (the paper's method)
    unless ``opts`` says otherwise. ``keep`` names keys of the result's
    ``conditioning`` to return as well (e.g. ``"delay_s"``).

    Returns
    -------
    dict
        ``vd``, ``elv`` [L], ``qp`` [L/min], their ``*_se``, ``n_breaths``,
        ``n_warnings``, ``warning`` (the first) and the ``keep`` keys.

    Raises
    ------
    IstlungError, numpy.linalg.LinAlgError, ArithmeticError
        The analysis failed, or gave a non-finite value (``non-finite vd``).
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
    res = analyse(rec, period=period, method=method, discard=discard, window=window, **opts)
    vals = {k: float(getattr(res, k)) for k in ("vd", "elv", "qp")}
    if not all(math.isfinite(v) for v in vals.values()):
        raise IstlungError("non-finite " + ", ".join(k for k, v in vals.items()
                                                      if not math.isfinite(v)))
    out = dict(vals)
    out.update({f"{k}_se": float(getattr(res, f"{k}_se")) for k in ("vd", "elv", "qp")})
    out["n_breaths"] = int(res.n_breaths)
    out["n_warnings"] = len(res.warnings)
    out["warning"] = res.warnings[0] if res.warnings else ""
    out.update({k: float(res.conditioning.get(k, math.nan)) for k in keep})
    return out


def truth_of(params) -> dict:
    """Truth of docs/model.md §10.8 from subject parameters: vd, va [L], qp [L/min]."""
    p = params.to_dict() if hasattr(params, "to_dict") else params
    return {"vd": float(p["vd"]), "va": float(p["va"]),
            "qp": float(p["cardiac_output"]) - float(p["shunt"])}


def truth_columns(truth: dict) -> dict:
    """A :func:`truth_of` dict as table columns ``truth_vd``, ``truth_va`` [L], ``truth_qp``
    [L/min]."""
    return {f"truth_{k}": v for k, v in truth.items()}


def result_columns(value, truth: dict | None, prefix: str = "") -> dict:
    """Flatten one analysis outcome into table columns (NaN and a message on failure).

    Parameters
    ----------
    value : dict or Failure
        A :func:`run_values` dict, or a failure (its ``kind`` and ``message``).
    truth : dict or None
        :func:`truth_of`: with it, the errors [%] ``vd_error_pct``, ...
    prefix : str
        Prefix of every column name.

    Returns
    -------
    dict
        ``vd``, ``elv`` [L], ``qp`` [L/min], their ``*_se``, the errors,
        ``n_breaths``, ``status`` (``"ok"`` or the failure's kind) and ``message``.
    """
    failed = not isinstance(value, dict)
    cols = {prefix + k: math.nan if failed else value[k]
            for k in ("vd", "elv", "qp", "vd_se", "elv_se", "qp_se")}
    for name, tkey, _ in QUANTITIES if truth is not None else ():
        cols[f"{prefix}{name}_error_pct"] = (
            math.nan if failed else 100.0 * (value[name] - truth[tkey]) / truth[tkey])
    cols[prefix + "n_breaths"] = 0 if failed else value["n_breaths"]
    cols[prefix + "status"] = value.kind if failed else "ok"
    cols[prefix + "message"] = value.message if failed else value.get("warning", "")
    return cols
