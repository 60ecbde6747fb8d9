"""Every event type of the engine, and the discriminated union over them.

Grouped by where they come from:

* mission lifecycle (engine): ``MissionStarted``, ``MissionEnded``
* observations (adapters): ``FrameObserved``, ``PanoramaCaptured``, ``ActionExecuted``,
  ``RobotStatusChanged``, ``GoalStatusReported``, ``OperatorInstructed``, ``ObservationRejected``
* model traffic (gateway): ``ModelRequested`` (a decision), ``ModelResponded``
* decisions (policies): ``PolicyInvoked``, ``RobotTurnBegan``, ``TasksRegistered``, ``PlannerAnswerApplied``,
  ``GoalsAssigned``, ``CandidateProposed``, ``VerificationJudged``, ``TargetAssigned``, ``TaskClosed``,
  ``CommandIssued``

Paper symbols: a task is ``tau = (c_tar, L_tau)`` with clauses
``l_k = (rho_k, pi_k, c_sup_k)`` (Eq. 1).
"""

from __future__ import annotations

import functools
from typing import Annotated, Any, Literal

from pydantic import Field, TypeAdapter

from engine.events.base import CameraIntrinsics, Event, Frozen, Pose
from engine.events.codec import Array

# ----------------------------------------------------------------------------- values

Predicate = Literal["near", "next_to", "under", "on", "above", "between"]
#: Number of supports each predicate takes (predicate arity minus the target).
PREDICATE_ARITY: dict[str, int] = {
    "near": 1,
    "next_to": 1,
    "under": 1,
    "on": 1,
    "above": 1,
    "between": 2,
}


class Clause(Frozen):
    """``l_k = (rho_k, pi_k, c_sup_k)``: stable id, predicate and ordered support categories."""

    rho: str
    predicate: Predicate
    supports: tuple[str, ...]


class TaskSpec(Frozen):
    """``tau = (c_tar, L_tau)`` plus the instruction text ``q_tau`` it came from."""

    id: str
    text: str
    target: str
    clauses: tuple[Clause, ...] = ()

    @property
    def relational(self) -> bool:
        return bool(self.clauses)


#: Why a robot has the goal a command gives it. The reducers and the policy branch on
#: this kind, never on text; ``CommandIssued.task`` says which task it serves and
#: ``CommandIssued.note`` is free text for people.
#:
#: ========================  =====================================================
#: ``explore``               a frontier (Eq. 4's joint tuple)
#: ``view``                  a complementary viewpoint of an UNCERTAIN hypothesis
#: ``cover``                 a new panorama place once no frontier is left
#: ``target``                the approach pose of an assigned, verified target
#: ``final``                 a primitive straight toward the assigned target
#: ``escape``                backing off an obstacle after a collision
#: ``topology_node``         a panorama: far from every topology node
#: ``complementary_view``    a panorama at a reached viewpoint
#: ``idle``                  a stop: nothing left to explore for
#: ``no_frontier``           a stop: no feasible frontier for this robot
#: ``unsafe``                a stop replacing a goal outside known free space
#: ``none``                  no stated purpose (hand-written or foreign commands)
#: ========================  =====================================================
Purpose = Literal[
    "explore",
    "view",
    "cover",
    "target",
    "final",
    "escape",
    "topology_node",
    "complementary_view",
    "idle",
    "no_frontier",
    "unsafe",
    "none",
]
#: purposes whose goal counts toward ``RobotState.reached`` once the robot stands there
EXPLORATION_PURPOSES: frozenset[str] = frozenset({"explore", "view", "cover"})


class Waypoint(Frozen):
    x: float
    y: float
    yaw: float | None = None


class Detection(Frozen):
    """One detection in a frame: what a robot's detector and tracker said.

    ``id`` is the detector's *local* id in this frame's ``mask`` — a tracker id: stable
    for a while, may switch, never shared between robots. Which detections are one
    physical object is decided by the engine (``engine/reducers/association.py``).
    """

    id: int = Field(ge=1, le=65535)
    category: str
    score: float = Field(1.0, ge=0.0, le=1.0)


class PanoramaView(Frozen):
    """One of the panorama's views (12 views, 30 degrees apart, in the simulator).

    ``mask`` is uint16 local detection ids (0 = no detection), ``detections`` says what
    each id is (as in :class:`FrameObserved`).
    """

    yaw: float
    depth: Array
    mask: Array
    detections: tuple[Detection, ...] = ()
    rgb: Array | None = None


class Assignment(Frozen):
    """One robot's exploration goal in a joint tuple (Eq. 4)."""

    robot: str
    frontier: Waypoint
    task: str | None = None
    score: float = 0.0


# ----------------------------------------------------------------------------- lifecycle


class MissionStarted(Event):
    """Everything needed to replay the run from the log alone.

    ``policy`` is the policy config; the reducers read their thresholds from it
    (``engine.reducers.rules``), so policy and reducers cannot disagree. ``max_rounds``
    is the runtime's limit of policy rounds per tick; a policy reads it from the state.
    """

    SCHEMA_VERSION = 2
    type: Literal["MissionStarted"] = "MissionStarted"
    v: int = 2
    mission: dict[str, Any]
    policy: dict[str, Any]
    preset: str
    engine_version: str
    seed: int
    max_rounds: int = Field(4, ge=1)
    models: dict[str, Any] = Field(default_factory=dict)


class MissionEnded(Event):
    type: Literal["MissionEnded"] = "MissionEnded"
    #: ``input_ended``: a recording (a bag) had no more observations
    reason: Literal["tasks_closed", "budget", "fault", "interrupted", "stopped", "input_ended"]
    outcome: dict[str, Any] = Field(default_factory=dict)


# ----------------------------------------------------------------------------- observations


class FrameObserved(Event):
    """One RGB-D frame and what the robot's detector said about it.

    ``depth`` is uint16 millimetres (0 = no return); ``mask`` uint16 *local* detection
    ids (0 = no detection); ``detections`` gives each id's label and score. Ids are the
    robot's own (a tracker's): the engine never assumes one id is one object across
    robots or across a track switch.
    """

    SCHEMA_VERSION = 3
    type: Literal["FrameObserved"] = "FrameObserved"
    v: int = 3
    robot: str
    pose: Pose
    camera: CameraIntrinsics
    depth: Array
    mask: Array
    detections: tuple[Detection, ...] = ()
    rgb: Array | None = None

    def labels(self) -> dict[int, str]:
        return {d.id: d.category for d in self.detections}


class PanoramaCaptured(Event):
    SCHEMA_VERSION = 3
    type: Literal["PanoramaCaptured"] = "PanoramaCaptured"
    v: int = 3
    robot: str
    pose: Pose
    camera: CameraIntrinsics
    views: tuple[PanoramaView, ...]


class ActionExecuted(Event):
    """A primitive the adapter executed. ``pose_gt`` only where the adapter knows it (sim)."""

    SCHEMA_VERSION = 2
    type: Literal["ActionExecuted"] = "ActionExecuted"
    v: int = 2
    robot: str
    action: Literal["forward", "turn_left", "turn_right", "stop", "waypoint"]
    collided: bool = False
    distance: float = 0.0
    pose_gt: Pose | None = None


class RobotStatusChanged(Event):
    type: Literal["RobotStatusChanged"] = "RobotStatusChanged"
    robot: str
    status: Literal["active", "faulted", "reconnected", "stopped"]
    reason: str = ""


class GoalStatusReported(Event):
    """What a robot's navigation stack said about a goal the engine sent it.

    From Nav2's ``NavigateToPose`` action: the goal was ``accepted`` or ``rejected``,
    is ``executing``, or ended ``succeeded``, ``aborted`` or ``canceled``. ``goal_id``
    is the action's goal id (hex), ``x``/``y`` the goal as sent. A rejected or aborted
    goal that is still the robot's current goal returns the robot to the policy at the
    next decision (``engine.reducers.robots.on_goal_status``).
    """

    type: Literal["GoalStatusReported"] = "GoalStatusReported"
    robot: str
    goal_id: str
    status: Literal["accepted", "rejected", "executing", "succeeded", "aborted", "canceled"]
    x: float
    y: float
    reason: str = ""
    superseded: bool = False


class ObservationRejected(Event):
    """A robot's message the adapter refused, and why (the mission goes on without it).

    ``stream`` is the robot's input (``detections``, ``depth``, ``pose``, …), ``reason``
    one line naming what is wrong ("detections: category 'spaceship' of id 4 is not in
    the vocabulary"), ``where`` where it came from when known (a bag's topic and message
    index: ``/r0/detections message #17``). The reducer counts them per robot.
    """

    type: Literal["ObservationRejected"] = "ObservationRejected"
    robot: str
    stream: str
    reason: str
    where: str | None = None


class OperatorInstructed(Event):
    type: Literal["OperatorInstructed"] = "OperatorInstructed"
    text: str


# ----------------------------------------------------------------------------- model traffic

#: ``assign_frontiers``: a planner model assigns each robot a frontier (the Co-NavGPT baseline)
RequestKind = Literal["embed_text", "verify_relation", "parse_instruction", "assign_frontiers"]


class ModelRequested(Event):
    """A request to a model provider. ``key`` = SHA-256 of canonical ``{kind, payload}``.

    ``refs`` says what the answer is for (node, instance, task ids); it is not part of
    the key, so identical questions asked for different reasons share an answer.
    ``request_id`` is an opaque unique name: nothing reads meaning from it. ``attempt``
    counts earlier answered requests for the same question (0 for the first ask; a
    transport failure is retried with ``attempt + 1``).
    """

    SCHEMA_VERSION = 2
    DECISION = True
    type: Literal["ModelRequested"] = "ModelRequested"
    v: int = 2
    request_id: str
    kind: RequestKind
    payload: dict[str, Any]
    key: str
    attempt: int = Field(0, ge=0)
    refs: dict[str, Any] = Field(default_factory=dict)


class ModelResponded(Event):
    type: Literal["ModelResponded"] = "ModelResponded"
    request_id: str
    key: str
    kind: RequestKind
    provider: str
    ok: bool
    payload: dict[str, Any] = Field(default_factory=dict)
    error: str | None = None
    #: timeouts, connection errors, 429/5xx: the question was never answered
    transport_failure: bool = False
    usage: dict[str, int] = Field(default_factory=dict)
    latency_ms: float | None = None
    vectors: Array | None = None


# ----------------------------------------------------------------------------- decisions


class PolicyInvoked(Event):
    """Marks one call of ``policy.decide``; the decisions that follow belong to it."""

    DECISION = True
    type: Literal["PolicyInvoked"] = "PolicyInvoked"
    round: int


class RobotTurnBegan(Event):
    """The decisions that follow, until the next ``PolicyInvoked`` or ``RobotTurnBegan``,
    are ``robot``'s own, made from its own view of the mission (``team.sharing = none``,
    VLN-Game (Dual)); they fold into that view only (``engine/reducers/views.py``)."""

    DECISION = True
    type: Literal["RobotTurnBegan"] = "RobotTurnBegan"
    robot: str


class TasksRegistered(Event):
    DECISION = True
    type: Literal["TasksRegistered"] = "TasksRegistered"
    tasks: tuple[TaskSpec, ...]


class GoalsAssigned(Event):
    """The joint exploration tuple ``f*_A`` (Eq. 4) and whether hysteresis kept the old one."""

    DECISION = True
    type: Literal["GoalsAssigned"] = "GoalsAssigned"
    assignments: tuple[Assignment, ...]
    q_value: float = 0.0
    kept_previous: bool = False
    shortlists: dict[str, list[dict[str, Any]]] = Field(default_factory=dict)


class PlannerAnswerApplied(Event):
    """The goals of the ``GoalsAssigned`` that follows come from a planner model's answer
    (the Co-NavGPT baseline's ``assign_frontiers`` request ``request_id``).

    ``fallbacks``: robot -> why it got its nearest frontier instead of the planner's
    choice (the answer failed, named no frontier for it, or one that is not described or
    that it cannot reach; Co-NavGPT itself crashed on a malformed answer).
    """

    DECISION = True
    type: Literal["PlannerAnswerApplied"] = "PlannerAnswerApplied"
    request_id: str
    fallbacks: dict[str, str] = Field(default_factory=dict)


class CandidateProposed(Event):
    """A hypothesis ``h = (tau, id_tar, V_h, D_h)`` gets (another) evidence node."""

    DECISION = True
    type: Literal["CandidateProposed"] = "CandidateProposed"
    task: str
    target_id: int
    node: int
    s: float = 0.0
    z: float = 0.0


class VerificationJudged(Event):
    """The verifier's answer (Eq. 5) after the deterministic gate ``C(h, E)``."""

    DECISION = True
    type: Literal["VerificationJudged"] = "VerificationJudged"
    task: str
    target_id: int
    nodes: tuple[int, ...]
    answer: Literal["YES", "NO", "UNCERTAIN"]
    gate: bool
    gate_reason: str = ""
    clauses: tuple[dict[str, Any], ...] = ()
    transport_failure: bool = False
    aggregated: bool = False
    request_id: str = ""
    #: the target's observed box (xmin, ymin, zmin, xmax, ymax, zmax) when judged: what
    #: the engine believed the target was, so scoring can tell which physical object it
    #: judged without folding the log
    target_box: tuple[float, float, float, float, float, float] | None = None


class TargetAssigned(Event):
    """Final Hungarian assignment of a verified target to a robot."""

    DECISION = True
    type: Literal["TargetAssigned"] = "TargetAssigned"
    task: str
    robot: str
    instance: int
    approach: Waypoint
    cost: float


class TaskClosed(Event):
    DECISION = True
    type: Literal["TaskClosed"] = "TaskClosed"
    task: str
    robot: str
    instance: int
    reason: Literal["arrived", "unreachable", "abandoned"] = "arrived"
    #: the closed instance's observed box when closed (see ``VerificationJudged.target_box``)
    target_box: tuple[float, float, float, float, float, float] | None = None
    #: where the engine believed the closing robot was: the box is in the engine's map
    #: frame, which a robot's localization error offsets from the world's
    robot_pose: Pose | None = None


class CommandIssued(Event):
    """A command for an adapter: a waypoint with its planned path, a panorama or a stop.

    ``purpose`` is a typed kind (:data:`Purpose`), ``task`` the task it serves (if any),
    ``note`` free text for people (e.g. why a goal was unsafe); adapters act on ``kind``.
    """

    SCHEMA_VERSION = 2
    DECISION = True
    type: Literal["CommandIssued"] = "CommandIssued"
    v: int = 2
    robot: str
    kind: Literal["waypoint", "panorama", "stop", "action"]
    waypoint: Waypoint | None = None
    path: tuple[tuple[float, float], ...] = ()
    action: Literal["forward", "turn_left", "turn_right"] | None = None
    purpose: Purpose = "none"
    task: str | None = None
    note: str = ""


EVENT_TYPES: tuple[type[Event], ...] = (
    MissionStarted,
    MissionEnded,
    FrameObserved,
    PanoramaCaptured,
    ActionExecuted,
    RobotStatusChanged,
    GoalStatusReported,
    OperatorInstructed,
    ObservationRejected,
    ModelRequested,
    ModelResponded,
    PolicyInvoked,
    RobotTurnBegan,
    TasksRegistered,
    PlannerAnswerApplied,
    GoalsAssigned,
    CandidateProposed,
    VerificationJudged,
    TargetAssigned,
    TaskClosed,
    CommandIssued,
)

EVENT_BY_NAME: dict[str, type[Event]] = {cls.__name__: cls for cls in EVENT_TYPES}

AnyEvent = Annotated[
    MissionStarted
    | MissionEnded
    | FrameObserved
    | PanoramaCaptured
    | ActionExecuted
    | RobotStatusChanged
    | GoalStatusReported
    | OperatorInstructed
    | ObservationRejected
    | ModelRequested
    | ModelResponded
    | PolicyInvoked
    | RobotTurnBegan
    | TasksRegistered
    | PlannerAnswerApplied
    | GoalsAssigned
    | CandidateProposed
    | VerificationJudged
    | TargetAssigned
    | TaskClosed
    | CommandIssued,
    Field(discriminator="type"),
]


@functools.cache
def event_adapter() -> TypeAdapter[Any]:
    """The discriminated union of every event type, built when first asked for: building
    it builds every event's schema, which at import cost every command a tenth of a
    second (issue 12). Decoding goes through :func:`validate_event` instead."""
    return TypeAdapter(AnyEvent)


def validate_event(obj: dict[str, Any], context: dict[str, Any] | None = None) -> Event:
    """``obj`` validated as the event type its ``type`` names: what :func:`event_adapter`
    gives (a discriminated union dispatches on exactly that field), building only the
    schemas of the types a command meets (the models build on first use,
    ``Frozen.model_config``). A ``type`` no event has goes to the union, for its error.
    ``context``: pydantic's validation context (``{"packed_arrays": True}``: arrays stay
    :class:`engine.events.codec.PackedArray`)."""
    tag = obj.get("type")
    cls = EVENT_BY_NAME.get(tag) if isinstance(tag, str) else None
    if cls is None:
        ev: Event = event_adapter().validate_python(obj, context=context)
        return ev
    return cls.model_validate(obj, context=context)
