"""The chunk store: task results on disk, one Parquet file per chunk, resumable.

Its folder (each file written atomically, ``manifest.json`` last, a ``.lock`` for one
writer), chunk files (:mod:`istlung.io.chunkfile`) and the rules for continuing it are in
docs/studies.md ("The study folder", "Resume"). Load only stores you trust (pickles).
"""

from __future__ import annotations

import copy
import datetime
import hashlib
import json
import os
import socket
import uuid
from collections import Counter
from pathlib import Path

import filelock

from istlung._json import differences, plain
from istlung._version import versions
from istlung.errors import Failure, IstlungError
from istlung.io._atomic import remove_parts, write_bytes
from istlung.io.chunkfile import read_chunk, write_chunk

FORMAT = "istlung-chunks/2"
FINGERPRINT = "fingerprint.json"
MANIFEST = "manifest.json"
LOG = "log.jsonl"
_WHERE = ("in the folder", "in this run")


def canonical(obj):
    """``obj`` as the JSON data of a fingerprint: :func:`~istlung._json.plain` with
    non-finite floats and objects of no JSON type as their repr."""
    return plain(obj, nonfinite="repr", other="repr")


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
            # deferred: dask costs 130 ms at import (only for items JSON cannot hold)
            from dask.base import tokenize
            try:
                b = b"dask-token:" + tokenize(it, ensure_deterministic=True).encode()
            except Exception as exc:
                raise IstlungError(f"item {k} cannot be stored in a chunk store: it has no "
                                   f"deterministic fingerprint ({exc})") from None
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)
    return h.hexdigest()


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")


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
    d = differences(*rest, _WHERE)
    if d:
        reasons.append("its parameters differ (" + "; ".join(d[:6])
                       + ("; ..." if len(d) > 6 else "") + ")")
    d = differences(versions_old, versions_new, _WHERE)
    if d:
        reasons.append("it was made with other package versions, and results of "
                       "different versions are not mixed (" + "; ".join(d) + ")")
    return reasons


# ------------------------------------------------------------------------------ the store


class ChunkStore:
    """A folder of chunk files with a fingerprint, a log and (when complete) a manifest.

    Made by :meth:`open`; the runner then calls :meth:`bind`, :meth:`write` and
    :meth:`finish`, and :meth:`close` releases the lock.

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

    def bind(self, func, keys, size: int, chunks: list[tuple[int, int]],
             **info) -> dict[int, list]:
        """Record (fresh store) or check (continued store) the runs: task ``func``, items
        identified by ``keys``, ``size`` per chunk, ``chunks`` (start, stop); return the
        chunks stored, number -> decoded results.

        A file that cannot be read or belongs to another fingerprint counts as missing
        (recomputed and replaced; the log says so); while one is missing the store has
        no manifest (it never claims completion), and the log records the run (``info``).

        Raises
        ------
        IstlungError
            The stored runs differ (task, number of items, chunk size or items).
        """
        task = f"{getattr(func, '__module__', '?')}.{getattr(func, '__qualname__', repr(func))}"
        runs = canonical(dict(task=task, n_items=len(keys), chunk_size=size,
                              n_chunks=len(chunks), items_sha256=items_sha256(keys)))
        if self._runs is None:
            self._save(dict(self._fp, runs=runs))
            self._runs = runs
        elif diffs := differences(self._runs, runs, _WHERE):
            hint = (" (same parameters but different runs: a changed sampler, input file or "
                    "default?)" if len(diffs) == 1 and diffs[0].startswith("items_sha256")
                    else "")
            raise IstlungError(f"cannot resume {self.label!r}: its runs differ from this "
                               f"run's: {'; '.join(diffs)}{hint}")
        stored = {c: got for c, (a, b) in enumerate(chunks)
                  if (got := self._load(c, a, b)) is not None}
        if len(stored) < len(chunks):
            (self.path / MANIFEST).unlink(missing_ok=True)
            self.log("run", **info, chunks_loaded=len(stored),
                     chunks_todo=len(chunks) - len(stored))
        return stored

    def chunk_file(self, c: int) -> Path:
        """Path of chunk ``c``."""
        return self.path / f"chunk-{c:06d}.parquet"

    def _load(self, c: int, start: int, stop: int) -> list | None:
        f = self.chunk_file(c)
        if not f.is_file():
            return None
        try:
            got, meta = read_chunk(f)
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
        data, got = write_chunk(values, start, {
            "format": FORMAT, "chunk": c, "start": start, "stop": stop,
            "fingerprint_sha256": self._fp_sha})
        write_bytes(self.chunk_file(c), data)
        self.log("chunk", chunk=c, start=start, stop=stop,
                 failed=sum(isinstance(v, Failure) for v in values),
                 sha256=hashlib.sha256(data).hexdigest())
        return got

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
