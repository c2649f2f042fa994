"""Recording: the signals a bedside system records, plus metadata and (if simulated) truth."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from os import PathLike

import numpy as np

from istlung._writers import writer
from istlung.errors import IstlungError, fail

COLUMNS = ("time_s", "flow_l_s", "volume_l", "fn2o")
_COMPUTE_LOCK = threading.Lock()  # guards the first access to deferred truths


def _field(name: str) -> property:
    """A Truth array attribute, computed on first access when deferred."""
    return property(lambda self: self._get(name), lambda self, value: self._set(name, value),
                    doc=f"``{name}`` (see the class attributes); computed on first access.")


class Truth:
    """Ground truth of a simulated run, sampled with the recording.

    Never used by the analysis. Values at samples that fall inside an engine
    step are interpolated linearly in time between the step's ends: at the
    default ``max_step`` of 0.1 s the alveolar concentrations are within about
    3e-5 of the exact solution (blood contents within 3e-6); a smaller
    ``Protocol.max_step`` tightens that. The recorded signals themselves are
    evaluated exactly at the samples.

    A truth made by :func:`istlung.simulate` is *deferred*: ``conservation``
    is known at once, the per-sample arrays are computed on first access of
    any of them (by re-running the same deterministic kernel with recording
    switched on, so the values are those an eager run gives, bit for bit) and
    then kept. Constructing ``Truth(fa=..., ...)`` with arrays gives an
    ordinary eager truth.

    Parameters
    ----------
    fa, ca, cv, ck, fi, fn2o_clean, flow_clean : ndarray, optional
        The arrays described under Attributes; those left None come from
        ``compute``.
    conservation : dict, optional
        The tracer balance (see Attributes).
    compute : callable, optional
        Returns a dict of the arrays by name; called once, on the first access
        of an array that was not given.

    Attributes
    ----------
    fa : ndarray (n, N), [fraction]
        Alveolar concentration of each compartment.
    ca, cv : ndarray (n,), [L/L]
        Systemic arterial and mixed venous tracer content.
    ck : ndarray (n, K), [L/L]
        Blood-equivalent content of each body compartment.
    fi : ndarray (n,), [fraction]
        Inspired concentration (before any analyser artefact).
    fn2o_clean : ndarray (n,), [fraction]
        Mouth concentration without analyser artefacts.
    flow_clean : ndarray (n,), [L/s]
        Mouth flow without flow noise.
    conservation : dict
        Tracer inspired, expired, initial and final content [L] and the
        relative imbalance, on the integrator's own grid (docs/model.md §8).
    """

    FIELDS = ("fa", "ca", "cv", "ck", "fi", "fn2o_clean", "flow_clean")

    def __init__(self, fa=None, ca=None, cv=None, ck=None, fi=None, fn2o_clean=None,
                 flow_clean=None, conservation: dict | None = None, *,
                 compute: Callable[[], dict] | None = None):
        self._values = dict(fa=fa, ca=ca, cv=cv, ck=ck, fi=fi, fn2o_clean=fn2o_clean,
                            flow_clean=flow_clean)
        self._compute = compute
        self.conservation = {} if conservation is None else conservation

    @property
    def deferred(self) -> bool:
        """True while some arrays are still to be computed on first access."""
        return self._compute is not None

    def _get(self, name: str):
        if self._values[name] is None and self._compute is not None:
            with _COMPUTE_LOCK:  # one computation even when threads race to the first access
                if self._compute is not None:
                    for key, value in self._compute().items():
                        if self._values[key] is None:
                            self._values[key] = value
                    self._compute = None
        return self._values[name]

    def _set(self, name: str, value) -> None:
        self._values[name] = value

    fa = _field("fa")
    ca = _field("ca")
    cv = _field("cv")
    ck = _field("ck")
    fi = _field("fi")
    fn2o_clean = _field("fn2o_clean")
    flow_clean = _field("flow_clean")

    def __repr__(self) -> str:
        state = "deferred" if self.deferred else "computed"
        rel = self.conservation.get("relative_imbalance")
        return f"Truth({state}, relative_imbalance={rel!r})"


@dataclass
class Recording:
    """Sampled mouth signals with metadata.

    Attributes
    ----------
    time_s : ndarray, [s]
        Sample times (strictly increasing).
    flow_l_s : ndarray, [L/s]
        Mouth flow, positive on inspiration.
    volume_l : ndarray, [L]
        Lung volume above its starting (relaxed) value.
    fn2o : ndarray, [fraction]
        Tracer (N2O) concentration at the mouth.
    meta : dict
        ``period`` [s], ``fs`` [Hz], ``subject``, ``protocol``, ``seed``,
        ``version`` and anything a file carried.
    truth : Truth or None
        Ground truth for simulated runs.
    """

    time_s: np.ndarray
    flow_l_s: np.ndarray
    volume_l: np.ndarray
    fn2o: np.ndarray
    meta: dict = field(default_factory=dict)
    truth: Truth | None = None

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def period(self) -> float | tuple[float, ...] | None:
        """Forcing period from the metadata [s], or None.

        A tuple for a multi-forcing recording (several sines, see
        :attr:`periods`).
        """
        p = self.periods
        if p is None:
            return None
        return p[0] if len(p) == 1 else p

    @property
    def periods(self) -> tuple[float, ...] | None:
        """Forcing periods from the metadata [s] (one for a single sine), or None."""
        p = self.meta.get("period")
        if p is None:
            return None
        if isinstance(p, str):
            p = [x for x in p.replace(",", " ").replace(";", " ").split() if x]
        return tuple(float(x) for x in np.atleast_1d(np.asarray(p, dtype=object)))

    @property
    def fs(self) -> float:
        """Sampling rate [Hz]: from metadata, else from the median sample interval."""
        if "fs" in self.meta:
            return float(self.meta["fs"])
        return float(1.0 / np.median(np.diff(self.time_s)))

    def to_frame(self):
        """The four signals as a pandas DataFrame."""
        # deferred: pandas costs 380 ms at import
        import pandas as pd

        return pd.DataFrame({c: getattr(self, c) for c in COLUMNS})

    def to_csv(self, path: str | PathLike) -> None:
        """Write the CSV format (see README): metadata lines, header, one row per sample."""
        writer("csv")(self, path)

    def to_parquet(self, path: str | PathLike) -> None:
        """Write Parquet with the same columns; metadata in the schema."""
        writer("parquet")(self, path)

    def save(self, path: str | PathLike) -> None:
        """Write CSV or Parquet, chosen by the file extension."""
        writer("path")(self, path)

    @classmethod
    def from_arrays(cls, time_s, flow_l_s, fn2o, volume_l=None, *, meta: dict | None = None,
                    period: float | None = None, fs: float | None = None) -> Recording:
        """Build a validated Recording from arrays already in istlung's units.

        Parameters
        ----------
        time_s : array_like, [s]
            Sample times: 1-D, finite, strictly increasing.
        flow_l_s : array_like, [L/s]
            Mouth flow, positive on inspiration; NaN marks a gap.
        fn2o : array_like, [fraction]
            N2O concentration at the mouth; NaN marks a gap.
        volume_l : array_like, optional, [L]
            Volume; by default the running trapezoidal integral of flow from 0
            (gaps in flow count as zero flow).
        meta : dict, optional
            Metadata (copied).
        period : float or sequence of float, optional, [s]
            Forcing period (several for a multi-forcing test), stored as
            ``meta["period"]``.
        fs : float, optional, [Hz]
            Sampling rate, stored as ``meta["fs"]``.

        Returns
        -------
        Recording
            Arrays are float64 (not copied when they already are).

        Raises
        ------
        IstlungError
            Arrays not 1-D, of unequal length or empty, a time axis that is not
            finite and strictly increasing, infinite values, bad period or fs.
        """
        meta = dict(meta or {})
        for name, value in (("period", period), ("fs", fs)):
            if value is None:
                continue
            try:
                vs = tuple(float(x) for x in np.atleast_1d(value))
            except (TypeError, ValueError):
                raise fail(name, value, "a positive finite number") from None
            if not vs or (name == "fs" and len(vs) != 1) or \
                    not all(np.isfinite(x) and x > 0 for x in vs):
                raise fail(name, value, "a positive finite number"
                           + (" (or several, for the periods of a multi-forcing test)"
                              if name == "period" else ""))
            meta[name] = vs[0] if len(vs) == 1 else vs
        t, q, v, f = _checked_signals(time_s, flow_l_s, fn2o, volume_l, source="from_arrays",
                                      where="index")
        return cls(time_s=t, flow_l_s=q, volume_l=v, fn2o=f, meta=meta)


def _checked_signals(time_s, flow_l_s, fn2o, volume_l=None, *, source: str, where: str):
    """Validate the signals; return float64 (time, flow, volume, fn2o).

    ``where`` names a position in messages: "data row" counts from 1,
    "index" from 0. The volume is integrated from flow when None.
    """
    base = 1 if where == "data row" else 0
    arrays = {}
    for name, value in (("time", time_s), ("flow", flow_l_s), ("N2O", fn2o),
                        ("volume", volume_l)):
        if value is None:
            continue
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise IstlungError(f"{source}: {name} is not numeric") from None
        if a.ndim != 1:
            raise IstlungError(f"{source}: {name} must be 1-D, got shape {a.shape}")
        arrays[name] = a
    n = arrays["time"].size
    for name, a in arrays.items():
        if a.size != n:
            raise IstlungError(f"{source}: {name} has {a.size} samples but time has {n}; "
                               "every signal needs one value per sample")
    if n == 0:
        raise IstlungError(f"{source}: no samples")
    t = arrays["time"]
    bad = ~np.isfinite(t)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise IstlungError(f"{source}: time is missing or not finite at {where} {i + base}")
    if n >= 2:
        dt = np.diff(t)
        nonpos = dt <= 0
        if nonpos.any():
            i = int(np.flatnonzero(nonpos)[0])
            raise IstlungError(
                f"{source}: time is not strictly increasing at {where} {i + 1 + base} "
                f"({t[i]:g} s then {t[i + 1]:g} s)")
        del dt, nonpos
    for name in ("flow", "N2O", "volume"):
        a = arrays.get(name)
        if a is not None and np.isinf(a).any():
            i = int(np.flatnonzero(np.isinf(a))[0])
            raise IstlungError(f"{source}: {name} is infinite at {where} {i + base}; "
                               "use NaN (an empty cell) for a gap")
    q, f = arrays["flow"], arrays["N2O"]
    v = arrays.get("volume")
    if v is None:
        v = np.empty_like(q)
        v[0] = 0.0
        if n >= 2:
            q0 = np.nan_to_num(q)
            np.cumsum(0.5 * (q0[1:] + q0[:-1]) * np.diff(t), out=v[1:])
    return t, q, v, f
