"""Safety: no goal outside known free space; a faulted robot's target is reassigned."""

from __future__ import annotations

import math

import numpy as np
from core_doubles import wall_mission

from engine.events.base import CameraIntrinsics, Pose
from engine.events.types import (
    CommandIssued,
    FrameObserved,
    MissionStarted,
    RobotStatusChanged,
    TargetAssigned,
    TaskSpec,
    TasksRegistered,
    VerificationJudged,
    Waypoint,
)
from engine.policies.corelnav import _Emitter, unsafe_reason
from engine.reducers import fold, reduce


def _mapped_state():  # type: ignore[no-untyped-def]
    cam = CameraIntrinsics.from_hfov(160, 120)
    frame = FrameObserved(robot="r0", pose=Pose(x=0.0, y=0.0, yaw=0.0), camera=cam,
                          depth=np.full((120, 160), 3000, np.uint16), mask=np.zeros((120, 160), np.uint16))
    start = MissionStarted(mission=wall_mission().model_dump(mode="json"), policy={}, preset="t", engine_version="t", seed=1)
    return fold([start, frame])


def test_a_goal_in_unknown_space_becomes_a_stop_naming_why() -> None:
    s = _mapped_state()
    safe = CommandIssued(robot="r0", kind="waypoint", waypoint=Waypoint(x=1.5, y=0.0), path=((0.5, 0.0), (1.5, 0.0)))
    behind_wall = CommandIssued(robot="r0", kind="waypoint", waypoint=Waypoint(x=4.5, y=0.0), path=((1.0, 0.0), (4.5, 0.0)))
    assert unsafe_reason(s, safe) is None
    assert "not known free" in (unsafe_reason(s, behind_wall) or "")
    em = _Emitter(s)
    em.emit([safe, behind_wall])
    assert [c.kind for c in em.out] == ["waypoint", "stop"]  # type: ignore[attr-defined]
    stop = em.out[1]
    assert isinstance(stop, CommandIssued) and stop.purpose == "unsafe" and "not known free" in stop.note
    assert em.state.robot("r0").goal is None  # the stop cleared the goal


def test_a_faulted_robots_target_returns_to_the_pool() -> None:
    s = _mapped_state()
    s = reduce(s, TasksRegistered(tasks=(TaskSpec(id="t0", text="find a sofa", target="sofa"),)))
    s = reduce(s, VerificationJudged(task="t0", target_id=3, nodes=(), answer="YES", gate=True))
    s = reduce(s, TargetAssigned(task="t0", robot="r1", instance=3, approach=Waypoint(x=1.0, y=0.5), cost=2.0))
    assert s.task("t0").status == "assigned"
    s = reduce(s, RobotStatusChanged(robot="r1", status="faulted", reason="silent for 5 s"))
    t = s.task("t0")
    assert t.status == "verified" and t.robot is None and t.instance == 3
    assert s.robot("r1").status == "faulted" and s.robot("r1").goal is None
    s = reduce(s, RobotStatusChanged(robot="r1", status="reconnected"))
    assert s.robot("r1").status == "active"


def test_an_instruction_the_parser_refuses_ends_the_mission_as_a_fault(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from adapters.models.embedders import HashingEmbedder
    from adapters.models.parser import RuleParser
    from adapters.sim.episodes import generate_episode
    from corelnav.backends import make_adapter
    from engine.events.log import read_log
    from engine.events.types import MissionEnded
    from engine.gateway import Gateway
    from engine.policies.presets import make_policy
    from engine.runtime import run_mission

    m = generate_episode("mixed", 0, 0).model_copy(update={"tasks": (), "instruction": "find the hoverboard"})
    res = run_mission(m, make_adapter(m), make_policy("corelnav"), Gateway([HashingEmbedder(), RuleParser()]), out=tmp_path / "p.mcap")
    assert res.reason == "fault" and res.ticks == 0
    assert "hoverboard" in res.outcome["error"]
    events, _ = read_log(tmp_path / "p.mcap")
    assert isinstance(events[-1], MissionEnded) and events[-1].reason == "fault"


def _assigned_state(robot_x: float, yaw: float = 0.0):  # type: ignore[no-untyped-def]
    from dataclasses import replace

    from engine.reducers.state import InstanceRecord

    s = _mapped_state()  # free space from the robot to a wall 3 m ahead along +x
    pts = np.array([[2.0, -0.15, 0.3], [2.3, 0.15, 0.6]], np.float32)
    s = replace(s, instances={**s.instances, 9: InstanceRecord(9, "pillow", pts, 1, 0, 0, frozenset({"r0"}))})
    s = reduce(s, TasksRegistered(tasks=(TaskSpec(id="t0", text="find a pillow", target="pillow"),)))
    s = reduce(s, VerificationJudged(task="t0", target_id=9, nodes=(), answer="YES", gate=True))
    s = reduce(s, TargetAssigned(task="t0", robot="r0", instance=9, approach=Waypoint(x=0.9, y=0.0), cost=1.0))
    return s.with_robot(replace(s.robot("r0"), pose=Pose(x=robot_x, y=0.0, yaw=yaw)))


def test_a_robot_short_of_the_success_distance_steps_toward_its_target_then_closes() -> None:
    from engine.policies.config import PolicyConfig
    from engine.policies.targets import arrivals, final_steps, target_gap

    cfg = PolicyConfig()
    s = _assigned_state(0.95)  # at the approach pose, 1.05 m from the pillow's footprint
    assert target_gap(s, s.robot("r0"), 9) > 1.0
    assert arrivals(s, cfg) == []
    (step,) = final_steps(s, cfg)
    assert step.kind == "action" and step.action == "forward"
    facing_away = _assigned_state(0.95, yaw=3.1)
    assert final_steps(facing_away, cfg)[0].action in ("turn_left", "turn_right")
    # the bearing 16 degrees to either side (just past half a turn): a turn would leave it
    # 14 degrees to the other side, where a moved estimate read 16 again: step forward
    for side in (-1.0, 1.0):
        assert final_steps(_assigned_state(0.95, yaw=side * math.radians(16.0)), cfg)[0].action == "forward"
    assert final_steps(_assigned_state(0.95, yaw=math.radians(25.0)), cfg)[0].action == "turn_right"
    half_turn = PolicyConfig.model_validate({"target": {"final_heading_tol_deg": 15.0}})  # logs before the setting
    assert final_steps(_assigned_state(0.95, yaw=math.radians(16.0)), half_turn)[0].action == "turn_right"
    stepped = _assigned_state(1.2)  # one step later: 0.8 m from the footprint
    assert target_gap(stepped, stepped.robot("r0"), 9) == 0.8  # reach: 1.0 less two 0.1 m cells, less the margin
    no_margin = PolicyConfig.model_validate({"target": {"success_margin_m": 0.0}})  # logs before the setting
    assert final_steps(stepped, no_margin) == [] and arrivals(stepped, no_margin)[0].task == "t0"
    # success_margin_m (0.1): the map may be off the world by the localization error,
    # so the robot closes 0.1 m further inside the success distance: one step more
    assert final_steps(stepped, cfg)[0].action == "forward" and arrivals(stepped, cfg) == []
    twice = _assigned_state(1.45)
    assert final_steps(twice, cfg) == []
    (closed,) = arrivals(twice, cfg)
    assert closed.task == "t0" and closed.instance == 9


def test_a_stop_asked_for_in_the_last_round_still_stops_the_caller(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Ctrl-C during the final policy round: the mission ends on its own (its log says
    ``budget``), and ``run_mission`` raises ``KeyboardInterrupt`` so that a bench does not
    go on to its next episode (it did: the stop was dropped when the loop closed)."""
    import pytest

    from adapters.models.embedders import HashingEmbedder
    from adapters.models.parser import RuleParser
    from corelnav.backends import make_adapter
    from engine.events.log import read_log
    from engine.events.types import MissionEnded
    from engine.gateway import Gateway
    from engine.policies.presets import make_policy
    from engine.runtime import request_stop, run_mission

    m = wall_mission(budget=4)

    def last_round(state) -> None:  # type: ignore[no-untyped-def]
        if state.tick == 3:  # tick + 1 == budget: the loop ends after this round
            assert request_stop()

    with pytest.raises(KeyboardInterrupt):
        run_mission(m, make_adapter(m), make_policy("corelnav"), Gateway([HashingEmbedder(), RuleParser()]), out=tmp_path / "s.mcap", on_tick=last_round)
    events, report = read_log(tmp_path / "s.mcap")
    assert not report.truncated
    assert isinstance(events[-1], MissionEnded) and events[-1].reason == "budget"
    assert request_stop() is False  # no loop runs, nothing is left pending
    done = run_mission(m, make_adapter(m), make_policy("corelnav"), Gateway([HashingEmbedder(), RuleParser()]), out=tmp_path / "t.mcap")
    assert done.reason == "budget"  # the next run is not stopped by the old request


def test_a_stop_asked_for_while_the_log_closes_still_stops_the_caller(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Ctrl-C after the last round, while the adapter and the log close (a bench's episode
    ending): the stop is not cleared with the loop's count, so the bench stops (it went on
    to its next episodes and exited 0: ``test_bench_harness``'s Ctrl-C test, now and then)."""
    import pytest

    from adapters.models.embedders import HashingEmbedder
    from adapters.models.parser import RuleParser
    from corelnav.backends import make_adapter
    from engine.events.log import LogWriter, read_log
    from engine.events.types import MissionEnded
    from engine.gateway import Gateway
    from engine.policies.presets import make_policy
    from engine.runtime import request_stop, run_mission

    m = wall_mission(budget=3)
    close = LogWriter.close
    asked: list[bool] = []

    def close_then_signal(self) -> None:  # type: ignore[no-untyped-def]
        close(self)
        asked.append(request_stop())  # the signal lands as the log closes: the loop still counts

    monkeypatch.setattr(LogWriter, "close", close_then_signal)
    with pytest.raises(KeyboardInterrupt):
        run_mission(m, make_adapter(m), make_policy("corelnav"), Gateway([HashingEmbedder(), RuleParser()]), out=tmp_path / "s.mcap")
    assert asked == [True]
    events, report = read_log(tmp_path / "s.mcap")
    assert not report.truncated and isinstance(events[-1], MissionEnded) and events[-1].reason == "budget"
    assert request_stop() is False  # nothing is left pending for the next run
