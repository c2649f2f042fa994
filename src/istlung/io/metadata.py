"""Metadata of recording files: ``# key: value`` lines with JSON values."""

from __future__ import annotations

import json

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
