"""Primitives, collisions and waypoint-path following."""

from __future__ import annotations

import math

from sim_scenes import box_world

from adapters.sim import SimAdapter
from adapters.sim.motion import (
    FORWARD_M,
    ROBOT_RADIUS,
    Collider,
    NavGrid,
    State,
    follow,
    forward,
    turn,
)
from engine.events.base import Pose
from engine.events.types import (
    ActionExecuted,
    CommandIssued,
    FrameObserved,
    PanoramaCaptured,
    Waypoint,
)
from engine.mission import Mission, RobotSpec


def test_forward_and_turns() -> None:
    col = Collider.of(box_world([]))
    s, d, hit = forward(col, State(2.0, 2.0, math.radians(30)))
    assert not hit and d == FORWARD_M
    assert math.isclose(s.x, 2.0 + 0.25 * math.cos(math.radians(30))) and math.isclose(
        s.y, 2.0 + 0.125
    )
    t = turn(s, left=True)
    assert (t.x, t.y) == (s.x, s.y) and math.isclose(t.yaw, math.radians(60))
    assert math.isclose(turn(State(0, 0, math.pi), left=True).yaw, -math.radians(150))


def test_collision_moves_as_far_as_free() -> None:
    w = box_world([("cabinet", (3.0, 1.0, 0.0, 4.0, 3.0, 0.8))])
    col = Collider.of(w)
    s, d, hit = forward(col, State(3.0 - ROBOT_RADIUS - 0.1, 2.0, 0.0))
    assert hit and 0.09 <= d <= 0.1 and s.x <= 3.0 - ROBOT_RADIUS + 1e-9
    s2, d2, hit2 = forward(col, s)
    assert hit2 and d2 == 0.0 and s2 == s
    # a rug does not block; a wall does
    rug = Collider.of(box_world([("rug", (3.0, 1.0, 0.0, 4.0, 3.0, 0.01))]))
    assert not forward(rug, State(2.6, 2.0, 0.0))[2]
    assert forward(col, State(0.3, 5.0, math.pi))[2]


def test_follow_turns_then_goes() -> None:
    a, rest, _ = follow(State(0, 0, 0), [(0.0, 2.0)])
    assert a == "turn_left" and rest == [(0.0, 2.0)]
    a, rest, _ = follow(State(0, 0, math.radians(80)), [(0.0, 2.0)])
    assert a == "forward"
    a, rest, _ = follow(State(0, 1.9, math.pi / 2), [(0.0, 2.0)])
    assert a == "stop" and rest == []
    a, _, yaw = follow(State(0, 2.0, 0.0), [], final_yaw=-math.pi / 2)
    assert a == "turn_right" and yaw == -math.pi / 2


def _mission(world_dict: dict, start: Pose) -> Mission:
    return Mission(
        name="m", instruction="x", robots=(RobotSpec(id="r0", start=start),), world=world_dict
    )


def test_adapter_follows_waypoint_path_one_primitive_per_tick() -> None:
    w = box_world([("sofa", (4.0, 3.0, 0.0, 5.0, 7.0, 0.8))])
    m = _mission(w.to_dict(), Pose(x=2.0, y=5.0, yaw=0.0))
    g = NavGrid(w)
    path = g.plan((2.0, 5.0), (7.0, 5.0))
    assert path is not None
    a = SimAdapter()
    a.start(m)
    cmd = CommandIssued(
        robot="r0",
        kind="waypoint",
        path=tuple(path),
        waypoint=Waypoint(x=7.0, y=5.0, yaw=math.pi / 2),
    )
    acts = []
    for tick in range(1, 120):
        out = a.execute([cmd] if tick == 1 else [], tick)
        ae = [e for e in out if isinstance(e, ActionExecuted)]
        assert len(ae) == 1 and [type(e) for e in out] == [ActionExecuted, FrameObserved]
        acts.append(ae[0])
        if ae[0].action == "stop":
            break
    last = acts[-1].pose_gt
    assert last is not None and math.hypot(last.x - 7.0, last.y - 5.0) <= 0.2 + 1e-9
    assert abs(math.remainder(last.yaw - math.pi / 2, 2 * math.pi)) <= math.radians(15) + 1e-9
    assert all(x.distance in (0.0, FORWARD_M) for x in acts) and not any(x.collided for x in acts)
    # a robot with no path does nothing; a panorama comes first that tick
    out = a.execute([CommandIssued(robot="r0", kind="panorama")], 200)
    assert [type(e) for e in out] == [PanoramaCaptured, ActionExecuted, FrameObserved]
    assert out[1].action == "stop" and out[1].distance == 0.0  # type: ignore[attr-defined]
    assert len(out[0].views) == 12  # type: ignore[attr-defined]
    # an explicit action overrides; stop clears the path
    a.execute([cmd], 201)
    out = a.execute([CommandIssued(robot="r0", kind="stop")], 202)
    assert out[0].action == "stop"  # type: ignore[attr-defined]
    out = a.execute([CommandIssued(robot="r0", kind="action", action="turn_left")], 203)
    assert out[0].action == "turn_left"  # type: ignore[attr-defined]
