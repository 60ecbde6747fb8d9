"""Episodes per hour for `corelnav` on a suite (the mixed one by default), local pool.

Usage: python benchmarks/throughput.py [EPISODES] [WORKERS] [EMBEDDER] [SUITE]
                                       [--profile-index N] [--profile-ticks N] [--no-profile]
Target (issue 12): at least 600 episodes per hour on this 2-core machine for the mixed
suite with MiniLM, over at least 24 episodes (the default). Each episode runs under its
mission's budget (600 ticks; 900 in the large suites, issue 13, whose rate is reported
beside the small suites', not against the target).
Only completed episodes count (a failed one is quick and would flatter the rate); how
many failed is printed beside. After the timed bench, one episode (``--profile-index``,
at most ``--profile-ticks`` ticks) runs again under cProfile in this process, warmed
like a worker, and the JSON gets where its time went (``corelnav.bench.profile``: the
parts of a tick and the costliest functions). Prints its figures as JSON last, one line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from typing import Any

from corelnav.bench import store
from corelnav.bench.session import run_bench

TARGET_EPISODES_PER_HOUR = 600
MIN_EPISODES = 24


def figures(rows: Sequence[dict[str, Any]], wall_s: float) -> dict[str, Any]:
    """Throughput over the completed episodes (``status == ok``) of ``rows``; failures counted apart."""
    done = [r for r in rows if r["status"] == "ok"]
    return {
        "episodes": len(done),
        "failed": len(rows) - len(done),
        "wall_s": round(wall_s, 2),
        "episodes_per_hour": round(3600.0 * len(done) / wall_s, 1) if wall_s > 0 else 0.0,
        "mean_episode_s": round(sum(r["wall_s"] for r in done) / max(1, len(done)), 2),
        "mean_ticks": round(sum(r["ticks"] for r in done) / max(1, len(done)), 1),
    }


def cores() -> dict[str, int]:
    """The machine's cores, and those this process may run on (a container's share)."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return {"cores": os.cpu_count() or 1, "usable_cores": usable}


def profile(suite: str, index: int, ticks: int | None, embedder: str, logs: str) -> dict[str, Any]:
    """One episode under cProfile, in a process warmed as a bench worker is (imports, model)."""
    from corelnav.bench.profile import profile_job
    from corelnav.bench.runner import Job, warm_worker

    warm_worker((embedder,))
    job = Job(suite=suite, index=index, seed=0, n_robots=None, method="corelnav", logs_dir=logs, ticks=ticks, embedder=embedder)
    return profile_job(job)


def parse(argv: Sequence[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description="Episodes per hour of a bench on this machine, and where an episode's time goes.")
    ap.add_argument("episodes", nargs="?", type=int, default=MIN_EPISODES)
    ap.add_argument("workers", nargs="?", type=int, default=None, help="default: the usable cores")
    ap.add_argument("embedder", nargs="?", default="minilm")
    ap.add_argument("suite", nargs="?", default="mixed")
    ap.add_argument("--profile-index", type=int, default=1, help="the suite's episode to profile (default 1)")
    ap.add_argument("--profile-ticks", type=int, default=200, help="tick cap of the profiled episode (default 200)")
    ap.add_argument("--no-profile", action="store_true", help="skip the profile (the rate alone)")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse(sys.argv[1:] if argv is None else argv)
    machine = cores()
    workers = args.workers or machine["usable_cores"]
    if args.episodes < MIN_EPISODES:
        print(f"note: {args.episodes} episodes; issue 12's figure needs at least {MIN_EPISODES}", file=sys.stderr)
    with tempfile.TemporaryDirectory() as tmp:
        db = f"sqlite:///{tmp}/r.db"
        t0 = time.perf_counter()
        run_bench(suite=args.suite, methods=["corelnav"], episodes=args.episodes, seed=0, workers=workers, executor="local",
                  scheduler=None, db=db, logs_dir=f"{tmp}/logs", sizes=[None], ticks=None, embedder=args.embedder, overrides={},
                  json_path=None, md_path=None)
        wall = time.perf_counter() - t0
        rows = store.load_episodes(store.open_store(db))
        prof = None if args.no_profile else profile(args.suite, args.profile_index, args.profile_ticks, args.embedder, f"{tmp}/profile")
    fig = figures(rows, wall)
    if fig["failed"]:
        first = next((r.get("error") or "" for r in rows if r["status"] != "ok"), "").strip().splitlines()
        print(f"{fig['failed']} of {len(rows)} episodes failed (not counted): {first[0] if first else 'no error recorded'}", file=sys.stderr)
    print(json.dumps({
        "benchmark": "throughput",
        "suite": args.suite,
        "method": "corelnav",
        "embedder": args.embedder,
        "workers": workers,
        **machine,
        **fig,
        "target_episodes_per_hour": TARGET_EPISODES_PER_HOUR,
        "target_min_episodes": MIN_EPISODES,
        "profile": prof,
    }, separators=(",", ":")))


if __name__ == "__main__":
    main()
