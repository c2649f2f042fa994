"""Metadata of recording files: ``# key: value`` lines with JSON values."""

from __future__ import annotations

import json
import re

from istlung._json import plain


def _plain(value):
    """``value`` as plain JSON data, non-finite floats kept (:func:`istlung._json.plain`):
    metadata is written with Python's ``json``, which reads back ``NaN``."""
    return plain(value, nonfinite="keep")


def encode(meta: dict) -> list[tuple[str, str]]:
    """Return (key, text) pairs; values are JSON unless they are plain strings.

    A string is written bare only if :func:`decode` gives it back unchanged;
    strings that look like JSON (``"1"``, ``"true"``, ``"null"``) or carry
    surrounding whitespace are written as JSON strings.
    """
    out = []
    for k, v in meta.items():
        v = _plain(v)
        bare = isinstance(v, str) and "\n" not in v and decode(v) == v
        text = v if bare else json.dumps(v, sort_keys=True)
        out.append((str(k), text))
    return out


def decode(text: str):
    """Inverse of :func:`encode` for one value."""
    t = text.strip()
    try:
        return json.loads(t)
    except (json.JSONDecodeError, ValueError):
        return t


#: Spellings of the forcing period's key read as ``period`` (compared in lower
#: case, a unit ``[s]`` or ``(s)`` and the separators ``_``, ``-`` and spaces
#: ignored).
PERIOD_KEYS = ("period", "periods", "period_s", "forcing_period", "forcing_period_s")


def _key(name: str) -> str:
    k = re.sub(r"[\[(]\s*s\s*[\])]\s*$", "", str(name).strip().lower()).strip()
    return re.sub(r"[\s\-]+", "_", k)


def normalise_keys(meta: dict) -> dict:
    """``meta`` with the forcing period under ``period`` when a file spells it
    otherwise (``Period [s]``, ``period_s``, ``forcing_period``, ...: see
    :data:`PERIOD_KEYS`); a ``period`` key already there is kept."""
    if "period" in meta:
        return meta
    for k in list(meta):
        if _key(k) in PERIOD_KEYS:
            out = {("period" if key == k else key): v for key, v in meta.items()}
            return out
    return meta
