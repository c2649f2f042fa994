"""Parquet recordings: the same four columns; metadata as JSON in the schema."""

from __future__ import annotations

import json
from os import PathLike
from pathlib import Path

import numpy as np

from istlung.errors import IstlungError
from istlung.io._atomic import atomic_path
from istlung.io.metadata import _plain
from istlung.io.tables import frame_to_recording
from istlung.recording import COLUMNS, Recording

META_KEY = b"istlung"


def write_parquet(rec: Recording, path: str | PathLike) -> None:
    """Write ``rec`` as Parquet (atomically); metadata under the schema key ``istlung``."""
    # deferred: pyarrow costs 30 ms at import
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({c: np.asarray(getattr(rec, c), dtype=float) for c in COLUMNS})
    table = table.replace_schema_metadata({META_KEY: json.dumps(_plain(rec.meta))})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def read_parquet(path: str | PathLike, **options) -> Recording:
    """Read a Parquet recording; options as for CSV."""
    # deferred: pyarrow costs 30 ms at import
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    try:
        table = pq.read_table(p)
    except (pa.ArrowInvalid, OSError) as exc:
        raise IstlungError(f"{p.name}: not a readable Parquet file ({exc})") from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    meta = json.loads(raw) if raw else {}
    return frame_to_recording(table.to_pandas(), meta, source=p.name, read={"format": "parquet"},
                              **options)
