"""Per-robot views: robots that share nothing, each folding only what it knows itself.

VLN-Game (Dual) runs two agents "without inter-robot information sharing or
coordination" (paper, Sec. IV-A). With ``team.sharing = none`` (``rules.views``) the
state keeps one ``MissionState`` per robot in ``views``, folded by the very reducers of
this package, and routes every event to the views that may know it:

- a robot's observations (frames, panoramas, actions, status, refused messages) reach
  its own view only;
- its decisions — those recorded after a ``RobotTurnBegan(robot)``, until the next
  ``PolicyInvoked`` — reach its own view only, and so do the answers to its requests;
  a command always reaches the view of the robot it commands;
- what the protocol tells every robot reaches every view: the mission, the policy
  round, the tasks issued, a task's end (under the sequential protocol the next task
  comes only after it), the mission's end. Decisions made outside any robot's turn are
  the team's (parsing the instruction): every view folds them.

The state that holds the views is the observer's: every observation folded together,
as no robot has it — the viewer shows it, association quality is measured on it, the
runtime reads its tasks and model bookkeeping. It does not fold hypotheses, verdicts,
target assignments or planner answers, because they name instances and topology nodes
of one view, whose ids mean nothing in another state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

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
    OperatorInstructed,
    PanoramaCaptured,
    PlannerAnswerApplied,
    PolicyInvoked,
    RobotStatusChanged,
    RobotTurnBegan,
    TargetAssigned,
    TaskClosed,
    TasksRegistered,
    VerificationJudged,
)
from engine.reducers import models
from engine.reducers.state import MissionState

Fold = Callable[[MissionState, Event], MissionState]

#: what the protocol tells every robot
BROADCAST: tuple[type[Event], ...] = (MissionStarted, MissionEnded, PolicyInvoked, TasksRegistered, TaskClosed, OperatorInstructed)
#: decisions naming a view's instances, nodes or hypotheses: the observer skips them
VIEW_ONLY: tuple[type[Event], ...] = (CandidateProposed, VerificationJudged, TargetAssigned, PlannerAnswerApplied)


def opened(observer: MissionState, e: MissionStarted, fold: Fold) -> MissionState:
    """The observer's state after ``MissionStarted``, with a view per robot.

    Each view folds the same ``MissionStarted`` (so its map has the observer's origin
    and cells) and then keeps only its own robot: it knows of no teammate.
    """
    views = []
    for r in observer.robots:
        v = fold(MissionState(view_of=r.id), e)
        views.append(replace(v, robots=tuple(x for x in v.robots if x.id == r.id)))
    return replace(observer, views=tuple(views), turn=None)


def owners(state: MissionState, e: Event) -> frozenset[str]:
    """The robots whose views fold ``e``."""
    everyone = frozenset(v.view_of for v in state.views if v.view_of is not None)
    if isinstance(e, FrameObserved | PanoramaCaptured | ActionExecuted | RobotStatusChanged | ObservationRejected | GoalStatusReported):
        return frozenset({e.robot})  # a robot's own observations
    if isinstance(e, BROADCAST):
        return everyone
    if isinstance(e, ModelResponded):
        return frozenset(v.view_of for v in state.views if v.view_of is not None and e.request_id in v.models.pending)
    if isinstance(e, CommandIssued):
        return frozenset({e.robot})
    if state.turn is not None:
        return frozenset({state.turn})
    if isinstance(e, GoalsAssigned) and e.assignments:
        return frozenset(a.robot for a in e.assignments)
    return everyone


def _stamped(state: MissionState, e: Event) -> MissionState:
    return replace(state, tick=max(state.tick, e.tick), seq=e.seq)


def split(state: MissionState, e: Event, fold: Fold) -> MissionState:
    """Fold ``e`` into the views that may know it and into the observer's state."""
    if isinstance(e, RobotTurnBegan):
        return replace(_stamped(state, e), turn=e.robot)
    who = owners(state, e)
    views = tuple(fold(v, e) if v.view_of in who else v for v in state.views)
    if isinstance(e, VIEW_ONLY):
        observer = _stamped(state, e)
    elif isinstance(e, ModelRequested):
        # the request is pending for the runtime and counted; no hypothesis is in flight
        observer = _stamped(models.on_model_requested(state, e), e)
    else:
        observer = fold(state, e)
    if isinstance(e, GoalsAssigned):
        # each robot assigns its own goal: the observer shows every robot's latest
        observer = replace(observer, assignments=tuple(a for v in views for a in v.assignments))
    turn = None if isinstance(e, PolicyInvoked) else state.turn
    return replace(observer, views=views, turn=turn)
