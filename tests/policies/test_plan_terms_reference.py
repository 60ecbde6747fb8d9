"""Eq. 3's terms computed in batches equal their one-at-a-time definitions, float for float.

The shortlist stage computes the visibility of every rollout pose, the rollouts of every
candidate path, the directional prior of every goal and the reuse of every path in one
pass each (issue 12: the planning tail). Each batch must give exactly what the plain
definition gives, written here as a loop: a decision that depends on a last bit of a
float would otherwise differ from the recorded one (strict replay, golden logs).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.events.base import Pose
from engine.events.types import TaskSpec
from engine.policies.config import PolicyConfig, ShortlistConfig
from engine.policies.field import _COSINES, cosine
from engine.policies.frontiers import Frontier
from engine.policies.planning import flat_to_cells, path_waypoints, traversable, wrap_angle
from engine.policies.rollouts import rollouts_of
from engine.policies.shortlists import build_context, directional_prior, directional_priors
from engine.policies.visibility import vis_grid, visibility
from engine.reducers.state import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    MissionState,
    OccupancyMap,
    RobotState,
    TaskState,
    frozen_array,
)

RES = 0.05


def random_map(seed: int, h: int = 48, w: int = 56) -> OccupancyMap:
    rng = np.random.default_rng(seed)
    g = rng.choice(np.array([UNKNOWN, FREE, FREE, FREE, OCCUPIED], dtype=np.int8), size=(h, w))
    g[: h // 3, : w // 3] = UNKNOWN  # a corner nobody saw
    seen = rng.integers(0, 4, size=(h, w), dtype=np.uint8)
    return OccupancyMap(-0.3, 0.2, RES, frozen_array(g), frozen_array(seen))


# ------------------------------------------------------------------ the coarse grid


def reference_vis_grid(occ: OccupancyMap, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """Per coarse cell: whether any of its map cells is occupied, and how many are unknown
    (a cell off the grid counts as unknown: the map is unknown beyond its edge)."""
    h, w = occ.shape
    hc, wc = -(-h // factor), -(-w // factor)
    blocked = np.zeros((hc, wc), dtype=bool)
    weight = np.zeros((hc, wc), dtype=np.int64)
    for i in range(hc):
        for j in range(wc):
            block = occ.grid[i * factor : (i + 1) * factor, j * factor : (j + 1) * factor]
            blocked[i, j] = bool((block == OCCUPIED).any())
            weight[i, j] = int((block == UNKNOWN).sum())
    return blocked, weight


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), factor=st.integers(1, 3), h=st.integers(5, 40), w=st.integers(5, 40))
def test_the_coarse_grid_is_the_block_reduction_of_the_map(seed: int, factor: int, h: int, w: int) -> None:
    occ = random_map(seed, h, w)
    vis = vis_grid(occ, factor)
    blocked, weight = reference_vis_grid(occ, factor)
    assert np.array_equal(vis.blocked, blocked)
    assert np.array_equal(vis.weight, weight)


# ------------------------------------------------------------------ Vis(xi)


def reference_visible(occ: OccupancyMap, factor: int, pose: tuple[float, float, float], hfov_deg: float, range_m: float) -> set[int]:
    """``Vis(xi) ∩ X_unk`` by walking each ray: samples one coarse cell apart, a ray stops at
    (and sees) its first blocking cell, and stops unseen at the grid's edge."""
    vis = vis_grid(occ, factor)
    hc, wc = vis.blocked.shape
    steps = max(1, int(math.ceil(range_m / vis.resolution)))
    hfov = math.radians(hfov_deg)
    n_rays = max(2, int(math.ceil(hfov * steps)) + 1)
    ang = pose[2] + np.linspace(-hfov / 2.0, hfov / 2.0, n_rays)
    # the sample positions with numpy's sin/cos and the same operations as the batch
    t = np.arange(1, steps + 1, dtype=np.float64)
    rows = np.floor((pose[1] - vis.origin_y) / vis.resolution + np.sin(ang)[:, None] * t).astype(int)
    cols = np.floor((pose[0] - vis.origin_x) / vis.resolution + np.cos(ang)[:, None] * t).astype(int)
    seen: set[int] = set()
    for k in range(n_rays):
        for s in range(steps):
            r, c = int(rows[k, s]), int(cols[k, s])
            if not (0 <= r < hc and 0 <= c < wc):
                break
            if vis.weight[r, c] > 0:
                seen.add(r * wc + c)
            if vis.blocked[r, c]:
                break
    return seen


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), factor=st.integers(1, 2), n=st.integers(1, 6), range_m=st.sampled_from([0.4, 1.0, 2.5]))
def test_visibility_of_many_poses_is_each_pose_ray_by_ray(seed: int, factor: int, n: int, range_m: float) -> None:
    occ = random_map(seed)
    rng = np.random.default_rng(seed + 1)
    h, w = occ.shape
    # poses inside the grid, near its edges too, facing anywhere
    poses = np.stack([occ.origin_x + rng.uniform(0, w * RES, n), occ.origin_y + rng.uniform(0, h * RES, n), rng.uniform(-math.pi, math.pi, n)], axis=1)
    vs = visibility(vis_grid(occ, factor), poses, 79.0, range_m)
    assert np.all(np.diff(vs.universe) > 0)
    weight = vis_grid(occ, factor).weight.reshape(-1)
    assert np.array_equal(vs.weight, weight[vs.universe].astype(np.float64))
    for i in range(n):
        assert set(vs.cells(vs.member[i]).tolist()) == reference_visible(occ, factor, tuple(poses[i]), 79.0, range_m)
    # the universe is what some pose sees, nothing more
    assert set(vs.universe.tolist()) == set().union(*(reference_visible(occ, factor, tuple(p), 79.0, range_m) for p in poses))


# ------------------------------------------------------------------ Gamma_i(f)


def reference_rollout(occ: OccupancyMap, flat: np.ndarray, f: Frontier, cfg: ShortlistConfig) -> list[tuple[float, float, float]]:
    """``Gamma_i(f)`` of one path, one sample at a time: the poses at ``rollout_samples`` arc
    positions along its last ``rollout_len_m``, heading from 0.3 m of arc before each."""
    w = occ.shape[1]
    xy = np.stack([occ.origin_x + (flat % w + 0.5) * occ.resolution, occ.origin_y + (flat // w + 0.5) * occ.resolution], axis=1)
    if xy.shape[0] < 2:
        return [(f.xy[0], f.xy[1], math.atan2(f.normal[1], f.normal[0]))]
    cum = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1])))))
    total = float(cum[-1])
    ns = cfg.rollout_samples
    pts = xy.tolist()
    out = []
    for k in range(1, ns + 1):
        s = max(0.0, total - cfg.rollout_len_m * (1.0 - k / ns))
        i = min(int(np.searchsorted(cum, s - 1e-9)), xy.shape[0] - 1)
        j = max(0, int(np.searchsorted(cum, s - 0.3 - 1e-9)))
        j = min(j, i - 1) if i > 0 else 0
        dx, dy = pts[i][0] - pts[j][0], pts[i][1] - pts[j][1]
        yaw = math.atan2(dy, dx) if (dx or dy) else math.atan2(f.normal[1], f.normal[0])
        out.append((pts[i][0], pts[i][1], yaw))
    return out


def a_frontier(rng: np.random.Generator) -> Frontier:
    a = float(rng.uniform(-math.pi, math.pi))
    return Frontier(0, (3, 4), (float(rng.uniform(0, 2)), float(rng.uniform(0, 2))), 5, (math.cos(a), math.sin(a)))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 8))
def test_rollouts_of_many_paths_are_each_path_alone(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    occ = random_map(seed)
    w = occ.shape[1]
    cfg = ShortlistConfig(rollout_samples=int(rng.integers(1, 5)), rollout_len_m=float(rng.uniform(0.1, 2.0)))
    paths, goals = [], []
    for _ in range(n):
        # walks of 1..60 cells (single cells, standing still, doubling back, diagonals)
        k = int(rng.integers(1, 60))
        steps = rng.integers(-1, 2, size=(k, 2))
        cells = np.cumsum(steps, axis=0) + np.array([20, 25])
        paths.append((cells[:, 0] * w + cells[:, 1]).astype(np.int64))
        goals.append(a_frontier(rng))
    got = rollouts_of(occ, paths, goals, cfg)
    assert got == [reference_rollout(occ, p, f, cfg) for p, f in zip(paths, goals, strict=True)]


# ------------------------------------------------------------------ D^tau_i(f)


def reference_prior(node: tuple[float, float, dict[int, tuple[int, ...]]], a: dict[int, float], f: Frontier, sigma_deg: float) -> float:
    """``max_j [a_j]_+ exp(-(theta_f - yaw)^2 / 2 sigma^2)`` over every sector of every instance."""
    x, y, sectors = node
    if math.hypot(f.xy[0] - x, f.xy[1] - y) < 1e-9:
        return 0.0
    theta = math.atan2(f.xy[1] - y, f.xy[0] - x)
    sig = math.radians(sigma_deg)
    terms = []
    for j, yaws in sectors.items():
        for yaw in yaws:
            d = wrap_angle(theta - math.radians(yaw))
            # d * d, not d ** 2: pow() may round the square the other way in the last bit
            terms.append(max(0.0, a.get(j, 0.0)) * math.exp(-(d * d) / (2.0 * sig * sig)))
    return max([0.0, *terms])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_directional_priors_of_many_goals_are_the_definition(seed: int) -> None:
    rng = np.random.default_rng(seed)
    sectors = {int(j): tuple(int(y) for y in rng.choice(np.arange(-180, 180, 30), size=int(rng.integers(0, 4)), replace=False)) for j in rng.choice(20, size=int(rng.integers(0, 6)), replace=False)}
    a = {j: float(rng.uniform(-1, 1)) for j in sectors if rng.random() < 0.8}
    node = (float(rng.uniform(0, 2)), float(rng.uniform(0, 2)), sectors)
    goals = [a_frontier(rng) for _ in range(6)] + [Frontier(0, (0, 0), (node[0], node[1]), 3, (1.0, 0.0))]
    sigma = float(rng.uniform(5, 60))
    got = directional_priors(node, a, goals, sigma)
    assert got == [reference_prior(node, a, f, sigma) for f in goals]
    assert [directional_prior(node, a, f, sigma) for f in goals] == got
    assert directional_priors(None, a, goals, sigma) == [0.0] * len(goals)


# ------------------------------------------------------------------ R_i(f) in a real context


def test_every_candidates_reuse_is_the_share_of_its_path_a_teammate_saw() -> None:
    g = np.full((80, 80), UNKNOWN, dtype=np.int8)
    g[5:75, 5:45] = FREE
    g[30:32, 5:30] = OCCUPIED
    seen = np.zeros(g.shape, np.uint8)
    seen[:40][g[:40] != UNKNOWN] = 1  # robot 0 saw the upper half ...
    seen[40:][g[40:] != UNKNOWN] = 2  # ... and robot 1 the lower half
    occ = OccupancyMap(0.0, 0.0, 0.075, frozen_array(g), frozen_array(seen))
    robots = (RobotState("r0", 0, Pose(x=1.5, y=1.5, yaw=0.0)), RobotState("r1", 1, Pose(x=2.5, y=4.5, yaw=1.0)))
    state = MissionState(occupancy=occ, robots=robots, tasks=(TaskState(TaskSpec(id="t0", text="find the bed", target="bed")),))
    ctx = build_context(state, PolicyConfig(), ["r0", "r1"])
    assert ctx is not None
    flat = occ.seen_by.reshape(-1)
    checked = 0
    for robot in robots:
        team = 0xFF ^ (1 << robot.index)
        for c in ctx.feasible[robot.id]:
            assert c.R == float(np.mean((flat[c.path] & team) != 0))
            checked += 1
    assert checked >= 4
    # some paths cross into the teammate's half
    assert any(0.0 < c.R < 1.0 for r in robots for c in ctx.feasible[r.id])


# ------------------------------------------------------------------ remembered values


def test_a_cosine_is_remembered_only_for_read_only_vectors() -> None:
    a = frozen_array(np.array([1.0, 2.0, 2.0]))
    b = frozen_array(np.array([2.0, 1.0, 2.0]))
    expected = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    assert cosine(a, b) == expected
    assert _COSINES[(id(a), id(b))][2] == expected and cosine(a, b) == expected
    w = np.array([1.0, 0.0, 0.0])
    assert cosine(w, b) == 2.0 / 3.0
    w[:] = (0.0, 1.0, 0.0)  # a writable vector may change: never remembered
    assert cosine(w, b) == 1.0 / 3.0
    assert (id(w), id(b)) not in _COSINES


def test_the_known_box_of_a_writable_grid_follows_its_changes() -> None:
    g = np.full((10, 12), UNKNOWN, dtype=np.int8)
    g[2:4, 3:5] = FREE
    occ = OccupancyMap(0.0, 0.0, RES, g, np.zeros(g.shape, np.uint8))
    assert occ.known_bounds(margin=1) == (1, 5, 2, 6)
    g[8, 10] = OCCUPIED
    assert occ.known_bounds(margin=0) == (2, 9, 3, 11)
    frozen = OccupancyMap(0.0, 0.0, RES, frozen_array(g.copy()), np.zeros(g.shape, np.uint8))
    assert frozen.known_bounds(margin=5) == (0, 10, 0, 12)
    assert OccupancyMap(0.0, 0.0, RES, frozen_array(np.full((4, 4), UNKNOWN, np.int8)), np.zeros((4, 4), np.uint8)).known_bounds() == (0, 4, 0, 4)
    assert traversable(frozen, 0.0).sum() == 4


# ------------------------------------------------------------------ the top-K


def open_room_state(seed: int) -> MissionState:
    """An 11 m hall seen from inside, with furniture: a dozen frontiers, four robots."""
    rng = np.random.default_rng(seed)
    g = np.full((260, 260), UNKNOWN, dtype=np.int8)
    g[20:240, 20:240] = FREE
    for _ in range(30):
        r, c = (int(v) for v in rng.integers(25, 230, size=2))
        g[r : r + int(rng.integers(2, 10)), c : c + int(rng.integers(2, 10))] = OCCUPIED
    seen = np.where(g != UNKNOWN, 1, 0).astype(np.uint8)
    occ = OccupancyMap(0.0, 0.0, RES, frozen_array(g), frozen_array(seen))
    starts = [(5.0, 5.0), (7.5, 5.2), (5.2, 7.6), (7.4, 7.4)]
    robots = tuple(RobotState(f"r{i}", i, Pose(x=x, y=y, yaw=float(rng.uniform(-3, 3)))) for i, (x, y) in enumerate(starts))
    return MissionState(occupancy=occ, robots=robots, tasks=(TaskState(TaskSpec(id="t0", text="find the bed", target="bed")),))


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_each_shortlist_is_the_top_k_by_P_of_every_feasible_candidate(seed: int) -> None:
    """Candidates are finished lazily and string-pulled in batches; the shortlist is still
    the K best of all by ``(-P, id)``, each with the waypoints its path pulls to alone."""
    state = open_room_state(seed)
    cfg = PolicyConfig()
    ctx = build_context(state, cfg, [r.id for r in state.robots])
    assert ctx is not None and ctx.frontiers
    occ = state.occupancy
    assert occ is not None
    lazy = 0
    for r in state.robots:
        feasible = ctx.feasible[r.id]
        lazy += sum(not c.finished for c in feasible)
        ranked = sorted(feasible, key=lambda c: (-c.P, c.frontier.id))
        assert ctx.shortlists[r.id] == tuple(ranked[: cfg.shortlist.K])
        for c in feasible:
            assert c.waypoints == path_waypoints(occ, ctx.trav, flat_to_cells(c.path, occ.shape[1]))
    assert sum(len(ctx.feasible[r.id]) for r in state.robots) > 4 * cfg.shortlist.K
