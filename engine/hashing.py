"""Canonical state hashes: the same state gives the same hash in any process.

Dataclasses hash field by field in declaration order, dicts by sorted key, sets
sorted, arrays by dtype, shape and raw bytes (``engine.events.codec``), pydantic
models through their Python dump. No ``hash()`` (salted per process) is involved.
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import Any

import numpy as np
from pydantic import BaseModel

from engine.events.codec import content_digest


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, BaseModel):
        return _plain(value.model_dump(mode="python"))
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, frozenset | set):
        items = [_plain(v) for v in value]
        return sorted(items, key=lambda x: repr(x))
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def state_hash(state: Any) -> str:
    """SHA-256 over the canonical content of a state (arrays included)."""
    return str(content_digest(_plain(state), hashlib.sha256()).hexdigest())
