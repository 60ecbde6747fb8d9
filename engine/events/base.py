"""The event base class and small value types shared by every event.

Events are frozen pydantic models named in the past tense. Each concrete type has a
``type`` literal (the discriminator and the MCAP channel/topic), a schema version
``v`` and the envelope every event carries: global sequence number ``seq``, ``tick``,
``source`` (``sim``, ``robot:<id>``, ``engine``, ``model:<provider>``) and the source's
own clock ``stamp_ns`` where one exists (it becomes MCAP ``publish_time``).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

from engine.events.codec import content_digest


class Frozen(BaseModel):
    """Immutable value object with strict fields.

    ``defer_build``: a model's validator is built when the model is first used, not when
    its module is imported; a command meets only some of the event types, and building
    all of them cost every command a tenth of a second at start (issue 12).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True, defer_build=True)


class Pose(Frozen):
    """Planar robot pose in the shared map frame (metres, radians, yaw from +x, CCW)."""

    x: float
    y: float
    yaw: float = 0.0

    def distance(self, other: Pose) -> float:
        return math.hypot(self.x - other.x, self.y - other.y)


class CameraIntrinsics(Frozen):
    """A pinhole camera and where it sits on its robot.

    Pixels follow the ROS/OpenCV convention (``sensor_msgs/CameraInfo`` K, OpenCV's
    camera model): pixel ``(u, v)`` has its centre at ``(u, v)``, so the ray through it
    has slopes ``((u - cx) / fx, (v - cy) / fy)``; a centred camera of width W has
    ``cx = (W - 1) / 2``. (Logs written before schema v3 of the events that carry a
    camera put pixel centres at ``u + 0.5``; their upcaster moves ``cx``, ``cy`` by half
    a pixel, so they keep their rays.)

    Mounting, in the robot's base frame (x forward, y left, z up, origin on the floor):
    the optical centre is ``forward_m`` ahead, ``left_m`` to the left and ``height_m``
    above the floor; the optical axis is turned ``yaw`` (rad, counter-clockwise) from the
    base's x axis and tilted ``pitch`` (rad, positive looking down) below the horizontal.
    ``mount`` says where the mounting came from: the mission's sensors settings, or the
    robot's tf tree (``/tf_static``).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    height_m: float = 0.88
    pitch: float = 0.0
    depth_min_m: float = 0.5
    depth_max_m: float = 5.0
    forward_m: float = 0.0
    left_m: float = 0.0
    yaw: float = 0.0
    mount: Literal["mission", "tf"] = "mission"

    @staticmethod
    def from_hfov(width: int, height: int, hfov_deg: float = 79.0, **kw: Any) -> CameraIntrinsics:
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return CameraIntrinsics(width=width, height=height, fx=f, fy=f, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, **kw)


class Event(Frozen):
    """Base of every event. Subclasses set ``type`` (a Literal) and ``SCHEMA_VERSION``."""

    SCHEMA_VERSION: ClassVar[int] = 1
    #: True for events that policies produce (decisions); replay re-checks these.
    DECISION: ClassVar[bool] = False

    type: str
    v: int = 1
    seq: int = -1
    tick: int = 0
    source: str = "engine"
    stamp_ns: int | None = Field(default=None, description="source clock (ns); MCAP publish_time")

    def content(self) -> dict[str, Any]:
        """Decoded content (arrays stay numpy) for digests."""
        return self.model_dump(mode="python")

    def decision_content(self) -> dict[str, Any]:
        """What replay compares: everything but the envelope the log assigns."""
        d = self.model_dump(mode="python")
        d.pop("seq", None)
        return d

    def content_digest(self) -> bytes:
        """SHA-256 of this event's decoded content: one entry of the run's hash list."""
        digest: bytes = content_digest(self.content()).digest()
        return digest
