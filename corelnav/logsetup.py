"""The ``corelnav.*`` loggers' configuration: one handler on stderr, one format, a level.

A module of its own so that the command line imports ``logging`` only where something
logs: ``corelnav.cli`` configures at once if ``logging`` is already imported, else when
it first is (``corelnav.deferred_imports.after_import``). Nothing can log before it
imports ``logging``, so every record meets the configuration; a first ``corelnav
inspect`` imports no ``logging`` at all (about 6 ms, issue 12).
"""

from __future__ import annotations

import logging
import sys
from typing import Any

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
LEVELS = (logging.WARNING, logging.INFO, logging.DEBUG)


class StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time (click's test runner swaps it)."""

    def __init__(self) -> None:
        super().__init__()

    @property
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, _value: Any) -> None:
        pass


def configure(verbosity: int) -> None:
    """0: warnings only, 1 (``-v``): INFO, 2 or more (``-vv``): DEBUG; one handler however often called."""
    logger = logging.getLogger("corelnav")
    for h in [h for h in logger.handlers if isinstance(h, StderrHandler)]:
        logger.removeHandler(h)
    handler = StderrHandler()
    handler.setFormatter(logging.Formatter(LOG_FORMAT))
    logger.addHandler(handler)
    logger.setLevel(LEVELS[min(max(verbosity, 0), len(LEVELS) - 1)])
