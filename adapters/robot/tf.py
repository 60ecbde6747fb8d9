"""A small, pure tf2-like transform buffer, and the camera mounting it implies.

Conventions (tf2, REP 103, REP 105):

* A :class:`Transform` is the pose of a *child* frame expressed in its *parent* frame:
  a point with coordinates ``p_child`` in the child frame has ``p_parent = R @ p_child + t``
  in the parent. That is what ``geometry_msgs/TransformStamped`` carries:
  ``header.frame_id`` is the parent, ``child_frame_id`` the child, ``transform`` the
  child's pose in the parent.
* Quaternions are ``(x, y, z, w)`` (ROS order), normalised on construction.
* ``a.compose(b)`` is ``a ∘ b``: with ``a`` = parent→mid and ``b`` = mid→child it gives
  parent→child (``T_parent_child = T_parent_mid @ T_mid_child`` as 4x4 matrices).
* :meth:`TfBuffer.lookup` ``(target, source, t)`` is tf2's
  ``lookupTransform(target, source, t)``: the pose of ``source`` in ``target``, i.e. the
  transform that takes points from ``source`` coordinates into ``target`` coordinates.
* Body frames (``base_link``, ``base_footprint``, ``camera_link``) are x forward, y left,
  z up (REP 103). Optical frames (``*_optical_frame``) are z forward, x right, y down; the
  optical frame sits on its camera link with ``rpy = (-pi/2, 0, -pi/2)``: optical z = link
  x, optical x = -link y, optical y = -link z.
* Camera mount angles (:class:`CameraMount`) are those of the engine
  (:class:`~engine.events.base.CameraIntrinsics`, docs/architecture.md): ``yaw`` is the
  optical axis' heading about the base's +z (counter-clockwise positive), ``pitch`` a
  rotation about the base's +y, which with x forward and z up tilts the axis *down* when
  positive, and ``roll`` a right-handed rotation about the optical axis. The optical
  frame's rotation in the base frame is ``Rz(yaw) @ Ry(pitch) @ Rx(roll) @ R_optical``.

Everything here is pure numpy and math: no ROS install, no threads, no clock; stamps are
integers in nanoseconds that the caller supplies.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_STATIC_TOPIC = "/tf_static"
TF_TOPIC = "/tf"

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

_NS = 1_000_000_000


# ----------------------------------------------------------------------------- quaternions


def _qnorm(q: Sequence[float]) -> Quat:
    x, y, z, w = (float(c) for c in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"not a rotation quaternion: {tuple(q)!r}")
    return (x / n, y / n, z / n, w / n)


def _qmul(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a * b`` (rotate by ``b``, then by ``a``)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _qconj(q: Quat) -> Quat:
    return (-q[0], -q[1], -q[2], q[3])


def _qrot(q: Quat, v: Sequence[float]) -> Vec3:
    """``R(q) @ v`` for a unit quaternion."""
    x, y, z, w = q
    vx, vy, vz = (float(c) for c in v)
    # t = 2 q_vec × v ; v' = v + w t + q_vec × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def _qaxis(axis: int, angle: float) -> Quat:
    """Rotation by ``angle`` about the x (0), y (1) or z (2) axis."""
    s, c = math.sin(angle / 2.0), math.cos(angle / 2.0)
    v = [0.0, 0.0, 0.0]
    v[axis] = s
    return (v[0], v[1], v[2], c)


def _qmatrix(q: Quat) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ], np.float64)


def _slerp(a: Quat, b: Quat, f: float) -> Quat:
    """Spherical linear interpolation from ``a`` (f = 0) to ``b`` (f = 1), the short way."""
    dot = sum(p * q for p, q in zip(a, b, strict=True))
    if dot < 0.0:  # q and -q are the same rotation: take the shorter arc
        b = (-b[0], -b[1], -b[2], -b[3])
        dot = -dot
    if dot > 0.9995:  # nearly parallel: linear interpolation is exact enough and stable
        return _qnorm(tuple(p + f * (q - p) for p, q in zip(a, b, strict=True)))
    theta = math.acos(min(1.0, dot))
    s = math.sin(theta)
    wa, wb = math.sin((1.0 - f) * theta) / s, math.sin(f * theta) / s
    return _qnorm(tuple(wa * p + wb * q for p, q in zip(a, b, strict=True)))


def _wrap(a: float) -> float:
    """An angle in [-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


#: the optical frame's rotation on its camera link, rpy = (-pi/2, 0, -pi/2) (REP 103):
#: Rz(-pi/2) @ Rx(-pi/2); its columns are optical x = -link y, y = -link z, z = link x
_Q_OPTICAL: Quat = _qmul(_qaxis(2, -math.pi / 2.0), _qaxis(0, -math.pi / 2.0))


# ----------------------------------------------------------------------------- transforms


@dataclass(frozen=True)
class Transform:
    """A rigid transform: the child frame's pose in its parent, ``p_parent = R @ p_child + t``.

    ``t`` is the child origin in parent coordinates (m); ``q`` the child's orientation in
    the parent as an ``(x, y, z, w)`` quaternion, normalised on construction (a zero or
    non-finite quaternion, or a non-finite translation, is a ``ValueError``). This is the
    ``transform`` of a ``geometry_msgs/TransformStamped`` whose ``header.frame_id`` is the
    parent and ``child_frame_id`` the child (tf2's convention).
    """

    t: tuple[float, float, float]
    q: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        t = tuple(float(c) for c in self.t)
        if len(t) != 3 or not all(math.isfinite(c) for c in t):
            raise ValueError(f"not a translation: {self.t!r}")
        if len(self.q) != 4:
            raise ValueError(f"not a quaternion (x, y, z, w): {self.q!r}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "q", _qnorm(self.q))

    def compose(self, other: Transform) -> Transform:
        """``self ∘ other``: with ``self`` = parent→mid and ``other`` = mid→child, parent→child.

        As matrices, ``self.matrix() @ other.matrix()``: ``other`` maps child points into
        mid, then ``self`` maps them into the parent.
        """
        t = _qrot(self.q, other.t)
        return Transform((self.t[0] + t[0], self.t[1] + t[1], self.t[2] + t[2]), _qmul(self.q, other.q))

    def inverse(self) -> Transform:
        """The parent's pose in the child: ``p_child = R^T @ (p_parent - t)``."""
        qi = _qconj(self.q)
        t = _qrot(qi, self.t)
        return Transform((-t[0], -t[1], -t[2]), qi)

    def apply(self, p: Sequence[float]) -> tuple[float, float, float]:
        """A point given in the child frame, in parent coordinates (``R @ p + t``)."""
        r = _qrot(self.q, p)
        return (r[0] + self.t[0], r[1] + self.t[1], r[2] + self.t[2])

    def rotation(self) -> np.ndarray:
        """The 3x3 rotation matrix ``R`` (its columns: the child's axes in the parent)."""
        return _qmatrix(self.q)

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix ``[[R, t], [0, 1]]`` (parent ← child)."""
        m = np.eye(4, dtype=np.float64)
        m[:3, :3] = _qmatrix(self.q)
        m[:3, 3] = self.t
        return m

    @staticmethod
    def identity() -> Transform:
        return Transform((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))

    @staticmethod
    def from_msg(tf_msg: Any) -> Transform:
        """From a ``geometry_msgs/Transform`` (or a ``TransformStamped``: its ``transform``)."""
        m = getattr(tf_msg, "transform", tf_msg)
        tr, rot = m.translation, m.rotation
        return Transform((float(tr.x), float(tr.y), float(tr.z)),
                         (float(rot.x), float(rot.y), float(rot.z), float(rot.w)))

    @staticmethod
    def planar(x: float, y: float, yaw: float, z: float = 0.0) -> Transform:
        """A pose on the floor plane: at ``(x, y, z)``, heading ``yaw`` about +z (CCW positive)."""
        return Transform((float(x), float(y), float(z)), _qaxis(2, float(yaw)))

    def to_msg(self) -> Any:
        """A ``geometry_msgs/Transform`` message object."""
        from adapters.robot.messages import _t

        V3 = _t("geometry_msgs/msg/Vector3")
        Q = _t("geometry_msgs/msg/Quaternion")
        return _t("geometry_msgs/msg/Transform")(
            translation=V3(x=self.t[0], y=self.t[1], z=self.t[2]),
            rotation=Q(x=self.q[0], y=self.q[1], z=self.q[2], w=self.q[3]),
        )


def _interpolate(a: Transform, b: Transform, f: float) -> Transform:
    """Linear in translation, slerp in rotation; ``f = 0`` gives ``a``, ``f = 1`` gives ``b``."""
    t = tuple(p + f * (q - p) for p, q in zip(a.t, b.t, strict=True))
    return Transform((t[0], t[1], t[2]), _slerp(a.q, b.q, f))


def _frame(name: str) -> str:
    """tf2 frame ids carry no leading '/' (ROS 1 habit); strip it so both spellings match."""
    return str(name).lstrip("/")


# ----------------------------------------------------------------------------- the buffer


class TfBuffer:
    """A tf2-style tree of frames: each child has one parent, via a static or a dynamic edge.

    Static edges (``/tf_static``) hold at every time. Dynamic edges (``/tf``) keep the
    samples of the last ``cache_s`` seconds (relative to that edge's newest sample) and are
    read at a stamp by interpolating between the two samples that bracket it (linear in
    translation, slerp in rotation). A stamp before the first or after the last cached
    sample is answered with that nearest sample when it is within ``tolerance_s`` of it
    (default 0.1 s) and refused (``None``) beyond: no extrapolation.

    An edge is keyed by its child. Adding a sample whose parent differs from the child's
    current parent, or switching it between static and dynamic, starts the edge afresh
    (the old samples belong to another tree). A sample at a stamp already held replaces it.
    """

    def __init__(self, cache_s: float = 10.0, tolerance_s: float = 0.1) -> None:
        if not cache_s > 0.0 or not tolerance_s >= 0.0:
            raise ValueError("cache_s must be positive and tolerance_s non-negative")
        self.cache_ns = int(round(cache_s * _NS))
        self.tolerance_ns = int(round(tolerance_s * _NS))
        self._parent: dict[str, str] = {}
        self._static: dict[str, Transform] = {}
        self._stamps: dict[str, list[int]] = {}
        self._samples: dict[str, list[Transform]] = {}

    # ------------------------------------------------------------------ adding

    def add(self, parent: str, child: str, tf: Transform, stamp_ns: int, static: bool) -> None:
        """Record ``tf`` (``child``'s pose in ``parent``) at ``stamp_ns`` (ignored when static).

        ``ValueError`` for an empty frame id or a frame that is its own parent.
        """
        parent, child = _frame(parent), _frame(child)
        if not parent or not child:
            raise ValueError(f"empty frame id in transform {parent!r} -> {child!r}")
        if parent == child:
            raise ValueError(f"frame {child!r} cannot be its own parent")
        if self._parent.get(child) != parent or (child in self._static) != static:
            self._static.pop(child, None)
            self._stamps.pop(child, None)
            self._samples.pop(child, None)
            self._parent[child] = parent
        if static:
            self._static[child] = tf
            return
        stamps = self._stamps.setdefault(child, [])
        samples = self._samples.setdefault(child, [])
        stamp = int(stamp_ns)
        i = bisect.bisect_left(stamps, stamp)
        if i < len(stamps) and stamps[i] == stamp:
            samples[i] = tf
        else:
            stamps.insert(i, stamp)
            samples.insert(i, tf)
        cut = bisect.bisect_left(stamps, stamps[-1] - self.cache_ns)
        if cut:
            del stamps[:cut], samples[:cut]

    def add_message(self, msg: Any, static: bool) -> None:
        """Record every ``TransformStamped`` of a decoded ``tf2_msgs/TFMessage``.

        ``static`` says which topic it came from (``/tf_static`` or ``/tf``). Frame ids are
        stripped of a leading ``'/'``. Transforms tf2 would refuse (empty frame id, a frame
        its own parent, a non-finite value, a zero quaternion) are skipped and, once the
        valid ones are in, named in one ``ValueError``.
        """
        from adapters.robot.messages import stamp_of

        refused: list[str] = []
        for ts in msg.transforms:
            parent, child = str(ts.header.frame_id), str(ts.child_frame_id)
            try:
                self.add(parent, child, Transform.from_msg(ts.transform), stamp_of(ts.header), static)
            except ValueError as e:
                refused.append(f"{parent!r} -> {child!r}: {e}")
        if refused:
            raise ValueError("TFMessage: refused " + "; ".join(refused))

    # ------------------------------------------------------------------ reading

    def frames(self) -> set[str]:
        """Every frame named so far, as a parent or a child."""
        return set(self._parent) | set(self._parent.values())

    def parent(self, frame: str) -> str | None:
        """The frame's parent, or ``None`` for a root or an unknown frame."""
        return self._parent.get(_frame(frame))

    def _edge(self, child: str, stamp_ns: int) -> Transform | None:
        """``child``'s pose in its parent at ``stamp_ns``, or ``None`` when not known then."""
        st = self._static.get(child)
        if st is not None:
            return st
        stamps, samples = self._stamps.get(child), self._samples.get(child)
        if not stamps or not samples:
            return None
        i = bisect.bisect_left(stamps, stamp_ns)
        if i < len(stamps) and stamps[i] == stamp_ns:
            return samples[i]
        if 0 < i < len(stamps):
            t0, t1 = stamps[i - 1], stamps[i]
            return _interpolate(samples[i - 1], samples[i], (stamp_ns - t0) / (t1 - t0))
        j = 0 if i == 0 else len(stamps) - 1
        return samples[j] if abs(stamp_ns - stamps[j]) <= self.tolerance_ns else None

    def _chain(self, frame: str) -> list[str]:
        """``[frame, parent, grandparent, ..., root]`` (stops at a cycle)."""
        chain, seen = [frame], {frame}
        while (p := self._parent.get(chain[-1])) is not None and p not in seen:
            chain.append(p)
            seen.add(p)
        return chain

    def _to_ancestor(self, chain: list[str], ancestor: str, stamp_ns: int) -> Transform | None:
        """The pose of ``chain[0]`` in ``ancestor`` (which is on ``chain``)."""
        out = Transform.identity()
        for child in chain[: chain.index(ancestor)]:
            e = self._edge(child, stamp_ns)
            if e is None:
                return None
            out = e.compose(out)
        return out

    def lookup(self, target: str, source: str, stamp_ns: int) -> Transform | None:
        """The pose of frame ``source`` in frame ``target`` at ``stamp_ns``.

        tf2's ``lookupTransform(target, source, time)``: the result maps points given in
        ``source`` coordinates into ``target`` coordinates. The tree is walked up from both
        frames to their nearest common ancestor; every edge on the way is read at
        ``stamp_ns`` (static edges at any time). ``None`` when either frame is unknown, the
        two are not connected, or a dynamic edge on the path has no sample near enough.
        """
        target, source = _frame(target), _frame(source)
        known = self.frames()
        if target not in known or source not in known:
            return None
        if target == source:
            return Transform.identity()
        up_s, up_t = self._chain(source), self._chain(target)
        on_t = set(up_t)
        ancestor = next((f for f in up_s if f in on_t), None)
        if ancestor is None:
            return None
        a_s = self._to_ancestor(up_s, ancestor, int(stamp_ns))
        a_t = self._to_ancestor(up_t, ancestor, int(stamp_ns))
        if a_s is None or a_t is None:
            return None
        return a_t.inverse().compose(a_s)


# ----------------------------------------------------------------------------- camera mounting


@dataclass(frozen=True)
class CameraMount:
    """Where an optical frame (REP 103 optical convention: z forward, x right, y down) sits on
    the robot's base frame (x forward, y left, z up): what the engine's CameraIntrinsics needs.

    Angles follow the engine's mount (``CameraIntrinsics.pitch``, positive down, a rotation
    about the base's y axis): the optical frame's rotation in the base frame is
    ``Rz(yaw) @ Ry(pitch) @ Rx(roll) @ R_optical`` with ``R_optical`` the REP 103
    ``rpy = (-pi/2, 0, -pi/2)`` camera_link → optical frame rotation. So the optical axis
    points along ``(cos(pitch) cos(yaw), cos(pitch) sin(yaw), -sin(pitch))`` in the base.
    """

    forward_m: float     # optical centre ahead of the base origin
    left_m: float        # ... to its left
    height_m: float      # ... above it (the base frame's origin is taken to be on the floor: base_footprint)
    yaw: float           # heading of the optical axis relative to the base's x axis (rad, CCW positive)
    pitch: float         # tilt of the optical axis below the horizontal (rad, positive = looking down)
    roll: float          # rotation about the optical axis (rad, right-handed: the image's right side dips); the engine assumes 0


def camera_mount(base_to_camera: Transform) -> CameraMount:
    """The mount of an optical frame from its pose in the base frame.

    ``base_to_camera`` is ``TfBuffer.lookup(base, optical_frame, t)``: the optical frame's
    pose in the base frame (e.g. ``base_footprint`` → ``camera_color_optical_frame``). The
    angles are the ZYX (yaw, pitch, roll) Euler angles of the camera *link* orientation
    ``R @ R_optical^T``; with the optical axis straight up or down (|pitch| = pi/2) yaw and
    roll are not separable and roll is reported as 0.
    """
    q_link = _qmul(base_to_camera.q, _qconj(_Q_OPTICAL))
    r = _qmatrix(q_link)
    pitch = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    if math.hypot(r[0, 0], r[1, 0]) < 1e-9:
        yaw, roll = math.atan2(-r[0, 1], r[1, 1]), 0.0
    else:
        yaw, roll = math.atan2(r[1, 0], r[0, 0]), math.atan2(r[2, 1], r[2, 2])
    x, y, z = base_to_camera.t
    return CameraMount(forward_m=x, left_m=y, height_m=z, yaw=yaw, pitch=pitch, roll=roll)


def optical_mount_transform(forward_m: float, height_m: float, left_m: float = 0.0, yaw: float = 0.0,
                            pitch: float = 0.0, roll: float = 0.0) -> Transform:
    """The base → optical-frame transform of a camera mounted there (the inverse of
    :func:`camera_mount`): what a URDF's ``camera_link`` (at the offset, ``rpy = (roll,
    pitch, yaw)``) + ``camera_optical_frame`` (``rpy = (-pi/2, 0, -pi/2)``) chain gives.
    ``pitch`` is positive looking down, ``yaw`` counter-clockwise (the engine's convention).
    """
    q_link = _qmul(_qaxis(2, float(yaw)), _qmul(_qaxis(1, float(pitch)), _qaxis(0, float(roll))))
    return Transform((float(forward_m), float(left_m), float(height_m)), _qmul(q_link, _Q_OPTICAL))


# ----------------------------------------------------------------------------- planar poses


def interpolate_pose(samples: Sequence[tuple[int, tuple[float, float, float]]], stamp_ns: int,
                     tolerance_ns: int) -> tuple[float, float, float] | None:
    """A planar pose ``(x, y, yaw)`` at ``stamp_ns`` from samples sorted by stamp.

    Between two samples: linear interpolation, yaw along the shorter arc (the result in
    [-pi, pi]), when the nearer of them is within ``tolerance_ns`` (a gap in the samples
    wider than twice the tolerance is not bridged: ``None``). At a sample's stamp: that sample. Before the first or after the last: that
    nearest sample when within ``tolerance_ns`` of it, else ``None`` (no extrapolation);
    ``None`` for no samples.
    """
    if not samples:
        return None
    stamps = [int(s) for s, _ in samples]
    i = bisect.bisect_left(stamps, int(stamp_ns))
    if i < len(stamps) and stamps[i] == stamp_ns:
        x, y, yaw = samples[i][1]
        return (float(x), float(y), _wrap(float(yaw)))
    if 0 < i < len(stamps):
        (t0, (x0, y0, a0)), (t1, (x1, y1, a1)) = samples[i - 1], samples[i]
        if min(stamp_ns - t0, t1 - stamp_ns) > tolerance_ns:
            return None
        f = (stamp_ns - t0) / (t1 - t0)
        da = _wrap(float(a1) - float(a0))
        return (x0 + f * (x1 - x0), y0 + f * (y1 - y0), _wrap(float(a0) + f * da))
    j = 0 if i == 0 else len(stamps) - 1
    if abs(int(stamp_ns) - stamps[j]) > tolerance_ns:
        return None
    x, y, yaw = samples[j][1]
    return (float(x), float(y), _wrap(float(yaw)))


# ----------------------------------------------------------------------------- messages


def tf_message(transforms: Sequence[tuple[str, str, Transform, int]]) -> Any:
    """A ``tf2_msgs/TFMessage`` of ``(parent, child, transform, stamp_ns)`` entries (for tests
    and simulators): each a ``TransformStamped`` with ``header.frame_id = parent``,
    ``child_frame_id = child`` and ``transform`` = the child's pose in the parent."""
    from adapters.robot.messages import _t, header

    TS = _t("geometry_msgs/msg/TransformStamped")
    return _t(TF_MESSAGE)(transforms=[
        TS(header=header(int(stamp), parent), child_frame_id=child, transform=tf.to_msg())
        for parent, child, tf, stamp in transforms
    ])
