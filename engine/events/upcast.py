"""Upcasters: read events written by older schema versions with the current code.

Each upcaster takes the JSON object of one event at version ``v`` and returns it at
``v + 1``; ``upcast`` applies the chain until the type's current ``SCHEMA_VERSION``.
Upcasters work on plain dicts, before validation, so old logs never need old classes.

History
-------
* ``ActionExecuted`` v1 -> v2: the distance moved was called ``moved_m`` and the
  collision flag ``bumped``; v2 names them ``distance`` and ``collided``.
* ``CommandIssued`` v1 -> v2: ``purpose`` was free text with a task suffix
  (``"explore:t1"``, ``"target:t2"``, ``"unsafe goal: (1.00, 2.00) is not known free
  space"``); v2 has a typed ``purpose`` kind, ``task`` and ``note``. This is the one
  place where the old text is read.
* ``MissionStarted`` v1 -> v2: ``max_rounds`` (the runtime's round limit, 4 then).
* ``ModelRequested`` v1 -> v2: ``attempt`` (for the instruction parser it was the last
  field of the request id; other requests were first attempts).
* ``FrameObserved`` and ``PanoramaCaptured`` v1 -> v2: ``instances`` (ids taken as
  global) and ``categories`` became ``mask`` (local detection ids) and ``detections``
  (id, category, score); v1 carried no scores, so each detection gets 1.0.
* ``FrameObserved`` and ``PanoramaCaptured`` v2 -> v3: pixels follow the ROS/OpenCV
  convention (pixel ``u``'s centre at ``u``, where v2 put it at ``u + 0.5``); the
  camera's ``cx`` and ``cy`` move by half a pixel so that every ray stays where it was
  (a centred 160-pixel camera's ``cx`` 80.0 becomes 79.5). v3 cameras also carry their
  mounting (``forward_m``, ``left_m``, ``yaw``, ``mount``), absent before: the camera sat
  at the robot's origin, as the defaults say.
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


#: v1 purpose texts without a task suffix, and the v2 kind each became
_V1_PURPOSES = {
    "escape": "escape",
    "idle": "idle",
    "no feasible frontier": "no_frontier",
    "topology node": "topology_node",
    "complementary view": "complementary_view",
    "final step toward the target": "final",
    "": "none",
}


@upcaster("CommandIssued", 1)
def _command_v1_to_v2(d: dict[str, Any]) -> dict[str, Any]:
    d = dict(d)
    text = str(d.pop("purpose", "") or "")
    task: str | None = None
    note = ""
    if text.startswith("unsafe goal:"):
        kind, note = "unsafe", text.split(":", 1)[1].strip()
    elif text in _V1_PURPOSES:
        kind = _V1_PURPOSES[text]
    elif ":" in text and text.split(":", 1)[0] in ("explore", "view", "cover", "target", "final"):
        kind, rest = text.split(":", 1)
        task = rest or None
    else:
        kind, note = "none", text
    d.update(purpose=kind, task=task, note=note)
    return d


@upcaster("MissionStarted", 1)
def _mission_started_v1_to_v2(d: dict[str, Any]) -> dict[str, Any]:
    return {**d, "max_rounds": 4}


@upcaster("ModelRequested", 1)
def _model_requested_v1_to_v2(d: dict[str, Any]) -> dict[str, Any]:
    attempt = 0
    rid = str(d.get("request_id", ""))
    if d.get("kind") == "parse_instruction" and rid.rsplit(":", 1)[-1].isdigit():
        attempt = int(rid.rsplit(":", 1)[-1])
    return {**d, "attempt": attempt}


def _detections_v1(obj: dict[str, Any]) -> dict[str, Any]:
    obj = dict(obj)
    cats = obj.pop("categories", None) or {}
    obj["mask"] = obj.pop("instances")
    obj["detections"] = [{"id": int(k), "category": str(v), "score": 1.0} for k, v in sorted(cats.items(), key=lambda kv: int(kv[0]))]
    return obj


@upcaster("FrameObserved", 1)
def _frame_v1_to_v2(d: dict[str, Any]) -> dict[str, Any]:
    return _detections_v1(d)


@upcaster("PanoramaCaptured", 1)
def _panorama_v1_to_v2(d: dict[str, Any]) -> dict[str, Any]:
    return {**d, "views": [_detections_v1(v) for v in d.get("views", ())]}


def _half_pixel(d: dict[str, Any]) -> dict[str, Any]:
    cam = dict(d["camera"])
    cam["cx"] = float(cam["cx"]) - 0.5
    cam["cy"] = float(cam["cy"]) - 0.5
    return {**d, "camera": cam}


@upcaster("FrameObserved", 2)
def _frame_v2_to_v3(d: dict[str, Any]) -> dict[str, Any]:
    return _half_pixel(d)


@upcaster("PanoramaCaptured", 2)
def _panorama_v2_to_v3(d: dict[str, Any]) -> dict[str, Any]:
    return _half_pixel(d)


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
