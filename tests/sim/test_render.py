"""Depth is exact camera-z depth; instance ids are visible objects; frames are deterministic."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sim_scenes import box_world

from adapters.sim.generate import generate_world
from adapters.sim.render import Scene, panorama_yaws, render, render_panorama
from adapters.sim.world import Rect, footprint_distance, visible_from
from engine.events.base import CameraIntrinsics

CAM = CameraIntrinsics.from_hfov(160, 120)


@pytest.mark.parametrize("d", [0.7, 1.5, 3.0, 4.5])
@pytest.mark.parametrize("yaw_deg", [0.0, 90.0])
def test_wall_depth_is_camera_z_not_range(d: float, yaw_deg: float) -> None:
    cx, cy = (2.0, 5.0) if yaw_deg == 0.0 else (5.0, 2.0)
    yaw = math.radians(yaw_deg)
    if yaw_deg == 0.0:
        wall = Rect(cx + d, 0.5, cx + d + 0.1, 9.5)
    else:
        wall = Rect(0.5, cy + d, 9.5, cy + d + 0.1)
    f = render(Scene(box_world([], walls=[wall])), cx, cy, yaw, CAM, rgb=False)
    mid = f.depth[59:61]  # rows either side of the optical axis see the wall
    assert np.all(np.abs(mid.astype(int) - int(round(d * 1000))) <= 10)
    # off-centre columns: range differs from camera-z depth by more than the tolerance
    a = (0.0 - CAM.cx) / CAM.fx  # column 0 (ROS convention: its centre at u = 0)
    rng_edge = d * math.sqrt(1 + a * a)
    assert abs(rng_edge - d) > 0.02
    assert abs(int(f.depth[60, 0]) - d * 1000) <= 10
    assert np.all(f.instances == 0)


def test_out_of_range_reads_zero_and_floor_is_exact() -> None:
    f = render(Scene(box_world([], size=14.0)), 1.0, 7.0, 0.0, CAM, rgb=False)
    assert np.all(f.depth[58:62] == 0)  # far wall 13 m away: no return
    for v in (80, 100, 119):  # floor rows: t = h / b
        b = (v - CAM.cy) / CAM.fy
        t = CAM.height_m / b
        got = f.depth[v, 80] / 1000.0
        if CAM.depth_min_m <= t <= CAM.depth_max_m:
            assert abs(got - t) <= 0.001
        else:
            assert got == 0


def test_box_side_and_top_depth() -> None:
    # box 0.5 m tall, front face at x = 3, camera at x = 1 looking +x
    w = box_world([("cabinet", (3.0, 4.0, 0.0, 4.0, 6.0, 0.5))])
    f = render(Scene(w), 1.0, 5.0, 0.0, CAM, rgb=True)
    col = 80
    for v in range(60, 120):
        b = (v - CAM.cy) / CAM.fy
        z_at_face = CAM.height_m - 2.0 * b
        if 0.0 <= z_at_face <= 0.5:
            assert abs(f.depth[v, col] - 2000) <= 1 and f.instances[v, col] == 1
        elif z_at_face > 0.5:
            t_top = (CAM.height_m - 0.5) / b
            if t_top <= 3.0:  # top face hit before the back edge
                assert abs(f.depth[v, col] / 1000 - t_top) <= 0.001 and f.instances[v, col] == 1
    assert f.categories == {1: "cabinet"}
    assert f.rgb is not None and f.rgb.dtype == np.uint8 and f.rgb.shape == (120, 160, 3)


def test_occlusion_nearer_box_wins() -> None:
    w = box_world(
        [("sofa", (4.0, 4.0, 0.0, 5.0, 6.0, 2.0)), ("chair", (2.5, 4.8, 0.0, 3.0, 5.2, 1.0))]
    )
    f = render(Scene(w), 1.0, 5.0, 0.0, CAM, rgb=False)
    assert f.instances[100, 80] == 2 and abs(f.depth[100, 80] - 1500) <= 1
    assert f.instances[40, 80] == 1 and abs(f.depth[40, 80] - 3000) <= 1  # over the chair: the sofa


def test_every_instance_id_is_visible() -> None:
    w = generate_world(11)
    sc = Scene(w)
    rng = np.random.default_rng(0)
    cams = [CAM, CameraIntrinsics.from_hfov(64, 48)]
    checked = 0
    for _ in range(25):
        room = w.rooms[int(rng.integers(len(w.rooms)))].interior
        x, y = (
            rng.uniform(room.xmin + 0.3, room.xmax - 0.3),
            rng.uniform(room.ymin + 0.3, room.ymax - 0.3),
        )
        f = render(sc, x, y, float(rng.uniform(-math.pi, math.pi)), cams[checked % 2], rgb=False)
        for i in np.unique(f.instances):
            if i == 0:
                continue
            o = w.obj(int(i))
            assert f.categories[int(i)] == o.category
            # camera-z depth < depth_max, so the horizontal range is < depth_max / cos(hfov / 2)
            assert (
                float(footprint_distance(o.box, np.array([x]), np.array([y]))[0])
                <= CAM.depth_max_m / math.cos(math.radians(39.5)) + 1e-6
            )
            assert visible_from(w, o, np.array([x]), np.array([y]))[0]
            checked += 1
    assert checked > 10


def test_frames_are_byte_identical_and_panorama_has_12_views() -> None:
    w1, w2 = generate_world(5), generate_world(5)
    a = render(Scene(w1), 3.0, 3.0, 0.4, CAM)
    b = render(Scene(w2), 3.0, 3.0, 0.4, CAM)
    assert a.depth.tobytes() == b.depth.tobytes() and a.instances.tobytes() == b.instances.tobytes()
    assert a.rgb is not None and b.rgb is not None and a.rgb.tobytes() == b.rgb.tobytes()
    views = render_panorama(Scene(w1), 3.0, 3.0, 0.4, CAM, 12, rgb=False)
    assert len(views) == 12 and views[0][1].rgb is None
    yaws = panorama_yaws(0.4)
    gaps = [math.degrees((yaws[(i + 1) % 12] - yaws[i]) % (2 * math.pi)) for i in range(12)]
    assert np.allclose(gaps, 30.0)
