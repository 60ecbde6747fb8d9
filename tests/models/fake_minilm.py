"""A stand-in for MiniLM in the embedder's tests (no torch here), and a fresh process's MiniLM state.

``FakeModel`` counts the texts it encodes and gives each text a vector of its own, so a
test sees exactly which texts reached the model; ``fresh_process`` resets the class-level
state a new process starts with and makes every load hand out a new ``FakeModel``.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from typing import Any

import numpy as np
import pytest

from adapters.models import embedders
from adapters.models.embedders import DIM, MiniLMEmbedder


class FakeModel:
    def __init__(self) -> None:
        self.encoded: list[str] = []

    def encode(self, texts: list[str], batch_size: int, **_: Any) -> np.ndarray:
        assert batch_size == 1  # one text per forward pass, as with the real model
        self.encoded.extend(texts)
        return np.stack([np.frombuffer(hashlib.sha256(t.encode()).digest() * 48, np.uint8)[:DIM].astype(np.float32) for t in texts])


def fresh_process(monkeypatch: pytest.MonkeyPatch, store: bool = True) -> dict[str, Any]:
    """No model, memo or store handle yet; ``store=False``: no vector store at all.

    Returns a box whose ``loads`` counts the loads and whose ``model`` is the last one."""
    box: dict[str, Any] = {"loads": 0, "model": None}

    def load() -> FakeModel:
        box["loads"] += 1
        box["model"] = FakeModel()
        return box["model"]

    monkeypatch.setattr(embedders, "load_minilm", load)
    state = {"_shared": None, "loads": 0, "passes": 0, "_memo": OrderedDict(), "_store": False if store else None}
    for name, value in state.items():
        monkeypatch.setattr(MiniLMEmbedder, name, value)
    return box
