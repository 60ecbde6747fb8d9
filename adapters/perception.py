"""The perception model: a detector and tracker's errors, as one stage wrapping any adapter.

Why a wrapper: observations are what a sensor and its detector said, never the world's
truth. The simulator renders *oracle* frames (mask = world object ids, true labels,
score 1.0, exact depth, true pose); a robot's bag or bridge delivers what its own
detector said. :class:`PerceivedAdapter` sits between either of them and the engine, in
Gymnasium's wrapper sense: it passes commands through unchanged and rewrites every
``FrameObserved`` and ``PanoramaCaptured`` the inner adapter returns. Because it reads
nothing but those events (no world, no renderer), a recorded bag is replayed under the
same perturbations as a live simulator run.

Per image (a frame or one panorama view), in this order:

1. **misses** — each detection of the inner frame is dropped with probability
   ``1 - (1 - miss_base)(1 - p_far)(1 - p_small)(1 - p_occ)``: ``p_far = miss_per_m *
   max(0, d - miss_near_m)`` with ``d`` the median depth under the mask;
   ``p_small = 1 / (1 + (a / miss_small_area)^2)`` with ``a`` the mask's share of the
   image; ``p_occ = miss_occlusion * o`` with ``o`` the occluded share of the mask's
   boundary (boundary pixels whose neighbour is a surface more than 15 cm and 10 % nearer:
   a proxy for the fraction of the object's expected pixels hidden, which the wrapper
   cannot know without the world; truncation by the image edge is not counted, detectors
   cope with it far better than with occlusion);
2. **merges** — with probability ``merge_rate`` two touching detections become one (the
   larger one's id and label: under-segmentation);
3. **tracking** — inner ids become the robot's *local* ids from a per-robot counter
   (robots draw from disjoint ranges, so no id is ever shared between robots): a perfect
   tracker keeps an object's id for good; ``switch_rate`` gives a detected object a new id
   (a track switch), and an object unseen for more than ``track_memory_ticks`` ticks gets
   a new id when it comes back (a lost track);
4. **labels and scores** — with probability ``confusion_rate`` a detection's category is
   replaced by a look-alike (``confusion_groups``, by default
   :data:`adapters.sim.catalog.CONFUSION_GROUPS`); true detections score
   ``Beta(*score_tp) * (0.5 + 0.5 q)`` with ``q`` the detection's ease (1 minus the far,
   small and occluded miss terms), false positives ``Beta(*score_fp)`` (``score_tp=None``
   keeps the inner score);
5. **mask boundaries** — each detection's mask is dilated (``dilate_rate``) into
   undetected pixels, so its boundary pixels carry the background's depth, or eroded
   (``erode_rate``), by 1..``boundary_px`` pixels;
6. **false positives** — ``Poisson(fp_per_frame)`` blobs over undetected pixels, each a
   rectangle of ``fp_size`` (fraction of the image's sides) with a random vocabulary label;
7. **depth noise** — every valid depth pixel gets ``N(0, sigma(d))`` with
   ``sigma(d) = depth_sigma_mm + depth_sigma_quad_mm * (d - depth_sigma_d0_m)^2``
   (millimetres, ``d`` in metres: the structured-light model of Nguyen, Izadi & Lovell 2012).

Poses: the *reported* pose (``FrameObserved.pose``, ``PanoramaCaptured.pose`` and the
panorama views' map-frame yaws) is the true
pose plus an odometry drift that grows with the distance travelled — read from the inner
adapter's ``ActionExecuted.distance``: ``drift_m_per_m`` metres per metre in a slowly
wandering direction and ``drift_yaw_deg_per_m`` degrees per metre of a fixed sign — and a
fixed per-robot camera extrinsic error (``extrinsic_xy_m``, ``extrinsic_yaw_deg``, drawn
once per robot, in the robot's frame). ``ActionExecuted.pose_gt`` stays the truth (scoring
reads it).

Profiles (:data:`PROFILES`): ``oracle`` is the paper's simulation setting (everything
exact; ids still become per-robot local ids, a perfect tracker); ``realistic`` and
``harsh`` set every knob; any knob can be set on its own on top of a profile
(``mission.perception = {"profile": "realistic", "switch_rate": 0.0}``). The numbers and
the published evaluations they come from are in ``docs/architecture.md`` ("Perception
model").

Randomness: numpy Generators seeded by (seed, stage, robot, tick, view) — a separate
stream per stage (detection, masks, false positives, depth, drift) — so a run is
reproducible and one robot's perturbations never depend on another robot's frames or
actions. The seed is the mission's unless ``perception.seed`` (or the ``seed`` argument)
says otherwise.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator

from engine.events.base import Event, Frozen, Pose
from engine.events.types import (
    ActionExecuted,
    CommandIssued,
    Detection,
    FrameObserved,
    PanoramaCaptured,
    PanoramaView,
)
from engine.mission import Mission, MissionError
from engine.vocabulary import CATEGORIES as VOCABULARY

Profile = Literal["oracle", "realistic", "harsh"]

#: a neighbour nearer than a boundary pixel by more than this (mm) and this share of its
#: depth hides the object behind it; the floor or a table top just in front of an object's
#: base is nearer too, but by less (one pixel row spans ~3% of the depth at 160x120)
OCCLUDER_MARGIN_MM = 150
OCCLUDER_MARGIN_REL = 0.1
#: a false-positive blob needs at least this many undetected pixels
FP_MIN_PX = 4
MAX_LOCAL_ID = 65535
#: bump when ``snapshot()``'s record or what the model keeps between ticks changes
SNAPSHOT_FORMAT = 1


class PerceptionSpec(Frozen):
    """Every knob of the perception model; unset knobs take the profile's value.

    ``PerceptionSpec(profile="realistic", switch_rate=0.0)`` is the realistic model
    without track switches. Probabilities are per detection and image unless stated.
    """

    profile: Profile = "oracle"
    #: the perturbations' seed; None: the mission's seed
    seed: int | None = None
    # -- tracker
    #: a detected object gets a new local id (a track switch)
    switch_rate: float = Field(0.0, ge=0.0, le=1.0)
    #: an object unseen for more than this many ticks gets a new id; None: never forgotten
    track_memory_ticks: int | None = Field(None, ge=0)
    # -- misses
    miss_base: float = Field(0.0, ge=0.0, le=1.0)
    #: extra miss probability per metre of median mask depth beyond ``miss_near_m``
    miss_per_m: float = Field(0.0, ge=0.0, le=10.0)
    miss_near_m: float = Field(2.0, ge=0.0, le=100.0)
    #: mask area (share of the image) at which the small-object miss probability is 1/2; 0: off
    miss_small_area: float = Field(0.0, ge=0.0, le=1.0)
    #: miss probability of a detection whose boundary is entirely occluded (scaled by the share)
    miss_occlusion: float = Field(0.0, ge=0.0, le=1.0)
    # -- false positives
    #: mean number of false-positive blobs per image (Poisson)
    fp_per_frame: float = Field(0.0, ge=0.0, le=20.0)
    #: a blob's height and width as a share of the image's, drawn in [lo, hi]
    fp_size: tuple[float, float] = (0.05, 0.25)
    # -- labels and scores
    confusion_rate: float = Field(0.0, ge=0.0, le=1.0)
    #: look-alike groups; None: ``adapters.sim.catalog.CONFUSION_GROUPS``
    confusion_groups: tuple[tuple[str, ...], ...] | None = None
    #: Beta(a, b) of a true detection's score (times 0.5 + 0.5 * ease); None keeps the inner score
    score_tp: tuple[float, float] | None = None
    #: Beta(a, b) of a false positive's score
    score_fp: tuple[float, float] = (2.0, 3.0)
    # -- masks
    #: per image: two touching detections reported as one
    merge_rate: float = Field(0.0, ge=0.0, le=1.0)
    dilate_rate: float = Field(0.0, ge=0.0, le=1.0)
    erode_rate: float = Field(0.0, ge=0.0, le=1.0)
    #: the most pixels a mask is dilated or eroded by (1..boundary_px, uniform)
    boundary_px: int = Field(1, ge=1, le=8)
    # -- depth: sigma(d) = depth_sigma_mm + depth_sigma_quad_mm * (d - depth_sigma_d0_m)^2
    depth_sigma_mm: float = Field(0.0, ge=0.0, le=1000.0)
    depth_sigma_quad_mm: float = Field(0.0, ge=0.0, le=1000.0)
    depth_sigma_d0_m: float = Field(0.4, ge=0.0, le=10.0)
    # -- pose (reported poses only)
    drift_m_per_m: float = Field(0.0, ge=0.0, le=1.0)
    drift_yaw_deg_per_m: float = Field(0.0, ge=0.0, le=90.0)
    #: the drift is bounded, as for a robot that localizes in a map (AMCL, a SLAM
    #: back end) rather than dead-reckoning: at most this far / this many degrees off
    drift_max_m: float = Field(1e9, ge=0.0)
    drift_max_yaw_deg: float = Field(180.0, ge=0.0, le=180.0)
    #: standard deviation of the fixed per-robot camera offset along x and y (robot frame)
    extrinsic_xy_m: float = Field(0.0, ge=0.0, le=1.0)
    #: standard deviation of the fixed per-robot camera yaw offset
    extrinsic_yaw_deg: float = Field(0.0, ge=0.0, le=45.0)

    @model_validator(mode="before")
    @classmethod
    def _profile_defaults(cls, data: Any) -> Any:
        if isinstance(data, Mapping):
            profile = data.get("profile", "oracle")
            if isinstance(profile, str) and profile in PROFILES:
                return {**PROFILES[profile], **data}
        return data

    @model_validator(mode="after")
    def _check(self) -> PerceptionSpec:
        lo, hi = self.fp_size
        if not 0.0 < lo <= hi <= 1.0:
            raise ValueError(f"fp_size: expected 0 < lo <= hi <= 1, got {self.fp_size}")
        for name in ("score_tp", "score_fp"):
            ab = getattr(self, name)
            if ab is not None and not (ab[0] > 0 and ab[1] > 0 and all(map(math.isfinite, ab))):
                raise ValueError(f"{name}: expected two positive Beta parameters, got {ab}")
        if self.dilate_rate + self.erode_rate > 1.0 + 1e-12:
            raise ValueError("dilate_rate + erode_rate: expected at most 1")
        for g in self.confusion_groups or ():
            bad = [c for c in g if c not in VOCABULARY]
            if bad:
                raise ValueError(f"confusion_groups: {bad} not in the vocabulary (engine/vocabulary.py)")
        return self

    def groups(self) -> tuple[tuple[str, ...], ...]:
        if self.confusion_groups is not None:
            return self.confusion_groups
        from adapters.sim.catalog import CONFUSION_GROUPS

        return CONFUSION_GROUPS


#: The profiles' knob values (see docs/architecture.md, "Perception model", for sources).
PROFILES: dict[str, dict[str, Any]] = {
    "oracle": {},
    "realistic": {
        "switch_rate": 0.02,
        "track_memory_ticks": 4,
        "miss_base": 0.05,
        "miss_per_m": 0.05,
        "miss_near_m": 2.0,
        "miss_small_area": 32 * 32 / (640 * 480),
        "miss_occlusion": 0.6,
        "fp_per_frame": 0.1,
        "fp_size": (0.05, 0.25),
        "confusion_rate": 0.05,
        "score_tp": (5.0, 2.0),
        "score_fp": (2.0, 3.0),
        "merge_rate": 0.02,
        "dilate_rate": 0.3,
        "erode_rate": 0.3,
        "boundary_px": 2,
        "depth_sigma_mm": 1.2,
        "depth_sigma_quad_mm": 1.9,
        "depth_sigma_d0_m": 0.4,
        "drift_m_per_m": 0.01,
        "drift_yaw_deg_per_m": 0.2,
        "drift_max_m": 0.1,
        "drift_max_yaw_deg": 2.0,
        "extrinsic_xy_m": 0.01,
        "extrinsic_yaw_deg": 1.0,
    },
    "harsh": {
        "switch_rate": 0.1,
        "track_memory_ticks": 1,
        "miss_base": 0.15,
        "miss_per_m": 0.1,
        "miss_near_m": 1.5,
        "miss_small_area": 0.01,
        "miss_occlusion": 0.9,
        "fp_per_frame": 0.5,
        "fp_size": (0.05, 0.3),
        "confusion_rate": 0.2,
        "score_tp": (3.0, 2.0),
        "score_fp": (2.0, 2.0),
        "merge_rate": 0.1,
        "dilate_rate": 0.5,
        "erode_rate": 0.3,
        "boundary_px": 3,
        "depth_sigma_mm": 2.5,
        "depth_sigma_quad_mm": 4.0,
        "depth_sigma_d0_m": 0.4,
        "drift_m_per_m": 0.03,
        "drift_yaw_deg_per_m": 1.0,
        "drift_max_m": 0.3,
        "drift_max_yaw_deg": 5.0,
        "extrinsic_xy_m": 0.03,
        "extrinsic_yaw_deg": 3.0,
    },
}


def _first_error(e: ValidationError) -> tuple[str, str]:
    err = e.errors()[0]
    loc = ".".join(str(p) for p in err.get("loc", ()))
    return loc, str(err.get("msg", "invalid")).splitlines()[0]


def spec_for_mission(mission: Mission, where: str = "mission") -> PerceptionSpec:
    """The mission's perception spec: ``mission.perception`` over the legacy ``mission.noise``.

    A bad section raises :class:`~engine.mission.MissionError` naming the field.
    """
    data: dict[str, Any] = {}
    if mission.noise:
        from adapters.sim.noise import perception_overrides

        try:
            data.update(perception_overrides(mission.noise))
        except ValidationError as e:
            loc, msg = _first_error(e)
            raise MissionError(f"{where}: field 'noise.{loc}': {msg}") from None
    data.update(mission.perception)
    try:
        return PerceptionSpec.model_validate(data)
    except ValidationError as e:
        loc, msg = _first_error(e)
        raise MissionError(f"{where}: field 'perception{'.' + loc if loc else ''}': {msg}") from None


# ----------------------------------------------------------------------------- randomness


def _rng(*parts: object) -> np.random.Generator:
    """A Generator from printable parts (the recipe of ``adapters.sim.world.stable_seed``)."""
    text = "\x1f".join(repr(p) for p in parts)
    return np.random.default_rng(int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1)


# ----------------------------------------------------------------------------- per robot


@dataclass
class _Robot:
    """One robot's tracker and odometry: local id range, tracks, drift, camera offset."""

    lo: int
    hi: int
    next_id: int
    wrapped: bool = False
    #: inner id -> (local id, last tick detected)
    tracks: dict[int, tuple[int, int]] = field(default_factory=dict)
    drift: tuple[float, float, float] = (0.0, 0.0, 0.0)
    drift_dir: float = 0.0
    drift_sign: float = 1.0
    extrinsic: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class _Image:
    mask: np.ndarray
    detections: tuple[Detection, ...]
    depth: np.ndarray


class PerceivedAdapter:
    """Any adapter, seen through the perception model of ``spec`` (an Adapter itself).

    Attributes the wrapper does not define (``score``, ``n_ticks``, ``robots``...) are the
    inner adapter's, as with a Gymnasium wrapper; ``unwrapped`` is the innermost adapter.
    """

    def __init__(self, inner: Any, spec: PerceptionSpec | Mapping[str, Any] | None = None, seed: int | None = None):
        self.inner = inner
        self.name: str = inner.name
        self.spec = spec if isinstance(spec, PerceptionSpec) else PerceptionSpec.model_validate(dict(spec or {}))
        self._seed_arg = seed
        self.seed = 0
        self._robots: dict[str, _Robot] = {}
        self._groups: dict[str, tuple[str, ...]] = {}

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    @property
    def unwrapped(self) -> Any:
        inner = self.inner
        return inner.unwrapped if isinstance(inner, PerceivedAdapter) else inner

    # -- protocol
    def start(self, mission: Mission) -> list[Event]:
        self._reset(mission)
        return self._perceive(self.inner.start(mission))

    def execute(self, commands: Sequence[CommandIssued], tick: int) -> list[Event]:
        return self._perceive(self.inner.execute(commands, tick))

    def close(self) -> None:
        self.inner.close()

    # -- snapshot / restore (engine.adapter.Snapshottable), where the inner adapter has them
    def snapshot(self) -> dict[str, Any]:
        """The inner adapter's snapshot and each robot's tracker and odometry error.

        The noise itself needs no state: every draw comes from a Generator seeded by
        (seed, stage, robot, tick, view), so a restored adapter draws the same.
        """
        take = getattr(self.inner, "snapshot", None)
        if take is None:
            raise NotImplementedError(f"{type(self.inner).__name__} has no snapshot")
        inner = take()
        robots = {
            rid: {"lo": rb.lo, "hi": rb.hi, "next_id": rb.next_id, "wrapped": rb.wrapped,
                  "tracks": [[k, lid, last] for k, (lid, last) in sorted(rb.tracks.items())],
                  "drift": list(rb.drift), "drift_dir": rb.drift_dir, "drift_sign": rb.drift_sign, "extrinsic": list(rb.extrinsic)}
            for rid, rb in self._robots.items()
        }
        return {"adapter": "perceived", "format": SNAPSHOT_FORMAT, "spec": self.spec.model_dump(mode="json"), "seed": self.seed,
                "robots": robots, "inner": inner}

    def restore(self, mission: Mission, snap: dict[str, Any]) -> None:
        if snap.get("adapter") != "perceived" or snap.get("format") != SNAPSHOT_FORMAT:
            raise ValueError("not a snapshot of this perception model's version")
        if snap.get("spec") != self.spec.model_dump(mode="json"):
            raise ValueError("the snapshot was taken with another perception spec")
        self._reset(mission)
        if snap.get("seed") != self.seed or set(snap.get("robots", {})) != set(self._robots):
            raise ValueError("the snapshot's perception seed or robots are not the mission's")
        self.inner.restore(mission, snap["inner"])
        for rid, r in snap["robots"].items():
            self._robots[rid] = _Robot(
                lo=int(r["lo"]), hi=int(r["hi"]), next_id=int(r["next_id"]), wrapped=bool(r["wrapped"]),
                tracks={int(k): (int(lid), int(last)) for k, lid, last in r["tracks"]},
                drift=(float(r["drift"][0]), float(r["drift"][1]), float(r["drift"][2])), drift_dir=float(r["drift_dir"]),
                drift_sign=float(r["drift_sign"]),
                extrinsic=(float(r["extrinsic"][0]), float(r["extrinsic"][1]), float(r["extrinsic"][2])),
            )

    # -- state
    def _reset(self, mission: Mission) -> None:
        sp = self.spec
        self.seed = int(self._seed_arg if self._seed_arg is not None else sp.seed if sp.seed is not None else mission.seed)
        n = max(1, len(mission.robots))
        size = MAX_LOCAL_ID // n
        self._robots = {}
        for k, r in enumerate(mission.robots):
            rb = _Robot(lo=1 + k * size, hi=(k + 1) * size, next_id=1 + k * size)
            g = _rng("perception-pose", self.seed, r.id)
            ex, ey = (float(v) for v in g.normal(0.0, 1.0, 2) * sp.extrinsic_xy_m)
            eyaw = math.radians(float(g.normal(0.0, 1.0)) * sp.extrinsic_yaw_deg)
            rb.extrinsic = (ex, ey, eyaw)
            rb.drift_dir = float(g.uniform(-math.pi, math.pi))
            rb.drift_sign = 1.0 if g.random() < 0.5 else -1.0
            self._robots[r.id] = rb
        groups = sp.groups()
        self._groups = {c: tuple(sorted({x for grp in groups if c in grp for x in grp} - {c})) for grp in groups for c in grp}

    def _robot(self, robot: str) -> _Robot:
        rb = self._robots.get(robot)
        if rb is None:
            raise ValueError(f"PerceivedAdapter: event for robot {robot!r}, not one of the mission's robots")
        return rb

    def _alloc(self, rb: _Robot, tick: int) -> int:
        """The robot's next local id; after the range wrapped, one no live track holds."""
        mem = self.spec.track_memory_ticks
        live: set[int] = set()
        if rb.wrapped:
            live = {lid for lid, last in rb.tracks.values() if mem is None or tick - last <= mem}
        for _ in range(rb.hi - rb.lo + 1):
            lid = rb.next_id
            if lid >= rb.hi:
                rb.next_id, rb.wrapped = rb.lo, True
            else:
                rb.next_id = lid + 1
            if lid not in live:
                return lid
        raise RuntimeError(f"PerceivedAdapter: no free local id left in {rb.lo}..{rb.hi}")

    # -- events
    def _perceive(self, events: Sequence[Event]) -> list[Event]:
        out: list[Event] = []
        for ev in events:
            if isinstance(ev, ActionExecuted):
                self._moved(ev)
                out.append(ev)
            elif isinstance(ev, FrameObserved):
                rb = self._robot(ev.robot)
                im = self._image(rb, ev.robot, ev.tick, -1, ev.mask, ev.detections, ev.depth)
                out.append(ev.model_copy(update={"mask": im.mask, "detections": im.detections, "depth": im.depth,
                                                 "pose": self._reported(rb, ev.pose)}))
            elif isinstance(ev, PanoramaCaptured):
                rb = self._robot(ev.robot)
                pose = self._reported(rb, ev.pose)
                turn = pose.yaw - ev.pose.yaw  # the views' map-frame yaws carry the same heading error
                views = []
                for k, v in enumerate(ev.views):
                    im = self._image(rb, ev.robot, ev.tick, k, v.mask, v.detections, v.depth)
                    yaw = v.yaw if turn == 0.0 else math.atan2(math.sin(v.yaw + turn), math.cos(v.yaw + turn))
                    views.append(PanoramaView(yaw=yaw, depth=im.depth, mask=im.mask, detections=im.detections, rgb=v.rgb))
                out.append(ev.model_copy(update={"views": tuple(views), "pose": pose}))
            else:
                out.append(ev)
        return out

    def _moved(self, ev: ActionExecuted) -> None:
        sp = self.spec
        rb = self._robot(ev.robot)
        d = float(ev.distance)
        if d <= 0 or (sp.drift_m_per_m <= 0 and sp.drift_yaw_deg_per_m <= 0):
            return
        g = _rng("perception-drift", self.seed, ev.robot, ev.tick)
        wander, yaw_noise = (float(v) for v in g.normal(0.0, 1.0, 2))
        ang = rb.drift_dir + 0.3 * wander
        m = sp.drift_m_per_m * d
        dx, dy, dyaw = rb.drift
        dyaw += rb.drift_sign * math.radians(sp.drift_yaw_deg_per_m) * d * (1.0 + 0.5 * yaw_noise)
        cap = math.radians(sp.drift_max_yaw_deg)
        dyaw = max(-cap, min(cap, dyaw))
        dx, dy = dx + m * math.cos(ang), dy + m * math.sin(ang)
        r = math.hypot(dx, dy)
        if r > sp.drift_max_m:  # localization keeps the error bounded: it turns back inward
            dx, dy = dx * sp.drift_max_m / r, dy * sp.drift_max_m / r
            rb.drift_dir = math.atan2(-dy, -dx)
        rb.drift = (dx, dy, dyaw)

    def _reported(self, rb: _Robot, p: Pose) -> Pose:
        dx, dy, dyaw = rb.drift
        ex, ey, eyaw = rb.extrinsic
        if dx == dy == dyaw == ex == ey == eyaw == 0.0:
            return p
        x, y, yaw = p.x + dx, p.y + dy, p.yaw + dyaw
        c, s = math.cos(yaw), math.sin(yaw)
        x, y, yaw = x + c * ex - s * ey, y + s * ex + c * ey, yaw + eyaw
        return Pose(x=x, y=y, yaw=math.atan2(math.sin(yaw), math.cos(yaw)))

    # -- one image
    def _image(self, rb: _Robot, robot: str, tick: int, view: int, mask: np.ndarray,
               detections: Sequence[Detection], depth: np.ndarray) -> _Image:
        sp = self.spec
        mask = np.asarray(mask)
        h, w = mask.shape
        given = {d.id: d for d in detections}
        flat = mask.reshape(-1).astype(np.intp)
        area = np.bincount(flat)  # pixels per id (uint16 ids: a direct index, no sort)
        ids = [int(i) for i in np.flatnonzero(area) if i != 0 and int(i) in given]
        n = len(ids)
        # -- misses
        far = np.zeros(n)
        small = np.zeros(n)
        occ = np.zeros(n)
        if n and (sp.miss_per_m > 0 or sp.miss_small_area > 0 or sp.miss_occlusion > 0 or sp.score_tp is not None):
            frac = area[ids].astype(float) / float(h * w)
            if sp.miss_small_area > 0:
                small = 1.0 / (1.0 + (frac / sp.miss_small_area) ** 2)
            if sp.miss_per_m > 0:
                dist = np.array([_median_depth_m(mask, depth, i) for i in ids])
                far = np.minimum(1.0, sp.miss_per_m * np.maximum(0.0, dist - sp.miss_near_m))
            if sp.miss_occlusion > 0:
                occ = sp.miss_occlusion * _occluded_share(mask, depth, flat, len(area))[ids]
        ease = (1.0 - far) * (1.0 - small) * (1.0 - occ)
        p_miss = 1.0 - (1.0 - sp.miss_base) * ease
        g = _rng("perception-detect", self.seed, robot, tick, view)
        u = g.random((n, 4))
        beta = g.beta(*sp.score_tp, size=n) if sp.score_tp is not None else np.ones(n)
        kept = [k for k in range(n) if u[k, 0] >= p_miss[k]]
        # -- merges (the smaller of two touching detections takes the larger's id)
        gm = _rng("perception-mask", self.seed, robot, tick, view)
        merged: dict[int, int] = {}
        merge_draw, merge_pick = gm.random(2)
        if sp.merge_rate > 0 and merge_draw < sp.merge_rate and len(kept) >= 2:
            pairs = _touching_pairs(mask, {ids[k] for k in kept})
            if pairs:
                a, b = pairs[min(len(pairs) - 1, int(merge_pick * len(pairs)))]
                if area[a] < area[b]:
                    a, b = b, a
                merged[b] = a
        # -- tracking, labels, scores
        mem = sp.track_memory_ticks
        local: dict[int, int] = {}
        out_dets: dict[int, Detection] = {}
        for k in kept:
            i = ids[k]
            if i in merged:
                continue
            tr = rb.tracks.get(i)
            if tr is None or (mem is not None and tick - tr[1] > mem) or u[k, 1] < sp.switch_rate:
                lid = self._alloc(rb, tick)
            else:
                lid = tr[0]
            rb.tracks[i] = (lid, tick)
            local[i] = lid
            cat = given[i].category
            if sp.confusion_rate > 0 and u[k, 2] < sp.confusion_rate:
                alts = self._groups.get(cat, ())
                if alts:
                    cat = alts[min(len(alts) - 1, int(u[k, 3] * len(alts)))]
            score = given[i].score if sp.score_tp is None else float(beta[k]) * (0.5 + 0.5 * float(ease[k]))
            out_dets[lid] = Detection(id=lid, category=cat, score=_score(score))
        for b, a in merged.items():
            if a in local:
                local[b] = local[a]
        lut = np.zeros(len(area), np.uint16)
        for i, lid in local.items():
            lut[i] = lid
        out = lut[mask]
        # -- mask boundaries
        if sp.dilate_rate > 0 or sp.erode_rate > 0:
            for lid in sorted(out_dets):
                r, k_px = gm.random(), int(gm.integers(1, sp.boundary_px + 1))
                if r < sp.dilate_rate:
                    _dilate(out, lid, k_px)
                elif r < sp.dilate_rate + sp.erode_rate:
                    _erode(out, lid, k_px)
        # -- false positives
        if sp.fp_per_frame > 0:
            gf = _rng("perception-fp", self.seed, robot, tick, view)
            lo, hi = sp.fp_size
            for _ in range(int(gf.poisson(sp.fp_per_frame))):
                fh, fw, fr, fc, fl = gf.random(5)
                score = float(gf.beta(*sp.score_fp))
                bh, bw = max(2, int(round(h * (lo + (hi - lo) * fh)))), max(2, int(round(w * (lo + (hi - lo) * fw))))
                r0, c0 = int(fr * max(1, h - bh + 1)), int(fc * max(1, w - bw + 1))
                region = out[r0:r0 + bh, c0:c0 + bw]
                free = region == 0
                if int(free.sum()) < FP_MIN_PX:
                    continue
                lid = self._alloc(rb, tick)
                region[free] = lid
                cat = VOCABULARY[min(len(VOCABULARY) - 1, int(fl * len(VOCABULARY)))]
                out_dets[lid] = Detection(id=lid, category=cat, score=_score(score))
        present = {int(v) for v in np.flatnonzero(np.bincount(out.reshape(-1)))} - {0}
        dets = tuple(out_dets[i] for i in sorted(out_dets) if i in present)
        # -- depth
        new_depth = depth
        if sp.depth_sigma_mm > 0 or sp.depth_sigma_quad_mm > 0:
            gd = _rng("perception-depth", self.seed, robot, tick, view)
            d = np.asarray(depth).astype(np.float64)
            sigma = sp.depth_sigma_mm + sp.depth_sigma_quad_mm * (d / 1000.0 - sp.depth_sigma_d0_m) ** 2
            noisy = np.clip(np.rint(d + sigma * gd.standard_normal(d.shape)), 1, 65535)
            new_depth = np.where(d > 0, noisy, 0).astype(np.uint16)
        return _Image(out, dets, new_depth)


# ----------------------------------------------------------------------------- helpers


def _score(s: float) -> float:
    return round(min(1.0, max(0.0, s)), 4)


def _median_depth_m(mask: np.ndarray, depth: np.ndarray, i: int) -> float:
    d = depth[(mask == i) & (depth > 0)]
    return float(np.median(d)) / 1000.0 if d.size else 0.0


def _occluded_share(mask: np.ndarray, depth: np.ndarray, flat: np.ndarray, n: int) -> np.ndarray:
    """Per id (``0..n-1``; ``flat`` is the mask as indices): the share of its boundary
    pixels that look occluded.

    A boundary pixel (4-neighbour outside the mask, inside the image) is occluded when that
    neighbour is a valid surface nearer by more than
    ``max(OCCLUDER_MARGIN_MM, OCCLUDER_MARGIN_REL * depth)``. Image-edge neighbours
    (truncation) count neither way.
    """
    m = mask.astype(np.int64)
    d = depth.astype(np.int64)
    h, w = m.shape
    pm = np.pad(m, 1, constant_values=-1)
    pd = np.pad(d, 1, constant_values=0)
    boundary = np.zeros((h, w), np.int64)
    occluded = np.zeros((h, w), np.int64)
    margin = np.maximum(OCCLUDER_MARGIN_MM, (OCCLUDER_MARGIN_REL * d).astype(np.int64))
    for r, c in ((0, 1), (2, 1), (1, 0), (1, 2)):
        nm = pm[r:r + h, c:c + w]
        nd = pd[r:r + h, c:c + w]
        b = (m != 0) & (nm != m) & (nm != -1)
        boundary += b
        occluded += b & (nd > 0) & (nd + margin < d)
    bs = np.bincount(flat, weights=boundary.reshape(-1), minlength=n)
    os_ = np.bincount(flat, weights=occluded.reshape(-1), minlength=n)
    return np.asarray(np.where(bs > 0, os_ / np.maximum(bs, 1), 0.0))


def _touching_pairs(mask: np.ndarray, allowed: set[int]) -> list[tuple[int, int]]:
    """Id pairs (both in ``allowed``) whose masks share a horizontal or vertical border."""
    pairs: set[tuple[int, int]] = set()
    for a, b in ((mask[:, :-1], mask[:, 1:]), (mask[:-1, :], mask[1:, :])):
        m = (a != b) & (a != 0) & (b != 0)
        u, v = a[m].astype(np.int64), b[m].astype(np.int64)
        for key in np.unique(np.minimum(u, v) * 65536 + np.maximum(u, v)).tolist():
            p = (int(key) // 65536, int(key) % 65536)
            if p[0] in allowed and p[1] in allowed:
                pairs.add(p)
    return sorted(pairs)


def _kernel(k: int) -> np.ndarray:
    return np.ones((2 * k + 1, 2 * k + 1), np.uint8)


def _dilate(out: np.ndarray, lid: int, k: int) -> None:
    """Grow ``lid``'s mask by ``k`` px into undetected pixels (in place)."""
    import cv2

    m = (out == lid).astype(np.uint8)
    grown = cv2.dilate(m, _kernel(k)).astype(bool)
    out[grown & (out == 0)] = lid


def _erode(out: np.ndarray, lid: int, k: int) -> None:
    """Shrink ``lid``'s mask by ``k`` px (in place); it may vanish (then it is a miss)."""
    import cv2

    m = out == lid
    kept = cv2.erode(m.astype(np.uint8), _kernel(k), borderType=cv2.BORDER_REPLICATE).astype(bool)
    out[m & ~kept] = 0
