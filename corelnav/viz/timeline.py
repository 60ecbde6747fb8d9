"""Fold a log once and yield, per tick, what the visual outputs draw.

Why one module: the Rerun recording, the Foxglove export and the paper-style figure
show the same things (map, robots, trajectories, instances by hypothesis status,
topology, fields, cameras, verifications). Folding the log is the expensive part and
the rules for *what* a colour or a status means must not drift between outputs, so
the fold and those rules live here and the three writers only translate.

Visualization is an output of a log: nothing here feeds the engine loop, and everything
is derived from events with the engine's own pure reducers. A live viewer
(``corelnav.viz.live``) feeds :class:`SnapshotFolder` the events of a run as they are
recorded, so it folds them the same way as ``corelnav view`` folds the finished log.
"""

from __future__ import annotations

import base64
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from engine.events.base import Event
from engine.events.types import (
    FrameObserved,
    GoalsAssigned,
    MissionEnded,
    MissionStarted,
    ModelRequested,
    PanoramaCaptured,
    PolicyInvoked,
    RobotTurnBegan,
    VerificationJudged,
)
from engine.policies.config import FieldConfig, PolicyConfig, VerifyConfig, logged_config
from engine.reducers import reduce
from engine.reducers.state import FREE, OCCUPIED, UNKNOWN, MissionState, OccupancyMap

RGB = tuple[int, int, int]
Status = Literal["candidate", "uncertain", "verified", "rejected", "none"]

#: instance colours by hypothesis status (RGB); grey when no hypothesis refers to it
STATUS_COLORS: dict[str, RGB] = {
    "candidate": (66, 135, 245),
    "uncertain": (255, 150, 0),
    "verified": (230, 25, 25),
    "rejected": (120, 60, 160),
    "none": (150, 150, 150),
}
#: which status wins when several tasks' hypotheses name the same instance
STATUS_RANK: dict[str, int] = {"none": 0, "rejected": 1, "candidate": 2, "uncertain": 3, "verified": 4}
#: per-robot colours (RGB), indexed by the robot's index in the mission
ROBOT_COLORS: tuple[RGB, ...] = ((31, 119, 180), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194))
#: occupancy rendering (RGB): unknown, free, occupied
MAP_COLORS: dict[int, RGB] = {UNKNOWN: (128, 128, 128), FREE: (240, 240, 240), OCCUPIED: (30, 30, 30)}


@dataclass(frozen=True)
class Judgment:
    """A verification with the state it was judged on and the evidence image, if logged."""

    event: VerificationJudged
    state: MissionState
    #: the evidence image the verifier saw (PNG bytes from the request), when it was sent
    image_png: bytes | None = None
    #: the robot whose own judgment it was, when robots shared nothing (its view holds
    #: the ids the judgment names)
    robot: str | None = None

    @property
    def judged_on(self) -> MissionState:
        """The state whose ids the judgment names: the robot's own view, or the shared state."""
        if self.state.views and self.robot is not None:
            return self.state.view(self.robot)
        return self.state


@dataclass(frozen=True)
class TickSnapshot:
    """Everything drawn for one tick: the folded state after the tick, plus raw sensor events.

    ``frames``/``panoramas`` are the latest per robot *so far* (a camera panel keeps
    showing the last image); ``new_*`` are what happened during this tick, so writers
    that log only changes can do so.
    """

    tick: int
    state: MissionState
    frames: dict[str, FrameObserved]
    panoramas: dict[str, PanoramaCaptured]
    new_frames: tuple[FrameObserved, ...] = ()
    new_panoramas: tuple[PanoramaCaptured, ...] = ()
    goals: GoalsAssigned | None = None
    judgments: tuple[Judgment, ...] = ()
    ended: MissionEnded | None = None


@dataclass
class _Acc:
    frames: dict[str, FrameObserved] = field(default_factory=dict)
    panoramas: dict[str, PanoramaCaptured] = field(default_factory=dict)
    new_frames: list[FrameObserved] = field(default_factory=list)
    new_panoramas: list[PanoramaCaptured] = field(default_factory=list)
    judgments: list[Judgment] = field(default_factory=list)
    goals: GoalsAssigned | None = None
    ended: MissionEnded | None = None
    requests: dict[str, ModelRequested] = field(default_factory=dict)


def _snapshot(tick: int, state: MissionState, acc: _Acc) -> TickSnapshot:
    snap = TickSnapshot(
        tick=tick,
        state=state,
        frames=dict(acc.frames),
        panoramas=dict(acc.panoramas),
        new_frames=tuple(acc.new_frames),
        new_panoramas=tuple(acc.new_panoramas),
        goals=acc.goals,
        judgments=tuple(acc.judgments),
        ended=acc.ended,
    )
    acc.new_frames.clear()
    acc.new_panoramas.clear()
    acc.judgments.clear()
    return snap


def _request_image(req: ModelRequested | None) -> bytes | None:
    if req is None:
        return None
    b64 = req.payload.get("image_png_b64", req.payload.get("top_view_png_b64"))  # CoRelNav's, or VLN-Game's top view
    return base64.b64decode(b64) if isinstance(b64, str) else None


class SnapshotFolder:
    """The fold behind :func:`snapshots`, one event at a time (a live viewer feeds it as a run goes).

    ``feed`` returns the snapshot of the previous tick when an event of a later tick
    arrives; ``flush`` returns the snapshot of the tick in progress now (nothing when no
    event arrived since the last snapshot), so a caller that knows a tick is over (the
    runtime's ``on_tick``) need not wait for the next tick's first event.

    Events are folded when a snapshot is taken, not when fed: a caller that already holds
    the fold of every event fed so far (the runtime's own state, which ``on_tick``
    passes) hands it to ``flush(state)`` and the folder adopts it instead of folding the
    tick a second time. Judgments then carry that end-of-tick state rather than the state
    just before each judgment (the same up to what arrived later in the tick).
    """

    def __init__(self) -> None:
        self.state = MissionState()
        self.acc = _Acc()
        self.current: int | None = None
        self.dirty = False
        #: fed, not yet folded into ``state``
        self.unfolded: list[Event] = []

    def feed(self, e: Event) -> TickSnapshot | None:
        out = self.flush() if self.current is not None and e.tick > self.current else None
        self.current = e.tick if self.current is None else max(self.current, e.tick)
        self.unfolded.append(e)
        self.dirty = True
        acc = self.acc
        if isinstance(e, FrameObserved):
            acc.frames[e.robot] = e
            acc.new_frames.append(e)
        elif isinstance(e, PanoramaCaptured):
            acc.panoramas[e.robot] = e
            acc.new_panoramas.append(e)
        elif isinstance(e, GoalsAssigned):
            acc.goals = e
        elif isinstance(e, ModelRequested) and e.kind == "verify_relation":
            acc.requests[e.request_id] = e
        elif isinstance(e, MissionEnded):
            acc.ended = e
        return out

    def flush(self, state: MissionState | None = None) -> TickSnapshot | None:
        """The snapshot of the tick in progress; ``state``: the fold of every event fed, if known."""
        if self.current is None or not self.dirty:
            return None
        acc = self.acc
        turn = self.state.turn
        for e in self.unfolded:
            if isinstance(e, PolicyInvoked):
                turn = None
            elif isinstance(e, RobotTurnBegan):
                turn = e.robot
            if isinstance(e, VerificationJudged):
                acc.judgments.append(Judgment(e, self.state if state is None else state, _request_image(acc.requests.get(e.request_id)), turn))
            if state is None:
                self.state = reduce(self.state, e)
        if state is not None:
            self.state = state
        self.unfolded.clear()
        self.dirty = False
        return _snapshot(self.current, self.state, acc)


def snapshots(events: Sequence[Event]) -> Iterator[TickSnapshot]:
    """One snapshot per tick present in ``events`` (in order), each after the tick's last event.

    Works on any prefix of a log (a truncated file recovers complete chunks only), so
    the last snapshot may be a tick cut off mid-way; it is still a consistent fold.
    """
    folder = SnapshotFolder()
    for e in events:
        snap = folder.feed(e)
        if snap is not None:
            yield snap
    last = folder.flush()
    if last is not None:
        yield last


# ----------------------------------------------------------------------------- shared rules


def field_config(events: Sequence[Event]) -> FieldConfig:
    """The ``field`` section of the logged policy config (defaults if the log has none)."""
    if events and isinstance(events[0], MissionStarted):
        return PolicyConfig.model_validate(events[0].policy).field
    return PolicyConfig().field


def instance_status(state: MissionState) -> dict[int, Status]:
    """Per instance the strongest hypothesis status over all tasks ("none" without one).

    A target assigned to a task counts as verified even if its hypothesis is not (the
    ``embedding`` baseline assigns without verification).
    """
    out: dict[int, Status] = {iid: "none" for iid in state.instances}
    for h in state.hypotheses:
        if h.target_id in out and STATUS_RANK[h.status] > STATUS_RANK[out[h.target_id]]:
            out[h.target_id] = h.status
    for t in state.tasks:
        if t.instance is not None and t.instance in out:
            out[t.instance] = "verified"
    return out


def occupancy_rgb(occ: OccupancyMap) -> np.ndarray:
    """(H, W, 3) uint8 RGB of ``M_geo``, row 0 = lowest y (map convention, not image)."""
    img = np.empty((*occ.shape, 3), dtype=np.uint8)
    for value, color in MAP_COLORS.items():
        img[occ.grid == value] = color
    return img


def heat_rgb(h: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """A field grid (float) as an RGB heat map (OpenCV's inferno), row order kept; 0 stays dark."""
    import cv2

    top = float(vmax if vmax is not None else (h.max() if h.size else 0.0))
    norm = np.zeros(h.shape, dtype=np.uint8) if top <= 0.0 else np.clip(h / top * 255.0, 0, 255).astype(np.uint8)
    bgr = cv2.applyColorMap(norm, cv2.COLORMAP_INFERNO)
    return np.ascontiguousarray(bgr[:, :, ::-1])


def panorama_strip(p: PanoramaCaptured, height: int | None = None) -> np.ndarray | None:
    """The panorama's RGB views side by side (view order), or None when it has no RGB."""
    import cv2

    views = [v.rgb for v in p.views if v.rgb is not None]
    if not views:
        return None
    strip = np.concatenate([np.asarray(v) for v in views], axis=1)
    if height is not None and strip.shape[0] != height:
        w = max(1, int(round(strip.shape[1] * height / strip.shape[0])))
        strip = cv2.resize(strip, (w, height), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(strip)


def robot_color(state: MissionState, robot_id: str) -> RGB:
    for r in state.robots:
        if r.id == robot_id:
            return ROBOT_COLORS[r.index % len(ROBOT_COLORS)]
    return ROBOT_COLORS[0]


def judgment_text(j: Judgment) -> str:
    """One line for a verification: task, target, nodes, the verifier's answer and the gate."""
    e = j.event
    inst = j.state.instances.get(e.target_id)
    cat = inst.category if inst is not None else "?"
    gate = "gate passed" if e.gate else f"gate failed ({e.gate_reason})" if e.gate_reason else "gate failed"
    mode = "aggregated" if e.aggregated else "single-node"
    extra = " transport failure" if e.transport_failure else ""
    return f"tick {e.tick} task {e.task}: #{e.target_id} {cat} from nodes {list(e.nodes)} ({mode}) -> {e.answer}; {gate}{extra}"


def evidence_image(j: Judgment, roi_m: float, at_node: bool = False, surface_rows: bool = True) -> np.ndarray | None:
    """The evidence image of a verification: the logged one, else re-rendered from the state.

    Re-rendering uses the engine's own ``render_evidence`` on the state the judgment was
    made on, so it matches what the verifier was shown up to evidence that arrived
    between the request and its answer (the same tick, in practice).
    """
    import cv2

    from engine.policies.evidence import build_evidence, render_evidence

    if j.image_png is not None:
        img = cv2.imdecode(np.frombuffer(j.image_png, np.uint8), cv2.IMREAD_COLOR)
        if img is not None:
            return np.ascontiguousarray(img[:, :, ::-1])
    e = j.event
    st = j.judged_on
    if not e.nodes or e.target_id not in st.instances or any(n >= len(st.topology.nodes) for n in e.nodes):
        return None
    try:
        task = st.task(e.task).spec
    except KeyError:
        return None
    aggregated = e.aggregated or len(e.nodes) > 1
    ev = build_evidence(st, task, e.target_id, tuple(e.nodes), aggregated, roi_m, surface_rows, at_node)
    return render_evidence(st, ev)


def verify_roi(events: Sequence[Event]) -> float:
    """``verify.roi_m`` of the logged policy (evidence re-rendering needs it)."""
    return verify_settings(events).roi_m


def verify_settings(events: Sequence[Event]) -> VerifyConfig:
    """The logged policy's verification settings (ROI, rows, node snapshots), as it ran."""
    if events and isinstance(events[0], MissionStarted):
        return logged_config(events[0].policy).verify
    return PolicyConfig().verify
