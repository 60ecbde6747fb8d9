"""``assign_frontiers``: the answer schema, the offline stand-in, and the LLM planner over HTTP.

The LLM planner runs a whole Co-NavGPT mission against a local OpenAI-compatible server
(127.0.0.1) that answers Co-NavGPT-style prompts and misbehaves on schedule: Co-NavGPT's
own text format instead of JSON, a late answer, a frontier that was not described. The
mission must go on (fallbacks recorded), count the tokens the server reports, and replay
from its log with the server gone.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from openai_stub import StubServer

from adapters.models.embedders import HashingEmbedder
from adapters.models.llm import LLMPlanner, plan_messages
from adapters.models.planner import (
    PlannerSchemaError,
    StandInPlanner,
    best_assignment,
    validate_assignment,
)
from adapters.sim.episodes import generate_episode
from corelnav.backends import make_adapter
from corelnav.providers import build_gateway, models_info
from engine.events.log import read_log
from engine.events.types import ModelRequested, ModelResponded, PlannerAnswerApplied
from engine.mission import LLMSpec
from engine.policies.presets import make_policy, policy_from_log
from engine.replay import replay
from engine.runtime import run_mission


def _payload(**over: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "tasks": ["find a bed"],
        "robots": [{"id": "r0", "x": 0.0, "y": 0.0, "previous": None}, {"id": "r1", "x": 10.0, "y": 0.0, "previous": None}],
        "frontiers": [
            {"id": 0, "x": 1.0, "y": 0.0, "cells": 90, "distance_m": {"r0": 1.0, "r1": 9.0}, "near": ["sofa"]},
            {"id": 1, "x": 9.0, "y": 0.0, "cells": 60, "distance_m": {"r0": 9.0, "r1": 1.0}, "near": ["bed", "nightstand"]},
            {"id": 2, "x": 5.0, "y": 5.0, "cells": 30, "distance_m": {"r0": None, "r1": 6.0}, "near": []},
        ],
        "objects": [{"category": "bed", "box": [9.0, 1.0, 11.0, 3.0]}],
    }
    base.update(over)
    return base


# ----------------------------------------------------------------------------- schema


def test_an_answer_names_known_robots_once_and_described_frontiers_only() -> None:
    ok = validate_assignment({"assignments": [{"robot": "r0", "frontier": "frontier_1"}, {"robot": "r1", "frontier": 0}]}, ["r0", "r1"], 2)
    assert ok == {"assignments": [{"robot": "r0", "frontier": 1}, {"robot": "r1", "frontier": 0}]}
    for bad, why in [
        ({}, "'assignments' list"),
        ({"assignments": [{"robot": "r9", "frontier": 0}]}, "unknown robot"),
        ({"assignments": [{"robot": "r0", "frontier": 0}, {"robot": "r0", "frontier": 1}]}, "assigned twice"),
        ({"assignments": [{"robot": "r0", "frontier": 2}]}, "not one of 0..1"),
        ({"assignments": [{"robot": "r0", "frontier": True}]}, "not one of"),
        ({"assignments": ["r0: frontier_1"]}, "not an object"),
    ]:
        with pytest.raises(PlannerSchemaError, match=why):
            validate_assignment(bad, ["r0", "r1"], 2)


# ----------------------------------------------------------------------------- the stand-in


def test_the_standin_sends_the_nearer_robot_towards_the_targets_category_and_the_other_elsewhere() -> None:
    planner = StandInPlanner(HashingEmbedder().embed)
    ans = planner.call("assign_frontiers", _payload())
    assert ans.ok
    assert ans.payload == {"assignments": [{"robot": "r0", "frontier": 0}, {"robot": "r1", "frontier": 1}]}
    # with the bed seen near the left frontier, r0 (nearer) takes it, r1 gets the other
    p = _payload()
    p["frontiers"][0]["near"], p["frontiers"][1]["near"] = ["bed"], []
    ans = planner.call("assign_frontiers", p)
    assert {a["robot"]: a["frontier"] for a in ans.payload["assignments"]}["r0"] == 0
    assert planner.call("assign_frontiers", p).payload == ans.payload  # deterministic


def test_the_standin_never_sends_a_robot_to_a_frontier_it_cannot_reach() -> None:
    scores = StandInPlanner(HashingEmbedder().embed).scores(_payload()["robots"], _payload()["frontiers"], ["find a bed"])
    assert not np.isfinite(scores[0, 2]) and np.isfinite(scores[1, 2])
    only_far = _payload(frontiers=[_payload()["frontiers"][2]])
    ans = StandInPlanner(HashingEmbedder().embed).call("assign_frontiers", only_far)
    assert ans.payload == {"assignments": [{"robot": "r1", "frontier": 0}]}
    # fewer frontiers than robots: each robot its own best, shared
    assert best_assignment(["a", "b"], np.array([[1.0], [2.0]])) == [{"robot": "a", "frontier": 0}, {"robot": "b", "frontier": 0}]


def test_the_standin_keeps_a_robot_on_its_previous_goal_when_the_rest_is_even() -> None:
    p = _payload()
    for f in p["frontiers"][:2]:
        f["near"] = []
        f["distance_m"] = {"r0": 3.0, "r1": 3.0}
    p["robots"][0]["previous"] = [9.2, 0.1]
    ans = StandInPlanner(HashingEmbedder().embed).call("assign_frontiers", p)
    assert {a["robot"]: a["frontier"] for a in ans.payload["assignments"]}["r0"] == 1


def test_a_malformed_request_is_an_answer_that_failed_not_a_crash() -> None:
    ans = StandInPlanner(HashingEmbedder().embed).call("assign_frontiers", {"tasks": []})
    assert not ans.ok and "bad assign_frontiers payload" in (ans.error or "")


def test_the_llm_prompt_has_co_navgpts_structure() -> None:
    system, user = plan_messages(_payload())
    assert '"assignments"' in system["content"]
    text = user["content"]
    for part in ("Tasks: find a bed", "Robots:", "- r0: (0.0, 0.0), previous goal none", "Objects:", "- bed [9.0, 1.0, 11.0, 3.0]",
                 "Frontiers:", "- 2: centroid (5.0, 5.0), 30 cells, distance r0: unreachable, r1: 6.0, near nothing"):
        assert part in text


# ----------------------------------------------------------------------------- over HTTP

KEY = "sk-planner-SECRET-7"
FRONTIER = re.compile(r"^- (\d+): centroid .* distance (.*), near", re.M)
ROBOT = re.compile(r"^- (r\d+): \(", re.M)


def _reachable_picks(text: str) -> list[dict[str, Any]]:
    """Each robot the first frontier it can reach that no robot took yet (else any it can reach)."""
    reach: dict[str, list[int]] = {r: [] for r in ROBOT.findall(text)}
    for k, dists in FRONTIER.findall(text):
        for part in dists.split(", "):
            r, d = part.split(": ")
            if d != "unreachable":
                reach[r].append(int(k))
    out, taken = [], set()
    for r, ks in reach.items():
        free = [k for k in ks if k not in taken] or ks
        if free:
            taken.add(free[0])
            out.append({"robot": r, "frontier": free[0]})
    return out


class PlannerLLM(StubServer):
    """Answers each robot a frontier it can reach, and misbehaves on requests 2, 3 and 4."""

    def __init__(self) -> None:
        self.n = 0
        self.faults: dict[str, int] = {"text": 0, "late": 0, "undescribed": 0, "ok": 0}
        self.prompts: list[str] = []
        super().__init__(self._respond)

    def _respond(self, body: dict[str, Any], headers: Mapping[str, str]) -> tuple[int, Any, float]:
        assert headers.get("Authorization") == f"Bearer {KEY}"
        self.n += 1
        text = body["messages"][1]["content"]
        self.prompts.append(text)
        robots, frontiers = ROBOT.findall(text), FRONTIER.findall(text)
        assert robots and frontiers, text
        delay = 0.0
        if self.n == 2:
            kind, content = "text", "robot_0: frontier_1\nrobot_1: frontier_0"  # Co-NavGPT's own format
        elif self.n == 3:
            kind, content, delay = "late", json.dumps({"assignments": []}), 1.0
        elif self.n == 4:
            kind, content = "undescribed", json.dumps({"assignments": [{"robot": robots[0], "frontier": len(frontiers) + 3}]})
        else:
            kind = "ok"
            content = json.dumps({"assignments": _reachable_picks(text)})
        self.faults[kind] += 1
        return 200, {"choices": [{"message": {"role": "assistant", "content": content}}],
                     "usage": {"prompt_tokens": 300, "completion_tokens": 12}}, delay


@pytest.fixture
def planner_llm(monkeypatch: pytest.MonkeyPatch) -> Iterator[PlannerLLM]:
    monkeypatch.setenv("CORELNAV_TEST_PLANNER_KEY", KEY)
    s = PlannerLLM()
    yield s
    s.close()


def test_co_navgpt_with_an_llm_planner_runs_a_whole_mission_survives_bad_answers_and_replays_offline(
    planner_llm: PlannerLLM, tmp_path: Path
) -> None:
    m = generate_episode("objnav2", 3, 0)  # five plans before both goals close
    llm = m.models.llm.model_copy(update={"base_url": planner_llm.url, "model": "fake-planner", "api_key_env": "CORELNAV_TEST_PLANNER_KEY",
                                          "timeout_s": 0.4, "max_retries": 0, "backoff_s": 0.0})
    m = m.model_copy(update={"models": m.models.model_copy(update={"embedder": "hash", "planner": "llm", "llm": llm})})
    policy = make_policy("co-navgpt")
    out = tmp_path / "planner.mcap"
    result = run_mission(m, make_adapter(m), policy, build_gateway(m.models), out=out, ticks=300, models_info=models_info(m.models))
    events, report = read_log(out)
    assert not report.truncated
    assert result.reason == "tasks_closed", result.outcome
    answers = [e for e in events if isinstance(e, ModelResponded) and e.kind == "assign_frontiers"]
    assert planner_llm.faults["ok"] >= 1 and all(v == 1 for k, v in planner_llm.faults.items() if k != "ok")
    assert all(a.provider == "llm" for a in answers)
    bad = [a for a in answers if not a.ok]
    assert any("schema violation" in (a.error or "") and "JSON" in (a.error or "") for a in bad)  # the text format
    assert any(a.transport_failure for a in bad)  # the late answer
    assert any("not one of" in (a.error or "") for a in bad)  # the undescribed frontier
    applied = [e for e in events if isinstance(e, PlannerAnswerApplied)]
    failed = {a.request_id for a in bad}
    assert any(a.request_id in failed and set(a.fallbacks) == {"r0", "r1"} for a in applied)
    # tokens: what the server reported, per request, summed over the episode
    assert result.outcome["tokens"] == sum(a.usage.get("prompt_tokens", 0) + a.usage.get("completion_tokens", 0) for a in answers) > 0
    assert result.outcome["score"]["tokens"] == result.outcome["tokens"]
    requests = [e for e in events if isinstance(e, ModelRequested) and e.kind == "assign_frontiers"]
    assert len(requests) == len(answers) == planner_llm.n
    assert KEY not in out.read_bytes().decode("latin-1")
    # `corelnav inspect` tells what the planner did and why robots fell back
    from corelnav.cli import log_summary

    summary = log_summary(str(out))["planner"]
    assert summary["requests"] == len(requests) and summary["failed_answers"] == len(bad) == 3
    assert summary["applied"] == len(applied)
    for robot in ("r0", "r1"):
        reasons = summary["fallbacks"][robot]
        assert sum(reasons.values()) == sum(robot in a.fallbacks for a in applied)
        assert any("not JSON" in why for why in reasons) and any("timeout" in why for why in reasons)
    planner_llm.close()  # replay must not need the network
    rep = replay(events, policy_from_log(events[0].preset, events[0].policy))
    assert rep.divergence is None


def test_a_planner_endpoint_that_is_down_is_a_recorded_transport_failure() -> None:
    spec = LLMSpec(base_url="http://127.0.0.1:9/v1", timeout_s=0.2, max_retries=0, backoff_s=0.0)
    ans = LLMPlanner(spec).call("assign_frontiers", _payload())
    assert not ans.ok and ans.transport_failure


def test_inspect_says_nothing_of_a_planner_where_none_was_asked() -> None:
    from corelnav.cli import log_summary

    golden = Path(__file__).resolve().parents[1] / "golden"
    assert "planner" not in log_summary(str(golden / "mixed-2-corelnav.mcap"))
    assert log_summary(str(golden / "objnav2-0-co-navgpt.mcap"))["planner"]["requests"] >= 1
