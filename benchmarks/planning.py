"""Per-tick exploration planning latency (``plan_exploration``, no model calls).

A synthetic 20 x 20 m indoor map at 0.075 m: a 3 x 3 grid of rooms with doorways and
furniture blocks, explored geodesically up to ``EXPLORED_M`` from the robots' start area
(so frontiers lie on a realistic boundary), robots at free cells inside the explored
area. For 1, 2, 4 and 8 robots, time ``plan_exploration`` over several maps and ticks;
print p50/p99 in ms. For teams of at most 4 robots, also report the optimality gap of
the bounded (beam, ``joint.beam_width``) search against exhaustive search on the same
joint problems (``allocation.optimality_gap``: ``Q_exact - Q_beam >= 0``). JSON last.

    .venv/bin/python benchmarks/planning.py [--reps N] [--strategy corelnav]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.events.base import Pose  # noqa: E402
from engine.events.types import TaskSpec  # noqa: E402
from engine.policies.allocation import optimality_gap, problem_for  # noqa: E402
from engine.policies.config import ExplorationConfig, PolicyConfig  # noqa: E402
from engine.policies.exploration import plan_exploration, planning_robots, previous_candidates  # noqa: E402
from engine.policies.planning import distance_field, traversable  # noqa: E402
from engine.policies.shortlists import build_context  # noqa: E402
from engine.reducers.state import (  # noqa: E402
    FREE,
    OCCUPIED,
    UNKNOWN,
    MissionState,
    OccupancyMap,
    RobotState,
    TaskState,
    frozen_array,
)

SIZE_M = 20.0
RES = 0.075
EXPLORED_M = 11.0


def world(seed: int) -> np.ndarray:
    """Ground-truth grid (0 free / 1 occupied): 3 x 3 rooms, doorways, furniture."""
    rng = np.random.default_rng(seed)
    n = int(math.ceil(SIZE_M / RES))
    g = np.zeros((n, n), dtype=np.int8)
    wall = 2
    g[:wall, :] = g[-wall:, :] = g[:, :wall] = g[:, -wall:] = OCCUPIED
    cuts = [n // 3, 2 * n // 3]
    door = int(1.0 / RES)
    for c in cuts:
        g[c : c + wall, :] = OCCUPIED
        g[:, c : c + wall] = OCCUPIED
    edges = [0, *cuts, n]
    for c in cuts:
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            mid = int(rng.integers(a + door + 4, b - door - 4))
            g[c : c + wall, mid : mid + door] = FREE
            mid = int(rng.integers(a + door + 4, b - door - 4))
            g[mid : mid + door, c : c + wall] = FREE
    for _ in range(18):
        h, w = int(rng.integers(6, 18)), int(rng.integers(6, 18))
        r, c = int(rng.integers(10, n - 30)), int(rng.integers(10, n - 30))
        g[r : r + h, c : c + w] = OCCUPIED
    return g


def explored_state(seed: int, n_robots: int) -> MissionState:
    """A state whose map knows the truth within ``EXPLORED_M`` (geodesic) of the start."""
    truth = world(seed)
    n = truth.shape[0]
    full = OccupancyMap(0.0, 0.0, RES, frozen_array(truth.copy()), frozen_array(np.zeros_like(truth, dtype=np.uint8)))
    trav = traversable(full, 0.2)
    start = (n // 6, n // 6)
    rr, cc = np.nonzero(trav)
    i = int(np.argmin((rr - start[0]) ** 2 + (cc - start[1]) ** 2))
    dist, _ = distance_field(trav, (int(rr[i]), int(cc[i])), RES)
    known_free = (truth == FREE) & (dist <= EXPLORED_M)
    from scipy import ndimage

    near = ndimage.binary_dilation(known_free, iterations=4)
    grid = np.full(truth.shape, UNKNOWN, dtype=np.int8)
    grid[near & (truth == OCCUPIED)] = OCCUPIED
    grid[known_free] = FREE
    rng = np.random.default_rng(seed + 1)
    seen = np.zeros(truth.shape, dtype=np.uint8)
    seen[grid != UNKNOWN] = rng.integers(1, 4, size=int((grid != UNKNOWN).sum())).astype(np.uint8)
    occ = OccupancyMap(0.0, 0.0, RES, frozen_array(grid), frozen_array(seen))
    cand = np.flatnonzero(((dist <= EXPLORED_M * 0.6) & np.isfinite(dist)).reshape(-1))
    picks = rng.choice(cand, size=n_robots, replace=False)
    robots = tuple(
        RobotState(id=f"r{k}", index=k, pose=Pose(x=(int(p) % n + 0.5) * RES, y=(int(p) // n + 0.5) * RES, yaw=float(rng.uniform(-math.pi, math.pi))))
        for k, p in enumerate(sorted(picks.tolist()))
    )
    tasks = (TaskState(TaskSpec(id="t0", text="find the bed near the lamp", target="bed")),)
    return MissionState(tick=1, seed=seed, robots=robots, occupancy=occ, tasks=tasks)


def bench(n_robots: int, reps: int, strategy: str) -> dict[str, float]:
    cfg = PolicyConfig(exploration=ExplorationConfig(strategy=strategy))
    times = []
    for seed in range(reps):
        state = explored_state(seed, n_robots)
        ids = [r.id for r in state.robots]
        plan_exploration(state, cfg, ids)  # warm caches
        for _ in range(3):
            t0 = time.perf_counter()
            plan_exploration(state, cfg, ids)
            times.append((time.perf_counter() - t0) * 1000.0)
    times.sort()
    p99 = times[min(len(times) - 1, int(math.ceil(0.99 * len(times))) - 1)]
    return {"p50_ms": round(statistics.median(times), 2), "p99_ms": round(p99, 2), "n": len(times)}


def gaps(n_robots: int, reps: int) -> dict[str, float]:
    """Beam vs exhaustive ``Q`` on the joint problems ``joint_plan`` would solve."""
    cfg = PolicyConfig()
    out = []
    for seed in range(reps):
        state = explored_state(seed, n_robots)
        ids = planning_robots(state, cfg, [r.id for r in state.robots])
        ctx = build_context(state, cfg, ids)
        if ctx is None or not ctx.frontiers:
            continue
        prob = problem_for(ctx, cfg, previous_candidates(state, ctx, cfg.joint.prev_match_m))
        robots = [r for r in ids if prob.options.get(r)]
        g = optimality_gap(prob, robots, cfg.joint.beam_width)
        if math.isfinite(g["gap"]):
            out.append((g["gap"], g["exact"], prob.tuples_count(robots)))
    if not out:
        return {"n": 0}
    return {
        "n": len(out),
        "beam_width": cfg.joint.beam_width,
        "tuples_max": max(t for _, _, t in out),
        "gap_mean": round(statistics.fmean(g for g, _, _ in out), 6),
        "gap_max": round(max(g for g, _, _ in out), 6),
        "rel_gap_max": round(max(g / abs(q) if q else 0.0 for g, q, _ in out), 6),
        "suboptimal": sum(1 for g, _, _ in out if g > 1e-9),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=8)
    ap.add_argument("--strategy", default="corelnav")
    args = ap.parse_args()
    out = {}
    gap = {}
    for k in (1, 2, 4, 8):
        out[str(k)] = bench(k, args.reps, args.strategy)
        print(f"{k} robots: {out[str(k)]}", file=sys.stderr)
        if k <= 4:
            gap[str(k)] = gaps(k, args.reps)
            print(f"{k} robots: beam vs exhaustive {gap[str(k)]}", file=sys.stderr)
    print(json.dumps({"benchmark": "planning", "strategy": args.strategy, "robots": out, "optimality_gap": gap}))


if __name__ == "__main__":
    main()
