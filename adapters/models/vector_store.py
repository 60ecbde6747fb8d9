"""This user's store of text embeddings: a text's vector computed once on this machine, for every later process.

Why (issue 12): MiniLM's forward pass is the largest single part of a bench tick (about a
quarter of an episode, one text per pass on one core), and the texts recur — the same
categories near the same categories, the same instructions — across the episodes of a
sweep, the methods compared on them, the runs a user repeats and the forks of a what-if.
``MiniLMEmbedder`` keeps a memo per process; this store shares the vectors between
processes and runs, so the other bench worker or a later run skips the pass, and a fork
whose texts are all known never imports torch.

Exactness: a text's vector is a function of the text, the weights and the code computing
it (one thread, so a fixed reduction order). Each vector is filed under a *space*: the
model, the distributions that compute it (their ``dist-info`` names: versions), the
machine and its CPU's feature flags (they choose the SIMD kernels). A vector is served
only in the space it was computed in, where this process would compute the same bits;
``tests/models/test_vector_store.py`` pins that a run served from the store has the
digest of a run that computed every vector.

Trust: every row carries an HMAC-SHA256 with this user's secret (``engine.usercache``)
over its space, text and bytes; a row that fails it (planted, altered, written by another
user) is never served. The store is a cache: any error opening, reading or writing it
turns it off for the process and the embedder computes, losing nothing.

Storage: one SQLite file, ``embeddings.sqlite3`` in the cache directory, in WAL mode so
that the bench's workers read and write it at once. ``CORELNAV_NO_VECTOR_STORE=1`` turns
it off (the benchmarks' cold figures; tests of the model itself).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import platform
import sqlite3
import sys
from collections.abc import Sequence
from functools import cache
from pathlib import Path

import numpy as np

from engine import usercache

#: set to 1 to compute every vector (nothing read from or written to the store)
OFF_ENV = "CORELNAV_NO_VECTOR_STORE"
FILE = "embeddings.sqlite3"
#: SQLite's limit on the parameters of one statement is 999 in old builds
_CHUNK = 500
_SCHEMA = "CREATE TABLE IF NOT EXISTS vectors (space TEXT NOT NULL, text TEXT NOT NULL, vec BLOB NOT NULL, mac BLOB NOT NULL, PRIMARY KEY (space, text)) WITHOUT ROWID"


@cache
def _cpu_flags() -> str:
    """The CPU's feature flags (Linux ``/proc/cpuinfo``), or its processor name elsewhere."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return " ".join(sorted(line.split(":", 1)[1].split()))
    except OSError:
        pass
    return platform.processor()


@cache
def distributions(names: tuple[str, ...]) -> tuple[str, ...]:
    """The ``dist-info`` folder names (name and version) of the installed ``names``, from
    ``sys.path``, without importing them (a hit must not import torch)."""
    want = {n.lower().replace("-", "_") for n in names}
    found: set[str] = set()
    for entry in sys.path:
        try:
            listing = os.listdir(entry or ".")
        except OSError:
            continue
        for n in listing:
            if n.endswith(".dist-info") and n.split("-", 1)[0].lower().replace("-", "_") in want:
                found.add(n)
    return tuple(sorted(found))


def space_of(model: str, packages: Sequence[str], dim: int) -> str:
    """The space of ``model``'s vectors computed by ``packages`` on this machine (a SHA-256)."""
    parts = [model, str(dim), *distributions(tuple(packages)), platform.machine(), _cpu_flags(), sys.byteorder]
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()


def _row_mac(key: bytes, space: str, text: str, vec: bytes) -> bytes:
    return hmac.new(key, b"\0".join((space.encode(), text.encode(), vec)), hashlib.sha256).digest()


class VectorStore:
    """The vectors of one space in one SQLite file (see the module note)."""

    def __init__(self, path: Path, space: str, dim: int, key: bytes) -> None:
        self.path = path
        self.space = space
        self.dim = dim
        self._key = key
        self._db: sqlite3.Connection | None = None
        #: vectors served, and rows refused (bad MAC or size) since this store opened
        self.hits = 0
        self.refused = 0
        self.off = False

    @classmethod
    def open(cls, model: str, packages: Sequence[str], dim: int) -> VectorStore | None:
        """This user's store for ``model``; None where it is turned off or no secret can be had."""
        if os.environ.get(OFF_ENV, "") not in ("", "0"):
            return None
        key = usercache.secret()
        if key is None:
            return None
        return cls(usercache.cache_home() / FILE, space_of(model, packages, dim), dim, key)

    def _conn(self) -> sqlite3.Connection | None:
        if self.off:
            return None
        if self._db is None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                fresh = not self.path.exists()
                db = sqlite3.connect(self.path, timeout=10.0, isolation_level=None, check_same_thread=False)
                if fresh:
                    os.chmod(self.path, 0o600)
                db.execute("PRAGMA journal_mode=WAL")
                db.execute("PRAGMA synchronous=NORMAL")  # a cache: a lost last write is recomputed
                db.execute(_SCHEMA)
                self._db = db
            except (sqlite3.Error, OSError):
                self.off = True
                return None
        return self._db

    def get(self, texts: Sequence[str]) -> dict[str, np.ndarray]:
        """The stored vectors of ``texts`` whose rows pass their MAC (read-only float32 rows)."""
        db = self._conn()
        if db is None or not texts:
            return {}
        unique = list(dict.fromkeys(texts))
        out: dict[str, np.ndarray] = {}
        try:
            for i in range(0, len(unique), _CHUNK):
                part = unique[i : i + _CHUNK]
                marks = ",".join("?" * len(part))
                rows = db.execute(f"SELECT text, vec, mac FROM vectors WHERE space = ? AND text IN ({marks})", (self.space, *part)).fetchall()
                for text, vec, mac in rows:
                    if len(vec) != 4 * self.dim or not hmac.compare_digest(mac, _row_mac(self._key, self.space, text, vec)):
                        self.refused += 1
                        continue
                    row = np.frombuffer(vec, dtype="<f4").astype(np.float32)
                    row.flags.writeable = False
                    out[text] = row
        except sqlite3.Error:
            self.off = True
            return {}
        self.hits += len(out)
        return out

    def put(self, vectors: dict[str, np.ndarray]) -> None:
        """File ``vectors`` (text -> float32 vector of ``dim``). A row already there is replaced:
        in one space a text has one vector, and a row refused for its MAC gets a good one."""
        db = self._conn()
        if db is None or not vectors:
            return
        rows = []
        for text, v in vectors.items():
            vec = np.ascontiguousarray(v, dtype="<f4").tobytes()
            if len(vec) != 4 * self.dim:
                raise ValueError(f"a vector of {len(vec) // 4} values; the store's space has {self.dim}")
            rows.append((self.space, text, vec, _row_mac(self._key, self.space, text, vec)))
        try:
            db.executemany("INSERT OR REPLACE INTO vectors (space, text, vec, mac) VALUES (?, ?, ?, ?)", rows)
        except sqlite3.Error:
            self.off = True

    def close(self) -> None:
        if self._db is not None:
            self._db.close()
            self._db = None
