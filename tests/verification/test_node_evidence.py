"""Single-node evidence ``E_n(h)`` is what node ``n`` saw, not what was seen after it.

The paper's ``w/o cross-node aggregation`` ablation verifies from one node's evidence.
With the live point cache, that evidence already held every later view of the same
instances, by either robot, and the ablation was weaker than the paper's. Each topology
node keeps its instances' points as they were when it was made (``TopoNode.points``), and
single-node requests are built from them (``verify.node_points = at_node``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from adapters.sim.episodes import generate_episode
from corelnav.backends import make_adapter
from corelnav.providers import build_gateway, models_info
from engine.events.base import Event
from engine.events.log import read_log
from engine.events.types import ModelRequested, PanoramaCaptured
from engine.policies.evidence import build_evidence
from engine.policies.presets import make_policy, policy_from_log
from engine.reducers import reduce
from engine.reducers.state import MissionState
from engine.replay import replay
from engine.runtime import run_mission


@pytest.fixture(scope="module")
def no_crossnode_log(tmp_path_factory: pytest.TempPathFactory) -> list[Event]:
    m = generate_episode("relational", 1, 0)
    m = m.model_copy(update={"models": m.models.model_copy(update={"embedder": "hash"})})
    out = Path(tmp_path_factory.mktemp("evidence")) / "nc.mcap"
    run_mission(m, make_adapter(m), make_policy("no-crossnode"), build_gateway(m.models), out=out, ticks=200, models_info=models_info(m.models))
    events, _ = read_log(out)
    return events


def _states_at_panoramas(events: list[Event]) -> tuple[MissionState, dict[int, MissionState]]:
    """The final state, and the state right after each node's panorama was folded."""
    s = MissionState()
    after: dict[int, MissionState] = {}
    for e in events:
        n = len(s.topology.nodes)
        s = reduce(s, e)
        if isinstance(e, PanoramaCaptured) and len(s.topology.nodes) > n:
            after[n] = s
    return s, after


def test_a_node_keeps_its_instances_points_as_they_were_when_it_was_made(no_crossnode_log: list[Event]) -> None:
    final, after = _states_at_panoramas(no_crossnode_log)
    grew = 0
    for node in final.topology.nodes:
        made = after[node.id].topology.node(node.id)
        assert made.points, f"node {node.id} kept no points"
        assert {i for i, _ in made.points} <= set(made.visible)
        for iid, pts in made.points:
            rec = after[node.id].instances.get(iid) or after[node.id].tentative.get(iid)
            assert rec is not None and np.array_equal(pts, rec.core_points)
        for iid, pts in node.points:
            live = final.instances.get(iid)
            if live is not None and live.core_points.shape[0] > pts.shape[0]:
                grew += 1
    assert grew > 0, "no instance gained points after a node: the test shows nothing"


def test_a_single_node_request_holds_the_nodes_points_not_those_seen_after_it(no_crossnode_log: list[Event]) -> None:
    events = no_crossnode_log
    policy = policy_from_log(events[0].preset, events[0].policy)
    assert policy.config.verify.node_points == "at_node" and not policy.config.verify.cross_node
    single = 0
    differs = 0
    state = MissionState()
    for req in events:  # every event; the single-node requests are checked against the state they were made in
        if not (isinstance(req, ModelRequested) and req.kind == "verify_relation" and not req.payload["aggregated"]):
            state = reduce(state, req)
            continue
        single += 1
        (region,) = req.payload["roi"]["regions"]
        task = state.task(req.payload["task"]["id"]).spec
        snap = build_evidence(state, task, req.payload["target_id"], (region["node"],), False, policy.config.verify.roi_m, at_node=True)
        live = build_evidence(state, task, req.payload["target_id"], (region["node"],), False, policy.config.verify.roi_m, at_node=False)
        assert req.payload["instances"] == [dict(r) for r in snap.rows]
        if [dict(r) for r in live.rows] != req.payload["instances"]:
            differs += 1
        state = reduce(state, req)
    assert single, "no single-node request"
    assert differs > 0, "every request would have been the same from the live cache: the test shows nothing"
    assert replay(events, policy).divergence is None
