"""How the command line says why and when a run ended (one line, counts that count)."""

from __future__ import annotations

#: MissionEnded.reason -> words
REASONS = {
    "tasks_closed": "every task closed",
    "budget": "the tick budget ran out",
    "fault": "a fault ended it",
    "interrupted": "interrupted",
    "stopped": "stopped",
}


def ended_line(reason: str, last_tick: int, events: int, input_name: str = "the input") -> str:
    """``"the bag ended (input_ended) after 40 ticks (0-39), 312 events"``.

    ``last_tick`` is the run's last tick (``RunResult.ticks``); ticks count from 0, so a
    run whose last tick is 39 ran 40 of them.
    """
    why = f"{input_name} ended" if reason == "input_ended" else REASONS.get(reason, reason)
    n = last_tick + 1
    return f"{why} ({reason}) after {n} tick{'s' if n != 1 else ''} (0-{last_tick}), {events} events"
