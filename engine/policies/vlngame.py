"""VLN-Game's frontier choice (Yu et al., 2026), for the VLN-Game (Dual) baseline.

VLN-Game (read from its public code, not copied) keeps the six frontiers nearest the
robot by path and scores each by the highest value of its similarity map in a 3 m x 3 m
window around the frontier. The map holds, where objects were seen, a vision-language
similarity of the target (and of the whole frame to the instruction). The best frontier
wins when its score clears a switch threshold; otherwise the nearest frontier does:
distance is only the fallback, never traded against the score. Before any frontier,
though, it takes "a closer look" at a candidate it has seen but not accepted: here, the
nearest complementary viewpoint of an UNCERTAIN candidate (goals of kind ``view``), when
there is one. Its "equilibrium search" is the candidate identification, not this choice.

Here, without an image-text model, the similarity of an instance ``j`` is the text
similarity its description ``d_j`` has to an open task — the larger of
``cos(E_txt(c_tar), E_txt(d_j))`` and ``cos(E_txt(q_tau), E_txt(d_j))``, from the embeddings
the field already requested — and a frontier scores the highest similarity of an
instance whose centre lies in the window (``exploration.vln_window_m`` either side).
The switch threshold ``exploration.vln_switch`` is on MiniLM's scale (0.6: a description
naming the target category, or a near synonym, clears it; unrelated furniture does not),
where VLN-Game's 0.24 is on CLIP's.
"""

from __future__ import annotations

from collections.abc import Sequence

from engine.policies.config import PolicyConfig
from engine.policies.field import cosine, embedding, instance_descriptions, instance_xy
from engine.policies.shortlists import Candidate, FrontierContext
from engine.reducers.state import MissionState


def instance_similarity(state: MissionState, cfg: PolicyConfig) -> dict[int, float]:
    """Per instance, the similarity-map value VLN-Game would paint where it stands."""
    tasks = [t for t in state.tasks if t.status in ("open", "verified")]
    texts = [embedding(state, q) for t in tasks for q in (t.spec.target, t.spec.text)]
    out: dict[int, float] = {}
    for jid, d in instance_descriptions(state, cfg.field.context_radius_m, cfg.field.context_max).items():
        e = embedding(state, d)
        out[jid] = max((cosine(q, e) for q in texts), default=0.0)
    return out


def frontier_scores(state: MissionState, cfg: PolicyConfig, candidates: Sequence[Candidate]) -> list[float]:
    """The window maximum of the similarity map around each candidate's frontier."""
    sim = instance_similarity(state, cfg)
    w = cfg.exploration.vln_window_m
    where = {j: instance_xy(state, j) for j in sim}
    scores = []
    for c in candidates:
        fx, fy = c.frontier.xy
        inside = [s for j, s in sim.items() if abs(where[j][0] - fx) <= w and abs(where[j][1] - fy) <= w]
        scores.append(max(inside, default=0.0))
    return scores


def vln_game_assignment(state: MissionState, cfg: PolicyConfig, ctx: FrontierContext, robots: Sequence[str]) -> dict[str, Candidate]:
    """Each robot's own VLN-Game frontier (robots share nothing, so nothing is avoided).

    A closer look first: the nearest viewpoint of an UNCERTAIN candidate, if any. Else the
    ``exploration.vln_frontiers`` nearest feasible frontiers by path (ties by id): the
    best-scoring one if its score reaches ``vln_switch``, else the nearest.
    """
    ec = cfg.exploration
    chosen: dict[str, Candidate] = {}
    for r in robots:
        views = sorted((c for c in ctx.feasible.get(r, ()) if c.frontier.kind == "view"), key=lambda c: (c.length_m, c.frontier.id))
        if views:
            chosen[r] = views[0]
            continue
        feasible = [c for c in ctx.feasible.get(r, ()) if c.frontier.kind == "frontier"] or list(ctx.feasible.get(r, ()))
        nearest = sorted(feasible, key=lambda c: (c.length_m, c.frontier.id))[: ec.vln_frontiers]
        if not nearest:
            continue
        scores = frontier_scores(state, cfg, nearest)
        best = max(range(len(nearest)), key=lambda k: (scores[k], -k))
        chosen[r] = nearest[best] if scores[best] >= ec.vln_switch else nearest[0]
    return chosen
