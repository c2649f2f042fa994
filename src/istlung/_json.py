"""JSON of istlung's results and metadata: one conversion to plain data.

JSON knows dicts with string keys, lists, strings, numbers, booleans and
null. :func:`plain` turns what istlung's results and metadata hold into
that: keys as strings, tuples as lists, NumPy scalars and arrays as Python
numbers and lists, paths as strings; a non-finite float becomes null (strict
JSON, the default), is kept (Python's ``json`` then writes ``NaN``, which
it reads back) or becomes its repr (the text of a fingerprint). :func:`dumps`
writes strict JSON; :func:`differences` says where two JSON values differ.
"""

from __future__ import annotations

import json
import math
from pathlib import Path, PurePath

NONFINITE = ("null", "keep", "repr")
OTHER = ("keep", "repr")


def plain(obj, *, nonfinite: str = "null", other: str = "keep"):
    """``obj`` as plain JSON data.

    Parameters
    ----------
    obj : object
        Dicts, lists, tuples, NumPy scalars and arrays, paths, and JSON's own
        types, nested.
    nonfinite : {"null", "keep", "repr"}
        A NaN or infinite float becomes None ("null"), is kept ("keep") or becomes
        its repr, ``"nan"``, ``"inf"`` or ``"-inf"`` ("repr").
    other : {"keep", "repr"}
        An object of none of these types is returned as it is ("keep") or as its
        repr ("repr": the result is then always JSON data).

    Returns
    -------
    object
        The same data in JSON's types.
    """
    for name, value, allowed in (("nonfinite", nonfinite, NONFINITE),
                                 ("other", other, OTHER)):
        if value not in allowed:
            raise ValueError(f"{name} = {value!r} is invalid: allowed are "
                             f"{', '.join(map(repr, allowed))}")
    return _plain(obj, nonfinite, other == "repr")


def _plain(obj, nonfinite: str, as_repr: bool):
    if isinstance(obj, dict):
        return {str(k): _plain(v, nonfinite, as_repr) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v, nonfinite, as_repr) for v in obj]
    if isinstance(obj, PurePath):
        return str(obj)
    if type(obj).__module__ == "numpy" and hasattr(obj, "tolist"):
        # a scalar -> a Python number, an array -> lists
        return _plain(obj.tolist(), nonfinite, as_repr)
    if isinstance(obj, float) and not math.isfinite(obj) and nonfinite != "keep":
        return None if nonfinite == "null" else repr(obj)
    if as_repr and not (obj is None or isinstance(obj, (bool, int, float, str))):
        return repr(obj)
    return obj


def dumps(obj, **kwargs) -> str:
    """Strict JSON of :func:`plain` ``(obj)`` (non-finite floats as null); ``kwargs`` go to
    :func:`json.dumps` (``indent``, ``sort_keys``)."""
    return json.dumps(plain(obj), allow_nan=False, **kwargs)


def write_json(obj, path) -> None:
    """Write ``obj`` to the file ``path`` as strict JSON (:func:`dumps`, indented by 2,
    non-finite floats as null), UTF-8, ending with a newline."""
    Path(path).write_text(dumps(obj, indent=2) + "\n", encoding="utf-8")


def differences(old, new, where: tuple[str, str] = ("before", "after"),
                prefix: str = "") -> list[str]:
    """Where two JSON values differ, one line each, dicts compared key by key.

    Parameters
    ----------
    old, new : object
        Plain JSON data (:func:`plain`).
    where : (str, str)
        How a line places the two, e.g. ``("in the folder", "in this run")`` gives
        ``a.b = 1 in the folder, 2 in this run``; ``prefix`` heads each key path.

    Returns
    -------
    list of str
        Empty when equal; a SHA-256 is cut to 12 digits, a value to 60 characters.
    """
    before, after = where
    if not (isinstance(old, dict) and isinstance(new, dict)):
        return ([] if old == new else
                [f"{prefix.rstrip('.')} = {_show(old)} {before}, {_show(new)} {after}"])
    out = []
    for k in list(old) + [k for k in new if k not in old]:
        if k not in new:
            out.append(f"{prefix}{k} = {_show(old[k])} {before}, absent {after}")
        elif k not in old:
            out.append(f"{prefix}{k} absent {before}, {_show(new[k])} {after}")
        else:
            out += differences(old[k], new[k], where, f"{prefix}{k}.")
    return out


def _show(v) -> str:
    if isinstance(v, str) and len(v) == 64 and all(c in "0123456789abcdef" for c in v):
        return v[:12] + "..."
    s = json.dumps(v) if not isinstance(v, str) else repr(v)
    return s if len(s) <= 60 else s[:57] + "..."
