"""The parent log the what-if tests fork: a two-robot ``mixed`` episode (hash embedder) run
for ``TICKS`` ticks through the command line, with its snapshots beside it (one per module)."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from corelnav.cli import main

TICKS = "45"


@pytest.fixture(scope="module")
def parent(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("whatif")
    res = CliRunner().invoke(main, ["episodes", "--suite", "mixed", "--episodes", "1", "--seed", "11", "--embedder", "hash", "--out", str(d)])
    assert res.exit_code == 0, res.output
    (mission,) = sorted(d.glob("*.json"))
    log = d / "parent.mcap"
    res = CliRunner().invoke(main, ["run", str(mission), "--out", str(log), "--ticks", TICKS])
    assert res.exit_code == 0, res.output
    return log
