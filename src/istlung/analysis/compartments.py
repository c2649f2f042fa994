"""The compartments of a lung as a fit reports them: ordered fractions and spread indices."""

from __future__ import annotations

import numpy as np
import pandas as pd

from istlung.analysis.fit_lung import fit_lung
from istlung.errors import IstlungError
from istlung.model import simulate
from istlung.parameters import Protocol, Subject

#: The fractions of a fitted compartment (:func:`istlung.fit_lung`) and the
#: :class:`~istlung.Subject` fields that hold their truth.
FIT_FRACTIONS = (("volume_fraction", "volume_fraction"),
                 ("ventilation_fraction", "tidal_fraction"),
                 ("perfusion_fraction", "perfusion_fraction"))


def check_compartments(n) -> int:
    """``n`` compartments to fit in a study: 0 (no lung fit), 1, 2 or 3 (IstlungError if not)."""
    if n not in (0, 1, 2, 3):
        raise IstlungError(f"fit_compartments = {n!r} is invalid: allowed are 0 (no lung fit), "
                           "1, 2 and 3")
    return n


def spread_indices(fv, ft, fq) -> tuple[float, float]:
    """Ventilation-weighted SD of log specific ventilation and perfusion-weighted SD
    of log V/Q [-] of compartments with volume ``fv``, ventilation ``ft`` and
    perfusion ``fq`` fractions (0 for a homogeneous lung)."""
    fv, ft, fq = (np.asarray(x, dtype=float) for x in (fv, ft, fq))
    ls = np.log(ft / fv)
    sd_sv = float(np.sqrt(max(np.sum(ft * (ls - np.sum(ft * ls)) ** 2), 0.0)))
    lq = np.log(ft / np.clip(fq, 1e-12, None))
    sd_vq = float(np.sqrt(max(np.sum(fq * (lq - np.sum(fq * lq)) ** 2), 0.0)))
    return sd_sv, sd_vq


def true_compartments(params: dict) -> dict:
    """A subject's compartments as :func:`istlung.fit_lung` orders them.

    Parameters
    ----------
    params : dict
        Subject parameters (``tidal_fraction``, ``volume_fraction``,
        ``perfusion_fraction``).

    Returns
    -------
    dict
        ``n`` (compartments), ``sd_log_sv`` and ``sd_log_vq``
        (:func:`spread_indices`), and ``volume_fraction``,
        ``ventilation_fraction``, ``perfusion_fraction`` (arrays in
        increasing specific ventilation).
    """
    fv, ft, fq = (np.asarray(params[a], dtype=float) for _, a in FIT_FRACTIONS)
    order = np.argsort(ft / fv, kind="stable")
    sd_sv, sd_vq = spread_indices(fv, ft, fq)
    return dict(n=int(fv.size), sd_log_sv=sd_sv, sd_log_vq=sd_vq,
                **{name: np.asarray(params[a], dtype=float)[order] for name, a in FIT_FRACTIONS})


def simulate_fit(item: dict):
    """Simulate one subject at every protocol of ``item`` and fit its lung.

    Parameters
    ----------
    item : dict
        ``subject`` (Subject keyword arguments), ``protocols`` (Protocol keyword
        arguments, one per recording), ``seeds`` (one per recording),
        ``compartments`` (N), ``discard`` and ``window`` [s].

    Returns
    -------
    dict
        ``vd``, ``elv`` [L], ``qp`` [L/min], ``selected``, the two spread
        indices, and per compartment j its fractions and whether each is
        identifiable (``volume_fraction_j``, ``volume_fraction_j_identifiable``,
        ...).

    Raises
    ------
    IstlungError
        The fit fails (a numerical failure included).
    """
    subject = Subject(**item["subject"])
    recs = [simulate(subject, Protocol(**p), seed=sd, truth=False)
            for p, sd in zip(item["protocols"], item["seeds"], strict=True)]
    try:
        # simulated recordings: no analyser or flow artefacts to estimate
        fit = fit_lung(recs, compartments=item["compartments"], discard=item["discard"],
                       window=item["window"], delay=0.0, response_time=0.0,
                       flow_correction="none", ratios=False)
    except (np.linalg.LinAlgError, ArithmeticError) as exc:
        raise IstlungError(f"{type(exc).__name__}: {exc}") from None
    out = dict(vd=float(fit.vd_l), elv=float(fit.elv_l), qp=float(fit.qp_l_min),
               selected=int(fit.selected_compartments),
               sd_log_sv=float(fit.indices["sd_log_specific_ventilation"]),
               sd_log_vq=float(fit.indices["sd_log_vq"]))
    for j in range(fit.n_compartments):
        for name, _ in FIT_FRACTIONS:
            out[f"{name}_{j + 1}"] = float(fit.compartments[name].iloc[j])
            out[f"{name}_{j + 1}_identifiable"] = bool(fit.identifiable[f"{name}_{j + 1}"])
    return out


def fit_table(members: list, fits: list, n: int):
    """One row per subject of a population: the fitted lung beside the true one.

    Parameters
    ----------
    members : list of dict
        :func:`~istlung.parameters.populations.draw_population` members with
        ``group`` and ``index`` (``params`` None: an invalid draw, ``message``).
    fits : list
        Per member: the dict of :func:`simulate_fit`, a failure (``kind``,
        ``message``) or None (not fitted).
    n : int
        Compartments fitted.

    Returns
    -------
    DataFrame
        Group, index, subject, the true compartments (their number, spread
        indices [-] and, with ``n`` of them, the fractions), the fit's columns
        (``fit_...``), status and message.
    """
    rows = []
    for m_i, m in enumerate(members):
        p = m["params"]
        row = dict(group=m["group"], index=m["index"], subject=f"{m['group']}{m['index']}")
        v = fits[m_i]
        true = true_compartments(p) if p else None
        row.update(true_compartments=true["n"] if true else 0,
                   true_sd_log_sv=true["sd_log_sv"] if true else np.nan,
                   true_sd_log_vq=true["sd_log_vq"] if true else np.nan)
        for j in range(n):
            for name, _ in FIT_FRACTIONS:
                same = true is not None and true["n"] == n
                row[f"true_{name}_{j + 1}"] = float(true[name][j]) if same else np.nan
        if isinstance(v, dict):
            row.update({f"fit_{k}" if not k.endswith("_identifiable") else k: x
                        for k, x in v.items()}, status="ok", message="")
        else:
            row.update(status=getattr(v, "kind", "invalid"),
                       message=getattr(v, "message", m.get("message", "")))
        rows.append(row)
    return pd.DataFrame(rows)
