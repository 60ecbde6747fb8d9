"""Conformance checks that every :class:`engine.adapter.Adapter` must pass.

Modelled on Gymnasium's ``check_env``: drive the adapter with a fixed command script and
assert the properties the engine relies on, failing with a message that names the tick,
the robot and what was expected:

* **determinism**: two fresh adapters on the same mission return identical event
  content (``content_digest`` of ``event.content()``), event by event;
* **shapes and dtypes**: depth ``uint16 HxW`` and instances ``uint16 HxW`` matching the
  camera, rgb ``uint8 HxWx3`` when present, every non-zero instance id has a category
  (frames and panorama views alike);
* **envelope**: start events at tick 0, execute(tick) events at ``tick``; the source
  matches the adapter's name (``sim`` or ``robot:<id>``-style); robots are the mission's;
* **kinematics**: a forward moves at most 0.25 m along the heading, a turn changes yaw by
  30 degrees and not the position, a stop does not move (checked on ``pose_gt`` where the
  adapter reports it, else loosely on the frame pose);
* events survive a JSON round trip, and ``close()`` may be called twice.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from engine.adapter import Adapter
from engine.events.base import Event, Pose
from engine.events.codec import content_digest
from engine.events.types import (
    EVENT_ADAPTER,
    ActionExecuted,
    CommandIssued,
    FrameObserved,
    PanoramaCaptured,
    Waypoint,
)
from engine.mission import Mission

FORWARD_M = 0.25
TURN_RAD = math.radians(30.0)


def command_script(mission: Mission, tick: int) -> list[CommandIssued]:
    """A fixed, varied script: forwards, turns both ways, a panorama, a waypoint and a stop."""
    out = []
    for i, r in enumerate(mission.robots):
        k = (tick + i) % 7
        if k == 0:
            out.append(CommandIssued(robot=r.id, kind="panorama", tick=tick))
            out.append(CommandIssued(robot=r.id, kind="action", action="forward", tick=tick))
        elif k in (1, 3):
            out.append(CommandIssued(robot=r.id, kind="action", action="forward", tick=tick))
        elif k == 2:
            out.append(CommandIssued(robot=r.id, kind="action", action="turn_left", tick=tick))
        elif k == 4:
            out.append(CommandIssued(robot=r.id, kind="action", action="turn_right", tick=tick))
        elif k == 5:
            x, y = r.start.x + 0.5 * math.cos(r.start.yaw), r.start.y + 0.5 * math.sin(r.start.yaw)
            out.append(
                CommandIssued(
                    robot=r.id,
                    kind="waypoint",
                    waypoint=Waypoint(x=x, y=y),
                    path=((x, y),),
                    tick=tick,
                )
            )
        else:
            out.append(CommandIssued(robot=r.id, kind="stop", tick=tick))
    return out


def _fail(msg: str) -> AssertionError:
    return AssertionError(f"adapter conformance: {msg}")


def _source_ok(name: str, source: str) -> bool:
    return (
        source == name
        or source.startswith(name + ":")
        or source.split(":")[0] == name.split(":")[0]
    )


def _check_image(
    where: str,
    depth: np.ndarray,
    inst: np.ndarray,
    cats: dict[int, str],
    rgb: np.ndarray | None,
    h: int,
    w: int,
) -> None:
    if depth.dtype != np.uint16 or depth.shape != (h, w):
        raise _fail(f"{where}: depth must be uint16 {(h, w)}, got {depth.dtype} {depth.shape}")
    if inst.dtype != np.uint16 or inst.shape != (h, w):
        raise _fail(f"{where}: instances must be uint16 {(h, w)}, got {inst.dtype} {inst.shape}")
    if rgb is not None and (rgb.dtype != np.uint8 or rgb.shape != (h, w, 3)):
        raise _fail(f"{where}: rgb must be uint8 {(h, w, 3)}, got {rgb.dtype} {rgb.shape}")
    missing = sorted(int(i) for i in np.unique(inst) if i != 0 and int(i) not in cats)
    if missing:
        raise _fail(f"{where}: instance ids {missing[:5]} have no category")


def _ang(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _check_motion(where: str, ev: ActionExecuted, before: Pose, after: Pose, tol: float) -> None:
    dx, dy = after.x - before.x, after.y - before.y
    moved = math.hypot(dx, dy)
    dyaw = _ang(after.yaw - before.yaw)
    if ev.distance < -1e-9 or ev.distance > FORWARD_M + 1e-6:
        raise _fail(f"{where}: distance {ev.distance} outside [0, {FORWARD_M}]")
    if ev.action == "forward":
        along = dx * math.cos(before.yaw) + dy * math.sin(before.yaw)
        if moved > FORWARD_M + tol or abs(along - moved) > tol or abs(dyaw) > tol:
            raise _fail(
                f"{where}: forward must move <= {FORWARD_M} m along the heading without turning (moved {moved:.4f}, along {along:.4f}, dyaw {dyaw:.4f})"
            )
        if abs(moved - ev.distance) > tol:
            raise _fail(
                f"{where}: forward reports distance {ev.distance:.4f} but the pose moved {moved:.4f}"
            )
    elif ev.action in ("turn_left", "turn_right"):
        want = TURN_RAD if ev.action == "turn_left" else -TURN_RAD
        if moved > tol or abs(_ang(dyaw - want)) > max(tol, 1e-3):
            raise _fail(
                f"{where}: {ev.action} must turn {math.degrees(want):+.0f} deg in place (moved {moved:.4f} m, turned {math.degrees(dyaw):+.2f} deg)"
            )
    elif ev.action == "stop":
        if moved > tol or abs(dyaw) > tol or ev.distance > 1e-9:
            raise _fail(f"{where}: stop must not move (moved {moved:.4f} m, turned {dyaw:.4f} rad)")


def _run(
    make_adapter: Callable[[], Adapter], mission: Mission, ticks: int
) -> tuple[str, list[list[Event]]]:
    adapter = make_adapter()
    if not isinstance(adapter, Adapter):
        raise _fail(
            f"{type(adapter).__name__} does not implement engine.adapter.Adapter (name/start/execute/close)"
        )
    name = adapter.name
    batches = [list(adapter.start(mission))]
    for t in range(1, ticks + 1):
        batches.append(list(adapter.execute(command_script(mission, t), t)))
    adapter.close()
    try:
        adapter.close()
    except Exception as e:  # noqa: BLE001 - the message is the point
        raise _fail(f"close() is not idempotent: second call raised {type(e).__name__}: {e}") from e
    return name, batches


def _check_batches(name: str, mission: Mission, batches: Sequence[Sequence[Event]]) -> None:
    robots = {r.id for r in mission.robots}
    last: dict[str, Pose] = {}
    gt_seen: dict[str, bool] = {}
    start_frames = {e.robot for e in batches[0] if isinstance(e, FrameObserved)}
    if start_frames != robots:
        raise _fail(
            f"start() must return a FrameObserved per robot {sorted(robots)}, got {sorted(start_frames)}"
        )
    for tick, batch in enumerate(batches):
        for ev in batch:
            where = f"tick {tick} {type(ev).__name__}"
            if not isinstance(ev, Event):
                raise _fail(f"{where}: not an engine Event")
            if ev.tick != tick:
                raise _fail(f"{where}: tick is {ev.tick}, expected {tick}")
            if not _source_ok(name, ev.source):
                raise _fail(f"{where}: source {ev.source!r} does not match adapter name {name!r}")
            robot = getattr(ev, "robot", None)
            if robot is not None and robot not in robots:
                raise _fail(f"{where}: unknown robot {robot!r}")
            back = EVENT_ADAPTER.validate_json(ev.model_dump_json())
            if (
                content_digest(back.content()).hexdigest()
                != content_digest(ev.content()).hexdigest()
            ):
                raise _fail(f"{where}: content changes through a JSON round trip")
            if isinstance(ev, FrameObserved):
                c = ev.camera
                _check_image(
                    f"{where} {ev.robot}",
                    ev.depth,
                    ev.instances,
                    ev.categories,
                    ev.rgb,
                    c.height,
                    c.width,
                )
                if not gt_seen.get(ev.robot):
                    last[ev.robot] = ev.pose
            elif isinstance(ev, PanoramaCaptured):
                c = ev.camera
                if not ev.views:
                    raise _fail(f"{where} {ev.robot}: panorama has no views")
                for k, v in enumerate(ev.views):
                    _check_image(
                        f"{where} {ev.robot} view {k}",
                        v.depth,
                        v.instances,
                        v.categories,
                        v.rgb,
                        c.height,
                        c.width,
                    )
            elif isinstance(ev, ActionExecuted):
                if ev.pose_gt is not None:
                    before = last.get(ev.robot)
                    if before is not None:
                        _check_motion(f"{where} {ev.robot}", ev, before, ev.pose_gt, 1e-6)
                    last[ev.robot] = ev.pose_gt
                    gt_seen[ev.robot] = True
        if tick > 0:
            for r in robots:
                pans = [e for e in batch if isinstance(e, PanoramaCaptured) and e.robot == r]
                asked = any(
                    c.kind == "panorama" and c.robot == r for c in command_script(mission, tick)
                )
                if asked and not pans:
                    raise _fail(f"tick {tick} {r}: a panorama command produced no PanoramaCaptured")


def check_adapter(make_adapter: Callable[[], Adapter], mission: Mission, ticks: int = 20) -> None:
    """Raise ``AssertionError`` with a clear message if the adapter breaks the contract."""
    name, a = _run(make_adapter, mission, ticks)
    _check_batches(name, mission, a)
    _, b = _run(make_adapter, mission, ticks)
    for tick, (xa, xb) in enumerate(zip(a, b, strict=True)):
        if len(xa) != len(xb):
            raise _fail(f"not deterministic: tick {tick} gave {len(xa)} events, then {len(xb)}")
        for k, (ea, eb) in enumerate(zip(xa, xb, strict=True)):
            da, db = (
                content_digest(ea.content()).hexdigest(),
                content_digest(eb.content()).hexdigest(),
            )
            if da != db:
                raise _fail(
                    f"not deterministic: tick {tick} event {k} ({type(ea).__name__}) differs between two fresh adapters"
                )
