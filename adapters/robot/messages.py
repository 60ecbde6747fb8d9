"""ROS 2 messages in CDR, through rosbags' typestore and serde.

Standard types come from the ROS 2 Humble store (identical definitions in Jazzy for the
types used here): ``nav_msgs/msg/Odometry``, ``geometry_msgs/msg/PoseStamped``,
``sensor_msgs/msg/Image``, ``sensor_msgs/msg/CompressedImage``,
``sensor_msgs/msg/CameraInfo``, ``std_msgs/msg/String``. Two CoRelNav messages are
registered from ``.msg`` text (see docs/robots.md):

``corelnav_msgs/msg/InstanceDetections`` — a detector's instance segmentation for one
depth frame::

    std_msgs/Header header        # stamp = the depth frame's stamp (exact match)
    sensor_msgs/Image mask        # 16UC1, same size as depth, 0 = background, else an id
    uint16[] ids                  # every id present in mask ...
    string[] categories           # ... its category (lower-case vocabulary word)
    float32[] scores              # ... its detection confidence in [0, 1]

Instance ids are the robot's *local* detection ids (its detector and tracker's: stable
while a track lasts, may switch, never meant to match another robot's ids); the engine
associates them into objects. Scores are kept (``Detection.score``).

``corelnav_msgs/msg/Panorama`` — a 360-degree capture from one pose::

    std_msgs/Header header
    geometry_msgs/Pose pose                         # robot pose in the map frame
    sensor_msgs/CameraInfo camera_info              # intrinsics shared by every view
    float64[] yaws                                  # each view's heading in the map frame
    sensor_msgs/Image[] depth                       # per view, 16UC1 mm or 32FC1 m
    sensor_msgs/Image[] rgb                         # per view rgb8/bgr8, or empty
    corelnav_msgs/InstanceDetections[] detections   # per view

Every function here is pure: numpy arrays in, message objects or bytes out.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from engine.events.base import CameraIntrinsics, Pose
from engine.events.types import Detection

INSTANCE_DETECTIONS_MSG = """\
std_msgs/Header header
sensor_msgs/Image mask
uint16[] ids
string[] categories
float32[] scores
"""

PANORAMA_MSG = """\
std_msgs/Header header
geometry_msgs/Pose pose
sensor_msgs/CameraInfo camera_info
float64[] yaws
sensor_msgs/Image[] depth
sensor_msgs/Image[] rgb
corelnav_msgs/InstanceDetections[] detections
"""

ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
STRING = "std_msgs/msg/String"
INSTANCE_DETECTIONS = "corelnav_msgs/msg/InstanceDetections"
PANORAMA = "corelnav_msgs/msg/Panorama"

_STORE: Any = None
_STORE_LOCK = threading.Lock()


def typestore() -> Any:
    """The ROS 2 typestore with the CoRelNav messages registered (built once, thread-safe).

    Build it before a Zenoh session delivers samples (the bridge and the simulated team
    do): a restarted robot process whose first heartbeat and first frame both built it,
    on a Zenoh callback thread and the main thread at once, was seen to hang in
    rosbags' imports.
    """
    global _STORE
    with _STORE_LOCK:
        if _STORE is None:
            from rosbags.typesys import Stores, get_types_from_msg, get_typestore

            ts = get_typestore(Stores.ROS2_HUMBLE)
            types = {}
            types.update(get_types_from_msg(INSTANCE_DETECTIONS_MSG, INSTANCE_DETECTIONS))
            types.update(get_types_from_msg(PANORAMA_MSG, PANORAMA))
            ts.register(types)
            _STORE = ts
        return _STORE


def msgdef(typename: str) -> str:
    """The ``.msg`` text for ``typename`` (for rosbags' Writer when needed)."""
    if typename == INSTANCE_DETECTIONS:
        return INSTANCE_DETECTIONS_MSG
    if typename == PANORAMA:
        return PANORAMA_MSG
    raise KeyError(typename)


def type_hash(typename: str) -> str:
    """RIHS01 type hash (rmw_zenoh keys, bag metadata)."""
    return str(typestore().hash_rihs01(typename))


def encode(msg: Any, typename: str) -> bytes:
    """CDR bytes (little endian, with the 4-byte encapsulation header)."""
    return bytes(typestore().serialize_cdr(msg, typename))


def decode(data: bytes | memoryview, typename: str) -> Any:
    return typestore().deserialize_cdr(bytes(data), typename)


def _t(name: str) -> Any:
    return typestore().types[name]


# ----------------------------------------------------------------------------- building


def stamp_of(header: Any) -> int:
    """``builtin_interfaces/Time`` of a header in nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def header(stamp_ns: int, frame_id: str) -> Any:
    Time = _t("builtin_interfaces/msg/Time")
    Header = _t("std_msgs/msg/Header")
    return Header(stamp=Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)), frame_id=frame_id)


def _quat(yaw: float) -> Any:
    Q = _t("geometry_msgs/msg/Quaternion")
    return Q(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def yaw_of(q: Any) -> float:
    """Heading (rotation about +z) of a quaternion."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def geometry_pose(x: float, y: float, yaw: float) -> Any:
    P = _t("geometry_msgs/msg/Pose")
    Point = _t("geometry_msgs/msg/Point")
    return P(position=Point(x=float(x), y=float(y), z=0.0), orientation=_quat(float(yaw)))


def pose_of(p: Any) -> Pose:
    """A planar engine pose from ``geometry_msgs/Pose``."""
    return Pose(x=float(p.position.x), y=float(p.position.y), yaw=yaw_of(p.orientation))


def odometry(stamp_ns: int, frame_id: str, child_frame_id: str, pose: Pose) -> Any:
    Odometry = _t(ODOMETRY)
    PWC = _t("geometry_msgs/msg/PoseWithCovariance")
    TWC = _t("geometry_msgs/msg/TwistWithCovariance")
    Twist = _t("geometry_msgs/msg/Twist")
    V3 = _t("geometry_msgs/msg/Vector3")
    cov = np.zeros(36, np.float64)
    return Odometry(
        header=header(stamp_ns, frame_id),
        child_frame_id=child_frame_id,
        pose=PWC(pose=geometry_pose(pose.x, pose.y, pose.yaw), covariance=cov),
        twist=TWC(twist=Twist(linear=V3(x=0.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)), covariance=cov.copy()),
    )


def pose_stamped(stamp_ns: int, frame_id: str, x: float, y: float, yaw: float) -> Any:
    return _t(POSE_STAMPED)(header=header(stamp_ns, frame_id), pose=geometry_pose(x, y, yaw))


def string(text: str) -> Any:
    return _t(STRING)(data=text)


def image(arr: np.ndarray, stamp_ns: int, frame_id: str, encoding: str | None = None) -> Any:
    """``sensor_msgs/Image`` from an ``HxW`` uint16 (16UC1), ``HxW`` float32 (32FC1) or ``HxWx3`` uint8 (rgb8)."""
    a = np.ascontiguousarray(arr)
    if encoding is None:
        if a.dtype == np.uint16 and a.ndim == 2:
            encoding = "16UC1"
        elif a.dtype == np.float32 and a.ndim == 2:
            encoding = "32FC1"
        elif a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3:
            encoding = "rgb8"
        else:
            raise ValueError(f"no image encoding for {a.dtype} {a.shape}")
    if encoding == "bgr8":
        a = np.ascontiguousarray(a[..., ::-1])
    le = a.astype(a.dtype.newbyteorder("<"), copy=False)
    h, w = a.shape[:2]
    return _t(IMAGE)(
        header=header(stamp_ns, frame_id),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=int(le.strides[0]),
        data=np.frombuffer(le.tobytes(), np.uint8),
    )


def compressed_image(rgb: np.ndarray, stamp_ns: int, frame_id: str, fmt: str = "png") -> Any:
    import cv2

    ok, buf = cv2.imencode("." + fmt, np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise ValueError(f"cannot encode image as {fmt}")
    return _t(COMPRESSED_IMAGE)(header=header(stamp_ns, frame_id), format=fmt, data=np.asarray(buf, np.uint8).reshape(-1))


def camera_info(cam: CameraIntrinsics, stamp_ns: int, frame_id: str) -> Any:
    CI = _t(CAMERA_INFO)
    ROI = _t("sensor_msgs/msg/RegionOfInterest")
    k = np.array([cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0], np.float64)
    p = np.array([cam.fx, 0.0, cam.cx, 0.0, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0], np.float64)
    return CI(
        header=header(stamp_ns, frame_id),
        height=cam.height,
        width=cam.width,
        distortion_model="plumb_bob",
        d=np.zeros(5, np.float64),
        k=k,
        r=np.eye(3, dtype=np.float64).reshape(-1),
        p=p,
        binning_x=0,
        binning_y=0,
        roi=ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def detections(mask: np.ndarray, categories: dict[int, str], stamp_ns: int, frame_id: str,
               scores: dict[int, float] | None = None) -> Any:
    """``InstanceDetections`` for an instance mask and its id → category map."""
    present = sorted(int(i) for i in np.unique(mask) if i != 0)
    ids = sorted(set(present) | {int(i) for i in categories if int(i) in present})
    return _t(INSTANCE_DETECTIONS)(
        header=header(stamp_ns, frame_id),
        mask=image(np.asarray(mask, np.uint16), stamp_ns, frame_id, "16UC1"),
        ids=np.array(ids, np.uint16),
        categories=[categories.get(i, "") for i in ids],
        scores=np.array([(scores or {}).get(i, 1.0) for i in ids], np.float32),
    )


ViewLabels = Mapping[int, str] | Sequence[Detection]


def _labels(labels: ViewLabels) -> tuple[dict[int, str], dict[int, float]]:
    """Categories and scores by id, from detections or a plain id -> category map."""
    if isinstance(labels, Mapping):
        return {int(k): str(v) for k, v in labels.items()}, {}
    return {d.id: d.category for d in labels}, {d.id: d.score for d in labels}


def panorama(pose: Pose, cam: CameraIntrinsics, views: Sequence[tuple[float, np.ndarray, np.ndarray, ViewLabels, np.ndarray | None]],
             stamp_ns: int, frame_id: str, camera_frame: str) -> Any:
    """``Panorama`` from ``(yaw, depth_mm, mask, detections, rgb)`` views.

    ``detections`` is a view's :class:`~engine.events.types.Detection` tuple (ids, categories
    and scores) or a plain ``id -> category`` map (scores 1.0).
    """
    labelled = [(v, *_labels(v[3])) for v in views]
    return _t(PANORAMA)(
        header=header(stamp_ns, frame_id),
        pose=geometry_pose(pose.x, pose.y, pose.yaw),
        camera_info=camera_info(cam, stamp_ns, camera_frame),
        yaws=np.array([v[0] for v in views], np.float64),
        depth=[image(v[1], stamp_ns, camera_frame, "16UC1") for v in views],
        rgb=[image(v[4], stamp_ns, camera_frame, "rgb8") for v in views if v[4] is not None],
        detections=[detections(v[2], cats, stamp_ns, camera_frame, scores) for v, cats, scores in labelled],
    )


# ----------------------------------------------------------------------------- reading


class MessageError(ValueError):
    """A message the bridge cannot turn into an observation (bad encoding, size)."""


def _pixels(msg: Any, dtype: np.dtype[Any], channels: int) -> np.ndarray:
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    row = int(msg.width) * channels * dt.itemsize
    data = np.asarray(msg.data, np.uint8)
    step = int(msg.step) or row
    if step < row or data.size < step * int(msg.height):
        raise MessageError(f"image {msg.width}x{msg.height} {msg.encoding}: {data.size} bytes, step {step}")
    rows = data[: step * int(msg.height)].reshape(int(msg.height), step)[:, :row]
    a = np.ascontiguousarray(rows).view(dt).astype(np.dtype(dtype).newbyteorder("="))
    return a.reshape(int(msg.height), int(msg.width), channels) if channels > 1 else a.reshape(int(msg.height), int(msg.width))


def rgb_of(msg: Any) -> np.ndarray:
    """``HxWx3`` uint8 RGB from an ``Image`` (rgb8, bgr8, rgba8, bgra8) or ``CompressedImage``."""
    if hasattr(msg, "format"):
        import cv2

        bgr = cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise MessageError(f"cannot decode compressed image ({msg.format})")
        return np.ascontiguousarray(bgr[..., ::-1])
    enc = str(msg.encoding).lower()
    if enc in ("rgb8", "bgr8"):
        a = _pixels(msg, np.dtype(np.uint8), 3)
    elif enc in ("rgba8", "bgra8"):
        a = _pixels(msg, np.dtype(np.uint8), 4)[..., :3]
    else:
        raise MessageError(f"unsupported colour encoding {msg.encoding!r} (expected rgb8 or bgr8)")
    if enc.startswith("bgr"):
        a = a[..., ::-1]
    return np.ascontiguousarray(a, np.uint8)


def depth_mm_of(msg: Any) -> np.ndarray:
    """``HxW`` uint16 millimetres (0 = no return) from 16UC1 (mm) or 32FC1 (m) depth."""
    enc = str(msg.encoding).upper()
    if enc in ("16UC1", "MONO16"):
        return _pixels(msg, np.dtype(np.uint16), 1)
    if enc == "32FC1":
        m = _pixels(msg, np.dtype(np.float32), 1).astype(np.float64)
        ok = np.isfinite(m) & (m > 0)
        mm = np.where(ok, np.rint(m * 1000.0), 0.0)
        return np.clip(mm, 0, 65535).astype(np.uint16)
    raise MessageError(f"unsupported depth encoding {msg.encoding!r} (expected 16UC1 mm or 32FC1 m)")


def intrinsics_of(msg: Any, height_m: float, pitch: float, depth_min_m: float, depth_max_m: float) -> CameraIntrinsics:
    """Engine intrinsics from ``CameraInfo`` (K) plus the mounting the message does not carry."""
    k = np.asarray(msg.k, np.float64)
    if k.size != 9 or k[0] <= 0 or k[4] <= 0:
        raise MessageError("camera_info: K must be a 3x3 matrix with positive focal lengths")
    return CameraIntrinsics(width=int(msg.width), height=int(msg.height), fx=float(k[0]), fy=float(k[4]),
                            cx=float(k[2]), cy=float(k[5]), height_m=height_m, pitch=pitch,
                            depth_min_m=depth_min_m, depth_max_m=depth_max_m)


@dataclass(frozen=True)
class Detections:
    """A decoded ``InstanceDetections``: uint16 mask, id → category (ids without a category
    dropped) and id → score (in [0, 1]; 1.0 where the message has no score for an id)."""

    stamp_ns: int
    mask: np.ndarray
    categories: dict[int, str]
    scores: dict[int, float] = field(default_factory=dict)

    def detections(self) -> tuple[Detection, ...]:
        """The engine's detections: one per id present, sorted by id."""
        return tuple(Detection(id=i, category=c, score=self.scores.get(i, 1.0)) for i, c in sorted(self.categories.items()))


def detections_of(msg: Any) -> Detections:
    """A decoded ``InstanceDetections``, or :class:`MessageError` naming what is wrong.

    Refused (the whole message: a detector that says something impossible is not trusted
    for the rest of its frame): a mask that is not 16UC1, ids and categories (and scores,
    when given) of different lengths, an id outside 1..65535 or listed twice, a category
    outside the vocabulary, a score that is NaN, infinite or outside [0, 1], and an id
    with no pixel in the mask. Pixels whose id the message does not list, or lists with an
    empty category, are background.
    """
    from engine.vocabulary import CATEGORIES

    mask = _pixels(msg.mask, np.dtype(np.uint16), 1) if str(msg.mask.encoding).upper() in ("16UC1", "MONO16") else None
    if mask is None:
        raise MessageError(f"detections: mask encoding {msg.mask.encoding!r}, expected 16UC1")
    ids = [int(i) for i in np.asarray(msg.ids).reshape(-1)]
    cats = [str(c) for c in list(msg.categories)]
    if len(cats) != len(ids):
        raise MessageError(f"detections: {len(ids)} ids but {len(cats)} categories")
    raw = list(np.asarray(msg.scores, np.float64).reshape(-1))
    if raw and len(raw) != len(ids):
        raise MessageError(f"detections: {len(ids)} ids but {len(raw)} scores")
    present = {int(i) for i in np.unique(mask) if i != 0}
    categories: dict[int, str] = {}
    scores: dict[int, float] = {}
    for k, (i, c) in enumerate(zip(ids, cats, strict=True)):
        if not 1 <= i <= 65535:
            raise MessageError(f"detections: id {i} is outside 1..65535")
        if i in categories:
            raise MessageError(f"detections: id {i} is listed twice")
        if not c:
            continue  # an id without a category: its pixels are background
        if c not in CATEGORIES:
            raise MessageError(f"detections: category {c!r} of id {i} is not in the vocabulary")
        if i not in present:
            raise MessageError(f"detections: id {i} ({c}) has no pixel in the mask")
        sc = float(raw[k]) if raw else 1.0
        if not (math.isfinite(sc) and 0.0 <= sc <= 1.0):
            raise MessageError(f"detections: score {sc!r} of id {i} is not a probability in [0, 1]")
        categories[i], scores[i] = c, sc
    # pixels of ids the message does not list are background: the engine needs a category per id
    unknown = np.isin(mask, np.array(sorted(categories), np.uint16), invert=True) & (mask != 0)
    if unknown.any():
        mask = np.where(unknown, np.uint16(0), mask).astype(np.uint16)
    return Detections(stamp_of(msg.header), mask, dict(sorted(categories.items())), scores)
