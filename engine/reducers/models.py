"""Model answers folded into the state: embeddings cache, pending requests, tokens."""

from __future__ import annotations

from dataclasses import replace

from engine.events.types import ModelRequested, ModelResponded
from engine.reducers.state import Answer, MissionState, ModelCache, frozen_array


def on_model_requested(state: MissionState, e: ModelRequested) -> MissionState:
    cache = state.models
    pending = dict(cache.pending)
    pending[e.request_id] = e
    asked = dict(cache.asked)
    asked[(e.kind, e.tick)] = asked.get((e.kind, e.tick), 0) + 1
    return replace(state, models=replace(cache, pending=pending, asked=asked, n_requests=cache.n_requests + 1))


def on_model_responded(state: MissionState, e: ModelResponded) -> MissionState:
    cache: ModelCache = state.models
    pending = dict(cache.pending)
    req = pending.pop(e.request_id, None)
    embeddings = cache.embeddings
    if e.ok and req is not None and e.kind == "embed_text" and e.vectors is not None:
        embeddings = dict(embeddings)
        items = req.payload.get("texts") or req.payload.get("items") or []
        for i, text in enumerate(items):
            if i < e.vectors.shape[0]:
                embeddings[str(text)] = frozen_array(e.vectors[i])
    answered = cache.answered
    if req is not None and req.kind in ("verify_relation", "assign_frontiers"):
        answered = {**answered, e.request_id: req}
    responses = dict(cache.responses)
    responses[e.request_id] = Answer(
        request_id=e.request_id,
        kind=e.kind,
        attempt=req.attempt if req is not None else 0,
        ok=e.ok,
        payload=e.payload,
        error=e.error,
        transport_failure=e.transport_failure,
    )
    tokens = cache.tokens + sum(int(v) for k, v in e.usage.items() if k in ("prompt_tokens", "completion_tokens"))
    failures = cache.failures + int(not e.ok)
    return replace(
        state,
        models=replace(cache, pending=pending, embeddings=embeddings, responses=responses, answered=answered, tokens=tokens, failures=failures),
    )
