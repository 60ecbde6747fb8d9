"""This user's cache: where it lives, the secret that MACs what corelnav caches, atomic writes.

Why a module of its own: the snapshot store (``engine.snapshots``) and the summary cache
of ``corelnav inspect`` (``corelnav.summary_cache``) both keep files that are only a
cache and must never be trusted when someone else wrote them. The summary cache is read
on a path that must not import numpy or pydantic (issue 12), so what they share sits
here, on the standard library alone.

- The cache directory: ``$CORELNAV_CACHE_DIR``, else ``$XDG_CACHE_HOME/corelnav``, else
  ``~/.cache/corelnav``.
- The MAC secret: ``$CORELNAV_SNAPSHOT_KEY``, else ``snapshot.key`` in the cache directory;
  32 random bytes, created on first use with mode 0600, so that only this user can
  compute a valid MAC (HMAC-SHA256) and a file planted or altered by anyone else is refused.
"""

from __future__ import annotations

import hashlib
import hmac
import os
from pathlib import Path

#: the MAC secret's location (override for tests and shared setups)
KEY_ENV = "CORELNAV_SNAPSHOT_KEY"
#: the cache directory (override for tests, CI and read-only homes)
DIR_ENV = "CORELNAV_CACHE_DIR"


def cache_home() -> Path:
    """This user's corelnav cache directory (not created here)."""
    env = os.environ.get(DIR_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "corelnav"


def secret_path() -> Path:
    env = os.environ.get(KEY_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "corelnav" / "snapshot.key"


def secret() -> bytes | None:
    """This user's MAC secret (created on first use, mode 0600); None if it cannot be had."""
    path = secret_path()
    try:
        data = path.read_bytes()
        if len(data) >= 32:
            return data
    except OSError:
        pass
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(os.urandom(32))  # what secrets.token_bytes(32) returns; secrets costs ~4 ms to import
        return path.read_bytes()
    except FileExistsError:
        try:
            return path.read_bytes()
        except OSError:
            return None
    except OSError:
        return None


def mac(key: bytes, body: bytes) -> bytes:
    """HMAC-SHA256 (hex) of a cached file's body: the first line of its file."""
    return hmac.new(key, body, hashlib.sha256).hexdigest().encode()


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a reader sees the old file or the new one, never half.

    The temporary file is made as ``tempfile.mkstemp`` makes one (a random name, created
    exclusively, mode 0600) without importing ``tempfile``: with ``shutil``, ``random``,
    ``lzma`` and ``bz2`` it was 3 ms of a first ``corelnav inspect`` (issue 12).
    """
    for _ in range(100):  # a name taken (by a writer beside this one): draw another
        tmp = path.parent / f".tmp-{os.urandom(6).hex()}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(f"{path.parent}: no free temporary name")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
