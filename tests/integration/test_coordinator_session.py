"""The coordinator heals a split Zenoh session: a robot whose states reach it while its liveliness
stays withdrawn (and asking for its token finds nothing) has a session with the coordinator that
carries its data but not the coordinator's goals (eclipse-zenoh/zenoh#2806). The coordinator then
reopens its own session. A real coordinator process on a loopback router, multicast off; a
second Zenoh session stands for the robot."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zenoh

from common.messages import RobotState, TaskReply, TaskRequest, encode
from lab.loopback import Fleet
from tests.until import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _log(path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def _wait_log(path, text: str, timeout_s: float, after: int = 0) -> int:
    """The position of ``text`` in the log after ``after`` characters, waiting for it."""
    return (
        wait_until(
            lambda: _log(path).find(text, after) + 1,
            timeout_s,
            repr(text),
            poll_s=0.05,
            show=lambda: f"{path}:\n{_log(path)[-3000:]}",
        )
        - 1
    )


def test_a_robot_heard_with_its_liveliness_withdrawn_makes_the_coordinator_reopen_its_session(
    tmp_path,
):
    with Fleet(tmp_path, observe=()) as f:
        coord = f.start("coord", "coordinator", "--db", str(tmp_path / "tasks.db"))
        log = tmp_path / "coord.log"
        f.wait_alive({f.keys.coordinator_alive}, 60)
        robot = zenoh.open(f.client.to_config())
        seen: list[tuple[float, bool]] = []
        watch = robot.liveliness().declare_subscriber(
            f.keys.coordinator_alive,
            lambda s: seen.append((time.monotonic(), s.kind == zenoh.SampleKind.PUT)),
        )
        pub = robot.declare_publisher(f.keys.robot_state("d1"))
        stop = threading.Event()

        def publish() -> None:
            while not stop.wait(0.02):
                pub.put(
                    encode(
                        RobotState(
                            robot_id="d1",
                            variant="arm",
                            mode="holding",
                            q=np.zeros(9),
                            dq=np.zeros(9),
                            base_twist=np.zeros(3),
                            stamp=time.time(),
                        )
                    )
                )

        try:
            token = robot.liveliness().declare_token(f.keys.robot_alive("d1"))
            _wait_log(log, "robot d1 joined", 10)
            token.undeclare()
            at = _wait_log(log, "robot d1 lost", 10)
            # The robot goes on publishing: its states arrive, its token does not.
            t_pub = time.monotonic()
            threading.Thread(target=publish, daemon=True).start()
            _wait_log(log, "robot d1 publishes again with its liveliness withdrawn", 5, after=at)
            reopened = _wait_log(log, "Reopening this coordinator's session", 15, after=at)
            t_reopen = time.monotonic()
            assert t_reopen - t_pub >= 4.5, "reopened before the split was established"
            # Its token went and came back: a new session, seen by every peer.
            wait_until(
                lambda: (
                    any(not up for t, up in seen if t >= t_pub)
                    and any(up for t, up in seen if t >= t_pub)
                ),
                10,
                "the coordinator's token to go and come back",
                poll_s=0.05,
                show=lambda: seen,
            )
            # The new session serves requests and sees the robot when its token is back.
            reply = f.query(f.keys.coordinator_tasks, TaskRequest(op="list"), TaskReply)
            assert isinstance(reply, TaskReply) and reply.ok, reply
            token = robot.liveliness().declare_token(f.keys.robot_alive("d1"))
            f.wait_alive({f.keys.robot_alive("d1")}, 10)
            _wait_log(log, "robot d1 joined", 10, after=reopened)
            # Once is enough: the robot is alive, nothing more to heal.
            time.sleep(6.0)  # longer than the 5 s split threshold: shows no second reopen
            assert _log(log).count("Reopening this coordinator's session") == 1
            assert coord.alive()
        finally:
            stop.set()
            watch.undeclare()
            robot.close()
