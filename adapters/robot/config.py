"""``BridgeSpec``: how the robot bridge reaches the robots (``Mission.bridge``).

Everything the bridge needs that is not the engine's business lives here: the Zenoh
endpoints, the key convention, each robot's namespace and topic names, the shared map
frame, the timeouts and the tick period. ``Mission.bridge`` is a plain dict so that the
engine's mission schema does not depend on this adapter; :func:`bridge_spec` validates
it (and fills in one robot entry per mission robot that the dict does not name).

A tick on robots is one planning cycle: the bridge sends this tick's goals, then waits
until every active robot has delivered a fresh synchronized frame, or ``tick_period_s``
has elapsed, whichever comes first (but never less than ``min_tick_s``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, ValidationError, field_validator

from engine.events.base import Frozen
from engine.mission import Mission, MissionError


class RobotTopics(Frozen):
    """Topic names relative to the robot's namespace (no leading slash)."""

    #: the robot's pose in the shared map frame (``nav_msgs/Odometry`` or ``PoseStamped``)
    pose: str = "odom"
    pose_type: Literal["odometry", "pose_stamped"] = "odometry"
    #: ``sensor_msgs/Image`` (rgb8/bgr8) or, with ``rgb_compressed``, ``CompressedImage``
    rgb: str | None = "camera/rgb"
    rgb_compressed: bool = False
    #: ``sensor_msgs/Image`` 16UC1 (mm) or 32FC1 (m), registered to the colour camera
    depth: str = "camera/depth"
    camera_info: str = "camera/camera_info"
    #: ``corelnav_msgs/InstanceDetections`` aligned with depth; None = no detector
    detections: str | None = "corelnav/detections"
    #: ``corelnav_msgs/Panorama``; None = the robot takes no panoramas
    panorama: str | None = "corelnav/panorama"
    #: ``std_msgs/String`` "panorama" asks the robot for one (robots may ignore it)
    panorama_request: str = "corelnav/panorama_request"
    #: ``geometry_msgs/PoseStamped``, Nav2's ``goal_pose`` convention (``goal_interface = goal_pose``)
    goal: str = "goal_pose"
    #: how goals reach the robot: a ``PoseStamped`` on ``goal`` (no feedback), or Nav2's
    #: ``NavigateToPose`` action named ``navigate_action`` (accepted / rejected / aborted /
    #: succeeded come back as ``GoalStatusReported`` events)
    goal_interface: Literal["goal_pose", "navigate_to_pose"] = "goal_pose"
    navigate_action: str = "navigate_to_pose"
    #: ``tf2_msgs/TFMessage``; a leading ``/`` makes a name absolute (not under the robot's
    #: namespace). None: no tf, the camera mounting comes from the mission
    tf: str | None = "/tf"
    tf_static: str | None = "/tf_static"
    #: ``std_msgs/String``: "stop" and the robot's mission status
    status: str = "corelnav/status"


class RobotLink(Frozen):
    """One robot: its engine id, its ROS namespace and topics, camera mounting."""

    id: str
    #: ROS namespace without slashes (default: the robot id)
    namespace: str | None = None
    topics: RobotTopics = RobotTopics()
    #: the frame the pose topic's pose is of (the robot's base, origin on the floor): tf
    #: gives the camera relative to it. Default: an Odometry's ``child_frame_id``, else
    #: ``<namespace>/base_footprint``
    base_frame: str | None = None
    #: the fallback mounting when tf has no transform from the base to the camera's frame:
    #: optical centre above the floor and tilt (default from ``Mission.sensors``)
    camera_height_m: float | None = None
    camera_pitch: float = 0.0

    @property
    def ns(self) -> str:
        return (self.namespace if self.namespace is not None else self.id).strip("/")


class BridgeSpec(Frozen):
    """The robot bridge's configuration (``Mission.bridge``)."""

    #: Zenoh endpoints the bridge connects to (a zenoh-bridge-ros2dds, a router, rmw_zenoh's zenohd)
    endpoints: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    #: Zenoh endpoints the bridge itself listens on (none by default)
    listen: tuple[str, ...] = ()
    mode: Literal["peer", "client"] = "peer"
    #: multicast scouting stays off unless explicitly enabled
    multicast_scouting: bool = False
    #: ``ros2dds``: ``<namespace>/<topic>``; ``rmw_zenoh``: ``<domain>/<namespace>/<topic>/<type>/<hash>``
    key_convention: Literal["ros2dds", "rmw_zenoh"] = "ros2dds"
    domain_id: int = Field(0, ge=0, le=232)
    #: a prefix for every key (zenoh-bridge-ros2dds' ``namespace`` option), no slashes
    key_prefix: str = ""
    map_frame: str = "map"
    robots: tuple[RobotLink, ...] = ()
    #: team-level mission heartbeat (``std_msgs/String`` JSON), see docs/robots.md
    mission_topic: str = "corelnav/mission"
    tick_period_s: float = Field(1.0, gt=0.0, le=600.0)
    min_tick_s: float = Field(0.0, ge=0.0)
    #: how long start() waits for every robot's first frame
    start_timeout_s: float = Field(15.0, gt=0.0)
    #: a robot silent this long is marked faulted
    fault_timeout_s: float = Field(5.0, gt=0.0)
    #: how far a frame's stamp may be from the nearest pose sample
    pose_tolerance_s: float = Field(0.25, gt=0.0)
    #: how long to wait for a pose sample at or after a frame's stamp before taking the nearest
    pose_wait_s: float = Field(0.2, ge=0.0)
    #: how long to wait for a requested panorama
    panorama_timeout_s: float = Field(3.0, gt=0.0)
    #: goals farther than this from the robot's current pose are never sent
    max_goal_distance_m: float = Field(15.0, gt=0.0)

    @field_validator("endpoints", "listen")
    @classmethod
    def _endpoint_format(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for ep in v:
            if "/" not in ep:
                raise ValueError(f"endpoint {ep!r}: expected '<proto>/<host>:<port>'")
        return v

    def link(self, robot: str) -> RobotLink:
        for r in self.robots:
            if r.id == robot:
                return r
        raise KeyError(robot)


def bridge_spec(mission: Mission) -> BridgeSpec:
    """Validate ``mission.bridge`` and complete it with one entry per mission robot."""
    try:
        spec = BridgeSpec.model_validate(mission.bridge or {})
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(p) for p in err.get("loc", ())) or "(top level)"
        raise MissionError(f"mission {mission.name}: field 'bridge.{loc}': {err.get('msg', 'invalid')}") from None
    known = {r.id for r in spec.robots}
    ids = [r.id for r in mission.robots]
    unknown = sorted(known - set(ids))
    if unknown:
        raise MissionError(f"mission {mission.name}: field 'bridge.robots': unknown robot ids {unknown}")
    links = {r.id: r for r in spec.robots}
    robots = tuple(links.get(i, RobotLink(id=i)) for i in ids)
    if spec.key_convention == "rmw_zenoh":
        actions = [r.id for r in robots if r.topics.goal_interface == "navigate_to_pose"]
        if actions:
            raise MissionError(f"mission {mission.name}: field 'bridge.robots': goal_interface navigate_to_pose "
                               f"({', '.join(actions)}) needs key_convention ros2dds (actions over rmw_zenoh are not supported)")
    return spec.model_copy(update={"robots": robots})
