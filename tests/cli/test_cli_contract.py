"""The command line contract: exit codes, one-line errors, JSON fields (DESIGN.md)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from corelnav.cli import main

ROOT = Path(__file__).resolve().parents[2]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "corelnav.cli", *args], capture_output=True, text=True, cwd=ROOT)


@pytest.fixture(scope="module")
def mission_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("missions")
    res = CliRunner().invoke(main, ["episodes", "--suite", "mixed", "--episodes", "1", "--seed", "3", "--embedder", "hash", "--out", str(out)])
    assert res.exit_code == 0, res.output
    (path,) = sorted(out.glob("*.json"))
    return path


@pytest.fixture(scope="module")
def run_log(mission_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("logs") / "run.mcap"
    res = CliRunner().invoke(main, ["run", str(mission_file), "--out", str(log), "--ticks", "40", "--json"])
    assert res.exit_code == 0, res.output
    return log


def test_run_records_a_log_and_prints_its_digest(run_log: Path) -> None:
    res = CliRunner().invoke(main, ["inspect", str(run_log), "--json"])
    info = json.loads(res.output)
    for key in ("events", "ticks", "digest", "outcome", "truncated", "recovered_events"):
        assert key in info
    assert info["truncated"] is False and info["recovered_events"] == 0
    assert info["ended"] in ("budget", "tasks_closed")
    assert info["ticks"] == 40 if info["ended"] == "budget" else info["ticks"] < 40  # --ticks 40: ticks 0..39
    assert info["last_tick"] == info["ticks"] - 1
    assert set(info["outcome"]["tasks"]) == {"t0", "t1"}
    assert "spl" in info["outcome"]["score"] and "success" in info["outcome"]["score"]


def test_replay_check_json_reports_no_divergence(run_log: Path) -> None:
    res = CliRunner().invoke(main, ["replay", str(run_log), "--check", "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    assert info["divergence"] is None
    assert info["digest"] == json.loads(CliRunner().invoke(main, ["inspect", str(run_log), "--json"]).output)["digest"]


def test_replay_reports_where_its_time_went(run_log: Path) -> None:
    """Decode, fold and policy seconds (issue 12): the policy part is zero without --check."""
    checked = json.loads(CliRunner().invoke(main, ["replay", str(run_log), "--check", "--json"]).output)["time_s"]
    assert set(checked) == {"decode", "fold", "policy"}
    assert checked["decode"] > 0.0 and checked["fold"] > 0.0 and checked["policy"] > 0.0
    folded = json.loads(CliRunner().invoke(main, ["replay", str(run_log), "--json"]).output)["time_s"]
    assert folded["policy"] == 0.0
    text = CliRunner().invoke(main, ["replay", str(run_log), "--check"]).output
    assert "time: decode " in text and ", policy " in text


def test_replay_with_an_altered_setting_exits_1_and_names_the_decision(run_log: Path) -> None:
    res = CliRunner().invoke(main, ["replay", str(run_log), "--check", "--json", "--set", "planning.node_spacing_m=0.5"])
    assert res.exit_code == 1
    div = json.loads(res.output)["divergence"]
    assert div is not None and {"tick", "event", "expected", "actual"} <= set(div)


def test_inspect_of_a_truncated_log_reports_the_loss(run_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    data = run_log.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    res = CliRunner().invoke(main, ["inspect", str(cut), "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    assert info["truncated"] is True and info["recovered_events"] > 0 and info["bytes_discarded"] > 0


@pytest.mark.parametrize(
    ("content", "args", "fragment"),
    [
        (None, ["inspect"], "not found"),
        (b"", ["inspect"], "empty"),
        (b"PK\x03\x04 a zip, not a log", ["replay", "--check"], "not an MCAP file"),
        (b'{"name": "m", "instruction": "find a sofa", "robots": [], "tasks": []}', ["run"], "robots"),
        (b'{"name": 3, "instruction": "find a sofa"', ["run"], "not valid JSON"),
        (b'{"name": "m", "instruction": "x", "robots": [{"id": "r0", "start": {"x": 0, "y": 0}}], "colour": 1}', ["run"], "colour"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, content: bytes | None, args: list[str], fragment: str) -> None:
    path = tmp_path / ("x.mcap" if args[0] != "run" else "m.json")
    if content is not None:
        path.write_bytes(content)
    proc = _cli(*args[:1], str(path), *args[1:])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert fragment in lines[0] and str(path.name) in lines[0]


def test_unknown_set_key_and_preset_are_bad_input(mission_file: Path) -> None:
    proc = _cli("run", str(mission_file), "--set", "joint.w_zz=1", "--ticks", "2")
    assert proc.returncode == 2 and "joint.w_zz" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    proc = _cli("run", str(mission_file), "--policy", "telepathy", "--ticks", "2")
    assert proc.returncode == 2 and "telepathy" in proc.stderr


def test_unknown_category_in_an_instruction_is_bad_input(tmp_path: Path, mission_file: Path) -> None:
    m = json.loads(mission_file.read_text())
    m["tasks"] = []
    m["instruction"] = "find the hoverboard next to a sofa"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(m))
    proc = _cli("run", str(bad), "--ticks", "3")
    assert proc.returncode == 2, proc.stderr
    assert "hoverboard" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_debug_shows_the_traceback(tmp_path: Path) -> None:
    proc = _cli("--debug", "inspect", str(tmp_path / "missing.mcap"))
    assert proc.returncode == 2 and "Traceback" in proc.stderr


@pytest.mark.parametrize("embedder", ["hash", "minilm"])
def test_same_mission_same_digest_across_processes_and_hash_seeds(tmp_path: Path, mission_file: Path, embedder: str) -> None:
    m = json.loads(mission_file.read_text())
    m["models"]["embedder"] = embedder
    path = tmp_path / "m.json"
    path.write_text(json.dumps(m))
    digests = set()
    store = {"CORELNAV_CACHE_DIR": str(tmp_path / "cache")}  # MiniLM's vector store, empty at first
    procs = []  # both processes at once: two cores, half the wall time
    for seed, extra in (("0", {"CORELNAV_NO_VECTOR_STORE": "1"}), ("4242", store)):  # one computes all, one fills the store
        env = dict(__import__("os").environ, PYTHONHASHSEED=seed, **extra)
        procs.append(subprocess.Popen([sys.executable, "-m", "corelnav.cli", "run", str(path), "--ticks", "25", "--json",
                                       "--out", str(tmp_path / f"{seed}.mcap")],
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env))
    for proc in procs:
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err
        digests.add(json.loads(out)["digest"])
    assert len(digests) == 1
    if embedder == "minilm":  # every vector from the store, torch unimportable: the same run again
        fake = tmp_path / "no-torch" / "torch"
        fake.mkdir(parents=True)
        (fake / "__init__.py").write_text("raise ImportError('a run served by the vector store imports no torch')\n")
        env = dict(__import__("os").environ, PYTHONHASHSEED="99", PYTHONPATH=str(fake.parent), **store)
        proc = subprocess.run([sys.executable, "-m", "corelnav.cli", "run", str(path), "--ticks", "25", "--json",
                               "--out", str(tmp_path / "served.mcap")], capture_output=True, text=True, cwd=ROOT, env=env, timeout=600)
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout)["digest"] in digests
    if embedder == "hash":  # a fork in another hash seed, from the run's snapshots, is the same run again
        env = dict(__import__("os").environ, PYTHONHASHSEED="777")
        proc = subprocess.run([sys.executable, "-m", "corelnav.cli", "whatif", str(tmp_path / "0.mcap"), "--from-tick", "17",
                               "--json", "--out", str(tmp_path / "fork.mcap")], capture_output=True, text=True, cwd=ROOT, env=env,
                              timeout=600)
        assert proc.returncode == 0, proc.stderr
        info = json.loads(proc.stdout.strip().splitlines()[-1])
        assert info["timing"]["snapshot_tick"] == 10 and info["digest"] in digests


def test_inspect_timeline_explains_each_verdict(run_log: Path) -> None:
    info = json.loads(CliRunner().invoke(main, ["inspect", str(run_log), "--json"]).output)
    verdicts = [s for steps in info["timelines"].values() for s in steps if s["what"] == "verdict"]
    assert verdicts, "the run made no verification"
    for v in verdicts:
        assert v["answer"] in ("YES", "NO", "UNCERTAIN") and isinstance(v["gate"], bool) and v["why"]
    text = CliRunner().invoke(main, ["inspect", str(run_log), "--timeline"]).output
    assert "verdict" in text and "gate=" in text


def test_protocol_is_how_the_tasks_reach_the_method_and_the_log_records_it(mission_file: Path, tmp_path: Path) -> None:
    """``--protocol sequential`` gives any preset the paper's protocol for external
    baselines (one task, the next after it closed); ``--protocol pool`` gives co-navgpt
    CoRelNav's shared pool; without it each preset keeps its own."""
    from engine.events.log import read_log
    from engine.events.types import TasksRegistered

    def registered(*args: str) -> tuple[str, list[list[str]]]:
        log = tmp_path / f"{'-'.join(args) or 'default'}.mcap"
        res = CliRunner().invoke(main, ["run", str(mission_file), "--out", str(log), "--ticks", "2", *args])
        assert res.exit_code == 0, res.output
        events, _ = read_log(log)
        return events[0].policy["tasks"]["protocol"], [[t.id for t in e.tasks] for e in events if isinstance(e, TasksRegistered)]

    assert registered() == ("pool", [["t0", "t1"]])
    assert registered("--protocol", "sequential") == ("sequential", [["t0"]])
    assert registered("--policy", "co-navgpt") == ("sequential", [["t0"]])
    assert registered("--policy", "co-navgpt", "--protocol", "pool") == ("pool", [["t0", "t1"]])
    bad = CliRunner().invoke(main, ["run", str(mission_file), "--protocol", "relay", "--ticks", "2"])
    assert bad.exit_code == 2 and "relay" in bad.output
