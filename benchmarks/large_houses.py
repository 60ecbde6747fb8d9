"""Large homes (issue 13): generation time per episode and render speed, beside the
standard houses.

Run: ``.venv/bin/python benchmarks/large_houses.py [EPISODES]`` (default 10 per suite).
Prints progress lines, then one JSON object last. Single-threaded (BLAS threads pinned
to 1 before numpy loads), so the numbers are per core.

* ``generation``: seconds per episode of ``generate_episode`` (world, furniture, goals,
  success regions, ``L``, and every rejected world before the accepted one) for the
  large suites and their standard counterparts; the mean house area and rooms beside.
* ``render``: frames per second (160x120 RGB-D, the robots' camera) from the middle of
  the largest room and from a corridor, and seconds per 12-view panorama, in the first
  large house and in the first standard one (a large house has more walls and objects
  for every ray to test).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from adapters.sim import Scene, generate_episode, render, render_panorama, world_of  # noqa: E402
from engine.events.base import CameraIntrinsics  # noqa: E402
from engine.mission import Mission  # noqa: E402

PAIRS = (("objnav2", "objnav2-large"), ("mixed", "mixed-large"), ("relational", "relational-large"))


def generation(suite: str, n: int) -> tuple[dict[str, Any], Mission]:
    t = time.perf_counter()
    missions = [generate_episode(suite, i, 0) for i in range(n)]
    per = (time.perf_counter() - t) / n
    areas = [float(m.world["width"]) * float(m.world["depth"]) for m in missions if m.world]
    rooms = [len(m.world["rooms"]) for m in missions if m.world]
    return {
        "episodes": n,
        "s_per_episode": round(per, 4),
        "area_m2_mean": round(sum(areas) / len(areas), 1),
        "rooms_mean": round(sum(rooms) / len(rooms), 2),
    }, missions[0]


def render_speed(mission: Mission, frames: int = 200) -> dict[str, Any]:
    scene = Scene(world_of(mission))
    cam = CameraIntrinsics.from_hfov(160, 120)
    out: dict[str, Any] = {"walls": len(scene.world.walls), "objects": len(scene.world.objects)}
    for name, kind in (("largest_room", None), ("corridor", "corridor")):
        rooms = [r for r in scene.world.rooms if kind is None or r.type == kind]
        if not rooms:
            continue
        room = max(rooms, key=lambda r: r.rect.area).interior
        x, y = (room.xmin + room.xmax) / 2, (room.ymin + room.ymax) / 2
        render(scene, x, y, 0.0, cam, True)
        t = time.perf_counter()
        for i in range(frames):
            render(scene, x, y, i * 0.37, cam, True)
        out[f"fps_{name}"] = round(frames / (time.perf_counter() - t), 1)
        t = time.perf_counter()
        for _ in range(3):
            render_panorama(scene, x, y, 0.0, cam, 12, True)
        out[f"panorama_s_{name}"] = round((time.perf_counter() - t) / 3, 4)
    return out


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    res: dict[str, Any] = {"benchmark": "large_houses", "cpu_count": os.cpu_count(), "generation": {}, "render": {}}
    first: dict[str, Mission] = {}
    for small, large in PAIRS:
        for suite in (small, large):
            res["generation"][suite], first[suite] = generation(suite, n)
            print(f"generated {n} {suite} episodes", flush=True)
    res["render"]["mixed"] = render_speed(first["mixed"])
    res["render"]["mixed-large"] = render_speed(first["mixed-large"])
    print("render done", flush=True)
    print(json.dumps(res, sort_keys=True))


if __name__ == "__main__":
    main()
