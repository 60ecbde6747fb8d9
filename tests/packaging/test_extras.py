"""Optional extras: the base commands import none, and a command that needs one says which.

Each case runs ``corelnav`` in a fresh interpreter whose ``sys.modules`` blocks modules
(``sys.modules[name] = None`` makes ``import name`` fail, as if it were not installed),
so a heavy import added at the top of a module, or a missing ``require``, fails here.
``test_base_install.py`` checks the same against a real install without extras.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from corelnav.extras import EXTRAS, MissingExtra, available, require

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "golden"
LOG_A = GOLDEN / "mixed-2-corelnav.mcap"
LOG_B = GOLDEN / "relational-4-no-crossnode.mcap"
#: every extra's modules, and the big packages they pull in
HEAVY = tuple(sorted({m for mods in EXTRAS.values() for m in mods}
                     | {"dask", "sentence_transformers", "transformers", "pyarrow", "psycopg_binary"}))

_SHIM = r"""
import json, sys
block, args = json.loads(sys.argv[1]), json.loads(sys.argv[2])
for name in block:
    sys.modules[name] = None
from corelnav.cli import main
try:
    main(args, prog_name="corelnav")
finally:
    loaded = sorted(n for n, mod in list(sys.modules.items()) if mod is not None)
    print(json.dumps(loaded), file=sys.stderr)
"""


def _corelnav_modules(args: list[str], block: tuple[str, ...] = (), cwd: Path = ROOT) -> tuple[int, str, str, set[str]]:
    """Run ``corelnav ARGS`` with ``block`` unimportable; also return every module it loaded (dotted names)."""
    proc = subprocess.run([sys.executable, "-c", _SHIM, json.dumps(list(block)), json.dumps(args)],
                          capture_output=True, text=True, cwd=cwd)
    *err, loaded = proc.stderr.rstrip("\n").split("\n")
    return proc.returncode, proc.stdout, "\n".join(err), set(json.loads(loaded))


def _corelnav(args: list[str], block: tuple[str, ...] = (), cwd: Path = ROOT) -> tuple[int, str, str, set[str]]:
    """Run ``corelnav ARGS`` with ``block`` unimportable; also return the top-level modules it loaded."""
    rc, out, err, loaded = _corelnav_modules(args, block, cwd)
    return rc, out, err, {n.split(".")[0] for n in loaded}


@pytest.mark.parametrize(
    "args",
    [
        ["--help"],
        ["--version"],
        ["inspect", str(LOG_A), "--json"],
        ["replay", str(LOG_A), "--check", "--json"],
        ["diff", str(LOG_A), str(LOG_B), "--json"],
    ],
    ids=["help", "version", "inspect", "replay-check", "diff"],
)
def test_reading_commands_import_no_extra(args: list[str]) -> None:
    """Nothing blocked: the modules they load include none of an extra's."""
    rc, _out, err, loaded = _corelnav(args)
    assert rc == 0, err
    assert not loaded & set(HEAVY), f"corelnav {args[0]} imported {sorted(loaded & set(HEAVY))}"
    if args[0] in ("--help", "--version"):  # startup stays cheap: no policy, no image codec
        assert not loaded & {"scipy", "cv2", "pydantic"}, sorted(loaded & {"scipy", "cv2", "pydantic"})


#: what start-up of a reading command must not pay for (issue 12: <= 0.3 s of imports):
#: the reducers and the policies (scipy), the runtime and the live viewer (sockets, subprocesses)
NOT_FOR_READING = ("scipy", "engine.reducers", "engine.replay", "engine.runtime", "engine.policies.base",
                   "engine.policies.presets", "corelnav.providers", "corelnav.backends", "corelnav.viz.live", "adapters")


def _within(loaded: set[str], names: tuple[str, ...]) -> list[str]:
    return sorted(n for n in loaded if any(n == m or n.startswith(m + ".") for m in names))


@pytest.mark.parametrize(
    ("args", "allowed"),
    [
        (["--help"], ()),
        (["inspect", str(LOG_B)], ()),  # an intact log: its MissionEnded has the outcome, nothing is folded
        (["inspect", str(LOG_A), "--json"], ()),
        (["diff", str(LOG_A), str(LOG_B), "--json"], ("engine.replay",)),  # replay's _short, not its reducers
    ],
    ids=["help", "inspect", "inspect-json", "diff"],
)
def test_reading_commands_load_no_fold_no_policy_no_viewer(args: list[str], allowed: tuple[str, ...]) -> None:
    rc, _out, err, loaded = _corelnav_modules(args)
    assert rc == 0, err
    assert not (found := _within(loaded, tuple(m for m in NOT_FOR_READING if m not in allowed))), \
        f"corelnav {args[0]} imported {found}"
    if args[0] == "--help":
        assert not loaded & {"socket", "subprocess", "numpy", "mcap"}, sorted(loaded & {"socket", "subprocess", "numpy", "mcap"})


def test_the_image_codec_loads_only_for_png_payloads() -> None:
    """cv2 (slow to import) only when a PNG libpng must read is decoded or encoded, never for
    raw arrays; an older log holds PNG frames with row filters, so reading one does load it
    (the check sees the import; a log of this version's unfiltered frames does not, see
    tests/core/test_codec.py)."""
    code = """
import sys
import numpy as np
from engine.events.codec import decode_array, encode_array
from engine.events.log import read_log
raw = encode_array(np.arange(6, dtype=np.float32).reshape(2, 3))
assert raw["encoding"] == "raw" and decode_array(raw).shape == (2, 3)
print("cv2" in sys.modules)
read_log(sys.argv[1])
print("cv2" in sys.modules)
"""
    older = GOLDEN / "legacy" / "v1-mixed-2-corelnav.mcap"
    proc = subprocess.run([sys.executable, "-c", code, str(older)], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["False", "True"]


def test_base_commands_work_with_every_extra_blocked(tmp_path: Path) -> None:
    """inspect, replay --check, diff, export, figure, episodes and a hash-embedder run need no extra."""
    inspect_json = _corelnav(["inspect", str(LOG_A), "--json"], HEAVY)
    assert inspect_json[0] == 0, inspect_json[2]
    assert json.loads(inspect_json[1])["digest"] == (GOLDEN / "mixed-2-corelnav.digest").read_text().strip()
    replay = _corelnav(["replay", str(LOG_A), "--check", "--json"], HEAVY)
    assert replay[0] == 0 and json.loads(replay[1])["divergence"] is None, replay[2]
    for args in (
        ["diff", str(LOG_A), str(LOG_B)],
        ["export", "--foxglove", str(LOG_B), "--out", str(tmp_path / "fox.mcap")],
        ["figure", str(LOG_B), "--ticks", "5,20", "--out", str(tmp_path / "fig.png")],
        ["episodes", "--suite", "mixed", "--episodes", "1", "--seed", "2", "--embedder", "hash", "--out", str(tmp_path / "m")],
    ):
        rc, _out, err, _ = _corelnav(args, HEAVY)
        assert rc == 0, f"corelnav {' '.join(args)}: {err}"
    (mission,) = sorted((tmp_path / "m").glob("*.json"))
    rc, out, err, _ = _corelnav(["run", str(mission), "--ticks", "3", "--out", str(tmp_path / "r.mcap"), "--json"], HEAVY)
    assert rc == 0, err
    assert json.loads(out)["ticks"] == 3  # ticks 0, 1, 2


@pytest.mark.parametrize(
    ("extra", "block", "args"),
    [
        ("viz", ("rerun",), ["view", str(LOG_A), "--save", "{tmp}/x.rrd"]),
        ("sim", ("torch",), ["run", str(ROOT / "missions" / "demo.json"), "--ticks", "1", "--out", "{tmp}/x.mcap"]),
        ("robot", ("zenoh",), ["live", str(ROOT / "missions" / "demo.json"), "--ticks", "1", "--out", "{tmp}/x.mcap"]),
        ("robot", ("rosbags",), ["ingest", "{tmp}/bag", "--mission", str(ROOT / "missions" / "demo.json"), "--out", "{tmp}/x.mcap"]),
        ("bench", ("sqlalchemy",), ["report", "--db", "sqlite:///{tmp}/r.db"]),
        ("bench", ("distributed",), ["bench", "--suite", "mixed", "--methods", "corelnav", "--episodes", "1", "--executor", "dask",
                                     "--embedder", "hash", "--db", "sqlite:///{tmp}/r.db", "--logs", "{tmp}/logs"]),
        ("postgres", ("psycopg",), ["report", "--db", "postgresql+psycopg://nobody@127.0.0.1:1/none"]),
    ],
    ids=["view", "run-minilm", "live", "ingest", "report", "bench-dask", "report-postgres"],
)
def test_a_missing_extra_is_one_line_naming_it(tmp_path: Path, extra: str, block: tuple[str, ...], args: list[str]) -> None:
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    rc, _out, err, _ = _corelnav(args, block)
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"corelnav: error: 'corelnav {args[0]}' needs the {extra} extra")
    assert f"pip install 'corelnav[{extra}]'" in lines[0] and block[0] in lines[0]
    assert not list(tmp_path.iterdir()), "the command wrote something before it found the extra missing"


def test_require_and_available(monkeypatch: pytest.MonkeyPatch) -> None:
    assert available("json") and not available("no_such_module_xyz")
    monkeypatch.setitem(sys.modules, "rerun", None)
    assert not available("rerun")
    with pytest.raises(MissingExtra, match=r"needs the viz extra.*pip install 'corelnav\[viz\]'") as info:
        require("viz")
    assert info.value.exit_code == 2 and info.value.extra == "viz" and info.value.module == "rerun"
    with pytest.raises(KeyError):
        require("no-such-extra")
