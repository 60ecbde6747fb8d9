"""``corelnav view``: a valid .rrd with the documented entity tree, also from a truncated log."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from corelnav.viz.commands import view

EXPECTED = {
    "/world/map",
    "/world/robots/r0",
    "/world/robots/r0/trajectory",
    "/world/robots/r1/trajectory",
    "/world/frontiers",
    "/world/goals",
    "/world/topology/nodes",
    "/world/topology/edges",
    "/world/instances",
    "/world/instances/labels",
    "/fields/t0",
    "/cameras/r0/rgb",
    "/cameras/r0/depth",
    "/cameras/r0/panorama",
    "/verification/t0/log",
    "/verification/t0/evidence",
    "/readme",
}


def rerun_cli() -> str:
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    if not Path(exe).exists():
        pytest.skip("rerun CLI not installed (it comes with rerun-sdk)")
    return exe


def entity_paths(rrd: Path) -> set[str]:
    out = subprocess.run([rerun_cli(), "rrd", "print", str(rrd)], capture_output=True, text=True, check=True)
    return set(re.findall(r" - (/\S+) - data columns", out.stdout))


@pytest.fixture(scope="module")
def rrd(viz_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rrd") / "run.rrd"
    res = CliRunner().invoke(view, [str(viz_log), "--save", str(out)])
    assert res.exit_code == 0, res.output
    return out


def test_rrd_verifies(rrd: Path) -> None:
    proc = subprocess.run([rerun_cli(), "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_rrd_has_the_documented_entity_tree(rrd: Path) -> None:
    paths = entity_paths(rrd)
    missing = EXPECTED - paths
    assert not missing, f"missing entities {sorted(missing)}; got {sorted(paths)}"


def test_view_on_a_truncated_log(truncated_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "cut.rrd"
    res = CliRunner().invoke(view, [str(truncated_log), "--save", str(out)])
    assert res.exit_code == 0, res.output
    assert "truncated" in res.output
    subprocess.run([rerun_cli(), "rrd", "verify", str(out)], check=True, capture_output=True)
    assert {"/world/map", "/world/robots/r0/trajectory"} <= entity_paths(out)


def test_without_save_and_display_it_asks_for_save(viz_log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    res = CliRunner().invoke(view, [str(viz_log)])
    assert res.exit_code == 2
    assert "--save" in res.output


def test_missing_log_is_bad_input(tmp_path: Path) -> None:
    res = CliRunner().invoke(view, [str(tmp_path / "nope.mcap"), "--save", str(tmp_path / "x.rrd")])
    assert res.exit_code == 2
    assert "not found" in res.output
