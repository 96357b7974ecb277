"""Malformed input against live processes: at least 1000 payloads on every key a process
subscribes to and every queryable it serves (random bytes, truncated msgpack, wrong types and
schemas, NaN and inf, huge arrays, oversized payloads, stale and future stamps). Each is
rejected and counted; no process crashes or changes state.

Every payload sent is accounted for: a query's answer (accepted, or rejected with its reason)
or its absence is tallied by the sender, and a receiver whose reject counter the network shows
(the agent's ``RobotState.rejected``, the coordinator's ``TaskReply.rejected``; rate-limited
queries count there too) must have counted exactly the payloads it did not accept. The
simulator's counter is not on the network: its targets are checked for crashes and state only."""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import zenoh

from bench.fault_input import input_fleet
from bench.fuzz_payloads import draw_payloads, malformed_payloads, stamped_payloads
from common.messages import (
    BidReply,
    BidRequest,
    Clock,
    Command,
    Goal,
    GoalReply,
    JointState,
    ObjectDetection,
    Plan,
    RobotState,
    Scan,
    SnapshotRequest,
    TaskReply,
    TaskRequest,
    decode,
)
from lab.loopback import Fleet
from tests.until import poll_until, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]
N = 1000


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    with input_fleet(tmp_path_factory.mktemp("fuzz"), fleet="fuzz") as f:
        yield f


def agent_state(f: Fleet) -> RobotState:
    m = f.latest(f.keys.robot_state("d1"))
    assert isinstance(m, RobotState)
    return m


def coordinator_rejected(f: Fleet) -> int:
    r = f.query(f.keys.coordinator_tasks, TaskRequest(op="fleet"), TaskReply)
    assert isinstance(r, TaskReply)
    return r.rejected


@dataclass
class Tally:
    """What became of the payloads one blast sent, as the sender sees it. ``answers``: a
    query's answer by outcome ("accepted", "rejected: <reason>", "error", "no answer")."""

    sent: int = 0
    finished: int = 0
    answers: Counter[str] = field(default_factory=Counter)
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def accepted(self) -> int:
        return self.answers["accepted"]

    def __str__(self) -> str:
        return f"sent {self.sent}, queries finished {self.finished}, answers {dict(self.answers)}"


def _outcome(cls: type, raw: bytes) -> str:
    """A query's answer as an outcome of :class:`Tally`."""
    try:
        if cls is Goal:
            gr = decode(GoalReply, raw)
            return "accepted" if gr.accepted else f"rejected: {gr.reason[:40]}"
        if cls is TaskRequest:
            tr = decode(TaskReply, raw)
            return "accepted" if tr.ok else f"rejected: {tr.reason[:40]}"
        if cls is BidRequest:
            decode(BidReply, raw)
            return "accepted"
    except Exception:
        return "undecodable answer"
    return "answered"


def blast(
    f: Fleet,
    key: str,
    payloads: list[bytes],
    query: type | None = None,
    counted: Callable[[], int] | None = None,
    chunk: int = 100,
) -> Tally:
    """Send every payload, as queries of message class ``query`` if given (each answer or its
    absence tallied), else as puts; return the tally once every query has finished.

    The payloads go out in chunks. With ``counted`` (the receiver's reject count so far), each
    chunk waits until the receiver has caught up, so the test measures rejection, not how much
    a slow CI machine's transport queues hold (a flooded link is closed by Zenoh after 5 s of
    back-pressure, and the messages in flight are lost with it)."""
    tally = Tally()
    start = counted() if counted else 0
    done = threading.Condition(tally.lock)

    def send_query(p: bytes, cls: type) -> None:
        got: list[str] = []

        def on_reply(r: Any) -> None:
            out = "error" if r.ok is None else _outcome(cls, r.ok.payload.to_bytes())
            with tally.lock:
                got.append(out)

        def on_done() -> None:
            with done:
                tally.answers.update(got or ["no answer"])
                tally.finished += 1
                done.notify_all()

        f.session.get(
            key, payload=p, timeout=2.0, handler=zenoh.handlers.Callback(on_reply, on_done)
        )

    for i in range(0, len(payloads), chunk):
        for p in payloads[i : i + chunk]:
            if query is not None:
                send_query(p, query)
            else:
                f.put(key, p)
            tally.sent += 1
        sent = tally.sent
        if counted is not None:
            # Best effort: a receiver still behind after 10 s gets the next chunk all the same
            # (the test's own accounting then says what it counted).
            def caught_up(sent: int = sent, counted: Callable[[], int] = counted) -> bool:
                return counted() - start >= sent - tally.accepted

            poll_until(caught_up, 10.0, poll_s=0.02)
        else:
            time.sleep(0.02)  # pacing the fuzzer: this receiver's count cannot be seen here
    if query is not None:
        with done:
            assert done.wait_for(lambda: tally.finished == tally.sent, 30.0), str(tally)
    return tally


def assert_counted(
    what: str, counted: Callable[[], int], start: int, expected: int, tally: Tally
) -> None:
    """The receiver's reject count rises by exactly ``expected`` (each payload it did not
    accept): waited for, then checked for more."""
    wait_until(
        lambda: counted() - start >= expected,
        30,
        f"{what} to count {expected} rejects ({tally})",
        poll_s=0.2,
        show=lambda: f"{what} counted {counted() - start} of {expected} ({tally})",
    )
    assert counted() - start == expected, (
        f"{what} counted {counted() - start} rejects, not {expected} ({tally})"
    )


TARGETS = [
    # (name, key builder, message class, is a queryable)
    ("sim cmd", lambda k: k.sim_cmd("d1"), Command, False),
    ("sim snapshot", lambda k: k.sim_snapshot, SnapshotRequest, True),
    ("agent driver state", lambda k: k.sim_joint_state("d1"), JointState, False),
    ("agent scan", lambda k: k.sim_scan("d1"), Scan, False),
    ("peer plan", lambda k: k.robot_plan("d7"), Plan, False),
    ("peer state", lambda k: k.robot_state("d7"), RobotState, False),
    ("detections", lambda k: k.robot_detections("d7"), ObjectDetection, False),
    ("clock", lambda k: k.sim_clock, Clock, False),
    ("agent goal", lambda k: k.robot_goal("d1"), Goal, True),
    ("agent bid", lambda k: k.robot_bid("d1"), BidRequest, True),
    ("tasks", lambda k: k.coordinator_tasks, TaskRequest, True),
]


@pytest.mark.parametrize(
    ("name", "key_of", "cls", "is_query"), TARGETS, ids=[t[0] for t in TARGETS]
)
def test_malformed_payloads_are_rejected_and_change_nothing(fleet, name, key_of, cls, is_query):
    f = fleet
    before = agent_state(f)
    coord_before = coordinator_rejected(f)
    tasks_before = f.query(f.keys.coordinator_tasks, TaskRequest(op="list"), TaskReply)
    payloads = draw_payloads(malformed_payloads(cls), N)
    assert len(payloads) >= N
    to_agent = name.startswith(("agent", "peer"))
    to_coordinator = name in ("peer plan", "peer state", "detections", "clock", "tasks")
    counted = (lambda: agent_state(f).rejected) if to_agent else None
    if counted is None and to_coordinator:
        counted = lambda: coordinator_rejected(f)  # noqa: E731
    tally = blast(f, key_of(f.keys), payloads, query=cls if is_query else None, counted=counted)
    assert tally.sent == len(payloads)
    # Malformed input is never accepted; each query got an answer or its absence was tallied.
    assert tally.accepted == 0, str(tally)
    if is_query:
        assert sum(tally.answers.values()) >= tally.sent, str(tally)
    # Every process is alive, and the agent is where it was, idle, not in fault.
    for proc in f.procs.values():
        assert proc.alive(), f"{proc.name} died:\n{proc.output()[-2000:]}"
    # Flooding the driver's own topic can hold real states back past the watchdog for a moment:
    # the agent must be back to idle, where it was, without having moved.
    _, after = f.wait_for(
        f.keys.robot_state("d1"), lambda m: m.mode == "idle", 10, after=time.monotonic()
    )
    assert after.mode == "idle" and after.goal_id == before.goal_id
    np.testing.assert_allclose(after.q[:3], before.q[:3], atol=1e-3)
    # Each payload not accepted is one reject, rate-limited queries included.
    expected = tally.sent - tally.accepted
    if to_agent:
        assert_counted(
            "the agent", lambda: agent_state(f).rejected, before.rejected, expected, tally
        )
    if to_coordinator:
        assert_counted(
            "the coordinator", lambda: coordinator_rejected(f), coord_before, expected, tally
        )
    tasks_after = f.query(f.keys.coordinator_tasks, TaskRequest(op="list"), TaskReply)
    assert [t.task_id for t in tasks_after.tasks] == [t.task_id for t in tasks_before.tasks]


def test_stale_and_future_stamps_are_rejected(fleet):
    f = fleet
    now = agent_state(f).stamp
    before = agent_state(f).rejected
    goals = draw_payloads(stamped_payloads(Goal, now, max_age_s=6.0, max_future_s=3.5), 200)
    plans = draw_payloads(stamped_payloads(Plan, now, max_age_s=10.0, max_future_s=1.5), 200)
    counted = lambda: agent_state(f).rejected  # noqa: E731
    g = blast(f, f.keys.robot_goal("d1"), goals, query=Goal, counted=counted)
    p = blast(f, f.keys.robot_plan("d7"), plans, counted=counted)
    assert g.accepted == 0, str(g)
    assert_counted("the agent", counted, before, g.sent + p.sent, g)
    assert agent_state(f).mode == "idle"
    assert f.procs["agent-d1"].alive()


def test_nothing_valid_was_lost(fleet):
    """After all of it, a valid goal still works."""
    f = fleet
    from common.messages import GoalReply

    # The blasts above filled the goal queryable's rate limit (a one-second window): a valid
    # goal goes through once the window has passed.
    replies: list[GoalReply] = []

    def answered() -> bool:
        s = agent_state(f)
        reply = f.query(
            f.keys.robot_goal("d1"),
            Goal(
                goal_id="after",
                kind="base",
                base_pose=np.array([s.q[0] + 0.2, s.q[1], 0.0]),
                stamp=s.stamp,
            ),
            GoalReply,
        )
        assert isinstance(reply, GoalReply)
        replies.append(reply)
        return reply.accepted or "rate-limited" not in reply.reason

    poll_until(answered, 10.0, poll_s=0.5)
    reply = replies[-1]
    assert reply.accepted, reply
    f.wait_for(f.keys.robot_state("d1"), lambda m: m.goal_id == "after" and m.goal_reached, 60)
