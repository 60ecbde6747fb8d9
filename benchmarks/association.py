"""Association: milliseconds per frame, and precision / recall / duplicates under noise.

    .venv/bin/python benchmarks/association.py [--episodes N] [--profile realistic]

1. Speed: frames at 160 x 120 with 20 instances in view (boxes in a grid, the tests' ray
   caster), folded one after another into a growing instance set; the time of
   ``engine.reducers.association.associate`` alone, per frame (aim: <= 5 ms).
2. Quality: ``--episodes`` generated mixed episodes (hash embedder, the offline verifier)
   run under the ``--profile`` detector model; association precision, recall and the
   duplicate rate from the scorer (``adapters/sim/metrics.py``; aims >= 0.95, >= 0.90,
   <= 0.05 at ``realistic``).

Prints its figures as JSON last.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "core"))


def speed(frames_n: int = 60) -> dict[str, float | int]:
    from assoc_scene import frame, started  # the tests' ray caster

    from engine.events.base import Pose
    from engine.reducers.association import associate

    boxes = []
    for i in range(20):
        r, c = divmod(i, 5)
        boxes.append((i + 1, "box" if i % 2 else "chair", (2.5 + r * 0.6, -2.0 + c * 0.8, 0.0, 2.9 + r * 0.6, -1.6 + c * 0.8, 0.5 + 0.1 * (i % 3))))
    frames = [frame("r0" if t % 2 else "r1", Pose(x=0.02 * t, y=0.01 * (t % 3)), boxes, tick=t) for t in range(frames_n)]
    rules = started().rules
    instances: dict[Any, Any] = {}
    tracks: dict[Any, Any] = {}
    nxt = 1
    times = []
    for f in frames:
        t0 = time.perf_counter()
        a = associate(instances, tracks, nxt, f.depth, f.mask, f.detections, f.camera, f.pose, f.robot, f.tick, rules)
        times.append(time.perf_counter() - t0)
        instances, tracks, nxt = a.instances, a.tracks, a.next_instance
    in_view = len(frames[0].detections)
    warm = times[5:]
    return {
        "frames": len(warm),
        "in_view": in_view,
        "ms_per_frame_mean": round(1000 * statistics.fmean(warm), 3),
        "ms_per_frame_p90": round(1000 * sorted(warm)[int(0.9 * (len(warm) - 1))], 3),
        "instances_made": len(instances),
    }


def quality(episodes: int, profile: str, seed: int) -> dict[str, object]:
    from adapters.sim.episodes import generate_episode
    from corelnav.backends import make_adapter
    from corelnav.providers import build_gateway
    from engine.policies.presets import make_policy, prepare_mission
    from engine.runtime import run_mission

    rows = []
    for i in range(episodes):
        m = generate_episode("mixed", i, seed)
        m = m.model_copy(update={"models": m.models.model_copy(update={"embedder": "hash"}), "perception": {"profile": profile}})
        policy = make_policy("corelnav")
        m = prepare_mission(m, policy.config)
        res = run_mission(m, make_adapter(m), policy, build_gateway(m.models), ticks=300)
        assoc = (res.outcome.get("score") or {}).get("association") or {}
        rows.append(assoc)
    def mean(key: str) -> float | None:
        vals = [float(r[key]) for r in rows if r.get(key) is not None]
        return round(statistics.fmean(vals), 3) if vals else None
    dup = [r["duplicate_instances"] / max(1, r.get("evaluated") or 1) for r in rows if "duplicate_instances" in r]
    return {
        "profile": profile,
        "episodes": episodes,
        "precision": mean("precision"),
        "recall": mean("recall"),
        "duplicate_rate": round(statistics.fmean(dup), 3) if dup else None,  # extra instances per instance scored
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--profile", default="realistic", choices=["oracle", "realistic", "harsh"])
    ap.add_argument("--seed", type=int, default=1000, help="episode seed (not the README's 0)")
    args = ap.parse_args()
    out = {"cores": os.cpu_count(), "speed": speed(), "quality": quality(args.episodes, args.profile, args.seed)}
    print(json.dumps(out, sort_keys=True))


if __name__ == "__main__":
    main()
