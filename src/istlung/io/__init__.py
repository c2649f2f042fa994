"""Readers and writers of recordings (one module per format).

:func:`read_recording` reads a file (text table, Parquet, EDF/EDF+, WFDB,
LabChart text export), a pandas DataFrame, a dict of arrays, or passes a
Recording through; :func:`as_recording` is the same for callers that accept
any of these.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path

from istlung import _writers
from istlung.errors import IstlungError

_FORMATS = {".csv": "csv", ".tsv": "csv", ".txt": "csv", ".dat": "csv",
            ".parquet": "parquet", ".pq": "parquet",
            ".edf": "edf", ".hea": "wfdb"}
_WRITABLE = {".csv": "csv", ".txt": "csv", ".parquet": "parquet", ".pq": "parquet"}


def by_extension(path: str | PathLike, formats: dict[str, str], what: str = "file") -> str:
    """The format of ``path`` chosen by its extension.

    Parameters
    ----------
    path : str or path-like
        The file.
    formats : dict
        Extension (lower case, with its dot) -> format.
    what : str
        What the file is called in the message ("file", "plot file").

    Returns
    -------
    str
        ``formats`` at the extension of ``path`` (in any case).

    Raises
    ------
    IstlungError
        An extension not in ``formats``; the message names the allowed ones.
    """
    ext = Path(path).suffix.lower()
    if ext not in formats:
        raise IstlungError(f"{what} {str(path)!r} has extension {ext or '(none)'!r}: allowed "
                           f"are {', '.join(sorted(formats))}")
    return formats[ext]


def _format(path: str | PathLike) -> str:
    """Format written for ``path`` by its extension (csv or parquet)."""
    return by_extension(path, _WRITABLE)


def _read_format(path: Path) -> str:
    fmt = by_extension(path, _FORMATS)
    if path.suffix.lower() == ".dat" and path.with_suffix(".hea").is_file():
        return "wfdb"  # the signal file of a WFDB record
    return fmt


def write_recording(recording, path: str | PathLike) -> None:
    """Write a Recording as CSV or Parquet by extension (atomically)."""
    (_write_csv if _format(path) == "csv" else _write_parquet)(recording, path)


def _write_csv(recording, path: str | PathLike) -> None:
    # deferred: istlung.io.csvfile costs 190 ms at import
    from istlung.io.csvfile import write_csv

    write_csv(recording, path)


def _write_parquet(recording, path: str | PathLike) -> None:
    # deferred: istlung.io.parquetfile costs 150 ms at import
    from istlung.io.parquetfile import write_parquet

    write_parquet(recording, path)


# the writers of Recording.to_csv, to_parquet and save (istlung.recording imports no io)
_writers.register("csv", _write_csv)
_writers.register("parquet", _write_parquet)
_writers.register("path", write_recording)


def read_recording(path, **options):
    """Read a recording from a file, a DataFrame or arrays.

    Parameters
    ----------
    path : str, path-like, pandas.DataFrame, dict of arrays or Recording
        A file: text table (``.csv .tsv .txt .dat``, delimiter, decimal mark,
        preamble, header and units row detected; LabChart text exports
        recognised by their header), Parquet (``.parquet .pq``), EDF/EDF+
        (``.edf``) or WFDB (``.hea``, or the ``.dat`` beside it); EDF and WFDB
        need the optional extra ``istlung[formats]``. A DataFrame or a dict
        of equal-length arrays is read like a table; a Recording is returned
        as it is.
    **options
        ``time_col``, ``flow_col``, ``volume_col``, ``fn2o_col`` (column
        names or channel labels; detected by default), ``time_unit``
        ({"s", "ms", "min"}), ``flow_unit`` ({"L/s", "L/min", "mL/s",
        "mL/min"}), ``volume_unit`` ({"L", "mL"}), ``concentration``
        ({"fraction", "percent"}), ``inspiration_sign`` ({1, -1}); for text
        files also ``delimiter`` and ``decimal``. An option always wins over
        what is detected. See :func:`istlung.io.tables.frame_to_recording`.

    Returns
    -------
    Recording
        Time [s], flow [L/s] positive on inspiration, volume [L], N2O
        [fraction]; ``meta["source"]`` is the file name and ``meta["read"]``
        records what was detected (delimiter, decimal, header line, columns,
        units and where each unit came from: ``option``, ``header``,
        ``units_row``, ``guess`` or ``default``; ``warnings``).

    Raises
    ------
    IstlungError
        Missing file, unknown extension, malformed content, missing or
        ambiguous columns, unknown units; the message names the file, what
        is wrong and what is allowed.
    """
    return as_recording(path, **options)


def as_recording(obj, **options):
    """Return ``obj`` as a :class:`~istlung.recording.Recording`.

    Parameters
    ----------
    obj : Recording, str, path-like, pandas.DataFrame or dict of arrays
        See :func:`read_recording`.
    **options
        Reading options (see :func:`read_recording`). With a Recording,
        options other than None are refused (it is already in istlung units).

    Returns
    -------
    Recording
    """
    # deferred: istlung.recording costs 170 ms at import
    from istlung.recording import Recording

    if isinstance(obj, Recording):
        given = [k for k, v in options.items() if v is not None and v != "auto"]
        if given:
            raise IstlungError(f"option {given[0]!r} does not apply to a Recording (it is "
                               "already in istlung units); pass the file or table instead")
        return obj
    if isinstance(obj, (str, PathLike)):
        return _read_path(Path(obj), options)
    if isinstance(obj, dict):
        # deferred: pandas costs 380 ms at import
        import pandas as pd

        try:
            frame = pd.DataFrame({str(k): _column(k, v) for k, v in obj.items()})
        except ValueError as exc:
            raise IstlungError(f"dict of arrays: the arrays do not form a table ({exc}); "
                               "give 1-D arrays of equal length") from None
        return _read_frame(frame, "arrays", options)
    try:
        # deferred: pandas costs 380 ms at import
        import pandas as pd
    except ImportError:  # pragma: no cover - pandas is a dependency
        pd = None
    if pd is not None and isinstance(obj, pd.DataFrame):
        return _read_frame(obj, "DataFrame", options)
    raise IstlungError(f"cannot read a recording from {type(obj).__name__}: allowed are a file "
                       "path, a pandas DataFrame, a dict of arrays or a Recording")


def _column(key, value):
    # deferred: numpy costs 170 ms at import
    import numpy as np

    a = np.asarray(value)
    if a.ndim != 1:
        raise IstlungError(f"dict of arrays: {key!r} has shape {a.shape}; give 1-D arrays")
    return a


def _read_frame(frame, kind: str, options: dict):
    # deferred: istlung.io.tables costs 230 ms at import
    from istlung.io.tables import frame_to_recording

    rec = frame_to_recording(frame, {}, source=kind, read={"format": kind}, **options)
    return rec


def _read_path(p: Path, options: dict):
    fmt = _read_format(p)
    if not p.is_file():
        raise IstlungError(f"recording file {str(p)!r} does not exist")
    if fmt == "csv":
        # deferred: istlung.io.csvfile costs 190 ms at import
        from istlung.io.csvfile import read_csv

        return read_csv(p, **options)
    if fmt == "edf":
        # deferred: istlung.io.edf costs 170 ms at import
        from istlung.io.edf import read_edf

        return read_edf(p, **options)
    if fmt == "wfdb":
        # deferred: istlung.io.wfdbfile costs 200 ms at import
        from istlung.io.wfdbfile import read_wfdb

        return read_wfdb(p, **options)
    # deferred: istlung.io.parquetfile costs 150 ms at import
    from istlung.io.parquetfile import read_parquet

    return read_parquet(p, **options)
