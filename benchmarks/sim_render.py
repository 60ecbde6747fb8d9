"""Simulator speed: frames per second, panorama time, and a 600-tick two-robot episode.

Run: ``.venv/bin/python benchmarks/sim_render.py [--engine]``. Prints progress lines,
then one JSON object last. Single-threaded by construction (numpy elementwise ops; BLAS
threads pinned to 1 before numpy loads), so the numbers are per core.

The episode is driven by a scripted oracle loop (walk each robot to a success viewpoint
of one task with the grid planner, close the task, then wander to random goals, with a
panorama every 25 ticks) so it measures the simulator alone. ``--engine`` additionally
times ``engine.runtime.run_mission`` with the ``corelnav`` preset and the hashing
embedder (the full engine loop; model downloads are not needed).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from adapters.sim import (  # noqa: E402
    NavGrid,
    Scene,
    SimAdapter,
    generate_episode,
    render,
    render_panorama,
    world_of,
)
from engine.events.base import CameraIntrinsics, Event  # noqa: E402
from engine.events.types import ActionExecuted, CommandIssued, TaskClosed, Waypoint  # noqa: E402
from engine.mission import Mission  # noqa: E402


def fps(scene: Scene, w: int, h: int, n: int, rgb: bool = True) -> float:
    cam = CameraIntrinsics.from_hfov(w, h)
    world = scene.world
    room = max(world.rooms, key=lambda r: r.rect.area).interior
    x, y = (room.xmin + room.xmax) / 2, (room.ymin + room.ymax) / 2
    render(scene, x, y, 0.0, cam, rgb)
    t = time.perf_counter()
    for i in range(n):
        render(scene, x, y, i * 0.37, cam, rgb)
    return n / (time.perf_counter() - t)


def panorama_s(scene: Scene, w: int, h: int, n: int = 5) -> float:
    cam = CameraIntrinsics.from_hfov(w, h)
    room = max(scene.world.rooms, key=lambda r: r.rect.area).interior
    x, y = (room.xmin + room.xmax) / 2, (room.ymin + room.ymax) / 2
    t = time.perf_counter()
    for _ in range(n):
        render_panorama(scene, x, y, 0.0, cam, 12, True)
    return (time.perf_counter() - t) / n


def scripted_episode(mission: Mission, ticks: int = 600) -> dict[str, Any]:
    """Oracle driver: each robot reaches one task's viewpoint, then wanders."""
    t0 = time.perf_counter()
    sim = SimAdapter()
    log: list[Event] = list(sim.start(mission))
    grid = NavGrid(world_of(mission))
    gt = mission.ground_truth or {}
    rng = np.random.default_rng(mission.seed)
    free = np.argwhere(
        grid.free
        & (
            grid.labels
            == grid.labels[grid.cell(mission.robots[0].start.x, mission.robots[0].start.y)]
        )
    )
    todo = {r.id: t.id for r, t in zip(mission.robots, mission.tasks, strict=False)}
    goal: dict[str, tuple[float, float]] = {}
    for tick in range(1, ticks + 1):
        cmds: list[CommandIssued] = []
        for r in mission.robots:
            st = sim.robots[r.id].state
            if r.id not in goal:
                tid = todo.get(r.id)
                if tid is not None:
                    task = gt["tasks"][tid]
                    inst = [sim.world.obj(i) for i in task["instances"]] if sim.world else []
                    vps = np.array(task["success_viewpoints"])
                    near = np.array([min(_fp(o.box, x, y) for o in inst) for x, y in vps])
                    vps = vps[near <= 0.6] if (near <= 0.6).any() else vps
                    g = vps[int(np.argmin(((vps - [st.x, st.y]) ** 2).sum(1)))]
                else:
                    rc = free[int(rng.integers(len(free)))]
                    g = np.array(grid.xy(int(rc[0]), int(rc[1])))
                path = grid.plan((st.x, st.y), (float(g[0]), float(g[1])))
                goal[r.id] = (float(g[0]), float(g[1]))
                cmds.append(
                    CommandIssued(
                        robot=r.id,
                        kind="waypoint",
                        path=tuple(path or ()),
                        waypoint=Waypoint(x=float(g[0]), y=float(g[1])),
                        tick=tick,
                    )
                )
            if tick % 25 == 0:
                cmds.append(CommandIssued(robot=r.id, kind="panorama", tick=tick))
        out = sim.execute(cmds, tick)
        log += out
        for e in out:
            if isinstance(e, ActionExecuted) and e.action == "stop" and e.robot in goal:
                tid = todo.pop(e.robot, None)
                if tid is not None:
                    inst_ids = gt["tasks"][tid]["instances"]
                    best = min(
                        inst_ids,
                        key=lambda i: (
                            _fp(sim.world.obj(i).box, *goal[e.robot]) if sim.world else 0.0
                        ),
                    )
                    log.append(TaskClosed(task=tid, robot=e.robot, instance=best, tick=tick))
                del goal[e.robot]
    wall = time.perf_counter() - t0
    s = sim.score(mission, log)
    sim.close()
    return {
        "wall_s": round(wall, 3),
        "ticks": ticks,
        "events": len(log),
        "success": s["success"],
        "spl": round(s["spl"], 4),
        "P": round(s["P"], 2),
        "L": s["L"],
    }


def _fp(box: Any, x: float, y: float) -> float:
    dx = max(box.xmin - x, 0.0, x - box.xmax)
    dy = max(box.ymin - y, 0.0, y - box.ymax)
    return math.hypot(dx, dy)


def engine_episode(mission: Mission, ticks: int) -> dict[str, Any]:
    from adapters.models.embedders import HashingEmbedder
    from adapters.models.geometric import GeometricVerifier
    from adapters.models.parser import RuleParser
    from engine.gateway import Gateway
    from engine.policies.presets import make_policy, prepare_mission
    from engine.runtime import run_mission

    policy = make_policy("corelnav")
    m = prepare_mission(
        mission.model_copy(
            update={"models": mission.models.model_copy(update={"embedder": "hash"})}
        ),
        policy.config,
    )
    gw = Gateway([HashingEmbedder(), GeometricVerifier(), RuleParser()])
    t = time.perf_counter()
    res = run_mission(m, SimAdapter(), policy, gw, out=None, ticks=ticks)
    score = res.outcome.get("score") or {}
    return {
        "wall_s": round(time.perf_counter() - t, 3),
        "ticks": res.ticks,
        "reason": res.reason,
        "success": score.get("success"),
        "spl": score.get("spl"),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--engine", action="store_true", help="also time engine.runtime.run_mission")
    ap.add_argument("--engine-ticks", type=int, default=600)
    args = ap.parse_args()
    mission = generate_episode("mixed", 0, 0)
    scene = Scene(world_of(mission))
    res: dict[str, Any] = {"objects": len(scene.world.objects), "walls": len(scene.world.walls)}
    res["fps_160x120"] = round(fps(scene, 160, 120, 400), 1)
    res["fps_160x120_no_rgb"] = round(fps(scene, 160, 120, 400, rgb=False), 1)
    res["fps_640x480"] = round(fps(scene, 640, 480, 30), 1)
    res["fps_640x480_no_rgb"] = round(fps(scene, 640, 480, 30, rgb=False), 1)
    res["panorama_s_160x120"] = round(panorama_s(scene, 160, 120), 4)
    res["panorama_s_640x480"] = round(panorama_s(scene, 640, 480, 2), 4)
    print("render done", flush=True)
    res["episode_600_ticks_2_robots"] = scripted_episode(mission)
    print("scripted episode done", flush=True)
    if args.engine:
        try:
            res["engine_episode"] = engine_episode(mission, args.engine_ticks)
        except Exception as e:  # noqa: BLE001 - report, do not hide the render numbers
            res["engine_episode"] = {"error": f"{type(e).__name__}: {e}"}
    print(json.dumps(res, sort_keys=True))


if __name__ == "__main__":
    main()
