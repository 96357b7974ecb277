"""The coordinator's goal sender: a send that blocks (a query on a dead link) holds up only
that robot's goals, and a goal still waiting is replaced by a newer one."""

from __future__ import annotations

import threading
import time

from coordinator.goal_sender import GoalSender
from tests.until import poll_until


def test_a_blocked_robot_does_not_hold_up_its_partners_and_only_its_newest_goal_waits() -> None:
    release = threading.Event()
    blocked = threading.Event()
    sent: list[tuple[str, bytes, float]] = []
    lock = threading.Lock()

    def send(key: str, payload: bytes, handler: object) -> None:
        if key == "d1" and payload == b"first":
            blocked.set()
            release.wait(10.0)  # d1's link is down: this send waits for the lease
        with lock:
            sent.append((key, payload, time.monotonic()))

    g = GoalSender(send)
    try:
        g.send("d1", "d1", b"first", None)
        assert blocked.wait(5.0), "d1's first send never started"
        for i in range(3):  # goals for d1 pile up while it is blocked
            g.send("d1", "d1", f"later-{i}".encode(), None)
        t0 = time.monotonic()
        g.send("d2", "d2", b"hold", None)
        poll_until(lambda: any(k == "d2" for k, _, _ in sent), 5.0)
        with lock:
            d2 = [t for k, _, t in sent if k == "d2"]
        assert d2 and d2[0] - t0 < 1.0, "the partner's hold waited for the blocked robot"
        release.set()
        poll_until(lambda: sum(1 for k, _, _ in sent if k == "d1") >= 2, 5.0)
        time.sleep(0.1)  # not a wait for anything: time for a wrongly kept goal to go out too
        with lock:
            d1 = [p for k, p, _ in sent if k == "d1"]
        assert d1 == [b"first", b"later-2"], d1
    finally:
        release.set()
        g.stop()
    g.send("d3", "d3", b"after stop", None)
    assert all(k != "d3" for k, _, _ in sent)
