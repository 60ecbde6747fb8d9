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

from engine.policies.config import JointConfig, PolicyConfig
from engine.policies.planning import bounding_box, build_graph, fields_from
from engine.policies.raster import label
from engine.policies.shortlists import Candidate, FrontierContext
from engine.policies.visibility import WordClasses, pack_weighted, weighted_popcount

#: coarsening of the traversability grid for d_geo
DGEO_FACTOR = 3


@dataclass(frozen=True)
class Solution:
    """A scored joint assignment: robots and their candidate indices into ``JointProblem.cands``."""

    robots: tuple[str, ...]
    picks: tuple[int, ...]
    q: float


def _bitsets(sets: list[np.ndarray], weight: np.ndarray) -> tuple[np.ndarray, WordClasses]:
    """Rows of packed uint64 bits, one bit per coarse cell of the sets' union, and its word classes.

    A coarse cell ``u`` weighs ``weight[u]`` map cells; ``visibility.pack_weighted`` groups
    the bits by weight, so the weighted size of a row (or of an OR of rows) is exact
    (``weighted_popcount``) with a fraction of the words one bit per map cell took (a
    fully unknown cell weighs 4 map cells at ``vis_factor`` 2). Cells in no set own no
    bits: they are outside the universe.
    """
    cells = np.concatenate(sets) if sets else np.zeros(0, dtype=np.int64)
    # the sorted union as np.unique gives it, by marking cells of the (small) coarse grid:
    # numpy's hash-based unique was most of this function's cost
    mark = np.zeros(weight.size, dtype=bool)
    mark[cells] = True
    universe = np.flatnonzero(mark)
    slot = np.cumsum(mark) - 1
    member = np.zeros((len(sets), universe.size), dtype=bool)
    if sets:
        member[np.repeat(np.arange(len(sets)), [s.size for s in sets]), slot[cells]] = True
    return pack_weighted(member, weight.reshape(-1)[universe])


#: valid tuples (T, m) of pool indices and their U and V^end bitset unions (T, words)
Partial = tuple[np.ndarray, np.ndarray, np.ndarray]


def _part(entry: Partial | None) -> Partial:
    assert entry is not None
    return entry


def _rows(entry: Partial | None) -> int:
    return int(_part(entry)[0].shape[0])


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
        self.ubits, self.uclasses = _bitsets([c.unk for c in self.cands], ctx.vis.weight)
        self.ebits, self.eclasses = _bitsets([c.end for c in self.cands], ctx.vis.weight)
        xy = np.array([c.frontier.xy for c in self.cands]).reshape(n, 2)
        fid = np.array([c.frontier.id for c in self.cands])
        eu = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        self.valid = (fid[:, None] != fid[None, :]) & (eu >= cfg.min_separation_m - 1e-9)
        self.dgeo = _dgeo(ctx, self.cands, cfg.sep_cap_m, eu)
        self.conflict = _conflicts(ctx, self.cands, cfg.conflict_cell_m)
        #: ``_partials``' memo: robot prefix -> valid tuples and their unions (or None)
        self._partials_memo: dict[tuple[str, ...], Partial | None] = {}

    def index_of(self, cand: Candidate) -> int:
        """Pool index of ``cand`` (by identity); -1 when absent."""
        for i, c in enumerate(self.cands):
            if c is cand:
                return i
        return -1

    def tuples_count(self, robots: Sequence[str]) -> int:
        return int(np.prod([len(self.options[r]) for r in robots])) if robots else 0

    def score(self, picks: np.ndarray, unions: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """``Q_A`` (Eq. 4) of each row of ``picks`` (T, m) of pool indices (validity not checked).

        ``unions``: the rows' ``U_i(f_i)`` and ``V^end_i(f_i)`` bitset unions when the caller
        has them (``union_bits``; the beam extends its partial tuples' unions by one
        candidate instead of OR-ing all of them again); bitwise OR is exact, so ``Q`` is
        the same either way.
        """
        cfg = self.cfg
        picks = np.asarray(picks, dtype=np.int64).reshape(picks.shape[0], -1)
        m = picks.shape[1]
        ub, eb = unions if unions is not None else self.union_bits(picks)
        g_u = weighted_popcount(ub, self.uclasses)
        g_e = weighted_popcount(eb, self.eclasses)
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

    def union_bits(self, picks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bitset unions of ``U_i(f_i)`` and of ``V^end_i(f_i)`` over each row of ``picks`` (T, m)."""
        return np.bitwise_or.reduce(self.ubits[picks], axis=1), np.bitwise_or.reduce(self.ebits[picks], axis=1)

    def terms(self, picks: Sequence[int]) -> dict[str, float]:
        """Every Eq. 4 term of one tuple (for tests and the log)."""
        p = np.asarray(picks, dtype=np.int64).reshape(1, -1)
        pairs = list(itertools.combinations(range(p.shape[1]), 2))
        denom = max(1, len(pairs))
        return {
            "G_union": float(
                weighted_popcount(np.bitwise_or.reduce(self.ubits[p], axis=1), self.uclasses)[0]
                + self.eta * weighted_popcount(np.bitwise_or.reduce(self.ebits[p], axis=1), self.eclasses)[0]
            ),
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
        """The best valid tuple over ``robots`` by enumeration (ties: lexicographic picks).

        The tuples are enumerated robot by robot in lexicographic order, a partial tuple
        dropped as soon as one of its pairs is invalid (every pair of a valid tuple is
        valid), each carrying its bitset unions (``score``'s ``unions``): the same valid
        tuples in the same order as enumerating all and filtering, so the same ``Q``, but
        without OR-ing all ``m`` rows of bits of every tuple again.
        """
        if not robots or any(not self.options[r] for r in robots):
            return None
        got = self._partial(tuple(robots), keep=False)
        if got is None:
            return None
        picks, ub, eb = got
        q = self.score(picks, (ub, eb))
        i = int(np.argmax(q))  # first maximum = lexicographically smallest picks
        return Solution(tuple(robots), tuple(int(x) for x in picks[i]), float(q[i]))

    def _partial(self, robots: tuple[str, ...], keep: bool = True) -> Partial | None:
        """``exhaustive``'s valid tuples over ``robots`` (in order) with their bitset unions."""
        return self._partials([robots], keep)[0]

    def _partials(self, keys: Sequence[tuple[str, ...]], keep: bool = True) -> list[Partial | None]:
        """``_partial`` of each of ``keys`` (robot tuples, all of one length).

        The valid tuples over ``robots`` are those over ``robots[:-1]`` (each extended by
        every option of the last robot, in option order) whose new pairs are valid: in
        lexicographic order, the same rows as enumerating all tuples and filtering. They
        are memoized per robot prefix (read-only arrays): ``solve_largest`` enumerates
        subsets in lexicographic order, so subsets that share a prefix extend the same
        arrays. ``keep``: memoize these results too (``exhaustive`` does not keep its full
        tuples: they are the largest arrays and no other subset extends them).

        Why in batches: the keys that are not memoized yet are extended together, one
        numpy pass per length for all of them (a row's validity and unions are computed
        row by row, so batching changes no row), where one pass per key was mostly
        numpy's per-call overhead with dozens of subsets.
        """
        got: dict[tuple[str, ...], Partial | None] = {k: self._partials_memo[k] for k in keys if k in self._partials_memo}
        todo = [k for k in dict.fromkeys(keys) if k not in got]
        if todo and not todo[0]:
            got[()] = (
                np.zeros((1, 0), dtype=np.int64),
                np.zeros((1, self.ubits.shape[1]), dtype=self.ubits.dtype),
                np.zeros((1, self.ebits.shape[1]), dtype=self.ebits.dtype),
            )
        elif todo:
            heads = list(dict.fromkeys(k[:-1] for k in todo))
            parents = dict(zip(heads, self._partials(heads), strict=True))
            live = [k for k in todo if parents[k[:-1]] is not None]
            got.update({k: None for k in todo if parents[k[:-1]] is None})
            if live:
                used = list(dict.fromkeys(k[:-1] for k in live))
                first = dict(zip(used, np.cumsum([0, *(_rows(parents[h]) for h in used[:-1])]).tolist(), strict=True))
                picks = np.concatenate([_part(parents[h])[0] for h in used])
                ub = np.concatenate([_part(parents[h])[1] for h in used])
                eb = np.concatenate([_part(parents[h])[2] for h in used])
                opts = [np.array(self.options[k[-1]], dtype=np.int64) for k in live]
                count = np.array([_rows(parents[k[:-1]]) * o.size for k, o in zip(live, opts, strict=True)], dtype=np.int64)
                seg = np.repeat(np.arange(len(live)), count)
                # row j of key k: parent row j // |opts|, option j % |opts| (as repeat/tile)
                j = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
                width = np.repeat(np.array([o.size for o in opts], dtype=np.int64), count)
                parent = np.repeat(np.array([first[k[:-1]] for k in live], dtype=np.int64), count) + j // width
                all_opts = np.concatenate(opts)
                new = all_opts[np.repeat(np.cumsum([0, *(o.size for o in opts[:-1])]), count) + j % width]
                ok = np.ones(parent.size, dtype=bool)
                for col in range(picks.shape[1]):
                    ok &= self.valid[picks[parent, col], new]
                seg, parent, new = seg[ok], parent[ok], new[ok]
                rows = np.concatenate([picks[parent], new[:, None]], axis=1)
                ubs, ebs = ub[parent] | self.ubits[new], eb[parent] | self.ebits[new]
                ends = np.cumsum(np.bincount(seg, minlength=len(live))).tolist()
                for i, k in enumerate(live):
                    lo, hi = (ends[i - 1] if i else 0), ends[i]
                    got[k] = (rows[lo:hi], ubs[lo:hi], ebs[lo:hi]) if hi > lo else None
        if keep and todo:
            if len(self._partials_memo) + len(todo) > 512:
                self._partials_memo.clear()
            for k in todo:
                entry = got[k]
                if entry is not None:
                    for arr in entry:
                        arr.setflags(write=False)
                self._partials_memo[k] = entry
        return [got[k] for k in keys]

    def beam(self, robots: Sequence[str], width: int) -> Solution | None:
        """Beam search: extend partial tuples robot by robot, keep the ``width`` best by Q."""
        if not robots or any(not self.options[r] for r in robots):
            return None
        beam = np.zeros((1, 0), dtype=np.int64)
        # the beam's unions of U and V^end bits, extended by one candidate per step
        ub = np.zeros((1, self.ubits.shape[1]), dtype=self.ubits.dtype)
        eb = np.zeros((1, self.ebits.shape[1]), dtype=self.ebits.dtype)
        for r in robots:
            opts = np.array(self.options[r], dtype=np.int64)
            parent = np.repeat(np.arange(beam.shape[0]), opts.size)
            new = np.tile(opts, beam.shape[0])
            ext = np.concatenate([beam[parent], new[:, None]], axis=1)
            valid = self.is_valid(ext)
            ext, parent, new = ext[valid], parent[valid], new[valid]
            if ext.shape[0] == 0:
                return None
            ub, eb = ub[parent] | self.ubits[new], eb[parent] | self.ebits[new]
            q = self.score(ext, (ub, eb))
            order = np.lexsort((np.arange(q.size), -q))[:width]
            beam, ub, eb = ext[order], ub[order], eb[order]
        q = self.score(beam, (ub, eb))
        i = int(np.argmax(q))
        return Solution(tuple(robots), tuple(int(x) for x in beam[i]), float(q[i]))

    def solve(self, robots: Sequence[str]) -> Solution | None:
        """Exhaustive when small enough (``exact_max_tuples``), else beam search."""
        if self.tuples_count(robots) <= self.cfg.exact_max_tuples:
            return self.exhaustive(robots)
        return self.beam(robots, self.cfg.beam_width)

    def solve_largest(self, robots: Sequence[str]) -> Solution | None:
        """The full set if feasible, else the best over ALL largest feasible subsets.

        Subset sizes above ``max_team`` are skipped: no subset that large has a valid
        tuple, so every search there would return ``None`` (a beam only returns valid
        tuples), and the result is that of trying them all. The subsets of one size that
        ``solve`` would search exhaustively are searched together (``_exhaustive_many``:
        the same solution per subset); the first best in subset order wins, as before.
        """
        robots = [r for r in robots if self.options.get(r)]
        for m in range(min(len(robots), self.max_team(robots)), 0, -1):
            subsets = list(itertools.combinations(robots, m))
            exact = self._exhaustive_many([s for s in subsets if self.tuples_count(s) <= self.cfg.exact_max_tuples])
            best: Solution | None = None
            for subset in subsets:
                sol = exact[subset] if subset in exact else self.beam(subset, self.cfg.beam_width)
                if sol is not None and (best is None or sol.q > best.q + 1e-12):
                    best = sol
            if best is not None:
                return best
        return None

    def _exhaustive_many(self, subsets: Sequence[tuple[str, ...]]) -> dict[tuple[str, ...], Solution | None]:
        """``exhaustive(s)`` for each of ``subsets`` (robots with options, all of one size).

        Why together: with more robots than goals (eight robots, five frontiers) the
        largest feasible subsets number in the dozens, each with a few hundred tuples, and
        scoring them one subset at a time was mostly numpy's per-call overhead. Every
        term of ``score`` is computed row by row (elementwise, or a reduction along the
        row, which numpy does alike whatever the number of rows), so a tuple's ``Q`` in
        the joint batch is the one ``exhaustive`` computes, and each subset's first
        maximum is taken within its own rows.
        """
        out: dict[tuple[str, ...], Solution | None] = {}
        parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        spans: list[tuple[tuple[str, ...], int, int]] = []
        start = 0
        for subset, got in zip(subsets, self._partials(subsets, keep=False), strict=True):
            if got is None:
                out[subset] = None
                continue
            parts.append(got)
            spans.append((subset, start, start + got[0].shape[0]))
            start += got[0].shape[0]
        if not parts:
            return out
        picks = np.concatenate([p[0] for p in parts])
        q = self.score(picks, (np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts])))
        for subset, a, b in spans:
            i = a + int(np.argmax(q[a:b]))  # first maximum = lexicographically smallest picks
            out[subset] = Solution(subset, tuple(int(x) for x in picks[i]), float(q[i]))
        return out

    def max_team(self, robots: Sequence[str]) -> int:
        """The most of ``robots`` that some valid tuple can serve at once (0 without options).

        A valid tuple takes one option per robot with every pair valid (``valid``), so this
        is the largest such choice over subsets of the robots: a depth-first search robot
        by robot (take one of its options compatible with those taken, or skip it) on
        bitmasks of compatible options, cut where even every remaining robot with a
        compatible option, or one robot per frontier among those options, could not beat
        the best found (and stopped at the most the frontiers allow).
        """
        per_robot = [list(self.options.get(r, ())) for r in robots]
        nodes = [o for opts in per_robot for o in opts]
        if not nodes:
            return 0
        idx = np.array(nodes, dtype=np.int64)
        owner = np.repeat(np.arange(len(robots)), [len(opts) for opts in per_robot])
        joined = self.valid[idx[:, None], idx[None, :]] & self.valid[idx[None, :], idx[:, None]] & (owner[:, None] != owner[None, :])
        adj = [sum(1 << int(b) for b in np.flatnonzero(row)) for row in joined]
        own: list[int] = []
        start = 0
        for opts in per_robot:
            own.append(((1 << len(opts)) - 1) << start)
            start += len(opts)
        n = len(robots)
        # the options of each frontier: a valid tuple's goals are distinct frontiers, so it
        # serves at most as many robots as there are frontiers among its options
        by_frontier: dict[int, int] = {}
        for bit, o in enumerate(nodes):
            fid = self.cands[o].frontier.id
            by_frontier[fid] = by_frontier.get(fid, 0) | 1 << bit
        fronts = list(by_frontier.values())
        later = [0] * (n + 1)  # the options of robots k.. (bitmask)
        for j in range(n - 1, -1, -1):
            later[j] = later[j + 1] | own[j]
        cap = min(n, len(fronts))
        best = 0

        def search(k: int, cand: int, size: int) -> None:
            nonlocal best
            if best == cap or size + n - k <= best:
                return  # (the second: even every remaining robot could not beat ``best``)
            if size + sum(1 for j in range(k, n) if cand & own[j]) <= best:
                return
            live = cand & later[k]
            if size + sum(1 for m in fronts if live & m) <= best:
                return
            if k == n:
                best = size
                return
            mine = cand & own[k]
            while mine:
                low = mine & -mine
                search(k + 1, cand & adj[low.bit_length() - 1], size + 1)
                mine ^= low
            search(k + 1, cand, size)

        search(0, (1 << len(nodes)) - 1, 0)
        return best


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
    box = ctx.graph.box if ctx.graph is not None and ctx.graph.trav is ctx.trav else bounding_box(ctx.trav)
    if box is None:
        return out
    # the coarse grid over the traversable box only (its blocks aligned to the full grid's):
    # every traversable cell lies inside, so the coarse cells, their graph (node order and
    # edges) and their components are those of the whole map's coarse grid, shifted
    ra, ca = box[0] // k, box[2] // k
    rb, cb = -(-box[1] // k), -(-box[3] // k)
    pad = np.zeros(((rb - ra) * k, (cb - ca) * k), dtype=bool)
    part = ctx.trav[ra * k : rb * k, ca * k : cb * k]
    pad[: part.shape[0], : part.shape[1]] = part
    # any() over each k x k block, as ORs of strided slices (exact; a multi-axis any() over
    # the 4-d reshape was most of this function's cost)
    cols = pad[:, 0::k].copy()
    for j in range(1, k):
        cols |= pad[:, j::k]
    coarse = cols[0::k].copy()
    for j in range(1, k):
        coarse |= cols[j::k]
    graph = build_graph(coarse, ctx.occ.resolution * k)
    if graph is None:
        return out
    comp, _ = label(coarse, 8)
    cells = [(c.frontier.cell[0] // k - ra, c.frontier.cell[1] // k - ca) for c in cands]
    uniq = sorted(set(cells))
    dist, _ = fields_from(graph, uniq, limit=cap)
    row = {cell: i for i, cell in enumerate(uniq)}
    # every pair at once: the geodesic from a's row to b's node (cap where unreachable or
    # beyond), Euclidean (capped) across components; pair (a, b), a < b, sets both entries
    src = np.array([row[cell] for cell in cells], dtype=np.int64)
    dst = np.array([graph.node(cell) for cell in cells], dtype=np.int64)
    lab = np.array([comp[cell] for cell in cells])
    geo = dist[src[:, None], dst[None, :]]
    geo = np.where(np.isfinite(geo), np.minimum(geo, cap), cap)
    pair = np.where(lab[:, None] != lab[None, :], np.minimum(eu, cap), geo)
    ia, ib = np.triu_indices(n, 1)
    out[ia, ib] = pair[ia, ib]
    out[ib, ia] = pair[ia, ib]
    return out


def _conflicts(ctx: FrontierContext, cands: list[Candidate], cell_m: float) -> np.ndarray:
    """Pairwise corridor conflict ``C = |B_a ∩ B_b| / min(|B_a|, |B_b|)`` of path buckets.

    Zero for two candidates of one robot and where either path is empty. The
    intersection sizes of all pairs come from the candidates' bucket sets as bit rows
    (exact integer counts).
    """
    n = len(cands)
    out = np.zeros((n, n))
    k = max(1, int(round(cell_m / ctx.occ.resolution)))
    h, w = ctx.occ.shape
    wb = -(-w // k)
    buckets = [(c.path // w) // k * wb + (c.path % w) // k for c in cands]
    if n < 2 or not any(b.size for b in buckets):
        return out
    # each candidate's distinct buckets as a row of bits over the buckets met (marked on
    # the bucket grid: the sets np.unique of each path gave, without numpy's costly
    # hash-based unique); sizes and pairwise intersections are exact popcounts (not a
    # BLAS product: a multithreaded one of this size was slow on a busy machine)
    cells = np.concatenate(buckets)
    mark = np.zeros(-(-h // k) * wb, dtype=bool)
    mark[cells] = True
    slot = np.cumsum(mark) - 1
    incidence = np.zeros((n, -(-(int(slot[-1]) + 1) // 64) * 64), dtype=bool)
    incidence[np.repeat(np.arange(n), [b.size for b in buckets]), slot[cells]] = True
    bits = np.packbits(incidence, axis=1, bitorder="little").view(np.uint64)
    sizes = np.bitwise_count(bits).sum(axis=1, dtype=np.int64)
    shared = np.bitwise_count(bits[:, None, :] & bits[None, :, :]).sum(axis=2, dtype=np.int64)
    den = np.minimum(sizes[:, None], sizes[None, :])
    robots = np.array([c.robot for c in cands])
    use = (robots[:, None] != robots[None, :]) & (den > 0)
    np.fill_diagonal(use, False)
    out[use] = shared[use] / den[use]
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
