"""JSON of istlung's results and metadata: one conversion to plain data.

JSON knows dicts with string keys, lists, strings, numbers, booleans and
null. :func:`plain` turns what istlung's results and metadata hold into
that: keys as strings, tuples as lists, NumPy scalars and arrays as Python
numbers and lists, paths as strings; a non-finite float becomes null (strict
JSON, the default) or is kept (Python's ``json`` then writes ``NaN``, which
it reads back). :func:`dumps` writes strict JSON.
"""

from __future__ import annotations

import json
import math
from pathlib import Path, PurePath

NONFINITE = ("null", "keep")


def plain(obj, *, nonfinite: str = "null"):
    """``obj`` as plain JSON data.

    Parameters
    ----------
    obj : object
        Dicts, lists, tuples, NumPy scalars and arrays, paths, and JSON's own
        types, nested; other objects are returned as they are.
    nonfinite : {"null", "keep"}
        A NaN or infinite float becomes None ("null") or is kept ("keep").

    Returns
    -------
    object
        The same data in JSON's types.
    """
    if nonfinite not in NONFINITE:
        raise ValueError(f"nonfinite = {nonfinite!r} is invalid: allowed are "
                         f"{', '.join(map(repr, NONFINITE))}")
    return _plain(obj, nonfinite == "null")


def _plain(obj, null: bool):
    if isinstance(obj, dict):
        return {str(k): _plain(v, null) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v, null) for v in obj]
    if isinstance(obj, PurePath):
        return str(obj)
    if type(obj).__module__ == "numpy" and hasattr(obj, "tolist"):
        return _plain(obj.tolist(), null)  # a scalar -> a Python number, an array -> lists
    if null and isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps(obj, **kwargs) -> str:
    """Strict JSON of :func:`plain` ``(obj)`` (non-finite floats as null); ``kwargs`` go to
    :func:`json.dumps` (``indent``, ``sort_keys``)."""
    return json.dumps(plain(obj), allow_nan=False, **kwargs)


def write_json(obj, path) -> None:
    """Write ``obj`` to the file ``path`` as strict JSON (:func:`dumps`, indented by 2,
    non-finite floats as null), UTF-8, ending with a newline."""
    Path(path).write_text(dumps(obj, indent=2) + "\n", encoding="utf-8")
