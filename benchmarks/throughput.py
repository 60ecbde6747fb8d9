"""Episodes per hour for `corelnav` on a suite (the mixed one by default), local pool.

Usage: python benchmarks/throughput.py [EPISODES] [WORKERS] [EMBEDDER] [SUITE]
                                       [--store off|fresh|warm] [--warm-seed S]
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

MiniLM's vector store (``adapters.models.vector_store``: the user's vectors, shared by
processes and runs) decides how many texts need a forward pass, so the store the bench
runs against is chosen, never the user's own (``--store``):

* ``off``    no store: each worker's memo alone (what a bench without the store did);
* ``fresh``  an empty store (the default): a new machine's first bench; the workers
             share what either computed;
* ``warm``   a store filled, untimed, by the same bench on other episodes (``--warm-seed``,
             default 1): a sweep on a machine that has run other sweeps of the suite.

The JSON says which, with the texts the episodes requested (``embed_texts``), how many
of them reached the model (``embedded``: the rows the bench added to the store; with
``off``, unknown) and ``reused_share`` = 1 - embedded / embed_texts, the share answered
without a forward pass (a worker's memo or the store). The profiled episode
runs with no store and an empty memo (a new machine's first episode), so its MiniLM share
is the most an episode pays.
"""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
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


def embed_texts(logs: str) -> int:
    """How many texts the episodes' ``embed_text`` requests carried (their logs under ``logs``)."""
    from engine.events.log import read_log
    from engine.events.types import ModelRequested

    n = 0
    for path in sorted(Path(logs).rglob("*.mcap")):
        for rec in read_log(path)[0]:
            e = getattr(rec, "event", rec)
            if isinstance(e, ModelRequested) and e.kind == "embed_text":
                n += len(e.payload.get("texts", ()))
    return n


def store_rows(path: Path) -> int:
    """Rows in a vector store file (0 where there is none)."""
    if not path.exists():
        return 0
    with sqlite3.connect(path) as db:
        return int(db.execute("SELECT COUNT(*) FROM vectors").fetchone()[0])


def use_store(mode: str, tmp: str) -> Path:
    """Point this process and the workers it spawns at the bench's own store (``mode``)."""
    from adapters.models import vector_store

    os.environ["CORELNAV_CACHE_DIR"] = f"{tmp}/cache"
    if mode == "off":
        os.environ[vector_store.OFF_ENV] = "1"
    else:
        os.environ.pop(vector_store.OFF_ENV, None)
    return Path(tmp) / "cache" / vector_store.FILE


def bench(suite: str, episodes: int, seed: int, workers: int, embedder: str, db: str, logs: str) -> float:
    """One timed ``corelnav bench`` of the ``corelnav`` method on a local pool; its wall time."""
    t0 = time.perf_counter()
    run_bench(suite=suite, methods=["corelnav"], episodes=episodes, seed=seed, workers=workers, executor="local",
              scheduler=None, db=db, logs_dir=logs, sizes=[None], ticks=None, embedder=embedder, overrides={},
              json_path=None, md_path=None)
    return time.perf_counter() - t0


def profile(suite: str, index: int, ticks: int | None, embedder: str, logs: str) -> dict[str, Any]:
    """One episode under cProfile, in a process warmed as a bench worker is (imports, model),
    every text embedded by a forward pass (no vector store)."""
    from adapters.models import vector_store
    from corelnav.bench.profile import profile_job
    from corelnav.bench.runner import Job, warm_worker

    os.environ[vector_store.OFF_ENV] = "1"
    warm_worker((embedder,))
    job = Job(suite=suite, index=index, seed=0, n_robots=None, method="corelnav", logs_dir=logs, ticks=ticks, embedder=embedder)
    return profile_job(job)


def parse(argv: Sequence[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description="Episodes per hour of a bench on this machine, and where an episode's time goes.")
    ap.add_argument("episodes", nargs="?", type=int, default=MIN_EPISODES)
    ap.add_argument("workers", nargs="?", type=int, default=None, help="default: the usable cores")
    ap.add_argument("embedder", nargs="?", default="minilm")
    ap.add_argument("suite", nargs="?", default="mixed")
    ap.add_argument("--store", choices=("off", "fresh", "warm"), default="fresh", help="MiniLM's vector store (default fresh: empty)")
    ap.add_argument("--warm-seed", type=int, default=1, help="--store warm: the seed of the untimed bench that fills it (default 1)")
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
        store_file = use_store(args.store, tmp)
        if args.store == "warm":
            bench(args.suite, args.episodes, args.warm_seed, workers, args.embedder, f"sqlite:///{tmp}/warm.db", f"{tmp}/warm-logs")
        rows_before = store_rows(store_file)
        db = f"sqlite:///{tmp}/r.db"
        wall = bench(args.suite, args.episodes, 0, workers, args.embedder, db, f"{tmp}/logs")
        rows = store.load_episodes(store.open_store(db))
        texts = embed_texts(f"{tmp}/logs")
        embedded = None if args.store == "off" else store_rows(store_file) - rows_before
        prof = None if args.no_profile else profile(args.suite, args.profile_index, args.profile_ticks, args.embedder, f"{tmp}/profile")
    vectors = {"store": args.store, **({"warm_seed": args.warm_seed} if args.store == "warm" else {}), "embed_texts": texts,
               "embedded": embedded, "reused_share": round(1.0 - embedded / texts, 3) if embedded is not None and texts else None}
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
        "vectors": vectors,
        "target_episodes_per_hour": TARGET_EPISODES_PER_HOUR,
        "target_min_episodes": MIN_EPISODES,
        "profile": prof,
    }, separators=(",", ":")))


if __name__ == "__main__":
    main()
