"""The chunk store: task results on disk, one Parquet file per chunk, resumable.

The folder, the layout of a chunk file and the rules for continuing a store are in
docs/studies.md ("The study folder", "Resume"). Files are written to a hidden temporary
file and renamed, so each exists only when complete; ``manifest.json`` is written last;
``.lock`` (:mod:`filelock`) admits one writer at a time. Load only stores you trust
(values of no native column type are pickled).
"""

from __future__ import annotations

import copy
import datetime
import hashlib
import json
import math
import os
import pickle
import platform
import socket
import uuid
from collections import Counter
from importlib.metadata import version
from pathlib import Path

import filelock

from istlung._version import __version__
from istlung.errors import IstlungError
from istlung.io._atomic import remove_parts, write_bytes
from istlung.runner.results import Failure

FORMAT = "istlung-chunks/2"
FINGERPRINT = "fingerprint.json"
MANIFEST = "manifest.json"
LOG = "log.jsonl"
_META_KEY = b"istlung"
_NATIVE = {float, int, bool, str, bytes}


def versions() -> dict:
    """Versions of the code that computes the results (recorded in the fingerprint)."""
    # deferred: numba costs 310 ms at import (numpy 70 ms, scipy 80 ms: the chunk store
    # is imported by every study command, the versions are read once per study; dask's
    # version is read from its metadata: importing it costs 130 ms, for a cluster only)
    import numba
    import numpy
    import scipy

    return {"istlung": __version__, "numpy": numpy.__version__, "scipy": scipy.__version__,
            "numba": numba.__version__, "dask": version("dask"),
            "python": platform.python_version()}


def canonical(obj):
    """``obj`` as plain JSON data (tuples as lists, non-finite floats as strings)."""
    if isinstance(obj, dict):
        return {str(k): canonical(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [canonical(v) for v in obj]
    if type(obj).__module__ == "numpy" and callable(getattr(obj, "item", None)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return repr(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return str(obj) if isinstance(obj, Path) else repr(obj)


def _sha256(obj) -> str:
    text = json.dumps(canonical(obj), sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def items_sha256(items) -> str:
    """SHA-256 of the items: JSON per item, or its :func:`dask.base.tokenize` (stable
    across processes; dask's version is in the fingerprint) for what JSON cannot hold.

    Raises
    ------
    IstlungError
        An item has no deterministic token (it could not be recognised on resume).
    """
    h = hashlib.sha256()
    for k, it in enumerate(items):
        try:
            b = json.dumps(it, sort_keys=True, allow_nan=True).encode()
        except (TypeError, ValueError):
            from dask.base import tokenize  # only for such items (dask costs 130 ms at import)
            try:
                b = b"dask-token:" + tokenize(it, ensure_deterministic=True).encode()
            except Exception as exc:
                raise IstlungError(f"item {k} cannot be stored in a chunk store: it has no "
                                   f"deterministic fingerprint ({exc})") from None
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)
    return h.hexdigest()


def task_name(func) -> str:
    """``module.qualname`` of a task function."""
    return f"{getattr(func, '__module__', '?')}.{getattr(func, '__qualname__', repr(func))}"


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")


def _show(v) -> str:
    if isinstance(v, str) and len(v) == 64 and all(c in "0123456789abcdef" for c in v):
        return v[:12] + "..."
    s = json.dumps(v) if not isinstance(v, str) else repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _diff(old, new, prefix: str = "") -> list[str]:
    """Human-readable differences between two canonical JSON values."""
    if not (isinstance(old, dict) and isinstance(new, dict)):
        return ([] if old == new else
                [f"{prefix.rstrip('.')} = {_show(old)} in the folder, {_show(new)} in this run"])
    out = []
    for k in list(old) + [k for k in new if k not in old]:
        if k not in new:
            out.append(f"{prefix}{k} = {_show(old[k])} in the folder, absent in this run")
        elif k not in old:
            out.append(f"{prefix}{k} absent in the folder, {_show(new[k])} in this run")
        else:
            out += _diff(old[k], new[k], f"{prefix}{k}.")
    return out


def _study_reasons(old: dict, new: dict, versions_old: dict, versions_new: dict) -> list[str]:
    """Why a stored study and its versions differ from this run's (empty when equal)."""
    old = old if isinstance(old, dict) else {}
    if old.get("name") != new.get("name"):
        return [f"it holds a {old.get('name')!r} study, not {new.get('name')!r}"]
    reasons = []
    if old.get("seed") != new.get("seed"):
        reasons.append(f"it was run with seed {old.get('seed')}, this run uses "
                       f"{new.get('seed')}")
    rest = [{**d.get("params", {}), **{k: v for k, v in d.items()
                                       if k not in ("name", "seed", "params")}}
            for d in (old, new)]
    d = _diff(*rest)
    if d:
        reasons.append("its parameters differ (" + "; ".join(d[:6])
                       + ("; ..." if len(d) > 6 else "") + ")")
    d = _diff(versions_old, versions_new)
    if d:
        reasons.append("it was made with other package versions, and results of "
                       "different versions are not mixed (" + "; ".join(d) + ")")
    return reasons


# ------------------------------------------------------------------------------ codec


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
    """Arrow array of a column's values: native when of one exact type, else pickled."""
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


# ------------------------------------------------------------------------------ the store


class ChunkStore:
    """A folder of chunk files with a fingerprint, a log and (when complete) a manifest.

    Made by :meth:`open`; the runner then calls :meth:`bind`, :meth:`load`,
    :meth:`write` and :meth:`finish`, and :meth:`close` releases the lock.

    Parameters
    ----------
    path : path-like
        The store folder.
    label : str, optional
        How messages name the store (default: its path).
    """

    def __init__(self, path, label: str | None = None) -> None:
        self.path = Path(path)
        self.label = label or str(self.path)
        self.run_id = uuid.uuid4().hex[:12]
        self._fp: dict = {}
        self._fp_sha = ""
        self._runs: dict | None = None
        self._lock = filelock.FileLock(self.path / ".lock", timeout=0, thread_local=False)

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
            Holding the store's lock until :meth:`close`.

        Raises
        ------
        IstlungError
            Not a store, chunks without ``resume``, another fingerprint (the
            message says how it differs), or another run holds the lock.
        """
        st = cls(path, label)
        p, study, vers = st.path, canonical(study or {}), versions()
        if p.exists() and not p.is_dir():
            raise IstlungError(f"chunk store {str(p)!r} exists and is not a folder")
        if not (p / FINGERPRINT).is_file():
            if p.is_dir() and any(q.name.startswith("chunk-") for q in p.iterdir()):
                raise IstlungError(f"cannot use {str(p)!r} as a chunk store: it holds chunk "
                                   f"files but no {FINGERPRINT}")
            try:
                p.mkdir(parents=True, exist_ok=True)
                st._save({"format": FORMAT, "study": study, "versions": vers})
            except OSError as exc:
                raise IstlungError(f"cannot create the chunk store {str(p)!r}: "
                                   f"{exc.strerror or exc}") from None
            st._take_lock("created")
            return st
        old = st._read_fingerprint()
        reasons = _study_reasons(old.get("study", {}), study, old.get("versions", {}), vers)
        if reasons:
            raise IstlungError(f"cannot resume {st.label!r}: " + "; ".join(reasons))
        n_done = len(list(p.glob("chunk-*.parquet")))
        if n_done and not resume:
            raise IstlungError(f"chunk store {str(p)!r} already holds {n_done} chunk(s): "
                               "pass resume=True (--resume) to continue it")
        st._take_lock("opened", chunks_present=n_done)
        st._fp, st._fp_sha, st._runs = old, _sha256(old), old.get("runs")
        remove_parts(p, "chunk-*")  # writes killed before their rename
        return st

    def _read_fingerprint(self) -> dict:
        try:
            fp = json.loads((self.path / FINGERPRINT).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise IstlungError(f"cannot resume {self.label!r}: {FINGERPRINT} is unreadable "
                               f"({exc})") from None
        if not isinstance(fp, dict) or fp.get("format") != FORMAT:
            raise IstlungError(f"cannot resume {self.label!r}: {FINGERPRINT} is not an "
                               f"istlung chunk store of format {FORMAT}")
        return fp

    def _take_lock(self, event: str, **info) -> None:
        """Hold the store's lock while this object is open (one writer); log ``event``."""
        try:
            self._lock.acquire()
        except filelock.Timeout:
            raise IstlungError(f"{self.label!r} is in use by another running study "
                               f"({self._holder()}): wait for it to end or stop it") from None
        self.log(event, **info)

    def _holder(self) -> str:
        """The process holding the lock: the last one that logged opening the store."""
        log = self.path / LOG
        for line in reversed(log.read_text("utf-8").splitlines() if log.is_file() else []):
            try:
                e = json.loads(line)
            except ValueError:  # a line cut by a kill
                continue
            if e.get("event") in ("created", "opened"):
                return f"process {e.get('pid')} on {e.get('host')}"
        return "process unknown"

    def close(self) -> None:
        """Release the lock (the store's files stay); idempotent."""
        self._lock.release()

    def __enter__(self) -> ChunkStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def fingerprint(self) -> dict:
        """The fingerprint (a copy)."""
        return copy.deepcopy(self._fp)

    @property
    def chunk_size(self) -> int | None:
        """Chunk size recorded by a previous run, if any."""
        return None if self._runs is None else int(self._runs["chunk_size"])

    def _save(self, fp: dict) -> None:
        text = json.dumps(fp, indent=2, sort_keys=True, allow_nan=False) + "\n"
        write_bytes(self.path / FINGERPRINT, text.encode())
        self._fp, self._fp_sha = fp, _sha256(fp)

    def bind(self, runs: dict) -> None:
        """Record (fresh store) or check (continued store) the ``runs`` fingerprint.

        Raises
        ------
        IstlungError
            The stored runs differ (task, number of items, chunk size or items).
        """
        runs = canonical(runs)
        if self._runs is None:
            self._save(dict(self._fp, runs=runs))
            self._runs = runs
            return
        diffs = _diff(self._runs, runs)
        if diffs:
            hint = (" (same parameters but different runs: a changed sampler, input file or "
                    "default?)" if len(diffs) == 1 and diffs[0].startswith("items_sha256")
                    else "")
            raise IstlungError(f"cannot resume {self.label!r}: its runs differ from this "
                               f"run's: {'; '.join(diffs)}{hint}")

    def chunk_file(self, c: int) -> Path:
        """Path of chunk ``c``."""
        return self.path / f"chunk-{c:06d}.parquet"

    def load(self, c: int, start: int, stop: int) -> list | None:
        """The decoded results of chunk ``c`` (items ``start:stop``), or None if not stored.

        A file that cannot be read or belongs to another fingerprint is treated as
        missing (it is recomputed and replaced); the log records it.
        """
        # deferred: pyarrow costs 130 ms at import
        import pyarrow.parquet as pq

        f = self.chunk_file(c)
        if not f.is_file():
            return None
        try:
            table = pq.read_table(f)
            meta = json.loads(table.schema.metadata[_META_KEY])
            got = decode_values(table, meta["pickled"])
            if (meta["fingerprint_sha256"], meta["chunk"], meta["start"], meta["stop"],
                    len(got)) == (self._fp_sha, c, start, stop, stop - start):
                return got
            self.log("ignored", chunk=c, reason="belongs to another fingerprint or range")
        except Exception as exc:  # unreadable file: recompute it
            self.log("ignored", chunk=c, reason=f"unreadable: {type(exc).__name__}: {exc}")
        return None

    def write(self, c: int, start: int, stop: int, values: list) -> list:
        """Store chunk ``c`` atomically; return the values as decoded from the stored table
        (so that a fresh run and a continued one hand the study the same data)."""
        # deferred: pyarrow costs 130 ms at import
        import pyarrow as pa
        import pyarrow.parquet as pq

        table, pickled = encode_values(values, start)
        meta = {"format": FORMAT, "chunk": c, "start": start, "stop": stop,
                "fingerprint_sha256": self._fp_sha, "pickled": pickled}
        sink = pa.BufferOutputStream()
        pq.write_table(table.replace_schema_metadata({_META_KEY: json.dumps(meta).encode()}),
                       sink)
        write_bytes(self.chunk_file(c), data := sink.getvalue().to_pybytes())
        self.log("chunk", chunk=c, start=start, stop=stop,
                 failed=sum(isinstance(v, Failure) for v in values),
                 sha256=hashlib.sha256(data).hexdigest())
        return decode_values(table, pickled)

    def finish(self, chunks: list[tuple[int, int]], values: list) -> None:
        """Write ``manifest.json`` (last): every chunk is stored."""
        entries = [{"chunk": c, "file": self.chunk_file(c).name, "start": a, "stop": b,
                    "sha256": hashlib.sha256(self.chunk_file(c).read_bytes()).hexdigest()}
                   for c, (a, b) in enumerate(chunks)]
        kinds = dict(Counter(v.kind for v in values if isinstance(v, Failure)))
        man = {"format": FORMAT, "complete": True, "fingerprint_sha256": self._fp_sha,
               "n_items": len(values), "chunk_size": self._runs["chunk_size"],
               "n_chunks": len(chunks), "n_failed": sum(kinds.values()),
               "failures_by_kind": kinds, "finished": _now(), "chunks": entries}
        write_bytes(self.path / MANIFEST,
                      (json.dumps(man, indent=1, allow_nan=False) + "\n").encode())
        self.log("complete", n_chunks=len(chunks))

    def log(self, event: str, **info) -> None:
        """Append one JSON line to ``log.jsonl`` (one write, so lines never interleave)."""
        rec = {"time": _now(), "run": self.run_id, "pid": os.getpid(),
               "host": socket.gethostname(), "event": event, **info}
        fd = os.open(self.path / LOG, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        try:
            os.write(fd, (json.dumps(canonical(rec)) + "\n").encode())
        finally:
            os.close(fd)
