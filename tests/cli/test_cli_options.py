"""The command line's surface: version, choices, help on every option, -v, one user-error type."""

from __future__ import annotations

import importlib
import json
import logging
import os
import subprocess
import sys
import typing
from importlib import metadata
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from corelnav import choices, errors
from corelnav.cli import configure_logging, main

ROOT = Path(__file__).resolve().parents[2]


def _cli(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "corelnav.cli", *args], capture_output=True, text=True, cwd=cwd)


def _commands(group: click.Group = main, path: str = "corelnav") -> list[tuple[str, click.Command]]:
    out: list[tuple[str, click.Command]] = [(path, group)]
    for name, cmd in sorted(group.commands.items()):
        if isinstance(cmd, click.Group):
            out += _commands(cmd, f"{path} {name}")
        else:
            out.append((f"{path} {name}", cmd))
    return out


@pytest.fixture
def hash_mission(tmp_path: Path) -> Path:
    """missions/demo.json with the instant embedder (no torch to load)."""
    m = json.loads((ROOT / "missions" / "demo.json").read_text())
    m["models"]["embedder"] = "hash"
    path = tmp_path / "demo-hash.json"
    path.write_text(json.dumps(m))
    return path


# --------------------------------------------------------------------------- version


def test_version_is_the_package_metadata_version() -> None:
    """`corelnav --version` prints importlib.metadata's version; the engine logs the same one."""
    from engine.version import ENGINE_VERSION, _from_source_tree

    expected = metadata.version("corelnav")
    res = CliRunner().invoke(main, ["--version"])
    assert res.exit_code == 0 and res.output.strip() == f"corelnav {expected}"
    assert ENGINE_VERSION == expected
    # one source: the installed metadata is pyproject.toml's version (a stale install fails here)
    assert _from_source_tree() == expected


def test_the_version_is_read_from_the_dist_info_name_as_importlib_metadata_finds_it(tmp_path: Path,
                                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from engine.version import _from_dist_info_name

    assert _from_dist_info_name() in (None, metadata.version("corelnav"))  # this install: found, and the metadata's
    empty, wheel, egg, twice = (tmp_path / n for n in ("empty", "wheel", "egg", "twice"))
    for d in (empty, wheel, egg, twice):
        d.mkdir()
    (wheel / "corelnav-9.9.1.dist-info").mkdir()
    (wheel / "corelnav_other-1.0.dist-info").mkdir()  # another distribution
    (egg / "corelnav.egg-info").mkdir()
    (twice / "corelnav-1.0.dist-info").mkdir()
    (twice / "corelnav-2.0.dist-info").mkdir()
    for path, want in (([str(empty), str(wheel)], "9.9.1"), ([str(egg), str(wheel)], None), ([str(twice)], None),
                       ([str(empty), str(tmp_path / "missing")], None)):
        monkeypatch.setattr(sys, "path", path)
        assert _from_dist_info_name() == want, path


def test_help_does_not_pay_for_the_version_lookup() -> None:
    """``--help`` imports neither ``engine.version`` nor ``importlib.metadata`` (about 80 ms of
    start-up); ``--version`` reads the version when asked (benchmarks/startup.py times both;
    ``importlib.metadata`` only where the install's dist-info name does not say it)."""
    code = (
        "import sys\n"
        "from corelnav.cli import main\n"
        "try:\n"
        "    main(sys.argv[1:], prog_name='corelnav')\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(sorted(m for m in ('engine.version', 'importlib.metadata') if m in sys.modules), file=sys.stderr)\n"
    )
    for args, want in ((["--help"], "[]"), (["--version"], "['engine.version'")):
        p = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert p.stderr.strip().splitlines()[-1].startswith(want), (args, p.stderr)  # importlib.metadata: as the install has it


def test_the_command_line_skips_pydantic_plugin_discovery_unless_told_otherwise(tmp_path: Path) -> None:
    """Reading a log builds pydantic models; the first build would read the entry points of
    every installed distribution (pydantic plugins: corelnav uses none). A value the user
    set, even an empty one (plugins on), is kept."""
    golden = ROOT / "tests" / "golden" / "relational-4-no-crossnode.mcap"
    code = (
        "import importlib.metadata as md, os, sys\n"
        "scans = []\n"
        "real = md.entry_points\n"
        "md.entry_points = lambda *a, **k: (scans.append(1), real(*a, **k))[1]\n"
        "from corelnav.cli import main\n"
        "try:\n"
        "    main(['inspect', sys.argv[1]], prog_name='corelnav')\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(repr(os.environ.get('PYDANTIC_DISABLE_PLUGINS')), len(scans) > 0, file=sys.stderr)\n"
    )
    base = {k: v for k, v in os.environ.items() if k != "PYDANTIC_DISABLE_PLUGINS"}
    base.update(CORELNAV_NO_SERVE="1")
    for i, (env, want) in enumerate(((base, "'__all__' False"), ({**base, "PYDANTIC_DISABLE_PLUGINS": ""}, "'' True"))):
        env = {**env, "CORELNAV_CACHE_DIR": str(tmp_path / str(i))}  # no summary cached: the log is read
        p = subprocess.run([sys.executable, "-c", code, str(golden)], capture_output=True, text=True, cwd=ROOT, timeout=60, env=env)
        assert p.stderr.strip().splitlines()[-1] == want, p.stderr


# --------------------------------------------------------------------------- choices


def test_light_choice_lists_equal_their_sources() -> None:
    """corelnav/choices.py mirrors PRESETS, SUITES and the embedders without importing them."""
    from adapters.sim.episodes import SUITES
    from engine.mission import ModelsSpec
    from engine.policies.presets import PRESETS

    assert choices.PRESETS == tuple(PRESETS)
    assert choices.SUITES == tuple(SUITES)
    assert choices.EMBEDDERS == typing.get_args(ModelsSpec.model_fields["embedder"].annotation)


def test_every_policy_and_suite_option_is_a_choice_of_the_known_names() -> None:
    seen = set()
    for path, cmd in _commands():
        for p in cmd.params:
            if isinstance(p, click.Option) and ("--policy" in p.opts or "--suite" in p.opts):
                want = choices.PRESETS if "--policy" in p.opts else choices.SUITES
                assert isinstance(p.type, click.Choice), f"{path} {p.opts[0]} is not a click.Choice"
                assert tuple(p.type.choices) == want, f"{path} {p.opts[0]}"
                seen.add(path.split()[-1])
    assert {"run", "replay", "whatif", "live", "ingest", "episodes", "bench", "report"} <= seen


def test_an_unknown_preset_exits_2_and_lists_the_valid_ones(hash_mission: Path) -> None:
    proc = _cli("run", str(hash_mission), "--policy", "telepathy", "--ticks", "2")
    assert proc.returncode == 2, proc.stderr
    assert "telepathy" in proc.stderr and "Traceback" not in proc.stderr
    for name in choices.PRESETS:
        assert name in proc.stderr


def test_an_unknown_method_of_bench_exits_2_and_lists_the_valid_ones() -> None:
    res = CliRunner().invoke(main, ["bench", "--suite", "mixed", "--methods", "corelnav,telepathy", "--episodes", "1"])
    assert res.exit_code == 2
    assert "telepathy" in res.output and all(name in res.output for name in choices.PRESETS)


# --------------------------------------------------------------------------- help


@pytest.mark.parametrize(("path", "cmd"), _commands(), ids=[p for p, _ in _commands()])
def test_every_command_and_option_has_help(path: str, cmd: click.Command) -> None:
    """Walk the click tree: a command without help, or an option without help, fails here."""
    assert (cmd.help or "").strip(), f"{path} has no help"
    short = cmd.get_short_help_str(limit=1000)
    # the listing's one line is a sentence, not a fragment cut at an abbreviation ("Draw a Fig.")
    assert len(short.split()) >= 4 and not short.endswith(("Fig.", "e.g.", "i.e.", "vs.")), f"{path}: {short!r}"
    ctx = click.Context(cmd, info_name=path)
    for p in cmd.get_params(ctx):
        if isinstance(p, click.Option):
            assert (p.help or "").strip(), f"{path} {p.opts[0]} has no help"
            if "--json" in p.opts:
                assert "JSON" in (p.help or ""), f"{path} --json does not say what it prints or writes"
    text = cmd.get_help(ctx)
    assert "--help" in text


def test_figure_help_is_not_cut_at_fig() -> None:
    text = CliRunner().invoke(main, ["--help"]).output
    line = next(ln for ln in text.splitlines() if ln.strip().startswith("figure"))
    assert "Fig. 4" in line


# --------------------------------------------------------------------------- logging


def test_verbose_shows_the_runtime_info_lines(hash_mission: Path, tmp_path: Path) -> None:
    proc = _cli("-v", "run", str(hash_mission), "--ticks", "3", "--out", str(tmp_path / "v.mcap"))
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if " INFO corelnav.runtime: " in ln]
    assert any("starting" in ln for ln in lines) and any("ended" in ln for ln in lines), proc.stderr
    quiet = _cli("run", str(hash_mission), "--ticks", "3", "--out", str(tmp_path / "q.mcap"))
    assert quiet.returncode == 0 and "corelnav.runtime" not in quiet.stderr


def test_verbosity_levels() -> None:
    logger = logging.getLogger("corelnav")
    try:
        for count, level in ((0, logging.WARNING), (1, logging.INFO), (2, logging.DEBUG), (5, logging.DEBUG)):
            configure_logging(count)
            assert logger.level == level
            assert len([h for h in logger.handlers if h.formatter is not None]) == 1  # one handler, not one per call
    finally:
        configure_logging(0)


# --------------------------------------------------------------------------- user errors


def test_one_user_error_type() -> None:
    """Every exit-2 error in corelnav is corelnav.errors.UserError (grep for another exit_code = 2)."""
    for path in (ROOT / "corelnav").rglob("*.py"):
        if path.name == "errors.py":
            continue
        assert "exit_code = 2" not in path.read_text(), f"{path} defines its own exit-2 exception"
    assert issubclass(errors.UserError, click.ClickException) and errors.UserError.exit_code == 2


@pytest.mark.parametrize(("module", "name"), errors.USER_ERRORS)
def test_every_listed_user_error_exists(module: str, name: str) -> None:
    """The list is resolved by name: a class that moves or is renamed must be moved here too."""
    cls = getattr(importlib.import_module(module), name)
    assert isinstance(cls, type) and issubclass(cls, Exception)
    assert cls in errors.user_error_types()


def test_a_standalone_command_maps_user_errors_too(tmp_path: Path) -> None:
    """live and the viz commands run outside the group (tests, embedding) with the same contract."""
    from corelnav.viz.commands import export

    res = CliRunner().invoke(export, ["--foxglove", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "x.mcap")])
    assert res.exit_code == 2 and "missing.mcap" in res.output and "Traceback" not in res.output


def test_an_unlisted_exception_is_not_hidden() -> None:
    """A bug is not bad input: it keeps its traceback; a listed one becomes one line."""
    from engine.mission import MissionError

    with pytest.raises(ZeroDivisionError):
        with errors.user_errors():
            raise ZeroDivisionError("a bug")
    with pytest.raises(errors.UserError) as info:
        with errors.user_errors():
            raise MissionError("m.json: field 'robots': expected at least one robot\nmore detail")
    assert info.value.message == "m.json: field 'robots': expected at least one robot"
