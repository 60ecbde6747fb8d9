"""Zenoh key expressions for ROS 2 topics.

Two conventions exist for carrying ROS 2 topics over Zenoh:

* **zenoh-bridge-ros2dds** (the default here, ``key_convention="ros2dds"``): a DDS topic
  ``/<namespace>/<topic>`` is routed on the key ``<namespace>/<topic>`` — the ROS name
  without its leading slash, e.g. ``/r0/odom`` ↔ ``r0/odom`` and ``/r0/camera/depth`` ↔
  ``r0/camera/depth``. If the bridge runs with ``namespace: /team`` (our
  ``key_prefix="team"``), keys are prefixed: ``team/r0/odom``. Payloads are the DDS
  sample's CDR bytes *with* the 4-byte encapsulation header, and carry no attachment.
* **rmw_zenoh** (``key_convention="rmw_zenoh"``, ROS 2 Jazzy and later): every topic key
  is ``<domain_id>/<fully-qualified name without leading slash>/<type>/<type hash>``,
  e.g. ``0/r0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_<sha256>``; publishers also
  declare liveliness tokens (``@ros2_lv/...``) for graph discovery and attach a
  sequence number, source timestamp and GID to each sample. We subscribe with
  ``*`` in the type and hash positions and publish with the exact type name and the
  RIHS01 hash computed by rosbags. Graph discovery tokens are *not* declared, so
  ``ros2 topic list`` on an rmw_zenoh system will not show the bridge's publishers
  (their samples are still delivered to matching subscribers).

Topic names given to this module are relative (``odom``, ``camera/depth``: under the
robot's namespace) or absolute (``/tf``: a leading slash, no namespace); a robot's
namespace is a single path segment or several (``site/r0``).
"""

from __future__ import annotations

from typing import Literal

Convention = Literal["ros2dds", "rmw_zenoh"]


def _join(*parts: str) -> str:
    return "/".join(p.strip("/") for p in parts if p and p.strip("/"))


def ros_topic(namespace: str, topic: str) -> str:
    """The fully-qualified ROS 2 topic name: ``/<namespace>/<topic>``, or ``topic`` itself when absolute."""
    return "/" + (_join(topic) if topic.startswith("/") else _join(namespace, topic))


def dds_type_name(msgtype: str) -> str:
    """``nav_msgs/msg/Odometry`` → ``nav_msgs::msg::dds_::Odometry_`` (rmw_zenoh's type field)."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def topic_key(
    namespace: str,
    topic: str,
    convention: Convention = "ros2dds",
    *,
    prefix: str = "",
    domain_id: int = 0,
    msgtype: str | None = None,
    type_hash: str | None = None,
) -> str:
    """The Zenoh key for ``/<namespace>/<topic>``.

    With ``rmw_zenoh``, a missing ``msgtype``/``type_hash`` becomes ``*`` (for subscribing).
    """
    name = _join(prefix, topic) if topic.startswith("/") else _join(prefix, namespace, topic)
    if convention == "ros2dds":
        return name
    t = dds_type_name(msgtype) if msgtype else "*"
    h = type_hash or "*"
    return f"{domain_id}/{name}/{t}/{h}"


def team_key(topic: str, convention: Convention = "ros2dds", *, prefix: str = "", domain_id: int = 0,
             msgtype: str | None = None, type_hash: str | None = None) -> str:
    """The key of a team-level topic (no robot namespace), e.g. ``corelnav/mission``."""
    return topic_key("", topic, convention, prefix=prefix, domain_id=domain_id, msgtype=msgtype, type_hash=type_hash)
