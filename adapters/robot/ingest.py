"""Turn a recorded ROS 2 bag into an engine log, running the engine open-loop over it.

``ingest(bag_path, mission, out_log)`` reads the bag (MCAP or SQLite3 storage) with
``rosbags.rosbag2.Reader``, maps each topic ``/<namespace>/<topic>`` to a robot stream
through the mission's ``bridge`` section, and feeds the messages, in receive-time order,
to the same :class:`~adapters.robot.bridge.TeamAssembler` the live bridge uses. Ticks
are cut by the live rule on the bag's clock: a tick ends when every active robot has a
fresh synchronized frame, or ``tick_period_s`` of bag time has passed. Each tick gives
the same ``PanoramaCaptured`` / ``ActionExecuted`` / ``FrameObserved`` (and
``RobotStatusChanged`` for robots silent past ``fault_timeout_s`` of bag time) events.

The engine then runs over these ticks **open-loop**: the policy decides as usual and
its commands are logged, but nothing executes them — the robots did what they did. The
result is an ordinary engine log: ``corelnav inspect`` and ``corelnav replay --check``
accept it.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from adapters.robot import messages as rm
from adapters.robot.bridge import (
    Observation,
    TeamAssembler,
    TickBuilder,
    input_streams,
    stream_type,
)
from adapters.robot.config import BridgeSpec, bridge_spec
from adapters.robot.keys import ros_topic
from engine.events.base import Event
from engine.events.types import CommandIssued, PanoramaCaptured
from engine.gateway import Gateway
from engine.mission import Mission, MissionError
from engine.policies.base import Policy
from engine.runtime import RunResult, run_mission


class BagError(ValueError):
    """A bag that cannot be ingested (missing, unreadable, no topic of the mission's robots)."""


def topic_map(spec: BridgeSpec) -> dict[str, tuple[str, str, str]]:
    """ROS topic → (robot, stream, message type) for every stream the bridge reads."""
    out: dict[str, tuple[str, str, str]] = {}
    for link in spec.robots:
        for stream, topic in input_streams(link).items():
            out[ros_topic(link.ns, topic)] = (link.id, stream, stream_type(link, stream))
    return out


def bag_ticks(bag_path: str | Path, mission: Mission) -> Iterator[list[Event]]:
    """The bag's observations, tick by tick (tick 0 first), as engine events."""
    from rosbags.rosbag2 import Reader

    spec = bridge_spec(mission)
    topics = topic_map(spec)
    asm = TeamAssembler(spec, mission)
    robots = [r.id for r in mission.robots]
    tb = TickBuilder(asm, robots)
    try:
        reader = Reader(Path(bag_path))
        reader.open()
    except Exception as e:
        raise BagError(f"{bag_path}: cannot open bag ({type(e).__name__}: {e})") from None
    try:
        conns = [c for c in reader.connections if c.topic in topics]
        if not conns:
            raise BagError(f"{bag_path}: no topic of the mission's robots (expected e.g. {sorted(topics)[:3]})")
        tick = 0
        t_start: float | None = None
        frames: dict[str, Observation] = {}
        pans: dict[str, PanoramaCaptured] = {}
        for conn, t_ns, data in reader.messages(connections=conns):
            now = t_ns / 1e9
            if t_start is None:
                t_start = now
            robot, stream, typ = topics[conn.topic]
            if conn.msgtype != typ:
                raise BagError(f"{bag_path}: topic {conn.topic} has type {conn.msgtype}, expected {typ}")
            asm.on_message(robot, stream, rm.decode(data, typ), now)
            active = [r for r in robots if tb.state[r].status == "active"]
            for r in robots:
                if r not in frames:
                    obs = asm.fresh(r, tb.state[r].last_stamp)
                    if obs is not None:
                        frames[r] = obs
                if tick > 0 and r not in pans:
                    pan = asm.panorama(r, t_start)
                    if pan is not None:
                        pans[r] = pan
            done = all(r in frames for r in active) if tick == 0 else (
                all(r in frames for r in active) or now - t_start >= spec.tick_period_s)
            if done and frames:
                status = _status(asm, tb, spec, frames, now, tick)
                yield tb.events(tick, frames, pans, status, with_action=tick > 0)
                tick += 1
                t_start, frames, pans = now, {}, {}
    finally:
        reader.close()


def _status(asm: TeamAssembler, tb: TickBuilder, spec: BridgeSpec, frames: dict[str, Observation], now: float,
            tick: int) -> dict[str, tuple[str, str]]:
    out: dict[str, tuple[str, str]] = {}
    for r, rs in tb.state.items():
        last = asm.streams[r].last_rx
        if rs.status == "faulted" and r in frames:
            out[r], rs.status = ("reconnected", "frames again"), "active"
        elif rs.status == "active" and r not in frames and (tick == 0 or last is None or now - last > spec.fault_timeout_s):
            out[r], rs.status = ("faulted", "no frame at start" if tick == 0 else "silent in the bag"), "faulted"
    return out


class BagAdapter:
    """Serves a bag's ticks as an adapter; commands are ignored (open loop)."""

    name = "robot"

    def __init__(self, ticks: Sequence[list[Event]]):
        self._ticks = list(ticks)
        self.ignored: list[CommandIssued] = []

    @property
    def n_ticks(self) -> int:
        return len(self._ticks)

    def start(self, mission: Mission) -> list[Event]:
        return list(self._ticks[0])

    def execute(self, commands: Sequence[CommandIssued], tick: int) -> list[Event]:
        self.ignored.extend(commands)
        return list(self._ticks[tick]) if tick < len(self._ticks) else []

    def close(self) -> None:
        return None


def ingest(bag_path: str | Path, mission: Mission, out_log: str | Path, policy: Policy | None = None,
           gateway: Gateway | None = None, models_info: dict[str, Any] | None = None) -> RunResult:
    """Ingest ``bag_path`` for ``mission`` into the engine log ``out_log`` (open-loop)."""
    if policy is None:
        from engine.policies.presets import make_policy

        policy = make_policy("corelnav")
    if gateway is None:
        from corelnav.providers import build_gateway

        gateway = build_gateway(mission.models)
    mission = mission.model_copy(update={"backend": "robot"})
    if not Path(bag_path).exists():
        raise BagError(f"{bag_path}: bag not found")
    ticks = list(bag_ticks(bag_path, mission))
    if not ticks:
        raise BagError(f"{bag_path}: no synchronized frame of every robot in the bag")
    robots = {getattr(e, "robot", None) for e in ticks[0]}
    if not robots & {r.id for r in mission.robots}:
        raise MissionError(f"{bag_path}: no frame of the mission's robots")
    adapter = BagAdapter(ticks)
    return run_mission(mission, adapter, policy, gateway, out=out_log, ticks=min(len(ticks), mission.budget_ticks),
                       models_info=models_info)
