"""Nav2's NavigateToPose action over Zenoh: the client against the simulated server.

Two Zenoh sessions in one process on a free loopback port (the server's listens, the
client's connects; multicast scouting off). Waits poll a condition with generous
timeouts so a loaded machine does not make them flaky.
"""

from __future__ import annotations

import json
import math
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from adapters.robot import messages as rm
from adapters.robot import nav2

pytest.importorskip("zenoh")
pytest.importorskip("rosbags")

WAIT_S = 10.0
#: after the last expected update, how long to watch for a duplicate (the second route)
SETTLE_S = 0.6


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def open_session(listen: list[str], connect: list[str]) -> Any:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    return zenoh.open(conf)


def wait_route(querier: Any, answerer: Any) -> None:
    """Until a queryable declared now on ``answerer`` answers ``querier``: every declaration
    ``answerer`` made before (queryables, subscribers) is then known to ``querier``'s side."""
    import zenoh

    key = f"test/ready/{os.urandom(4).hex()}"
    q = answerer.declare_queryable(key, lambda query: (query.reply(key, b"1"), query.drop()))
    try:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            got = [r for r in querier.get(key, timeout=1.0, consolidation=zenoh.ConsolidationMode.NONE) if r.ok is not None]
            if got:
                return
            time.sleep(0.05)
        raise AssertionError("the two Zenoh sessions never routed to each other")
    finally:
        q.undeclare()


class Recorder:
    """Collects a client's updates; waits on a condition."""

    def __init__(self) -> None:
        self.cv = threading.Condition()
        self.updates: list[nav2.GoalUpdate] = []

    def __call__(self, u: nav2.GoalUpdate) -> None:
        with self.cv:
            self.updates.append(u)
            self.cv.notify_all()

    def of(self, goal_id: str) -> list[str]:
        with self.cv:
            return [u.status for u in self.updates if u.goal_id == goal_id]

    def wait(self, pred: Callable[[], bool], what: str, timeout: float = WAIT_S) -> None:
        deadline = time.monotonic() + timeout
        with self.cv:
            while not pred():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out waiting for {what}; updates: {self.updates}")
                self.cv.wait(left)

    def wait_status(self, goal_id: str, status: str, timeout: float = WAIT_S) -> nav2.GoalUpdate:
        self.wait(lambda: status in [u.status for u in self.updates if u.goal_id == goal_id], f"{goal_id} {status}", timeout)
        with self.cv:
            return next(u for u in self.updates if u.goal_id == goal_id and u.status == status)


class Pair:
    def __init__(self, accept: Callable[[float, float, float], bool] = lambda x, y, yaw: True) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.srv_session = open_session([self.endpoint], [])
        self.cli_session = open_session([], [self.endpoint])
        self.server = nav2.NavigateToPoseServer(self.srv_session, "r0", accept=accept)
        self.rec = Recorder()
        self.client = nav2.NavigateToPoseClient(self.cli_session, "r0", "robot0", self.rec)
        wait_route(self.cli_session, self.srv_session)  # the server's queryables reach the client
        wait_route(self.srv_session, self.cli_session)  # the client's status subscriber reaches the server

    def close(self) -> None:
        self.client.close()
        self.server.close()
        self.cli_session.close()
        self.srv_session.close()


@pytest.fixture
def pair() -> Iterator[Pair]:
    p = Pair(accept=lambda x, y, yaw: abs(x) < 50.0)
    try:
        yield p
    finally:
        p.close()


def settle() -> None:
    time.sleep(SETTLE_S)


# ----------------------------------------------------------------------------- messages and keys


def test_cdr_payloads_round_trip() -> None:
    nav2.register_types()
    nav2.register_types()  # idempotent
    ts = rm.typestore()
    for name, _text in nav2.MSG_DEFINITIONS:
        assert name in ts.types, name
    gid = "00112233445566778899aabbccddeeff"
    req = nav2.send_goal_request(gid, 1.5, -2.25, 0.75, 3_000_000_007, "map")
    data = rm.encode(req, nav2.SEND_GOAL_REQUEST)
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR little endian encapsulation header, as the bridge expects
    back = rm.decode(data, nav2.SEND_GOAL_REQUEST)
    assert nav2.goal_id_hex(back.goal_id) == gid
    assert back.goal.pose.header.frame_id == "map" and rm.stamp_of(back.goal.pose.header) == 3_000_000_007
    p = rm.pose_of(back.goal.pose.pose)
    assert (p.x, p.y) == (1.5, -2.25) and math.isclose(p.yaw, 0.75, abs_tol=1e-12)
    assert back.goal.behavior_tree == ""
    # a field-by-field layout check: header, 16 uuid bytes, then the PoseStamped's stamp (4-byte aligned)
    assert data[4:20] == bytes.fromhex(gid)
    assert int.from_bytes(data[20:24], "little") == 3 and int.from_bytes(data[24:28], "little") == 7

    res = rm.decode(rm.encode(nav2.get_result_response(nav2.STATUS_ABORTED), nav2.GET_RESULT_RESPONSE),
                    nav2.GET_RESULT_RESPONSE)
    assert int(res.status) == nav2.STATUS_ABORTED
    T = ts.types
    arr = T[nav2.GOAL_STATUS_ARRAY](status_list=[T[nav2.GOAL_STATUS](goal_info=nav2.goal_info(gid, 5), status=2)])
    got = rm.decode(rm.encode(arr, nav2.GOAL_STATUS_ARRAY), nav2.GOAL_STATUS_ARRAY)
    assert nav2.goal_id_hex(got.status_list[0].goal_info.goal_id) == gid and int(got.status_list[0].status) == 2
    assert T[nav2.GOAL_STATUS].STATUS_SUCCEEDED == nav2.STATUS_SUCCEEDED == 4
    cancel = T[nav2.CANCEL_GOAL_RESPONSE](return_code=0, goals_canceling=[nav2.goal_info(gid)])
    got = rm.decode(rm.encode(cancel, nav2.CANCEL_GOAL_RESPONSE), nav2.CANCEL_GOAL_RESPONSE)
    assert int(got.return_code) == 0 and nav2.goal_id_hex(got.goals_canceling[0].goal_id) == gid
    D = ts.types["builtin_interfaces/msg/Duration"]
    fb = T[nav2.FEEDBACK_MESSAGE](goal_id=nav2.uuid_msg(gid), feedback=T[nav2.NAV_FEEDBACK](
        current_pose=rm.pose_stamped(1, "map", 0.5, 0.25, 0.0), navigation_time=D(sec=2, nanosec=0),
        estimated_time_remaining=D(sec=3, nanosec=0), number_of_recoveries=1, distance_remaining=np.float32(1.25)))
    got = rm.decode(rm.encode(fb, nav2.FEEDBACK_MESSAGE), nav2.FEEDBACK_MESSAGE)
    assert got.feedback.number_of_recoveries == 1 and math.isclose(got.feedback.distance_remaining, 1.25)


def test_action_keys_follow_the_ros2dds_bridge() -> None:
    k = nav2.action_keys("r0")
    assert (k.send_goal, k.cancel_goal, k.get_result, k.status, k.feedback) == (
        "r0/navigate_to_pose/_action/send_goal", "r0/navigate_to_pose/_action/cancel_goal",
        "r0/navigate_to_pose/_action/get_result", "r0/navigate_to_pose/_action/status",
        "r0/navigate_to_pose/_action/feedback")
    assert nav2.action_keys("/site/r1/", prefix="team").send_goal == "team/site/r1/navigate_to_pose/_action/send_goal"
    with pytest.raises(ValueError, match="rmw_zenoh"):
        nav2.action_keys("r0", convention="rmw_zenoh")


# ----------------------------------------------------------------------------- client and server


def test_goal_accepted_executing_succeeded_each_once(pair: Pair) -> None:
    gid = pair.client.send(1.0, 2.0, 0.5, 1_000)
    assert pair.client.current == gid
    pair.rec.wait_status(gid, "executing")
    active = pair.server.goal()
    assert active is not None and active[0] == gid
    assert active[1:3] == (1.0, 2.0) and math.isclose(active[3], 0.5, abs_tol=1e-9)
    pair.server.succeed(gid)
    done = pair.rec.wait_status(gid, "succeeded")
    assert (done.robot, done.x, done.y) == ("robot0", 1.0, 2.0) and "SUCCEEDED" in done.reason
    settle()  # the other route (status or get_result) has arrived by now: still once
    assert pair.rec.of(gid) == ["accepted", "executing", "succeeded"]
    assert pair.client.current is None and pair.server.goal() is None


def test_terminal_status_also_comes_through_get_result(pair: Pair) -> None:
    pair.client._status_sub.undeclare()  # only the get_result route is left
    gid = pair.client.send(1.0, 1.0, 0.0, 1)
    pair.rec.wait_status(gid, "accepted")
    deadline = time.monotonic() + WAIT_S
    while pair.server.goal() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    pair.server.succeed(gid)
    done = pair.rec.wait_status(gid, "succeeded")
    assert "get_result" in done.reason
    settle()
    assert pair.rec.of(gid) == ["accepted", "succeeded"]


def test_refused_goal_is_rejected(pair: Pair) -> None:
    gid = pair.client.send(100.0, 0.0, 0.0, 1)
    u = pair.rec.wait_status(gid, "rejected")
    assert u.reason == "the server refused the goal"
    settle()
    assert pair.rec.of(gid) == ["rejected"]
    assert pair.client.current is None and pair.server.goal() is None


def test_aborted_goal_is_reported_aborted(pair: Pair) -> None:
    gid = pair.client.send(3.0, 0.0, 0.0, 1)
    pair.rec.wait_status(gid, "executing")
    pair.server.abort(gid)
    u = pair.rec.wait_status(gid, "aborted")
    assert "ABORTED" in u.reason
    settle()
    assert pair.rec.of(gid) == ["accepted", "executing", "aborted"]
    assert pair.client.current is None


def test_new_goal_preempts_the_old_and_both_are_reported(pair: Pair) -> None:
    old = pair.client.send(1.0, 0.0, 0.0, 1)
    pair.rec.wait_status(old, "executing")
    new = pair.client.send(2.0, 0.0, 0.0, 2)
    assert pair.client.current == new
    aborted = pair.rec.wait_status(old, "aborted")  # Nav2's SimpleActionServer aborts a preempted goal
    assert (aborted.goal_id, aborted.x) == (old, 1.0)
    pair.rec.wait_status(new, "executing")
    active = pair.server.goal()
    assert active is not None and active[0] == new
    settle()
    assert pair.rec.of(old) == ["accepted", "executing", "aborted"]
    assert pair.rec.of(new) == ["accepted", "executing"]
    assert pair.client.current == new  # the old goal's end does not clear the new one
    pair.server.succeed(new)
    pair.rec.wait_status(new, "succeeded")
    assert pair.client.current is None


def test_cancel_gives_canceled(pair: Pair) -> None:
    gid = pair.client.send(1.0, 1.0, 0.0, 1)
    pair.rec.wait_status(gid, "executing")
    pair.client.cancel()
    u = pair.rec.wait_status(gid, "canceled")
    assert "CANCELED" in u.reason
    settle()
    assert pair.rec.of(gid) == ["accepted", "executing", "canceled"]
    assert pair.server.goal() is None and pair.client.current is None
    pair.client.cancel()  # nothing to cancel: a no-op


def test_cancel_before_the_answer_is_sent_once_accepted(pair: Pair) -> None:
    gid = pair.client.send(1.0, 1.0, 0.0, 1)
    pair.client.cancel()  # before send_goal's reply: deferred until the server accepts
    pair.rec.wait_status(gid, "canceled")
    settle()
    seen = pair.rec.of(gid)
    assert seen[0] == "accepted" and seen[-1] == "canceled" and len(seen) == len(set(seen))
    assert pair.server.goal() is None


def test_other_clients_goals_are_ignored(pair: Pair) -> None:
    other_rec = Recorder()
    other = nav2.NavigateToPoseClient(pair.cli_session, "r0", "robot0-other", other_rec)
    try:
        wait_route(pair.srv_session, pair.cli_session)
        mine = pair.client.send(1.0, 0.0, 0.0, 1)
        pair.rec.wait_status(mine, "executing")
        theirs = other.send(2.0, 0.0, 0.0, 2)  # preempts mine on the shared server
        other_rec.wait_status(theirs, "executing")
        pair.rec.wait_status(mine, "aborted")
        pair.server.succeed(theirs)
        other_rec.wait_status(theirs, "succeeded")
        settle()
        assert {u.goal_id for u in pair.rec.updates} == {mine}
        assert {u.goal_id for u in other_rec.updates} == {theirs}
        assert other_rec.of(theirs) == ["accepted", "executing", "succeeded"]
    finally:
        other.close()


def test_no_server_gives_rejected_with_a_timeout_reason() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = open_session([endpoint], [])
    b = open_session([], [endpoint])
    rec = Recorder()
    client = nav2.NavigateToPoseClient(b, "r0", "robot0", rec, timeout_s=0.5)
    try:
        wait_route(b, a)
        gid = client.send(1.0, 0.0, 0.0, 1)
        u = rec.wait_status(gid, "rejected")
        assert u.reason.startswith("no answer to send_goal within 0.5 s"), u.reason
        assert client.current is None
        assert client.latest == gid  # ended, but still the goal sent last: its news is not a superseded goal's
        settle()
        assert rec.of(gid) == ["rejected"]
    finally:
        client.close()
        b.close()
        a.close()


def test_a_silent_server_times_out_to_rejected() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = open_session([endpoint], [])
    b = open_session([], [endpoint])
    held: list[Any] = []
    q = a.declare_queryable(nav2.action_keys("r0").send_goal, held.append)  # never answers
    rec = Recorder()
    client = nav2.NavigateToPoseClient(b, "r0", "robot0", rec, timeout_s=0.5)
    try:
        wait_route(b, a)
        t0 = time.monotonic()
        gid = client.send(1.0, 0.0, 0.0, 1)
        u = rec.wait_status(gid, "rejected")
        assert time.monotonic() - t0 >= 0.4  # the query waited for its timeout
        assert u.reason.startswith("no answer to send_goal within 0.5 s"), u.reason
        assert held, "the request reached the queryable"
    finally:
        client.close()
        for h in held:
            h.drop()
        q.undeclare()
        b.close()
        a.close()
