"""VLN-Game's candidate identification (``verify.style = vln_game``), as specifications.

* the request is VLN-Game's: the instruction and the candidate's image — the top view
  with the candidate marked, and the first RGB frame it was detected in — and no
  instance table; the answer is "correct" or "incorrect";
* a "correct" is taken as it is (VLN-Game has no deterministic gate), provided it is
  about the candidate in the evidence;
* a whole vln-game-dual mission with the LLM verifier runs against a local server,
  survives a garbage and a late answer, counts the server's tokens, and replays offline.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from openai_stub import Reply, StubServer

from adapters.models.geometric import verify
from adapters.models.llm import VLN_SYSTEM, SchemaError, validate_vln_answer, vln_messages
from adapters.sim.episodes import generate_episode
from corelnav.backends import make_adapter
from corelnav.providers import build_gateway, models_info
from engine.events.log import read_log
from engine.events.types import FrameObserved, ModelRequested, ModelResponded, VerificationJudged
from engine.policies.presets import make_policy, policy_from_log
from engine.reducers import reduce
from engine.reducers.state import MissionState
from engine.replay import replay
from engine.runtime import run_mission

KEY = "sk-vln-test-key-4242"


def test_a_vln_game_answer_is_correct_or_incorrect_and_nothing_else() -> None:
    assert validate_vln_answer({"answer": "Correct"}, 7) == {"answer": "YES", "target_id": 7, "clauses": []}
    assert validate_vln_answer({"answer": "incorrect"}, 7)["answer"] == "NO"
    assert validate_vln_answer({"correctness": "correct"}, 7)["answer"] == "YES"  # VLN-Game's original field
    for bad in ({"answer": "maybe"}, {}, {"answer": None}):
        with pytest.raises(SchemaError):
            validate_vln_answer(bad, 7)


def test_the_prompt_has_the_instruction_and_two_images_and_no_instance_table() -> None:
    png = base64.b64encode(cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes()).decode()
    payload = {"task": {"id": "t1", "text": "the bed between a stool and a mirror", "target": "bed", "clauses": []},
               "target_id": 12, "instances": [{"id": 12, "category": "bed", "bbox": [0, 0, 0, 1, 1, 1]}],
               "style": "vln_game", "top_view_png_b64": png, "rgb_png_b64": png}
    system, user = vln_messages(payload)
    assert system["content"] == VLN_SYSTEM
    text = [p["text"] for p in user["content"] if p["type"] == "text"]
    assert text == ["Instruction: the bed between a stool and a mirror\nCandidate: object 12"]
    assert [p["type"] for p in user["content"]] == ["text", "image_url", "image_url"]
    assert "bbox" not in json.dumps(user)


class VLNGameLLM(StubServer):
    """Answers VLN-Game prompts geometrically from the request's evidence metadata; the
    first answer is garbage and the second comes too late."""

    def __init__(self) -> None:
        self.n = 0
        self.bodies: list[dict[str, Any]] = []
        super().__init__(self._respond)

    def _respond(self, body: dict[str, Any], headers: Mapping[str, str]) -> Reply:
        self.n += 1
        self.bodies.append(body)
        if self.n == 1:
            content, delay = "maybe it is, maybe not", 0.0
        else:
            verdict = verify(json.loads(body["metadata"]["corelnav_evidence"]))
            content = json.dumps({"answer": "correct" if verdict["answer"] == "YES" else "incorrect"})
            delay = 1.0 if self.n == 2 else 0.0
        usage = {"prompt_tokens": 200, "completion_tokens": 7}
        return 200, {"choices": [{"message": {"role": "assistant", "content": content}}], "usage": usage}, delay


@pytest.fixture()
def vln_llm() -> Any:
    server = VLNGameLLM()
    yield server
    server.close()


def test_vln_game_dual_with_an_llm_verifier_runs_survives_bad_answers_and_replays_offline(
    vln_llm: VLNGameLLM, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CORELNAV_TEST_VLN_KEY", KEY)
    m = generate_episode("mixed", 2, 0)  # about ten requests before the bed is accepted
    llm = m.models.llm.model_copy(update={"base_url": vln_llm.url, "model": "fake-vlm", "api_key_env": "CORELNAV_TEST_VLN_KEY",
                                          "timeout_s": 0.5, "max_retries": 0, "backoff_s": 0.0, "evidence_metadata": True})
    m = m.model_copy(update={"models": m.models.model_copy(update={"embedder": "hash", "verifier": "llm", "llm": llm})})
    out = tmp_path / "vln.mcap"
    result = run_mission(m, make_adapter(m), make_policy("vln-game-dual"), build_gateway(m.models), out=out, ticks=200,
                         models_info=models_info(m.models))
    events, report = read_log(out)
    assert not report.truncated
    requests = [e for e in events if isinstance(e, ModelRequested) and e.kind == "verify_relation"]
    answers = [e for e in events if isinstance(e, ModelResponded) and e.kind == "verify_relation"]
    assert len(requests) == len(answers) == vln_llm.n >= 3
    # what the model got: VLN-Game's prompt, two images, no instance table
    for body in vln_llm.bodies:
        system, user = body["messages"]
        assert system["content"] == VLN_SYSTEM
        assert [p["type"] for p in user["content"]] == ["text", "image_url", "image_url"]
        assert "bbox" not in json.dumps(body["messages"])
    assert all(r.payload["style"] == "vln_game" and "rgb_png_b64" in r.payload for r in requests)
    bad = [a for a in answers if not a.ok]
    assert any("schema violation" in (a.error or "") for a in bad) and any(a.transport_failure for a in bad)
    judged = [e for e in events if isinstance(e, VerificationJudged) and e.request_id]
    yes = [j for j in judged if j.gate]
    assert yes and all(j.answer == "YES" and j.clauses == () and "VLN-Game" in j.gate_reason for j in yes)
    assert result.outcome["tokens"] == sum(a.usage.get("prompt_tokens", 0) + a.usage.get("completion_tokens", 0) for a in answers) > 0
    assert KEY not in out.read_bytes().decode("latin-1")
    vln_llm.close()  # replay must not need the network
    assert replay(events, policy_from_log(events[0].preset, events[0].policy)).divergence is None


def test_the_candidate_image_is_the_first_frame_the_instance_was_detected_in(tmp_path: Path) -> None:
    m = generate_episode("mixed", 1, 0)
    m = m.model_copy(update={"models": m.models.model_copy(update={"embedder": "hash"})})
    out = tmp_path / "rgb.mcap"
    run_mission(m, make_adapter(m), make_policy("vln-game-dual"), build_gateway(m.models), out=out, ticks=30)
    events, _ = read_log(out)
    state = MissionState()
    first: dict[tuple[str, int], np.ndarray] = {}  # (view, instance) -> the frame that made it
    for e in events:
        before = {v.view_of: set(v.first_rgb) for v in state.views}
        state = reduce(state, e)
        if isinstance(e, FrameObserved):
            v = state.view(e.robot)
            for iid in set(v.first_rgb) - before[e.robot]:
                assert v.first_rgb[iid][1] is e.rgb and v.first_rgb[iid][0] == e.tick
                first[(e.robot, iid)] = e.rgb
    assert first
    for (robot, iid), rgb in first.items():  # later frames never replace it
        kept = state.view(robot).first_rgb.get(iid)
        assert kept is None or kept[1] is rgb
    # the shared preset keeps no frames
    shared = MissionState()
    out2 = tmp_path / "shared.mcap"
    run_mission(m, make_adapter(m), make_policy("corelnav"), build_gateway(m.models), out=out2, ticks=5)
    for e in read_log(out2)[0]:
        shared = reduce(shared, e)
    assert shared.first_rgb == {}
