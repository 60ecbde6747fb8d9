"""Engine version recorded in every log (``MissionStarted.engine_version``, MCAP metadata).

One source: the ``version`` of ``pyproject.toml``, read from the installed package's
metadata (``corelnav --version`` prints the same): the name of its ``dist-info``
directory where that says it, else ``importlib.metadata``. Run from a source tree that
was never installed, it is read from that tree's ``pyproject.toml``. The value is part of a run's
digest, so a release that bumps the version changes the digest of every new run.
"""

from __future__ import annotations

import os
import sys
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


def _from_dist_info_name() -> str | None:
    """The version in the name of the installed ``corelnav-VERSION.dist-info`` directory
    (wheels and pip's editable installs name it so: the name's version is the metadata's),
    found as ``importlib.metadata`` finds a distribution: the first ``sys.path`` entry that
    holds one. None where that entry holds several, or another kind (an ``.egg-info``):
    ``importlib.metadata`` decides then. Why: importing ``importlib.metadata`` (``email``,
    ``zipfile``, ``csv``) was 20-40 ms of every ``run`` and ``whatif`` start (issue 12)."""
    prefix = DISTRIBUTION + "-"
    for entry in sys.path:
        try:
            names = [n for n in os.listdir(entry or ".") if n.lower().startswith((prefix, DISTRIBUTION + "."))
                     and n.lower().endswith((".dist-info", ".egg-info"))]
        except OSError:
            continue
        if names:
            one = names[0]
            dist_info = len(names) == 1 and one.startswith(prefix) and one.endswith(".dist-info")
            return one[len(prefix) : -len(".dist-info")] if dist_info else None
    return None


def package_version() -> str:
    fast = _from_dist_info_name()
    if fast is not None:
        return fast
    from importlib import metadata

    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return _from_source_tree()


ENGINE_VERSION: str = package_version()
