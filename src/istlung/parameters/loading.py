"""Load a subject by built-in name or from a TOML file."""

from __future__ import annotations

import tomllib
from os import PathLike
from pathlib import Path

from istlung.errors import IstlungError
from istlung.parameters.sets import builtin_subject
from istlung.parameters.subject import Body, Subject

SUBJECT_KEYS = ("vd", "va", "vt", "ti", "rr", "gamma", "shunt", "cardiac_output",
                "tidal_fraction", "volume_fraction", "perfusion_fraction")
OPTIONAL_KEYS = ("name", "source", "body")
BODY_KEYS = ("names", "blood_volume", "tissue_volume", "partition", "flow_fraction", "source")


def load_subject(name_or_path: str | PathLike | Subject) -> Subject:
    """Return a validated :class:`Subject`.

    Parameters
    ----------
    name_or_path : str or path-like or Subject
        A built-in name (``normal``, ``emphysema``, ``embolism``), the path of a
        TOML file, or a Subject (returned unchanged).

    Returns
    -------
    Subject

    Raises
    ------
    IstlungError
        Unknown name, missing or malformed file, unknown or missing key, or an
        invalid value.

    Notes
    -----
    TOML keys (units as in docs/model.md §1): ``vd, va, vt`` [L], ``ti`` [s], ``rr``
    [breaths/min], ``gamma`` [1/s], ``shunt, cardiac_output`` [L/min],
    ``tidal_fraction, volume_fraction, perfusion_fraction`` (arrays), optional
    ``name``, ``source`` and a ``[body]`` table with ``names, blood_volume,
    tissue_volume, partition, flow_fraction`` (arrays) and ``source``.
    Fractions default to ``[1.0]`` (one compartment) when all three are absent.
    """
    if isinstance(name_or_path, Subject):
        return name_or_path
    text = str(name_or_path)
    if not (text.endswith(".toml") or Path(text).is_file()):
        return builtin_subject(text)
    path = Path(text)
    if not path.is_file():
        raise IstlungError(f"subject file {text!r} does not exist")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise IstlungError(f"subject file {text!r} is not valid TOML: {exc}") from None
    return subject_from_mapping(data, origin=text)


def subject_from_mapping(data: dict, origin: str = "subject") -> Subject:
    """Build a Subject from a TOML-like mapping, rejecting unknown keys."""
    unknown = sorted(set(data) - set(SUBJECT_KEYS) - set(OPTIONAL_KEYS))
    if unknown:
        raise IstlungError(
            f"{origin}: unknown key {unknown[0]!r}; allowed keys are "
            f"{', '.join(SUBJECT_KEYS + OPTIONAL_KEYS)}"
        )
    required = [k for k in SUBJECT_KEYS[:8] if k not in data]
    if required:
        raise IstlungError(f"{origin}: missing key {required[0]!r} (required: "
                           f"{', '.join(SUBJECT_KEYS[:8])})")
    kwargs = {k: data[k] for k in SUBJECT_KEYS if k in data}
    body = data.get("body")
    if body is not None:
        if not isinstance(body, dict):
            raise IstlungError(f"{origin}: body must be a table with keys {', '.join(BODY_KEYS)}")
        bad = sorted(set(body) - set(BODY_KEYS))
        if bad:
            raise IstlungError(f"{origin}: unknown key 'body.{bad[0]}'; allowed keys are "
                               f"{', '.join(BODY_KEYS)}")
        missing = [k for k in BODY_KEYS[1:5] if k not in body]
        if missing:
            raise IstlungError(f"{origin}: missing key 'body.{missing[0]}'")
        names = body.get("names") or [f"body{k + 1}" for k in range(len(body["blood_volume"]))]
        body = Body(names=tuple(names), blood_volume=body["blood_volume"],
                    tissue_volume=body["tissue_volume"], partition=body["partition"],
                    flow_fraction=body["flow_fraction"], source=body.get("source", origin))
    return Subject(**kwargs, body=body, name=str(data.get("name", Path(origin).stem)),
                   source=str(data.get("source", origin)))
