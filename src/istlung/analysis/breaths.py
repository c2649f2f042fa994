"""Breath detection and the per-breath table (docs/model.md §10.1-10.2).

Two small steps, each usable alone (NeuroKit2 style):

* :func:`detect_breaths` finds complete breaths from the sign of the mouth flow,
  with hysteresis and minimum phase durations;
* :func:`breath_table` integrates volumes and tracer amounts breath by breath;
  :func:`fresh_inspired_integral` gives the tracer inspired in the first
  ``V_I - V_D`` litres of each inspiration (the tidal method's fresh gas).

Integration convention (used by every quantity here)
---------------------------------------------------
Flow and ``flow * F`` are integrated by the trapezoidal rule on the samples.
Phase boundaries are the zero crossings of the linearly interpolated flow: the
crossing between the last non-positive sample and the first positive one
starts an inspiration, the crossing between the last non-negative sample and
the first negative one starts an expiration. The sample interval holding a
crossing is split there (the flow, and so ``flow * F``, is zero at the
crossing), so that ``V_I - V_E`` of a breath is exactly the trapezoidal
integral of the flow over the breath. Volumes are signed integrals over the
phase (``V_E`` is minus the integral over expiration), so flow noise averages
out instead of being rectified.

For a flow that jumps at a phase switch (the simulator's square inspiratory
flow) the trapezoid cannot be exact: the interval holding the jump is shared
between the phases in proportion to the flow values either side. The error is
first order in the sample interval and bounded by ``|V̇| dt`` per boundary;
for the ``normal`` subject at 100 Hz it is -0.19 % of ``V_I`` (see
``tests/unit/test_breaths.py``).

The arithmetic runs in compiled kernels (:mod:`istlung.analysis._kernels`),
one pass over the samples for the detection, the cumulative integrals and
the per-breath values; the functions here check their arguments and wrap
the kernels' arrays. :func:`breath_arrays` is :func:`breath_table` without
the DataFrame (a :class:`BreathArrays`), for callers that only read columns.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from istlung.analysis import _kernels as K
from istlung.errors import IstlungError

#: Default hysteresis as a fraction of the robust flow range (1st-99th percentile).
HYSTERESIS_FRACTION = 0.02

#: Default share of the expired volume whose samples define the end-tidal value.
END_TIDAL_FRACTION = 0.05

BREATH_COLUMNS = ("i_insp", "i_exp", "i_end")

#: Columns of :func:`breath_table`, in order.
TABLE_COLUMNS = BREATH_COLUMNS + ("t_start", "t_exp", "t_end", "duration_s", "vi_l", "ve_l",
                                  "fet", "fe_mixed", "fi_int_l", "fi_end", "fi_mean", "valid")

_EMPTY = np.zeros(0)


class BreathArrays:
    """A breath table as NumPy arrays: the columns of :func:`breath_table`.

    Reads like the DataFrame for what the analysis needs (``tab["vi_l"]``,
    ``len(tab)``, ``"fresh_l" in tab``, ``tab["fresh_l"] = ...``, ``attrs``);
    :meth:`to_frame` gives the DataFrame.

    Parameters
    ----------
    columns : dict
        Column name -> 1-D array, all of one length (the breaths).
    attrs : dict, optional
        Metadata carried to the DataFrame's ``attrs``.
    """

    def __init__(self, columns: dict, attrs: dict | None = None) -> None:
        self._columns = dict(columns)
        self.attrs = dict(attrs or {})
        first = next(iter(self._columns.values()), _EMPTY)
        self._n = int(np.shape(first)[0])

    def __len__(self) -> int:
        return self._n

    def __contains__(self, name) -> bool:
        return name in self._columns

    def __getitem__(self, name):
        if isinstance(name, str):
            return self._columns[name]
        raise IstlungError("BreathArrays is indexed by column name; use to_frame() for "
                           "row selection")

    def __setitem__(self, name: str, values) -> None:
        values = np.asarray(values)
        if values.shape != (self._n,):
            raise IstlungError(f"column {name!r} has shape {values.shape}: the table has "
                               f"{self._n} rows")
        self._columns[name] = values

    def keys(self):
        """Column names, in order."""
        return self._columns.keys()

    @property
    def columns(self) -> list[str]:
        """Column names, in order."""
        return list(self._columns)

    def take(self, a: int, b: int) -> BreathArrays:
        """Rows ``a .. b-1`` (views of the arrays)."""
        return BreathArrays({k: v[a:b] for k, v in self._columns.items()}, self.attrs)

    def to_frame(self) -> pd.DataFrame:
        """The table as a pandas DataFrame (columns copied), ``attrs`` included."""
        out = pd.DataFrame({k: np.array(v) for k, v in self._columns.items()})
        out.attrs.update(self.attrs)
        return out

    def __repr__(self) -> str:
        return f"BreathArrays({self._n} breaths; columns {', '.join(self._columns)})"


# --------------------------------------------------------------------------- validation


def _signals(time_s, flow_l_s, fn2o=None) -> tuple[np.ndarray, ...]:
    """Return contiguous float arrays; check shapes and the time axis."""
    t = np.ascontiguousarray(time_s, dtype=float)
    q = np.ascontiguousarray(flow_l_s, dtype=float)
    out = [t, q]
    names = ["time_s", "flow_l_s"]
    if fn2o is not None:
        out.append(np.ascontiguousarray(fn2o, dtype=float))
        names.append("fn2o")
    if t.ndim != 1 or t.size < 3:
        raise IstlungError(f"time_s has shape {t.shape}: it must be 1-D with at least 3 samples")
    for name, x in zip(names[1:], out[1:], strict=True):
        if x.shape != t.shape:
            raise IstlungError(f"{name} has shape {x.shape} but time_s has shape {t.shape}: "
                               "the signals must have one value per sample")
    if not np.all(np.diff(t) > 0.0):
        raise IstlungError(TIME_AXIS_ERROR)
    return tuple(out)


#: Message for a time axis that is not finite and strictly increasing.
TIME_AXIS_ERROR = "time_s must be finite and strictly increasing"


def _breath_indices(breaths, n_samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        # copies: writable like the arrays of analyse and the trend, so that the
        # kernels are compiled (and cached) once for all callers
        i0, i1, i2 = (np.array(breaths[c], dtype=np.int64) for c in BREATH_COLUMNS)
    except (KeyError, TypeError, ValueError) as exc:
        raise IstlungError("breaths must be the table of detect_breaths, with integer "
                           f"columns {', '.join(BREATH_COLUMNS)}") from exc
    if i0.size and (i0.min() < 1 or i2.max() >= n_samples or np.any(i1 <= i0)
                    or np.any(i2 <= i1)):
        raise IstlungError("breaths do not match the signals: need 1 <= i_insp < i_exp < "
                           f"i_end < {n_samples} (the number of samples)")
    return i0, i1, i2


def breath_volume(volume_l, t: np.ndarray) -> tuple[np.ndarray, bool]:
    """The volume signal as the kernels take it, and whether the integrals use it."""
    if volume_l is None:
        return _EMPTY, False
    v = np.ascontiguousarray(volume_l, dtype=float)
    if v.shape != t.shape or not K.volume_usable(t, v):
        return _EMPTY, False
    return v, True


# --------------------------------------------------------------------------- detection


def detect_breaths(time_s, flow_l_s, *, hysteresis: float | None = None,
                   min_phase_s: float = 0.2) -> pd.DataFrame:
    """Find the complete breaths of a mouth-flow signal.

    A Schmitt trigger on the flow: the phase switches to inspiration when the
    flow rises above ``+h`` and to expiration when it falls below ``-h``; in
    between the phase is held. Each switch is moved back to the zero crossing
    that precedes it (the first sample of the positive, resp. negative, run
    that reaches the threshold). Phases shorter than ``min_phase_s`` are then
    removed, shortest first, by merging them into the surrounding phase (a
    noise blip inside an expiration disappears with the spurious switch back).
    A breath runs from one observed expiration-to-inspiration switch to the
    next; the stretches before the first and after the last such switch are
    partial breaths and are dropped (a recording that starts at the very start
    of an inspiration still loses that first breath, because its start was not
    observed).

    Parameters
    ----------
    time_s : array, [s]
        Strictly increasing sample times.
    flow_l_s : array, [L/s]
        Mouth flow, positive on inspiration. NaN samples carry no phase
        information: the trigger holds its phase across them (the breath that
        contains them is marked invalid by :func:`breath_table`).
    hysteresis : float, optional, [L/s]
        Threshold ``h``. Default: ``0.02`` times the robust flow range, the
        difference of the 99th and 1st percentiles of the finite flow samples
        (0.021 L/s for the ``normal`` subject; see :data:`HYSTERESIS_FRACTION`).
        Percentiles rather than the extremes, so that spikes do not set it.
    min_phase_s : float, [s]
        Shortest inspiration or expiration accepted.

    Returns
    -------
    pandas.DataFrame
        One row per complete breath, integer columns ``i_insp`` (first sample
        of the inspiration), ``i_exp`` (first sample of the expiration) and
        ``i_end`` (first sample of the next inspiration). ``attrs`` holds the
        ``hysteresis`` used [L/s].

    Raises
    ------
    IstlungError
        Mismatched arrays, a non-increasing time axis, or a negative or
        non-finite ``hysteresis`` / ``min_phase_s``.
    """
    i0, i1, i2, h = detect_breath_arrays(time_s, flow_l_s, hysteresis=hysteresis,
                                         min_phase_s=min_phase_s)
    return breaths_frame(i0, i1, i2, h)


def detect_breath_arrays(time_s, flow_l_s, *, hysteresis: float | None = None,
                         min_phase_s: float = 0.2):
    """:func:`detect_breaths` without the DataFrame: ``(i_insp, i_exp, i_end,
    hysteresis)``, three int64 arrays and the hysteresis used [L/s]."""
    t, q = _signals(time_s, flow_l_s)
    h = _detect_options(hysteresis, min_phase_s)
    i0, i1, i2, h, _ = K.hysteresis_detect(t, q, h, HYSTERESIS_FRACTION, float(min_phase_s))
    return i0, i1, i2, float(h)


def _detect_options(hysteresis, min_phase_s) -> float:
    """Checked ``min_phase_s``; the hysteresis [L/s], NaN for the default."""
    if not np.isfinite(min_phase_s) or min_phase_s < 0.0:
        raise IstlungError(f"min_phase_s = {min_phase_s!r} is invalid: must be a finite "
                           "number >= 0 [s]")
    if hysteresis is None:
        return float("nan")
    h = float(hysteresis)
    if not np.isfinite(h) or h < 0.0:
        raise IstlungError(f"hysteresis = {hysteresis!r} is invalid: must be a finite "
                           "number >= 0 [L/s]")
    return h


def breaths_frame(i0, i1, i2, hysteresis: float) -> pd.DataFrame:
    """The :func:`detect_breaths` table of the breath boundaries ``i0, i1, i2``."""
    # one int64 block (pandas copies it into contiguous columns): a third of the
    # time of a frame from a dict of columns
    out = pd.DataFrame(np.column_stack((np.asarray(i0, dtype=np.int64),
                                        np.asarray(i1, dtype=np.int64),
                                        np.asarray(i2, dtype=np.int64))).reshape(-1, 3),
                       columns=list(BREATH_COLUMNS))
    out.attrs["hysteresis"] = hysteresis
    return out


# --------------------------------------------------------------------------- integration


def zero_crossing(t: np.ndarray, qz: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Zero crossing time [s] of the flow ``qz`` (no NaNs) interpolated linearly in
    each sample interval ``[k-1, k]`` (clipped to the interval)."""
    qa, qb = qz[k - 1], qz[k]
    den = qa - qb
    frac = np.divide(qa, den, out=np.zeros_like(qa, dtype=float), where=den != 0.0)
    return t[k - 1] + (t[k] - t[k - 1]) * np.clip(frac, 0.0, 1.0)


def volume_after_crossing(q_before: np.ndarray, dv: np.ndarray) -> np.ndarray:
    """Volume [L] moved from a flow crossing in ``[k-1, k]`` to sample ``k``.

    ``q_before`` is the flow at sample ``k-1`` and ``dv`` the volume change
    over the interval. The volume is extreme at the crossing (a maximum when
    inspiration ends, a minimum when it starts), so it is taken as the more
    extreme of the two samples: exact when the flow jumps between them,
    within ``|V̇| dt / 8`` when it passes zero smoothly.
    """
    return np.where(q_before > 0.0, np.minimum(dv, 0.0), np.maximum(dv, 0.0))


class Integrals:
    """Cumulative integrals of flow and flow*F of one recording, computed once.

    ``cq[k]`` / ``cqf[k]`` integrate from sample 0 to sample ``k`` (up to the
    last sample a breath uses) with non-finite flow or F samples counted as
    zero; ``bad`` lists those samples. Without a volume signal both are
    trapezoidal in time and the partial pieces at a crossing in the interval
    ``[k-1, k]`` are triangles (zero at the crossing). With a volume signal
    ``v`` (the lung volume at the samples) the volume moved is read from it
    (``cq = v - v[0]``, the flow trapezoid where ``v`` has a gap), the tracer
    is ``∫ F dV`` by the trapezoidal rule in F, and the volume at a crossing
    is the extreme of its two neighbours (:func:`volume_after_crossing`); this
    is exact for a flow that jumps between samples (a square inspiratory flow
    sampled at 10 Hz), where the trapezoid in time is not.

    Parameters
    ----------
    t, q, f : ndarray, [s], [L/s], [fraction]
        Contiguous float signals of one length (checked by the caller).
    volume_l : array, optional, [L]
        Lung volume at the samples.
    stop : int, optional
        Integrate the samples ``0 .. stop-1`` only (default all).
    """

    def __init__(self, t: np.ndarray, q: np.ndarray, f: np.ndarray, volume_l=None,
                 stop: int | None = None) -> None:
        self.t, self.q, self.f = t, q, f
        self.v, self.use_v = breath_volume(volume_l, t)
        stop = t.size if stop is None else int(stop)
        self.cq, self.cqf, self.bad = K.cumulative(t, q, f, self.v, self.use_v, stop)

    @classmethod
    def of_arrays(cls, t, q, f, v, use_v: bool, cq, cqf, bad) -> Integrals:
        """The integrals a kernel pass computed already (``v``, ``use_v`` from
        :func:`breath_volume`)."""
        self = cls.__new__(cls)
        self.t, self.q, self.f, self.v, self.use_v = t, q, f, v, bool(use_v)
        self.cq, self.cqf, self.bad = cq, cqf, bad
        return self

    def _args(self):
        return self.t, self.q, self.f, self.v, self.use_v, self.cq, self.cqf, self.bad

    def table(self, i0, i1, i2, end_tidal_fraction: float = END_TIDAL_FRACTION,
              end_inspired_fraction: float = END_TIDAL_FRACTION,
              end_tidal_guard: int = 0) -> BreathArrays:
        """:func:`breath_arrays` of the breaths ``(i0, i1, i2)`` (checked indices)."""
        vals, valid = K.table(*self._args(), i0, i1, i2, float(end_tidal_fraction),
                              float(end_inspired_fraction), int(end_tidal_guard))
        return table_arrays(i0, i1, i2, vals, valid, end_tidal_fraction,
                            end_inspired_fraction)

    def fresh(self, i0, i1, i2, vd: float) -> np.ndarray:
        """:func:`fresh_inspired_integral` of the breaths ``(i0, i1, i2)`` [L]."""
        return K.fresh(*self._args(), i0, i1, i2, float(vd))


def table_arrays(i0, i1, i2, vals, valid, end_tidal_fraction: float,
                 end_inspired_fraction: float) -> BreathArrays:
    """The :class:`BreathArrays` of the kernel's per-breath floats ``vals``
    (rows :data:`~istlung.analysis._kernels.TABLE_FLOATS`) and validity."""
    cols = {"i_insp": i0, "i_exp": i1, "i_end": i2}
    for name, row in _TABLE_ROWS:
        cols[name] = vals[row] if row >= 0 else cols["t_end"] - cols["t_start"]
    cols["valid"] = valid
    return BreathArrays(cols, {"end_tidal_fraction": float(end_tidal_fraction),
                               "end_inspired_fraction": float(end_inspired_fraction)})


# the float columns of the table in order, each with its row of the kernel's block
# (-1: the duration, computed from the times before it)
_TABLE_ROWS = tuple((name, K.TABLE_FLOATS.index(name) if name != "duration_s" else -1)
                    for name in TABLE_COLUMNS[3:-1])


def _fractions(end_tidal_fraction: float, end_inspired_fraction: float) -> None:
    for name, frac in (("end_tidal_fraction", end_tidal_fraction),
                       ("end_inspired_fraction", end_inspired_fraction)):
        if not (np.isfinite(frac) and 0.0 < frac <= 1.0):
            raise IstlungError(f"{name} = {frac!r} is invalid: must lie in (0, 1]")


def breath_table(time_s, flow_l_s, fn2o, breaths, *,
                 end_tidal_fraction: float = END_TIDAL_FRACTION,
                 end_inspired_fraction: float = END_TIDAL_FRACTION,
                 volume_l=None, end_tidal_guard: int = 0) -> pd.DataFrame:
    """Per-breath volumes, times and tracer concentrations.

    Parameters
    ----------
    time_s : array, [s]
        Strictly increasing sample times.
    flow_l_s : array, [L/s]
        Mouth flow, positive on inspiration.
    fn2o : array, [fraction]
        Mouth tracer concentration, aligned with the flow.
    breaths : DataFrame
        Output of :func:`detect_breaths`.
    end_tidal_fraction : float, [-]
        The end-tidal value ``F_E'`` is the mean of the samples in the last
        ``end_tidal_fraction`` of the breath's expired volume (default 0.05,
        a short end-expiratory window in the spirit of the ERS/ATS inert-gas
        washout consensus: late enough to be free of deadspace gas, short
        enough to be timed at the breath's end: 0.05 of 0.7 L spans the last
        0.6 s of the ``normal`` subject's expiration). The last expiratory
        sample is always included. Must lie in (0, 1].
    end_inspired_fraction : float, [-]
        Likewise, ``F_I,end`` (``fi_end``) is the mean of the samples in the
        last ``end_inspired_fraction`` of the inspired volume (default 0.05:
        10 samples for the ``normal`` subject at 100 Hz, last sample always
        included). A single sample would make the Bohr regression's
        regressor as noisy as one analyser reading, and the regression
        through the origin attenuates with regressor noise (errors in
        variables); with F sinusoidal over minutes, the window's 0.1 s lag is
        negligible.
    end_tidal_guard : int
        Samples left out at the very end of each expiration for ``fet``: after
        a delay correction that falls between samples, the last expiratory
        sample is interpolated with the next inspiration's gas (1 then keeps
        it out; default 0).
    volume_l : array, optional, [L]
        Lung volume at the samples (a recording's volume column). When given,
        volumes are read from it instead of integrating the flow (see
        :class:`_Integrals`): exact at low sampling rates, where a flow that
        changes abruptly at the phase switch is poorly integrated.

    Returns
    -------
    pandas.DataFrame
        One row per breath, columns

        * ``i_insp``, ``i_exp``, ``i_end`` : sample indices (from ``breaths``);
        * ``t_start``, ``t_exp``, ``t_end`` [s]: interpolated zero crossings
          starting the inspiration, the expiration and the next inspiration;
        * ``duration_s`` [s]: ``t_end - t_start``;
        * ``vi_l``, ``ve_l`` [L]: inspired and expired volume;
        * ``fet`` [fraction]: end-tidal concentration ``F_E'``;
        * ``fe_mixed`` [fraction]: mixed expired ``F_Ē = -∫ V̇ F dt / V_E``
          over the expiration (``|V̇| = -V̇`` there; signed so noise cancels);
        * ``fi_int_l`` [L]: inspired tracer ``∫ V̇ F dt`` over the inspiration;
        * ``fi_end`` [fraction]: end-inspiratory F (see ``end_inspired_fraction``);
        * ``fi_mean`` [fraction]: ``fi_int_l / vi_l``;
        * ``valid`` : False if any flow or F sample the breath uses (from the
          sample before ``i_insp`` to ``i_end``) is not finite, or if a volume
          is not positive. Quantities of invalid breaths may be NaN.
    """
    return breath_arrays(time_s, flow_l_s, fn2o, breaths,
                         end_tidal_fraction=end_tidal_fraction,
                         end_inspired_fraction=end_inspired_fraction, volume_l=volume_l,
                         end_tidal_guard=end_tidal_guard).to_frame()


def breath_arrays(time_s, flow_l_s, fn2o, breaths, *,
                  end_tidal_fraction: float = END_TIDAL_FRACTION,
                  end_inspired_fraction: float = END_TIDAL_FRACTION,
                  volume_l=None, end_tidal_guard: int = 0) -> BreathArrays:
    """:func:`breath_table` as a :class:`BreathArrays` (the same columns and
    numbers, no DataFrame); same parameters."""
    t, q, f = _signals(time_s, flow_l_s, fn2o)
    _fractions(end_tidal_fraction, end_inspired_fraction)
    i0, i1, i2 = _breath_indices(breaths, t.size)
    stop = int(i2.max()) + 1 if i2.size else 0
    ig = Integrals(t, q, f, volume_l, stop)
    return ig.table(i0, i1, i2, end_tidal_fraction, end_inspired_fraction,
                    int(end_tidal_guard))


def fresh_inspired_integral(time_s, flow_l_s, fn2o, breaths, vd: float, *,
                            volume_l=None) -> np.ndarray:
    """Tracer inspired with the first ``V_I - V_D`` litres of each inspiration.

    The cumulative inspired volume and tracer (``∫ V̇ F dt``) are known at the
    inspiration's start crossing, at each inspiratory sample and at its end
    crossing (trapezoidal rule, see the module notes); the point where the
    inspired volume reaches ``V_I - V_D`` is found between two of these nodes
    and the tracer integral is interpolated linearly in volume there (exact
    when F is constant across that sample interval). The inspired volume is
    made non-decreasing (running maximum) so that a noisy flow cannot produce
    two crossings.

    Parameters
    ----------
    time_s, flow_l_s, fn2o : array
        Sample times [s], mouth flow [L/s] and tracer concentration
        [fraction], as for :func:`breath_table`.
    breaths : DataFrame
        Output of :func:`detect_breaths` (or :func:`breath_table`).
    vd : float, [L]
        Serial deadspace.
    volume_l : array, optional, [L]
        Lung volume at the samples (see :func:`breath_table`).

    Returns
    -------
    ndarray, [L]
        ``∫_fresh V̇ F dt`` per breath: 0 where ``V_I <= V_D``, the whole
        inspired tracer where ``V_D <= 0``, NaN for breaths with non-finite
        samples.
    """
    t, q, f = _signals(time_s, flow_l_s, fn2o)
    vd = float(vd)
    if not np.isfinite(vd):
        raise IstlungError(f"vd = {vd!r} is invalid: must be a finite number [L]")
    i0, i1, i2 = _breath_indices(breaths, t.size)
    if i0.size == 0:
        return np.zeros(0)
    ig = Integrals(t, q, f, volume_l, int(i2.max()) + 1)
    return ig.fresh(i0, i1, i2, vd)


def fresh_per_row(fresh, table) -> np.ndarray:
    """The fresh-gas integrals [L] as a float array, one per row of ``table``, or
    an error naming the mismatch."""
    fresh = np.asarray(fresh, dtype=float)
    if fresh.shape != (len(table),):
        raise IstlungError(f"fresh has {fresh.size} values but the breath table has "
                           f"{len(table)} rows")
    return fresh
