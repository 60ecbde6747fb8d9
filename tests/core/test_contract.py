"""The typed contract between policy, reducers and runtime.

* A goal's purpose is a typed kind plus a task field; nothing parses purpose text.
* Model requests are found by kind and attempt, never by parsing request ids.
* The round limit is logged in ``MissionStarted.max_rounds`` and read from the state.
* Every threshold a reducer needs comes from the logged policy config, so a policy
  with a non-default ``goal_reached_m`` and the reducers agree on which goals were
  reached.
* Each event is folded once and digested once per run.
* Logs written before this contract (schema v1) still read, through upcasters.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from core_doubles import ScriptedPolicy, WallAdapter, wall_mission

import engine.runtime as runtime
from adapters.models.embedders import HashingEmbedder
from engine.events.base import CameraIntrinsics, Event, Pose
from engine.events.log import read_log
from engine.events.types import (
    CommandIssued,
    FrameObserved,
    MissionStarted,
    ModelRequested,
    ModelResponded,
    PolicyInvoked,
    Waypoint,
)
from engine.events.upcast import upcast
from engine.gateway import Gateway
from engine.policies.base import Decision, decided, model_request
from engine.policies.config import PolicyConfig, apply_overrides
from engine.policies.corelnav import CoRelNavPolicy
from engine.reducers import fold, reduce
from engine.reducers.state import MissionState
from engine.replay import replay
from engine.runtime import parse_failure, run_mission

LEGACY = Path(__file__).parent.parent / "golden" / "legacy" / "v1-mixed-2-corelnav.mcap"
CAM = CameraIntrinsics.from_hfov(32, 24)


def _started(policy: PolicyConfig, max_rounds: int = 4, instruction: str = "find a sofa") -> MissionState:
    m = wall_mission().model_copy(update={"instruction": instruction})
    e = MissionStarted(
        mission=m.model_dump(mode="json"),
        policy=policy.model_dump(mode="json"),
        preset="t",
        engine_version="t",
        seed=1,
        max_rounds=max_rounds,
    )
    return reduce(MissionState(), e)


def _frame_at(x: float, y: float) -> FrameObserved:
    depth = np.full((24, 32), 3000, np.uint16)
    return FrameObserved(robot="r0", pose=Pose(x=x, y=y), camera=CAM, depth=depth, mask=np.zeros((24, 32), np.uint16))


# ----------------------------------------------------------------------------- thresholds


@pytest.mark.parametrize("reached_m", [0.5, 1.0])
def test_reducer_and_policy_agree_on_reached_goals_for_any_goal_reached_m(reached_m: float) -> None:
    """A goal 0.8 m away is reached with ``goal_reached_m=1`` and not with 0.5 — for both."""
    cfg = apply_overrides(PolicyConfig(), {"exploration.goal_reached_m": reached_m})
    s = _started(cfg)
    goal = Waypoint(x=0.8, y=0.0)
    s = reduce(s, CommandIssued(robot="r0", kind="waypoint", waypoint=goal, path=((0.8, 0.0),), purpose="explore", task="t0"))
    s = reduce(s, _frame_at(0.0, 0.0))
    robot = s.robot("r0")
    reducer_says = (goal.x, goal.y) in robot.reached
    policy = CoRelNavPolicy(config=cfg)
    policy_says = math.hypot(robot.pose.x - goal.x, robot.pose.y - goal.y) <= policy.config.exploration.goal_reached_m
    assert reducer_says == policy_says == (reached_m >= 0.8)
    assert policy._needs_plan(s, robot) == policy_says or not policy_says


def test_a_logged_non_default_goal_reached_m_is_what_the_folded_log_uses(tmp_path: Path) -> None:
    """Fold a recorded log run with ``--set exploration.goal_reached_m=1``: the reducer's
    ``reached`` memory is exactly the goals the robot came within 1 m of."""
    cfg = apply_overrides(PolicyConfig(), {"exploration.goal_reached_m": 1.0})
    policy = ScriptedPolicy(config=cfg)
    out = tmp_path / "r.mcap"
    run_mission(wall_mission(), WallAdapter(), policy, Gateway([HashingEmbedder()]), out=out)
    events, _ = read_log(out)
    assert isinstance(events[0], MissionStarted) and events[0].policy["exploration"]["goal_reached_m"] == 1.0
    state = fold(events)
    assert state.rules.goal_reached_m == 1.0
    assert replay(events, ScriptedPolicy(config=cfg)).divergence is None


def test_the_cooldown_a_reducer_folds_with_is_the_logged_one() -> None:
    cfg = apply_overrides(PolicyConfig(), {"verify.cooldown": 3})
    assert _started(cfg).rules.cooldown_ticks == 3
    assert _started(PolicyConfig()).rules.cooldown_ticks == 8


def test_mapping_thresholds_come_from_the_logged_config() -> None:
    """A wider obstacle band marks more cells occupied: the reducer reads ``mapping.*``."""
    low = _started(apply_overrides(PolicyConfig(), {"mapping.obstacle_z_max_m": 0.1}))
    high = _started(PolicyConfig())
    depth = np.full((24, 32), 2000, np.uint16)
    f = FrameObserved(robot="r0", pose=Pose(x=0.0, y=0.0), camera=CAM, depth=depth, mask=np.zeros((24, 32), np.uint16))
    occ_low, occ_high = reduce(low, f).occupancy, reduce(high, f).occupancy
    assert occ_low is not None and occ_high is not None
    assert int((occ_low.grid == 1).sum()) < int((occ_high.grid == 1).sum())


# ----------------------------------------------------------------------------- rounds


def test_the_round_limit_is_logged_and_read_back_from_the_state() -> None:
    s = _started(PolicyConfig(), max_rounds=2)
    assert s.rules.max_rounds == 2
    assert not reduce(s, PolicyInvoked(round=0)).last_round
    assert reduce(s, PolicyInvoked(round=1)).last_round


class _AlwaysAsks:
    """Asks a model something in every round: the runtime's round limit must stop it."""

    preset = "asks"

    def __init__(self) -> None:
        self.config = PolicyConfig()

    def decide(self, state: MissionState) -> Decision:
        text = f"q{state.tick}-{state.round}"
        return decided(state, [model_request(state, "embed_text", {"texts": [text], "model": "hash"})])


@pytest.mark.parametrize("limit", [2, 4])
def test_the_runtime_runs_at_most_the_logged_number_of_rounds(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, limit: int) -> None:
    monkeypatch.setattr(runtime, "MAX_ROUNDS", limit)
    out = tmp_path / "a.mcap"
    run_mission(wall_mission(budget=3), WallAdapter(), _AlwaysAsks(), Gateway([HashingEmbedder()]), out=out)
    events, _ = read_log(out)
    assert isinstance(events[0], MissionStarted) and events[0].max_rounds == limit
    per_tick: dict[int, int] = {}
    for e in events:
        if isinstance(e, PolicyInvoked):
            per_tick[e.tick] = per_tick.get(e.tick, 0) + 1
    assert set(per_tick.values()) == {limit}
    monkeypatch.setattr(runtime, "MAX_ROUNDS", 4)  # replay reads the limit from the log, not the constant
    assert replay(events, _AlwaysAsks()).divergence is None


# ----------------------------------------------------------------------------- requests


def test_parser_answers_are_found_by_kind_whatever_their_request_id() -> None:
    s = _started(PolicyConfig())
    s = reduce(s, ModelRequested(request_id="anything-at-all", kind="parse_instruction", payload={"text": "x"}, key="k"))
    s = reduce(s, ModelResponded(request_id="anything-at-all", key="k", kind="parse_instruction", provider="p", ok=False, error="no verb"))
    assert [a.attempt for a in s.models.answers_of("parse_instruction")] == [0]
    assert parse_failure(s) == "the instruction could not be parsed: no verb"


def test_transport_failures_of_the_parser_are_retried_with_the_next_attempt() -> None:
    s = reduce(_started(PolicyConfig()), PolicyInvoked(round=0))
    s = replace(s, mission_tasks=())
    policy = CoRelNavPolicy()
    first = [e for e in policy.decide(s).events if isinstance(e, ModelRequested)]
    assert [(r.kind, r.attempt) for r in first] == [("parse_instruction", 0)]
    s = reduce(s, first[0])
    s = reduce(s, ModelResponded(request_id=first[0].request_id, key=first[0].key, kind="parse_instruction", provider="p",
                                 ok=False, transport_failure=True, error="timeout"))
    s = reduce(s, PolicyInvoked(round=1))
    again = [e for e in policy.decide(s).events if isinstance(e, ModelRequested)]
    assert [(r.kind, r.attempt) for r in again] == [("parse_instruction", 1)]
    assert again[0].request_id != first[0].request_id


def test_requests_per_tick_are_counted_from_structured_fields() -> None:
    s = _started(PolicyConfig())
    for i in range(3):
        s = reduce(s, ModelRequested(tick=5, request_id=f"opaque{i}", kind="verify_relation", payload={}, key=str(i)))
    assert s.models.asked[("verify_relation", 5)] == 3 and s.models.n_requests == 3


# ----------------------------------------------------------------------------- one fold, one digest


def test_each_event_is_folded_once_and_digested_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folds: list[str] = []
    digests: list[str] = []
    real_reduce = runtime.reduce
    real_digest = Event.content_digest

    def counting_reduce(state: MissionState, e: Event) -> MissionState:
        folds.append(type(e).__name__)
        return real_reduce(state, e)

    def counting_digest(self: Event) -> bytes:
        digests.append(type(self).__name__)
        return real_digest(self)

    monkeypatch.setattr(runtime, "reduce", counting_reduce)
    monkeypatch.setattr(Event, "content_digest", counting_digest)
    res = run_mission(wall_mission(), WallAdapter(), ScriptedPolicy(), Gateway([HashingEmbedder()]), out=tmp_path / "a.mcap")
    monkeypatch.undo()
    events, _ = read_log(tmp_path / "a.mcap")
    decisions = sum(1 for e in events if type(e).DECISION and not isinstance(e, PolicyInvoked))
    assert decisions > 0
    assert len(digests) == len(events) == res.events  # the writer keeps no digest of its own
    assert len(folds) == len(events) - decisions  # decisions arrive folded by the policy
    # and the adopted state is the state a plain fold of the log gives
    from engine.hashing import state_hash

    assert state_hash(res.state) == state_hash(fold(events))


# ----------------------------------------------------------------------------- schema v1


V1_PURPOSES = [
    ("explore:t1", "explore", "t1", ""),
    ("explore:", "explore", None, ""),
    ("view:t2", "view", "t2", ""),
    ("cover:", "cover", None, ""),
    ("target:t0", "target", "t0", ""),
    ("final:t0", "final", "t0", ""),
    ("escape", "escape", None, ""),
    ("idle", "idle", None, ""),
    ("no feasible frontier", "no_frontier", None, ""),
    ("unsafe goal: (1.00, 2.00) is not known free space", "unsafe", None, "(1.00, 2.00) is not known free space"),
    ("topology node", "topology_node", None, ""),
    ("complementary view", "complementary_view", None, ""),
    ("final step toward the target", "final", None, ""),
    ("", "none", None, ""),
    ("walk", "none", None, "walk"),
]


@pytest.mark.parametrize(("text", "kind", "task", "note"), V1_PURPOSES)
def test_v1_purpose_texts_upcast_to_typed_kinds(text: str, kind: str, task: str | None, note: str) -> None:
    d = upcast({"type": "CommandIssued", "v": 1, "robot": "r0", "kind": "stop", "purpose": text})
    cmd = CommandIssued.model_validate(d)
    assert (cmd.v, cmd.purpose, cmd.task, cmd.note) == (2, kind, task, note)


def test_v1_mission_started_and_model_requested_upcast() -> None:
    ms = upcast({"type": "MissionStarted", "v": 1, "mission": {}, "policy": {}, "preset": "p", "engine_version": "e", "seed": 0})
    assert MissionStarted.model_validate(ms).max_rounds == 4
    mr = upcast({"type": "ModelRequested", "v": 1, "request_id": "parse_instruction:0:1:2", "kind": "parse_instruction", "payload": {}, "key": "k"})
    assert ModelRequested.model_validate(mr).attempt == 2
    mr = upcast({"type": "ModelRequested", "v": 1, "request_id": "embed_text:0:0:3", "kind": "embed_text", "payload": {}, "key": "k"})
    assert ModelRequested.model_validate(mr).attempt == 0


def test_a_log_written_before_the_contract_reads_and_folds() -> None:
    """The stored v1 log (recorded by the engine before this schema bump) reads through the
    upcasters: every command has a typed purpose, and it folds to a finished mission."""
    events, report = read_log(LEGACY)
    assert not report.truncated and report.events == len(events) > 300
    cmds = [e for e in events if isinstance(e, CommandIssued)]
    assert cmds and {c.v for c in cmds} == {2}
    assert {c.purpose for c in cmds} >= {"explore", "topology_node"}
    assert all(c.task for c in cmds if c.purpose == "target")
    state = fold(events)
    assert state.ended and state.rules.max_rounds == 4
    assert {t.status for t in state.tasks} <= {"open", "verified", "assigned", "closed"} and state.tasks


def test_a_simulated_runs_state_is_the_fold_of_its_log_at_every_tick(tmp_path: Path) -> None:
    """With model requests, verification and targets in play, the state the runtime adopts
    from the policy hashes like replay's fold of the log, tick by tick."""
    from adapters.sim.episodes import generate_episode
    from corelnav.backends import make_adapter
    from corelnav.providers import build_gateway
    from engine.policies.presets import make_policy, policy_from_log, prepare_mission

    m = generate_episode("mixed", 2, 0)
    m = m.model_copy(update={"models": m.models.model_copy(update={"embedder": "hash"})})
    policy = make_policy("corelnav")
    m = prepare_mission(m, policy.config)
    out = tmp_path / "sim.mcap"
    live = run_mission(m, make_adapter(m), policy, build_gateway(m.models), out=out, ticks=30, keep_tick_hashes=True)
    events, _ = read_log(out)
    assert any(isinstance(e, ModelRequested) for e in events)
    again = replay(events, policy_from_log(events[0].preset, events[0].policy), keep_tick_hashes=True)  # type: ignore[attr-defined]
    assert again.divergence is None
    from engine.hashing import state_hash

    assert state_hash(live.state) == state_hash(again.state)
    # per tick (replay's last hash also holds MissionEnded)
    n = len(live.tick_hashes) - 1
    assert n >= 29 and live.tick_hashes[:n] == again.tick_hashes[:n]


# ----------------------------------------------------------------------------- every type decodes


def test_every_event_type_is_in_the_union_a_log_is_read_with() -> None:
    """An event type missing from ``AnyEvent`` is written but cannot be read back (the log
    would read as corrupt from its first such event)."""
    import typing

    from engine.events.types import EVENT_BY_NAME, EVENT_TYPES, AnyEvent, event_adapter

    union = typing.get_args(typing.get_args(AnyEvent)[0])
    assert set(union) == set(EVENT_TYPES)
    assert "GoalStatusReported" in event_adapter().json_schema()["discriminator"]["mapping"]
    # validate_event dispatches on ``type`` by class name: each type's tag is its name
    assert {cls.model_fields["type"].default: cls for cls in EVENT_TYPES} == EVENT_BY_NAME


def test_validate_event_gives_what_the_union_gives() -> None:
    """Decoding by the ``type`` field's class is the union's discriminated decoding: same
    events from a golden log's messages, and an unknown or missing type is refused."""
    import json

    import pydantic

    from engine.events.log import read_log
    from engine.events.types import event_adapter, validate_event

    events, _ = read_log(Path(__file__).parent.parent / "golden" / "relational-4-no-crossnode.mcap")
    seen = set()
    for e in events:
        if type(e) in seen and not e.DECISION:
            continue
        seen.add(type(e))
        obj = json.loads(e.model_dump_json())
        a, b = validate_event(obj), event_adapter().validate_python(obj)
        assert type(a) is type(b) is type(e)
        assert a.content_digest() == b.content_digest() == e.content_digest()
    assert len(seen) >= 10
    for bad in ({"type": "NoSuchEvent", "tick": 0}, {"tick": 0}, {"type": 3}):
        with pytest.raises(pydantic.ValidationError):
            validate_event(bad)
    with pytest.raises(pydantic.ValidationError):  # a known type with a bad field
        validate_event({**json.loads(events[0].model_dump_json()), "seed": "x"})


def test_v2_cameras_upcast_to_the_ros_pixel_convention_keeping_every_ray() -> None:
    """v2 put pixel u's centre at u + 0.5; v3 (ROS/OpenCV) at u: cx and cy move by half a pixel."""
    from engine.events.upcast import upcast

    cam = {"width": 160, "height": 120, "fx": 97.0, "fy": 97.0, "cx": 80.0, "cy": 60.0}
    v2 = {"type": "FrameObserved", "v": 2, "robot": "r0", "pose": {"x": 0.0, "y": 0.0}, "camera": cam,
          "depth": None, "mask": None}
    got = upcast(dict(v2))
    assert got["v"] == 3 and got["camera"]["cx"] == 79.5 and got["camera"]["cy"] == 59.5
    assert v2["camera"]["cx"] == 80.0  # the input is untouched
    u = 17
    assert (u + 0.5 - cam["cx"]) / cam["fx"] == (u - got["camera"]["cx"]) / cam["fx"]
    pan = upcast({"type": "PanoramaCaptured", "v": 2, "robot": "r0", "pose": {"x": 0.0, "y": 0.0}, "camera": cam, "views": []})
    assert pan["camera"]["cx"] == 79.5


def test_event_models_are_built_when_first_used_not_at_import() -> None:
    """Importing the event types builds no validator (start-up, issue 12); using one builds it."""
    import subprocess
    import sys

    code = (
        "from engine.events.types import EVENT_TYPES, ActionExecuted\n"
        "print(sum(c.__pydantic_complete__ for c in EVENT_TYPES))\n"
        "ActionExecuted.model_validate({'type': 'ActionExecuted', 'robot': 'r0', 'action': 'forward'})\n"
        "print(sorted(c.__name__ for c in EVENT_TYPES if c.__pydantic_complete__))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).resolve().parents[2])
    assert p.returncode == 0, p.stderr[-1500:]
    built_at_import, built_after = p.stdout.split("\n")[:2]
    assert built_at_import == "0"
    assert built_after == "['ActionExecuted']"
