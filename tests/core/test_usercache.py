"""The user's cache writes a file whole or not at all, readable by this user alone."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from engine import usercache


def test_write_atomic_writes_the_whole_file_mode_0600_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "entry.json"
    usercache.write_atomic(target, b"first")
    usercache.write_atomic(target, b"second, longer")  # replaces, never appends
    assert target.read_bytes() == b"second, longer"
    assert stat.S_IMODE(target.stat().st_mode) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["entry.json"]


def test_a_failed_write_keeps_the_old_file_and_removes_its_temporary(tmp_path: Path) -> None:
    target = tmp_path / "entry.json"
    usercache.write_atomic(target, b"kept")
    with pytest.raises(TypeError):
        usercache.write_atomic(target, "not bytes")  # type: ignore[arg-type]
    assert target.read_bytes() == b"kept"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["entry.json"]


def test_a_temporary_name_already_taken_is_drawn_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    taken = tmp_path / f".tmp-{'00' * 6}"
    taken.write_bytes(b"someone else's")
    draws = iter([b"\x00" * 6, b"\x01" * 6])
    monkeypatch.setattr(usercache.os, "urandom", lambda n: next(draws))
    usercache.write_atomic(tmp_path / "entry.json", b"mine")
    assert taken.read_bytes() == b"someone else's"
    assert (tmp_path / "entry.json").read_bytes() == b"mine"
