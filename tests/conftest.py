"""Session-wide test environment.

The tests' corelnav cache (``inspect``'s summaries, ``engine.usercache.cache_home``) is a
temporary directory of this session, set in the environment so that the command-line
processes the tests start use it too: a test run neither reads nor fills the user's
``~/.cache/corelnav``, and a summary cached by an earlier session never answers for this one.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

_CACHE = tempfile.mkdtemp(prefix="corelnav-test-cache-")


def pytest_configure(config: pytest.Config) -> None:
    os.environ["CORELNAV_CACHE_DIR"] = _CACHE


def pytest_unconfigure(config: pytest.Config) -> None:
    shutil.rmtree(_CACHE, ignore_errors=True)
