"""Joint team assignment ``Q_A`` (Eq. 4), hysteresis, subset fallback and the baselines.

Eq. 4, for active robots ``A`` and a valid tuple ``f_A = (f_i)``::

    G_union = |U_i U_i(f_i)| + eta |U_i V^end_i(f_i)|          (shared cells counted once)
    Q_A = w_u Ḡ_union + w_o <O>̄ + w_b <B> + w_s <d_geo>̄ - w_a Ā_Σ - w_h <R>̄ - w_c <C>

``<X>`` is the robot-wise mean of ``O^{tau_i}``, ``B^{tau_i}``, ``R_i``; pairwise means of
``d_geo`` and ``C`` divide by ``max(1, |A| choose 2)`` (zero for a singleton).

Scales (``JointConfig.scale_*``) are chosen so that a good tuple scores ``Q`` of about
3-10 and the hysteresis threshold ``Delta_h = 2`` means "clearly better": one 5 m / 79°
view covers ~3000 map cells (0.075 m), a rollout's ``G_i`` on a partially explored map
is typically 2000-7000, so ``scale_gain_cells = 3000`` gives a good frontier ``Ḡ`` of
~1-2.5 per robot and a 2-4 robot tuple ``Q`` of ~3-8;
``A_Σ`` is divided by 120 (two robots' typical 60 primitives); ``d_geo`` by
``scale_sep_m`` (8 m) and saturates at ``sep_cap_m`` (the bounded Dijkstra's limit).

* ``d_geo(f_i, f_k)``: geodesic distance on a 3x coarsened traversability graph
  (bounded by ``sep_cap_m``); Euclidean (capped) between disconnected components.
* ``C_ik``: corridor conflict, the shared fraction of the two paths' corridor cells
  (``conflict_cell_m`` buckets): ``|B_i ∩ B_k| / min(|B_i|, |B_k|)``.
* Valid tuples: different frontier segments, goals at least ``min_separation_m`` apart.
* Search: exhaustive when the number of tuples is at most ``exact_max_tuples``; else a
  beam search (robots in order, ``beam_width`` partial tuples ranked by their own Q).
  ``optimality_gap`` reports the beam's gap against the exhaustive optimum.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from engine.policies.config import JointConfig, PolicyConfig
from engine.policies.planning import build_graph, fields_from
from engine.policies.shortlists import Candidate, FrontierContext

#: coarsening of the traversability grid for d_geo
DGEO_FACTOR = 3


@dataclass(frozen=True)
class Solution:
    """A scored joint assignment: robots and their candidate indices into ``JointProblem.cands``."""

    robots: tuple[str, ...]
    picks: tuple[int, ...]
    q: float


def _bitsets(sets: list[np.ndarray], weight: np.ndarray) -> np.ndarray:
    """Rows of packed uint64 bits, one bit per map cell: coarse cell ``u`` owns ``weight[u]`` bits."""
    universe = np.unique(np.concatenate(sets)) if sets else np.zeros(0, dtype=np.int64)
    w = weight.reshape(-1)[universe].astype(np.int64)
    start = np.concatenate(([0], np.cumsum(w)))
    n_bits = int(start[-1])
    n_words = max(1, (n_bits + 63) // 64)
    out = np.zeros((len(sets), n_words * 64), dtype=bool)
    for i, s in enumerate(sets):
        if s.size == 0:
            continue
        pos = np.searchsorted(universe, s)
        lens = w[pos]
        base = np.repeat(start[pos], lens)
        offs = np.arange(int(lens.sum())) - np.repeat(np.cumsum(lens) - lens, lens)
        out[i, base + offs] = True
    return np.packbits(out, axis=1, bitorder="little").view(np.uint64)


def _popcount(words: np.ndarray) -> np.ndarray:
    return np.bitwise_count(words).sum(axis=-1).astype(np.float64)


class JointProblem:
    """Precomputed per-candidate terms and pairwise matrices for Eq. 4 over a candidate pool.

    ``options[r]`` lists the pool indices robot ``r`` may pick (its shortlist); extra pool
    entries (e.g. a previous goal's candidate) can be scored with ``score``.
    """

    def __init__(self, ctx: FrontierContext, cfg: JointConfig, pool: Mapping[str, Sequence[Candidate]], options: Mapping[str, Sequence[int]] | None = None) -> None:
        self.cfg = cfg
        self.eta = ctx.eta
        self.robots = tuple(sorted(pool))
        self.cands: list[Candidate] = [c for r in self.robots for c in pool[r]]
        offsets = np.cumsum([0, *(len(pool[r]) for r in self.robots)])
        self.options: dict[str, tuple[int, ...]] = {}
        for i, r in enumerate(self.robots):
            own = list(range(int(offsets[i]), int(offsets[i + 1])))
            self.options[r] = tuple(own if options is None else [own[k] for k in options[r]])
        n = len(self.cands)
        self.O = np.array([c.O for c in self.cands])
        self.B = np.array([c.B for c in self.cands])
        self.R = np.array([c.R for c in self.cands])
        self.A = np.array([float(c.A) for c in self.cands])
        self.ubits = _bitsets([c.unk for c in self.cands], ctx.vis.weight)
        self.ebits = _bitsets([c.end for c in self.cands], ctx.vis.weight)
        xy = np.array([c.frontier.xy for c in self.cands]).reshape(n, 2)
        fid = np.array([c.frontier.id for c in self.cands])
        eu = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        self.valid = (fid[:, None] != fid[None, :]) & (eu >= cfg.min_separation_m - 1e-9)
        self.dgeo = _dgeo(ctx, self.cands, cfg.sep_cap_m, eu)
        self.conflict = _conflicts(ctx, self.cands, cfg.conflict_cell_m)

    def index_of(self, cand: Candidate) -> int:
        """Pool index of ``cand`` (by identity); -1 when absent."""
        for i, c in enumerate(self.cands):
            if c is cand:
                return i
        return -1

    def tuples_count(self, robots: Sequence[str]) -> int:
        return int(np.prod([len(self.options[r]) for r in robots])) if robots else 0

    def score(self, picks: np.ndarray) -> np.ndarray:
        """``Q_A`` (Eq. 4) of each row of ``picks`` (T, m) of pool indices (validity not checked)."""
        cfg = self.cfg
        picks = np.asarray(picks, dtype=np.int64).reshape(picks.shape[0], -1)
        m = picks.shape[1]
        g_u = _popcount(np.bitwise_or.reduce(self.ubits[picks], axis=1))
        g_e = _popcount(np.bitwise_or.reduce(self.ebits[picks], axis=1))
        g = g_u + self.eta * g_e
        pairs = list(itertools.combinations(range(m), 2))
        denom = max(1, len(pairs))
        dsum = np.zeros(picks.shape[0])
        csum = np.zeros(picks.shape[0])
        for a, b in pairs:
            dsum += self.dgeo[picks[:, a], picks[:, b]]
            csum += self.conflict[picks[:, a], picks[:, b]]
        q = (
            cfg.w_u * g / cfg.scale_gain_cells
            + cfg.w_o * self.O[picks].mean(axis=1) / cfg.scale_o
            + cfg.w_b * self.B[picks].mean(axis=1)
            + cfg.w_s * (dsum / denom) / cfg.scale_sep_m
            - cfg.w_a * self.A[picks].sum(axis=1) / cfg.scale_actions
            - cfg.w_h * self.R[picks].mean(axis=1) / cfg.scale_reuse
            - cfg.w_c * (csum / denom)
        )
        return np.asarray(q)

    def terms(self, picks: Sequence[int]) -> dict[str, float]:
        """Every Eq. 4 term of one tuple (for tests and the log)."""
        p = np.asarray(picks, dtype=np.int64).reshape(1, -1)
        pairs = list(itertools.combinations(range(p.shape[1]), 2))
        denom = max(1, len(pairs))
        return {
            "G_union": float(_popcount(np.bitwise_or.reduce(self.ubits[p], axis=1))[0] + self.eta * _popcount(np.bitwise_or.reduce(self.ebits[p], axis=1))[0]),
            "O": float(self.O[p].mean()),
            "B": float(self.B[p].mean()),
            "d_geo": float(sum(self.dgeo[p[0, a], p[0, b]] for a, b in pairs) / denom),
            "A_sum": float(self.A[p].sum()),
            "R": float(self.R[p].mean()),
            "C": float(sum(self.conflict[p[0, a], p[0, b]] for a, b in pairs) / denom),
            "Q": float(self.score(p)[0]),
        }

    def is_valid(self, picks: np.ndarray) -> np.ndarray:
        """Rows of ``picks`` whose every pair is valid (distinct segments, separated)."""
        picks = np.asarray(picks, dtype=np.int64)
        ok = np.ones(picks.shape[0], dtype=bool)
        for a, b in itertools.combinations(range(picks.shape[1]), 2):
            ok &= self.valid[picks[:, a], picks[:, b]]
        return ok

    # ------------------------------------------------------------------ search

    def exhaustive(self, robots: Sequence[str]) -> Solution | None:
        """The best valid tuple over ``robots`` by enumeration (ties: lexicographic picks)."""
        if not robots or any(not self.options[r] for r in robots):
            return None
        grids = np.meshgrid(*[np.array(self.options[r]) for r in robots], indexing="ij")
        picks = np.stack([g.reshape(-1) for g in grids], axis=1)
        picks = picks[self.is_valid(picks)]
        if picks.shape[0] == 0:
            return None
        q = self.score(picks)
        i = int(np.argmax(q))  # first maximum = lexicographically smallest picks
        return Solution(tuple(robots), tuple(int(x) for x in picks[i]), float(q[i]))

    def beam(self, robots: Sequence[str], width: int) -> Solution | None:
        """Beam search: extend partial tuples robot by robot, keep the ``width`` best by Q."""
        if not robots or any(not self.options[r] for r in robots):
            return None
        beam = np.zeros((1, 0), dtype=np.int64)
        for r in robots:
            opts = np.array(self.options[r], dtype=np.int64)
            ext = np.concatenate([np.repeat(beam, opts.size, axis=0), np.tile(opts, beam.shape[0])[:, None]], axis=1)
            ext = ext[self.is_valid(ext)]
            if ext.shape[0] == 0:
                return None
            q = self.score(ext)
            order = np.lexsort((np.arange(q.size), -q))[:width]
            beam = ext[order]
        q = self.score(beam)
        i = int(np.argmax(q))
        return Solution(tuple(robots), tuple(int(x) for x in beam[i]), float(q[i]))

    def solve(self, robots: Sequence[str]) -> Solution | None:
        """Exhaustive when small enough (``exact_max_tuples``), else beam search."""
        if self.tuples_count(robots) <= self.cfg.exact_max_tuples:
            return self.exhaustive(robots)
        return self.beam(robots, self.cfg.beam_width)

    def solve_largest(self, robots: Sequence[str]) -> Solution | None:
        """The full set if feasible, else the best over ALL largest feasible subsets."""
        robots = [r for r in robots if self.options.get(r)]
        for m in range(len(robots), 0, -1):
            best: Solution | None = None
            for subset in itertools.combinations(robots, m):
                sol = self.solve(subset)
                if sol is not None and (best is None or sol.q > best.q + 1e-12):
                    best = sol
            if best is not None:
                return best
        return None


def optimality_gap(problem: JointProblem, robots: Sequence[str], width: int) -> dict[str, float]:
    """Beam search (``width``) against exhaustive search: ``{exact, bounded, gap}`` (gap >= 0)."""
    ex = problem.exhaustive(robots)
    bm = problem.beam(robots, width)
    qe = ex.q if ex is not None else -math.inf
    qb = bm.q if bm is not None else -math.inf
    return {"exact": qe, "bounded": qb, "gap": (qe - qb) if math.isfinite(qe) and math.isfinite(qb) else math.inf}


# ---------------------------------------------------------------------- pairwise terms


def _dgeo(ctx: FrontierContext, cands: list[Candidate], cap: float, eu: np.ndarray) -> np.ndarray:
    """Pairwise ``d_geo`` between candidate goals, capped at ``cap`` (see module doc)."""
    n = len(cands)
    out = np.minimum(eu, cap)
    if n < 2:
        return out
    k = DGEO_FACTOR
    h, w = ctx.trav.shape
    hp, wp = -(-h // k) * k, -(-w // k) * k
    pad = np.zeros((hp, wp), dtype=bool)
    pad[:h, :w] = ctx.trav
    coarse = np.asarray(pad.reshape(hp // k, k, wp // k, k).any(axis=(1, 3)))
    graph = build_graph(coarse, ctx.occ.resolution * k)
    if graph is None:
        return out
    comp, _ = ndimage.label(coarse, structure=np.ones((3, 3), dtype=bool))
    cells = [(c.frontier.cell[0] // k, c.frontier.cell[1] // k) for c in cands]
    uniq = sorted(set(cells))
    dist, _ = fields_from(graph, uniq, limit=cap)
    row = {cell: i for i, cell in enumerate(uniq)}
    for a in range(n):
        for b in range(a + 1, n):
            ca, cb = cells[a], cells[b]
            if comp[ca] != comp[cb]:
                d = min(eu[a, b], cap)
            else:
                d = float(dist[row[ca], graph.node(cb)])
                d = min(d, cap) if math.isfinite(d) else cap
            out[a, b] = out[b, a] = d
    return out


def _conflicts(ctx: FrontierContext, cands: list[Candidate], cell_m: float) -> np.ndarray:
    """Pairwise corridor conflict ``C = |B_a ∩ B_b| / min(|B_a|, |B_b|)`` of path buckets."""
    n = len(cands)
    out = np.zeros((n, n))
    k = max(1, int(round(cell_m / ctx.occ.resolution)))
    w = ctx.occ.shape[1]
    wb = -(-w // k)
    buckets = [np.unique((c.path // w) // k * wb + (c.path % w) // k) for c in cands]
    for a in range(n):
        for b in range(a + 1, n):
            if cands[a].robot == cands[b].robot:
                continue
            den = min(buckets[a].size, buckets[b].size)
            if den == 0:
                continue
            out[a, b] = out[b, a] = np.intersect1d(buckets[a], buckets[b], assume_unique=True).size / den
    return out


# ---------------------------------------------------------------------- baselines


def greedy_assignment(ctx: FrontierContext, robots: Sequence[str], min_sep: float) -> dict[str, Candidate]:
    """Visser et al.: each robot in turn takes its nearest (path length) non-conflicting frontier.

    Non-conflicting = another segment, at least ``min_sep`` from goals already taken; a
    robot with only conflicting frontiers takes its nearest one anyway.
    """
    out: dict[str, Candidate] = {}
    for r in robots:
        cands = sorted(ctx.feasible.get(r, ()), key=lambda c: (c.length_m, c.frontier.id))
        if not cands:
            continue
        taken = list(out.values())
        free = [c for c in cands if all(c.frontier.id != t.frontier.id and math.dist(c.frontier.xy, t.frontier.xy) >= min_sep for t in taken)]
        out[r] = (free or cands)[0]
    return out


def cost_utility_assignment(ctx: FrontierContext, robots: Sequence[str], beta: float) -> dict[str, Candidate]:
    """Juliá et al.: each robot independently maximizes ``G/max G - beta L/max L`` (no coordination)."""
    out: dict[str, Candidate] = {}
    for r in robots:
        cands = list(ctx.feasible.get(r, ()))
        if not cands:
            continue
        gmax = max(max(c.G for c in cands), 1e-9)
        lmax = max(max(c.length_m for c in cands), 1e-9)
        out[r] = max(cands, key=lambda c: (c.G / gmax - beta * c.length_m / lmax, -c.frontier.id))
    return out


def no_joint_assignment(ctx: FrontierContext, robots: Sequence[str]) -> dict[str, Candidate]:
    """w/o Joint Allocation: each robot takes its own best ``P_i`` (duplicates allowed)."""
    return {r: ctx.shortlists[r][0] for r in robots if ctx.shortlists.get(r)}


def problem_for(ctx: FrontierContext, cfg: PolicyConfig, extra: dict[str, Candidate] | None = None) -> JointProblem:
    """The joint problem over the shortlists, with ``extra`` candidates appended to the pool."""
    pool: dict[str, list[Candidate]] = {r: list(c) for r, c in ctx.shortlists.items() if c}
    options = {r: list(range(len(c))) for r, c in pool.items()}
    for r, c in (extra or {}).items():
        if r in pool and all(c is not x for x in pool[r]):
            pool[r].append(c)
        elif r not in pool:
            pool[r] = [c]
            options[r] = []
    return JointProblem(ctx, cfg.joint, pool, options)
