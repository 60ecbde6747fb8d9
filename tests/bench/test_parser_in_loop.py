"""The instruction parser in the bench's loop (issue 17, item 5), as specifications.

* a bench episode hands the engine the instruction only, and the engine parses it
  (``models.parser``, rules by default); ``--oracle-tasks`` hands it the structured tasks;
* the episode is scored against its ground-truth subtasks either way;
* parse accuracy: the episodes whose parsed tasks equal the ground truth (targets and
  clauses; ids and wording aside), shown in Table II's Parsed column.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from adapters.sim.episodes import generate_episode
from corelnav.bench.runner import Job, mission_for, parse_quality, run_job
from corelnav.bench.tables import build_tables, parse_accuracy, to_markdown
from engine.events.types import Clause, TaskSpec
from engine.reducers.state import Answer, MissionState, ModelCache


def _parsed(tasks: list[TaskSpec]) -> MissionState:
    answer = Answer(request_id="parse_instruction-0", kind="parse_instruction", attempt=0, ok=True,
                    payload={"tasks": [t.model_dump(mode="json") for t in tasks]})
    return MissionState(models=ModelCache(responses={answer.request_id: answer}))


TRUTH = [
    TaskSpec(id="t0", text="find a sofa", target="sofa"),
    TaskSpec(id="t1", text="the bed between a stool and a mirror", target="bed",
             clauses=(Clause(rho="c0", predicate="between", supports=("stool", "mirror")),)),
]


def test_a_parse_is_right_when_every_task_has_the_true_target_and_clauses_in_order() -> None:
    reworded = [replace_text(t, f"{t.text}, please") for t in TRUTH]
    assert parse_quality(TRUTH, _parsed(reworded), oracle=False)["ok"] is True
    wrong_support = [TRUTH[0], TRUTH[1].model_copy(update={"clauses": (Clause(rho="c0", predicate="between", supports=("stool", "lamp")),)})]
    assert parse_quality(TRUTH, _parsed(wrong_support), oracle=False)["ok"] is False
    wrong_predicate = [TRUTH[0], TRUTH[1].model_copy(update={"clauses": (Clause(rho="c0", predicate="near", supports=("stool",)),)})]
    assert parse_quality(TRUTH, _parsed(wrong_predicate), oracle=False)["ok"] is False
    assert parse_quality(TRUTH, _parsed(TRUTH[::-1]), oracle=False)["ok"] is False  # order matters: it names the subtasks
    assert parse_quality(TRUTH, _parsed(TRUTH[:1]), oracle=False)["ok"] is False
    assert parse_quality(TRUTH, MissionState(), oracle=False) == {"oracle": False, "ok": False, "tasks": 0}  # never parsed
    assert parse_quality(TRUTH, MissionState(), oracle=True)["ok"] is None


def replace_text(t: TaskSpec, text: str) -> TaskSpec:
    return t.model_copy(update={"text": text})


def test_a_bench_episode_gets_the_instruction_only_unless_oracle_tasks() -> None:
    job = Job(suite="mixed", index=0, seed=0, n_robots=None, method="corelnav", embedder="hash")
    episode = generate_episode("mixed", 0, 0)
    parsed = mission_for(job)
    assert parsed.tasks == () and parsed.instruction == episode.instruction and parsed.ground_truth == episode.ground_truth
    assert mission_for(replace(job, oracle_tasks=True)).tasks == episode.tasks


def test_a_parsed_episode_is_scored_against_its_ground_truth_subtasks(tmp_path: Path) -> None:
    job = Job(suite="mixed", index=2, seed=0, n_robots=None, method="corelnav", embedder="hash", ticks=200)
    parsed = run_job(job)
    oracle = run_job(replace(job, oracle_tasks=True))
    assert parsed["status"] == oracle["status"] == "ok", (parsed.get("error"), oracle.get("error"))
    assert parsed["parse"] == {"oracle": False, "ok": True, "tasks": 2}  # the rule parser gets every generated instruction
    assert oracle["parse"]["ok"] is None
    assert set(parsed["score"]["tasks"]) == set(oracle["score"]["tasks"]) == {"t0", "t1"}
    assert parsed["score"]["success"] == oracle["score"]["success"]


def _ep(method: str, parse: dict[str, Any] | None, index: int) -> dict[str, Any]:
    return {"method": method, "suite": "mixed", "index": index, "seed": 0, "n_robots": 2, "mission_hash": f"h{index}", "status": "ok",
            "success": True, "spl": 0.5, "tokens": 0, "region": "same", "subtasks": [], "parse": parse, "config_hash": "c", "config": {}}


def test_parse_accuracy_is_the_share_of_parsed_episodes_that_match_and_oracle_episodes_count_in_neither() -> None:
    assert parse_accuracy(_ep("m", {"oracle": False, "ok": True}, 0)) == (1.0, 1.0)
    assert parse_accuracy(_ep("m", {"oracle": False, "ok": False}, 0)) == (0.0, 1.0)
    assert parse_accuracy(_ep("m", {"oracle": True, "ok": None}, 0)) == (0.0, 0.0)
    assert parse_accuracy(_ep("m", None, 0)) == (0.0, 0.0)
    eps = [_ep("m", {"oracle": False, "ok": i != 0}, i) for i in range(4)]
    tables = build_tables(eps)
    assert tables["table2"]["m"]["parse"] == 0.75
    assert "| Parsed |" in to_markdown(tables) and "| 0.750 |" in to_markdown(tables)
