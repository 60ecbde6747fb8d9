"""Episode and suite generation: worlds, goals, instructions, starts and ground truth.

Why generated and checked rather than hand-written: every episode must be *fair* and
*discriminative*. Fair: solvable (every success region reachable from every start).
Discriminative: each relational task has exactly one instance satisfying all of its
clauses (judged with :func:`engine.relations.holds` on the true boxes) and at
least one same-category **distractor** that matches part of the description, so a
method that stops at the first bed it sees fails. Worlds that cannot host such a task
are rejected and the next world (attempt) is tried, deterministically.

Suites (paper Sec. IV-A): ``objnav2`` (two object goals), ``mixed`` (one object goal +
one relational goal: the main setting), ``relational`` (one one-support + one
multi-support relational goal), ``four-task`` (two object + two relational goals).

Ground truth (``Mission.ground_truth``)::

    {"tasks": {tid: {"instances": [ids], "category": str, "relational": bool,
                     "support_kind": "none"|"one"|"multi", "distractors": [ids],
                     "success_viewpoints": [[x, y], ...]}},
     "region": "same"|"cross", "region_distance": float, "L": float}

Success viewpoints are 0.1 m navigable grid cells (reachable from the starts) within
1.0 m of a GT instance's footprint with line of sight at camera height. ``L`` is the
geodesic (8-connected grid) shortest route from robot 0's start through every task's
success region in the best order; "same" region when the first two tasks' regions are
less than 5 m apart (geodesic).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from adapters.sim.generate import generate_world
from adapters.sim.metrics import SUCCESS_DIST
from adapters.sim.motion import NavGrid
from adapters.sim.world import (
    Obj,
    World,
    footprint_distance,
    rng_for,
    stable_seed,
    visible_from,
)
from engine.events.base import Pose
from engine.events.types import PREDICATE_ARITY, Clause, TaskSpec
from engine.mission import MapSpec, Mission, RobotSpec
from engine.relations import footprint_gap, holds

SUITES: dict[str, tuple[str, ...]] = {
    "objnav2": ("object", "object"),
    "mixed": ("object", "relational"),
    "relational": ("one", "multi"),
    "four-task": ("object", "one", "object", "multi"),
    "objnav2-large": ("object", "object"),
    "mixed-large": ("object", "relational"),
    "relational-large": ("one", "multi"),
}
#: suites in large homes (``generate_world(scale="large")``; see ``LargeRules``)
LARGE_SUITES = frozenset(s for s in SUITES if s.endswith("-large"))
DEFAULT_ROBOTS = 2
SAME_REGION_M = 5.0
START_CLEARANCE = 0.5
MAX_ATTEMPTS = 200

OBJECT_GOALS = (
    "bed", "sofa", "chair", "toilet", "tv", "plant", "bathtub", "fridge", "oven", "desk", "wardrobe",
    "shelving", "sink", "armchair", "dresser", "mirror", "lamp", "table", "cabinet", "counter", "bench",
    "stool", "washing_machine", "trash_can", "nightstand", "microwave", "fire_extinguisher", "clock",
)  # fmt: skip
#: too small to be a fair relational target (a book is a few centimetres tall)
NOT_TARGETS = frozenset({"book"})

SYNONYMS: dict[str, tuple[str, ...]] = {
    "shelving": ("shelving", "shelf", "bookshelf"),
    "sofa": ("sofa", "couch"),
    "tv": ("tv", "television"),
    "trash_can": ("trash can", "garbage bin", "trash bin"),
    "washing_machine": ("washing machine", "washer"),
    "plant": ("plant", "potted plant"),
    "nightstand": ("nightstand", "bedside table"),
    "painting": ("painting", "picture"),
    "counter": ("counter", "countertop"),
    "computer": ("computer", "monitor"),
    "cabinet": ("cabinet", "cupboard"),
    "fridge": ("fridge", "refrigerator"),
    "bathtub": ("bathtub", "tub"),
    "rug": ("rug", "carpet"),
    "dresser": ("dresser", "chest of drawers"),
    "trash": ("trash can",),
}
PHRASES: dict[str, tuple[str, ...]] = {
    "near": ("near", "close to", "by"),
    "next_to": ("next to", "beside"),
    "under": ("under", "below", "beneath"),
    "on": ("on", "on top of"),
    "above": ("above", "over"),
    "between": ("between",),
}
VERBS = ("find", "go to", "look for", "locate", "navigate to")


@dataclass(frozen=True)
class LargeRules:
    """What a large suite's episodes add to the standard rules (issue 13).

    * ``budget_ticks``: the primitive budget, for houses of 300-800 m2.
    * ``map_size_m``: the shared map's side; an episode whose house does not fit in it
      from the team's start is rejected (the engine's map is centred on the start).
    * ``same_room_supports``: a relational clause is chosen only if a support that makes
      it true stands in the target's room (a "near" through a wall is rare in speech).
    * ``spread_distractors``: some distractor of a relational goal is in another room.
    * ``object_max_instances``: an object goal's category has at most this many
      instances (a chair is everywhere in a large home; a washing machine is not).
    """

    budget_ticks: int = 900
    map_size_m: float = 80.0
    same_room_supports: bool = True
    spread_distractors: bool = True
    object_max_instances: int = 2


LARGE = LargeRules()


class _Reject(Exception):
    """This world cannot host the requested episode; try the next attempt."""


# ----------------------------------------------------------------------------- relations


ClauseKey = tuple[str, tuple[str, ...]]


def clause_holds(world: World, obj: Obj, predicate: str, supports: Sequence[str]) -> bool:
    """Does some choice of distinct support instances (of those categories) make it true?"""
    pools = [[s for s in world.of_category(c) if s.id != obj.id] for c in supports]
    if len(supports) != PREDICATE_ARITY[predicate]:
        raise ValueError(f"{predicate} takes {PREDICATE_ARITY[predicate]} supports")
    if len(pools) == 1:
        return any(holds(predicate, obj.box, (s.box,)) for s in pools[0])
    return any(
        a.id != b.id and holds(predicate, obj.box, (a.box, b.box))
        for a in pools[0]
        for b in pools[1]
    )


def description_holds(world: World, obj: Obj, clauses: Sequence[Clause]) -> bool:
    return all(clause_holds(world, obj, c.predicate, c.supports) for c in clauses)


def relaxed_holds(world: World, obj: Obj, predicate: str, supports: Sequence[str]) -> bool:
    """A looser reading of a clause: close to a support (2.5 m for near, else 1.0 m)."""
    reach = 2.5 if predicate == "near" else 1.0
    return any(
        footprint_gap(obj.box, s.box) <= reach
        for c in supports
        for s in world.of_category(c)
        if s.id != obj.id
    )


def partial_match(world: World, obj: Obj, clauses: Sequence[Clause]) -> bool:
    """Matches part of the description but not all of it (what makes a distractor)."""
    if description_holds(world, obj, clauses):
        return False
    if len(clauses) >= 2 and any(
        clause_holds(world, obj, c.predicate, c.supports) for c in clauses
    ):
        return True
    return any(relaxed_holds(world, obj, c.predicate, c.supports) for c in clauses)


def true_clauses(world: World, obj: Obj, same_room: bool = False) -> list[ClauseKey]:
    """Every (predicate, support categories) clause true of ``obj`` in ``world``.

    ``same_room``: only clauses made true by supports in ``obj``'s own room.
    """
    out: set[ClauseKey] = set()
    near_objs = [
        s
        for s in world.objects
        if s.id != obj.id
        and s.category != obj.category
        and footprint_gap(obj.box, s.box) <= 2.0
        and (not same_room or s.room == obj.room)
    ]
    for s in near_objs:
        for p in ("near", "next_to", "under", "on", "above"):
            if holds(p, obj.box, (s.box,)):
                out.add((p, (s.category,)))
    for a, b in itertools.combinations(near_objs, 2):
        if holds("between", obj.box, (a.box, b.box)):
            out.add(("between", tuple(sorted((a.category, b.category)))))
    return sorted(out)


@dataclass(frozen=True)
class RelGoal:
    target: Obj
    clauses: tuple[Clause, ...]
    distractors: tuple[int, ...]
    kind: str


def _unique_with_distractors(
    world: World, target: Obj, clauses: tuple[Clause, ...]
) -> tuple[int, ...] | None:
    others = [o for o in world.of_category(target.category) if o.id != target.id]
    if any(description_holds(world, o, clauses) for o in others):
        return None
    d = tuple(o.id for o in others if partial_match(world, o, clauses))
    return d or None


def find_relational_goal(
    world: World,
    rng: np.random.Generator,
    kind: str,
    exclude: set[str],
    grid: NavGrid,
    component: int,
    large: LargeRules | None = None,
) -> RelGoal:
    """A target + clauses of ``kind`` ('one' or 'multi') that is unique with a distractor.

    ``large`` adds a large suite's rules (:class:`LargeRules`)."""
    counts: dict[str, int] = {}
    for o in world.objects:
        counts[o.category] = counts.get(o.category, 0) + 1
    cands = [
        o
        for o in world.objects
        if counts[o.category] >= 2 and o.category not in exclude and o.category not in NOT_TARGETS
    ]
    # "near" holds for most pairs in a room; prefer the other predicates most of the time
    passes = (True, False) if rng.random() < 0.7 else (False,)
    for no_near in passes:
        for j in rng.permutation(len(cands)):
            t = cands[int(j)]
            tc = true_clauses(world, t, same_room=large is not None and large.same_room_supports)
            if not tc:
                continue
            options: list[tuple[Clause, ...]] = []
            singles = [c for c in tc if c[0] != "between"]
            betweens = [c for c in tc if c[0] == "between"]
            if kind == "one":
                options = [(Clause(rho="c0", predicate=p, supports=s),) for p, s in singles]
            else:
                options = [
                    (Clause(rho="c0", predicate="between", supports=s),) for _, s in betweens
                ]
                for c1, c2 in itertools.combinations(tc, 2):
                    if set(c1[1]) & set(c2[1]) or (c1[0] == "between" and c2[0] == "between"):
                        continue
                    options.append(
                        (
                            Clause(rho="c0", predicate=c1[0], supports=c1[1]),
                            Clause(rho="c1", predicate=c2[0], supports=c2[1]),
                        )
                    )
            for k in rng.permutation(len(options)):
                clauses = options[int(k)]
                if no_near and any(c.predicate == "near" for c in clauses):
                    continue
                if kind == "multi" and len(clauses) == 1 and rng.random() < 0.5:
                    continue  # prefer two-clause descriptions half the time
                d = _unique_with_distractors(world, t, clauses)
                if d is None:
                    continue
                if large is not None and large.spread_distractors and all(
                    world.obj(i).room == t.room for i in d
                ):
                    continue
                if not len(success_cells(world, grid, [t], component)):
                    break
                # support categories given in a random order (between is symmetric)
                clauses = tuple(
                    Clause(
                        rho=c.rho,
                        predicate=c.predicate,
                        supports=tuple(
                            c.supports[int(i)] for i in rng.permutation(len(c.supports))
                        ),
                    )
                    for c in clauses
                )
                return RelGoal(t, clauses, d, kind)
    raise _Reject(f"no {kind}-support relational goal")


# ----------------------------------------------------------------------------- geometry


def success_cells(world: World, grid: NavGrid, objs: Sequence[Obj], component: int) -> np.ndarray:
    """Flat indices of reachable grid cells that are success viewpoints of any of ``objs``."""
    out: list[np.ndarray] = []
    for o in objs:
        r0, c0 = grid.cell(o.box.xmin - SUCCESS_DIST, o.box.ymin - SUCCESS_DIST)
        r1, c1 = grid.cell(o.box.xmax + SUCCESS_DIST, o.box.ymax + SUCCESS_DIST)
        mr, mc = np.meshgrid(np.arange(r0, r1 + 1), np.arange(c0, c1 + 1), indexing="ij")
        rr, cc = mr.reshape(-1), mc.reshape(-1)
        xs, ys = grid.xs[cc], grid.ys[rr]
        ok = (grid.labels[rr, cc] == component) & (
            footprint_distance(o.box, xs, ys) <= SUCCESS_DIST
        )
        rr, cc, xs, ys = rr[ok], cc[ok], xs[ok], ys[ok]
        vis = visible_from(world, o, xs, ys)
        out.append(rr[vis] * grid.nx + cc[vis])
    return np.unique(np.concatenate(out)) if out else np.zeros(0, np.int64)


def route_length(grid: NavGrid, start: int, regions: Sequence[np.ndarray]) -> float:
    """Shortest route from ``start`` through every region (best order; all permutations)."""
    memo: dict[tuple[int, ...], np.ndarray] = {}

    def field(suffix: tuple[int, ...]) -> np.ndarray:
        if suffix not in memo:
            src = regions[suffix[0]]
            if len(suffix) == 1:
                memo[suffix] = grid.distances(src).reshape(-1)
            else:
                nxt = field(suffix[1:])
                memo[suffix] = grid.distances(src, nxt[src]).reshape(-1)
        return memo[suffix]

    best = math.inf
    for perm in itertools.permutations(range(len(regions))):
        best = min(best, float(field(tuple(perm))[start]))
    return best


def _pick_starts(
    world: World, grid: NavGrid, rng: np.random.Generator, n: int, component: int, avoid: np.ndarray
) -> list[tuple[int, int]]:
    ok = (grid.labels == component) & (grid.clearance >= START_CLEARANCE)
    flat_ok = ok.reshape(-1).copy()
    flat_ok[avoid] = False
    cand = np.nonzero(flat_ok)[0]
    if not len(cand):
        raise _Reject("no start cell")
    first = int(cand[int(rng.integers(len(cand)))])
    starts = [(first // grid.nx, first % grid.nx)]
    x0, y0 = grid.xy(*starts[0])
    room0 = world.room_at(x0, y0)
    allowed = {room0.id} if room0 else set()
    allowed |= {b for a, b in world.adjacent_rooms() if room0 is not None and a == room0.id}
    for _ in range(n - 1):
        pool = []
        for k in cand:
            r, c = int(k) // grid.nx, int(k) % grid.nx
            x, y = grid.xy(r, c)
            rm = world.room_at(x, y)
            if rm is None or rm.id not in allowed:
                continue
            if all(math.hypot(x - grid.xy(*s)[0], y - grid.xy(*s)[1]) >= 0.75 for s in starts):
                pool.append((r, c))
        if not pool:
            raise _Reject("no second start")
        starts.append(pool[int(rng.integers(len(pool)))])
    return starts


# ----------------------------------------------------------------------------- text


def _syn(rng: np.random.Generator, cat: str) -> str:
    opts = SYNONYMS.get(cat, (cat.replace("_", " "),))
    return opts[int(rng.integers(len(opts)))]


def _a(word: str) -> str:
    return ("an " if word[0] in "aeiou" else "a ") + word


def _clause_text(rng: np.random.Generator, c: Clause) -> str:
    ph = PHRASES[c.predicate][int(rng.integers(len(PHRASES[c.predicate])))]
    art = _a if rng.random() < 0.6 else (lambda w: "the " + w)
    if c.predicate == "between":
        return f"between {art(_syn(rng, c.supports[0]))} and {art(_syn(rng, c.supports[1]))}"
    return f"{ph} {art(_syn(rng, c.supports[0]))}"


def relational_text(rng: np.random.Generator, target: str, clauses: Sequence[Clause]) -> str:
    parts = [_clause_text(rng, c) for c in clauses]
    head = f"the {_syn(rng, target)}"
    if len(parts) == 1:
        return f"{head} {parts[0]}"
    joiner = (", and ", " and ")[int(rng.integers(2))]
    lead = (" ", " that is ")[int(rng.integers(2))]
    return head + lead + parts[0] + joiner + joiner.join(parts[1:])


def instruction_text(verb: str, phrases: Sequence[str]) -> str:
    if len(phrases) == 1:
        return f"{verb} {phrases[0]}"
    return f"{verb} " + ", ".join(phrases[:-1]) + f" and {phrases[-1]}"


# ----------------------------------------------------------------------------- episodes


def _build(suite: str, name: str, ep_seed: int, n_robots: int) -> Mission:
    large = LARGE if suite in LARGE_SUITES else None
    world = generate_world(ep_seed, scale="large" if large is not None else "standard")
    rng = rng_for("episode", ep_seed)
    grid = NavGrid(world)
    labels, counts = np.unique(grid.labels[grid.labels >= 0], return_counts=True)
    if not len(labels):
        raise _Reject("no free space")
    component = int(labels[int(np.argmax(counts))])
    used: set[str] = set()
    specs: list[TaskSpec] = []
    phrases: list[str] = []
    gt_tasks: dict[str, Any] = {}
    regions: list[np.ndarray] = []
    verb = VERBS[int(rng.integers(len(VERBS)))]
    present = sorted({o.category for o in world.objects if o.category in OBJECT_GOALS})
    kinds = SUITES[suite]
    for i, kind in enumerate(kinds):
        tid = f"t{i}"
        if kind == "object":
            avail = [
                c
                for c in present
                if c not in used
                and (large is None or len(world.of_category(c)) <= large.object_max_instances)
            ]
            # keep the relational targets' categories free for them
            for j in rng.permutation(len(avail)):
                cat = avail[int(j)]
                inst = world.of_category(cat)
                cells = success_cells(world, grid, inst, component)
                if len(cells):
                    break
            else:
                raise _Reject("no reachable object goal")
            used.add(cat)
            ph = _a(_syn(rng, cat))
            phrases.append(ph)
            specs.append(TaskSpec(id=tid, text=f"{verb} {ph}", target=cat))
            gt_tasks[tid] = {
                "instances": [o.id for o in inst],
                "category": cat,
                "relational": False,
                "support_kind": "none",
                "distractors": [],
            }
        else:
            rk = kind if kind in ("one", "multi") else ("one" if rng.random() < 0.5 else "multi")
            goal = find_relational_goal(world, rng, rk, used, grid, component, large)
            cat = goal.target.category
            used.add(cat)
            cells = success_cells(world, grid, [goal.target], component)
            ph = relational_text(rng, cat, goal.clauses)
            phrases.append(ph)
            specs.append(TaskSpec(id=tid, text=ph, target=cat, clauses=goal.clauses))
            gt_tasks[tid] = {
                "instances": [goal.target.id], "category": cat, "relational": True, "support_kind": rk,
                "distractors": list(goal.distractors),
            }  # fmt: skip
        regions.append(cells)
        gt_tasks[tid]["success_viewpoints"] = [
            [
                round(grid.xy(int(k) // grid.nx, int(k) % grid.nx)[0], 3),
                round(grid.xy(int(k) // grid.nx, int(k) % grid.nx)[1], 3),
            ]
            for k in cells
        ]
    avoid = np.unique(np.concatenate(regions))
    starts = _pick_starts(world, grid, rng, n_robots, component, avoid)
    start_flat = [r * grid.nx + c for r, c in starts]
    L = route_length(grid, start_flat[0], regions)
    if not math.isfinite(L):
        raise _Reject("unreachable")
    if len(regions) >= 2:
        dA = grid.distances(regions[0]).reshape(-1)
        region_distance = float(dA[regions[1]].min())
    else:
        region_distance = 0.0
    robots = []
    for i, (r, c) in enumerate(starts):
        x, y = grid.xy(r, c)
        yaw = round(float(rng.uniform(-math.pi, math.pi)), 3)
        robots.append(RobotSpec(id=f"r{i}", start=Pose(x=round(x, 3), y=round(y, 3), yaw=yaw)))
    extra: dict[str, Any] = {}
    if large is not None:
        cx = sum(rb.start.x for rb in robots) / len(robots)
        cy = sum(rb.start.y for rb in robots) / len(robots)
        half = large.map_size_m / 2 - 1.0
        if max(cx, world.width - cx, cy, world.depth - cy) > half:
            raise _Reject("house does not fit the shared map from the start")
        extra = {"budget_ticks": large.budget_ticks, "map": MapSpec(size_m=large.map_size_m)}
    gt = {
        "tasks": gt_tasks,
        "region": "same" if region_distance < SAME_REGION_M else "cross",
        "region_distance": round(region_distance, 4),
        "L": round(L, 4),
    }
    return Mission(
        name=name,
        seed=ep_seed,
        backend="sim",
        instruction=instruction_text(verb, phrases),
        tasks=tuple(specs),
        robots=tuple(robots),
        world=world.to_dict(),
        ground_truth=gt,
        suite=suite,
        **({"budget_ticks": 600} | extra),
    )


def generate_episode(suite: str, index: int, seed: int, n_robots: int | None = None) -> Mission:
    """Episode ``index`` of ``suite`` for ``seed`` (deterministic; rejected worlds are skipped)."""
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; expected one of {sorted(SUITES)}")
    n = DEFAULT_ROBOTS if n_robots is None else int(n_robots)
    if not 1 <= n <= 4:
        raise ValueError(f"n_robots must be 1..4, got {n}")
    name = f"{suite}-{index:04d}"
    for attempt in range(MAX_ATTEMPTS):
        ep_seed = stable_seed("episode", suite, int(index), int(seed), attempt) % (2**31)
        try:
            return _build(suite, name, ep_seed, n)
        except _Reject:
            continue
    raise RuntimeError(f"{name}: no valid episode in {MAX_ATTEMPTS} worlds")  # pragma: no cover


def generate_suite(suite: str, n: int, seed: int, n_robots: int | None = None) -> list[Mission]:
    return [generate_episode(suite, i, seed, n_robots) for i in range(n)]
