"""``assign_frontiers`` answers: the schema, and the offline stand-in for Co-NavGPT's planner.

The request (``engine.policies.conavgpt.planner_payload``) describes the tasks, the
robots, the largest frontiers (position, size, each robot's path distance, the object
categories near it) and the mapped objects; the answer is
``{"assignments": [{"robot": <robot id>, "frontier": <frontier number>}, ...]}``.

:class:`StandInPlanner` is **not a language model** and not Co-NavGPT's planner: it is a
deterministic stand-in so that the ``co-navgpt`` baseline runs offline. It scores frontier
``f`` for robot ``i`` as ``s(f) - W_DIST * d_i(f) / max d``, where ``s(f)`` is the best
cosine similarity (the mission's text embedder: MiniLM, or the hashing stand-in) between
a task's text and a category seen near ``f`` (0 where none is near), plus ``W_KEEP``
where ``f`` lies within ``KEEP_M`` of the robot's previous goal (Co-NavGPT's prompt asks
the model to keep a robot's direction unless a switch is clearly better), and assigns the
robots distinct frontiers maximizing the sum (Hungarian; shared frontiers only when
there are fewer frontiers than robots).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from engine.gateway import ProviderAnswer

#: path-distance weight (normalized by the longest described distance)
W_DIST = 0.5
#: bonus for the frontier at the robot's previous goal, and how close counts as "at"
W_KEEP = 0.1
KEEP_M = 1.0


class PlannerSchemaError(ValueError):
    pass


def validate_assignment(obj: Mapping[str, Any], robots: list[str], n_frontiers: int) -> dict[str, Any]:
    """``{"assignments": [{"robot", "frontier"}]}`` with known robots and described frontier numbers."""
    raw = obj.get("assignments")
    if not isinstance(raw, list):
        raise PlannerSchemaError("reply needs an 'assignments' list")
    out: list[dict[str, Any]] = []
    seen: set[str] = set()
    for k, a in enumerate(raw):
        if not isinstance(a, Mapping):
            raise PlannerSchemaError(f"assignment {k} is not an object")
        robot, f = a.get("robot"), a.get("frontier")
        if not isinstance(robot, str) or robot not in robots:
            raise PlannerSchemaError(f"assignment {k}: unknown robot {robot!r} (expected one of {robots})")
        if robot in seen:
            raise PlannerSchemaError(f"assignment {k}: robot {robot} is assigned twice")
        if isinstance(f, str) and f.strip().removeprefix("frontier_").isdigit():
            f = int(f.strip().removeprefix("frontier_"))
        if not isinstance(f, int) or isinstance(f, bool) or not 0 <= f < n_frontiers:
            raise PlannerSchemaError(f"assignment {k}: frontier {f!r} is not one of 0..{n_frontiers - 1}")
        seen.add(robot)
        out.append({"robot": robot, "frontier": f})
    return {"assignments": out}


def payload_parts(payload: Mapping[str, Any]) -> tuple[list[str], list[dict[str, Any]], list[dict[str, Any]], list[str]]:
    """(robot ids, robot rows, frontier rows, task texts) of a request; ``KeyError``/``TypeError`` if malformed."""
    rows = list(payload["robots"])
    frontiers = list(payload["frontiers"])
    tasks = [str(t) for t in payload["tasks"]]
    return [str(r["id"]) for r in rows], rows, frontiers, tasks


class StandInPlanner:
    """Offline stand-in for Co-NavGPT's planner model (see the module doc): not a language model."""

    name = "planner-standin"
    deterministic = True

    def __init__(self, embed: Callable[[list[str]], np.ndarray]) -> None:
        self._embed = embed

    def handles(self, kind: str) -> bool:
        return kind == "assign_frontiers"

    def call(self, kind: str, payload: dict[str, Any]) -> ProviderAnswer:
        try:
            robots, rows, frontiers, tasks = payload_parts(payload)
        except (KeyError, TypeError) as e:
            return ProviderAnswer(ok=False, error=f"bad assign_frontiers payload: {type(e).__name__}: {e}")
        if not frontiers or not robots:
            return ProviderAnswer(ok=True, payload={"assignments": []})
        scores = self.scores(rows, frontiers, tasks)
        return ProviderAnswer(ok=True, payload={"assignments": best_assignment(robots, scores)})

    def scores(self, rows: list[dict[str, Any]], frontiers: list[dict[str, Any]], tasks: list[str]) -> np.ndarray:
        """``(robots, frontiers)`` scores; ``-inf`` where a robot cannot reach a frontier."""
        cats = sorted({str(c) for f in frontiers for c in f.get("near") or ()})
        sem = np.zeros(len(frontiers))
        if cats and tasks:
            vec = self._embed(tasks + cats)
            sim = vec[: len(tasks)] @ vec[len(tasks) :].T  # unit vectors: cosines
            col = {c: k for k, c in enumerate(cats)}
            for j, f in enumerate(frontiers):
                near = [col[str(c)] for c in f.get("near") or ()]
                sem[j] = float(sim[:, near].max()) if near else 0.0
        dists = [[f.get("distance_m", {}).get(r["id"]) for f in frontiers] for r in rows]
        longest = max((float(d) for row in dists for d in row if d is not None), default=0.0) or 1.0
        out = np.full((len(rows), len(frontiers)), -math.inf)
        for i, r in enumerate(rows):
            prev = r.get("previous")
            for j, f in enumerate(frontiers):
                d = dists[i][j]
                if d is None:
                    continue
                keep = prev is not None and math.hypot(float(f["x"]) - float(prev[0]), float(f["y"]) - float(prev[1])) <= KEEP_M
                out[i, j] = sem[j] - W_DIST * float(d) / longest + (W_KEEP if keep else 0.0)
        return np.round(out, 9)


def best_assignment(robots: list[str], scores: np.ndarray) -> list[dict[str, Any]]:
    """Distinct frontiers maximizing the summed score (Hungarian); each robot its own best
    where there are fewer frontiers than robots; unreachable pairs never."""
    from engine.lsap import linear_sum_assignment

    n_r, n_f = scores.shape
    reach = np.isfinite(scores)
    if n_f >= n_r:
        cost = np.where(reach, -scores, 1e6)
        rows, cols = linear_sum_assignment(cost)
        if all(reach[i, j] for i, j in zip(rows, cols, strict=True)):
            return [{"robot": robots[int(i)], "frontier": int(j)} for i, j in zip(rows, cols, strict=True)]
    out = []
    for i, r in enumerate(robots):
        if reach[i].any():
            out.append({"robot": r, "frontier": int(np.argmax(np.where(reach[i], scores[i], -np.inf)))})
    return out
