"""Upcasters: read events written by older schema versions with the current code.

Each upcaster takes the JSON object of one event at version ``v`` and returns it at
``v + 1``; ``upcast`` applies the chain until the type's current ``SCHEMA_VERSION``.
Upcasters work on plain dicts, before validation, so old logs never need old classes.

History
-------
* ``ActionExecuted`` v1 -> v2: the distance moved was called ``moved_m`` and the
  collision flag ``bumped``; v2 names them ``distance`` and ``collided``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from engine.events.types import EVENT_BY_NAME

Upcaster = Callable[[dict[str, Any]], dict[str, Any]]
UPCASTERS: dict[tuple[str, int], Upcaster] = {}


class SchemaVersionError(ValueError):
    pass


def upcaster(type_name: str, from_version: int) -> Callable[[Upcaster], Upcaster]:
    def register(fn: Upcaster) -> Upcaster:
        UPCASTERS[(type_name, from_version)] = fn
        return fn

    return register


@upcaster("ActionExecuted", 1)
def _action_v1_to_v2(d: dict[str, Any]) -> dict[str, Any]:
    d = dict(d)
    d["distance"] = d.pop("moved_m", 0.0)
    d["collided"] = d.pop("bumped", False)
    return d


def upcast(d: dict[str, Any]) -> dict[str, Any]:
    """Bring one event object up to its type's current schema version."""
    name = d.get("type")
    cls = EVENT_BY_NAME.get(str(name))
    if cls is None:
        raise SchemaVersionError(f"unknown event type {name!r}")
    current = cls.SCHEMA_VERSION
    v = int(d.get("v", 1))
    if v > current:
        raise SchemaVersionError(f"{name} schema v{v} is newer than this engine's v{current}; upgrade corelnav")
    while v < current:
        fn = UPCASTERS.get((str(name), v))
        if fn is None:
            raise SchemaVersionError(f"no upcaster for {name} v{v} -> v{v + 1}")
        d = fn(d)
        v += 1
        d["v"] = v
    return d
