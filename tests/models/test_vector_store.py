"""The user's vector store: a text embedded by any process is answered without a forward pass (issue 12).

A stand-in model (no torch here, ``fake_minilm.py``) counts loads and the texts it
encodes; each test has its own cache directory and MAC secret, so a process's
vectors are those of a fresh machine's user.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from fake_minilm import fresh_process

from adapters.models import embedders, vector_store
from adapters.models.embedders import DIM, MINILM_PACKAGES, MiniLMEmbedder
from adapters.models.vector_store import VectorStore, space_of


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("CORELNAV_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("CORELNAV_SNAPSHOT_KEY", str(tmp_path / "key"))
    monkeypatch.delenv(vector_store.OFF_ENV, raising=False)
    return tmp_path / "cache" / vector_store.FILE


def test_a_later_process_gets_the_vectors_without_loading_the_model(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    first = fresh_process(monkeypatch)
    computed = MiniLMEmbedder().embed(["a sofa", "a bed"])
    assert first["model"].encoded == ["a sofa", "a bed"] and cache.exists()
    later = fresh_process(monkeypatch)
    served = MiniLMEmbedder().embed(["a bed", "a sofa"])
    assert later["loads"] == 0 and MiniLMEmbedder.passes == 0  # torch is never imported for known texts
    assert np.array_equal(served[0], computed[1]) and np.array_equal(served[1], computed[0])
    assert MiniLMEmbedder.counters() == {"loads": 0, "passes": 0, "store_hits": 2}
    MiniLMEmbedder().embed(["a bed", "a lamp"])  # only the new text reaches the model
    assert later["model"].encoded == ["a lamp"]


def test_warm_loads_the_model_even_where_the_store_knows_the_texts(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fresh_process(monkeypatch)
    MiniLMEmbedder().embed([embedders.WARM_TEXT])
    box = fresh_process(monkeypatch)
    MiniLMEmbedder.warm()
    assert box["loads"] == 1  # a bench worker's first miss must not wait for the load


def test_a_row_altered_on_disk_is_refused_and_recomputed(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fresh_process(monkeypatch)
    good = MiniLMEmbedder().embed(["a sofa"])
    with sqlite3.connect(cache) as db:
        (vec,) = db.execute("SELECT vec FROM vectors WHERE text = 'a sofa'").fetchone()
        db.execute("UPDATE vectors SET vec = ? WHERE text = 'a sofa'", (np.zeros(DIM, "<f4").tobytes(),))
    box = fresh_process(monkeypatch)
    again = MiniLMEmbedder().embed(["a sofa"])
    assert box["model"].encoded == ["a sofa"] and np.array_equal(again, good)
    assert MiniLMEmbedder.store().refused == 1  # type: ignore[union-attr]
    with sqlite3.connect(cache) as db:  # the computed row replaced the altered one
        assert db.execute("SELECT vec FROM vectors WHERE text = 'a sofa'").fetchone() == (vec,)


def test_another_users_rows_are_never_served(cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fresh_process(monkeypatch)
    MiniLMEmbedder().embed(["a sofa"])
    (tmp_path / "other-key").write_bytes(os.urandom(32))
    monkeypatch.setenv("CORELNAV_SNAPSHOT_KEY", str(tmp_path / "other-key"))  # the same file, another secret
    box = fresh_process(monkeypatch)
    MiniLMEmbedder().embed(["a sofa"])
    assert box["model"].encoded == ["a sofa"]


def test_vectors_of_another_space_are_not_served(cache: Path) -> None:
    key = os.urandom(32)
    here = VectorStore(cache, space_of("all-MiniLM-L6-v2", MINILM_PACKAGES, DIM), DIM, key)
    here.put({"a sofa": np.ones(DIM, np.float32)})
    assert set(here.get(["a sofa"])) == {"a sofa"}
    other_model = VectorStore(cache, space_of("another-model", MINILM_PACKAGES, DIM), DIM, key)
    assert other_model.get(["a sofa"]) == {}
    assert space_of("m", ("numpy",), DIM) != space_of("m", ("numpy", "pydantic"), DIM)  # another package version set
    assert space_of("m", ("numpy",), DIM) != space_of("m", ("numpy",), DIM + 1)


def test_the_space_names_the_installed_versions() -> None:
    found = vector_store.distributions(("numpy",))
    assert len(found) == 1 and found[0].startswith("numpy-") and found[0].endswith(".dist-info")
    assert found[0] == f"numpy-{np.__version__}.dist-info"


def test_turned_off_nothing_is_read_or_written(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(vector_store.OFF_ENV, "1")
    fresh_process(monkeypatch)
    MiniLMEmbedder().embed(["a sofa"])
    assert not cache.exists() and MiniLMEmbedder.store() is None


def test_a_store_that_cannot_be_opened_turns_itself_off(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "file").write_text("not a directory")
    monkeypatch.setenv("CORELNAV_CACHE_DIR", str(tmp_path / "file" / "cache"))
    monkeypatch.setenv("CORELNAV_SNAPSHOT_KEY", str(tmp_path / "key"))
    monkeypatch.delenv(vector_store.OFF_ENV, raising=False)
    box = fresh_process(monkeypatch)
    out = MiniLMEmbedder().embed(["a sofa"])
    assert out.shape == (1, DIM) and box["model"].encoded == ["a sofa"]
    store = MiniLMEmbedder.store()
    assert store is not None and store.off


def test_a_corrupt_store_file_is_only_a_missed_cache(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cache.parent.mkdir(parents=True)
    cache.write_bytes(b"garbage, not SQLite" * 100)
    box = fresh_process(monkeypatch)
    assert MiniLMEmbedder().embed(["a sofa"]).shape == (1, DIM)
    assert box["model"].encoded == ["a sofa"]


def test_the_store_file_is_private(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fresh_process(monkeypatch)
    MiniLMEmbedder().embed(["a sofa"])
    assert cache.stat().st_mode & 0o077 == 0
