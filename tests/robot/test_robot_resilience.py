"""The bridge with robots that answer and fail like real ones, over Zenoh on 127.0.0.1.

* Nav2's ``NavigateToPose`` action: the simulated team serves it (``goal_interface:
  navigate_to_pose``) and is told to abort one goal of each robot; accept, abort and
  success reach the engine as ``GoalStatusReported`` events, and an abort returns the
  robot to the policy at the next tick (not ``replan_every`` ticks later).
* A robot process killed mid-mission and started again: it is faulted, the other robot
  carries on, it is reconnected on its first fresh frame and rejoins; the log replays.

Each robot runs in a process of its own (``sim_team --robots``) that dials the bridge,
which listens on a free loopback port; multicast scouting is off everywhere.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from adapters.robot.bridge import RobotAdapter
from adapters.sim.episodes import generate_episode
from corelnav.providers import build_gateway
from engine.events.base import Pose
from engine.events.log import read_log
from engine.events.types import (
    CommandIssued,
    FrameObserved,
    GoalStatusReported,
    MissionStarted,
    RobotStatusChanged,
    Waypoint,
)
from engine.mission import Mission, save_mission
from engine.policies.presets import make_policy, policy_from_log
from engine.reducers.state import MissionState
from engine.replay import replay
from engine.runtime import run_mission

pytest.importorskip("zenoh")
ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def mission_for(port: int, interface: str = "goal_pose", **bridge: Any) -> Mission:
    m = generate_episode("objnav2", 0, 0)
    topics = {"goal_interface": interface}
    spec: dict[str, Any] = {"endpoints": [], "listen": [f"tcp/127.0.0.1:{port}"], "tick_period_s": 3.0,
                            "start_timeout_s": 20.0, "fault_timeout_s": 2.0,
                            "robots": [{"id": r.id, "topics": topics} for r in m.robots]}
    spec.update(bridge)
    return m.model_copy(update={"backend": "robot", "budget_ticks": 100,
                                "models": m.models.model_copy(update={"embedder": "hash"}), "bridge": spec})


class RobotProcess:
    """One robot's simulated stack (``sim_team --robots ID``), dialling the bridge."""

    def __init__(self, mission_file: Path, port: int, robot: str, *extra: str):
        self.args = [sys.executable, "-m", "adapters.robot.sim_team", "--mission", str(mission_file),
                     "--connect", f"tcp/127.0.0.1:{port}", "--robots", robot,
                     "--state", str(mission_file.with_name(f"{robot}.state.json")), "--verbose", *extra]
        self.err_path = mission_file.with_name(f"{robot}.stderr")
        self.proc: subprocess.Popen[str] | None = None
        self.start()

    def start(self) -> None:
        err = self.err_path.open("a")
        self.proc = subprocess.Popen(self.args, cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
        err.close()
        got: list[str] = []
        ready = threading.Event()

        def read() -> None:
            assert self.proc is not None and self.proc.stdout is not None
            got.append(self.proc.stdout.readline().strip())
            ready.set()

        threading.Thread(target=read, daemon=True).start()
        if not ready.wait(30) or got != ["READY"]:
            self.kill()
            raise RuntimeError(f"robot process did not start: {got} {self.err_path.read_text()[-2000:]}")

    def kill(self, hard: bool = False) -> None:
        if self.proc is not None and self.proc.poll() is None:
            if hard:
                self.proc.kill()  # SIGKILL: no goodbye, like a power cut
            else:
                self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def run(mission: Mission, out: Path, ticks: int, on_tick: Any = None, **sets: Any) -> None:
    policy = make_policy("corelnav", {k.replace("__", "."): v for k, v in sets.items()} if sets else None)
    run_mission(mission, RobotAdapter(mission), policy, build_gateway(mission.models), out=out, ticks=ticks, on_tick=on_tick)


def replays(events: list[Any]) -> None:
    start = events[0]
    assert isinstance(start, MissionStarted)
    result = replay(events, policy_from_log(start.preset, start.policy))
    assert result.divergence is None and result.decisions_checked > 0


def test_nav2_goals_are_accepted_succeed_are_rejected_and_canceled_as_events(tmp_path: Path) -> None:
    port = free_port()
    mission = mission_for(port, "navigate_to_pose")
    mfile = tmp_path / "mission.json"
    save_mission(mission, mfile)
    robots = [RobotProcess(mfile, port, r.id) for r in mission.robots]
    bridge = RobotAdapter(mission)
    events: list[Any] = []
    try:
        events += bridge.start(mission)
        p0 = next(e.pose for e in events if isinstance(e, FrameObserved) and e.robot == "r0")
        ahead = Waypoint(x=p0.x + 0.5 * math.cos(p0.yaw), y=p0.y + 0.5 * math.sin(p0.yaw))
        p1 = next(e.pose for e in events if isinstance(e, FrameObserved) and e.robot == "r1")
        outside = Waypoint(x=-1.0, y=p1.y)  # just outside the house (within max_goal_distance_m): refused
        sent = [CommandIssued(robot="r0", kind="waypoint", waypoint=ahead, tick=1),
                CommandIssued(robot="r1", kind="waypoint", waypoint=outside, tick=1)]
        for tick in range(1, 12):
            events += bridge.execute(sent if tick == 1 else [], tick)
        far = Waypoint(x=p0.x - 3.0 * math.cos(p0.yaw), y=p0.y - 3.0 * math.sin(p0.yaw))
        events += bridge.execute([CommandIssued(robot="r0", kind="waypoint", waypoint=far, tick=12)], 12)
        events += bridge.execute([CommandIssued(robot="r0", kind="stop", tick=13)], 13)
        for tick in range(14, 17):
            events += bridge.execute([], tick)
    finally:
        bridge.close()
        for p in robots:
            p.kill()
    news = [(e.robot, e.status, (e.x, e.y)) for e in events if isinstance(e, GoalStatusReported)]
    first = [s for r, s, xy in news if r == "r0" and xy == (ahead.x, ahead.y)]
    assert first == ["accepted", "executing", "succeeded"], news
    assert [s for r, s, _ in news if r == "r1"] == ["rejected"], news
    assert [s for r, s, xy in news if r == "r0" and xy == (far.x, far.y)] == ["accepted", "executing", "canceled"], news
    reached = [e for e in events if isinstance(e, FrameObserved) and e.robot == "r0" and e.tick == 11][0]
    assert reached.pose.distance(Pose(x=ahead.x, y=ahead.y)) <= 0.3
    assert all(e.source == f"robot:{e.robot}" for e in events if isinstance(e, GoalStatusReported))


def test_an_aborted_goal_returns_the_robot_to_the_policy_at_once_and_the_log_replays(tmp_path: Path) -> None:
    port = free_port()
    mission = mission_for(port, "navigate_to_pose")
    mfile = tmp_path / "mission.json"
    save_mission(mission, mfile)
    robots = [RobotProcess(mfile, port, r.id, "--abort-goals", "1,2") for r in mission.robots]  # each robot's first two goals
    try:
        out = tmp_path / "nav2.mcap"
        run(mission, out, 24)
    finally:
        for p in robots:
            p.kill()
    events, _ = read_log(out)
    reports = [e for e in events if isinstance(e, GoalStatusReported)]
    cmds = [e for e in events if isinstance(e, CommandIssued)]
    checked = 0
    for ab in (e for e in reports if e.status == "aborted" and not e.superseded):
        # the abort of the robot's current goal: the goal of its latest waypoint (an abort of
        # a goal sent before a newer one is ``superseded`` and changes nothing; a primitive's
        # goal, an ``action``, holds no goal in the state)
        sent = [c for c in cmds if c.robot == ab.robot and c.seq < ab.seq and c.kind in ("waypoint", "action")]
        last = sent[-1] if sent else None
        if last is None or last.kind != "waypoint" or last.waypoint is None:
            continue
        assert (ab.x, ab.y) == (last.waypoint.x, last.waypoint.y)
        # the very tick the abort is folded, the policy decides for the robot again (replan_every
        # is 8): another goal, or a stop when nothing is left for it; never the refused goal
        again = [c for c in cmds if c.robot == ab.robot and c.tick == ab.tick and c.seq > ab.seq and c.kind in ("waypoint", "stop")]
        assert again, f"{ab.robot}: no new command at tick {ab.tick} after its goal was aborted"
        assert again[0].kind == "stop" or (again[0].waypoint.x, again[0].waypoint.y) != (ab.x, ab.y)
        checked += 1
    assert checked >= 1, "an injected abort of a waypoint's goal should have been seen"
    assert {"accepted", "executing"} <= {e.status for e in reports}
    replays(events)


def test_without_the_rule_an_abort_waits_for_the_replan(tmp_path: Path) -> None:
    """The reducer's rule is what replans: a state folded without it keeps the aborted goal."""
    from engine.reducers import robots as robot_rules
    from engine.reducers.state import RobotState

    s = MissionState(robots=(RobotState(id="r0", index=0, pose=Pose(x=0.0, y=0.0), goal=Waypoint(x=2.0, y=1.0),
                                        goal_purpose="explore", goal_tick=3),))
    ab = GoalStatusReported(robot="r0", goal_id="ab", status="aborted", x=2.0, y=1.0, tick=4)
    after = robot_rules.on_goal_status(s, ab)
    assert after.robot("r0").goal is None and after.robot("r0").goal_purpose == "lost"
    assert (2.0, 1.0) in after.robot("r0").reached  # exploration will not send it there again
    old = robot_rules.on_goal_status(s, ab.model_copy(update={"superseded": True}))
    assert old.robot("r0").goal is not None  # a preempted goal's abort changes nothing
    done = robot_rules.on_goal_status(s, ab.model_copy(update={"status": "succeeded"}))
    assert done.robot("r0").goal is not None and done.robot("r0").goal_reports == ((4, "succeeded"),)


def test_a_robot_killed_and_restarted_is_faulted_replaced_and_rejoins(tmp_path: Path) -> None:
    port = free_port()
    # a tick waits up to 3 s for a silent robot, so it is faulted one or two ticks after it
    # died, and a restarted one has a whole tick to deliver its first frame
    mission = mission_for(port, fault_timeout_s=2.0, tick_period_s=3.0)
    mfile = tmp_path / "mission.json"
    save_mission(mission, mfile)
    r0, r1 = (RobotProcess(mfile, port, r.id) for r in mission.robots)
    marks: dict[str, int] = {}

    def on_tick(state: MissionState) -> None:
        if state.tick == 5 and "killed" not in marks:
            r1.kill(hard=True)
            marks["killed"] = state.tick
        if "killed" in marks and "restarted" not in marks and state.robot("r1").status == "faulted" and state.tick >= 8:
            r1.start()
            marks["restarted"] = state.tick

    try:
        out = tmp_path / "restart.mcap"
        run(mission, out, 36, on_tick=on_tick)
    finally:
        r0.kill()
        r1.kill()
    events, _ = read_log(out)
    status = [(e.robot, e.status, e.tick) for e in events if isinstance(e, RobotStatusChanged)]
    # on a failure, the restarted robot's own account (it failed once in a full CI run)
    assert [(r, s) for r, s, _ in status] == [("r1", "faulted"), ("r1", "reconnected")], (status, marks, r1.err_path.read_text()[-3000:])
    fault_tick, back_tick = status[0][2], status[1][2]
    assert marks["killed"] < fault_tick <= marks["killed"] + 3  # within the fault timeout, by ticks of up to 3 s
    assert back_tick > marks["restarted"]
    # while r1 was down the policy sent it nothing and r0 went on
    down = range(fault_tick + 1, back_tick)
    cmds = [e for e in events if isinstance(e, CommandIssued)]
    assert not [c for c in cmds if c.robot == "r1" and c.tick in down]
    assert [c for c in cmds if c.robot == "r0" and c.tick in down and c.kind == "waypoint"]
    # r1 rejoined where it had stopped (its stack kept its pose) and was given goals again
    r1_frames = [e for e in events if isinstance(e, FrameObserved) and e.robot == "r1"]
    before = [e for e in r1_frames if e.tick < fault_tick][-1]
    after = [e for e in r1_frames if e.tick >= back_tick][0]
    assert after.pose.distance(before.pose) < 0.3
    assert [c for c in cmds if c.robot == "r1" and c.tick >= back_tick]
    replays(events)


def test_the_action_over_rmw_zenoh_is_refused_with_one_line() -> None:
    from adapters.robot.config import bridge_spec
    from engine.mission import MissionError

    m = mission_for(7447, "navigate_to_pose", key_convention="rmw_zenoh")
    with pytest.raises(MissionError, match="navigate_to_pose .* needs key_convention ros2dds"):
        bridge_spec(m)
    assert bridge_spec(mission_for(7447, "goal_pose", key_convention="rmw_zenoh")).key_convention == "rmw_zenoh"
