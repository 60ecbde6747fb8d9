"""Candidate-centric relation verification: requests, the gate ``C(h, E)``, judgments (Sec. III-E).

One call of :func:`verification_step` per policy round:

(a) **judge** every answered verification: a hypothesis whose ``in_flight`` request id
    has a recorded response in ``state.models.responses`` (the reducers put it there
    on ``ModelResponded``; ``VerificationJudged`` clears ``in_flight``, so each answer
    is judged exactly once). The answer (Eq. 5) passes the deterministic gate::

        C(h, E) = 1[y = YES] * prod_k 1[nu_k = YES] * 1[Valid(rho_k, id_sup_k, E)]

    where ``Valid`` checks that the answer names the hypothesis' target id, answers
    every clause of the task exactly once, binds as many distinct support ids as the
    predicate's arity, and that every bound id exists in the evidence ``E`` with the
    clause's category (and is not the target).
(b) **object goals** (no clauses) need no relation verification: an instance of
    ``c_tar`` visible at a node (``I_n``) is judged YES directly (gate reason
    ``"object goal"``), preferring the best-scoring node, then the nearest instance.
(c) **propose** candidates (``candidates.propose``) and **request** at most
    ``max_requests_per_tick`` verifications per tick (``candidates.schedule``), with
    single-node evidence ``E_n(h)`` or the cross-node aggregate ``E_h^agg`` (Eq. 6).
    With ``verify.enabled`` off (the Embedding baseline) there is no verifier: the
    highest-similarity candidate instance is judged YES directly.

The evidence a request was built from is rebuilt at judgment time from the same
hypothesis fields (``candidates.plan_request`` is stable while a request is in
flight) unless the request itself is still at hand; instance ids only accumulate, so
``Valid`` never rejects an id that the verifier saw.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

from engine.events.base import Event
from engine.events.types import (
    PREDICATE_ARITY,
    CandidateProposed,
    ModelRequested,
    RequestKind,
    TaskSpec,
    VerificationJudged,
)
from engine.policies.base import model_request, observed_box
from engine.policies.candidates import (
    VerifyPlan,
    candidate_nodes,
    compatible_targets,
    plan_request,
    propose,
    schedule,
    taken_instances,
)
from engine.policies.config import PolicyConfig
from engine.policies.evidence import Evidence, build_evidence, png_b64, render_evidence
from engine.policies.field import proposal_scores
from engine.reducers import reduce
from engine.reducers.state import Hypothesis, MissionState

ANSWERS = ("YES", "NO", "UNCERTAIN")
KIND: RequestKind = "verify_relation"


# ----------------------------------------------------------------------------- payloads


def request_payload(
    state: MissionState, ev: Evidence, send_image: bool, image_px: int, send_resolution: bool = True, style: str = "structured"
) -> dict[str, Any]:
    """The ``verify_relation`` request: task, target, instance table, ROI, image, flag.

    ``send_resolution`` adds ``resolution_m``, the voxel side the rows' boxes are made of,
    so that a verifier reads a touching pair (a gap of one voxel) as touching; false only
    for logs recorded before it (their requests lack the key).
    """
    payload: dict[str, Any] = {
        "task": ev.task.model_dump(mode="json"),
        "target_id": ev.target_id,
        "instances": [dict(r) for r in ev.rows],
        "roi": ev.roi_dict(),
        "aggregated": ev.aggregated,
    }
    if send_resolution:
        payload["resolution_m"] = ev.resolution_m
    if send_image:
        payload["image_png_b64"] = png_b64(render_evidence(state, ev, image_px))
    if style == "vln_game":
        # VLN-Game's candidate image: the top view with the candidate marked, and the first
        # RGB frame it was detected in. A language model gets only these and the
        # instruction (adapters.models.llm.vln_messages); the rows stay for the offline
        # verifier, which judges the same single view geometrically
        payload["style"] = "vln_game"
        payload["top_view_png_b64"] = png_b64(render_evidence(state, ev, image_px, labelled=False))
        rgb = state.first_rgb_of(ev.target_id)
        if rgb is not None:
            payload["rgb_png_b64"] = png_b64(rgb)
    return payload


def evidence_for(state: MissionState, plan: VerifyPlan, cfg: PolicyConfig) -> Evidence:
    return build_evidence(
        state, state.task(plan.task).spec, plan.target_id, plan.nodes, plan.aggregated, cfg.verify.roi_m, cfg.verify.surface_rows,
        at_node=cfg.verify.node_points == "at_node",
    )


# ----------------------------------------------------------------------------- the gate


def gate(task: TaskSpec, target_id: int, answer: Mapping[str, Any], ev: Evidence) -> tuple[str, bool, str, tuple[dict[str, Any], ...]]:
    """``(y, C(h, E), reason, clauses)`` for a verifier answer (Eq. 5) against evidence ``E``."""
    y = answer.get("answer")
    raw = answer.get("clauses")
    clauses = tuple(dict(c) for c in raw if isinstance(c, Mapping)) if isinstance(raw, list) else ()
    if y not in ANSWERS:
        return "UNCERTAIN", False, f"malformed answer {y!r}", clauses
    y = str(y)
    if y != "YES":
        return y, False, f"answer {y}", clauses
    tid = answer.get("target_id")
    if not isinstance(tid, int) or isinstance(tid, bool) or tid != target_id:
        return y, False, f"target id {tid!r} is not the hypothesis target {target_id}", clauses
    cats = ev.categories()
    if target_id not in cats:
        return y, False, f"target {target_id} is not in the evidence", clauses
    by_rho: dict[str, dict[str, Any]] = {}
    for entry in clauses:
        rho = entry.get("rho")
        if not isinstance(rho, str) or rho in by_rho:
            return y, False, f"clause {rho!r} missing an id or answered twice", clauses
        by_rho[rho] = entry
    extra = sorted(set(by_rho) - {cl.rho for cl in task.clauses})
    if extra:
        return y, False, f"answer has clauses the task does not: {extra}", clauses
    for cl in task.clauses:
        got = by_rho.get(cl.rho)
        if got is None:
            return y, False, f"clause {cl.rho} not answered", clauses
        c = got
        if c.get("verdict") != "YES":
            return y, False, f"clause {cl.rho} verdict {c.get('verdict')!r}", clauses
        ids = c.get("support_ids")
        if not isinstance(ids, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in ids):
            return y, False, f"clause {cl.rho} support ids {ids!r} are not a list of ids", clauses
        if len(ids) != PREDICATE_ARITY[cl.predicate] or len(set(ids)) != len(ids):
            return y, False, f"clause {cl.rho} {cl.predicate} needs {PREDICATE_ARITY[cl.predicate]} distinct support ids, got {ids}", clauses
        for i, (sid, cat) in enumerate(zip(ids, cl.supports, strict=True)):
            if sid == target_id:
                return y, False, f"clause {cl.rho} binds the target {sid} as support {i}", clauses
            if sid not in cats:
                return y, False, f"clause {cl.rho} support id {sid} is not in the evidence", clauses
            if cats[sid] != cat:
                return y, False, f"clause {cl.rho} support id {sid} is a {cats[sid]}, not a {cat}", clauses
    return y, True, "all clauses valid", clauses


def vln_game_gate(target_id: int, answer: Mapping[str, Any], ev: Evidence) -> tuple[str, bool, str, tuple[dict[str, Any], ...]]:
    """VLN-Game's acceptance: the verifier said the candidate is the one described.

    VLN-Game has no deterministic gate: no clause is bound to support ids, so a YES is
    taken as it is, provided it names the candidate that is still in the evidence.
    """
    y = answer.get("answer")
    if y not in ANSWERS:
        return "UNCERTAIN", False, f"malformed answer {y!r}", ()
    y = str(y)
    if y != "YES":
        return y, False, f"answer {y}", ()
    if answer.get("target_id") != target_id or target_id not in ev.categories():
        return y, False, f"target {answer.get('target_id')!r} is not the candidate {target_id} in the evidence", ()
    return y, True, "the verifier judged the candidate correct (VLN-Game: no gate)", ()


# ----------------------------------------------------------------------------- judging


def _request_for(state: MissionState, rid: str) -> ModelRequested | None:
    """The original request: still pending, or answered (the reducer keeps those)."""
    return state.models.pending.get(rid) or state.models.answered.get(rid)


def _plan_of(state: MissionState, h: Hypothesis, rid: str, cfg: PolicyConfig) -> VerifyPlan | None:
    req = _request_for(state, rid)
    if req is not None and "nodes" in req.refs:
        return VerifyPlan(h.task, h.target_id, tuple(int(n) for n in req.refs["nodes"]), bool(req.refs.get("aggregated")), False)
    return plan_request(h, cfg.verify)


def judge(state: MissionState, h: Hypothesis, cfg: PolicyConfig) -> VerificationJudged | None:
    """The judgment of ``h``'s answered in-flight request, or ``None`` if unanswered."""
    rid = h.in_flight
    if rid is None or rid not in state.models.responses:
        return None
    resp = state.models.responses[rid]
    plan = _plan_of(state, h, rid, cfg)
    nodes = plan.nodes if plan is not None else h.nodes
    aggregated = plan.aggregated if plan is not None else False
    common: dict[str, Any] = {
        "tick": state.tick,
        "task": h.task,
        "target_id": h.target_id,
        "nodes": tuple(nodes),
        "aggregated": aggregated,
        "request_id": rid,
        "target_box": observed_box(state, h.target_id),
    }
    if not resp.ok:
        transport = resp.transport_failure
        reason = ("transport failure: " if transport else "verifier error: ") + str(resp.error or "")
        return VerificationJudged(answer="UNCERTAIN", gate=False, gate_reason=reason, transport_failure=transport, **common)
    if plan is None or h.target_id not in state.instances:
        return VerificationJudged(answer="UNCERTAIN", gate=False, gate_reason="no evidence to validate against", **common)
    ev = evidence_for(state, plan, cfg)
    if cfg.verify.style == "vln_game":
        y, ok, reason, clauses = vln_game_gate(h.target_id, resp.payload or {}, ev)
    else:
        y, ok, reason, clauses = gate(state.task(h.task).spec, h.target_id, resp.payload or {}, ev)
    return VerificationJudged(answer=y, gate=ok, gate_reason=reason, clauses=clauses, **common)


# ----------------------------------------------------------------------------- direct picks


def _direct(state: MissionState, task: TaskSpec, target: int, node: int, s: float, z: float, reason: str) -> list[Event]:
    return [
        CandidateProposed(tick=state.tick, task=task.id, target_id=target, node=node, s=round(s, 6), z=round(z, 6)),
        VerificationJudged(tick=state.tick, task=task.id, target_id=target, nodes=(node,), answer="YES", gate=True, gate_reason=reason,
                           target_box=observed_box(state, target)),
    ]


def _nearest(state: MissionState, node: int, ids: list[int]) -> int:
    p = state.topology.node(node).pose

    def key(i: int) -> tuple[float, int]:
        c = state.instances[i].center
        return (round(math.hypot(c[0] - p.x, c[1] - p.y), 6), i)

    return min(ids, key=key)


def object_goal_pick(state: MissionState, task: TaskSpec, scores: Mapping[int, float], min_support: float = 0.0) -> list[Event]:
    """An object goal is satisfied by any visible, supported instance of ``c_tar``: judge it YES."""
    taken = taken_instances(state, task.id)
    order = sorted(scores or {n.id: 0.0 for n in state.topology.nodes}, key=lambda n: (-scores.get(n, 0.0), n))
    for n in order:
        ids = [i for i in compatible_targets(state, task, n, min_support) if i not in taken]
        if ids:
            return _direct(state, task, _nearest(state, n, ids), n, scores.get(n, 0.0), 0.0, "object goal")
    return []


def embedding_pick(state: MissionState, task: TaskSpec, scores: Mapping[int, float], cfg: PolicyConfig) -> list[Event]:
    """Embedding baseline: the highest-similarity candidate instance, no verification."""
    taken = taken_instances(state, task.id)
    for cand in sorted(candidate_nodes(scores, cfg.verify), key=lambda c: (-c.s, c.node)):
        ids = [i for i in compatible_targets(state, task, cand.node, cfg.verify.min_support) if i not in taken]
        if ids:
            return _direct(state, task, _nearest(state, cand.node, ids), cand.node, cand.s, cand.z, "verification disabled (embedding baseline)")
    return []


# ----------------------------------------------------------------------------- the step


def _requests_this_tick(state: MissionState) -> int:
    return state.models.asked.get((KIND, state.tick), 0)


def _scores_for(state: MissionState, task: TaskSpec, scores: Mapping[str, Mapping[int, float]] | None) -> Mapping[int, float]:
    if scores is not None:
        return scores.get(task.id, {})
    return proposal_scores(state, task)


def verification_step(
    state: MissionState, cfg: PolicyConfig, scores: Mapping[str, Mapping[int, float]] | None = None
) -> list[Event]:
    """Judge answered requests, pick object goals, propose candidates, issue requests.

    ``scores`` maps task id to ``s_n^tau`` per node; by default it is
    ``engine.policies.field.proposal_scores``. Events are in causal order (each
    ``CandidateProposed`` precedes the request that uses its node).
    """
    out: list[Event] = []
    s = state

    def emit(e: Event) -> None:
        nonlocal s
        out.append(e)
        s = reduce(s, e)

    for h in state.hypotheses:
        j = judge(state, h, cfg)
        if j is not None:
            emit(j)
    priority: dict[tuple[str, int], float] = {}
    for task_state in s.tasks:
        if task_state.status != "open":
            continue
        task = task_state.spec
        sc = _scores_for(s, task, scores)
        if not task.relational:
            for e in object_goal_pick(s, task, sc, cfg.verify.min_support):
                emit(e)
            continue
        if not cfg.verify.enabled:
            for e in embedding_pick(s, task, sc, cfg):
                emit(e)
            continue
        for p in propose(s, task, sc, cfg.verify):
            emit(p)
        st = {c.node: c.z for c in candidate_nodes(sc, cfg.verify)}
        for h in s.hypotheses:
            if h.task == task.id and h.nodes:
                priority[h.key] = max(st.get(n, -1e9) for n in h.nodes)
    if not cfg.verify.enabled:
        return out
    budget = cfg.verify.max_requests_per_tick - _requests_this_tick(s)
    for plan in schedule(s, cfg.verify, priority)[: max(budget, 0)]:
        ev = evidence_for(s, plan, cfg)
        payload = request_payload(s, ev, cfg.verify.send_image, cfg.verify.image_px, cfg.verify.send_resolution, cfg.verify.style)
        refs = {"task": plan.task, "target_id": plan.target_id, "nodes": list(plan.nodes), "aggregated": plan.aggregated}
        emit(model_request(s, KIND, payload, refs=refs))  # folded: the next one gets a fresh id
    return out


# ----------------------------------------------------------------------------- exploration bonus


class UncertainTarget(NamedTuple):
    """An UNCERTAIN hypothesis wanting complementary views: bearings (rad) target -> nodes."""

    task: str
    target_id: int
    bearings: tuple[float, ...]


def uncertain_targets(state: MissionState) -> list[UncertainTarget]:
    """Open tasks' UNCERTAIN hypotheses with the bearings they were observed from (for ``B``).

    The bearing of a node is ``atan2(y_n - y_j, x_n - x_j)`` from the target centre; the
    exploration bonus rewards views from the directions missing in this list.
    """
    open_tasks = {t.spec.id for t in state.tasks if t.status == "open"}
    out: list[UncertainTarget] = []
    for h in state.hypotheses:
        if h.status != "uncertain" or h.task not in open_tasks or h.target_id not in state.instances:
            continue
        c = state.instances[h.target_id].center
        bearings = tuple(
            round(math.atan2(state.topology.node(n).pose.y - c[1], state.topology.node(n).pose.x - c[0]), 6) for n in h.nodes
        )
        out.append(UncertainTarget(h.task, h.target_id, bearings))
    return out


__all__ = [
    "UncertainTarget",
    "evidence_for",
    "gate",
    "judge",
    "request_payload",
    "uncertain_targets",
    "verification_step",
]
