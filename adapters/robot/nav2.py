"""Nav2's ``NavigateToPose`` action carried over Zenoh: a client for the bridge, a server for tests.

A ROS 2 action is three services and two topics. How **zenoh-bridge-ros2dds** routes
an action server ``/<ns>/navigate_to_pose`` it has discovered on DDS (read in the
plugin's source, ``zenoh-plugin-ros2dds/src/route_action_srv.rs``, ``ros2_utils.rs``,
``route_service_srv.rs``, ``route_service_cli.rs``, and its Python example
``examples/python/src/fibonnacci_action_client.py``)::

    <prefix>/<ns>/navigate_to_pose/_action/send_goal     queryable  NavigateToPose_SendGoal
    <prefix>/<ns>/navigate_to_pose/_action/cancel_goal   queryable  action_msgs/srv/CancelGoal
    <prefix>/<ns>/navigate_to_pose/_action/get_result    queryable  NavigateToPose_GetResult
    <prefix>/<ns>/navigate_to_pose/_action/status        pub/sub    action_msgs/msg/GoalStatusArray
    <prefix>/<ns>/navigate_to_pose/_action/feedback      pub/sub    NavigateToPose_FeedbackMessage

The key is the ROS name without its leading slash, after the bridge's ``namespace``
option when one is set (``ros2_name_to_key_expr``), as for topics (:mod:`adapters.robot.keys`),
and the suffixes are the plugin's ``KE_SUFFIX_ACTION_*`` constants. A query's payload
is the request's CDR *with* its 4-byte encapsulation header: the bridge copies the
header, inserts the rmw_cyclonedds request id (client GUID and sequence number) and
writes the rest to DDS; a reply's payload is the response's CDR, header kept and
request id removed. The status topic is TRANSIENT_LOCAL on the DDS side (the bridge
keeps a publication cache); a plain subscriber here sees the changes after it
subscribed, which is all the client needs.

:class:`NavigateToPoseServer` speaks the same wire format, for Zenoh-side clients
(:class:`NavigateToPoseClient`, simulated robots, tests). A ROS 2 client behind a
bridge would not see it: a bridge routes a remote action server to DDS only once it
sees that server's liveliness token (``@ros2_lv/<zenoh id>/AS/<key>/<type>``, slashes
escaped as ``§``, in ``liveliness_mgt.rs``), which other bridges declare and this
server does not.

Verified only by reading that source (no bridge or Nav2 was run here): the key
layout, the payload framing, the type names. Verified by running eclipse-zenoh 1.10.2
(python) in this repository: a :class:`zenoh.Query` held by a queryable can be
answered later from another thread; ``Query.drop()`` (or the last reference going
away) finalises it, which ends the querier's ``get`` (its drop callback runs); a
``get`` that no queryable matches ends at once without a reply; a ``get`` that times
out receives one error reply (payload ``Timeout``) and ends. Assumed: the bridge's
queryables time nothing out themselves (``route_service_srv.rs`` keeps a query until
DDS answers), so the client's own timeouts govern (``timeout_s`` for send_goal and
cancel_goal, ``result_timeout_s`` for get_result); the bridge's ``queries_timeout``
settings (``actions.get_result``, 300 s by default) apply to the other direction, a
ROS client calling a server that lives in Zenoh. With a callback, zenoh-python runs
each pending ``get`` on a Python thread of its own until it ends: a get_result that no
one answers (the server vanished after accepting) holds one until ``result_timeout_s``
or until the session closes.

**rmw_zenoh** is not supported for actions: its service keys
(``<domain>/<name>/<type>/<hash>``) need the RIHS01 hash of the *service* type
description and its servers expect a sequence number, timestamp and GID attachment
on each query, neither of which was established here. :func:`action_keys` (and so
both classes) raise :class:`ValueError` for ``key_convention="rmw_zenoh"``.

Types (ROS 2 Humble definitions, registered into :func:`adapters.robot.messages.typestore`
from ``.msg`` text when the store lacks them; rosbags turns ``pkg/srv/Name`` into
``pkg/srv/msg/Name``, so service types are parsed and registered under their ROS name):
``unique_identifier_msgs/msg/UUID``, ``action_msgs/msg/GoalInfo``, ``GoalStatus``,
``GoalStatusArray``, ``action_msgs/srv/CancelGoal_Request``/``_Response`` and
``nav2_msgs/action/NavigateToPose_{Goal,Result,Feedback,SendGoal_Request,
SendGoal_Response,GetResult_Request,GetResult_Response,FeedbackMessage}``. Humble's
``NavigateToPose`` result is ``std_msgs/Empty`` (Jazzy adds an error code; not
supported here). rosbags' Humble store already holds the UUID and the three
``action_msgs/msg`` types (same definitions); those are left as they are.

Server semantics follow Nav2's ``nav2_util::SimpleActionServer``: a new goal preempts
the active one and the preempted goal ends **ABORTED** (``accept_pending_goal()``
aborts it), so a client sees its superseded goal reported ``aborted``.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from adapters.robot import messages as rm
from adapters.robot.keys import Convention, topic_key

log = logging.getLogger("corelnav.robot.nav2")

UUID = "unique_identifier_msgs/msg/UUID"
TIME = "builtin_interfaces/msg/Time"
GOAL_INFO = "action_msgs/msg/GoalInfo"
GOAL_STATUS = "action_msgs/msg/GoalStatus"
GOAL_STATUS_ARRAY = "action_msgs/msg/GoalStatusArray"
CANCEL_GOAL_REQUEST = "action_msgs/srv/CancelGoal_Request"
CANCEL_GOAL_RESPONSE = "action_msgs/srv/CancelGoal_Response"
NAV_GOAL = "nav2_msgs/action/NavigateToPose_Goal"
NAV_RESULT = "nav2_msgs/action/NavigateToPose_Result"
NAV_FEEDBACK = "nav2_msgs/action/NavigateToPose_Feedback"
SEND_GOAL_REQUEST = "nav2_msgs/action/NavigateToPose_SendGoal_Request"
SEND_GOAL_RESPONSE = "nav2_msgs/action/NavigateToPose_SendGoal_Response"
GET_RESULT_REQUEST = "nav2_msgs/action/NavigateToPose_GetResult_Request"
GET_RESULT_RESPONSE = "nav2_msgs/action/NavigateToPose_GetResult_Response"
FEEDBACK_MESSAGE = "nav2_msgs/action/NavigateToPose_FeedbackMessage"

#: ``.msg`` text of every type this module needs, dependencies first
MSG_DEFINITIONS: tuple[tuple[str, str], ...] = (
    (UUID, "uint8[16] uuid\n"),
    (GOAL_INFO, "unique_identifier_msgs/msg/UUID goal_id\nbuiltin_interfaces/msg/Time stamp\n"),
    (GOAL_STATUS, "int8 STATUS_UNKNOWN=0\nint8 STATUS_ACCEPTED=1\nint8 STATUS_EXECUTING=2\nint8 STATUS_CANCELING=3\n"
                  "int8 STATUS_SUCCEEDED=4\nint8 STATUS_CANCELED=5\nint8 STATUS_ABORTED=6\n"
                  "action_msgs/msg/GoalInfo goal_info\nint8 status\n"),
    (GOAL_STATUS_ARRAY, "action_msgs/msg/GoalStatus[] status_list\n"),
    (CANCEL_GOAL_REQUEST, "action_msgs/msg/GoalInfo goal_info\n"),
    (CANCEL_GOAL_RESPONSE, "int8 ERROR_NONE=0\nint8 ERROR_REJECTED=1\nint8 ERROR_UNKNOWN_GOAL_ID=2\n"
                           "int8 ERROR_GOAL_TERMINATED=3\nint8 return_code\naction_msgs/msg/GoalInfo[] goals_canceling\n"),
    (NAV_GOAL, "geometry_msgs/msg/PoseStamped pose\nstring behavior_tree\n"),
    (NAV_RESULT, "std_msgs/msg/Empty result\n"),
    (NAV_FEEDBACK, "geometry_msgs/msg/PoseStamped current_pose\nbuiltin_interfaces/msg/Duration navigation_time\n"
                   "builtin_interfaces/msg/Duration estimated_time_remaining\nint16 number_of_recoveries\n"
                   "float32 distance_remaining\n"),
    (SEND_GOAL_REQUEST, "unique_identifier_msgs/msg/UUID goal_id\nnav2_msgs/action/NavigateToPose_Goal goal\n"),
    (SEND_GOAL_RESPONSE, "bool accepted\nbuiltin_interfaces/msg/Time stamp\n"),
    (GET_RESULT_REQUEST, "unique_identifier_msgs/msg/UUID goal_id\n"),
    (GET_RESULT_RESPONSE, "int8 status\nnav2_msgs/action/NavigateToPose_Result result\n"),
    (FEEDBACK_MESSAGE, "unique_identifier_msgs/msg/UUID goal_id\nnav2_msgs/action/NavigateToPose_Feedback feedback\n"),
)

# action_msgs/msg/GoalStatus
STATUS_UNKNOWN, STATUS_ACCEPTED, STATUS_EXECUTING, STATUS_CANCELING = 0, 1, 2, 3
STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED = 4, 5, 6
STATUS_NAMES = {0: "UNKNOWN", 1: "ACCEPTED", 2: "EXECUTING", 3: "CANCELING", 4: "SUCCEEDED", 5: "CANCELED", 6: "ABORTED"}
# action_msgs/srv/CancelGoal_Response
CANCEL_ERROR_NONE, CANCEL_ERROR_REJECTED, CANCEL_ERROR_UNKNOWN_GOAL_ID, CANCEL_ERROR_GOAL_TERMINATED = 0, 1, 2, 3

GoalStatusName = Literal["accepted", "rejected", "executing", "succeeded", "aborted", "canceled"]

_ACTIVE = (STATUS_ACCEPTED, STATUS_EXECUTING, STATUS_CANCELING)
_TERMINAL: dict[int, GoalStatusName] = {STATUS_SUCCEEDED: "succeeded", STATUS_CANCELED: "canceled", STATUS_ABORTED: "aborted"}
#: how far along a goal is: an update never moves a goal back
_STAGE: dict[GoalStatusName, int] = {"accepted": 1, "executing": 2, "rejected": 3, "succeeded": 3, "aborted": 3, "canceled": 3}

#: a client forgets terminal goals beyond this many (it keeps the newest)
CLIENT_KEEP = 64
#: a server lists terminal goals in its status for this long, and at most this many
SERVER_KEEP_S = 60.0
SERVER_KEEP = 32

_REGISTER_LOCK = threading.Lock()
_REGISTERED_IN: Any = None  # the store registered into last


def register_types() -> None:
    """Register the action types into the shared typestore (idempotent: only missing ones)."""
    global _REGISTERED_IN
    ts = rm.typestore()
    if ts is _REGISTERED_IN:
        return
    from rosbags.typesys import get_types_from_msg

    with _REGISTER_LOCK:
        missing: dict[str, Any] = {}
        for name, text in MSG_DEFINITIONS:
            if name in ts.types:
                continue
            parsed = get_types_from_msg(text, name)
            if len(parsed) != 1:
                raise RuntimeError(f"{name}: expected one type from its definition, got {sorted(parsed)}")
            # rosbags normalises ``pkg/srv/Name`` to ``pkg/srv/msg/Name``: keep the ROS name
            missing[name] = next(iter(parsed.values()))
        if missing:
            ts.register(missing)
        _REGISTERED_IN = ts


def _t(name: str) -> Any:
    register_types()
    return rm.typestore().types[name]


# ----------------------------------------------------------------------------- keys


@dataclass(frozen=True)
class ActionKeys:
    """The Zenoh keys of one action (zenoh-bridge-ros2dds convention)."""

    send_goal: str
    cancel_goal: str
    get_result: str
    status: str
    feedback: str


def action_keys(namespace: str, action: str = "navigate_to_pose", convention: Convention = "ros2dds", *,
                prefix: str = "") -> ActionKeys:
    """Keys of ``/<namespace>/<action>``: ``<prefix>/<namespace>/<action>/_action/<part>``."""
    if convention != "ros2dds":
        raise ValueError(f"actions over Zenoh are supported with the zenoh-bridge-ros2dds key convention only, not "
                         f"{convention!r} (rmw_zenoh's service keys need service type hashes and query attachments "
                         f"that this module does not produce)")
    base = topic_key(namespace, action, "ros2dds", prefix=prefix)
    if not base:
        raise ValueError("an action needs a name")
    return ActionKeys(*(f"{base}/_action/{part}" for part in ("send_goal", "cancel_goal", "get_result", "status", "feedback")))


# ----------------------------------------------------------------------------- messages


def goal_id_hex(uuid_msg: Any) -> str:
    """Hex of a ``unique_identifier_msgs/UUID``'s 16 bytes."""
    return bytes(np.asarray(uuid_msg.uuid, np.uint8).reshape(-1)).hex()


def uuid_msg(goal_id: str | bytes) -> Any:
    raw = bytes.fromhex(goal_id) if isinstance(goal_id, str) else bytes(goal_id)
    if len(raw) != 16:
        raise ValueError(f"a goal id has 16 bytes, not {len(raw)}")
    return _t(UUID)(uuid=np.frombuffer(raw, np.uint8).copy())


def _time(stamp_ns: int) -> Any:
    return _t(TIME)(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))


def _ns(t: Any) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def send_goal_request(goal_id: str, x: float, y: float, yaw: float, stamp_ns: int, frame_id: str = "map",
                      behavior_tree: str = "") -> Any:
    goal = _t(NAV_GOAL)(pose=rm.pose_stamped(stamp_ns, frame_id, x, y, yaw), behavior_tree=behavior_tree)
    return _t(SEND_GOAL_REQUEST)(goal_id=uuid_msg(goal_id), goal=goal)


def goal_info(goal_id: str, stamp_ns: int = 0) -> Any:
    return _t(GOAL_INFO)(goal_id=uuid_msg(goal_id), stamp=_time(stamp_ns))


def get_result_response(status: int) -> Any:
    empty = _t("std_msgs/msg/Empty")(structure_needs_at_least_one_member=0)
    return _t(GET_RESULT_RESPONSE)(status=int(status), result=_t(NAV_RESULT)(result=empty))


# ----------------------------------------------------------------------------- client


@dataclass(frozen=True)
class GoalUpdate:
    """One change of a goal's status, as the client saw it."""

    robot: str
    goal_id: str  # hex of the 16-byte UUID
    status: GoalStatusName
    reason: str  # e.g. "the server refused the goal", "Nav2 reported ABORTED"
    x: float
    y: float


@dataclass
class _ClientGoal:
    id: str
    x: float
    y: float
    stage: int = 0  # 0 sent, 1 accepted, 2 executing, 3 terminal (see _STAGE)
    result_asked: bool = False
    cancel_wanted: bool = False  # cancel() before the server accepted it
    gave_up: bool = False  # reported rejected without the server's word (timeout, error)
    cancel_sent: bool = False


def _err_text(reply: Any) -> str:
    err = reply.err
    try:
        return str(err.payload.to_string()) if err is not None else "?"
    except Exception:  # noqa: BLE001 - a non-text error payload
        return repr(err)


class NavigateToPoseClient:
    """One robot's action client. Thread model: Zenoh calls back on its own threads; every
    update goes to ``on_update`` (called from those threads; the caller locks).

    Updates reach ``on_update`` in order, one call at a time, never while this client
    holds its own lock (``on_update`` may call :meth:`send` or :meth:`cancel`). Per goal:
    ``accepted`` or ``rejected`` (from send_goal's reply, or ``rejected`` with the reason
    when it gives none within ``timeout_s``), then ``executing`` and one terminal status
    (``succeeded``, ``aborted``, ``canceled``) from the status topic or from get_result,
    whichever arrives first; each at most once and never backwards. A goal seen in the
    status array before send_goal's reply is reported ``accepted`` first. A goal given up
    on (timeout) that later shows up active in the server's status is canceled.

    Reasons: ``the server accepted the goal``, ``the server refused the goal``,
    ``no answer to send_goal within <timeout_s> s (on <key>)``, ``send_goal failed: <error>``,
    ``Nav2 reported <STATUS>`` (status topic), ``Nav2 reported <STATUS> (get_result)``.
    ``result_timeout_s`` bounds the get_result query; ``key_convention`` other than
    ``"ros2dds"`` raises :class:`ValueError`. :meth:`send` after :meth:`close` raises
    :class:`RuntimeError`.
    """

    def __init__(self, session: Any, namespace: str, robot: str, on_update: Callable[[GoalUpdate], None], *,
                 action: str = "navigate_to_pose", key_prefix: str = "", frame_id: str = "map",
                 timeout_s: float = 2.0, result_timeout_s: float = 3600.0,
                 key_convention: Convention = "ros2dds") -> None:
        register_types()
        self.keys = action_keys(namespace, action, key_convention, prefix=key_prefix)
        self.robot = robot
        self.frame_id = frame_id
        self.timeout_s = float(timeout_s)
        self.result_timeout_s = float(result_timeout_s)
        self._session = session
        self._on_update = on_update
        self._lock = threading.RLock()
        self._goals: dict[str, _ClientGoal] = {}
        self._current: str | None = None
        self._latest: str | None = None
        self._pending: deque[GoalUpdate] = deque()
        self._delivering = False
        self._closed = False
        self._status_sub: Any = session.declare_subscriber(self.keys.status, self._on_status)

    # -- API
    def send(self, x: float, y: float, yaw: float, stamp_ns: int) -> str:
        """Send a goal; returns its id at once (the answer comes as an update)."""
        gid = os.urandom(16).hex()
        payload = rm.encode(send_goal_request(gid, x, y, yaw, stamp_ns, self.frame_id), SEND_GOAL_REQUEST)
        with self._lock:
            if self._closed:
                raise RuntimeError("NavigateToPoseClient.send after close()")
            g = self._goals[gid] = _ClientGoal(gid, float(x), float(y))
            self._current = self._latest = gid
            self._forget()
        try:
            self._query(self.keys.send_goal, payload, self.timeout_s, *self._send_goal_handlers(g))
        except Exception as e:  # noqa: BLE001 - a closed or broken session
            with self._lock:
                g.gave_up = True
                self._advance(g, "rejected", f"send_goal failed: {e}")
        self._flush()
        return gid

    def cancel(self) -> None:
        """Cancel the current goal (non-blocking; ``canceled`` arrives as an update)."""
        with self._lock:
            g = self._goals.get(self._current) if self._current is not None else None
            if g is None or self._closed or g.stage >= 3:
                return
            if g.stage == 0:
                g.cancel_wanted = True  # sent once the server accepted it
                return
        self._send_cancel(g)

    @property
    def current(self) -> str | None:
        """The goal being pursued; None once it reached a terminal status."""
        with self._lock:
            return self._current

    @property
    def latest(self) -> str | None:
        """The goal sent last, ended or not (news of any other goal is of a superseded one)."""
        with self._lock:
            return self._latest

    def close(self) -> None:
        """Stop listening (idempotent). The session is the caller's; late answers are ignored."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            self._status_sub.undeclare()
        except Exception:  # noqa: BLE001 - the session may be closed already
            pass

    # -- internals
    def _query(self, key: str, payload: bytes, timeout_s: float, on_reply: Callable[[Any], None],
               on_done: Callable[[], None]) -> None:
        import zenoh

        self._session.get(key, zenoh.handlers.Callback(on_reply, on_done), payload=payload, timeout=timeout_s,
                          consolidation=zenoh.ConsolidationMode.NONE)

    def _send_goal_handlers(self, g: _ClientGoal) -> tuple[Callable[[Any], None], Callable[[], None]]:
        answered: list[str] = []  # "ok" once a response was read; error texts otherwise

        def on_reply(reply: Any) -> None:
            if "ok" in answered:
                return
            if reply.ok is None:
                answered.append(_err_text(reply))
                return
            try:
                resp = rm.decode(reply.ok.payload.to_bytes(), SEND_GOAL_RESPONSE)
            except Exception as e:  # noqa: BLE001 - a bad answer is no answer
                answered.append(f"undecodable send_goal response ({type(e).__name__})")
                return
            answered.append("ok")
            with self._lock:
                if self._closed:
                    return
                if bool(resp.accepted):
                    self._advance(g, "accepted", "the server accepted the goal")
                else:
                    self._advance(g, "rejected", "the server refused the goal")
            self._flush()

        def on_done() -> None:
            if "ok" in answered:
                return
            errors = [a for a in answered if a != "Timeout"]
            reason = f"send_goal failed: {errors[0]}" if errors else f"no answer to send_goal within {self.timeout_s:g} s (on {self.keys.send_goal})"
            with self._lock:
                if self._closed:
                    return
                if g.stage == 0:
                    g.gave_up = True
                self._advance(g, "rejected", reason)
            self._flush()

        return on_reply, on_done

    def _advance(self, g: _ClientGoal, status: GoalStatusName, reason: str) -> None:
        """Move a goal forward and queue its update (lock held); no-op if not forward."""
        stage = _STAGE[status]
        if g.stage >= 3 or stage <= g.stage:
            return
        if g.stage == 0 and stage >= 2 and status != "rejected":
            self._emit(g, "accepted", f"the server lists the goal ({reason})")
            g.stage = 1
        g.stage = stage
        self._emit(g, status, reason)
        if stage >= 3:
            if self._current == g.id:
                self._current = None
            return
        if not g.result_asked:
            g.result_asked = True
            self._ask_result(g)
        if g.cancel_wanted:
            g.cancel_wanted = False
            self._send_cancel(g)

    def _emit(self, g: _ClientGoal, status: GoalStatusName, reason: str) -> None:
        self._pending.append(GoalUpdate(self.robot, g.id, status, reason, g.x, g.y))

    def _flush(self) -> None:
        """Deliver queued updates in order, outside the lock, one deliverer at a time."""
        while True:
            with self._lock:
                if self._delivering or not self._pending:
                    return
                self._delivering = True
                batch = list(self._pending)
                self._pending.clear()
            try:
                for u in batch:
                    try:
                        self._on_update(u)
                    except Exception:  # noqa: BLE001 - the caller's bug must not stop delivery
                        log.exception("%s: on_update failed for %s", self.robot, u)
            finally:
                with self._lock:
                    self._delivering = False

    def _ask_result(self, g: _ClientGoal) -> None:
        payload = rm.encode(_t(GET_RESULT_REQUEST)(goal_id=uuid_msg(g.id)), GET_RESULT_REQUEST)

        def on_reply(reply: Any) -> None:
            if reply.ok is None:
                log.debug("%s: get_result for %s: %s", self.robot, g.id, _err_text(reply))
                return
            try:
                resp = rm.decode(reply.ok.payload.to_bytes(), GET_RESULT_RESPONSE)
            except Exception as e:  # noqa: BLE001
                log.warning("%s: undecodable get_result response for %s (%s)", self.robot, g.id, type(e).__name__)
                return
            code = int(resp.status)
            with self._lock:
                if self._closed:
                    return
                if code in _TERMINAL:
                    self._advance(g, _TERMINAL[code], f"Nav2 reported {STATUS_NAMES[code]} (get_result)")
                elif code == STATUS_UNKNOWN:
                    self._advance(g, "aborted", "get_result: the server does not know the goal (status UNKNOWN)")
                else:
                    log.warning("%s: get_result for %s answered non-terminal status %d", self.robot, g.id, code)
            self._flush()

        def on_done() -> None:
            log.debug("%s: get_result query for %s ended", self.robot, g.id)

        try:
            self._query(self.keys.get_result, payload, self.result_timeout_s, on_reply, on_done)
        except Exception as e:  # noqa: BLE001 - the status topic may still tell
            log.warning("%s: get_result for %s not sent: %s", self.robot, g.id, e)

    def _send_cancel(self, g: _ClientGoal) -> None:
        payload = rm.encode(_t(CANCEL_GOAL_REQUEST)(goal_info=goal_info(g.id)), CANCEL_GOAL_REQUEST)
        answered: list[bool] = []

        def on_reply(reply: Any) -> None:
            if reply.ok is None:
                log.warning("%s: cancel_goal for %s: %s", self.robot, g.id, _err_text(reply))
                return
            answered.append(True)
            try:
                resp = rm.decode(reply.ok.payload.to_bytes(), CANCEL_GOAL_RESPONSE)
            except Exception as e:  # noqa: BLE001
                log.warning("%s: undecodable cancel_goal response for %s (%s)", self.robot, g.id, type(e).__name__)
                return
            if int(resp.return_code) != CANCEL_ERROR_NONE:
                log.info("%s: cancel of %s answered return code %d", self.robot, g.id, int(resp.return_code))

        def on_done() -> None:
            if not answered and not self._closed:  # a session closing ends its queries unanswered
                log.warning("%s: no answer to cancel_goal for %s within %g s", self.robot, g.id, self.timeout_s)

        try:
            self._query(self.keys.cancel_goal, payload, self.timeout_s, on_reply, on_done)
        except Exception as e:  # noqa: BLE001
            log.warning("%s: cancel_goal for %s not sent: %s", self.robot, g.id, e)

    def _on_status(self, sample: Any) -> None:
        try:
            msg = rm.decode(sample.payload.to_bytes(), GOAL_STATUS_ARRAY)
        except Exception as e:  # noqa: BLE001 - a bad sample must not kill the session
            log.warning("%s: undecodable goal status on %s (%s)", self.robot, sample.key_expr, type(e).__name__)
            return
        stray: list[_ClientGoal] = []
        with self._lock:
            if self._closed:
                return
            for st in msg.status_list:
                g = self._goals.get(goal_id_hex(st.goal_info.goal_id))
                if g is None:
                    continue  # another client's goal
                code = int(st.status)
                if g.stage >= 3:
                    if g.gave_up and code in _ACTIVE and not g.cancel_sent:
                        g.cancel_sent = True
                        stray.append(g)
                    continue
                name = STATUS_NAMES.get(code, str(code))
                if code in (STATUS_ACCEPTED, STATUS_CANCELING):
                    self._advance(g, "accepted", f"Nav2 reported {name}")
                elif code == STATUS_EXECUTING:
                    self._advance(g, "executing", f"Nav2 reported {name}")
                elif code in _TERMINAL:
                    self._advance(g, _TERMINAL[code], f"Nav2 reported {name}")
        for g in stray:
            log.warning("%s: goal %s was given up on but the server pursues it; canceling it", self.robot, g.id)
            self._send_cancel(g)
        self._flush()

    def _forget(self) -> None:
        """Drop the oldest terminal goals beyond CLIENT_KEEP (lock held)."""
        extra = len(self._goals) - CLIENT_KEEP
        if extra <= 0:
            return
        for gid in [k for k, g in self._goals.items() if g.stage >= 3][:extra]:
            del self._goals[gid]


# ----------------------------------------------------------------------------- server


@dataclass
class _ServerGoal:
    id: str
    x: float
    y: float
    yaw: float
    stamp_ns: int
    status: int = STATUS_ACCEPTED
    ended: float | None = None
    waiting: list[Any] = field(default_factory=list)  # held get_result queries


class NavigateToPoseServer:
    """A Nav2-like action server for simulated robots and tests.

    * send_goal: ``accept(x, y, yaw)`` decides; a refused goal is answered
      ``accepted=False`` and never listed. An accepted goal is listed ACCEPTED, then
      EXECUTING; the goal it preempts (the active one, if any) ends ABORTED, as Nav2's
      ``SimpleActionServer`` does.
    * status (``GoalStatusArray``) is published on every change: every goal it knows,
      oldest first; terminal goals stay listed for ``SERVER_KEEP_S`` seconds (at most
      ``SERVER_KEEP`` of them).
    * get_result is answered when the goal is terminal (the query is held until then);
      an unknown goal gets STATUS_UNKNOWN at once, like rclcpp_action.
    * cancel_goal follows ``action_msgs/srv/CancelGoal``: a goal id, and/or a stamp
      (goals accepted at or before it), or neither (all goals). Matching active goals
      go CANCELING then CANCELED; the answer is ``ERROR_NONE`` with those goals, else
      ``ERROR_UNKNOWN_GOAL_ID``, ``ERROR_GOAL_TERMINATED`` or ``ERROR_REJECTED``.
    * :meth:`succeed` and :meth:`abort` end the goal (no-op for one already ended).

    Feedback is not published. ``close()`` drops held get_result queries unanswered.
    """

    def __init__(self, session: Any, namespace: str, *, action: str = "navigate_to_pose", key_prefix: str = "",
                 accept: Callable[[float, float, float], bool] = lambda x, y, yaw: True,
                 key_convention: Convention = "ros2dds") -> None:
        register_types()
        self.keys = action_keys(namespace, action, key_convention, prefix=key_prefix)
        self._session = session
        self._accept = accept
        self._lock = threading.RLock()
        self._goals: dict[str, _ServerGoal] = {}
        self._closed = False
        self._status_pub: Any = session.declare_publisher(self.keys.status)
        self._queryables: list[Any] = [
            session.declare_queryable(self.keys.send_goal, self._on_send_goal),
            session.declare_queryable(self.keys.cancel_goal, self._on_cancel_goal),
            session.declare_queryable(self.keys.get_result, self._on_get_result),
        ]

    # -- API
    def goal(self) -> tuple[str, float, float, float] | None:
        """The active goal ``(id, x, y, yaw)``, or None."""
        with self._lock:
            active = [g for g in self._goals.values() if g.status in _ACTIVE]
            if not active:
                return None
            g = active[-1]
            return g.id, g.x, g.y, g.yaw

    def succeed(self, goal_id: str) -> None:
        self._end(goal_id, STATUS_SUCCEEDED)

    def abort(self, goal_id: str) -> None:
        self._end(goal_id, STATUS_ABORTED)

    def close(self) -> None:
        """Undeclare everything (idempotent); held get_result queries are dropped unanswered."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            held = [q for g in self._goals.values() for q in g.waiting]
            for g in self._goals.values():
                g.waiting.clear()
        for q in held:
            _drop(q)
        for e in (*self._queryables, self._status_pub):
            try:
                e.undeclare()
            except Exception:  # noqa: BLE001 - the session may be closed already
                pass

    # -- internals
    def _end(self, goal_id: str, status: int) -> None:
        with self._lock:
            g = self._goals[goal_id]  # KeyError: a goal this server never accepted
            if g.status not in _ACTIVE or self._closed:
                return
            self._finish(g, status)
            self._publish()

    def _finish(self, g: _ServerGoal, status: int) -> None:
        """Terminal status; answer held get_result queries (lock held)."""
        g.status = status
        g.ended = time.monotonic()
        payload = rm.encode(get_result_response(status), GET_RESULT_RESPONSE)
        for q in g.waiting:
            self._reply(q, self.keys.get_result, payload)
        g.waiting.clear()

    def _reply(self, query: Any, key: str, payload: bytes) -> None:
        try:
            query.reply(key, payload)
        except Exception as e:  # noqa: BLE001 - the querier may be gone
            log.debug("nav2 server: reply on %s failed: %s", key, e)
        finally:
            _drop(query)

    def _publish(self) -> None:
        """Publish every known goal's status (lock held); forget old terminal goals first."""
        now = time.monotonic()
        ended = [(g.id, g.ended) for g in self._goals.values() if g.ended is not None]
        old = {gid for gid, t in ended if now - t > SERVER_KEEP_S}
        old |= {gid for gid, _t in ended[: max(0, len(ended) - SERVER_KEEP)]}
        for gid in old:
            del self._goals[gid]
        GoalStatus = _t(GOAL_STATUS)
        msg = _t(GOAL_STATUS_ARRAY)(status_list=[GoalStatus(goal_info=goal_info(g.id, g.stamp_ns), status=int(g.status))
                                                 for g in self._goals.values()])
        try:
            self._status_pub.put(rm.encode(msg, GOAL_STATUS_ARRAY))
        except Exception as e:  # noqa: BLE001
            log.warning("nav2 server: status not published on %s: %s", self.keys.status, e)

    def _on_send_goal(self, query: Any) -> None:
        try:
            req = rm.decode(query.payload.to_bytes(), SEND_GOAL_REQUEST)
        except Exception as e:  # noqa: BLE001 - a bad request gets an error, not a crash
            _reply_err(query, f"cannot decode {SEND_GOAL_REQUEST} ({type(e).__name__})")
            return
        gid = goal_id_hex(req.goal_id)
        p = rm.pose_of(req.goal.pose.pose)
        try:
            ok = bool(self._accept(p.x, p.y, p.yaw))
        except Exception:  # noqa: BLE001 - a failing predicate refuses
            log.exception("nav2 server: accept(%.2f, %.2f, %.2f) failed; goal refused", p.x, p.y, p.yaw)
            ok = False
        now = time.time_ns()
        with self._lock:
            if self._closed:
                _drop(query)
                return
            ok = ok and gid not in self._goals  # a goal id is used once
            resp = _t(SEND_GOAL_RESPONSE)(accepted=ok, stamp=_time(now))
            self._reply(query, self.keys.send_goal, rm.encode(resp, SEND_GOAL_RESPONSE))
            if not ok:
                return
            preempted = [g for g in self._goals.values() if g.status in _ACTIVE]
            new = self._goals[gid] = _ServerGoal(gid, p.x, p.y, p.yaw, now)
            self._publish()
            for g in preempted:
                self._finish(g, STATUS_ABORTED)
            new.status = STATUS_EXECUTING
            self._publish()

    def _on_get_result(self, query: Any) -> None:
        try:
            gid = goal_id_hex(rm.decode(query.payload.to_bytes(), GET_RESULT_REQUEST).goal_id)
        except Exception as e:  # noqa: BLE001
            _reply_err(query, f"cannot decode {GET_RESULT_REQUEST} ({type(e).__name__})")
            return
        with self._lock:
            if self._closed:
                _drop(query)
                return
            g = self._goals.get(gid)
            if g is not None and g.status in _ACTIVE:
                g.waiting.append(query)  # answered by _finish
                return
            status = STATUS_UNKNOWN if g is None else g.status
            self._reply(query, self.keys.get_result, rm.encode(get_result_response(status), GET_RESULT_RESPONSE))

    def _on_cancel_goal(self, query: Any) -> None:
        try:
            info = rm.decode(query.payload.to_bytes(), CANCEL_GOAL_REQUEST).goal_info
        except Exception as e:  # noqa: BLE001
            _reply_err(query, f"cannot decode {CANCEL_GOAL_REQUEST} ({type(e).__name__})")
            return
        raw = bytes(np.asarray(info.goal_id.uuid, np.uint8).reshape(-1))
        stamp = _ns(info.stamp)
        with self._lock:
            if self._closed:
                _drop(query)
                return
            active = [g for g in self._goals.values() if g.status in _ACTIVE]
            code = CANCEL_ERROR_NONE
            if not any(raw):
                targets = [g for g in active if stamp == 0 or g.stamp_ns <= stamp]
            else:
                g = self._goals.get(raw.hex())
                targets = [g] if g is not None and g.status in _ACTIVE else []
                if stamp:
                    targets += [a for a in active if a.stamp_ns <= stamp and a not in targets]
                if not targets:
                    code = CANCEL_ERROR_UNKNOWN_GOAL_ID if g is None else CANCEL_ERROR_GOAL_TERMINATED
            if not targets and code == CANCEL_ERROR_NONE:
                code = CANCEL_ERROR_REJECTED
            resp = _t(CANCEL_GOAL_RESPONSE)(return_code=code,
                                            goals_canceling=[goal_info(g.id, g.stamp_ns) for g in targets])
            self._reply(query, self.keys.cancel_goal, rm.encode(resp, CANCEL_GOAL_RESPONSE))
            if not targets:
                return
            for g in targets:
                g.status = STATUS_CANCELING
            self._publish()
            for g in targets:
                self._finish(g, STATUS_CANCELED)
            self._publish()


def _drop(query: Any) -> None:
    try:
        query.drop()
    except Exception:  # noqa: BLE001 - dropped already
        pass


def _reply_err(query: Any, text: str) -> None:
    log.warning("nav2 server: %s", text)
    try:
        query.reply_err(text.encode())
    except Exception:  # noqa: BLE001
        pass
    finally:
        _drop(query)
