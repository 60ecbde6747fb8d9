"""The shared task pool: registration, verified targets, final assignment, closing."""

from __future__ import annotations

from dataclasses import replace

from engine.events.types import TargetAssigned, TaskClosed, TasksRegistered, VerificationJudged
from engine.reducers.state import MissionState, TaskState


def on_tasks_registered(state: MissionState, e: TasksRegistered) -> MissionState:
    known = {t.spec.id for t in state.tasks}
    new = tuple(TaskState(spec=s) for s in e.tasks if s.id not in known)
    return replace(state, tasks=state.tasks + new)


def on_verified(state: MissionState, e: VerificationJudged) -> MissionState:
    """A gated YES latches the task's target (the hypothesis side is in hypotheses.py)."""
    if not (e.gate and e.answer == "YES"):
        return state
    task = state.task(e.task)
    if task.status != "open":
        return state
    return state.with_task(replace(task, status="verified", instance=e.target_id, verified_tick=e.tick))


def on_target_assigned(state: MissionState, e: TargetAssigned) -> MissionState:
    task = state.task(e.task)
    return state.with_task(replace(task, status="assigned", instance=e.instance, robot=e.robot, approach=e.approach))


def on_task_closed(state: MissionState, e: TaskClosed) -> MissionState:
    """The task is closed. In another robot's own view (robots that share nothing) only
    that it ended is known: the closer's instance id names an instance of its own view."""
    task = state.task(e.task)
    mine = state.view_of is None or state.view_of == e.robot
    return state.with_task(replace(task, status="closed", robot=e.robot, instance=e.instance if mine else task.instance, closed_tick=e.tick))
