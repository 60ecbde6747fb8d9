"""Mission lifecycle: what the engine may know of a mission, and its end.

Only the robots, their starts, the instruction, the structured tasks, the budget and
the map size enter the state. ``world`` and ``ground_truth`` stay in the event for the
adapter and the metrics; no policy can see them.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from engine.events.base import CameraIntrinsics, Pose
from engine.events.types import MissionEnded, MissionStarted, TaskSpec
from engine.mission import PANORAMA_TURNS
from engine.reducers.rules import rules_from_policy
from engine.reducers.state import MissionState, OccupancyMap, RobotState


def on_mission_started(state: MissionState, e: MissionStarted) -> MissionState:
    m = e.mission
    robots = []
    for i, r in enumerate(m["robots"]):
        start = Pose.model_validate(r["start"])
        robots.append(RobotState(id=r["id"], index=i, pose=start, trail=((start.x, start.y),)))
    cx = sum(r.pose.x for r in robots) / len(robots)
    cy = sum(r.pose.y for r in robots) / len(robots)
    map_spec = m.get("map") or {}
    size = float(map_spec.get("size_m", 48.0))
    res = float(map_spec.get("resolution", 0.075))
    # Snap the origin to the cell grid so that the same starts always give the same cells.
    ox = round((cx - size / 2.0) / res) * res
    oy = round((cy - size / 2.0) / res) * res
    sensors = m.get("sensors") or {}
    cam = CameraIntrinsics.from_hfov(
        int(sensors.get("width", 160)),
        int(sensors.get("height", 120)),
        float(sensors.get("hfov_deg", 79.0)),
        height_m=float(sensors.get("camera_height_m", 0.88)),
        depth_min_m=float(sensors.get("depth_min_m", 0.5)),
        depth_max_m=float(sensors.get("depth_max_m", 5.0)),
    )
    robots = [replace(r, camera=cam) for r in robots]
    return replace(
        state,
        started=True,
        seed=e.seed,
        name=str(m.get("name", "")),
        instruction=str(m.get("instruction", "")),
        mission_tasks=tuple(TaskSpec.model_validate(t) for t in m.get("tasks", ())),
        budget_ticks=int(m.get("budget_ticks", 600)),
        panorama_ticks=PANORAMA_TURNS if sensors.get("panorama") == "rotate" else 0,
        embedder=str((m.get("models") or {}).get("embedder", "minilm")),
        robots=tuple(robots),
        occupancy=OccupancyMap.empty(ox, oy, size, res),
        rules=rules_from_policy(e.policy, e.max_rounds),
    )


def with_policy_rules(state: MissionState, policy: dict[str, Any]) -> MissionState:
    """The state folding from now on with ``policy``'s thresholds (a what-if fork at K).

    A fork's ``MissionStarted`` logs the fork's policy, but its prefix was folded with
    the parent's; ``whatif`` and ``replay`` both switch the rules at the fork's first
    decision round, through this one function.
    """
    return replace(state, rules=rules_from_policy(policy, state.rules.max_rounds))


def on_mission_ended(state: MissionState, e: MissionEnded) -> MissionState:
    return replace(state, ended=True)
