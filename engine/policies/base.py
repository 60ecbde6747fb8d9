"""The policy interface and helpers every policy uses.

A policy is a pure function of the mission state and its config: ``decide(state)``
returns decision events (``ModelRequested``, ``GoalsAssigned``, ``CommandIssued`` …).
The runtime calls it in rounds within a tick: while a round asks models something,
the answers are recorded and the policy is called again (``state.round`` tells which
round it is). Randomness, where needed, comes from ``policy_rng(seed, tick, salt)``.
"""

from __future__ import annotations

import hashlib
from typing import Any, Protocol, runtime_checkable

import numpy as np

from engine.events.base import Event
from engine.events.codec import canonical_json, sha256_hex
from engine.events.types import ModelRequested
from engine.policies.config import PolicyConfig
from engine.reducers.state import MissionState


@runtime_checkable
class Policy(Protocol):
    preset: str
    config: PolicyConfig

    def decide(self, state: MissionState) -> list[Event]: ...


def request_key(kind: str, payload: dict[str, Any]) -> str:
    """SHA-256 of the canonical request: what the gateway records and replays by."""
    return sha256_hex(canonical_json({"kind": kind, "payload": payload}))


def model_request(
    state: MissionState, kind: str, payload: dict[str, Any], refs: dict[str, Any] | None = None, index: int = 0
) -> ModelRequested:
    """A ``ModelRequested`` decision with a deterministic id (tick, round, index, kind)."""
    rid = f"{kind}:{state.tick}:{state.round}:{index}"
    return ModelRequested(
        tick=state.tick,
        request_id=rid,
        kind=kind,
        payload=payload,
        key=request_key(kind, payload),
        refs=refs or {},
    )


def policy_rng(seed: int, tick: int, salt: str = "") -> np.random.Generator:
    """A generator seeded from the mission seed, the tick and a purpose string."""
    digest = hashlib.sha256(f"{seed}:{tick}:{salt}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))
