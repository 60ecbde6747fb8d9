"""A recorded ROS 2 bag as engine observations: the bag's ticks and an open-loop adapter.

``bag_ticks(bag_path, mission)`` reads the bag (:mod:`adapters.robot.bagread`: a rosbag2
folder, or a single MCAP or SQLite3 file whatever its name), maps each topic
``/<namespace>/<topic>`` (or an absolute one such as ``/tf``) to a robot stream through
the mission's ``bridge`` section, checks each topic's type and embedded message
definition against the engine's (short ``pkg/Type`` names are fine; a compatible
difference such as an integer width decodes with the bag's own definition; an
incompatible one is a :class:`~adapters.robot.bagread.DefinitionError` naming the topic,
the field and both types), and feeds the messages, in receive-time (MCAP ``log_time``)
order, to the same :class:`~adapters.robot.sync.TeamAssembler` the live bridge uses.
Frames are matched to poses by their header stamps. Ticks
are cut by the live rule on the bag's clock: a tick ends when every active robot has a
fresh synchronized frame, or ``tick_period_s`` of bag time has passed. Each tick gives
the same ``PanoramaCaptured`` / ``ActionExecuted`` / ``FrameObserved`` (and
``RobotStatusChanged`` for robots silent past ``fault_timeout_s`` of bag time) events
(:class:`~adapters.robot.sync.TickBuilder`). A message the assembler refuses (a
detection naming an id absent from its mask, a category outside the vocabulary, a NaN
score, an image of the wrong size, bytes that do not decode) becomes an
``ObservationRejected`` naming the topic and the message's index, and ingest goes on.

``load_bag(bag_path, mission)`` checks the bag (it exists, has the mission's topics and
at least one synchronized frame of a mission robot; else :class:`BagError` /
``MissionError``) and returns a :class:`BagAdapter` that serves those ticks **open-loop**:
commands are accepted and ignored — the robots did what they did. This module only
produces observations; composing a run over them (policy, gateway, log) is the caller's
business (``corelnav.ingest.ingest_bag``, ``corelnav ingest``).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

from adapters.robot.bagread import BagError, open_bag
from adapters.robot.config import BridgeSpec, bridge_spec
from adapters.robot.keys import ros_topic
from adapters.robot.sync import (
    TEAM_STREAMS,
    Observation,
    TeamAssembler,
    TickBuilder,
    input_streams,
    stream_type,
)
from engine.events.base import Event
from engine.events.types import CommandIssued, PanoramaCaptured
from engine.mission import Mission, MissionError


def topic_map(spec: BridgeSpec) -> dict[str, tuple[str, str, str]]:
    """ROS topic → (robot, stream, message type) for every stream the bridge reads."""
    out: dict[str, tuple[str, str, str]] = {}
    for link in spec.robots:
        for stream, topic in input_streams(link).items():
            out[ros_topic(link.ns, topic)] = (link.id, stream, stream_type(link, stream))
    return out


def bag_ticks(bag_path: str | Path, mission: Mission, asm: TeamAssembler | None = None) -> Iterator[list[Event]]:
    """The bag's observations, tick by tick (tick 0 first), as engine events.

    ``asm`` (a fresh one by default) is the assembler fed; its ``notes`` say what was
    assumed (a camera mounted from the mission for want of tf).
    """
    spec = bridge_spec(mission)
    topics = topic_map(spec)
    asm = asm if asm is not None else TeamAssembler(spec, mission)
    robots = [r.id for r in mission.robots]
    tb = TickBuilder(asm, robots)
    with open_bag(bag_path) as bag:
        conns = [c for c in bag.connections if c.topic in topics]
        if not conns or all(topics[c.topic][1] in TEAM_STREAMS for c in conns):
            raise BagError(f"{bag_path}: no topic of the mission's robots (expected e.g. {sorted(topics)[:3]})")
        # every definition is checked before the first tick: a bag that cannot be read is refused whole
        decoders = {c.topic: bag.decoder(c, topics[c.topic][2]) for c in conns}
        tick = 0
        t_start: float | None = None
        frames: dict[str, Observation] = {}
        pans: dict[str, PanoramaCaptured] = {}
        index: dict[str, int] = {}  # per topic, the message's index in the bag (from 0)
        for conn, t_ns, data in bag.messages({c.topic for c in conns}):
            k = index[conn.topic] = index.get(conn.topic, -1) + 1
            now = t_ns / 1e9
            if t_start is None:
                t_start = now
            robot, stream, typ = topics[conn.topic]
            where = f"{conn.topic} message #{k}"
            try:
                msg = decoders[conn.topic](data)
            except Exception as e:  # a message that does not deserialize: refused, named
                asm.refuse(robot, stream, f"cannot decode {typ} ({type(e).__name__})", where)
                continue
            asm.on_message(robot, stream, msg, now, where=where)
            if stream in TEAM_STREAMS:
                continue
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
                status = tb.update_status(frames, now, spec.fault_timeout_s, start=tick == 0)
                yield tb.events(tick, frames, pans, status, with_action=tick > 0)
                tick += 1
                t_start, frames, pans = now, {}, {}


class BagAdapter:
    """Serves a bag's ticks as an adapter; commands are ignored (open loop)."""

    name = "robot"

    def __init__(self, ticks: Sequence[list[Event]], notes: Sequence[str] = ()):
        self._ticks = list(ticks)
        self.ignored: list[CommandIssued] = []
        #: what ingest assumed, once each (e.g. a camera mounted from the mission for want of tf)
        self.notes = list(notes)

    @property
    def n_ticks(self) -> int:
        return len(self._ticks)

    @property
    def last_tick(self) -> int:
        """The bag's last tick (``engine.adapter.Recording``): the mission ends there, ``input_ended``."""
        return len(self._ticks) - 1

    def start(self, mission: Mission) -> list[Event]:
        return list(self._ticks[0])

    def execute(self, commands: Sequence[CommandIssued], tick: int) -> list[Event]:
        self.ignored.extend(commands)
        return list(self._ticks[tick]) if tick < len(self._ticks) else []

    def close(self) -> None:
        return None


def load_bag(bag_path: str | Path, mission: Mission) -> BagAdapter:
    """The bag's ticks as an open-loop adapter, after checking that there is something to ingest.

    Raises :class:`~adapters.robot.bagread.BagError` for a missing or unreadable bag, one
    without the mission's topics or without a synchronized frame,
    :class:`~adapters.robot.bagread.DefinitionError` for a topic whose type or embedded
    definition the engine cannot read, and ``MissionError`` when the first tick has no
    frame of the mission's robots.
    """
    if not Path(bag_path).exists():
        raise BagError(f"{bag_path}: bag not found")
    asm = TeamAssembler(bridge_spec(mission), mission)
    ticks = list(bag_ticks(bag_path, mission, asm))
    if not ticks:
        raise BagError(f"{bag_path}: no synchronized frame of every robot in the bag")
    robots = {getattr(e, "robot", None) for e in ticks[0]}
    if not robots & {r.id for r in mission.robots}:
        raise MissionError(f"{bag_path}: no frame of the mission's robots")
    return BagAdapter(ticks, asm.notes)
