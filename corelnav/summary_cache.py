"""A cache of ``corelnav inspect``'s summaries: inspecting a log again decodes nothing.

Why: a summary needs every event of the log decoded and validated (the digest is over
decoded content, the outcome and timelines over the events), which takes numpy,
pydantic, OpenCV and the MCAP reader (~0.45 s of imports alone on a 2-core machine) and
seconds on a long log. People inspect the same log again and again (after a run, in a
triage session, from scripts); a summary is a pure function of the log's bytes and of
this code, so it is cached under a key made of both (issue 12: ``inspect`` start-up):

* the SHA-256 of the log file's bytes (a log whose bytes differ in any way misses),
* this installation's source fingerprint (``corelnav.fingerprint``: every ``.py`` file
  of ``engine``, ``adapters`` and ``corelnav``, with the project's version; any edit misses),
* the options that change what a summary holds (``--timeline``, ``--rescore``).

Where and trust: ``summaries/KEY.json`` in this user's cache directory
(``engine.usercache.cache_home``), not beside the log, so inspecting a log never writes
where it lies. The first line is an HMAC-SHA256 of the rest under this user's secret
(the snapshots' one, ``engine.usercache.secret``), so a summary planted or altered by
anyone else is ignored; the rest is JSON. Only a cache: deleting the directory changes
nothing but speed, a file that fails any check is ignored and rewritten, and one that
cannot be written is skipped silently.

What is stored: only the summaries of intact logs (not truncated, no damage, no
integrity problem), so a damaged log is always examined afresh; the summary as
``inspect --json`` would print it (JSON types, insertion order kept for the text form);
not the log's path, which the caller fills in. At most ``MAX_ENTRIES`` summaries are
kept; writing one more removes the oldest.

This module uses the standard library alone: a hit must not import what it saves.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
from pathlib import Path
from typing import Any

from corelnav.fingerprint import source_fingerprint
from engine import usercache

#: bump when the stored layout changes
FORMAT = 1
SUBDIR = "summaries"
MAX_ENTRIES = 256


def key_of(log: str | Path, *, timeline: bool, rescore: bool) -> str | None:
    """The cache key of ``inspect LOG`` with these options; None where the file cannot be read
    (then the full path reports why)."""
    h = hashlib.sha256()
    try:
        with open(log, "rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
    except OSError:
        return None
    options = f"timeline={int(timeline)},rescore={int(rescore)}"
    return hashlib.sha256(f"corelnav-summary/{FORMAT}:{source_fingerprint()}:{options}:{h.hexdigest()}".encode()).hexdigest()


def _dir() -> Path:
    return usercache.cache_home() / SUBDIR


def load(key: str) -> dict[str, Any] | None:
    """The summary stored under ``key`` if there is one and it verifies (else None)."""
    path = _dir() / f"{key}.json"
    try:
        mac, _, body = path.read_bytes().partition(b"\n")
    except OSError:
        return None
    secret = usercache.secret()
    if secret is None or not hmac.compare_digest(mac, usercache.mac(secret, body)):
        return None
    try:
        stored = json.loads(body)
    except (ValueError, UnicodeDecodeError):
        return None
    if not isinstance(stored, dict) or stored.get("format") != FORMAT or stored.get("key") != key:
        return None
    summary = stored.get("summary")
    return summary if isinstance(summary, dict) else None


def storable(summary: dict[str, Any]) -> bool:
    """Whether a summary is of an intact log (only those are cached)."""
    return (not summary.get("truncated") and summary.get("damage") == "none" and not summary.get("integrity")
            and summary.get("read_error") is None)


def as_stored(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary as a hit returns it: JSON types as ``inspect --json`` prints them, key order
    kept (the text form prints in it), without the log's path."""
    out: dict[str, Any] = json.loads(json.dumps({k: v for k, v in summary.items() if k != "log"}, default=str))
    return out


def store(key: str, summary: dict[str, Any]) -> bool:
    """Keep ``summary`` under ``key`` if it is storable; False where it is not or cannot be written."""
    if not storable(summary):
        return False
    secret = usercache.secret()
    if secret is None:
        return False
    body = json.dumps({"format": FORMAT, "key": key, "summary": as_stored(summary)}, separators=(",", ":")).encode()
    folder = _dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        usercache.write_atomic(folder / f"{key}.json", usercache.mac(secret, body) + b"\n" + body)
        _prune(folder)
    except OSError:
        return False
    return True


def _prune(folder: Path) -> None:
    """Remove the oldest summaries beyond ``MAX_ENTRIES`` (by modification time)."""
    entries = [e for e in os.scandir(folder) if e.name.endswith(".json") and not e.name.startswith(".")]
    if len(entries) <= MAX_ENTRIES:
        return
    entries.sort(key=lambda e: (e.stat().st_mtime_ns, e.name))
    for e in entries[: len(entries) - MAX_ENTRIES]:
        try:
            os.unlink(e.path)
        except OSError:
            pass
