"""``make live-demo``: the shipped robot mission runs live against the simulated team and replays.

The mission file is the one in ``missions/``, moved to a free loopback port (and the
hash embedder, for speed); ``tools/live_demo.py`` starts the team, runs ``corelnav
live`` and checks the log with ``corelnav replay --check``.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from engine.events.log import read_log
from engine.events.types import FrameObserved, GoalStatusReported

pytest.importorskip("zenoh")
ROOT = Path(__file__).resolve().parents[2]


def test_the_robot_demo_mission_runs_live_and_replays(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    d = json.loads((ROOT / "missions" / "robot-demo.json").read_text())
    assert d["backend"] == "robot" and d["bridge"]["robots"]
    d["bridge"]["endpoints"] = [f"tcp/127.0.0.1:{port}"]
    d["models"]["embedder"] = "hash"
    mission = tmp_path / "robot-demo.json"
    mission.write_text(json.dumps(d))
    out = tmp_path / "live.mcap"
    res = subprocess.run([sys.executable, "tools/live_demo.py", "--mission", str(mission), "--out", str(out), "--ticks", "8"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "after 8 ticks (0-7)" in res.stdout and "no divergence" in res.stdout
    events, _ = read_log(out)
    frames = [e for e in events if isinstance(e, FrameObserved)]
    assert {e.robot for e in frames} == {"r0", "r1"}
    assert all(e.camera.mount == "tf" for e in frames)  # the team publishes /tf_static
    assert any(isinstance(e, GoalStatusReported) and e.status == "accepted" for e in events)  # goals by Nav2's action
    info = subprocess.run([sys.executable, "-m", "corelnav.cli", "inspect", str(out), "--json"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    reports = json.loads(info.stdout)["goal_reports"]
    assert set(reports) == {"r0", "r1"} and all(c.get("accepted", 0) >= 1 for c in reports.values())
