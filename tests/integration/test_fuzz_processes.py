"""Malformed input against live processes: at least 1000 payloads on every key a process
subscribes to and every queryable it serves (random bytes, truncated msgpack, wrong types and
schemas, NaN and inf, huge arrays, oversized payloads, stale and future stamps). Each is
rejected and counted; no process crashes or changes state."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import pytest

from bench.fault_input import input_fleet
from bench.fuzz_payloads import draw_payloads, malformed_payloads, stamped_payloads
from common.messages import (
    BidRequest,
    Clock,
    Command,
    Goal,
    JointState,
    ObjectDetection,
    Plan,
    RobotState,
    Scan,
    SnapshotRequest,
    TaskReply,
    TaskRequest,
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


def blast(
    f: Fleet,
    key: str,
    payloads: list[bytes],
    query: bool = False,
    counted: Callable[[], int] | None = None,
    chunk: int = 100,
) -> None:
    """Send every payload; queries go out without waiting (answers, if any, are ignored).

    The payloads go out in chunks. With ``counted`` (the receiver's reject count so far), each
    chunk waits until the receiver has caught up, so the test measures rejection, not how much
    a slow CI machine's transport queues hold (a flooded link is closed by Zenoh after 5 s of
    back-pressure, and the messages in flight are lost with it)."""
    pending = threading.Semaphore(64)
    start = counted() if counted else 0
    for i in range(0, len(payloads), chunk):
        for p in payloads[i : i + chunk]:
            if query:
                pending.acquire()
                f.session.get(key, payload=p, timeout=2.0, handler=lambda _r: None)
                pending.release()
            else:
                f.put(key, p)
        sent = min(i + chunk, len(payloads))
        if counted is not None:
            # Best effort: a receiver still behind after 10 s gets the next chunk all the same
            # (the test's own assertions then say what it counted).
            poll_until(lambda sent=sent: counted() - start >= 0.9 * sent, 10.0, poll_s=0.02)
        else:
            time.sleep(0.02)  # pacing the fuzzer: this receiver's count cannot be seen here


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
    t0 = time.monotonic()
    counted = (lambda: agent_state(f).rejected) if name.startswith(("agent", "peer")) else None
    blast(f, key_of(f.keys), payloads, query=is_query, counted=counted)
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
    if name.startswith(("agent", "peer")):
        # The agent counted them (queries may also be rate-limited: counted too).
        f.wait_for(
            f.keys.robot_state("d1"),
            lambda m: m.rejected >= before.rejected + 0.9 * N,
            30,
            after=t0,
        )
    if name in ("peer plan", "peer state", "detections", "clock", "tasks"):
        wait_until(
            lambda: coordinator_rejected(f) >= coord_before + 0.9 * N,
            30,
            f"the coordinator to count 90 % of {N} rejects",
            poll_s=0.5,
            show=lambda: f"coordinator counted {coordinator_rejected(f) - coord_before} of {N}",
        )
    tasks_after = f.query(f.keys.coordinator_tasks, TaskRequest(op="list"), TaskReply)
    assert [t.task_id for t in tasks_after.tasks] == [t.task_id for t in tasks_before.tasks]


def test_stale_and_future_stamps_are_rejected(fleet):
    f = fleet
    now = agent_state(f).stamp
    before = agent_state(f).rejected
    goals = draw_payloads(stamped_payloads(Goal, now, max_age_s=6.0, max_future_s=3.5), 200)
    plans = draw_payloads(stamped_payloads(Plan, now, max_age_s=10.0, max_future_s=1.5), 200)
    blast(f, f.keys.robot_goal("d1"), goals, query=True)
    blast(f, f.keys.robot_plan("d7"), plans)
    _, st_ = f.wait_for(f.keys.robot_state("d1"), lambda m: m.rejected >= before + 380, 30)
    assert st_.mode == "idle"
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
