"""The ROS 2 keys of a secure fleet through the router's ACL over TLS, as ``comanip security
init`` generates it: a ``comanip router`` process enforces the ACL, a ``comanip ros2-bridge``
process runs with the ``ros2-bridge`` identity, and zenoh-ros2-sdk, the ROS 2 peer, runs with
the ``ros2-user`` identity. The peer discovers the bridge's node and topics, gets
``/tf_static`` from the publisher's cache as a late subscriber, and decodes the joint states of
agent d1's states and ``/clock`` of the simulator's clock; its (malformed) goal
pose reaches the bridge. On the robots' domain, the simulator's ROS view and agent d1's driver
see each other's endpoints in the graph and d1's ``cmd_vel`` reaches the view, while another
agent's, the bridge's and a ROS user's publications on it, and their forged tokens, do not."""

from __future__ import annotations

import json
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh

from agents.cli import DEFAULT_FLEET_FILE
from agents.ros2_driver import GraphWatch
from agents.ros2_driver_core import Role, Ros2DriverCore, check_graph
from bench.fault_input import SecureFleet
from comanip.ros2_acl import fleet_robot_topics
from comanip.ros2_bridge import RosGraph
from comanip.ros2_bridge_core import CLOCK, JOINT_STATE, POSE_STAMPED, TF_MESSAGE
from comanip.ros2_wire import Attachment, EntityKind, Node, TypeStore
from common.messages import Clock, RobotState, encode
from common.process import comanip_command
from common.zenoh_config import free_tcp_port
from lab.ros2_peer import Ros2Peer, write_definitions
from sim.ros2_view_core import SimRobotRos2Core
from tests.until import poll_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

FLEET = "rossec"
NOTHING_WAIT_S = 1.0  # a bounded wait for the absence of a message


def security_init(out: Path, endpoint: str) -> dict[str, Path]:
    """``comanip security init`` (TLS, robots d1..d4, the packaged fleet's ROS 2 topics)."""
    argv = comanip_command(
        "security",
        "init",
        "--out",
        str(out),
        "--fleet-name",
        FLEET,
        "--router-listen",
        endpoint,
        "--router-connect",
        endpoint,
        "--json",
    )
    proc = subprocess.run(argv, capture_output=True, text=True, check=False, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return {n: Path(p) for n, p in json.loads(proc.stdout)["configs"].items()}


def d1_state(stamp: float) -> RobotState:
    q = np.zeros(9)
    q[:3] = (0.5, -0.25, 0.1)
    return RobotState(
        robot_id="d1",
        variant="arm",
        mode="idle",
        q=q,
        dq=np.zeros(9),
        base_twist=np.zeros(3),
        stamp=stamp,
    )


class Samples:
    """What a subscriber got (payload, the GID in rmw_zenoh's attachment or b"")."""

    def __init__(self) -> None:
        self.items: list[tuple[bytes, bytes]] = []
        self.cond = threading.Condition()

    def on_sample(self, sample: zenoh.Sample) -> None:
        att = sample.attachment
        gid = Attachment.decode(att.to_bytes()).gid if att is not None else b""
        with self.cond:
            self.items.append((sample.payload.to_bytes(), gid))
            self.cond.notify_all()

    def gids(self) -> set[bytes]:
        with self.cond:
            return {g for _, g in self.items}

    def forged(self) -> list[bytes]:
        with self.cond:
            return [p for p, _ in self.items if p.startswith(b"forged")]


@pytest.mark.timeout(180)
def test_ros2_keys_through_the_acl_over_tls(tmp_path: Path) -> None:
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    configs = security_init(tmp_path / "secure", endpoint)
    types = TypeStore()
    msgs = write_definitions(
        types, [JOINT_STATE, CLOCK, POSE_STAMPED, TF_MESSAGE], tmp_path / "msgs"
    )
    with SecureFleet(tmp_path, configs, FLEET, observe=()) as f:
        k = f.keys
        bridge = f.start("ros2-bridge", "ros2-bridge")
        f.wait_alive({k.ros2_bridge_alive("ros2-bridge")}, 60)
        d1, d2, sim = f.open("agent-d1"), f.open("agent-d2"), f.open("sim")
        port = int(endpoint.rsplit(":", 1)[1])
        peer = Ros2Peer(port, msgs, config_file=configs["ros2-user"], endpoint=endpoint)
        graphs: list[RosGraph] = []
        try:
            # --- the bridge's domain, seen by a ROS user -----------------------------------
            tokens = peer.tokens()
            assert any(t.endswith("/NN/%/%/comanip_ros2_bridge") for t in tokens), tokens
            assert poll_until(lambda: peer.topics().get("/clock") == [CLOCK], 10)
            assert peer.topics().get("/d1/joint_states") == [JOINT_STATE]
            peer.subscribe("/d1/joint_states", JOINT_STATE)
            peer.subscribe("/clock", CLOCK)
            # /tf_static, published once when the bridge started, from its publisher's cache
            # (the subscription is transient local, as tf2's listener's is).
            peer.subscribe("/tf_static", TF_MESSAGE, qos=":1:,1:,:,:,,")
            (static,) = [m for _, m in peer.wait("/tf_static", 1, 10)]
            assert ("d1/base_link", "d1/arm_base_link") in {
                (t.header.frame_id, t.child_frame_id) for t in static.transforms
            }
            # agent d1's states and the simulator's clock, each with its own identity.
            stamp = 40.0

            def feed() -> bool:
                nonlocal stamp
                stamp += 0.01
                d1.put(k.robot_state("d1"), encode(d1_state(stamp)))
                sim.put(k.sim_clock, encode(Clock(stamp=stamp)))
                return bool(peer.received["/d1/joint_states"]) and bool(peer.received["/clock"])

            assert poll_until(feed, 30), bridge.output()[-2000:]
            js = peer.received["/d1/joint_states"][-1][1]
            assert list(js.name)[:6] == [f"joint_{i}" for i in range(1, 7)]
            clock = peer.received["/clock"][-1][1].clock
            assert 40.0 < clock.sec + clock.nanosec * 1e-9 <= stamp + 1e-6
            # A malformed sim clock is counted, logged and dropped; the bridge goes on.
            dropped = f"dropped message on {k.sim_clock}"
            assert poll_until(
                lambda: sim.put(k.sim_clock, b"\x93not msgpack") or dropped in bridge.output(), 15
            ), bridge.output()[-2000:]
            n_clock = len(peer.received["/clock"])
            assert poll_until(lambda: feed() and len(peer.received["/clock"]) > n_clock, 15)
            # A ROS user's goal pose reaches the bridge (in a frame it refuses, so it is counted
            # and no carry is asked of a coordinator that this test does not run).
            goal = peer.publisher("/comanip/box1/goal_pose", POSE_STAMPED)
            c = peer.message_class

            def send_goal() -> bool:
                goal.publish(
                    header=c("std_msgs/msg/Header")(
                        stamp=c("builtin_interfaces/msg/Time")(sec=0, nanosec=0),
                        frame_id="d1/base_link",
                    ),
                    pose=c("geometry_msgs/msg/Pose")(
                        position=c("geometry_msgs/msg/Point")(x=0.5, y=0.5, z=0.0),
                        orientation=c("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                )
                return "(wrong_frame, #1)" in bridge.output()

            assert poll_until(send_goal, 15), bridge.output()[-2000:]

            # --- the robots' domain: the simulator's ROS view and d1's ROS driver ----------
            topics = {t.robot_id: t for t in fleet_robot_topics(DEFAULT_FLEET_FILE, ["d1"])}
            t1 = topics["d1"]
            view = RosGraph(sim, types, Node(0, str(sim.info.zid()), 0, "sim_driver", t1.namespace))
            graphs.append(view)
            cmd_vel = Samples()
            sub = None
            for spec in SimRobotRos2Core(t1, types).endpoints():
                ep = view.declare(spec)
                if spec.kind is EntityKind.SUBSCRIPTION and spec.topic == "/d1/cmd_vel":
                    cmd_key = ep.keyexpr
                    sub = sim.declare_subscriber(ep.keyexpr, cmd_vel.on_sample)
            assert sub is not None
            # A forged subscription token of d1's cmd_vel, by agent d2: nobody sees it.
            forged_node = Node(0, str(d2.info.zid()), 0, "comanip_agent", t1.namespace)
            forged = RosGraph(d2, types, forged_node)
            graphs.append(forged)
            core = Ros2DriverCore(t1, types)
            for dt in t1.topics:
                if not dt.is_input:
                    forged.declare(dt.spec)
            # d1's driver reads the graph as at its start: the view's topics are all there.
            watch = GraphWatch(d1, 0)
            try:
                assert poll_until(
                    lambda: check_graph(t1, watch.entities(), types, str(d1.info.zid())) == [], 15
                ), [str(m) for m in check_graph(t1, watch.entities(), types, str(d1.info.zid()))]
                d2_zid = str(d2.info.zid())
                assert not [e for e in watch.entities() if e.zid == d2_zid]
            finally:
                watch.close()
            driver = RosGraph(
                d1, types, Node(0, str(d1.info.zid()), 0, "comanip_agent", t1.namespace)
            )
            graphs.append(driver)
            for dt in t1.topics:
                driver.declare(dt.spec)

            d1_gid = driver.publishers["/d1/cmd_vel"].endpoint.gid
            forged_gid = forged.publishers["/d1/cmd_vel"].endpoint.gid

            def d1_commands() -> bool:
                for out in core.stop(stamp):
                    driver.publish(out)
                return d1_gid in cmd_vel.gids()

            assert poll_until(d1_commands, 15)
            # Another agent, the bridge and a ROS user command d1's base: never delivered.
            ros_bridge = f.open("ros2-bridge")
            try:
                for _ in range(20):
                    for session in (d2, ros_bridge, peer.sdk.session):
                        session.put(cmd_key, b"forged cmd_vel")
                    for out in core.stop(stamp):
                        if out.topic == "/d1/cmd_vel":
                            forged.publish(out)  # CDR, on d2's declared publisher
                with cmd_vel.cond:
                    cmd_vel.items.clear()
                assert poll_until(d1_commands, 15)  # d1's still arrive, after the forged ones
                with cmd_vel.cond:
                    cmd_vel.cond.wait_for(lambda: False, timeout=NOTHING_WAIT_S)
                assert cmd_vel.forged() == []
                assert cmd_vel.gids() == {d1_gid} and forged_gid != d1_gid
            finally:
                ros_bridge.close()
            assert Role.CMD_VEL in {dt.role for dt in t1.topics}
            assert bridge.alive()
        finally:
            for g in graphs:
                g.close()
            peer.close()
            for s in (d1, d2, sim):
                s.close()
        bridge.stop(timeout_s=10.0)
        assert bridge.returncode == 0, bridge.output()[-2000:]


def test_security_init_refuses_bad_ros2_settings_naming_them(tmp_path: Path) -> None:
    bad_fleet = tmp_path / "fleet.yaml"
    bad_fleet.write_text("agent:\n  ros2: {cmd_vel: 'no good'}\nrobots:\n  d1: {}\n")
    cases = [
        (["--ros2-domain", "300"], "domain 300"),
        (["--fleet", str(tmp_path / "missing.yaml")], "missing.yaml"),
        (["--fleet", str(bad_fleet), "--robots", "d1"], "'no good'"),
    ]
    for extra, named in cases:
        out = tmp_path / "out"
        argv = comanip_command("security", "init", "--out", str(out), *extra)
        p = subprocess.run(argv, capture_output=True, text=True, check=False, timeout=60)
        assert p.returncode == 2 and named in p.stderr, (extra, p.returncode, p.stderr[-500:])
        assert not out.exists()  # refused before anything is written
