"""``sensors.panorama = rotate`` (issue 13): a robot without a panoramic camera turns in
place for a panorama, a tick per 30-degree turn, and the policy knows it takes that long."""

from __future__ import annotations

import math
from pathlib import Path

from sim_scenes import box_world

from adapters.sim import SimAdapter
from adapters.sim.episodes import generate_episode
from corelnav.backends import make_adapter
from corelnav.providers import build_gateway, models_info
from engine.events.base import Event, Pose
from engine.events.log import read_log
from engine.events.types import (
    ActionExecuted,
    CommandIssued,
    FrameObserved,
    PanoramaCaptured,
    Waypoint,
)
from engine.mission import PANORAMA_TURNS, Mission, RobotSpec, SensorSpec
from engine.policies.presets import make_policy
from engine.replay import replay
from engine.runtime import run_mission

START = Pose(x=2.0, y=5.0, yaw=0.4)


def _sim(panorama: str) -> SimAdapter:
    w = box_world([("sofa", (6.0, 3.0, 0.0, 7.0, 7.0, 0.8))])
    m = Mission(
        name="pano",
        instruction="x",
        world=w.to_dict(),
        robots=(RobotSpec(id="r0", start=START),),
        sensors=SensorSpec(panorama=panorama),  # type: ignore[arg-type]
    )
    a = SimAdapter()
    a.start(m)
    return a


def test_a_rotating_panorama_takes_twelve_turns_and_arrives_at_the_last() -> None:
    a = _sim("rotate")
    go = CommandIssued(robot="r0", kind="waypoint", waypoint=Waypoint(x=4.0, y=5.0), path=((4.0, 5.0),))
    kinds: list[list[type]] = []
    actions: list[str] = []
    pano: PanoramaCaptured | None = None
    for tick in range(1, PANORAMA_TURNS + 3):
        cmds = {1: [CommandIssued(robot="r0", kind="panorama")], 3: [go], 5: [CommandIssued(robot="r0", kind="panorama")]}
        out = a.execute(cmds.get(tick, []), tick)
        kinds.append([type(e) for e in out])
        actions += [e.action for e in out if isinstance(e, ActionExecuted)]
        pano = pano or next((e for e in out if isinstance(e, PanoramaCaptured)), None)
        if isinstance(pano, PanoramaCaptured) and pano.tick == tick:
            assert tick == PANORAMA_TURNS  # the second command (tick 5) extended nothing
    assert actions[:PANORAMA_TURNS] == ["turn_left"] * PANORAMA_TURNS
    assert all(k == [ActionExecuted, FrameObserved] for k in kinds[: PANORAMA_TURNS - 1])
    assert kinds[PANORAMA_TURNS - 1] == [ActionExecuted, PanoramaCaptured, FrameObserved]
    assert pano is not None and len(pano.views) == 12
    assert math.hypot(pano.pose.x - START.x, pano.pose.y - START.y) < 1e-9
    assert abs(math.remainder(pano.pose.yaw - START.yaw, 2 * math.pi)) < 1e-6  # a full turn
    # the waypoint that came during the turn is followed once it is complete
    assert actions[PANORAMA_TURNS] in ("forward", "turn_left", "turn_right")


def test_a_manual_action_cancels_the_turn_and_a_free_panorama_costs_nothing() -> None:
    a = _sim("rotate")
    a.execute([CommandIssued(robot="r0", kind="panorama")], 1)
    a.execute([CommandIssued(robot="r0", kind="action", action="forward")], 2)
    later = [e for t in range(3, 20) for e in a.execute([], t)]
    assert not any(isinstance(e, PanoramaCaptured) for e in later)
    assert {e.action for e in later if isinstance(e, ActionExecuted)} == {"stop"}
    free = _sim("free")
    out = free.execute([CommandIssued(robot="r0", kind="panorama")], 1)
    assert [type(e) for e in out] == [PanoramaCaptured, ActionExecuted, FrameObserved]
    assert out[1].action == "stop"  # type: ignore[attr-defined]


def _run(tmp_path: Path, panorama: str, ticks: int = 60) -> list[Event]:
    m = generate_episode("objnav2", 0, 0)
    m = m.model_copy(
        update={
            "models": m.models.model_copy(update={"embedder": "hash"}),
            "sensors": m.sensors.model_copy(update={"panorama": panorama}),
        }
    )
    out = tmp_path / f"{panorama}.mcap"
    run_mission(m, make_adapter(m), make_policy("corelnav"), build_gateway(m.models), out=out, ticks=ticks, models_info=models_info(m.models))
    events, report = read_log(out)
    assert not report.truncated
    return events


def test_the_policy_waits_for_a_turn_under_way_and_the_log_replays(tmp_path: Path) -> None:
    events = _run(tmp_path, "rotate")
    asked = [e for e in events if isinstance(e, CommandIssued) and e.kind == "panorama"]
    got = [e for e in events if isinstance(e, PanoramaCaptured)]
    assert len(asked) >= 2 and got
    for r in {e.robot for e in asked}:
        ticks = [e.tick for e in asked if e.robot == r]
        # never asked again while the turn is under way
        assert all(b - a > PANORAMA_TURNS for a, b in zip(ticks, ticks[1:], strict=False)), ticks
        for t in ticks:
            turns = [
                e for e in events if isinstance(e, ActionExecuted) and e.robot == r and t < e.tick <= t + PANORAMA_TURNS
            ]
            assert [e.action for e in turns] == ["turn_left"] * PANORAMA_TURNS
            arrived = [e for e in got if e.robot == r and t < e.tick <= t + PANORAMA_TURNS]
            assert [e.tick for e in arrived] in ([t + PANORAMA_TURNS], [])  # the last may be cut by the budget
    assert events[0].mission["sensors"]["panorama"] == "rotate"  # type: ignore[attr-defined]
    assert replay(events, make_policy("corelnav")).divergence is None
    # the same mission with a panoramic camera has every panorama the tick after it is asked
    free = _run(tmp_path, "free")
    free_asked = [e for e in free if isinstance(e, CommandIssued) and e.kind == "panorama"]
    assert free_asked and all(
        any(isinstance(p, PanoramaCaptured) and p.robot == c.robot and p.tick == c.tick + 1 for p in free)
        for c in free_asked
        if c.tick < 59
    )
