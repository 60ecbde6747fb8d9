"""Episodes per hour for `corelnav` on the mixed suite (600-tick budget), local pool.

Usage: python benchmarks/throughput.py [EPISODES] [WORKERS] [EMBEDDER]
Target (issue 6): at least 300 episodes per hour on this 2-core machine.
Prints its figures as JSON last.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time

from corelnav.bench import store
from corelnav.bench.session import run_bench


def main() -> None:
    episodes = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    workers = int(sys.argv[2]) if len(sys.argv) > 2 else (os.cpu_count() or 1)
    embedder = sys.argv[3] if len(sys.argv) > 3 else "minilm"
    with tempfile.TemporaryDirectory() as tmp:
        db = f"sqlite:///{tmp}/r.db"
        t0 = time.perf_counter()
        run_bench(suite="mixed", methods=["corelnav"], episodes=episodes, seed=0, workers=workers, executor="local",
                  scheduler=None, db=db, logs_dir=f"{tmp}/logs", sizes=[None], ticks=600, embedder=embedder, overrides={},
                  json_path=None, md_path=None)
        wall = time.perf_counter() - t0
        rows = store.load_episodes(store.open_store(db))
    ticks = sum(r["ticks"] for r in rows)
    print(json.dumps({
        "benchmark": "throughput",
        "suite": "mixed",
        "method": "corelnav",
        "embedder": embedder,
        "episodes": len(rows),
        "workers": workers,
        "wall_s": round(wall, 2),
        "episodes_per_hour": round(3600.0 * len(rows) / wall, 1),
        "mean_episode_s": round(sum(r["wall_s"] for r in rows) / max(1, len(rows)), 2),
        "mean_ticks": round(ticks / max(1, len(rows)), 1),
        "target_episodes_per_hour": 300,
    }))


if __name__ == "__main__":
    main()
