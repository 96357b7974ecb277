"""The simulator's Zenoh interface, on real sessions over loopback with multicast off."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common.errors import ComanipError
from common.messages import Clock, Command, JointState, Scan, decode, encode
from common.zenoh_config import ZenohSettings, loopback_pair
from sim.node import NodeStats, SimNode
from sim.world import SimWorld
from sim.world_config import ArenaConfig, BoxConfig, LidarConfig, Pose2D, RobotConfig, WorldConfig
from tests.until import wait_until

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]


def small_world() -> WorldConfig:
    return WorldConfig(
        name="net",
        robots=[
            RobotConfig(id="d1", start=Pose2D(x=-1.0), lidar=LidarConfig(columns=90)),
            RobotConfig(
                id="d3",
                variant="sensors",
                start=Pose2D(x=1.0, y=1.0),
                lidar=LidarConfig(columns=90),
            ),
        ],
        boxes=[BoxConfig(name="box", size=(0.5, 0.35, 0.25), mass_kg=1.2)],
        arena=ArenaConfig(size_m=(5.0, 5.0)),
    )


class RunningNode:
    def __init__(self, node: SimNode, thread: threading.Thread, stop: threading.Event) -> None:
        self.node, self.thread, self.stop = node, thread, stop
        self.stats: NodeStats | None = None


@pytest.fixture
def sim() -> Iterator[tuple[RunningNode, ZenohSettings]]:
    listen, connect = loopback_pair()
    world = SimWorld(small_world())
    stop = threading.Event()
    with zenoh.open(listen.to_config()) as session:
        node = SimNode(world, session, listen.keys, rate=2.0)
        running = RunningNode(node, threading.Thread(target=lambda: None), stop)

        def loop() -> None:
            running.stats = node.run(stop)

        running.thread = threading.Thread(target=loop, daemon=True)
        running.thread.start()
        try:
            yield running, connect
        finally:
            stop.set()
            running.thread.join(10)
            node.close()
    assert not running.thread.is_alive()


def test_a_command_round_trips_into_motion(sim: tuple[RunningNode, ZenohSettings]) -> None:
    running, settings = sim
    keys = settings.keys
    latest: dict[str, JointState] = {}
    got: dict[str, int] = {"scan": 0, "clock": 0}
    with zenoh.open(settings.to_config()) as session:
        session.declare_subscriber(
            keys.sim_joint_state("d3"),
            lambda s: latest.__setitem__("d3", decode(JointState, s.payload.to_bytes())),
        )
        session.declare_subscriber(
            keys.sim_scan("d3"),
            lambda s: got.__setitem__(
                "scan", got["scan"] + (decode(Scan, s.payload.to_bytes()).points.shape[0] > 0)
            ),
        )
        session.declare_subscriber(
            keys.sim_clock,
            lambda s: got.__setitem__(
                "clock", got["clock"] + (decode(Clock, s.payload.to_bytes()).stamp >= 0)
            ),
        )
        pub = session.declare_publisher(keys.sim_cmd("d3"))
        wait_until(lambda: "d3" in latest, 15, "d3's joint_state")
        x0 = latest["d3"].q[0]

        def moving() -> bool:
            pub.put(encode(Command(robot_id="d3", base_twist=np.array([0.6, 0.0, 0.0]))))
            return latest["d3"].base_twist[0] > 0.5

        wait_until(moving, 15, "d3 moving at 0.5 m/s")
        assert latest["d3"].q[0] > x0
        wait_until(lambda: got["scan"] > 0 and got["clock"] > 0, 15, "scan and clock")
        # No more commands: the 0.25 s timeout stops the base.
        wait_until(lambda: abs(latest["d3"].base_twist[0]) < 0.01, 15, "the timeout to stop d3")
    assert running.node.stats.commands > 0


def test_malformed_commands_are_counted_and_dropped(sim: tuple[RunningNode, ZenohSettings]) -> None:
    running, settings = sim
    keys = settings.keys
    stamps: list[float] = []
    with zenoh.open(settings.to_config()) as session:
        session.declare_subscriber(
            keys.sim_joint_state("d1"),
            lambda s: stamps.append(decode(JointState, s.payload.to_bytes()).stamp),
        )
        pub = session.declare_publisher(keys.sim_cmd("d1"))
        wait_until(lambda: len(stamps) > 0, 15, "d1's joint_state")
        bad = [
            b"\xc1 not msgpack",
            encode(Command(robot_id="d3", base_twist=np.zeros(3))),  # another robot's command
            encode(Command(robot_id="d1", base_twist=np.zeros(2))),  # wrong twist size
            encode(
                Command(
                    robot_id="d1", base_twist=np.zeros(3), arm_mode="position", arm=np.full(6, 9.0)
                )
            ),  # outside the joint limits
        ]
        for payload in bad:
            pub.put(payload)
        session.put(
            keys.sim_cmd("nobody"), encode(Command(robot_id="nobody", base_twist=np.zeros(3)))
        )
        wait_until(lambda: running.node.rejects.total >= 5, 15, "5 rejects")
        reasons = running.node.rejects.by_reason()
        assert reasons.get("not_msgpack") == 1
        assert reasons.get("does_not_fit") == 3
        assert reasons.get("unknown_robot") == 1
        n = len(stamps)
        wait_until(lambda: len(stamps) > n + 10, 15, "joint states after the rejects")
    assert running.thread.is_alive()
    assert running.node.stats.commands == 0


def test_cli_runs_the_world_renders_a_snapshot_and_stops_on_sigint(tmp_path: Path) -> None:
    from sim.cli import snapshot

    listen, connect = loopback_pair()
    world_file = tmp_path / "net.yaml"
    world_file.write_text(small_world().to_yaml())
    env = dict(os.environ, MUJOCO_GL="osmesa", PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "comanip",
            "sim",
            "--world",
            str(world_file),
            "--rate",
            "1.0",
            *listen.to_args(),
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        out = tmp_path / "frame.png"
        try:
            code = snapshot(str(out), connect, timeout_s=30.0)
        except ComanipError as exc:  # no OSMesa on this machine: the reason must say so
            assert "libosmesa6" in str(exc)
        else:
            assert code == 0
            assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 1000
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
