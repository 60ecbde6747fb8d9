"""Per-call latency of the whole ``policy.decide(state)`` on states of recorded episodes.

For teams of 1, 2, 4 and 8 robots, simulated episodes of the ``mixed`` and ``relational``
suites (several seeds, the ``hash`` embedder so that no model is loaded, at most
``--ticks`` ticks each) are run closed-loop with the ``corelnav`` preset until at least
``--samples`` policy calls were recorded. Each call's state is kept exactly as the
runtime handed it to ``decide`` (the state a replay or a fork rebuilds at that
``PolicyInvoked``: the events before the tick's decisions, ``engine.snapshots.prefix_end``,
plus the rounds' answers so far), so the samples are the states of recorded episodes, one
per policy call, every tick and round of each episode. The episode generator makes teams
of at most four; an eight-robot team is a four-robot episode with four more robots started
in the free cells nearest to the first four (``extend_team``).

Then, for each team size, ``decide`` is timed on every recorded state (after a warm-up),
with ``time.perf_counter``, in ``--repeats`` passes over all the states in the episodes'
order (3 by default; a state's timings never follow each other): p50/p90/p99/max in ms of
each state's median timing. Why the median: this virtual machine stalls now and then for
a few milliseconds (its host's load), and with ~330 states a p99 is the fourth-slowest
state, so one pass's p99 moved by half from run to run of the same code. The first pass
alone is reported too (``single``: every state timed once, the figure of earlier
versions), and ``meets_target`` / ``single_meets_target`` judge both. Each re-decision of
the first pass is checked against the decision the run recorded (``decisions_match``).
Also reported:

* ``phases``: where ``decide`` spends its time, summed over the samples (the policy's
  stages, and inside exploration the shortlists and the joint assignment);
* ``optimality_gap`` (teams of at most 4): the bounded (beam, ``joint.beam_width``)
  joint assignment against exhaustive search, ``Q_exact - Q_beam >= 0``
  (``allocation.optimality_gap``), on the joint problems of the recorded states that
  plan exploration;
* ``episode_digest``: one SHA-256 over the runs' digests, so that two versions of the
  policy can be checked to decide alike on these episodes.

Prints a few lines and the figures as JSON last (one line). ``--profile N`` also prints
the N hottest functions of ``decide`` (cProfile, cumulative and own time) per team size.
Targets (issue 12): p99 <= 50 ms for 1-4 robots, <= 150 ms for 8.

    .venv/bin/python benchmarks/planning.py [--samples 200] [--ticks 100] [--teams 1,2,4,8]
                                            [--repeats 3] [--profile 25] [--quick]
"""

from __future__ import annotations

import argparse
import cProfile
import functools
import hashlib
import io
import json
import math
import os
import pstats
import statistics
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from engine.events.base import Event, Pose  # noqa: E402
from engine.events.codec import content_digest  # noqa: E402
from engine.events.types import TaskSpec  # noqa: E402
from engine.mission import Mission, RobotSpec  # noqa: E402
from engine.policies import corelnav as corelnav_module  # noqa: E402
from engine.policies import exploration as exploration_module  # noqa: E402
from engine.policies.allocation import optimality_gap, problem_for  # noqa: E402
from engine.policies.base import Decision  # noqa: E402
from engine.policies.corelnav import CoRelNavPolicy  # noqa: E402
from engine.policies.exploration import planning_robots, previous_candidates  # noqa: E402
from engine.policies.planning import distance_field, traversable  # noqa: E402
from engine.policies.presets import make_policy, prepare_mission  # noqa: E402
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

SUITES = ("mixed", "relational")
TARGET_P99_MS = {1: 50.0, 2: 50.0, 4: 50.0, 8: 150.0}
#: the generator's largest team; bigger teams are extended (``extend_team``)
GENERATED_MAX = 4
#: at most this many joint problems per team size go to the exhaustive search
GAP_PROBLEMS = 60


@dataclass
class Sample:
    """One policy call of a recorded episode: the state it saw and what it decided."""

    episode: str
    state: MissionState
    recorded: tuple[tuple[str, str], ...]


@dataclass
class Recording:
    samples: list[Sample] = field(default_factory=list)
    episodes: list[dict[str, Any]] = field(default_factory=list)
    generate_s: float = 0.0


class _Capture:
    """A policy that records every state it is called on and its decision (a tap, no change)."""

    def __init__(self, policy: CoRelNavPolicy, episode: str, into: list[Sample]):
        self.policy = policy
        self.preset = policy.preset
        self.config = policy.config
        self.episode = episode
        self.into = into

    def decide(self, state: MissionState) -> Decision:
        decision = self.policy.decide(state)
        self.into.append(Sample(self.episode, state, _canon(decision.events)))
        return decision


def _canon(events: Sequence[Event]) -> tuple[tuple[str, str], ...]:
    """Decisions in a comparable form: type and digest of the content strict replay compares."""
    return tuple((type(e).__name__, content_digest(e.decision_content()).hexdigest()) for e in events)


def extend_team(mission: Mission, n: int) -> Mission:
    """``mission`` with robots added up to ``n``: starts in the free cells nearest the team.

    The added starts keep the generator's rules (clearance ``START_CLEARANCE``, the
    first robot's connected free space, 0.75 m from every other start) and are chosen
    deterministically (nearest to the team's centroid first), headings spread evenly.
    """
    from adapters.sim.episodes import START_CLEARANCE
    from adapters.sim.motion import NavGrid
    from adapters.sim.world import World

    if len(mission.robots) >= n or mission.world is None:
        return mission
    grid = NavGrid(World.from_dict(mission.world))
    first = mission.robots[0].start
    component = grid.labels[grid.cell(first.x, first.y)]
    ok = (grid.labels == component) & (grid.clearance >= START_CLEARANCE)
    rr, cc = np.nonzero(ok)
    xs, ys = grid.xs[cc], grid.ys[rr]
    cx = sum(r.start.x for r in mission.robots) / len(mission.robots)
    cy = sum(r.start.y for r in mission.robots) / len(mission.robots)
    starts = [(r.start.x, r.start.y) for r in mission.robots]
    robots = list(mission.robots)
    for k in np.lexsort((xs, ys, np.hypot(xs - cx, ys - cy))):
        if len(robots) >= n:
            break
        x, y = float(xs[k]), float(ys[k])
        if all(math.hypot(x - sx, y - sy) >= 0.75 for sx, sy in starts):
            yaw = round(-math.pi + 2 * math.pi * len(robots) / n, 3)
            robots.append(RobotSpec(id=f"r{len(robots)}", start=Pose(x=round(x, 3), y=round(y, 3), yaw=yaw)))
            starts.append((x, y))
    return mission.model_copy(update={"robots": tuple(robots)})


def missions(n_robots: int) -> Iterator[Mission]:
    """Episodes for a team of ``n_robots``: the suites in turn, episode index and seed rising."""
    from adapters.sim.episodes import generate_episode

    k = 0
    while True:
        suite = SUITES[k % len(SUITES)]
        m = generate_episode(suite, k // len(SUITES), 100 + k, min(n_robots, GENERATED_MAX))
        m = extend_team(m, n_robots)
        yield m.model_copy(update={"models": m.models.model_copy(update={"embedder": "hash"})})
        k += 1


def record(n_robots: int, samples: int, ticks: int, max_episodes: int) -> Recording:
    """Run episodes closed-loop until ``samples`` policy calls were recorded."""
    from corelnav.backends import make_adapter
    from corelnav.providers import build_gateway, models_info
    from engine.runtime import run_mission

    out = Recording()
    t0 = time.perf_counter()
    for i, mission in enumerate(missions(n_robots)):
        if len(out.samples) >= samples or i >= max_episodes:
            break
        policy = make_policy("corelnav")
        mission = prepare_mission(mission, policy.config)
        name = f"{mission.suite}/{mission.name}/seed{mission.seed}"
        before = len(out.samples)
        run = run_mission(mission, make_adapter(mission), _Capture(policy, name, out.samples), build_gateway(mission.models),
                          ticks=ticks, models_info=models_info(mission.models))
        out.episodes.append({"episode": name, "ticks": run.ticks + 1, "calls": len(out.samples) - before, "reason": run.reason,
                             "digest": run.digest})
    out.generate_s = time.perf_counter() - t0
    return out


def percentile(sorted_ms: Sequence[float], q: float) -> float:
    """The nearest-rank ``q``-quantile (the smallest value with at least ``q`` of the samples at or below)."""
    return sorted_ms[min(len(sorted_ms) - 1, max(0, int(math.ceil(q * len(sorted_ms))) - 1))]


def time_decide(samples: Sequence[Sample], warmup: int, repeats: int = 1) -> tuple[list[list[float]], int]:
    """Milliseconds of ``decide`` per sample, one list per pass (a fresh policy, warmed up),
    and how many decisions of the first pass match the recorded ones.

    Each pass times every sample once, in the episodes' order (as the runtime met them), so
    a sample's repeated timings never follow each other with its own data in the caches.
    """
    policy = make_policy("corelnav")
    for s in samples[:: max(1, len(samples) // max(1, warmup))][:warmup]:
        policy.decide(s.state)
    passes: list[list[float]] = []
    same = 0
    for k in range(max(1, repeats)):
        times: list[float] = []
        for s in samples:
            t = time.perf_counter()
            d = policy.decide(s.state)
            times.append((time.perf_counter() - t) * 1000.0)
            if k == 0:
                same += _canon(d.events) == s.recorded
        passes.append(times)
    return passes, same


def per_sample_median(passes: Sequence[Sequence[float]]) -> list[float]:
    """Each sample's median over the passes (the VM's momentary stalls fall out)."""
    return [statistics.median(ts) for ts in zip(*passes, strict=True)]


def summary(times: Sequence[float]) -> dict[str, Any]:
    ts = sorted(times)
    return {
        "n": len(ts),
        "p50_ms": round(statistics.median(ts), 2),
        "p90_ms": round(percentile(ts, 0.90), 2),
        "p99_ms": round(percentile(ts, 0.99), 2),
        "max_ms": round(ts[-1], 2),
        "mean_ms": round(statistics.fmean(ts), 2),
    }


# ----------------------------------------------------------------------------- phases

#: (module, attribute, phase): functions and methods timed by ``phases`` (inclusive times)
_PHASES = (
    (CoRelNavPolicy, "_tasks", "tasks"),
    (CoRelNavPolicy, "_embeddings", "embeddings"),
    (corelnav_module, "verification_step", "verification"),
    (CoRelNavPolicy, "_targets", "targets"),
    (CoRelNavPolicy, "_explore", "exploration"),
    (exploration_module, "build_context", "exploration.shortlists"),
    (exploration_module, "joint_plan", "exploration.joint"),
    (CoRelNavPolicy, "_escape", "escape"),
    (CoRelNavPolicy, "_panoramas", "panoramas"),
    (corelnav_module, "detour", "emit.detour"),
    (corelnav_module, "reduce", "emit.reduce"),
)


@contextmanager
def _timed_phases(acc: dict[str, float]) -> Iterator[None]:
    """Wrap the functions of ``_PHASES`` so that their time adds up in ``acc`` (ms)."""
    saved: list[tuple[Any, str, Any]] = []

    def wrap(fn: Callable[..., Any], phase: str) -> Callable[..., Any]:
        @functools.wraps(fn)
        def timed(*a: Any, **k: Any) -> Any:
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                acc[phase] = acc.get(phase, 0.0) + (time.perf_counter() - t) * 1000.0

        return timed

    try:
        for owner, name, phase in _PHASES:
            if hasattr(owner, name):
                orig = getattr(owner, name)
                saved.append((owner, name, orig))
                setattr(owner, name, wrap(orig, phase))
        yield
    finally:
        for owner, name, orig in reversed(saved):
            setattr(owner, name, orig)


def phases(samples: Sequence[Sample]) -> dict[str, float]:
    """Milliseconds per phase summed over ``samples`` (a separate pass: wrappers cost a little)."""
    acc: dict[str, float] = {}
    policy = make_policy("corelnav")
    with _timed_phases(acc):
        t = time.perf_counter()
        for s in samples:
            policy.decide(s.state)
        acc["decide"] = (time.perf_counter() - t) * 1000.0
    return {k: round(v, 1) for k, v in sorted(acc.items(), key=lambda kv: -kv[1])}


def profile(samples: Sequence[Sample], top: int) -> str:
    """cProfile of ``decide`` over ``samples``: the ``top`` functions by cumulative and by own time."""
    policy = make_policy("corelnav")
    prof = cProfile.Profile()
    prof.enable()
    for s in samples:
        policy.decide(s.state)
    prof.disable()
    buf = io.StringIO()
    st = pstats.Stats(prof, stream=buf).strip_dirs()
    st.sort_stats("cumulative").print_stats(top)
    st.sort_stats("tottime").print_stats(top)
    return buf.getvalue()


# ----------------------------------------------------------------------------- optimality gap


def gaps(samples: Sequence[Sample], limit: int) -> dict[str, Any]:
    """Beam vs exhaustive ``Q`` on the joint problems of recorded states that plan exploration.

    The states are those whose recorded decision assigned exploration goals
    (``GoalsAssigned``); the problem is the one ``joint_plan`` solves for the team
    (``build_context``/``problem_for`` on the planning robots), taken on at most
    ``limit`` of them spread over the episodes.
    """
    policy = make_policy("corelnav")
    cfg = policy.config
    planned = [s for s in samples if any(kind == "GoalsAssigned" for kind, _ in s.recorded)]
    picked = planned[:: max(1, math.ceil(len(planned) / limit))][:limit]
    out: list[tuple[float, float, int]] = []
    for s in picked:
        state = s.state
        ids = planning_robots(state, cfg, [r.id for r in state.robots if r.status == "active"])
        ctx = build_context(state, cfg, ids) if ids else None
        if ctx is None or not ctx.frontiers:
            continue
        prob = problem_for(ctx, cfg, previous_candidates(state, ctx, cfg.joint.prev_match_m))
        robots = [r for r in ids if prob.options.get(r)]
        if not robots:
            continue
        g = optimality_gap(prob, robots, cfg.joint.beam_width)
        if math.isfinite(g["gap"]):
            out.append((g["gap"], g["exact"], prob.tuples_count(robots)))
    if not out:
        return {"n": 0, "states_planning": len(planned)}
    return {
        "n": len(out),
        "states_planning": len(planned),
        "beam_width": cfg.joint.beam_width,
        "tuples_max": max(t for _, _, t in out),
        "gap_mean": round(statistics.fmean(g for g, _, _ in out), 6),
        "gap_max": round(max(g for g, _, _ in out), 6),
        "rel_gap_max": round(max(g / abs(q) if q else 0.0 for g, q, _ in out), 6),
        "suboptimal": sum(1 for g, _, _ in out if g > 1e-9),
    }


# ----------------------------------------------------------------------------- a synthetic map
# Not part of the benchmark any more (it measures recorded states); kept because
# tests/policies/test_exploration.py builds its four-robot state with ``explored_state``.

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
    from scipy import ndimage

    truth = world(seed)
    n = truth.shape[0]
    full = OccupancyMap(0.0, 0.0, RES, frozen_array(truth.copy()), frozen_array(np.zeros_like(truth, dtype=np.uint8)))
    trav = traversable(full, 0.2)
    start = (n // 6, n // 6)
    rr, cc = np.nonzero(trav)
    i = int(np.argmin((rr - start[0]) ** 2 + (cc - start[1]) ** 2))
    dist, _ = distance_field(trav, (int(rr[i]), int(cc[i])), RES)
    known_free = (truth == FREE) & (dist <= EXPLORED_M)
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


# ----------------------------------------------------------------------------- main


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200, help="policy calls to record per team size (at least)")
    ap.add_argument("--ticks", type=int, default=100, help="ticks per episode at most")
    ap.add_argument("--teams", default="1,2,4,8", help="team sizes, comma-separated")
    ap.add_argument("--max-episodes", type=int, default=12, help="episodes per team size at most")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3, help="timings per call (passes over all calls); figures: each call's median")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="print the N hottest functions of decide")
    ap.add_argument("--no-gap", action="store_true", help="skip the optimality-gap report")
    ap.add_argument("--quick", action="store_true", help="smoke run: 20 samples, 15 ticks, teams 1 and 2")
    args = ap.parse_args()
    if args.quick:
        args.samples, args.ticks, args.teams, args.max_episodes = 20, 15, "1,2", 2
    teams = [int(t) for t in args.teams.split(",") if t.strip()]

    result: dict[str, Any] = {"benchmark": "planning", "preset": "corelnav", "cpu_count": os.cpu_count(), "samples_min": args.samples,
                              "ticks_max": args.ticks, "robots": {}, "phases_ms": {}, "optimality_gap": {}, "episode_digest": {}}
    for n in teams:
        rec = record(n, args.samples, args.ticks, args.max_episodes)
        passes, same = time_decide(rec.samples, args.warmup, args.repeats)
        s = summary(per_sample_median(passes))
        single = summary(passes[0])
        s.update({"repeats": len(passes), "single": {k: single[k] for k in ("p50_ms", "p90_ms", "p99_ms", "max_ms")},
                  "episodes": len(rec.episodes), "ticks": sum(e["ticks"] for e in rec.episodes), "decisions_match": same,
                  "generate_s": round(rec.generate_s, 1), "target_p99_ms": TARGET_P99_MS.get(n),
                  "meets_target": n in TARGET_P99_MS and s["p99_ms"] <= TARGET_P99_MS[n],
                  "single_meets_target": n in TARGET_P99_MS and single["p99_ms"] <= TARGET_P99_MS[n]})
        result["robots"][str(n)] = s
        result["episode_digest"][str(n)] = hashlib.sha256("".join(e["digest"] for e in rec.episodes).encode()).hexdigest()[:16]
        print(f"{n} robot(s): {s['n']} calls from {s['episodes']} episodes ({s['ticks']} ticks, recorded in {s['generate_s']} s): "
              f"p50 {s['p50_ms']} p90 {s['p90_ms']} p99 {s['p99_ms']} max {s['max_ms']} ms (median of {len(passes)} timings per call; "
              f"the first alone: p99 {single['p99_ms']} max {single['max_ms']} ms); {same}/{s['n']} decisions as recorded", file=sys.stderr)
        result["phases_ms"][str(n)] = phases(rec.samples)
        top = ", ".join(f"{k} {v}" for k, v in list(result["phases_ms"][str(n)].items())[:6])
        print(f"  phases (ms, summed over the calls): {top}", file=sys.stderr)
        if n <= 4 and not args.no_gap:
            result["optimality_gap"][str(n)] = gaps(rec.samples, GAP_PROBLEMS)
            print(f"  beam vs exhaustive: {result['optimality_gap'][str(n)]}", file=sys.stderr)
        if args.profile:
            print(f"--- profile of decide, {n} robot(s) ---\n{profile(rec.samples, args.profile)}", file=sys.stderr)
        del rec
    print(json.dumps(result))


if __name__ == "__main__":
    main()
