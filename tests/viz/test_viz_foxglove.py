"""``corelnav export --foxglove``: originals copied, every added message valid Foxglove JSON.

The schemas are Foxglove's published ones from the npm package ``@foxglove/schemas``
(installed under tools/foxglove-schemas; 2.x ships them as a JS module, read through
``dump.cjs``). Without node or its node_modules the schema checks are skipped.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from corelnav.viz.commands import export
from corelnav.viz.foxglove import SECOND, foxglove_schemas

ROOT = Path(__file__).resolve().parents[2]
SCHEMAS_PKG = ROOT / "tools" / "foxglove-schemas"


def official(strip: bool = False) -> dict[str, dict[str, Any]]:
    node = shutil.which("node")
    if node is None or not (SCHEMAS_PKG / "node_modules" / "@foxglove" / "schemas").exists():
        pytest.skip("node or tools/foxglove-schemas/node_modules missing (cd tools/foxglove-schemas && npm ci)")
    args = [node, str(SCHEMAS_PKG / "dump.cjs"), *(["--strip"] if strip else [])]
    out = subprocess.run(args, capture_output=True, text=True, check=True, cwd=SCHEMAS_PKG)
    data: dict[str, dict[str, Any]] = json.loads(out.stdout)
    return data


def messages(path: Path) -> list[tuple[str, str, int, bytes]]:
    with open(path, "rb") as f:
        return [(s.name if s else "", c.topic, m.log_time, m.data) for s, c, m in make_reader(f).iter_messages(log_time_order=False)]


@pytest.fixture(scope="module")
def exported(viz_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fox") / "fox.mcap"
    res = CliRunner().invoke(export, ["--foxglove", str(viz_log), "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


def test_every_added_message_validates_against_foxglove_schemas(exported: Path) -> None:
    import jsonschema

    schemas = official()
    validators = {name: jsonschema.validators.validator_for(s)(s) for name, s in schemas.items()}
    counts: Counter[str] = Counter()
    for schema, _topic, _t, data in messages(exported):
        if schema.startswith("foxglove."):
            errors = sorted(validators[schema].iter_errors(json.loads(data)), key=str)
            assert not errors, f"{schema}: {errors[0].message} at {list(errors[0].absolute_path)}"
            counts[schema] += 1
    assert set(counts) == {"foxglove.Grid", "foxglove.SceneUpdate", "foxglove.FrameTransforms", "foxglove.CompressedImage"}


def test_embedded_schemas_are_the_published_ones(exported: Path) -> None:
    published = official(strip=True)
    for name, schema in foxglove_schemas().items():
        assert schema == published[name], f"{name}: vendored copy differs from @foxglove/schemas; regenerate it"
    with open(exported, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    for s in summary.schemas.values():
        if s.name.startswith("foxglove."):
            assert s.encoding == "jsonschema" and json.loads(s.data) == published[s.name]
    for c in summary.channels.values():
        assert c.message_encoding == "json"


def test_original_channels_are_copied_byte_for_byte_and_retimed(viz_log: Path, exported: Path) -> None:
    orig = [(t, d) for _s, t, _lt, d in messages(viz_log)]
    copied = [(t, lt, d) for s, t, lt, d in messages(exported) if s.startswith("corelnav.")]
    assert sorted((t, d) for t, _lt, d in copied) == sorted(orig)
    for _t, lt, d in copied:
        tick = json.loads(d)["tick"]
        assert tick * SECOND <= lt < (tick + 1) * SECOND


def test_scene_shows_robots_nodes_and_instances(exported: Path) -> None:
    scenes = [json.loads(d) for s, _t, _lt, d in messages(exported) if s == "foxglove.SceneUpdate"]
    ids = {e["id"] for e in scenes[-1]["entities"]}
    assert {"robot/r0", "robot/r1", "trajectory/r0", "topology", "instances", "goals"} <= ids
    inst = next(e for e in scenes[-1]["entities"] if e["id"] == "instances")
    assert inst["cubes"] and len(inst["cubes"]) == len(inst["texts"])
    # the verified target is drawn red somewhere in the mission
    reds = [c for s in scenes for e in s["entities"] if e["id"] == "instances" for c in e["cubes"] if c["color"]["r"] > 0.85 and c["color"]["g"] < 0.2]
    assert reds
    tfs = [json.loads(d) for s, _t, _lt, d in messages(exported) if s == "foxglove.FrameTransforms"]
    assert {(t["parent_frame_id"], t["child_frame_id"]) for t in tfs[-1]["transforms"]} >= {("map", "r0"), ("r0", "r0/camera")}


def test_export_needs_a_format_and_a_readable_log(viz_log: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(export, [str(viz_log), "--out", str(tmp_path / "x.mcap")])
    assert res.exit_code == 2 and "--foxglove" in res.output
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    res = CliRunner().invoke(export, ["--foxglove", str(bad), "--out", str(tmp_path / "y.mcap")])
    assert res.exit_code == 2 and "not an MCAP file" in res.output


def test_export_of_a_truncated_log(truncated_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "cut-fox.mcap"
    res = CliRunner().invoke(export, ["--foxglove", str(truncated_log), "--out", str(out)])
    assert res.exit_code == 0, res.output
    kinds = Counter(s for s, _t, _lt, _d in messages(out))
    assert kinds["foxglove.SceneUpdate"] > 0 and kinds["corelnav.FrameObserved"] > 0
