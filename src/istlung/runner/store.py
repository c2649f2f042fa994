"""The chunk store: task results on disk, one Parquet file per chunk, resumable.

Layout of a store folder (a study keeps it in ``<out>/chunks/``)::

    fingerprint.json       what is computed (written first, atomically)
    chunk-000000.parquet   the results of the items of chunk 0 (atomic: temp file + rename)
    chunk-000001.parquet   ...
    log.jsonl              one JSON line per event: run opened, chunk written, complete
    manifest.json          written last, once every chunk is stored
    .lock                  locked while a run writes the store (one writer at a time)

A chunk file exists only when it is complete (it is written to a hidden temporary
file and renamed), so the folder always says what is done: the chunk files present
are the finished chunks, ``manifest.json`` means all of them.

Fingerprint
-----------
``fingerprint.json`` holds

* ``study``: what the caller says it computes (for a study: its name, seed and
  every parameter that shapes the runs or the tables);
* ``versions``: istlung, numpy, scipy, numba and Python, the code that computes
  the results (results of different versions are never mixed);
* ``runs``: the task function, the number of items, the chunk size, the number of
  chunks and a SHA-256 of the items themselves (so a changed sampler or input
  cannot slip through under equal parameters).

Continuing a store needs **all three to match**; otherwise it is refused with the
differences named. The number of workers, the backend (local or Dask) and the
machine do not enter: they do not change the results.

Encoding of the results
-----------------------
Each chunk file has one row per item: ``item`` (its index), ``multi`` (the task
returned a list of parts) and ``n_parts``, then per part ``j`` the columns
``p{j}#kind`` (``"dict"``, ``"failure"`` or ``"pickle"``), ``p{j}#keys`` (the
dict's keys, JSON), ``p{j}#fkind`` and ``p{j}#message`` (a
:class:`~istlung.runner.Failure`), and one column ``p{j}.{key}`` per dict key.
A dict column whose values are all of one of the exact types ``float``,
``int`` (64-bit), ``bool`` or ``str`` is stored natively (float64 bit for bit);
any other value (a tuple, a NumPy scalar, a mixed column) is pickled, so
decoding gives back values equal to, and of the same type as, the task's. The
study tasks return dicts of floats, ints and strings (one row per run, never a
signal), so their chunk files are plain columns.

Chunk files hold pickles only for unusual values; load only stores you trust.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import os
import pickle
import platform
import socket
import uuid
from pathlib import Path

from istlung.errors import IstlungError

FORMAT = "istlung-chunks/1"
FINGERPRINT = "fingerprint.json"
MANIFEST = "manifest.json"
LOG = "log.jsonl"
_META_KEY = b"istlung"
_NATIVE = (float, int, bool, str)


# ------------------------------------------------------------------------------ helpers


def versions() -> dict:
    """Versions of the code that computes the results (recorded in the fingerprint)."""
    import numba
    import numpy
    import scipy

    from istlung._version import __version__

    return {"istlung": __version__, "numpy": numpy.__version__, "scipy": scipy.__version__,
            "numba": numba.__version__, "python": platform.python_version()}


def canonical(obj):
    """``obj`` as plain JSON data (tuples as lists, non-finite floats as strings)."""
    if isinstance(obj, dict):
        return {str(k): canonical(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [canonical(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "item") and callable(obj.item) and type(obj).__module__ == "numpy":
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return repr(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return repr(obj)


def _dumps(obj) -> str:
    return json.dumps(canonical(obj), sort_keys=True, allow_nan=False)


def items_sha256(items) -> str:
    """SHA-256 of the items (canonical JSON per item; pickle for what JSON cannot hold)."""
    h = hashlib.sha256()
    for it in items:
        try:
            b = json.dumps(it, sort_keys=True, allow_nan=True).encode()
        except (TypeError, ValueError):
            b = pickle.dumps(it, protocol=4)
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)
    return h.hexdigest()


def task_name(func) -> str:
    """``module.qualname`` of a task function."""
    return f"{getattr(func, '__module__', '?')}.{getattr(func, '__qualname__', repr(func))}"


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _show(v) -> str:
    if isinstance(v, str) and len(v) == 64 and all(c in "0123456789abcdef" for c in v):
        return v[:12] + "..."
    s = json.dumps(v) if not isinstance(v, str) else repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _diff(old, new, prefix: str = "") -> list[str]:
    """Human-readable differences between two canonical JSON values."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in list(old) + [k for k in new if k not in old]:
            name = f"{prefix}{k}"
            if k not in new:
                out.append(f"{name} = {_show(old[k])} in the folder, absent in this run")
            elif k not in old:
                out.append(f"{name} absent in the folder, {_show(new[k])} in this run")
            else:
                out += _diff(old[k], new[k], name + ".")
        return out
    if old != new:
        return [f"{prefix.rstrip('.')} = {_show(old)} in the folder, {_show(new)} in this run"]
    return []


# ------------------------------------------------------------------------------ codec


def _plain_dict(v) -> bool:
    return type(v) is dict and all(type(k) is str for k in v)


def encode_values(values: list, start: int = 0):
    """Encode task results as an Arrow table (see module notes); exact and typed."""
    import pyarrow as pa

    from istlung.runner.results import Failure

    n = len(values)
    cols: dict[str, list] = {"item": list(range(start, start + n)), "multi": [], "n_parts": []}
    data_cols: set[str] = set()

    def col(name: str) -> list:
        if name not in cols:
            cols[name] = [None] * n
        return cols[name]

    for r, v in enumerate(values):
        multi = (type(v) is list and len(v) > 0
                 and all(isinstance(p, Failure) or _plain_dict(p) for p in v))
        parts = v if multi else [v]
        cols["multi"].append(multi)
        cols["n_parts"].append(len(parts))
        for j, p in enumerate(parts):
            if type(p) is Failure:
                col(f"p{j}#kind")[r] = "failure"
                col(f"p{j}#fkind")[r] = str(p.kind)
                col(f"p{j}#message")[r] = str(p.message)
            elif _plain_dict(p):
                col(f"p{j}#kind")[r] = "dict"
                col(f"p{j}#keys")[r] = json.dumps(list(p))
                for k, x in p.items():
                    data_cols.add(f"p{j}.{k}")
                    col(f"p{j}.{k}")[r] = _Present(x)
            else:
                col(f"p{j}#kind")[r] = "pickle"
                col(f"p{j}#pickle")[r] = pickle.dumps(p, protocol=4)
    arrays, names, pickled = [], [], []
    for name, vals in cols.items():
        if name in data_cols:
            arr, was_pickled = _value_column(pa, vals)
            if was_pickled:
                pickled.append(name)
        elif name in ("item", "n_parts"):
            arr = pa.array(vals, type=pa.int64())
        elif name == "multi":
            arr = pa.array(vals, type=pa.bool_())
        elif name.endswith("#pickle"):
            arr = pa.array(vals, type=pa.binary())
        else:
            arr = pa.array(vals, type=pa.string())
        arrays.append(arr)
        names.append(name)
    table = pa.Table.from_arrays(arrays, names=names)
    return table, pickled


class _Present:
    """A dict value (possibly None), as opposed to an absent key."""

    __slots__ = ("value",)

    def __init__(self, value) -> None:
        self.value = value


def _value_column(pa, cells: list):
    """Arrow array of one dict key's values: native when of one exact type, else pickled."""
    vals = [None if c is None else c.value for c in cells]
    kinds = {type(x) for x in vals if x is not None}
    if len(kinds) <= 1:
        kind = next(iter(kinds), type(None))
        typ = {float: pa.float64(), int: pa.int64(), bool: pa.bool_(), str: pa.string(),
               type(None): pa.null()}.get(kind)
        if typ is not None:
            try:
                return pa.array(vals, type=typ), False
            except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError, UnicodeError):
                pass
    blobs = [None if c is None else pickle.dumps(c.value, protocol=4) for c in cells]
    return pa.array(blobs, type=pa.binary()), True


def decode_values(table, pickled=()) -> list:
    """Inverse of :func:`encode_values`: the task results, equal and of the same types."""
    from istlung.runner.results import Failure

    pickled = set(pickled)
    out = []
    for row in table.to_pylist():
        parts = []
        for j in range(int(row["n_parts"])):
            kind = row[f"p{j}#kind"]
            if kind == "failure":
                parts.append(Failure(row[f"p{j}#message"], row[f"p{j}#fkind"]))
            elif kind == "dict":
                d = {}
                for k in json.loads(row[f"p{j}#keys"]):
                    name = f"p{j}.{k}"
                    x = row[name]
                    d[k] = pickle.loads(x) if name in pickled else x
                parts.append(d)
            else:
                parts.append(pickle.loads(row[f"p{j}#pickle"]))
        out.append(parts if row["multi"] else parts[0])
    return out


# ------------------------------------------------------------------------------ the store


class ChunkStore:
    """A folder of chunk files with a fingerprint, a log and (when complete) a manifest.

    Use :meth:`open`; the runner then calls :meth:`bind`, :meth:`load`,
    :meth:`write` and :meth:`finish`.

    Parameters
    ----------
    path : path-like
        The store folder.
    """

    def __init__(self, path, label: str | None = None) -> None:
        self.path = Path(path)
        self.label = label or str(self.path)
        self.run_id = uuid.uuid4().hex[:12]
        self._fp: dict = {}
        self._fp_sha = ""
        self._runs: dict | None = None
        self._lock_fd: int | None = None

    # -- opening ---------------------------------------------------------------------------

    @classmethod
    def open(cls, path, study: dict | None = None, *, resume: bool = False,
             label: str | None = None) -> ChunkStore:
        """Create the store, or open an existing one to continue it.

        Parameters
        ----------
        path : path-like
            Store folder (created with its parents if missing).
        study : dict, optional
            What is computed (JSON-able): for a study its name, seed and parameters.
        resume : bool
            Allow continuing a store that already holds chunks.
        label : str, optional
            How messages name the store (default: its path).

        Returns
        -------
        ChunkStore

        Raises
        ------
        IstlungError
            The folder holds something else than a store, holds chunks and
            ``resume`` is False, or its fingerprint differs (the message says how).
        """
        st = cls(path, label)
        p = st.path
        name = repr(st.label)
        study = canonical(study or {})
        vers = versions()
        if p.exists() and not p.is_dir():
            raise IstlungError(f"chunk store {str(p)!r} exists and is not a folder")
        fp_file = p / FINGERPRINT
        if not fp_file.is_file():
            if p.is_dir() and any(q.name.startswith("chunk-") for q in p.iterdir()):
                raise IstlungError(f"cannot use {str(p)!r} as a chunk store: it holds chunk "
                                   f"files but no {FINGERPRINT}")
            try:
                p.mkdir(parents=True, exist_ok=True)
                st._fp = {"format": FORMAT, "study": study, "versions": vers}
                st._save_fingerprint()
            except OSError as exc:
                raise IstlungError(f"cannot create the chunk store {str(p)!r}: "
                                   f"{exc.strerror or exc}") from None
            st._lock()
            st.log("created")
            return st
        try:
            old = json.loads(fp_file.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise IstlungError(f"cannot resume {name}: {FINGERPRINT} is unreadable "
                               f"({exc})") from None
        if not isinstance(old, dict) or old.get("format") != FORMAT:
            raise IstlungError(f"cannot resume {name}: {FINGERPRINT} is not an istlung "
                               f"chunk store of format {FORMAT}")
        reasons = _study_reasons(old.get("study", {}), study)
        vdiff = _diff(old.get("versions", {}), vers)
        if vdiff:
            reasons.append("it was made with other package versions, and results of "
                           "different versions are not mixed (" + "; ".join(vdiff) + ")")
        if reasons:
            raise IstlungError(f"cannot resume {name}: " + "; ".join(reasons))
        n_done = len(st.chunk_files())
        if n_done and not resume:
            raise IstlungError(f"chunk store {str(p)!r} already holds {n_done} chunk(s): "
                               "pass resume=True (--resume) to continue it")
        st._lock()
        st._fp = old
        st._fp_sha = hashlib.sha256(_dumps(old).encode()).hexdigest()
        st._runs = old.get("runs")
        for q in p.glob(".chunk-*.tmp-*"):  # a write killed before its rename
            q.unlink(missing_ok=True)
        st.log("opened", chunks_present=n_done)
        return st

    def _lock(self) -> None:
        """Hold an exclusive lock on the store while this object is open (one writer)."""
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no locking
            return
        fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.read(fd, 200).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise IstlungError(f"{self.label!r} is in use by another running study "
                               f"(process {holder}): wait for it to end or stop it") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()} on {socket.gethostname()}".encode())
        self._lock_fd = fd

    def close(self) -> None:
        """Release the lock (the store's files stay); idempotent."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass

    @property
    def fingerprint(self) -> dict:
        """The fingerprint (a copy)."""
        return json.loads(json.dumps(self._fp))

    @property
    def chunk_size(self) -> int | None:
        """Chunk size recorded by a previous run, if any."""
        return None if self._runs is None else int(self._runs["chunk_size"])

    def _save_fingerprint(self) -> None:
        text = json.dumps(self._fp, indent=2, sort_keys=True, allow_nan=False) + "\n"
        _write_atomic(self.path / FINGERPRINT, text.encode())
        self._fp_sha = hashlib.sha256(_dumps(self._fp).encode()).hexdigest()

    def bind(self, runs: dict) -> None:
        """Record (fresh store) or check (continued store) the ``runs`` fingerprint.

        Raises
        ------
        IstlungError
            The stored runs differ (task, number of items, chunk size or items).
        """
        runs = canonical(runs)
        if self._runs is None:
            self._fp["runs"] = runs
            self._save_fingerprint()
            self._runs = runs
            return
        diffs = _diff(self._runs, runs)
        if diffs:
            hint = ""
            if any(d.startswith("items_sha256") for d in diffs) and len(diffs) == 1:
                hint = (" (same parameters but different runs: a changed sampler, input "
                        "file or default?)")
            raise IstlungError(f"cannot resume {self.label!r}: its runs differ from this "
                               f"run's: {'; '.join(diffs)}{hint}")

    # -- chunks ----------------------------------------------------------------------------

    def chunk_file(self, c: int) -> Path:
        """Path of chunk ``c``."""
        return self.path / f"chunk-{c:06d}.parquet"

    def chunk_files(self) -> list[Path]:
        """Existing chunk files, sorted."""
        return sorted(self.path.glob("chunk-*.parquet"))

    def load(self, c: int, start: int, stop: int) -> list | None:
        """The decoded results of chunk ``c`` (items ``start:stop``), or None if not stored.

        A file that cannot be read or belongs to another fingerprint is treated as
        missing (it is recomputed and replaced); the log records it.
        """
        import pyarrow.parquet as pq

        f = self.chunk_file(c)
        if not f.is_file():
            return None
        try:
            table = pq.read_table(f)
            meta = json.loads(table.schema.metadata[_META_KEY])
            ok = (meta.get("fingerprint_sha256") == self._fp_sha and meta.get("chunk") == c
                  and meta.get("start") == start and meta.get("stop") == stop
                  and table.num_rows == stop - start
                  and table.column("item").to_pylist() == list(range(start, stop)))
            if not ok:
                self.log("ignored", chunk=c, reason="belongs to another fingerprint or range")
                return None
            values = decode_values(table, meta.get("pickled", ()))
        except Exception as exc:  # unreadable file: recompute it
            self.log("ignored", chunk=c, reason=f"unreadable: {type(exc).__name__}: {exc}")
            return None
        return values

    def write(self, c: int, start: int, stop: int, values: list) -> list:
        """Store chunk ``c`` atomically; return the values as decoded from the stored table.

        Returning the decoded values (not the task's objects) makes a fresh run and
        a continued one hand exactly the same data to the study.
        """
        import pyarrow as pa
        import pyarrow.parquet as pq

        from istlung.runner.results import Failure

        table, pickled = encode_values(values, start)
        meta = {"format": FORMAT, "chunk": c, "start": start, "stop": stop,
                "fingerprint_sha256": self._fp_sha, "pickled": pickled}
        table = table.replace_schema_metadata({_META_KEY: json.dumps(meta).encode()})
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink)
        data = sink.getvalue().to_pybytes()
        _write_atomic(self.chunk_file(c), data)
        n_failed = sum(isinstance(v, Failure) for v in values)
        self.log("chunk", chunk=c, start=start, stop=stop, failed=n_failed,
                 sha256=hashlib.sha256(data).hexdigest())
        return decode_values(table, pickled)

    def finish(self, chunks: list[tuple[int, int]], values: list) -> None:
        """Write ``manifest.json`` (last): every chunk is stored."""
        from istlung.runner.results import Failure

        entries = []
        for c, (start, stop) in enumerate(chunks):
            f = self.chunk_file(c)
            entries.append({"chunk": c, "file": f.name, "start": start, "stop": stop,
                            "sha256": hashlib.sha256(f.read_bytes()).hexdigest()})
        kinds: dict[str, int] = {}
        for v in values:
            if isinstance(v, Failure):
                kinds[v.kind] = kinds.get(v.kind, 0) + 1
        man = {"format": FORMAT, "complete": True, "fingerprint_sha256": self._fp_sha,
               "n_items": len(values), "chunk_size": self._runs["chunk_size"],
               "n_chunks": len(chunks), "n_failed": sum(kinds.values()),
               "failures_by_kind": kinds, "finished": _now(), "chunks": entries}
        _write_atomic(self.path / MANIFEST,
                      (json.dumps(man, indent=1, allow_nan=False) + "\n").encode())
        self.log("complete", n_chunks=len(chunks))

    def invalidate_manifest(self) -> None:
        """Remove ``manifest.json`` before new chunks are written (never claim completion)."""
        (self.path / MANIFEST).unlink(missing_ok=True)

    def log(self, event: str, **info) -> None:
        """Append one JSON line to ``log.jsonl`` (one write, so lines never interleave)."""
        rec = {"time": _now(), "run": self.run_id, "pid": os.getpid(),
               "host": socket.gethostname(), "event": event, **info}
        line = (json.dumps(canonical(rec)) + "\n").encode()
        fd = os.open(self.path / LOG, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        try:
            os.write(fd, line)
        finally:
            os.close(fd)


def _study_reasons(old: dict, new: dict) -> list[str]:
    """Why a stored study description differs from this run's (empty when equal)."""
    if not isinstance(old, dict):
        old = {}
    reasons = []
    if old.get("name") != new.get("name"):
        return [f"it holds a {old.get('name')!r} study, not {new.get('name')!r}"]
    if old.get("seed") != new.get("seed"):
        reasons.append(f"it was run with seed {old.get('seed')}, this run uses "
                       f"{new.get('seed')}")
    d = _diff(old.get("params", {}), new.get("params", {}))
    d += _diff({k: v for k, v in old.items() if k not in ("name", "seed", "params")},
               {k: v for k, v in new.items() if k not in ("name", "seed", "params")})
    if d:
        reasons.append("its parameters differ (" + "; ".join(d[:6])
                       + ("; ..." if len(d) > 6 else "") + ")")
    return reasons
