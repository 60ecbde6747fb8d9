"""MiniLM is loaded once per process and each text's vector is kept (issue 12).

A stand-in model replaces the real one (no torch here, ``fake_minilm.py``): it counts loads
and the texts it encodes, so the tests see exactly which texts reached the model.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fake_minilm import fresh_process

from adapters.models import embedders
from adapters.models.embedders import DIM, MiniLMEmbedder


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """A fresh process's MiniLM state, the per-process memo alone (the store: test_vector_store.py)."""
    return fresh_process(monkeypatch, store=False)


def test_every_embedder_of_a_process_shares_one_model_load(fake: dict[str, Any]) -> None:
    MiniLMEmbedder().embed(["a sofa"])
    MiniLMEmbedder().embed(["a bed"])  # a new gateway's provider, as each episode builds
    assert fake["loads"] == 1 and MiniLMEmbedder.loads == 1


def test_warm_loads_the_model_before_any_request(fake: dict[str, Any]) -> None:
    MiniLMEmbedder.warm()
    assert fake["loads"] == 1
    MiniLMEmbedder().embed(["a sofa"])
    assert fake["loads"] == 1


def test_a_text_seen_before_is_answered_from_the_memo_with_the_same_vector(fake: dict[str, Any]) -> None:
    e = MiniLMEmbedder()
    first = e.embed(["a sofa", "a bed"])
    again = e.embed(["a bed", "a lamp", "a sofa", "a lamp"])
    assert fake["model"].encoded == ["a sofa", "a bed", "a lamp"]  # each text encoded once
    assert np.array_equal(again[0], first[1]) and np.array_equal(again[2], first[0]) and np.array_equal(again[1], again[3])
    assert again.dtype == np.float32 and again.shape == (4, DIM)
    again[0, 0] = 123.0  # the caller's copy: the memo is not changed through it
    assert np.array_equal(e.embed(["a bed"])[0], first[1])


def test_the_memo_keeps_the_most_recent_texts_only(fake: dict[str, Any], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(embedders, "MEMO_TEXTS", 2)
    e = MiniLMEmbedder()
    e.embed(["a", "b"])
    e.embed(["a"])  # "a" is now the most recent
    e.embed(["c"])  # drops "b"
    assert list(MiniLMEmbedder._memo) == ["a", "c"]
    e.embed(["b"])
    assert fake["model"].encoded == ["a", "b", "c", "b"]


def test_a_request_of_more_texts_than_the_memo_holds_is_answered_whole(fake: dict[str, Any], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(embedders, "MEMO_TEXTS", 1)
    texts = ["a", "b", "c", "a"]
    out = MiniLMEmbedder().embed(texts)
    assert out.shape == (4, DIM) and np.array_equal(out[0], out[3]) and not np.array_equal(out[0], out[1])
