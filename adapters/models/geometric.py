"""Offline structured relation verifier ``Psi_rel(E, L_tau)`` (Eq. 5) from instance boxes.

Each clause ``(rho_k, pi_k, c_sup_k)`` is evaluated with ``engine.relations``
(the same predicates and thresholds as the simulator's ground truth: ``near`` gap
<= 1.0 m, ``next_to`` gap <= 0.5 m with vertical overlap, ``on``/``under``/``above``
with 0.05-0.10 m vertical tolerances, ``between`` on the segment of the two support
centres; see that module's table) on the evidence rows' boxes (the clipped point
caches ``P_j`` of Eq. 6):

* a required support category with no instance in the evidence -> clause UNCERTAIN;
* otherwise every binding of support ids is tried (ordered pairs of distinct ids for
  ``between``); the satisfying binding with the smallest summed footprint gap wins
  (ties: ascending ids) -> YES; if none satisfies -> NO, reporting the closest binding;
* the overall answer is YES iff every clause is YES, NO if any clause is NO, and
  UNCERTAIN otherwise (or when the target is missing from the evidence).

When the request states ``resolution_m`` (the side of the voxels the rows' boxes are
made of), the vertical tests allow half of it more (``relations``' ``slack``): two
surfaces that touch read up to one voxel apart.
"""

from __future__ import annotations

from itertools import product
from typing import Any

from engine.events.types import PREDICATE_ARITY, TaskSpec
from engine.gateway import ProviderAnswer
from engine.relations import Box, footprint_gap, holds


def _box(row: dict[str, Any]) -> Box:
    b = [float(v) for v in row["bbox"]]
    if len(b) != 6:
        raise ValueError("bbox needs 6 numbers")
    return Box(*b)


def judge_clause(
    predicate: str,
    supports: tuple[str, ...],
    target: Box,
    boxes: dict[int, Box],
    cats: dict[int, str],
    target_id: int,
    slack: float = 0.0,
) -> tuple[str, list[int]]:
    """(verdict, support ids) of one clause over the evidence instances."""
    pools = [sorted(i for i, c in cats.items() if c == cat and i != target_id) for cat in supports]
    if len(supports) != PREDICATE_ARITY[predicate]:
        raise ValueError(f"{predicate} takes {PREDICATE_ARITY[predicate]} supports, clause has {len(supports)}")
    if any(not p for p in pools):
        return "UNCERTAIN", []
    best_yes: tuple[float, tuple[int, ...]] | None = None
    best_any: tuple[float, tuple[int, ...]] | None = None
    for ids in product(*pools):
        if len(set(ids)) != len(ids):
            continue
        gap = sum(footprint_gap(target, boxes[i]) for i in ids)
        key = (round(gap, 6), tuple(ids))
        if best_any is None or key < best_any:
            best_any = key
        if holds(predicate, target, tuple(boxes[i] for i in ids), slack) and (best_yes is None or key < best_yes):
            best_yes = key
    if best_yes is not None:
        return "YES", list(best_yes[1])
    if best_any is None:  # e.g. between two supports of one category but only one instance
        return "UNCERTAIN", []
    return "NO", list(best_any[1])


def verify(payload: dict[str, Any]) -> dict[str, Any]:
    """Eq. 5 answer ``{"answer", "target_id", "clauses": [{"rho", "support_ids", "verdict"}]}``."""
    task = TaskSpec.model_validate(payload["task"])
    target_id = int(payload["target_id"])
    rows = list(payload.get("instances", []))
    boxes = {int(r["id"]): _box(r) for r in rows}
    cats = {int(r["id"]): str(r["category"]) for r in rows}
    resolution = float(payload.get("resolution_m", 0.0))
    if not 0.0 <= resolution <= 1.0:  # also NaN
        raise ValueError(f"resolution_m {resolution!r} is not a voxel side in [0, 1] m")
    clauses: list[dict[str, Any]] = []
    target = boxes.get(target_id)
    for cl in task.clauses:
        if target is None:
            verdict, ids = "UNCERTAIN", list[int]()
        else:
            verdict, ids = judge_clause(cl.predicate, cl.supports, target, boxes, cats, target_id, resolution / 2.0)
        clauses.append({"rho": cl.rho, "support_ids": ids, "verdict": verdict})
    verdicts = [c["verdict"] for c in clauses]
    if target is None:
        answer = "UNCERTAIN"
    elif all(v == "YES" for v in verdicts):
        answer = "YES"
    elif "NO" in verdicts:
        answer = "NO"
    else:
        answer = "UNCERTAIN"
    return {"answer": answer, "target_id": target_id, "clauses": clauses}


class GeometricVerifier:
    """``verify_relation`` provider computing Eq. 5 from the evidence boxes (no model)."""

    name = "geometric"
    deterministic = True

    def handles(self, kind: str) -> bool:
        return kind == "verify_relation"

    def call(self, kind: str, payload: dict[str, Any]) -> ProviderAnswer:
        try:
            return ProviderAnswer(ok=True, payload=verify(payload))
        except (KeyError, TypeError, ValueError) as e:
            return ProviderAnswer(ok=False, error=f"bad verify_relation payload: {type(e).__name__}: {e}")
