"""Scoring a simulated run from its events alone (plus the mission's ground truth).

Success of a subtask (ObjectNav-style, Anderson et al. 2018, "On Evaluation of Embodied
Navigation Agents"): the engine emitted ``TaskClosed(task, robot, instance)`` with
reason ``arrived``, ``instance`` is one of the task's ground-truth instances, and the
closing robot's true pose at that moment (its latest ``ActionExecuted.pose_gt`` at or
before the event, else its start) is a *success viewpoint* of that instance: navigable
for the robot's radius, within ``SUCCESS_DIST`` (1.0 m) of the instance's footprint, and
in line of sight at camera height to some part of it (walls block, furniture does not).
Only the first ``TaskClosed`` of a task counts. An episode succeeds when all subtasks do.

Team SPL, the paper's Eq. 7 (adapted from Anderson et al. 2018)::

    SPL = (1/N) * sum_i  S_i * L_i / max(L_i, P_i)

with ``L_i`` the geodesic shortest route from the first robot's start through every
target's success region in the best order (``ground_truth["L"]``) and ``P_i`` the
**sum of every robot's path length** (sum of ``ActionExecuted.distance`` over all
robots). Some published multi-robot code scored robot 0's path only; that undercounts
team effort, so we do not. :func:`score` returns the per-episode term
``S * L / max(L, P)``; a suite's SPL is the mean over episodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from adapters.sim.generate import generate_world
from adapters.sim.motion import Collider
from adapters.sim.world import Obj, World, footprint_distance, visible_from
from engine.events.base import Event, Pose
from engine.events.types import ActionExecuted, ModelResponded, TaskClosed
from engine.mission import Mission

SUCCESS_DIST = 1.0


def success_viewpoint(world: World, obj: Obj, x: float, y: float, collider: Collider) -> bool:
    """Is (x, y) a success viewpoint of ``obj``: navigable, within 1.0 m, line of sight?"""
    if not collider.free(x, y):
        return False
    xs, ys = np.array([x]), np.array([y])
    if float(footprint_distance(obj.box, xs, ys)[0]) > SUCCESS_DIST:
        return False
    return bool(visible_from(world, obj, xs, ys)[0])


def spl_term(success: bool, L: float, P: float) -> float:
    """One episode's Eq. 7 term ``S * L / max(L, P)`` (1.0 for a success with L = P = 0)."""
    if not success:
        return 0.0
    m = max(L, P)
    return 1.0 if m <= 0 else L / m


def _tokens(ev: ModelResponded) -> int:
    u = ev.usage
    if "prompt_tokens" in u or "completion_tokens" in u:
        return int(u.get("prompt_tokens", 0)) + int(u.get("completion_tokens", 0))
    return int(u.get("total_tokens", 0))


def score(mission: Mission, events: Sequence[Event], world: World | None = None) -> dict[str, Any]:
    """Per-task and episode outcome, team SPL (Eq. 7), SRs, ticks and model tokens."""
    gt = mission.ground_truth or {}
    gt_tasks: dict[str, Any] = gt.get("tasks", {})
    world = (
        world
        if world is not None
        else (
            World.from_dict(mission.world)
            if mission.world is not None
            else generate_world(mission.seed)
        )
    )
    radius = {r.id: r.radius for r in mission.robots}
    colliders = {rad: Collider.of(world, rad) for rad in set(radius.values())}
    pose: dict[str, Pose] = {r.id: r.start for r in mission.robots}
    path: dict[str, float] = {r.id: 0.0 for r in mission.robots}
    closed: dict[str, dict[str, Any]] = {}
    ticks, tokens = 0, 0
    for ev in events:
        ticks = max(ticks, ev.tick)
        if isinstance(ev, ActionExecuted):
            path[ev.robot] = path.get(ev.robot, 0.0) + float(ev.distance)
            if ev.pose_gt is not None:
                pose[ev.robot] = ev.pose_gt
        elif isinstance(ev, ModelResponded):
            tokens += _tokens(ev)
        elif isinstance(ev, TaskClosed) and ev.task not in closed:
            ok = False
            t = gt_tasks.get(ev.task)
            if (
                t is not None
                and ev.reason == "arrived"
                and ev.instance in t["instances"]
                and world.has(ev.instance)
            ):
                p = pose.get(ev.robot)
                col = colliders.get(radius.get(ev.robot, 0.18)) or Collider.of(
                    world, radius.get(ev.robot, 0.18)
                )
                ok = p is not None and success_viewpoint(
                    world, world.obj(ev.instance), p.x, p.y, col
                )
            closed[ev.task] = {
                "success": ok,
                "closed_by": ev.robot,
                "tick": ev.tick,
                "instance": ev.instance,
            }
    tasks: dict[str, dict[str, Any]] = {}
    for spec in mission.tasks:
        t = gt_tasks.get(spec.id, {})
        c = closed.get(
            spec.id, {"success": False, "closed_by": None, "tick": None, "instance": None}
        )
        tasks[spec.id] = {
            **c,
            "relational": bool(t.get("relational", spec.relational)),
            "support_kind": t.get("support_kind", "none"),
        }
    success = bool(tasks) and all(v["success"] for v in tasks.values())
    L = float(gt.get("L", 0.0))
    P = float(sum(path.values()))

    def sr(rel: bool) -> float | None:
        xs = [v["success"] for v in tasks.values() if v["relational"] == rel]
        return float(np.mean(xs)) if xs else None

    return {
        "tasks": tasks,
        "success": success,
        "spl": spl_term(success, L, P),
        "L": L,
        "P": P,
        "path_length": path,
        "region": gt.get("region", "same"),
        "object_sr": sr(False),
        "relational_sr": sr(True),
        "ticks": ticks,
        "tokens": tokens,
    }
