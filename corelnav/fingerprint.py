"""This installation's source fingerprint: what says "the same corelnav" without a version bump.

Two things must know whether they run the same code as something computed before: the
summary cache of ``inspect`` (``corelnav.summary_cache``: a summary computed by other
code must not be served) and the resident ``corelnav serve`` (``corelnav.resident``: a
fork handed to a process that runs other code would not be the fork this command makes).
Any edit of a module counts, as does a version change, so a developer's working tree is
covered as well as an install. Standard library only: the light paths compute it.
"""

from __future__ import annotations

import hashlib
import os
from functools import cache
from pathlib import Path

_PACKAGES = ("engine", "adapters", "corelnav")


@cache
def source_fingerprint() -> str:
    """SHA-256 of this installation's source (paths and bytes of every ``.py`` file of the three
    packages) and of its version (the source tree's ``pyproject.toml``, or the installed
    distribution's ``dist-info`` name). Computed once per process, in ~10 ms."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256(b"corelnav-source/1")
    for package in _PACKAGES:
        files: list[str] = []
        for folder, dirs, names in os.walk(root / package):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            files.extend(os.path.join(folder, n) for n in names if n.endswith(".py"))
        for f in sorted(files):
            h.update(os.path.relpath(f, root).encode() + b"\0")
            with open(f, "rb") as src:
                h.update(src.read())
    pyproject = root / "pyproject.toml"
    if pyproject.is_file():
        h.update(pyproject.read_bytes())
    h.update(",".join(sorted(n for n in os.listdir(root) if n.startswith("corelnav-") and n.endswith(".dist-info"))).encode())
    return h.hexdigest()
