"""Engine version recorded in every log (``MissionStarted.engine_version``, MCAP metadata).

One source: the ``version`` of ``pyproject.toml``, read from the installed package's
metadata (``corelnav --version`` prints the same). Run from a source tree that was never
installed, it is read from that tree's ``pyproject.toml``. The value is part of a run's
digest, so a release that bumps the version changes the digest of every new run.
"""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

DISTRIBUTION = "corelnav"


def _from_source_tree() -> str:
    import tomllib  # here: an installed corelnav never reads it (about 10 ms of a start)

    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    try:
        version = tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"]["version"]
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError):
        return "0+unknown"
    return str(version)


def package_version() -> str:
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return _from_source_tree()


ENGINE_VERSION: str = package_version()
