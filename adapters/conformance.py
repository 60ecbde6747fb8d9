"""Conformance checks that every :class:`engine.adapter.Adapter` must pass.

Modelled on Gymnasium's ``check_env``: drive the adapter with a fixed command script and
assert the properties the engine relies on, failing with a message that names the tick,
the robot and what was expected:

* **determinism**: two fresh adapters on the same mission return identical event
  content (``content_digest`` of ``event.content()``), event by event;
* **shapes and dtypes**: depth ``uint16 HxW`` matching the camera, the mask ``uint16``
  of the depth's shape, rgb ``uint8 HxWx3`` when present (frames and panorama views alike);
* **detections**: every non-zero mask id has exactly one detection and every detection's
  id is in the mask; categories are words of ``engine.vocabulary``; scores lie in [0, 1];
* **envelope**: start events at tick 0, execute(tick) events at ``tick``; the source
  matches the adapter's name (``sim`` or ``robot:<id>``-style); robots are the mission's;
* **kinematics**: a forward moves at most 0.25 m along the heading, a turn changes yaw by
  30 degrees and not the position, a stop does not move (checked on ``pose_gt`` where the
  adapter reports it, from the mission's start poses; reported poses may drift, so they
  are not checked);
* events survive a JSON round trip, and ``close()`` may be called twice;
* **snapshot/restore** (adapters that have them, ``engine.adapter.Snapshottable``): at
  every few ticks the snapshot survives a JSON round trip, and a fresh adapter restored
  from it returns exactly the original's events for every later tick of the script (what
  lets a what-if fork restore the simulator instead of re-simulating its prefix).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence

import numpy as np
from pydantic import ValidationError

from engine.adapter import Adapter
from engine.events.base import Event, Pose
from engine.events.codec import content_digest
from engine.events.types import (
    ActionExecuted,
    CommandIssued,
    Detection,
    FrameObserved,
    PanoramaCaptured,
    Waypoint,
    validate_event,
)
from engine.mission import Mission
from engine.vocabulary import CATEGORIES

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


_VOCABULARY = frozenset(CATEGORIES)


def _check_image(
    where: str,
    depth: np.ndarray,
    mask: np.ndarray,
    detections: Sequence[Detection],
    rgb: np.ndarray | None,
    h: int,
    w: int,
) -> None:
    if depth.dtype != np.uint16 or depth.shape != (h, w):
        raise _fail(f"{where}: depth must be uint16 {(h, w)}, got {depth.dtype} {depth.shape}")
    if mask.dtype != np.uint16 or mask.shape != depth.shape:
        raise _fail(f"{where}: mask must be uint16 of the depth's shape {depth.shape}, got {mask.dtype} {mask.shape}")
    if rgb is not None and (rgb.dtype != np.uint8 or rgb.shape != (h, w, 3)):
        raise _fail(f"{where}: rgb must be uint8 {(h, w, 3)}, got {rgb.dtype} {rgb.shape}")
    ids = [d.id for d in detections]
    twice = sorted({i for i in ids if ids.count(i) > 1})
    if twice:
        raise _fail(f"{where}: detection ids {twice[:5]} appear more than once")
    present = {int(i) for i in np.unique(mask) if i != 0}
    missing = sorted(present - set(ids))
    if missing:
        raise _fail(f"{where}: mask ids {missing[:5]} have no detection")
    absent = sorted(set(ids) - present)
    if absent:
        raise _fail(f"{where}: detection ids {absent[:5]} are not in the mask")
    for d in detections:
        if d.category not in _VOCABULARY:
            raise _fail(f"{where}: detection {d.id} has category {d.category!r}, not in engine.vocabulary")
        if not 0.0 <= d.score <= 1.0:
            raise _fail(f"{where}: detection {d.id} has score {d.score}, expected one in [0, 1]")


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
    #: the last true pose per robot (from ``pose_gt``), starting at the mission's starts
    last: dict[str, Pose] = {r.id: r.start for r in mission.robots}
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
            if isinstance(ev, FrameObserved):
                c = ev.camera
                _check_image(
                    f"{where} {ev.robot}",
                    ev.depth,
                    ev.mask,
                    ev.detections,
                    ev.rgb,
                    c.height,
                    c.width,
                )
            elif isinstance(ev, PanoramaCaptured):
                c = ev.camera
                if not ev.views:
                    raise _fail(f"{where} {ev.robot}: panorama has no views")
                for k, v in enumerate(ev.views):
                    _check_image(
                        f"{where} {ev.robot} view {k}",
                        v.depth,
                        v.mask,
                        v.detections,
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
            try:
                back = validate_event(json.loads(ev.model_dump_json()))
            except ValidationError as e:
                raise _fail(f"{where}: not a valid event after a JSON round trip: {str(e).splitlines()[:3]}") from e
            if (
                content_digest(back.content()).hexdigest()
                != content_digest(ev.content()).hexdigest()
            ):
                raise _fail(f"{where}: content changes through a JSON round trip")
        if tick > 0:
            for r in robots:
                pans = [e for e in batch if isinstance(e, PanoramaCaptured) and e.robot == r]
                asked = any(
                    c.kind == "panorama" and c.robot == r for c in command_script(mission, tick)
                )
                if asked and not pans:
                    raise _fail(f"tick {tick} {r}: a panorama command produced no PanoramaCaptured")


def _digests(events: Sequence[Event]) -> list[str]:
    return [content_digest(e.content()).hexdigest() for e in events]


def snapshot_script(mission: Mission, tick: int) -> list[CommandIssued]:
    """Commands that leave state between ticks: a waypoint 1 m away every sixth tick and no
    other motion until the next (the path is followed across snapshots), and a panorama
    every other tick (objects seen again while a tracker remembers them)."""
    out = []
    for i, r in enumerate(mission.robots):
        k = (tick + i) % 6
        if k == 1:
            x, y = r.start.x + 1.0 * math.cos(r.start.yaw + tick), r.start.y + 1.0 * math.sin(r.start.yaw + tick)
            out.append(CommandIssued(robot=r.id, kind="waypoint", waypoint=Waypoint(x=x, y=y, yaw=r.start.yaw),
                                     path=((x, y),), tick=tick))
        elif k % 2 == 0:
            out.append(CommandIssued(robot=r.id, kind="panorama", tick=tick))
    return out


def check_snapshots(make_adapter: Callable[[], Adapter], mission: Mission, ticks: int = 12, every: int = 3) -> None:
    """A restored adapter continues exactly like the original (skipped without ``snapshot``)."""
    original = make_adapter()
    if not callable(getattr(original, "snapshot", None)) or not callable(getattr(original, "restore", None)):
        return
    original.start(mission)
    snaps: dict[int, dict[str, object]] = {}
    later: dict[int, list[str]] = {}
    for t in range(1, ticks + 1):
        later[t] = _digests(original.execute(snapshot_script(mission, t), t))
        if t % every == 0 and t < ticks:
            try:
                snap = original.snapshot()  # type: ignore[attr-defined]
            except NotImplementedError:
                return  # a wrapper around an adapter without snapshots
            snaps[t] = json.loads(json.dumps(snap))  # what a snapshot file holds
            if snaps[t] != snap:
                raise _fail(f"snapshot at tick {t} does not survive a JSON round trip")
    original.close()
    for k, snap in snaps.items():
        restored = make_adapter()
        try:
            restored.restore(mission, snap)  # type: ignore[attr-defined]
        except ValueError as e:
            raise _fail(f"restore refused the adapter's own snapshot of tick {k}: {e}") from e
        for t in range(k + 1, ticks + 1):
            got = _digests(restored.execute(snapshot_script(mission, t), t))
            if got != later[t]:
                raise _fail(f"restored from the snapshot at tick {k}: tick {t} differs from the original's "
                            f"({len(got)} events, the original {len(later[t])})")
        restored.close()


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
    check_snapshots(make_adapter, mission, min(ticks, 12))
