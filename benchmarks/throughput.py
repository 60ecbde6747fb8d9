"""Episodes per hour for `corelnav` on a suite (the mixed one by default), local pool.

Usage: python benchmarks/throughput.py [EPISODES] [WORKERS] [EMBEDDER] [SUITE]
Target (issue 6): at least 300 episodes per hour on this 2-core machine, for the mixed
suite. Each episode runs under its mission's budget (600 ticks; 900 in the large
suites, issue 13, whose rate is reported beside the small suites', not against the
target).
Only completed episodes count (a failed one is quick and would flatter the rate); how
many failed is printed beside. Prints its figures as JSON last.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from typing import Any

from corelnav.bench import store
from corelnav.bench.session import run_bench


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


def main() -> None:
    episodes = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    workers = int(sys.argv[2]) if len(sys.argv) > 2 else (os.cpu_count() or 1)
    embedder = sys.argv[3] if len(sys.argv) > 3 else "minilm"
    suite = sys.argv[4] if len(sys.argv) > 4 else "mixed"
    with tempfile.TemporaryDirectory() as tmp:
        db = f"sqlite:///{tmp}/r.db"
        t0 = time.perf_counter()
        run_bench(suite=suite, methods=["corelnav"], episodes=episodes, seed=0, workers=workers, executor="local",
                  scheduler=None, db=db, logs_dir=f"{tmp}/logs", sizes=[None], ticks=None, embedder=embedder, overrides={},
                  json_path=None, md_path=None)
        wall = time.perf_counter() - t0
        rows = store.load_episodes(store.open_store(db))
    fig = figures(rows, wall)
    if fig["failed"]:
        first = next((r.get("error") or "" for r in rows if r["status"] != "ok"), "").strip().splitlines()
        print(f"{fig['failed']} of {len(rows)} episodes failed (not counted): {first[0] if first else 'no error recorded'}", file=sys.stderr)
    print(json.dumps({
        "benchmark": "throughput",
        "suite": suite,
        "method": "corelnav",
        "embedder": embedder,
        "workers": workers,
        **fig,
        "target_episodes_per_hour": 300,
    }))


if __name__ == "__main__":
    main()
