"""The one adapter interface that the simulator and the robot bridge implement.

An adapter turns commands into observation events. It never sees the mission state
and never decides anything; the engine never imports an adapter (adapters are
passed in by the caller, e.g. the ``corelnav`` command line).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from engine.events.base import Event
from engine.events.types import CommandIssued
from engine.mission import Mission

if TYPE_CHECKING:
    from engine.reducers.state import MissionState


@runtime_checkable
class Adapter(Protocol):
    #: ``sim`` or ``robot:<id>``-style source tag used on the events it returns
    name: str

    def start(self, mission: Mission) -> list[Event]:
        """Reset to the mission's start and return the first observations (tick 0)."""
        ...

    def execute(self, commands: Sequence[CommandIssued], tick: int) -> list[Event]:
        """Carry out this tick's commands (at most one primitive per robot) and observe."""
        ...

    def close(self) -> None:
        """Release resources; stop robots. Safe to call twice."""
        ...


@runtime_checkable
class Snapshottable(Protocol):
    """Adapters whose state after a tick can be saved and restored (the simulator).

    ``snapshot()`` after ``start`` or ``execute(commands, K)`` returns a JSON-able record
    of everything the next ``execute`` depends on (robots, paths, counters, noise
    streams). ``restore(mission, snap)`` makes a fresh adapter that one: its next
    ``execute(commands, K + 1)`` returns exactly what the original's would have
    (``adapters.conformance`` checks it), so a what-if fork at tick K need not
    re-simulate ticks 1..K. ``restore`` raises ``ValueError`` for a record it cannot
    use (another version of the adapter wrote it): the caller then re-simulates.
    """

    def snapshot(self) -> dict[str, Any]: ...

    def restore(self, mission: Mission, snap: dict[str, Any]) -> None: ...


def snapshot_of(adapter: object) -> dict[str, Any] | None:
    """The adapter's ``snapshot()``, or None where it has none (a robot, or a wrapper around one)."""
    take = getattr(adapter, "snapshot", None)
    if take is None:
        return None
    try:
        snap: dict[str, Any] = take()
        return snap
    except (NotImplementedError, RuntimeError):  # cannot, or not started: a fork re-simulates instead
        return None


@runtime_checkable
class Recording(Protocol):
    """Adapters that serve a recording (a ROS bag) know its last tick: the mission ends
    there with reason ``input_ended``, not ``budget``."""

    @property
    def last_tick(self) -> int: ...


@runtime_checkable
class Scorer(Protocol):
    """Adapters that know the ground truth score a run from its events (and the final state).

    ``state`` is the engine's state after the last event, where the caller has it (the
    runtime always passes it): scoring may match the engine's own instances to the
    world's objects with it. Without it a scorer works from the events alone.
    """

    def score(self, mission: Mission, events: Sequence[Event], state: MissionState | None = None) -> dict[str, Any]: ...
