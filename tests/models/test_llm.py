"""LLM providers over real HTTP against a local OpenAI-compatible server (127.0.0.1, port 0)."""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from typing import Any

import pytest
from openai_stub import StubServer

from adapters.models.llm import ChatClient, LLMParser, LLMVerifier, extract_json
from engine.events.types import Clause, TaskSpec
from engine.mission import LLMSpec

KEY = "sk-test-SECRET-0123456789"
TASK = TaskSpec(id="t0", text="the bed near a lamp", target="bed", clauses=(Clause(rho="c0", predicate="near", supports=("lamp",)),))
PAYLOAD = {
    "task": TASK.model_dump(mode="json"),
    "target_id": 10,
    "instances": [
        {"id": 10, "category": "bed", "bbox": [0, 0, 0, 1, 2, 0.6], "z_range": [0, 0.6], "target": True},
        {"id": 4, "category": "lamp", "bbox": [1.2, 0, 0, 1.5, 0.3, 1.5], "z_range": [0, 1.5], "target": False},
    ],
    "roi": {},
    "aggregated": False,
    "image_png_b64": "iVBORw0KGgo=",
}
GOOD = {"answer": "YES", "target_id": 10, "clauses": [{"rho": "c0", "support_ids": [4], "verdict": "YES"}]}


def completion(content: str, usage: dict[str, int] | None = None) -> dict[str, Any]:
    return {"choices": [{"message": {"role": "assistant", "content": content}}], "usage": usage or {"prompt_tokens": 120, "completion_tokens": 30, "total_tokens": 150}}


class Server(StubServer):
    """Scripted responses: each entry is (status, body dict or text, delay seconds)."""

    def __init__(self) -> None:
        self.script: list[tuple[int, Any, float]] = []
        self.seen: list[dict[str, Any]] = []
        self.auth: list[str | None] = []
        super().__init__(self._respond)

    def _respond(self, body: dict[str, Any], headers: Mapping[str, str]) -> tuple[int, Any, float]:
        self.seen.append(body)
        self.auth.append(headers.get("Authorization"))
        return self.script.pop(0) if self.script else (500, "script exhausted", 0.0)


@pytest.fixture
def server(monkeypatch: pytest.MonkeyPatch) -> Iterator[Server]:
    monkeypatch.setenv("CORELNAV_TEST_KEY", KEY)
    s = Server()
    yield s
    s.close()


def spec(server: Server, **kw: Any) -> LLMSpec:
    base = {"base_url": server.url, "model": "qwen-test", "api_key_env": "CORELNAV_TEST_KEY", "timeout_s": 0.3, "max_retries": 2, "backoff_s": 0.5}
    base.update(kw)
    return LLMSpec(**base)


def verifier(server: Server, **kw: Any) -> tuple[LLMVerifier, list[float]]:
    sleeps: list[float] = []
    return LLMVerifier(spec(server, **kw), sleep=sleeps.append), sleeps


def no_key(ans: Any) -> None:
    assert KEY not in json.dumps(ans.payload) and KEY not in (ans.error or "") and KEY not in json.dumps(ans.usage)


def test_success_with_code_fence_counts_tokens_and_sends_key_only_in_header(server: Server) -> None:
    server.script = [(200, completion("```json\n" + json.dumps(GOOD) + "\n```"), 0.0)]
    v, sleeps = verifier(server)
    ans = v.call("verify_relation", PAYLOAD)
    assert ans.ok and ans.payload == GOOD and not ans.transport_failure
    assert ans.usage == {"prompt_tokens": 120, "completion_tokens": 30, "total_tokens": 150}
    assert sleeps == [] and server.auth == [f"Bearer {KEY}"]
    req = server.seen[0]
    assert req["model"] == "qwen-test" and req["response_format"] == {"type": "json_object"}
    user = req["messages"][1]["content"]
    assert user[1]["image_url"]["url"].startswith("data:image/png;base64,")
    assert "rho=c0: near(bed, lamp)" in user[0]["text"] and KEY not in json.dumps(req)
    no_key(ans)


def test_429_and_500_are_retried_with_exponential_backoff(server: Server) -> None:
    server.script = [(429, {"error": "slow down"}, 0.0), (500, {"error": "oops"}, 0.0), (200, completion(json.dumps(GOOD)), 0.0)]
    v, sleeps = verifier(server)
    ans = v.call("verify_relation", PAYLOAD)
    assert ans.ok and len(server.seen) == 3 and sleeps == [0.5, 1.0]


def test_exhausted_retries_are_a_transport_failure(server: Server) -> None:
    server.script = [(503, {"error": f"bad key {KEY}"}, 0.0)] * 3
    v, sleeps = verifier(server)
    ans = v.call("verify_relation", PAYLOAD)
    assert not ans.ok and ans.transport_failure and "HTTP 503" in (ans.error or "")
    assert len(server.seen) == 3 and sleeps == [0.5, 1.0]
    no_key(ans)  # scrubbed even when the server echoes it


def test_timeouts_are_transport_failures(server: Server) -> None:
    server.script = [(200, completion(json.dumps(GOOD)), 0.8)] * 2
    v, _ = verifier(server, max_retries=1)
    ans = v.call("verify_relation", PAYLOAD)
    assert not ans.ok and ans.transport_failure and "timeout" in (ans.error or "")


def test_connection_refused_is_a_transport_failure(server: Server) -> None:
    url = server.url
    server.close()
    sleeps: list[float] = []
    v = LLMVerifier(LLMSpec(base_url=url, api_key_env="CORELNAV_TEST_KEY", timeout_s=0.3, max_retries=1, backoff_s=0.1), sleep=sleeps.append)
    ans = v.call("verify_relation", PAYLOAD)
    assert ans.transport_failure and sleeps == [0.1]


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("I think yes", "not JSON"),
        ('{"answer": "PERHAPS", "target_id": 10, "clauses": []}', "answer must be"),
        ('{"answer": "YES", "clauses": []}', "target_id"),
        ('{"answer": "YES", "target_id": 10, "clauses": [{"rho": "c0", "support_ids": "4", "verdict": "YES"}]}', "support_ids"),
    ],
)
def test_malformed_or_invalid_json_is_a_non_transport_error(server: Server, content: str, needle: str) -> None:
    server.script = [(200, completion(content, {"prompt_tokens": 7, "completion_tokens": 3}), 0.0)]
    v, sleeps = verifier(server)
    ans = v.call("verify_relation", PAYLOAD)
    assert not ans.ok and not ans.transport_failure and needle in (ans.error or "")
    assert ans.usage == {"prompt_tokens": 7, "completion_tokens": 3} and sleeps == []


def test_client_errors_are_not_retried_and_unsupported_response_format_is_dropped(server: Server) -> None:
    server.script = [(401, {"error": "unauthorized"}, 0.0)]
    v, sleeps = verifier(server)
    ans = v.call("verify_relation", PAYLOAD)
    assert not ans.ok and not ans.transport_failure and "HTTP 401" in (ans.error or "") and sleeps == []
    server.script = [(400, {"error": "response_format not supported"}, 0.0), (200, completion(json.dumps(GOOD)), 0.0)]
    ans = v.call("verify_relation", PAYLOAD)
    assert ans.ok and "response_format" not in server.seen[-1]


def test_rate_limit_waits_with_injected_clock(server: Server) -> None:
    now = [100.0]
    sleeps: list[float] = []

    def sleep(s: float) -> None:
        sleeps.append(s)
        now[0] += s

    client = ChatClient(spec(server, max_requests_per_minute=2), sleep=sleep, clock=lambda: now[0])
    server.script = [(200, completion("{}"), 0.0)] * 3
    for _ in range(3):
        assert client.complete([{"role": "user", "content": "hi"}]).ok
    assert sleeps == [60.0]


def test_llm_parser_canonicalizes_and_validates(server: Server) -> None:
    reply = {"tasks": [{"text": "the couch next to a shelf", "target": "couch", "clauses": [{"predicate": "next to", "supports": ["shelf"]}]}]}
    server.script = [(200, completion(json.dumps(reply)), 0.0)]
    p = LLMParser(spec(server), sleep=lambda s: None)
    ans = p.call("parse_instruction", {"text": "the couch next to a shelf"})
    assert ans.ok and ans.payload["tasks"] == [
        {"id": "t0", "text": "the couch next to a shelf", "target": "sofa", "clauses": [{"rho": "c0", "predicate": "next_to", "supports": ["shelving"]}]}
    ]
    server.script = [(200, completion(json.dumps({"tasks": [{"target": "dragon"}]})), 0.0)]
    bad = p.call("parse_instruction", {"text": "find a dragon"})
    assert not bad.ok and not bad.transport_failure and "dragon" in (bad.error or "")


def test_extract_json_variants() -> None:
    assert extract_json('```\n{"a": 1}\n```') == {"a": 1}
    assert extract_json('Sure! {"a": {"b": 2}} hope that helps') == {"a": {"b": 2}}
