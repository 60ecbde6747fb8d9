"""``corelnav inspect``'s summary cache (``corelnav.summary_cache``) changes nothing but speed.

Specification: inspecting an intact log a second time with the same code prints exactly
what the first time printed (text and JSON, every option) without decoding it; a log of
other bytes, other options or other code misses; a summary planted, altered or written
under someone else's secret is ignored; a damaged log is never cached; a cache that
cannot be written is not an error; and a hit imports neither numpy nor pydantic nor the
MCAP reader (issue 12: ``inspect`` start-up).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from corelnav import cli, summary_cache
from corelnav.cli import main
from engine import usercache

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "golden"
#: a current two-robot log, one with a planner model's answers, one under realistic perception
#: with four robots, and one of schema v1 (upcast when read)
LOGS = [GOLDEN / "mixed-2-corelnav.mcap", GOLDEN / "objnav2-0-co-navgpt.mcap", GOLDEN / "relational-4-no-crossnode.mcap",
        GOLDEN / "legacy" / "v1-mixed-2-corelnav.mcap"]
#: the options that make different summaries
SUMMARIES = [[], ["--timeline"], ["--rescore"]]


@pytest.fixture(autouse=True)
def _own_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Each test's cache directory and MAC secret are its own."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("CORELNAV_CACHE_DIR", str(cache))
    monkeypatch.setenv("CORELNAV_SNAPSHOT_KEY", str(tmp_path / "secret" / "snapshot.key"))
    return cache


def _inspect(log: Path, options: list[str]) -> tuple[int, str]:
    res = CliRunner().invoke(main, ["inspect", str(log), *options])
    return res.exit_code, res.output


def _summaries(cache: Path) -> list[Path]:
    return sorted((cache / "summaries").glob("*.json"))


def _no_decoding(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_a: object, **_k: object) -> None:
        raise AssertionError("the log was summarized again: the cache missed")

    monkeypatch.setattr(cli, "log_summary", refuse)


@pytest.mark.parametrize("log", LOGS, ids=lambda p: p.stem)
def test_a_hit_prints_what_the_summary_printed_for_every_option(log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # what --json prints for each summary with nothing cached (a fresh cache directory each time)
    fresh = {}
    for i, opts in enumerate(SUMMARIES):
        monkeypatch.setenv("CORELNAV_CACHE_DIR", str(tmp_path / f"fresh-{i}"))
        fresh[tuple(opts)] = _inspect(log, [*opts, "--json"])
        assert fresh[tuple(opts)][0] == 0, fresh[tuple(opts)][1]
    # one shared cache: the text form misses (the full path) and stores; --json then hits that
    # option's own summary, never another option's
    monkeypatch.setenv("CORELNAV_CACHE_DIR", str(tmp_path / "shared"))
    text = {tuple(opts): _inspect(log, opts) for opts in SUMMARIES}
    assert len(_summaries(tmp_path / "shared")) == len(SUMMARIES)  # --json is a way of printing, not a summary
    _no_decoding(monkeypatch)
    for opts in SUMMARIES:
        assert _inspect(log, [*opts, "--json"]) == fresh[tuple(opts)], opts
        assert _inspect(log, opts) == text[tuple(opts)], opts


def test_a_copy_of_a_log_hits_and_names_its_own_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    log = GOLDEN / "mixed-2-corelnav.mcap"
    copy = tmp_path / "elsewhere" / "copy.mcap"
    copy.parent.mkdir()
    shutil.copyfile(log, copy)
    _inspect(log, ["--json"])
    _no_decoding(monkeypatch)
    rc, out = _inspect(copy, ["--json"])
    assert rc == 0 and json.loads(out)["log"] == str(copy)


def test_a_log_of_other_bytes_misses(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, _own_cache: Path) -> None:
    a, b = GOLDEN / "mixed-2-corelnav.mcap", GOLDEN / "mixed-2-vln-game-dual.mcap"
    _, out_a = _inspect(a, ["--json"])
    _, out_b = _inspect(b, ["--json"])
    assert json.loads(out_a)["digest"] != json.loads(out_b)["digest"]
    assert len(_summaries(_own_cache)) == 2


def test_other_code_misses(monkeypatch: pytest.MonkeyPatch, _own_cache: Path) -> None:
    log = GOLDEN / "relational-4-no-crossnode.mcap"
    _inspect(log, [])
    monkeypatch.setattr(summary_cache, "source_fingerprint", lambda: "an edited corelnav")
    calls: list[str] = []
    real = cli.log_summary

    def counting(path: str, **kw: bool) -> dict[str, object]:
        calls.append(path)
        return real(path, **kw)

    monkeypatch.setattr(cli, "log_summary", counting)
    _inspect(log, [])
    assert calls == [str(log)] and len(_summaries(_own_cache)) == 2


def test_the_fingerprint_covers_the_source(tmp_path: Path) -> None:
    """An edit of any module of the three packages changes the code fingerprint (checked on a
    copy of the installation's layout, so the real source is not touched)."""
    root = tmp_path / "site"
    for package in ("engine", "adapters", "corelnav"):
        shutil.copytree(ROOT / package, root / package, ignore=shutil.ignore_patterns("__pycache__"))
    probe = ("import sys; sys.path.insert(0, sys.argv[1]); from corelnav import fingerprint; "
             "print(fingerprint.__file__, fingerprint.source_fingerprint())")

    def fingerprint() -> tuple[str, str]:
        out = subprocess.run([sys.executable, "-c", probe, str(root)], capture_output=True, text=True, cwd=tmp_path, check=True)
        path, fp = out.stdout.split()
        return path, fp

    path, before = fingerprint()
    assert Path(path).is_relative_to(root)
    target = root / "engine" / "reducers" / "association.py"
    target.write_text(target.read_text() + "\n# an edit\n")
    assert fingerprint()[1] != before


def _body_edited(path: Path) -> None:
    mac, _, body = path.read_bytes().partition(b"\n")
    stored = json.loads(body)
    stored["summary"]["digest"] = "0" * 64
    path.write_bytes(mac + b"\n" + json.dumps(stored, separators=(",", ":")).encode())


def test_an_altered_or_foreign_summary_is_ignored(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, _own_cache: Path) -> None:
    log = GOLDEN / "relational-4-no-crossnode.mcap"
    _, want = _inspect(log, ["--json"])
    (stored,) = _summaries(_own_cache)
    _body_edited(stored)  # its MAC no longer verifies
    assert _inspect(log, ["--json"])[1] == want
    # written under another user's secret: ignored, then rewritten under this one
    monkeypatch.setenv("CORELNAV_SNAPSHOT_KEY", str(tmp_path / "someone-else.key"))
    stored.unlink()
    _inspect(log, ["--json"])
    forged = json.loads(stored.read_bytes().partition(b"\n")[2])
    forged["summary"]["digest"] = "0" * 64
    body = json.dumps(forged, separators=(",", ":")).encode()
    stored.write_bytes(usercache.mac(usercache.secret() or b"", body) + b"\n" + body)  # a valid MAC, their secret
    monkeypatch.setenv("CORELNAV_SNAPSHOT_KEY", str(tmp_path / "secret" / "snapshot.key"))
    assert _inspect(log, ["--json"])[1] == want


def test_a_summary_stored_under_another_key_is_not_served(_own_cache: Path) -> None:
    """A file renamed to another log's key (same MAC, other name) is refused: the key is inside."""
    a, b = GOLDEN / "mixed-2-corelnav.mcap", GOLDEN / "relational-4-no-crossnode.mcap"
    _, want_b = _inspect(b, ["--json"])
    (stored_b,) = _summaries(_own_cache)
    _inspect(a, ["--json"])
    (stored_a,) = [p for p in _summaries(_own_cache) if p != stored_b]
    shutil.copyfile(stored_a, stored_b)
    assert _inspect(b, ["--json"])[1] == want_b


def test_a_damaged_log_is_never_cached(tmp_path: Path, _own_cache: Path) -> None:
    data = (GOLDEN / "mixed-2-corelnav.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    first = _inspect(cut, ["--json"])
    assert first[0] == 0 and json.loads(first[1])["truncated"]
    assert _summaries(_own_cache) == []
    assert _inspect(cut, ["--json"]) == first


def test_an_unwritable_cache_is_not_an_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("CORELNAV_CACHE_DIR", str(blocker))
    log = GOLDEN / "relational-4-no-crossnode.mcap"
    first = _inspect(log, [])
    assert first[0] == 0 and "digest:" in first[1]
    assert _inspect(log, []) == first


def test_a_missing_log_is_reported_as_before(tmp_path: Path) -> None:
    rc, out = _inspect(tmp_path / "nothing.mcap", [])
    assert rc == 2 and "nothing.mcap" in out


def test_the_oldest_summaries_are_removed_beyond_the_limit(monkeypatch: pytest.MonkeyPatch, _own_cache: Path) -> None:
    monkeypatch.setattr(summary_cache, "MAX_ENTRIES", 2)
    logs = [GOLDEN / "mixed-2-corelnav.mcap", GOLDEN / "mixed-2-vln-game-dual.mcap", GOLDEN / "relational-4-no-crossnode.mcap"]
    keys = [summary_cache.key_of(p, timeline=False, rescore=False) for p in logs]
    for i, p in enumerate(logs):
        _inspect(p, [])
        stamp = time.time() - 100 + i  # strictly increasing, whatever the file system's clock grain
        os.utime(_own_cache / "summaries" / f"{keys[i]}.json", (stamp, stamp))
    assert [p.stem for p in _summaries(_own_cache)] == sorted(k for k in keys[1:] if k)


def test_a_hit_imports_no_decoder(_own_cache: Path) -> None:
    """In a fresh interpreter, the second ``inspect`` of a log loads neither numpy, pydantic,
    OpenCV nor the MCAP library. The first one needs pydantic alone for a log this version
    wrote: its arrays stay packed bytes (no numpy), its PNGs inflate with zlib (no OpenCV)
    and an intact file's records are read with struct (no MCAP library); an older log's
    filtered PNGs need OpenCV and numpy."""
    log = GOLDEN / "relational-4-no-crossnode.mcap"
    code = ("import json, sys\nfrom corelnav.cli import main\n"
            "try:\n    main(sys.argv[1:], prog_name='corelnav')\nexcept SystemExit:\n    pass\n"
            "print(json.dumps(sorted(m for m in ('numpy', 'pydantic', 'cv2', 'mcap') if m in sys.modules)), file=sys.stderr)\n")
    loaded = []
    for _ in range(2):
        p = subprocess.run([sys.executable, "-c", code, "inspect", str(log)], capture_output=True, text=True, cwd=ROOT, timeout=120)
        loaded.append(json.loads(p.stderr.strip().splitlines()[-1]))
    assert loaded == [["pydantic"], []]
