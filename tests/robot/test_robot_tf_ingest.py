"""Camera frames from tf: a foreign bag whose ``/tf_static`` puts the camera 0.3 m ahead of ``base_link``.

The bag is written with the ``mcap`` library's own Writer (ros2msg schemas, CDR
payloads), not rosbags, as a third-party recorder would. The frames are the simulator's,
rendered from the camera's true position; the bag's odometry is the robot's base, 0.3 m
behind it. The reference is the same frames published with the camera's own pose (no
offset to resolve): what the engine maps there is where the objects truly are in those
frames. With tf, the engine must place every instance within 2 cm of it; without tf it
falls back to the mission's mounting (the camera at the base), says so, and is wrong by
about the offset.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("rosbags")

from mcap.writer import CompressionType, Writer  # noqa: E402

from adapters.robot import messages as rm  # noqa: E402
from adapters.robot import tf as rtf  # noqa: E402
from adapters.robot.bag import BASE_NS  # noqa: E402
from adapters.robot.config import bridge_spec  # noqa: E402
from adapters.robot.keys import ros_topic  # noqa: E402
from adapters.robot.sim_team import observation_messages  # noqa: E402
from adapters.sim.adapter import SimAdapter  # noqa: E402
from adapters.sim.episodes import generate_episode  # noqa: E402
from corelnav.cli import main  # noqa: E402
from corelnav.ingest import ingest_bag  # noqa: E402
from engine.events.base import Pose  # noqa: E402
from engine.events.log import read_log  # noqa: E402
from engine.events.types import CommandIssued, FrameObserved  # noqa: E402
from engine.mission import Mission, save_mission  # noqa: E402
from engine.reducers import fold  # noqa: E402

AHEAD_M = 0.3
BASE = "r0/base_link"
OPTICAL = "r0/camera_optical_frame"
#: a turn on the spot, then a few steps and another look round: views from several places
SCRIPT = ["turn_left"] * 12 + ["forward"] * 4 + ["turn_right"] * 12


def robot_mission() -> Mission:
    m = generate_episode("objnav2", 0, 0)
    one = m.robots[:1]
    return m.model_copy(update={"backend": "robot", "robots": one, "budget_ticks": 200,
                                "models": m.models.model_copy(update={"embedder": "hash"}),
                                "bridge": {"robots": [{"id": one[0].id, "namespace": "r0", "base_frame": BASE}]}})


def simulated_frames(mission: Mission) -> list[FrameObserved]:
    """The camera's views: the simulator's robot stands where the camera is."""
    sim = SimAdapter()
    evs = sim.start(mission.model_copy(update={"backend": "sim"}))
    rid = mission.robots[0].id
    for tick, action in enumerate(SCRIPT, start=1):
        evs += sim.execute([CommandIssued(robot=rid, kind="action", action=action, tick=tick)], tick)
    sim.close()
    return [e for e in evs if isinstance(e, FrameObserved)]


def behind(p: Pose, d: float) -> Pose:
    return Pose(x=p.x - d * math.cos(p.yaw), y=p.y - d * math.sin(p.yaw), yaw=p.yaw)


def variant_store(ids_type: str) -> Any:
    """A Humble store, not the engine's, whose ``InstanceDetections`` has ``<ids_type> ids``."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(rm.INSTANCE_DETECTIONS_MSG.replace("uint16[] ids", f"{ids_type} ids"), rm.INSTANCE_DETECTIONS))
    return ts


def write_bag(path: Path, mission: Mission, frames: list[FrameObserved], base_offset: float, with_tf: bool,
              ids_type: str | None = None) -> Path:
    """A bag as a robot would record it: odometry of the base, frames, and maybe ``/tf_static``.

    ``ids_type``: the detector's message declares its ids so (``int32[]``, ``string[]``),
    with a definition and payloads of its own."""
    variant = variant_store(ids_type) if ids_type else None
    spec = bridge_spec(mission)
    link = spec.link(mission.robots[0].id)
    schemas: dict[str, int] = {}
    channels: dict[str, int] = {}
    with path.open("wb") as f:
        w = Writer(f, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="third-party recorder (test)")

        def put(topic: str, msgtype: str, msg: Any, t_ns: int, schema_name: str | None = None) -> None:
            ts = rm.typestore()
            if variant is not None and msgtype == rm.INSTANCE_DETECTIONS:
                ts = variant
                ids = [str(i) for i in msg.ids] if ids_type == "string[]" else np.asarray(msg.ids, np.int32)
                msg = ts.types[msgtype](header=msg.header, mask=msg.mask, ids=ids, categories=msg.categories, scores=msg.scores)
            if topic not in channels:
                text = str(ts.generate_msgdef(msgtype, ros_version=2)[0])
                name = schema_name or msgtype
                schemas.setdefault(name + text, w.register_schema(name, "ros2msg", text.encode()))
                channels[topic] = w.register_channel(topic, "cdr", schemas[name + text])
            w.add_message(channels[topic], t_ns, bytes(ts.serialize_cdr(msg, msgtype)), t_ns)

        if with_tf:
            mount = rtf.optical_mount_transform(AHEAD_M, mission.sensors.camera_height_m)
            put("/tf_static", rtf.TF_MESSAGE, rtf.tf_message([(BASE, OPTICAL, mount, BASE_NS)]), BASE_NS, "tf2_msgs/TFMessage")
        for ev in frames:
            stamp = int(ev.stamp_ns or 0) + BASE_NS
            shifted = ev.model_copy(update={"stamp_ns": stamp, "pose": behind(ev.pose, base_offset)})
            for stream, topic, typ, msg, t in observation_messages(shifted, link, spec.map_frame):
                if stream == "pose":
                    msg.child_frame_id = BASE
                # short type names, as some writers record them
                put(ros_topic(link.ns, topic), typ, msg, t, typ.replace("/msg/", "/"))
        w.finish()
    return path


def instances(log: Path) -> list[tuple[str, np.ndarray]]:
    events, _ = read_log(log)
    state = fold(events)
    return [(inst.category, np.array(inst.center[:2])) for inst in state.instances.values()]


def nearest(found: list[tuple[str, np.ndarray]], cat: str, xy: np.ndarray) -> float:
    return min((float(np.linalg.norm(xy - p)) for c, p in found if c == cat), default=math.inf)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[list[tuple[str, np.ndarray]], list[str]]]:
    d = tmp_path_factory.mktemp("tf")
    mission = robot_mission()
    frames = simulated_frames(mission)
    out: dict[str, tuple[list[tuple[str, np.ndarray]], list[str]]] = {}
    for name, offset, tf in (("reference", 0.0, False), ("tf", AHEAD_M, True), ("no_tf", AHEAD_M, False)):
        bag = write_bag(d / f"{name}.rec", mission, frames, offset, tf)  # no .mcap suffix: read by its magic
        notes: list[str] = []
        ingest_bag(bag, mission, d / f"{name}.mcap", notes=notes)
        out[name] = (instances(d / f"{name}.mcap"), notes)
    return out


def test_the_camera_is_placed_by_tf_static_within_2_cm(runs: dict) -> None:
    ref, _ = runs["reference"]
    got, notes = runs["tf"]
    assert len(ref) >= 3, "the script should see several objects"
    worst = max(nearest(got, cat, xy) for cat, xy in ref)
    assert worst <= 0.02, f"an instance is {worst:.3f} m from where the camera's true pose puts it"
    assert len(got) == len(ref)
    assert not any("no transform" in n for n in notes)


def test_without_tf_the_mounting_comes_from_the_mission_and_ingest_says_so(runs: dict) -> None:
    ref, _ = runs["reference"]
    got, notes = runs["no_tf"]
    assert any("no transform from r0/base_link to r0/camera_optical_frame" in n and "from the mission" in n for n in notes)
    assert len(notes) == 1  # said once, not per frame
    errors = [nearest(got, cat, xy) for cat, xy in ref]
    assert float(np.median(errors)) > 0.15  # the camera assumed at the base: about the 0.3 m offset off


def test_the_logged_camera_says_where_its_mounting_came_from(tmp_path: Path) -> None:
    mission = robot_mission()
    frames = simulated_frames(mission)[:3]
    bag = write_bag(tmp_path / "b.mcap", mission, frames, AHEAD_M, True)
    ingest_bag(bag, mission, tmp_path / "b_log.mcap")
    events, _ = read_log(tmp_path / "b_log.mcap")
    cams = [e.camera for e in events if isinstance(e, FrameObserved)]
    assert cams and all(c.mount == "tf" for c in cams)
    assert cams[0].forward_m == pytest.approx(AHEAD_M, abs=1e-9)
    assert cams[0].height_m == pytest.approx(mission.sensors.camera_height_m, abs=1e-9)
    assert cams[0].pitch == pytest.approx(0.0, abs=1e-9) and cams[0].yaw == pytest.approx(0.0, abs=1e-9)


def test_a_compatible_definition_ingests_and_an_incompatible_one_exits_2_naming_topic_and_field(tmp_path: Path) -> None:
    mission = robot_mission()
    mfile = tmp_path / "m.json"
    save_mission(mission, mfile)
    frames = simulated_frames(mission)[:4]
    wide = write_bag(tmp_path / "wide", mission, frames, AHEAD_M, True, ids_type="int32[]")
    res = CliRunner().invoke(main, ["ingest", str(wide), "--mission", str(mfile), "--out", str(tmp_path / "w.mcap"), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["ticks"] == 4  # ticks 0..3, one per frame
    bad = write_bag(tmp_path / "bad.mcap", mission, frames, AHEAD_M, True, ids_type="string[]")
    res = CliRunner().invoke(main, ["ingest", str(bad), "--mission", str(mfile), "--out", str(tmp_path / "b.mcap")])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    assert "/r0/corelnav/detections" in lines[0] and "field ids" in lines[0]
    assert "string[]" in lines[0] and "uint16[]" in lines[0]
    assert not (tmp_path / "b.mcap").exists()  # nothing half-written


def test_a_bag_that_ends_says_so_and_counts_its_ticks(tmp_path: Path) -> None:
    mission = robot_mission()
    mfile = tmp_path / "m.json"
    save_mission(mission, mfile)
    bag = write_bag(tmp_path / "short.mcap", mission, simulated_frames(mission)[:6], AHEAD_M, True)
    res = CliRunner().invoke(main, ["ingest", str(bag), "--mission", str(mfile), "--out", str(tmp_path / "s.mcap")])
    assert res.exit_code == 0, res.output
    assert "the bag ended (input_ended) after 6 ticks (0-5)" in res.output
    info = json.loads(CliRunner().invoke(main, ["inspect", str(tmp_path / "s.mcap"), "--json"]).output)
    assert info["ended"] == "input_ended" and info["ticks"] == 6 and info["last_tick"] == 5
