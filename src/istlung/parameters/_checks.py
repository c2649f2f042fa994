"""The validators of istlung's inputs: parameter objects, studies and their run options.

Each returns the value checked (converted) or raises one
:class:`~istlung.errors.IstlungError` built by :func:`~istlung.errors.fail`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

from istlung.errors import IstlungError, fail

FRACTION_TOL = 1e-6


def number(name: str, value: object, unit: str = "") -> float:
    """Return ``value`` as a finite float or raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise fail(name, value, f"must be a finite number{_u(unit)}")
    v = float(value)
    if not math.isfinite(v):
        raise fail(name, v, f"must be a finite number{_u(unit)}")
    return v


def count(name: str, value: object, minimum: int = 1) -> int:
    """Return ``value`` as an int >= ``minimum`` (a whole float too) or raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if not (isinstance(value, float) and value.is_integer()):
            raise fail(name, value, f"must be a whole number >= {minimum}")
    v = int(value)
    if v < minimum:
        raise fail(name, v, f"must be >= {minimum}")
    return v


def bounded(name: str, value, lo: float = 0.0, hi: float = math.inf) -> float:
    """Return ``value`` (anything :class:`float` reads) as a finite float in ``[lo, hi]``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise fail(name, value, "must be a number") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise fail(name, v, f"must be a finite number in [{lo:g}, {hi:g}]")
    return v


def positive(name: str, value: object, unit: str = "") -> float:
    v = number(name, value, unit)
    if v <= 0.0:
        raise fail(name, v, f"must be > 0{_u(unit)}")
    return v


def nonnegative(name: str, value: object, unit: str = "") -> float:
    v = number(name, value, unit)
    if v < 0.0:
        raise fail(name, v, f"must be >= 0{_u(unit)}")
    return v


def in_range(name: str, value: object, lo: float, hi: float, unit: str = "",
             lo_open: bool = False, hi_open: bool = False) -> float:
    v = number(name, value, unit)
    bad_lo = v <= lo if lo_open else v < lo
    bad_hi = v >= hi if hi_open else v > hi
    if bad_lo or bad_hi:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        raise fail(name, v, f"must lie in {left}{lo:g}, {hi:g}{right}{_u(unit)}")
    return v


def physiological(name: str, value: float, lo: float, hi: float, unit: str = "", *,
                  mistakes: Sequence[tuple[float, str]] = (),
                  what: str = "physiological range") -> float:
    """Refuse a value outside ``[lo, hi]``, naming the likely unit mistake.

    Parameters
    ----------
    name : str
        Parameter name.
    value : float
        The value, already checked to be a finite number.
    lo, hi : float
        Inclusive bounds, in ``unit``.
    unit : str
        Unit of the value and the bounds ("" for a plain fraction).
    mistakes : sequence of (factor, unit)
        Likely unit mistakes, in the order they are tried: a value given in
        ``unit`` of the pair reads ``factor`` times too large here (mL for L:
        1000; percent for a fraction: 100; breaths/s for breaths/min: 1/60).
        The first whose corrected value ``value / factor`` lies in range is
        named in the message.
    what : str
        How the range is called in the message.

    Returns
    -------
    float
        ``value``.

    Raises
    ------
    IstlungError
        ``vt = 700 L is outside the physiological range 0.05–5 L: was it
        given in mL? (0.7 L)``.
    """
    v = float(value)
    if lo <= v <= hi:
        return v
    u = f" {unit}" if unit else ""
    msg = f"{name} = {v:g}{u} is outside the {what} {lo:g}–{hi:g}{u}"
    for factor, given in mistakes:
        c = v / factor
        if lo <= c <= hi:
            msg += f": was it given in {given}? ({c:.4g}{u})"
            break
    raise IstlungError(msg)


def vector(name: str, value: object, *, length: int | None = None,
           strictly_positive: bool = False, sums_to_one: bool = False) -> tuple[float, ...]:
    """Validate a sequence of non-negative finite numbers."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise fail(name, value, "must be a list of numbers")
    vals = []
    for i, x in enumerate(value):
        v = number(f"{name}[{i}]", x)
        if strictly_positive and v <= 0.0:
            raise fail(f"{name}[{i}]", v, "must be > 0")
        if v < 0.0:
            raise fail(f"{name}[{i}]", v, "must be >= 0")
        vals.append(v)
    if not vals:
        raise fail(name, list(value), "must hold at least one value")
    if length is not None and len(vals) != length:
        raise IstlungError(
            f"{name} has {len(vals)} values but must have {length}, one per compartment"
        )
    if sums_to_one and abs(sum(vals) - 1.0) > FRACTION_TOL:
        raise fail(name, vals, f"must sum to 1 within {FRACTION_TOL:g} (sums to {sum(vals):.9g})")
    return tuple(vals)


def scheduler_address(address) -> str:
    """Validate a Dask scheduler address ``tcp://HOST:PORT``; return it stripped.

    Raises
    ------
    IstlungError
        Not of the form ``tcp://HOST:PORT`` with a port in 1-65535.
    """
    a = str(address).strip()
    m = re.fullmatch(r"tcp://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})", a)
    if m is None or not 1 <= int(m.group(2)) <= 65535:
        raise IstlungError(f"scheduler = {str(address)!r} is invalid: give the Dask scheduler "
                           "address as tcp://HOST:PORT (e.g. tcp://10.0.0.5:8786)")
    return a


def _u(unit: str) -> str:
    return f" [{unit}]" if unit else ""
