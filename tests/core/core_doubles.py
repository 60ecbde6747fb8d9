"""Test doubles for the engine core: a tiny grid world adapter and a scripted policy.

They let the log, runtime and replay be specified without the simulator: the
adapter returns real frames (a flat wall ahead) and the policy is pure and
configurable, so a changed setting must show up as a replay divergence.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from engine.events.base import CameraIntrinsics, Event, Pose
from engine.events.types import (
    ActionExecuted,
    CommandIssued,
    Detection,
    FrameObserved,
    TaskSpec,
    TasksRegistered,
)
from engine.mission import Mission, RobotSpec
from engine.policies.base import Decision, decided, model_request
from engine.policies.config import PolicyConfig
from engine.reducers.state import MissionState


class WallAdapter:
    """Robots in an empty hall facing a wall at x = 4; forward moves 0.25 m."""

    name = "sim"

    def __init__(self) -> None:
        self.poses: dict[str, Pose] = {}
        self.cam = CameraIntrinsics.from_hfov(32, 24)
        self.closed = 0

    def _frame(self, rid: str, tick: int) -> FrameObserved:
        p = self.poses[rid]
        d_m = max(0.5, 4.0 - p.x)
        u = (np.arange(self.cam.width) - self.cam.cx) / self.cam.fx
        depth = np.broadcast_to(np.full(self.cam.width, d_m * 1000.0), (self.cam.height, self.cam.width)).astype(np.uint16)
        inst = np.zeros((self.cam.height, self.cam.width), np.uint16)
        inst[8:16, 10:20] = 3
        del u
        return FrameObserved(tick=tick, source="sim", robot=rid, pose=p, camera=self.cam, depth=depth, mask=inst, detections=(Detection(id=3, category="sofa"),))

    def start(self, mission: Mission) -> list[Event]:
        self.poses = {r.id: r.start for r in mission.robots}
        return [self._frame(r.id, 0) for r in mission.robots]

    def execute(self, commands: Sequence[CommandIssued], tick: int) -> list[Event]:
        out: list[Event] = []
        for rid in self.poses:
            cmd = [c for c in commands if c.robot == rid and c.kind == "action"]
            if cmd and cmd[-1].action == "forward":
                p = self.poses[rid]
                self.poses[rid] = Pose(x=p.x + 0.25 * math.cos(p.yaw), y=p.y + 0.25 * math.sin(p.yaw), yaw=p.yaw)
                out.append(ActionExecuted(tick=tick, source="sim", robot=rid, action="forward", distance=0.25, pose_gt=self.poses[rid]))
            else:
                out.append(ActionExecuted(tick=tick, source="sim", robot=rid, action="stop", pose_gt=self.poses[rid]))
            out.append(self._frame(rid, tick))
        return out

    def close(self) -> None:
        self.closed += 1


class ScriptedPolicy:
    """Registers one task, embeds its text, walks robots forward until ``x >= stop_x``.

    ``stop_x`` comes from ``exploration.goal_reached_m`` (any float setting would do):
    altering it must change the recorded decisions at a predictable tick.
    """

    def __init__(self, preset: str = "scripted", config: PolicyConfig | None = None) -> None:
        self.preset = preset
        self.config = config or PolicyConfig()

    def decide(self, state: MissionState) -> Decision:
        return decided(state, self._events(state))

    def _events(self, state: MissionState) -> list[Event]:
        if not state.tasks:
            return [TasksRegistered(tick=state.tick, tasks=(TaskSpec(id="t0", text="find a sofa", target="sofa"),))]
        if "find a sofa" not in state.models.embeddings and not state.models.pending:
            return [model_request(state, "embed_text", {"texts": ["find a sofa"], "model": "hash"})]
        stop_x = 1.0 + 4.0 * self.config.exploration.goal_reached_m
        return [
            CommandIssued(tick=state.tick, robot=r.id, kind="action", action="forward", purpose="explore", note="walk")
            for r in state.robots
            if r.pose.x < stop_x
        ]


def wall_mission(n_robots: int = 2, budget: int = 12) -> Mission:
    return Mission(
        name="wall",
        seed=7,
        instruction="find a sofa",
        robots=tuple(RobotSpec(id=f"r{i}", start=Pose(x=0.0, y=1.0 * i, yaw=0.0)) for i in range(n_robots)),
        map={"size_m": 12.0},
        budget_ticks=budget,
        models={"embedder": "hash"},
    )
