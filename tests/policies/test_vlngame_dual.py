"""VLN-Game (Dual), as specifications: two robots that share nothing.

* each robot folds only its own observations into its own view of the mission (map,
  instances, topology, hypotheses), by the same reducers, and decides from that view
  alone; no observation of one robot ever reaches the other's view;
* its decisions are recorded after its ``RobotTurnBegan`` and fold into its view only;
* the tasks are issued one after another (the paper's protocol for external
  baselines): the second only after the first closed;
* the run replays with no divergence (the golden log's full replay is
  tests/core/test_golden_logs.py's).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from corelnav.backends import make_adapter
from corelnav.providers import build_gateway
from engine.events.base import Event
from engine.events.log import read_log
from engine.events.types import (
    CandidateProposed,
    CommandIssued,
    FrameObserved,
    ModelRequested,
    ModelResponded,
    PolicyInvoked,
    RobotTurnBegan,
    TaskClosed,
    TasksRegistered,
)
from engine.hashing import state_hash
from engine.policies.presets import make_policy
from engine.policies.vlngame import vln_game_assignment
from engine.reducers import fold, reduce
from engine.reducers.state import MissionState

#: a recorded vln-game-dual mission (mixed 2, 60 ticks: both robots explore, r0 proposes
#: and verifies candidates, the first task closes and the second is issued); CI replays it
#: strictly (tests/core/test_golden_logs.py), and tools/regen_golden.py re-records it
GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "mixed-2-vln-game-dual.mcap"


@pytest.fixture(scope="module")
def dual_log() -> tuple[list[Event], MissionState, Path]:
    events, report = read_log(GOLDEN)
    assert not report.truncated and events[0].preset == "vln-game-dual"
    return events, fold(events), GOLDEN


def test_no_observation_of_one_robot_ever_reaches_the_other_robots_view(dual_log: tuple[list[Event], MissionState, Path]) -> None:
    events, _, _ = dual_log
    state = MissionState()
    for e in events:
        state = reduce(state, e)
        if not isinstance(e, FrameObserved | PolicyInvoked):
            continue
        for v in state.views:
            me = v.view_of
            assert [r.id for r in v.robots] == [me]  # it knows of no teammate
            for inst in (*v.instances.values(), *v.tentative.values()):
                assert inst.observers == {me}, f"{me}'s view holds {inst.category} #{inst.id} seen by {set(inst.observers)}"
                assert {src[0] for src in inst.sources} == {me}
            assert {robot for robot, _local in v.tracks} <= {me}
            assert {n.robot for n in v.topology.nodes} <= {me}
            assert v.occupancy is not None
            index = next(r.index for r in state.robots if r.id == me)
            assert not np.any(v.occupancy.seen_by & ~np.uint8(1 << index)), f"{me}'s map has cells another robot saw"
    # not vacuous: the observer's state holds both robots' instances, each view only its own
    observers = {o for inst in state.instances.values() for o in inst.observers}
    assert observers == {"r0", "r1"}
    assert all(v.instances for v in state.views)


def test_each_robots_decisions_fold_into_its_own_view_only(dual_log: tuple[list[Event], MissionState, Path]) -> None:
    events, final, _ = dual_log
    turn: str | None = None
    proposed: dict[str, int] = {}
    for e in events:
        if isinstance(e, PolicyInvoked):
            turn = None
        elif isinstance(e, RobotTurnBegan):
            turn = e.robot
        elif isinstance(e, CommandIssued):
            assert e.robot == turn, "a robot commanded outside its own turn"
        elif isinstance(e, CandidateProposed):
            assert turn is not None
            proposed[turn] = proposed.get(turn, 0) + 1
    assert proposed, "no candidate was proposed: the test shows nothing"
    for v in final.views:
        assert v.view_of is not None
        assert len({h.key for h in v.hypotheses}) == len(v.hypotheses)
        assert bool(v.hypotheses) == (proposed.get(v.view_of, 0) > 0)
    assert final.hypotheses == ()  # the observer holds no hypothesis: their ids are a view's


def test_the_second_task_is_issued_only_after_the_first_closed(dual_log: tuple[list[Event], MissionState, Path]) -> None:
    events, _, _ = dual_log
    assert events[0].policy["tasks"]["protocol"] == "sequential"
    assert events[0].policy["team"]["sharing"] == "none"
    regs = [(i, e) for i, e in enumerate(events) if isinstance(e, TasksRegistered)]
    closes = {e.task: i for i, e in enumerate(events) if isinstance(e, TaskClosed)}
    assert [[t.id for t in e.tasks] for _, e in regs][0] == ["t0"]
    assert "t0" in closes, "the first task never closed within the test's ticks"
    assert len(regs) == 2 and regs[1][0] > closes["t0"]
    for i, e in enumerate(events):
        if getattr(e, "task", None) == "t1":
            assert i > regs[1][0]


def test_a_robots_view_is_the_fold_of_its_own_events(dual_log: tuple[list[Event], MissionState, Path]) -> None:
    """Dropping everything of r1 (its observations, its turns, the answers to its requests)
    from the log leaves r0's view exactly as it was."""
    events, final, _ = dual_log
    r1_turns: set[int] = set()
    asked_by_r1: set[str] = set()
    turn: str | None = None
    for i, e in enumerate(events):
        if isinstance(e, PolicyInvoked):
            turn = None
        elif isinstance(e, RobotTurnBegan):
            turn = e.robot
        if isinstance(e, TaskClosed | TasksRegistered):
            continue  # the protocol tells every robot
        if isinstance(e, ModelRequested) and turn == "r1":
            asked_by_r1.add(e.request_id)
        if isinstance(e, ModelResponded):
            if e.request_id in asked_by_r1:
                r1_turns.add(i)
        elif (turn == "r1" and e.DECISION) or getattr(e, "robot", None) == "r1":
            r1_turns.add(i)
    without_r1 = [e for i, e in enumerate(events) if i not in r1_turns]
    alone = fold(without_r1)
    strip = {"tick", "seq", "round"}
    mine, theirs = alone.view("r0"), final.view("r0")
    assert state_hash(_without(mine, strip)) == state_hash(_without(theirs, strip))


def _without(state: MissionState, names: set[str]) -> MissionState:
    from dataclasses import replace

    return replace(state, **{n: 0 for n in names})


def test_vln_game_takes_the_nearest_frontier_unless_one_scores_past_the_switch(dual_log: tuple[list[Event], MissionState, Path]) -> None:
    from dataclasses import replace as dc_replace

    from engine.policies.config import apply_overrides
    from engine.policies.shortlists import build_context

    _, final, _ = dual_log
    view = final.view("r0")
    cfg = make_policy("vln-game-dual").config
    ctx = build_context(view, cfg, ["r0"])
    feasible = sorted((c for c in ctx.feasible.get("r0", ()) if c.frontier.kind == "frontier"), key=lambda c: (c.length_m, c.frontier.id))
    assert feasible
    frontiers_only = dc_replace(ctx, feasible={"r0": tuple(feasible)})  # no candidate to look closer at
    never = apply_overrides(cfg, {"exploration.vln_switch": 2.0})  # no score reaches it
    assert vln_game_assignment(view, never, frontiers_only, ["r0"])["r0"] is feasible[0]


def test_inspect_tells_each_named_instance_from_the_view_of_the_robot_that_named_it(dual_log: tuple[list[Event], MissionState, Path]) -> None:
    from corelnav.cli import log_summary

    _, final, out = dual_log
    stories = log_summary(str(out), instances=True)["instances"]
    assert stories
    for key, story in stories.items():
        iid, _, robot = key.partition("@")
        assert robot in ("r0", "r1"), key
        assert {src["robot"] for src in story["sources"]} == {robot}  # its own view's instance, not the observer's


def test_a_fork_keeps_the_parents_sharing(dual_log: tuple[list[Event], MissionState, Path], tmp_path: Path) -> None:
    """The prefix was folded with per-robot views: a fork may change the policy, not whether robots share."""
    from engine.mission import mission_from_dict
    from engine.whatif import ForkError, whatif

    events, _, _ = dual_log
    gateway = build_gateway(mission_from_dict(events[0].mission, "mission").models)
    with pytest.raises(ForkError, match="same sharing"):
        whatif(events, 20, make_policy("corelnav"), make_adapter, gateway, out=None)
    same = whatif(events, 20, make_policy("vln-game-dual"), make_adapter, gateway, out=tmp_path / "fork.mcap")
    assert same.state.views and same.ticks > 20


def test_vln_game_takes_a_closer_look_at_an_uncertain_candidate_before_any_frontier(dual_log: tuple[list[Event], MissionState, Path]) -> None:
    from dataclasses import replace as dc_replace

    from engine.policies.frontiers import Frontier
    from engine.policies.shortlists import Candidate, build_context

    _, final, _ = dual_log
    view = final.view("r0")
    cfg = make_policy("vln-game-dual").config
    ctx = build_context(view, cfg, ["r0"])
    frontiers = [c for c in ctx.feasible.get("r0", ()) if c.frontier.kind == "frontier"]
    assert frontiers

    def viewpoint(k: int, length: float) -> Candidate:
        f = Frontier(900 + k, (0, 0), (0.0, 0.0), 0, (1.0, 0.0), kind="view")
        return Candidate("r0", f, "t1", 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, length, np.zeros(0, np.int64), (), np.zeros(0, np.int64),
                         np.zeros(0, np.int64))

    far, farther = viewpoint(0, 25.0), viewpoint(1, 30.0)
    looked = dc_replace(ctx, feasible={"r0": (*frontiers, farther, far)})
    assert vln_game_assignment(view, cfg, looked, ["r0"])["r0"] is far  # the nearest viewpoint, however far
    assert vln_game_assignment(view, cfg, dc_replace(ctx, feasible={"r0": tuple(frontiers)}), ["r0"])["r0"].frontier.kind == "frontier"
    real = sorted((c for c in ctx.feasible.get("r0", ()) if c.frontier.kind == "view"), key=lambda c: (c.length_m, c.frontier.id))
    if real:  # the log's own UNCERTAIN candidate: its nearest viewpoint
        assert vln_game_assignment(view, cfg, ctx, ["r0"])["r0"] is real[0]
