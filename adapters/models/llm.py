"""OpenAI-compatible chat providers: the VLM relation verifier (Eq. 5) and an LLM parser.

Works with any ``/v1/chat/completions`` endpoint (DashScope's Qwen compatible mode,
vLLM, Ollama) using only the standard library. Configured by ``engine.mission.LLMSpec``.

Failure classes (what the gateway records):

* **transport** (``transport_failure=True``): timeouts, connection errors, HTTP 429 and
  5xx, retried ``max_retries`` times with exponential backoff
  ``backoff_s * 2**attempt`` (or the server's ``Retry-After`` when longer); the
  question was never answered, so it consumes no verification attempt.
* **answer** (``ok=False``, not transport): other HTTP errors (400, 401, 404 ...),
  malformed JSON, or JSON that violates the schema.

Secrets. The API key is read from ``os.environ[api_key_env]`` at call time, stripped
of surrounding whitespace (a key file's trailing newline) and sent only in the
``Authorization`` header; a key with a control or non-ASCII character *inside* is
refused with :class:`~engine.mission.ModelConfigError` (which names the variable, never
the key). Every text that can be recorded — error strings, exception texts, server
bodies quoted in errors, every string of an answer's payload — goes through
:func:`scrub`: the key as read, stripped, line by line and in its JSON/URL-escaped forms,
any ``Authorization`` value, any ``Bearer`` token, ``api_key=``/``key=``/``token=``-style
fragments and URL passwords become ``***``. Bodies are scrubbed before they are cut
short, so a key cut in half cannot survive. Which endpoint and which key variable are
used is decided by the caller (``corelnav/providers.py``), never by a log.
Sleeping and the clock are injectable for tests.
"""

from __future__ import annotations

import json
import os
import re
import socket
import time
import urllib.parse
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from adapters.models.planner import PlannerSchemaError, payload_parts, validate_assignment
from engine.events.types import PREDICATE_ARITY, Clause, TaskSpec
from engine.gateway import ProviderAnswer
from engine.mission import LLMSpec, ModelConfigError
from engine.vocabulary import CATEGORIES, UnknownCategory, canonical_category

ANSWERS = ("YES", "NO", "UNCERTAIN")
_FENCE = re.compile(r"^\s*```(?:json|JSON)?\s*\n?(.*?)\n?\s*```\s*$", re.DOTALL)


class SchemaError(ValueError):
    """A model reply that is not the JSON object the schema asks for."""


MASK = "***"
_QUOTE = r"""[\\"']*"""
#: ``Authorization: <anything up to the end of the line, a quote, a comma or a brace>``
_AUTHORIZATION = re.compile(r"(?i)(\bauthorization\b" + _QUOTE + r"\s*[:=]\s*)(?:\"[^\"\r\n]*\"|'[^'\r\n]*'|[^\r\n,;}&]*)")
#: ``Bearer <token>`` (the word too: it only ever precedes a credential)
_BEARER = re.compile(r"(?i)\bbearer\b\s*[^\s\"'\\,;}&]*")
#: ``api_key=...``, ``"key": "..."``, ``x-api-key: ...``, ``access_token=...``, ``password=...``
_KEYLIKE = re.compile(
    r"(?i)(\b(?:x[-_])?(?:api[-_]?key|access[-_]?token|auth[-_]?token|token|secret|password|passwd|key)\b"
    + _QUOTE + r"\s*[=:]\s*" + _QUOTE + r")([^\s\"'\\&,;}]+)"
)
#: ``scheme://user:password@host``
_URL_PASSWORD = re.compile(r"(?i)(\b[a-z][a-z0-9+.-]*://[^/\s:@]*:)[^\s@]*@")


def secret_forms(key: str) -> list[str]:
    """Every form in which ``key`` may show up in a text: as read, stripped, each
    non-empty line, JSON- and URL-escaped; longest first (so replacing is complete)."""
    forms: set[str] = set()
    for k in (key, key.strip(), *(line.strip() for line in key.splitlines())):
        if not k.strip():
            continue
        forms.update((k, json.dumps(k)[1:-1], json.dumps(k, ensure_ascii=False)[1:-1], urllib.parse.quote(k, safe=""),
                      urllib.parse.quote_plus(k), repr(k)[1:-1]))
    return sorted((f for f in forms if f), key=len, reverse=True)


def scrub(text: str, secrets: Iterable[str] = ()) -> str:
    """``text`` with every credential masked: the ``secrets`` (see :func:`secret_forms`),
    any ``Authorization`` value, ``Bearer`` token, key/token/password fragment and URL
    password. Applied to everything the LLM providers return for the log."""
    for s in sorted(set(secrets), key=len, reverse=True):
        if s:
            text = text.replace(s, MASK)
    text = _AUTHORIZATION.sub(lambda m: m.group(1) + MASK, text)
    text = _BEARER.sub(MASK, text)
    text = _KEYLIKE.sub(lambda m: m.group(1) + MASK, text)
    return _URL_PASSWORD.sub(lambda m: m.group(1) + MASK + "@", text)


def scrub_obj(obj: Any, secrets: Iterable[str] = ()) -> Any:
    """:func:`scrub` over every string (keys included) of a JSON-like value."""
    secrets = list(secrets)
    if isinstance(obj, str):
        return scrub(obj, secrets)
    if isinstance(obj, Mapping):
        return {scrub_obj(k, secrets): scrub_obj(v, secrets) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [scrub_obj(v, secrets) for v in obj]
    return obj


@dataclass
class ChatResult:
    ok: bool
    content: str = ""
    usage: dict[str, int] = field(default_factory=dict)
    error: str | None = None
    transport_failure: bool = False


def _usage(obj: Any) -> dict[str, int]:
    out: dict[str, int] = {}
    if isinstance(obj, Mapping):
        for k in ("prompt_tokens", "completion_tokens", "total_tokens"):
            v = obj.get(k)
            if isinstance(v, int) and not isinstance(v, bool):
                out[k] = v
    return out


class ChatClient:
    """Minimal ``/chat/completions`` client with retries, backoff and a rate limit."""

    def __init__(
        self,
        spec: LLMSpec,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.spec = spec
        self.sleep = sleep
        self.clock = clock
        self._sent: deque[float] = deque()
        self._secrets: list[str] = []
        self.attempts = 0
        self._key()  # a key that cannot be sent is bad input before the first request

    # -------------------------------------------------------------- helpers
    def _key(self) -> str:
        """The key to send (stripped); remembers every form of it for :meth:`_scrub`."""
        raw = os.environ.get(self.spec.api_key_env, "")
        self._secrets = sorted(set(self._secrets) | set(secret_forms(raw)), key=len, reverse=True)
        key = raw.strip()
        if key and not (key.isascii() and key.isprintable()):
            raise ModelConfigError(
                f"the API key in ${self.spec.api_key_env} has a control or non-ASCII character inside it "
                "(a line break in the middle?); it was not sent and is not shown: put the key on one line"
            )
        return key

    def _scrub(self, text: str) -> str:
        return scrub(text, self._secrets)

    def _throttle(self) -> None:
        limit = self.spec.max_requests_per_minute
        if limit <= 0:
            return
        now = self.clock()
        while self._sent and now - self._sent[0] >= 60.0:
            self._sent.popleft()
        if len(self._sent) >= limit:
            self.sleep(60.0 - (now - self._sent[0]))
            now = self.clock()
            while self._sent and now - self._sent[0] >= 60.0:
                self._sent.popleft()
        self._sent.append(now)

    def _post(self, body: dict[str, Any]) -> tuple[int, bytes, dict[str, str]]:
        """One HTTP POST; raises ``OSError``/``http.client.HTTPException`` on transport errors."""
        import urllib.error  # here: HTTP (and ssl with it) is only imported when a model is asked
        import urllib.request

        url = self.spec.base_url.rstrip("/") + "/chat/completions"
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        key = self._key()
        if key:
            headers["Authorization"] = f"Bearer {key}"
        req = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers, method="POST")
        try:
            with urllib.request.urlopen(req, timeout=self.spec.timeout_s) as resp:
                return int(resp.status), resp.read(), dict(resp.headers.items())
        except urllib.error.HTTPError as e:
            data = e.read() if e.fp is not None else b""
            return int(e.code), data, dict(e.headers.items()) if e.headers else {}

    # -------------------------------------------------------------- entry point
    def complete(self, messages: list[dict[str, Any]], json_mode: bool = True, metadata: dict[str, str] | None = None) -> ChatResult:
        body: dict[str, Any] = {"model": self.spec.model, "messages": messages, "temperature": 0}
        if metadata and self.spec.evidence_metadata:
            body["metadata"] = metadata
        if json_mode:
            body["response_format"] = {"type": "json_object"}
        import http.client
        import urllib.error

        last = "no attempt made"
        dropped_format = False
        attempt = 0
        while attempt <= self.spec.max_retries:
            self._throttle()
            self.attempts += 1
            retry_after = 0.0
            try:
                status, data, headers = self._post(body)
            except TimeoutError as e:
                last = f"timeout after {self.spec.timeout_s}s ({type(e).__name__})"
            except (urllib.error.URLError, http.client.HTTPException, OSError) as e:
                reason = getattr(e, "reason", e)
                kind = "timeout" if isinstance(reason, TimeoutError | socket.timeout) else "connection error"
                last = self._scrub(f"{kind}: {type(e).__name__}: {reason}")
            except ValueError as e:  # a URL or header urllib refuses: not the server's answer, not retried
                return ChatResult(ok=False, error=self._scrub(f"request not sent: {type(e).__name__}: {e}"))
            else:
                if status == 200:
                    return self._success(data)
                # scrubbed whole, then cut: a key cut in half cannot survive
                text = self._scrub(data.decode("utf-8", "replace"))[:300]
                if status == 429 or status >= 500:
                    last = f"HTTP {status}: {text}"
                    retry_after = _retry_after(headers)
                elif status == 400 and "response_format" in body and not dropped_format:
                    # some servers reject response_format: ask again without it (free retry)
                    body.pop("response_format")
                    dropped_format = True
                    continue
                else:
                    return ChatResult(ok=False, error=self._scrub(f"HTTP {status}: {text}"))
            if attempt < self.spec.max_retries:
                self.sleep(max(self.spec.backoff_s * (2**attempt), retry_after))
            attempt += 1
        return ChatResult(
            ok=False,
            error=self._scrub(f"gave up after {self.spec.max_retries + 1} tries: {last}"),
            transport_failure=True,
        )

    def _success(self, data: bytes) -> ChatResult:
        try:
            obj = json.loads(data.decode("utf-8"))
            content = obj["choices"][0]["message"]["content"]
        except (ValueError, KeyError, IndexError, TypeError) as e:
            return ChatResult(ok=False, error=self._scrub(f"malformed chat completion: {type(e).__name__}: {e}"))
        usage = _usage(obj.get("usage")) if isinstance(obj, dict) else {}
        if isinstance(content, list):  # some servers return content parts
            content = "".join(str(p.get("text", "")) for p in content if isinstance(p, Mapping))
        if not isinstance(content, str):
            return ChatResult(ok=False, usage=usage, error="chat completion content is not text")
        # before parsing: error texts quote (and cut) the reply, answers carry its strings
        return ChatResult(ok=True, content=self._scrub(content), usage=usage)


def _retry_after(headers: Mapping[str, str]) -> float:
    for k, v in headers.items():
        if k.lower() == "retry-after":
            try:
                return min(float(v), 60.0)
            except ValueError:
                return 0.0
    return 0.0


def extract_json(text: str) -> dict[str, Any]:
    """The JSON object in a reply: code fences stripped, else the outermost ``{...}``."""
    t = text.strip()
    m = _FENCE.match(t)
    if m:
        t = m.group(1).strip()
    try:
        obj = json.loads(t)
    except ValueError:
        a, b = t.find("{"), t.rfind("}")
        if a < 0 or b <= a:
            raise SchemaError(f"reply is not JSON: {text[:120]!r}") from None
        try:
            obj = json.loads(t[a : b + 1])
        except json.JSONDecodeError as e:
            raise SchemaError(f"reply is not valid JSON ({e.msg}): {text[:120]!r}") from None
    if not isinstance(obj, dict):
        raise SchemaError("reply JSON is not an object")
    return obj


def _as_int(v: Any, what: str) -> int:
    if isinstance(v, bool):
        raise SchemaError(f"{what} must be an integer id")
    if isinstance(v, int):
        return v
    if isinstance(v, str) and v.strip().lstrip("-").isdigit():
        return int(v.strip())
    raise SchemaError(f"{what} must be an integer id, got {v!r}")


def validate_verdict(obj: Mapping[str, Any]) -> dict[str, Any]:
    """Eq. 5 schema: ``{"answer", "target_id", "clauses": [{"rho", "support_ids", "verdict"}]}``."""
    answer = str(obj.get("answer", "")).strip().upper()
    if answer not in ANSWERS:
        raise SchemaError(f"answer must be one of {ANSWERS}, got {obj.get('answer')!r}")
    if "target_id" not in obj:
        raise SchemaError("missing target_id")
    target = _as_int(obj["target_id"], "target_id")
    raw = obj.get("clauses", [])
    if not isinstance(raw, list):
        raise SchemaError("clauses must be a list")
    clauses = []
    for c in raw:
        if not isinstance(c, Mapping) or not isinstance(c.get("rho"), str):
            raise SchemaError("each clause needs a string rho")
        verdict = str(c.get("verdict", "")).strip().upper()
        if verdict not in ANSWERS:
            raise SchemaError(f"clause {c['rho']} verdict must be one of {ANSWERS}")
        ids = c.get("support_ids", [])
        if not isinstance(ids, list):
            raise SchemaError(f"clause {c['rho']} support_ids must be a list")
        clauses.append({"rho": c["rho"], "support_ids": [_as_int(i, "support id") for i in ids], "verdict": verdict})
    return {"answer": answer, "target_id": target, "clauses": clauses}


VERIFY_SYSTEM = (
    "You verify spatial relations for a navigating robot team. You get a top-down evidence "
    "map (black = outside the region, grey = unknown, light = free, dark = occupied; each "
    "object's points are drawn and labelled 'id:category'; the candidate target is red) and "
    "a table of object instances with exact integer ids, map-frame boxes in metres "
    "[xmin, ymin, zmin, xmax, ymax, zmax] and height ranges. Decide whether the candidate "
    "target satisfies every clause, binding each clause to exact support ids from the table "
    "(ordered as the clause's support categories). Answer UNCERTAIN when a required support "
    "is not in the evidence. Reply with JSON only: "
    '{"answer": "YES"|"NO"|"UNCERTAIN", "target_id": <int>, "clauses": '
    '[{"rho": <clause id>, "support_ids": [<int>, ...], "verdict": "YES"|"NO"|"UNCERTAIN"}]}'
)


def verify_messages(payload: Mapping[str, Any]) -> list[dict[str, Any]]:
    task = TaskSpec.model_validate(payload["task"])
    lines = [
        f"Instruction: {task.text}",
        f"Candidate target: id {int(payload['target_id'])} ({task.target})",
        "Clauses:",
    ]
    for cl in task.clauses:
        lines.append(f"- rho={cl.rho}: {cl.predicate}({task.target}, {', '.join(cl.supports)})")
    res = payload.get("resolution_m")
    if isinstance(res, (int, float)) and res > 0:
        lines.append(f"Boxes are made of {float(res):g} m voxels: each face is known to one voxel, and surfaces that touch read up to one voxel apart.")
    lines.append("Instances (id, category, bbox, z_range):")
    for r in payload.get("instances", []):
        lines.append(f"- {r['id']} {r['category']} bbox={r['bbox']} z={r.get('z_range')}{' [TARGET]' if r.get('target') else ''}")
    content: list[dict[str, Any]] = [{"type": "text", "text": "\n".join(lines)}]
    img = payload.get("image_png_b64")
    if isinstance(img, str) and img:
        content.append({"type": "image_url", "image_url": {"url": "data:image/png;base64," + img}})
    return [{"role": "system", "content": VERIFY_SYSTEM}, {"role": "user", "content": content}]


VLN_SYSTEM = (
    "You check a navigating robot's candidate object against a description (VLN-Game). You get "
    "the instruction and the candidate's image: a top-down view of the robot's map with the "
    "candidate's points in red and its id at the top left, and the first-person RGB frame the "
    "candidate was first seen in. Decide whether the candidate is the object the instruction "
    'describes. Reply with JSON only: {"answer": "correct"|"incorrect"}'
)


def vln_messages(payload: Mapping[str, Any]) -> list[dict[str, Any]]:
    """VLN-Game's candidate-identification request: the instruction and the candidate image
    (top view with the candidate marked, first-person RGB), no instance table."""
    task = TaskSpec.model_validate(payload["task"])
    text = f"Instruction: {task.text}\nCandidate: object {int(payload['target_id'])}"
    content: list[dict[str, Any]] = [{"type": "text", "text": text}]
    for key in ("top_view_png_b64", "rgb_png_b64"):
        img = payload.get(key)
        if isinstance(img, str) and img:
            content.append({"type": "image_url", "image_url": {"url": "data:image/png;base64," + img}})
    return [{"role": "system", "content": VLN_SYSTEM}, {"role": "user", "content": content}]


def validate_vln_answer(obj: Mapping[str, Any], target_id: int) -> dict[str, Any]:
    """``{"answer": "correct"|"incorrect"}`` as a verdict on the candidate (YES / NO)."""
    raw = obj.get("answer", obj.get("correctness"))
    word = str(raw).strip().lower() if raw is not None else ""
    if word not in ("correct", "incorrect"):
        raise SchemaError(f"answer must be 'correct' or 'incorrect', got {raw!r}")
    return {"answer": "YES" if word == "correct" else "NO", "target_id": int(target_id), "clauses": []}


def evidence_metadata(payload: Mapping[str, Any]) -> dict[str, str]:
    """The evidence a stand-in needs to answer a VLN-Game prompt (``LLMSpec.evidence_metadata``)."""
    keep = {k: payload[k] for k in ("task", "target_id", "instances", "resolution_m") if k in payload}
    return {"corelnav_evidence": json.dumps(keep, separators=(",", ":"))}


class _ChatProvider:
    """A provider over :class:`ChatClient`: whatever it returns for the log is scrubbed."""

    name = "llm"
    deterministic = False

    def __init__(self, spec: LLMSpec, sleep: Callable[[float], None] = time.sleep, clock: Callable[[], float] = time.monotonic):
        self.client = ChatClient(spec, sleep=sleep, clock=clock)

    def call(self, kind: str, payload: dict[str, Any]) -> ProviderAnswer:
        try:
            ans = self._answer(payload)
        except ModelConfigError:
            raise  # the user's configuration: the gateway lets it through, unrecorded
        except Exception as e:  # a bug or an odd exception text must not carry a key into the log
            ans = ProviderAnswer(ok=False, error=f"{type(e).__name__}: {e}")
        return ProviderAnswer(ok=ans.ok, payload=scrub_obj(ans.payload, self.client._secrets),
                              error=None if ans.error is None else self.client._scrub(ans.error),
                              transport_failure=ans.transport_failure, usage=dict(ans.usage))

    #: the request kind this provider answers
    kind: str = ""

    def handles(self, kind: str) -> bool:
        return kind == self.kind

    def _messages(self, payload: dict[str, Any]) -> list[dict[str, Any]]:
        """The chat for ``payload``; ``KeyError``/``TypeError``/``ValueError`` where it is malformed."""
        raise NotImplementedError

    def _validate(self, obj: dict[str, Any], payload: dict[str, Any]) -> dict[str, Any]:
        """The answer payload from the reply's JSON object, or a schema error."""
        raise NotImplementedError

    def _metadata(self, payload: dict[str, Any]) -> dict[str, str] | None:
        """What the request's body carries besides the chat (``LLMSpec.evidence_metadata``)."""
        return None

    def _answer(self, payload: dict[str, Any]) -> ProviderAnswer:
        try:
            messages = self._messages(payload)
        except (KeyError, TypeError, ValueError) as e:
            return ProviderAnswer(ok=False, error=f"bad {self.kind} payload: {type(e).__name__}: {e}")
        res = self.client.complete(messages, metadata=self._metadata(payload))
        if not res.ok:
            return ProviderAnswer(ok=False, error=res.error, transport_failure=res.transport_failure, usage=res.usage)
        try:
            answer = self._validate(extract_json(res.content), payload)
        except (SchemaError, PlannerSchemaError) as e:
            return ProviderAnswer(ok=False, error=f"schema violation: {e}", usage=res.usage)
        return ProviderAnswer(ok=True, payload=answer, usage=res.usage)


class LLMVerifier(_ChatProvider):
    """``verify_relation`` provider backed by an OpenAI-compatible VLM."""

    kind = "verify_relation"

    def _messages(self, payload: dict[str, Any]) -> list[dict[str, Any]]:
        return vln_messages(payload) if payload.get("style") == "vln_game" else verify_messages(payload)

    def _validate(self, obj: dict[str, Any], payload: dict[str, Any]) -> dict[str, Any]:
        if payload.get("style") == "vln_game":
            return validate_vln_answer(obj, int(payload["target_id"]))
        return validate_verdict(obj)

    def _metadata(self, payload: dict[str, Any]) -> dict[str, str] | None:
        return evidence_metadata(payload) if payload.get("style") == "vln_game" else None


PARSE_SYSTEM = (
    "You turn a robot-team navigation instruction into tasks. Each task has a target object "
    "category and zero or more spatial clauses. Categories: "
    + ", ".join(CATEGORIES)
    + ". Predicates (number of supports): "
    + ", ".join(f"{p} ({n})" for p, n in PREDICATE_ARITY.items())
    + '. Reply with JSON only: {"tasks": [{"text": <the instruction span>, "target": <category>, '
    '"clauses": [{"predicate": <predicate>, "supports": [<category>, ...]}]}]}'
)


def tasks_from_reply(obj: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Canonical ``TaskSpec`` dumps from an LLM parse (ids ``t0..``, clause ids ``c0..``)."""
    raw = obj.get("tasks")
    if not isinstance(raw, list) or not raw:
        raise SchemaError("reply needs a non-empty 'tasks' list")
    out = []
    for i, t in enumerate(raw):
        if not isinstance(t, Mapping) or not isinstance(t.get("target"), str):
            raise SchemaError(f"task {i} needs a string 'target'")
        try:
            target = canonical_category(t["target"])
            clauses = []
            for k, c in enumerate(t.get("clauses") or []):
                pred = str(c.get("predicate", "")).strip().lower().replace(" ", "_")
                if pred not in PREDICATE_ARITY:
                    raise SchemaError(f"task {i} clause {k}: unknown predicate {c.get('predicate')!r}")
                sups = tuple(canonical_category(str(s)) for s in c.get("supports") or [])
                if len(sups) != PREDICATE_ARITY[pred]:
                    raise SchemaError(f"task {i} clause {k}: {pred} needs {PREDICATE_ARITY[pred]} supports, got {len(sups)}")
                clauses.append(Clause(rho=f"c{k}", predicate=pred, supports=sups))
        except UnknownCategory as e:
            raise SchemaError(f"task {i}: {e}") from None
        spec = TaskSpec(id=f"t{i}", text=str(t.get("text") or target), target=target, clauses=tuple(clauses))
        out.append(spec.model_dump(mode="json"))
    return out


class LLMParser(_ChatProvider):
    """``parse_instruction`` provider backed by an OpenAI-compatible LLM."""

    kind = "parse_instruction"

    def _messages(self, payload: dict[str, Any]) -> list[dict[str, Any]]:
        text = payload.get("text")
        if not isinstance(text, str):
            raise TypeError("parse_instruction payload needs a 'text' string")
        return [{"role": "system", "content": PARSE_SYSTEM}, {"role": "user", "content": text}]

    def _validate(self, obj: dict[str, Any], payload: dict[str, Any]) -> dict[str, Any]:
        return {"tasks": tasks_from_reply(obj)}


PLAN_SYSTEM = (
    "You coordinate a team of robots with cameras and 5 m depth sensors that explore an unseen "
    "indoor home on a shared 2D map to find the task targets. Coordinates are map metres. You get "
    "the tasks, each robot's position and previous goal, the mapped objects (category and "
    "footprint box [xmin, ymin, xmax, ymax]) and the unexplored frontiers (number, centroid, size "
    "in map cells, each robot's path distance in metres, object categories seen near it). Choose "
    "one frontier per robot: use what the objects suggest about where the targets are, the "
    "robots' positions and distances, and keep a robot's direction unless switching is clearly "
    "better; send robots to different frontiers. Reply with JSON only: "
    '{"assignments": [{"robot": <robot id>, "frontier": <frontier number>}]}'
)


def plan_messages(payload: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Co-NavGPT's prompt structure (task, positions, objects, previous movements, frontiers) as text."""
    _ids, robots, frontiers, tasks = payload_parts(payload)
    lines = ["Tasks: " + "; ".join(tasks), "Robots:"]
    for r in robots:
        prev = r.get("previous")
        lines.append(f"- {r['id']}: ({r['x']}, {r['y']}), previous goal {'none' if prev is None else f'({prev[0]}, {prev[1]})'}")
    lines.append("Objects:")
    for o in payload.get("objects") or []:
        lines.append(f"- {o['category']} {o['box']}")
    lines.append("Frontiers:")
    for f in frontiers:
        dist = ", ".join(f"{r}: {'unreachable' if d is None else d}" for r, d in f["distance_m"].items())
        near = ", ".join(f.get("near") or ()) or "nothing"
        lines.append(f"- {f['id']}: centroid ({f['x']}, {f['y']}), {f['cells']} cells, distance {dist}, near {near}")
    return [{"role": "system", "content": PLAN_SYSTEM}, {"role": "user", "content": "\n".join(lines)}]


class LLMPlanner(_ChatProvider):
    """``assign_frontiers`` provider backed by an OpenAI-compatible LLM (the Co-NavGPT baseline)."""

    kind = "assign_frontiers"

    def _messages(self, payload: dict[str, Any]) -> list[dict[str, Any]]:
        return plan_messages(payload)

    def _validate(self, obj: dict[str, Any], payload: dict[str, Any]) -> dict[str, Any]:
        robots, _rows, frontiers, _tasks = payload_parts(payload)
        return validate_assignment(obj, robots, len(frontiers))
