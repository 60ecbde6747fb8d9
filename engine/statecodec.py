"""A ``MissionState`` as plain arrays and JSON: the snapshot format that cannot run code.

``encode(state)`` gives a JSON-able tree and its numpy arrays, named in the tree by their
SHA-256 (``array_id``), so that a subtree's encoding does not depend on where it sits
and successive snapshots of a run can reuse it (``EncodeMemo``); ``decode`` rebuilds
the state from them. Only the types listed here can come back: the state's own frozen
dataclasses, the pydantic value types and events it holds (validated by pydantic),
tuples, frozensets, dicts with any hashable key, and arrays of numeric dtypes. Anything
else — an unknown type name, an object array, a malformed node — raises
:class:`StateCodecError`. Arrays are stored with ``numpy.save`` and read with
``allow_pickle=False``, so loading never unpickles.
"""

from __future__ import annotations

import hashlib
from dataclasses import fields, is_dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from engine.events.base import CameraIntrinsics, Pose
from engine.events.types import Assignment, Clause, TaskSpec, Waypoint, validate_event
from engine.reducers.rules import FoldRules
from engine.reducers.state import (
    Answer,
    Hypothesis,
    InstanceRecord,
    MissionState,
    ModelCache,
    OccupancyMap,
    RobotState,
    TaskState,
    Topology,
    TopoNode,
)


class StateCodecError(ValueError):
    """A snapshot tree that is not a state this code wrote."""


DATACLASSES: dict[str, type] = {
    c.__name__: c
    for c in (MissionState, OccupancyMap, InstanceRecord, TopoNode, Topology, TaskState, Hypothesis, RobotState, Answer, ModelCache, FoldRules)
}
VALUES: dict[str, type[BaseModel]] = {c.__name__: c for c in (Pose, CameraIntrinsics, Waypoint, TaskSpec, Clause, Assignment)}
#: numeric dtypes only: no object arrays, ever
DTYPES = frozenset({"bool", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "float32", "float64"})


def array_id(a: np.ndarray) -> str:
    """An array's name in a snapshot: SHA-256 of its dtype, shape and bytes."""
    h = hashlib.sha256(f"{a.dtype.str}:{a.shape}:".encode())
    h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


class EncodeMemo:
    """Encoded subtrees of state objects already seen, by identity (the next snapshot's).

    State is immutable and successive states share every part that did not change (an
    instance not observed since, the topology's nodes...), so a run's snapshots encode
    only what changed. Each entry keeps its object alive (so an ``id`` cannot be reused
    while remembered); after each ``encode`` only the objects of that state are kept.
    """

    def __init__(self) -> None:
        #: id(dataclass) -> (the object, its subtree, the arrays the subtree names)
        self.nodes: dict[int, tuple[Any, Any, tuple[tuple[str, np.ndarray], ...]]] = {}
        #: id(array) -> (the array, its array_id)
        self.arrays: dict[int, tuple[np.ndarray, str]] = {}


def encode(state: MissionState, memo: EncodeMemo | None = None) -> tuple[Any, dict[str, np.ndarray]]:
    """The state as a JSON-able tree and its arrays by ``array_id`` (``{"$a": id}`` in the tree).

    With ``memo`` (kept by the caller between snapshots of one run), a dataclass met in
    the previous state is not encoded again; the result is the same either way.
    """
    arrays: dict[str, np.ndarray] = {}
    now = EncodeMemo()
    before = memo if memo is not None else EncodeMemo()
    #: the arrays named so far inside each dataclass being encoded (innermost last)
    open_nodes: list[list[tuple[str, np.ndarray]]] = [[]]

    def enc_array(v: np.ndarray) -> str:
        if str(v.dtype) not in DTYPES:
            raise StateCodecError(f"array of dtype {v.dtype} cannot be snapshotted")
        hit = now.arrays.get(id(v)) or before.arrays.get(id(v))
        aid = hit[1] if hit is not None and hit[0] is v else array_id(v)
        now.arrays[id(v)] = (v, aid)
        arrays[aid] = v
        open_nodes[-1].append((aid, v))
        return aid

    def enc_dataclass(v: Any) -> Any:
        hit = before.nodes.get(id(v))
        if hit is not None and hit[0] is v:
            for aid, a in hit[2]:
                arrays[aid] = a
                now.arrays[id(a)] = (a, aid)
            open_nodes[-1].extend(hit[2])
            now.nodes[id(v)] = hit
            return hit[1]
        name = type(v).__name__
        cls = DATACLASSES.get(name)
        if cls is None or cls is not type(v):
            raise StateCodecError(f"{name} is not a state type")
        open_nodes.append([])
        out = {"$dc": name, "f": {f.name: enc(getattr(v, f.name)) for f in fields(cls)}}
        inside = tuple(open_nodes.pop())
        open_nodes[-1].extend(inside)
        now.nodes[id(v)] = (v, out, inside)
        return out

    def enc(v: Any) -> Any:
        if v is None or isinstance(v, bool | int | float | str):
            return v
        if isinstance(v, np.ndarray):
            return {"$a": enc_array(v)}
        if isinstance(v, np.generic):
            return v.item()
        if is_dataclass(v) and not isinstance(v, type):
            return enc_dataclass(v)
        if isinstance(v, BaseModel):
            name = type(v).__name__
            if VALUES.get(name) is type(v):
                return {"$v": name, "d": v.model_dump(mode="json")}
            return {"$e": v.model_dump(mode="json")}
        if isinstance(v, tuple):
            return {"$t": [enc(x) for x in v]}
        if isinstance(v, frozenset):
            return {"$fs": sorted((enc(x) for x in v), key=repr)}
        if isinstance(v, dict):
            return {"$d": [[enc(k), enc(x)] for k, x in v.items()]}
        if isinstance(v, list):
            return {"$l": [enc(x) for x in v]}
        raise StateCodecError(f"{type(v).__name__} cannot be snapshotted")

    tree = enc(state)
    if memo is not None:
        memo.nodes, memo.arrays = now.nodes, now.arrays
    return tree, arrays


def _hashable(v: Any) -> Any:
    if isinstance(v, list):
        raise StateCodecError("a list cannot be a dict key")
    return v


def decode(tree: Any, arrays: dict[str, np.ndarray]) -> MissionState:
    def dec(v: Any) -> Any:
        if v is None or isinstance(v, bool | int | float | str):
            return v
        if not isinstance(v, dict) or len(v) not in (1, 2):
            raise StateCodecError(f"malformed node {str(v)[:60]!r}")
        if "$a" in v:
            i = v["$a"]
            if not isinstance(i, str) or i not in arrays:
                raise StateCodecError(f"array reference {str(i)[:16]!r} names no array of the snapshot")
            a = arrays[i]
            a.flags.writeable = False  # reducers rely on read-only state arrays
            return a
        if "$dc" in v:
            cls = DATACLASSES.get(str(v["$dc"]))
            body = v.get("f")
            if cls is None or not isinstance(body, dict):
                raise StateCodecError(f"unknown state type {v['$dc']!r}")
            names = {f.name for f in fields(cls)}
            if not set(body) <= names:
                raise StateCodecError(f"{cls.__name__}: unknown fields {sorted(set(body) - names)}")
            try:
                return cls(**{k: dec(x) for k, x in body.items()})
            except TypeError as e:
                raise StateCodecError(f"{cls.__name__}: {e}") from None
        if "$v" in v:
            model = VALUES.get(str(v["$v"]))
            if model is None:
                raise StateCodecError(f"unknown value type {v['$v']!r}")
            try:
                return model.model_validate(v.get("d"))
            except ValidationError as e:
                raise StateCodecError(f"{model.__name__}: {e.errors()[0]['msg']}") from None
        if "$e" in v:
            try:
                return validate_event(v["$e"])
            except ValidationError as e:
                raise StateCodecError(f"event: {e.errors()[0]['msg']}") from None
        for tag, build in (("$t", tuple), ("$fs", frozenset), ("$l", list)):
            if tag in v:
                items = v[tag]
                if not isinstance(items, list):
                    raise StateCodecError(f"{tag} expects a list")
                return build(dec(x) for x in items)
        if "$d" in v:
            pairs = v["$d"]
            if not isinstance(pairs, list) or not all(isinstance(p, list) and len(p) == 2 for p in pairs):
                raise StateCodecError("$d expects [key, value] pairs")
            return {_hashable(dec(k)): dec(x) for k, x in pairs}
        raise StateCodecError(f"unknown node {sorted(v)!r}")

    state = dec(tree)
    if not isinstance(state, MissionState):
        raise StateCodecError(f"the snapshot holds a {type(state).__name__}, not a MissionState")
    return state
