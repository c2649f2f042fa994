"""A chunk file: a list of task results as one plain Parquet table, and back.

The layout is in docs/studies.md ("The study folder"): a row per result (``item``,
``part``), for a result dict a column ``.KEY`` per key and ``#keys`` (their order), for
a :class:`~istlung.errors.Failure` ``#failure`` (its kind) and ``#message``, for any
other result ``#pickle``. A column of one native type is stored natively, any other
pickled (named in the metadata): read only files you trust.
"""

from __future__ import annotations

import json
import pickle

from istlung.errors import Failure

#: Key of the file's metadata in the Parquet schema.
META_KEY = b"istlung"
_NATIVE = {float, int, bool, str, bytes}


def write_chunk(values: list, start: int, meta: dict) -> tuple[bytes, list]:
    """The Parquet file of the results ``values`` of items ``start``, ``start + 1``, ...
    with ``meta`` (JSON data; ``pickled``, the pickled columns, added) in its metadata.

    Returns
    -------
    bytes, list
        The file's content, and the values read back from its table (equal to
        ``values``, of the same types).
    """
    # deferred: pyarrow costs 130 ms at import
    import pyarrow as pa
    import pyarrow.parquet as pq

    table, pickled = encode_values(values, start)
    meta = json.dumps({**meta, "pickled": pickled}).encode()
    sink = pa.BufferOutputStream()
    pq.write_table(table.replace_schema_metadata({META_KEY: meta}), sink)
    return sink.getvalue().to_pybytes(), decode_values(table, pickled)


def read_chunk(path) -> tuple[list, dict]:
    """The task results and the metadata of the chunk file ``path`` (a damaged or foreign
    file raises what reading it raises)."""
    # deferred: pyarrow costs 130 ms at import
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    meta = json.loads(table.schema.metadata[META_KEY])
    return decode_values(table, meta["pickled"]), meta


def _plain_dict(v) -> bool:
    return type(v) is dict and all(type(k) is str for k in v)


def encode_values(values: list, start: int = 0):
    """The task results as an Arrow table (module notes) and the names of its pickled
    columns."""
    # deferred: pyarrow costs 130 ms at import
    import pyarrow as pa

    rows = []
    for i, v in enumerate(values, start):
        multi = (type(v) is list and len(v) > 0
                 and all(type(p) is Failure or _plain_dict(p) for p in v))
        rows += [{"item": i, "part": j if multi else -1, **_cells(p)}
                 for j, p in enumerate(v if multi else [v])]
    columns = {name: _column(pa, [r.get(name) for r in rows])
               for name in dict.fromkeys(k for r in rows for k in r)}
    return (pa.table({name: arr for name, (arr, _) in columns.items()}),
            [name for name, (_, pickled) in columns.items() if pickled])


def _cells(p) -> dict:
    if type(p) is Failure:
        return {"#failure": str(p.kind), "#message": str(p.message)}
    if _plain_dict(p):
        return {"#keys": json.dumps(list(p)), **{f".{k}": x for k, x in p.items()}}
    return {"#pickle": pickle.dumps(p, protocol=4)}


def _column(pa, vals: list):
    """Native when of one exact type, else pickled."""
    kinds = {type(x) for x in vals if x is not None}
    if len(kinds) <= 1 and kinds <= _NATIVE:
        try:
            return pa.array(vals), False
        except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError, UnicodeError):
            pass
    return pa.array([None if x is None else pickle.dumps(x, protocol=4) for x in vals],
                    type=pa.binary()), True


def decode_values(table, pickled=()) -> list:
    """Inverse of :func:`encode_values`: the task results, equal and of the same types."""
    out: list = []
    for r in table.to_pylist():
        for name in pickled:
            r[name] = None if r[name] is None else pickle.loads(r[name])
        if r.get("#failure") is not None:
            p = Failure(r["#message"], r["#failure"])
        elif r.get("#keys") is not None:
            p = {k: r[f".{k}"] for k in json.loads(r["#keys"])}
        else:
            p = pickle.loads(r["#pickle"])
        if r["part"] < 0:
            out.append(p)
        elif r["part"] == 0:
            out.append([p])
        else:
            out[-1].append(p)
    return out
