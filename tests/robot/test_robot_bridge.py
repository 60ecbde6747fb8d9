"""The robot bridge end to end: a simulated ROS 2 team in another process, over Zenoh on 127.0.0.1.

The team (``python -m adapters.robot.sim_team``) listens on a free loopback port with
multicast scouting off; the bridge connects to it. Lockstep mode makes runs
reproducible, so the bridge must also pass the adapter conformance check.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from adapters.conformance import check_adapter
from adapters.robot.bridge import RobotAdapter
from adapters.sim.adapter import SimAdapter
from adapters.sim.episodes import generate_episode
from engine.events.log import read_log
from engine.events.types import (
    CommandIssued,
    FrameObserved,
    MissionEnded,
    MissionStarted,
    PanoramaCaptured,
    RobotStatusChanged,
    Waypoint,
)
from engine.mission import Mission, save_mission
from engine.policies.presets import policy_from_log
from engine.replay import replay

pytest.importorskip("zenoh")
ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def robot_mission(port: int, **bridge: object) -> Mission:
    m = generate_episode("objnav2", 0, 0)
    spec = {"endpoints": [f"tcp/127.0.0.1:{port}"], "tick_period_s": 3.0, "start_timeout_s": 15.0}
    spec.update(bridge)
    return m.model_copy(update={"backend": "robot", "budget_ticks": 100,
                                "models": m.models.model_copy(update={"embedder": "hash"}), "bridge": spec})


class Team:
    """The simulated team process; always killed at the end."""

    def __init__(self, mission_file: Path, port: int, mode: str = "lockstep"):
        self.err_path = mission_file.with_suffix(".stderr")
        self.err = open(self.err_path, "w")  # noqa: SIM115 - closed in kill()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "adapters.robot.sim_team", "--mission", str(mission_file),
             "--endpoint", f"tcp/127.0.0.1:{port}", "--mode", mode, "--rate", "20", "--verbose"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=self.err, text=True,
        )
        ready = threading.Event()
        first: list[str] = []

        def read() -> None:
            assert self.proc.stdout is not None
            first.append(self.proc.stdout.readline().strip())
            ready.set()

        threading.Thread(target=read, daemon=True).start()
        if not ready.wait(30) or first != ["READY"]:
            self.kill()
            raise RuntimeError(f"sim team did not start: {first} {self.err_path.read_text()[-2000:]}")

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.err.close()


@pytest.fixture(scope="module")
def team(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Mission, Team]]:
    port = free_port()
    mission = robot_mission(port)
    path = tmp_path_factory.mktemp("team") / "mission.json"
    save_mission(mission, path)
    t = Team(path, port)
    try:
        yield mission, t
    finally:
        t.kill()


def test_live_mission_through_the_bridge_completes_and_replays(team: tuple[Mission, Team], tmp_path: Path) -> None:
    from corelnav.robot_commands import live

    mission, _ = team
    mfile = tmp_path / "mission.json"
    save_mission(mission, mfile)
    out = tmp_path / "live.mcap"
    res = CliRunner().invoke(live, [str(mfile), "--out", str(out), "--ticks", "80", "--json"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    info = json.loads(res.output.strip().splitlines()[-1])
    assert info["reason"] in ("tasks_closed", "budget")
    print("live outcome:", info["reason"], info["ticks"], info["outcome"]["tasks"])
    events, report = read_log(out)
    assert not report.truncated
    assert isinstance(events[0], MissionStarted) and isinstance(events[-1], MissionEnded)
    assert events[0].mission["backend"] == "robot"
    frames = [e for e in events if isinstance(e, FrameObserved)]
    assert {e.robot for e in frames} == {"r0", "r1"}
    assert all(e.source == f"robot:{e.robot}" and e.stamp_ns is not None for e in frames)
    # every executed tick brought a fresh frame of each robot (lockstep team, no dropouts)
    last_tick = events[-1].tick
    assert len(frames) == 2 * (last_tick + 1)
    assert not [e for e in events if isinstance(e, RobotStatusChanged)]
    cmds = [e for e in events if isinstance(e, CommandIssued) and e.kind == "waypoint"]
    assert cmds, "the policy sent no waypoint"
    # commands were delivered: the robots moved
    for r in ("r0", "r1"):
        poses = [e.pose for e in frames if e.robot == r]
        assert max(p.distance(poses[0]) for p in poses) > 0.5, f"{r} never moved"
    assert any(e for e in events if isinstance(e, PanoramaCaptured))
    start = events[0]
    result = replay(events, policy_from_log(start.preset, start.policy))
    assert result.divergence is None and result.decisions_checked > 0


def test_bridge_frames_are_the_simulators_frames(team: tuple[Mission, Team]) -> None:
    mission, _ = team
    sim = SimAdapter().start(mission)
    bridge = RobotAdapter(mission)
    try:
        got = bridge.start(mission)
    finally:
        bridge.close()
    for a, b in zip(sim, got, strict=True):
        assert isinstance(a, FrameObserved) and isinstance(b, FrameObserved) and a.robot == b.robot
        assert np.array_equal(a.depth, b.depth) and np.array_equal(a.mask, b.mask)
        assert a.rgb is not None and b.rgb is not None and np.array_equal(a.rgb, b.rgb)
        assert a.detections == b.detections
        # the team publishes /tf_static: the bridge mounts the camera from it, where the simulator put it
        assert b.camera.mount == "tf" and b.camera.model_copy(update={"mount": "mission"}) == a.camera
        assert abs(a.pose.x - b.pose.x) < 1e-9 and abs(a.pose.y - b.pose.y) < 1e-9 and abs(a.pose.yaw - b.pose.yaw) < 1e-9


def test_robot_adapter_passes_conformance(team: tuple[Mission, Team]) -> None:
    mission, _ = team
    check_adapter(lambda: RobotAdapter(mission), mission, ticks=14)


def test_far_goals_are_never_sent(team: tuple[Mission, Team]) -> None:
    mission, _ = team
    m = mission.model_copy(update={"bridge": {**(mission.bridge or {}), "max_goal_distance_m": 2.0}})
    bridge = RobotAdapter(m)
    try:
        start = {e.robot: e.pose for e in bridge.start(m) if isinstance(e, FrameObserved)}
        far = Waypoint(x=start["r0"].x + 30.0, y=start["r0"].y)
        events = bridge.execute([CommandIssued(robot="r0", kind="waypoint", waypoint=far, tick=1)], 1)
    finally:
        bridge.close()
    assert bridge.rejected and bridge.rejected[0][1] == "r0" and bridge.rejected[0][2] > 2.0
    frame = next(e for e in events if isinstance(e, FrameObserved) and e.robot == "r0")
    assert frame.pose.distance(start["r0"]) < 1e-9


def test_a_robot_that_never_speaks_is_faulted(team: tuple[Mission, Team]) -> None:
    mission, _ = team
    bridge_cfg = {**(mission.bridge or {}), "start_timeout_s": 1.5, "fault_timeout_s": 0.5, "tick_period_s": 0.5,
                  "robots": [{"id": "r1", "namespace": "ghost"}]}
    m = mission.model_copy(update={"bridge": bridge_cfg})
    bridge = RobotAdapter(m)
    try:
        first = bridge.start(m)
        later = bridge.execute([CommandIssued(robot="r1", kind="stop", tick=1)], 1)
    finally:
        bridge.close()
    faults = [e for e in first if isinstance(e, RobotStatusChanged)]
    assert [(e.robot, e.status) for e in faults] == [("r1", "faulted")]
    assert {e.robot for e in first if isinstance(e, FrameObserved)} == {"r0"}
    assert {e.robot for e in later if isinstance(e, FrameObserved)} == {"r0"}


def test_free_running_team_through_run_mission(tmp_path: Path) -> None:
    """A team on its own clock (like real robots): ticks are cut by fresh frames, not lockstep."""
    from corelnav.providers import build_gateway
    from engine.policies.presets import make_policy
    from engine.runtime import run_mission

    port = free_port()
    mission = robot_mission(port, tick_period_s=1.0)
    path = tmp_path / "mission.json"
    save_mission(mission, path)
    t = Team(path, port, mode="free")
    try:
        out = tmp_path / "free.mcap"
        result = run_mission(mission, RobotAdapter(mission), make_policy("corelnav"), build_gateway(mission.models),
                             out=out, ticks=15)
    finally:
        t.kill()
    events, _ = read_log(out)
    frames = [e for e in events if isinstance(e, FrameObserved)]
    assert result.reason in ("budget", "tasks_closed") and {e.robot for e in frames} == {"r0", "r1"}
    for r in ("r0", "r1"):
        stamps = [e.stamp_ns or 0 for e in frames if e.robot == r]
        assert stamps == sorted(set(stamps)), "each tick brings a newer frame"
    start = events[0]
    assert isinstance(start, MissionStarted)
    assert replay(events, policy_from_log(start.preset, start.policy)).divergence is None
