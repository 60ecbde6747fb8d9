"""Our logs are standard MCAP: independent readers decode every message.

* npm ``@mcap/core`` (``tools/mcap-check/check.mjs``) decodes every message as JSON
  against its channel's ``jsonschema`` schema — no CoRelNav code involved.
* ``rerun mcap convert`` reads the file and turns every channel into a recording.

``make test`` installs the npm reader when npm is present; without node the first
check is skipped with its reason.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent.parent / "core"))
from core_doubles import ScriptedPolicy, WallAdapter, wall_mission  # noqa: E402

from adapters.models.embedders import HashingEmbedder  # noqa: E402
from engine.events.log import read_log  # noqa: E402
from engine.gateway import Gateway  # noqa: E402
from engine.runtime import run_mission  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CHECKER = ROOT / "tools" / "mcap-check"


@pytest.fixture(scope="module")
def log_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("interop") / "run.mcap"
    run_mission(wall_mission(), WallAdapter(), ScriptedPolicy(), Gateway([HashingEmbedder()]), out=out)
    return out


def test_npm_mcap_core_decodes_every_message(log_path: Path) -> None:
    node = shutil.which("node")
    if node is None or not (CHECKER / "node_modules" / "@mcap" / "core").exists():
        pytest.skip("node or tools/mcap-check/node_modules missing (make test installs them when npm exists)")
    out = subprocess.run([node, str(CHECKER / "check.mjs"), str(log_path)], capture_output=True, text=True, check=True)
    summary = json.loads(out.stdout)
    events, _ = read_log(log_path)
    assert summary["messages"] == len(events)
    assert summary["topics"] == {f"/corelnav/{k}": v for k, v in Counter(type(e).__name__ for e in events).items()}


def test_rerun_mcap_convert_reads_the_log(log_path: Path, tmp_path: Path) -> None:
    rerun = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    if not Path(rerun).exists():
        pytest.skip("rerun CLI not installed")
    rrd = tmp_path / "run.rrd"
    proc = subprocess.run([rerun, "mcap", "convert", str(log_path), "-o", str(rrd)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert rrd.stat().st_size > 0
    for topic in ("/corelnav/MissionStarted", "/corelnav/FrameObserved", "/corelnav/MissionEnded"):
        assert topic in proc.stderr + proc.stdout
