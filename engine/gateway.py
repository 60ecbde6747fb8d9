"""The recorded model gateway: every model call goes through here.

A request is canonical JSON; its SHA-256 (``ModelRequested.key``) is its identity.

* ``live``: call the provider, record request and response (usage, latency, error).
* ``replay``: serve the recorded response for the request; a miss is an error (strict).
* ``whatif``: serve a recorded response where the request is identical, and call the
  configured provider otherwise.

Credentials never enter the log: providers read keys from the environment at call
time and never put them in payloads, errors or usage. Endpoints and key variable names
are the caller's (``corelnav/providers.py``), never a log's. A provider that cannot
answer because the user configured no model for the request raises
``engine.mission.ModelConfigError``: that is let through, not recorded as an answer.
"""

from __future__ import annotations

import time
from collections import defaultdict, deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from engine.events.types import ModelRequested, ModelResponded
from engine.mission import ModelConfigError


@dataclass(frozen=True)
class ProviderAnswer:
    ok: bool
    payload: dict[str, Any] = field(default_factory=dict)
    vectors: np.ndarray | None = None
    error: str | None = None
    transport_failure: bool = False
    usage: dict[str, int] = field(default_factory=dict)


@runtime_checkable
class Provider(Protocol):
    """Answers model requests of some kinds (``embed_text``, ``verify_relation`` …)."""

    #: recorded as ``ModelResponded.provider`` and in the event source ``model:<name>``
    name: str
    #: deterministic providers (local code) get no latency recorded, so that runs
    #: with the same seed have the same digest
    deterministic: bool

    def handles(self, kind: str) -> bool: ...

    def call(self, kind: str, payload: dict[str, Any]) -> ProviderAnswer: ...


class RecordedAnswer(Protocol):
    """A recorded ``ModelResponded`` that is decoded only when it is served (a what-if fork
    of a long log holds thousands of answers and serves a few: decoding them all, vectors
    and validation included, cost a tenth of a second before its first decision, issue 12)."""

    @property
    def key(self) -> str: ...

    def answer(self) -> ModelResponded: ...


class ReplayMiss(RuntimeError):
    """Strict replay asked for a model answer the log does not have."""


GatewayMode = Literal["live", "replay", "whatif"]


class Gateway:
    def __init__(
        self,
        providers: Iterable[Provider] = (),
        mode: GatewayMode = "live",
        recorded: Iterable[ModelResponded | RecordedAnswer] = (),
    ) -> None:
        self.providers = list(providers)
        self.mode: GatewayMode = mode
        # Several identical requests may have been answered differently (a retry after
        # a transport failure): serve them in recorded order.
        self._recorded: dict[str, deque[ModelResponded | RecordedAnswer]] = defaultdict(deque)
        for r in recorded:
            self._recorded[r.key].append(r)
        self.calls = 0
        self.served_from_log = 0

    def provider_for(self, kind: str) -> Provider:
        for p in self.providers:
            if p.handles(kind):
                return p
        raise LookupError(f"no model provider configured for '{kind}' requests")

    def resolve(self, req: ModelRequested, tick: int) -> ModelResponded:
        if self.mode in ("replay", "whatif"):
            queue = self._recorded.get(req.key)
            if queue:
                entry = queue.popleft() if len(queue) > 1 else queue[0]
                rec = entry if isinstance(entry, ModelResponded) else entry.answer()
                self.served_from_log += 1
                return rec.model_copy(update={"request_id": req.request_id, "tick": tick, "seq": -1})
            if self.mode == "replay":
                raise ReplayMiss(f"tick {tick}: no recorded answer for {req.kind} request {req.key[:12]} (strict replay)")
        return self._call(req, tick)

    def _call(self, req: ModelRequested, tick: int) -> ModelResponded:
        provider = self.provider_for(req.kind)
        t0 = time.perf_counter()
        try:
            ans = provider.call(req.kind, req.payload)
        except ModelConfigError:  # the user's configuration, not the model's answer
            raise
        except Exception as e:  # a provider bug must not lose the mission: record it
            ans = ProviderAnswer(ok=False, error=f"{type(e).__name__}: {e}")
        latency = None if provider.deterministic else round((time.perf_counter() - t0) * 1000.0, 3)
        self.calls += 1
        return ModelResponded(
            tick=tick,
            source=f"model:{provider.name}",
            request_id=req.request_id,
            key=req.key,
            kind=req.kind,
            provider=provider.name,
            ok=ans.ok,
            payload=ans.payload,
            error=ans.error,
            transport_failure=ans.transport_failure,
            usage=dict(ans.usage),
            latency_ms=latency,
            vectors=ans.vectors,
        )
