"""Composing runs over ROS 2 bags: ingest a bag into an engine log, record a simulated one.

The adapters only produce observations (:mod:`adapters.robot.ingest` reads a bag into
ticks and an open-loop :class:`~adapters.robot.ingest.BagAdapter`;
:mod:`adapters.robot.bag` is a recording adapter wrapper). Choosing the policy and the
model gateway and running the engine over them is the composition root's job, here:

* :func:`ingest_bag` — the engine open-loop over a bag's ticks (``corelnav ingest``): the
  policy decides as usual and its commands are logged, but nothing executes them. The
  result is an ordinary engine log that ``corelnav inspect`` and ``corelnav replay
  --check`` accept.
* :func:`write_bag` — a closed-loop simulator run recorded as a bag (tests and demos).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from engine.gateway import Gateway
from engine.mission import Mission
from engine.policies.base import Policy
from engine.runtime import RunResult, run_mission


def ingest_bag(bag_path: str | Path, mission: Mission, out_log: str | Path, policy: Policy | None = None,
               gateway: Gateway | None = None, models_info: dict[str, Any] | None = None,
               notes: list[str] | None = None) -> RunResult:
    """Ingest ``bag_path`` for ``mission`` into the engine log ``out_log`` (open loop).

    ``notes`` (if given) receives what ingest assumed, one line each (a camera mounted
    from the mission for want of tf).

    ``policy`` defaults to the ``corelnav`` preset and ``gateway`` to the mission's models.
    Raises :class:`~adapters.robot.ingest.BagError` or ``MissionError`` for a bag that
    has nothing of the mission's robots (see :func:`~adapters.robot.ingest.load_bag`).
    """
    from adapters.robot.ingest import load_bag

    if policy is None:
        from engine.policies.presets import make_policy

        policy = make_policy("corelnav")
    if gateway is None:
        from corelnav.providers import build_gateway

        gateway = build_gateway(mission.models)
    mission = mission.model_copy(update={"backend": "robot"})
    from corelnav.backends import perceive

    bag = load_bag(bag_path, mission)
    if notes is not None:
        notes.extend(bag.notes)
    adapter = perceive(bag, mission)  # the mission's detector model, as live
    # the mission's budget as written; a bag shorter than it ends the run (``input_ended``)
    return run_mission(mission, adapter, policy, gateway, out=out_log, models_info=models_info, inputs=[bag_path])


def write_bag(mission: Mission, path: str | Path, policy: Policy, gateway: Gateway, ticks: int | None = None,
              storage: Literal["mcap", "sqlite3"] = "mcap") -> RunResult:
    """Run ``mission`` in the simulator closed-loop and record it as a ROS 2 bag at ``path``.

    Returns the simulated run's result (its engine log is not written); ``path`` must not exist.
    """
    from adapters.robot.bag import BagRecorder
    from adapters.robot.config import bridge_spec
    from adapters.sim.adapter import SimAdapter

    rec = BagRecorder(SimAdapter(), bridge_spec(mission), path, storage)
    try:
        return run_mission(mission, rec, policy, gateway, out=None, ticks=ticks)
    finally:
        rec.close()
