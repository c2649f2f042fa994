"""The writers a Recording calls, registered by the readers and writers.

:class:`istlung.recording.Recording` sits below :mod:`istlung.io` and imports
nothing of it: its ``to_csv``, ``to_parquet`` and ``save`` call the writer
registered here under ``"csv"``, ``"parquet"`` or ``"path"`` (the format chosen
by the file's extension). :mod:`istlung.io` registers them when it is
imported, and the package ``istlung`` imports :mod:`istlung.io` (a light
module: each format's module loads on first use), so the writers are there
whenever a Recording is.
"""

from __future__ import annotations

from collections.abc import Callable

_WRITERS: dict[str, Callable] = {}


def register(name: str, writer: Callable) -> None:
    """Register ``writer(recording, path)`` under ``name``."""
    _WRITERS[name] = writer


def writer(name: str) -> Callable:
    """The writer registered under ``name``.

    Raises
    ------
    LookupError
        Nothing is registered under ``name``: a programming error, not bad input.
    """
    try:
        return _WRITERS[name]
    except KeyError:
        raise LookupError(f"no recording writer {name!r} is registered (registered: "
                          f"{', '.join(map(repr, sorted(_WRITERS))) or 'none'})") from None
