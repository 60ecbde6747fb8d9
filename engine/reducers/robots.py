"""Robots: poses and camera from frames, odometry from actions, goals from decisions."""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

from engine.events.types import (
    EXPLORATION_PURPOSES,
    ActionExecuted,
    CommandIssued,
    FrameObserved,
    GoalsAssigned,
    GoalStatusReported,
    ObservationRejected,
    PlannerAnswerApplied,
    RobotStatusChanged,
)
from engine.reducers.association import fold_view, merge_due, merge_now, with_first_rgb
from engine.reducers.occupancy import fold_frames
from engine.reducers.state import MissionState


def on_frame(state: MissionState, e: FrameObserved) -> MissionState:
    """Pose, trail and reached goals; the frame folded into ``M_geo`` and, by
    association (``engine/reducers/association.py``), into ``I_t``.

    An exploration goal (purpose in ``EXPLORATION_PURPOSES``) is *reached* within
    ``rules.goal_reached_m`` — the logged ``exploration.goal_reached_m``, the number
    the policy replans by.
    """
    rules = state.rules
    robot = state.robot(e.robot)
    trail = robot.trail
    if not trail or (trail[-1][0] - e.pose.x) ** 2 + (trail[-1][1] - e.pose.y) ** 2 >= rules.trail_step_m**2:
        trail = (*trail, (e.pose.x, e.pose.y))
    reached = robot.reached
    g = robot.goal
    if g is not None and robot.goal_purpose in EXPLORATION_PURPOSES and (g.x - e.pose.x) ** 2 + (g.y - e.pose.y) ** 2 <= rules.goal_reached_m**2:
        if (g.x, g.y) not in reached:
            reached = (*reached, (g.x, g.y))
    robot = replace(robot, pose=e.pose, camera=e.camera, last_obs_tick=e.tick, trail=trail, reached=reached)
    occ = state.occupancy
    if occ is not None:
        occ = fold_frames(occ, [(e.depth, e.camera, e.pose)], robot.index, rules)
    s, joined = fold_view(replace(state.with_robot(robot), occupancy=occ), e.depth, e.mask, e.detections, e.camera, e.pose,
                          e.robot, e.tick)
    s = with_first_rgb(s, joined, e.tick, e.rgb)
    return merge_now(s, e.tick) if merge_due(s, e.tick) else s


def on_action(state: MissionState, e: ActionExecuted) -> MissionState:
    robot = state.robot(e.robot)
    return state.with_robot(
        replace(
            robot,
            distance=robot.distance + e.distance,
            collisions=robot.collisions + int(e.collided),
            bumps=robot.bumps + 1 if e.collided else 0,
        )
    )


def on_rejected(state: MissionState, e: ObservationRejected) -> MissionState:
    """Count the robot's refused messages (nothing else changes: the frame never came)."""
    try:
        robot = state.robot(e.robot)
    except KeyError:
        return state
    return state.with_robot(replace(robot, rejected=robot.rejected + 1))


def on_status(state: MissionState, e: RobotStatusChanged) -> MissionState:
    """A faulted or stopped robot drops its goal, and its target goes back to the pool."""
    robot = state.robot(e.robot)
    if e.status not in ("faulted", "stopped"):
        return state.with_robot(replace(robot, status="active"))
    status: Literal["faulted", "stopped"] = "faulted" if e.status == "faulted" else "stopped"
    s = state.with_robot(replace(robot, status=status, goal=None, path=(), goal_task=None, goal_purpose="lost"))
    for task in s.tasks:
        if task.status == "assigned" and task.robot == e.robot:
            s = s.with_task(replace(task, status="verified", robot=None, approach=None))
    return s


#: a reported goal is the robot's current one if it lies this close to it (m): the stack
#: echoes the goal it was sent, in float32 at worst
SAME_GOAL_M = 0.01


def on_goal_status(state: MissionState, e: GoalStatusReported) -> MissionState:
    """A goal the navigation stack rejected or aborted no longer holds the robot.

    Only when it is still the robot's current goal (a superseded goal's end, such as
    Nav2 aborting a goal a newer one preempted, changes nothing): the goal is dropped (purpose ``lost``), so the policy plans the robot again
    at its next decision instead of waiting ``replan_every`` ticks; the point joins the
    robot's ``reached`` goals, so exploration does not send it there again, and the
    state's ``refused_goals``, so no target approach is chosen there again; a target task
    it was approaching goes back to the pool (``verified``), as for a faulted robot, and
    is assigned afresh, from another approach pose. Every report is counted (``goal_reports``).
    """
    try:
        robot = state.robot(e.robot)
    except KeyError:
        return state
    robot = replace(robot, goal_reports=(*robot.goal_reports, (e.tick, e.status)))
    g = robot.goal
    current = g is not None and (g.x - e.x) ** 2 + (g.y - e.y) ** 2 <= SAME_GOAL_M**2
    if e.status not in ("rejected", "aborted") or not current or e.superseded:
        return state.with_robot(robot)
    reached = robot.reached if (e.x, e.y) in robot.reached else (*robot.reached, (e.x, e.y))
    task = robot.goal_task if robot.goal_purpose == "target" else None
    refused = state.refused_goals if (e.x, e.y) in state.refused_goals else (*state.refused_goals, (e.x, e.y))
    s = replace(state.with_robot(replace(robot, goal=None, path=(), goal_task=None, goal_purpose="lost", reached=reached)),
                refused_goals=refused)
    for t in s.tasks:
        if task is not None and t.spec.id == task and t.status == "assigned" and t.robot == e.robot:
            s = s.with_task(replace(t, status="verified", robot=None, approach=None))
    return s


def on_command(state: MissionState, e: CommandIssued) -> MissionState:
    robot = state.robot(e.robot)
    if e.kind == "waypoint":
        robot = replace(robot, goal=e.waypoint, path=e.path, goal_tick=e.tick, goal_purpose=e.purpose, goal_task=e.task)
    elif e.kind == "panorama":
        robot = replace(robot, last_panorama_tick=e.tick)
    elif e.kind == "stop":
        robot = replace(robot, goal=None, path=(), goal_task=None, goal_purpose="stop")
    return state.with_robot(robot)


def on_goals(state: MissionState, e: GoalsAssigned) -> MissionState:
    s = replace(state, assignments=e.assignments, assignment_q=e.q_value)
    for a in e.assignments:
        s = s.with_robot(replace(s.robot(a.robot), goal_task=a.task))
    return s


def on_planner_answer(state: MissionState, e: PlannerAnswerApplied) -> MissionState:
    """The planner answer the next goals are made from is spent (Co-NavGPT)."""
    return replace(state, planner_applied=e.request_id)
