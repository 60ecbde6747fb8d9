"""Pure reducers: ``reduce(state, event) -> state``.

One small function per event type (eventsourcing style). A reducer reads only its
arguments, returns a new state and never mutates its input (state arrays are
read-only, so an accidental in-place write raises).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import replace
from typing import Any

from engine.events.base import Event
from engine.events.types import (
    ActionExecuted,
    CandidateProposed,
    CommandIssued,
    FrameObserved,
    GoalsAssigned,
    GoalStatusReported,
    MissionEnded,
    MissionStarted,
    ModelRequested,
    ModelResponded,
    ObservationRejected,
    PanoramaCaptured,
    PlannerAnswerApplied,
    PolicyInvoked,
    RobotStatusChanged,
    TargetAssigned,
    TaskClosed,
    TasksRegistered,
    VerificationJudged,
)
from engine.reducers import hypotheses, mission, models, robots, tasks, topology, views
from engine.reducers.state import MissionState


def _on_policy_invoked(state: MissionState, e: PolicyInvoked) -> MissionState:
    return replace(state, round=e.round)


def _on_model_requested(state: MissionState, e: ModelRequested) -> MissionState:
    return hypotheses.on_verify_requested(models.on_model_requested(state, e), e)


def _on_judged(state: MissionState, e: VerificationJudged) -> MissionState:
    return tasks.on_verified(hypotheses.on_judged(state, e), e)


REDUCERS: dict[type[Event], Callable[[MissionState, Any], MissionState]] = {
    MissionStarted: mission.on_mission_started,
    MissionEnded: mission.on_mission_ended,
    FrameObserved: robots.on_frame,
    PanoramaCaptured: topology.on_panorama,
    ActionExecuted: robots.on_action,
    RobotStatusChanged: robots.on_status,
    ObservationRejected: robots.on_rejected,
    GoalStatusReported: robots.on_goal_status,
    CommandIssued: robots.on_command,
    GoalsAssigned: robots.on_goals,
    PlannerAnswerApplied: robots.on_planner_answer,
    ModelRequested: _on_model_requested,
    ModelResponded: models.on_model_responded,
    PolicyInvoked: _on_policy_invoked,
    TasksRegistered: tasks.on_tasks_registered,
    CandidateProposed: hypotheses.on_candidate,
    VerificationJudged: _on_judged,
    TargetAssigned: tasks.on_target_assigned,
    TaskClosed: tasks.on_task_closed,
}


def _fold_one(state: MissionState, event: Event) -> MissionState:
    fn = REDUCERS.get(type(event))
    new = fn(state, event) if fn is not None else state
    return replace(new, tick=max(new.tick, event.tick), seq=event.seq)


def reduce(state: MissionState, event: Event) -> MissionState:
    """Fold one event into the state (pure).

    Robots that share nothing (``rules.views``) each fold their own view as well, by
    these same reducers (``engine/reducers/views.py``).
    """
    if state.views:
        return views.split(state, event, _fold_one)
    new = _fold_one(state, event)
    if isinstance(event, MissionStarted) and new.rules.views and new.view_of is None:
        return views.opened(new, event, _fold_one)
    return new


def fold(events: Iterable[Event], state: MissionState | None = None) -> MissionState:
    s = state if state is not None else MissionState()
    for e in events:
        s = reduce(s, e)
    return s


__all__ = ["MissionState", "REDUCERS", "fold", "reduce"]
