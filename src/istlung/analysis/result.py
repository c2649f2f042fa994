"""ISTResult: what an IST analysis recovers, with its uncertainty and diagnostics."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

#: Keys every :meth:`ISTResult.to_dict` has (``period_s`` and ``window_s`` are extra).
RESULT_KEYS = ("vd_l", "elv_l", "qp_l_min", "vd_se_l", "elv_se_l", "qp_se_l_min", "n_breaths",
               "method", "warnings")


def _json_float(x) -> float | None:
    """A plain float, or None for a missing or non-finite value (JSON has no NaN)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass
class ISTResult:
    """Result of :func:`istlung.analysis.analyse`.

    Attributes
    ----------
    vd : float, [L]
        Serial deadspace.
    elv : float, [L]
        Effective lung volume.
    qp : float, [L/min]
        Pulmonary capillary blood flow.
    vd_se, elv_se : float, [L]
        Standard errors of ``vd`` and ``elv``.
    qp_se : float, [L/min]
        Standard error of ``qp``.
    method : str
        ``"tidal"``, ``"sinusoid"`` or ``"model"``.
    period : float, [s]
        Forcing period analysed.
    n_breaths : int
        Valid breaths in the analysis window.
    window : tuple of float, [s]
        Start and end time of the analysis window.
    breaths : pandas.DataFrame or None
        Breath table of the window (see
        :func:`~istlung.analysis.breaths.breath_table`), invalid breaths included.
        The classic methods keep it as arrays
        (:class:`~istlung.analysis.breaths.BreathArrays`) and build the
        DataFrame on first access.
    diagnostics : dict
        Fit diagnostics (r2, rmse, number of equations, ...), method specific.
    warnings : list of str
        Everything the analysis found questionable; empty when all is well.
        A warning starting ``"unreliable:"`` makes the result unreliable.
    quality : {"good", "check", "unreliable"}
        ``"good"``: no warning; ``"check"``: warnings to read before using the
        result; ``"unreliable"``: the result should not be used (a failed or
        poor fit, methods that disagree, an impossible value).
    notes : list of str
        What was done to the recording (corrections, the window chosen).
    conditioning : dict
        The conditioning applied: ``delay_s``, ``response_time_s`` [s],
        ``flow_offset_l_s`` [L/s], ``expiratory_gain``, ``volume_balance_pct``
        [%], ... (see :func:`istlung.analysis.conditioning.condition`).
    methods : dict
        Method name -> :meth:`summary` of each method run (``"auto"`` runs the
        model-based and the tidal method).
    period_source : str
        Where :attr:`period` came from: ``"given"``, ``"metadata"`` (the
        recording's ``meta['period']``) or ``"estimated from the inspired
        concentration: 59.98 +- 0.05 s"`` (see
        :func:`~istlung.analysis.period.estimate_period`).
    """

    vd: float
    elv: float
    qp: float
    vd_se: float
    elv_se: float
    qp_se: float
    method: str
    period: float
    n_breaths: int
    window: tuple[float, float]
    breaths: Any = None
    diagnostics: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    quality: str = "good"
    notes: list[str] = field(default_factory=list)
    conditioning: dict = field(default_factory=dict)
    methods: dict = field(default_factory=dict)
    period_source: str = "given"

    @property
    def delay_s(self) -> float:
        """Analyser transport delay removed before the analysis [s]."""
        return float(self.conditioning.get("delay_s", self.diagnostics.get("delay_s", 0.0)))

    @property
    def response_time_s(self) -> float:
        """First-order analyser time constant corrected before the analysis [s]."""
        return float(self.conditioning.get("response_time_s", 0.0))

    def summary(self) -> dict:
        """The values of this method alone: ``vd_l``, ``elv_l``, ``qp_l_min`` and SEs."""
        return {
            "vd_l": _json_float(self.vd), "elv_l": _json_float(self.elv),
            "qp_l_min": _json_float(self.qp), "vd_se_l": _json_float(self.vd_se),
            "elv_se_l": _json_float(self.elv_se), "qp_se_l_min": _json_float(self.qp_se),
            "n_breaths": int(self.n_breaths), "warnings": [str(w) for w in self.warnings],
        }

    def to_dict(self) -> dict:
        """JSON-ready summary.

        Returns
        -------
        dict
            ``vd_l``, ``elv_l``, ``qp_l_min``, ``vd_se_l``, ``elv_se_l``,
            ``qp_se_l_min`` (floats, None if not finite), ``n_breaths`` (int),
            ``method`` (str), ``warnings`` (list of str), and the extras
            ``period_s`` [s], ``period_source`` (``"given"``, ``"metadata"``
            or the estimate, see :attr:`period_source`), ``window_s``
            ([start, end] [s]), ``quality``,
            ``delay_s`` and ``response_time_s`` [s], ``notes``,
            ``conditioning`` (dict) and ``methods`` (method -> summary).
        """
        return {
            "vd_l": _json_float(self.vd),
            "elv_l": _json_float(self.elv),
            "qp_l_min": _json_float(self.qp),
            "vd_se_l": _json_float(self.vd_se),
            "elv_se_l": _json_float(self.elv_se),
            "qp_se_l_min": _json_float(self.qp_se),
            "n_breaths": int(self.n_breaths),
            "method": str(self.method),
            "warnings": [str(w) for w in self.warnings],
            "period_s": _json_float(self.period),
            "period_source": str(self.period_source),
            "window_s": [_json_float(self.window[0]), _json_float(self.window[1])],
            "quality": str(self.quality),
            "delay_s": _json_float(self.delay_s),
            "response_time_s": _json_float(self.response_time_s),
            "notes": [str(n) for n in self.notes],
            "conditioning": {str(k): (_json_float(v) if isinstance(v, float) else v)
                             for k, v in self.conditioning.items()},
            "methods": dict(self.methods),
        }

    def __str__(self) -> str:
        t0, t1 = self.window
        lines = [
            f"IST result ({self.method} method, period {self.period:g} s, "
            f"window {t0:g}-{t1:g} s, {self.n_breaths} breaths)",
            f"  period: {self.period_source}",
            f"  VD  = {self.vd:.4f} ± {self.vd_se:.4f} L",
            f"  ELV = {self.elv:.3f} ± {self.elv_se:.3f} L",
            f"  Qp  = {self.qp:.3f} ± {self.qp_se:.3f} L/min",
            f"  quality: {self.quality}",
        ]
        if self.warnings:
            lines.append("  warnings:")
            lines.extend(f"    - {w}" for w in self.warnings)
        else:
            lines.append("  warnings: none")
        return "\n".join(lines)


def _get_breaths(self):
    table = self.__dict__.get("_breaths")
    if table is not None and not isinstance(table, pd.DataFrame) and hasattr(table, "to_frame"):
        table = table.to_frame()
        self.__dict__["_breaths"] = table
    return table


def _set_breaths(self, table) -> None:
    self.__dict__["_breaths"] = table


# the breath table is built as a DataFrame on first access (the dataclass field keeps
# its name, default and place in __init__; its value lives in __dict__["_breaths"])
ISTResult.breaths = property(_get_breaths, _set_breaths, doc="Breath table of the window "
                             "(pandas.DataFrame or None), built on first access.")
