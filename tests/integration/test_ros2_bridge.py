"""``comanip ros2-bridge`` in front of a running fleet (simulator, three agents, coordinator as
processes over Zenoh on loopback), read by an independent rmw_zenoh implementation
(zenoh-ros2-sdk) as a ROS 2 peer: it discovers the bridge's node and topics in the liveliness
graph, subscribes and decodes the messages with its own types and type hashes, and publishes
goal poses, of which the malformed ones are dropped and a good one becomes a carry the
coordinator lists. The raw samples are checked too: CDR against rosbags, the attachment's
sequence numbers and GID against the publisher's token."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from comanip.ros2_bridge_core import (
    CLOCK,
    JOINT_STATE,
    LOG,
    MARKER_ARRAY,
    ODOMETRY,
    PATH,
    POINT_CLOUD2,
    POSE_STAMPED,
    TF_MESSAGE,
)
from comanip.ros2_wire import Attachment, TypeStore, gid_of
from common.messages import TaskOp, TaskReply, TaskRequest
from lab.loopback import Fleet
from lab.ros2_peer import Ros2Peer, write_definitions
from sim.world_config import BoxConfig, BoxPose, Pose2D, RobotConfig, WorldConfig
from tests.until import poll_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROBOTS = ("d1", "d2", "d3")
NODE = "comanip_ros2_bridge"
TYPES = [
    JOINT_STATE,
    ODOMETRY,
    PATH,
    TF_MESSAGE,
    POINT_CLOUD2,
    MARKER_ARRAY,
    LOG,
    POSE_STAMPED,
    CLOCK,
]


def world() -> WorldConfig:
    return WorldConfig(
        name="ros2",
        robots=[
            RobotConfig(id="d1", variant="arm", start=Pose2D(x=-1.0, y=-0.8, yaw=0.0)),
            RobotConfig(id="d2", variant="arm", start=Pose2D(x=-1.0, y=0.8, yaw=0.0)),
            RobotConfig(id="d3", variant="sensors", start=Pose2D(x=-0.5, y=0.0, yaw=0.0)),
        ],
        boxes=[
            BoxConfig(name="box1", size=(0.5, 0.35, 0.25), mass_kg=1.2, pose=BoxPose(x=1.0, y=0.0))
        ],
    )


def yaw_quat(peer: Ros2Peer, yaw: float) -> object:
    Q = peer.message_class("geometry_msgs/msg/Quaternion")
    return Q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def goal(peer: Ros2Peer, x: float, y: float, yaw: float, frame: str = "map") -> dict:
    """The fields of a PoseStamped, in the SDK's own classes."""
    c = peer.message_class
    return {
        "header": c("std_msgs/msg/Header")(
            stamp=c("builtin_interfaces/msg/Time")(sec=0, nanosec=0), frame_id=frame
        ),
        "pose": c("geometry_msgs/msg/Pose")(
            position=c("geometry_msgs/msg/Point")(x=x, y=y, z=0.0), orientation=yaw_quat(peer, yaw)
        ),
    }


@pytest.mark.timeout(240)
def test_ros2_peer_sees_the_fleet_and_starts_a_carry(tmp_path):
    wf = tmp_path / "world.yaml"
    wf.write_text(world().to_yaml())
    types = TypeStore()
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    msgs = write_definitions(types, TYPES, tmp_path / "msgs")
    with Fleet(tmp_path, observe=("robot/*/state",)) as f:
        f.start_sim(wf)
        for rid in ROBOTS:
            f.start_agent(rid)
        f.start("coordinator", "coordinator", "--db", str(tmp_path / "tasks.db"))
        bridge = f.start("bridge", "ros2-bridge", "--scan")
        f.wait_alive(
            {f.keys.robot_alive(r) for r in ROBOTS}
            | {f.keys.sim_alive, f.keys.coordinator_alive, f.keys.ros2_bridge_alive("ros2-bridge")},
            timeout_s=90,
        )
        port = int(f.endpoint.rsplit(":", 1)[1])
        # Raw samples of one topic, as they travel: CDR payload and attachment.
        raw: list[tuple[bytes, bytes]] = []
        js_key = (
            f"0/d1/joint_states/sensor_msgs::msg::dds_::JointState_/{types.type_hash(JOINT_STATE)}"
        )
        raw_sub = f.session.declare_subscriber(
            js_key,
            lambda s: raw.append((s.payload.to_bytes(), s.attachment.to_bytes())),
        )
        peer = Ros2Peer(port, msgs)
        try:
            # The graph: the bridge's node and its publishers, with their types and QoS.
            tokens = peer.tokens()
            nodes = [t for t in tokens if t.split("/")[5] == "NN" and t.endswith(f"/{NODE}")]
            assert len(nodes) == 1, tokens
            zid = nodes[0].split("/")[2]
            assert nodes[0] == f"@ros2_lv/0/{zid}/0/0/NN/%/%/{NODE}"
            topics = peer.topics()
            expected = {
                "/tf": TF_MESSAGE,
                "/comanip/objects": MARKER_ARRAY,
                "/comanip/events": LOG,
                "/clock": CLOCK,
                "/tf_static": TF_MESSAGE,
                **{f"/{r}/joint_states": JOINT_STATE for r in ROBOTS},
                **{f"/{r}/odom": ODOMETRY for r in ROBOTS},
                **{f"/{r}/plan": PATH for r in ROBOTS},
                **{f"/{r}/tool_plan": PATH for r in ROBOTS},
                **{f"/{r}/scan": POINT_CLOUD2 for r in ROBOTS},
            }
            for topic, ros_type in expected.items():
                assert topics.get(topic) == [ros_type], (topic, topics.get(topic))
            info = peer.topic_info("/d1/joint_states")
            assert info.publisher_count == 1
            assert info.publishers[0].node_name == NODE
            assert info.publishers[0].qos == "::,10:,:,:,,"  # reliable, volatile, keep last 10
            js_token = next(t for t in tokens if "/MP/" in t and "/%d1%joint_states/" in t)
            # The hash in the token is rosbags' RIHS01 (and the SDK computed the same: its
            # subscriptions below are on keys built from its own hashes).
            assert js_token.split("/")[11] == jazzy.hash_rihs01(JOINT_STATE)

            for topic, ros_type in expected.items():
                if topic not in ("/comanip/events", "/tf_static"):
                    peer.subscribe(topic, ros_type)
            peer.subscribe("/comanip/events", LOG)
            js = peer.wait("/d1/joint_states", 20, 30)[-1][1]
            assert list(js.name)[:6] == [f"joint_{i}" for i in range(1, 7)]
            assert len(js.position) == len(js.name) == len(js.velocity)
            # /clock, the simulator's: sim time (as the joint states' stamps are, not wall time)
            # going forward.
            clock_info = peer.topic_info("/clock")
            assert clock_info.publishers[0].qos == "2::,1:,:,:,,"  # best effort, keep last 1
            t_js = js.header.stamp.sec + js.header.stamp.nanosec * 1e-9
            clocks = [m.clock.sec + m.clock.nanosec * 1e-9 for _, m in peer.wait("/clock", 5, 20)]
            assert clocks == sorted(clocks) and clocks[-1] > clocks[0], clocks
            assert abs(clocks[-1] - t_js) < 5.0, (t_js, clocks)  # both [s of sim time]
            odom = peer.wait("/d3/odom", 5, 20)[-1][1]
            assert (odom.header.frame_id, odom.child_frame_id) == ("d3/odom", "d3/base_link")
            assert odom.pose.pose.position.x == pytest.approx(-0.5, abs=0.1)
            tf_pairs = {
                (t.header.frame_id, t.child_frame_id)
                for _, m in peer.wait("/tf", 30, 20)
                for t in m.transforms
            }
            assert {
                ("map", "d1/odom"),
                ("d1/odom", "d1/base_link"),
                ("d1/base_link", "d1/tool"),
            } <= tf_pairs, tf_pairs
            # The fixed frames: /tf_static, from the publisher's cache to this late subscriber
            # (transient local, as tf2's listener subscribes).
            peer.subscribe("/tf_static", TF_MESSAGE, qos=":1:,1:,:,:,,")
            (static,) = [m for _, m in peer.wait("/tf_static", 1, 10)]
            static_pairs = {(t.header.frame_id, t.child_frame_id) for t in static.transforms}
            assert {
                ("d1/base_link", "d1/lidar_link"),
                ("d1/base_link", "d1/arm_base_link"),
                ("d3/base_link", "d3/lidar_link"),
            } <= static_pairs, static_pairs
            assert ("d3/base_link", "d3/arm_base_link") not in static_pairs  # no arm on d3
            assert peer.topic_info("/tf_static").publishers[0].qos == ":1:,1:,:,:,,"
            plan = peer.wait("/d1/plan", 1, 30)[-1][1]
            assert plan.header.frame_id == "map" and len(plan.poses) >= 2
            tool_plan = peer.wait("/d1/tool_plan", 1, 30)[-1][1]
            assert 0.2 < tool_plan.poses[0].pose.position.z < 1.2  # the tool, about half a metre up
            cloud = peer.wait("/d3/scan", 1, 30)[-1][1]
            assert cloud.header.frame_id == "d3/lidar_link" and cloud.width > 10
            assert cloud.point_step == 12 and len(cloud.data) == 12 * cloud.width

            # Raw samples: CDR that rosbags decodes to what the SDK decoded, and rmw_zenoh's
            # attachment, its sequence numbers one apart and its GID the token's.
            assert poll_until(lambda: len(raw) >= 10, 10)
            payload, att_bytes = raw[-1]
            assert payload[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation
            mine = jazzy.deserialize_cdr(payload, JOINT_STATE)
            assert list(mine.name) == list(js.name)
            atts = [Attachment.decode(a) for _, a in raw[-10:]]
            assert [a.sequence_number for a in atts] == list(
                range(atts[0].sequence_number, atts[0].sequence_number + 10)
            )
            assert len(att_bytes) == 33 and att_bytes[16] == 16
            assert atts[-1].gid == gid_of(js_token)
            assert abs(atts[-1].source_timestamp_ns - time.time_ns()) < 30e9

            # The box as the robots perceive it, and its goal-pose input in the graph.
            def box_marked() -> bool:
                return any(
                    m.ns == "objects" and abs(m.pose.position.x - 1.0) < 0.2
                    for _, arr in peer.received["/comanip/objects"]
                    for m in arr.markers
                )

            assert poll_until(box_marked, 45), "the box never on /comanip/objects"
            assert topics.get("/comanip/box1/goal_pose") == [POSE_STAMPED]
            goal_info = peer.topic_info("/comanip/box1/goal_pose")
            assert goal_info.subscriber_count == 1 and goal_info.topic_types == [POSE_STAMPED]

            # Malformed goal poses are counted, logged and dropped; the bridge goes on.
            box_goal = peer.publisher("/comanip/box1/goal_pose", POSE_STAMPED)
            box_key = (
                f"0/comanip/box1/goal_pose/geometry_msgs::msg::dds_::PoseStamped_/"
                f"{types.type_hash(POSE_STAMPED)}"
            )
            f.session.put(box_key, b"\x00\x01\x00\x00garbage")
            box_goal.publish(**goal(peer, float("nan"), 0.5, 0.0))
            peer.publisher("/comanip/nobox/goal_pose", POSE_STAMPED).publish(
                **goal(peer, 0.5, 0.5, 0.0)
            )
            box_goal.publish(**goal(peer, 0.5, 0.5, 0.0, frame="d1/base_link"))
            # Garbage on a comanip key too (one it takes whole: the states are downsampled).
            f.put(f.keys.task_events("t9"), b"\x93not msgpack")
            for reason in ("bad_cdr", "not_finite", "unknown_object", "wrong_frame"):
                assert poll_until(lambda r=reason: f"({r}, #1)" in bridge.output(), 15), reason
            assert poll_until(
                lambda: f"dropped message on {f.keys.task_events('t9')}" in bridge.output(), 15
            )
            assert bridge.alive()
            js_count = len(peer.received["/d1/joint_states"])
            assert poll_until(lambda: len(peer.received["/d1/joint_states"]) > js_count + 5, 10)

            # RViz's "2D Goal Pose", remapped: a carry of box1 to (0.5, 0.5), heading pi/2.
            box_goal.publish(**goal(peer, 0.5, 0.5, math.pi / 2))

            def carry_listed() -> bool:
                r = f.query(f.keys.coordinator_tasks, TaskRequest(op=TaskOp.LIST), TaskReply)
                return isinstance(r, TaskReply) and any(
                    t.spec.object_id == "box1"
                    and np.allclose(t.spec.goal, [0.5, 0.5, math.pi / 2], atol=1e-6)
                    for t in r.tasks
                )

            assert poll_until(carry_listed, 30), bridge.output()[-3000:]
            assert poll_until(
                lambda: any("submitted task" in m.msg for _, m in peer.received["/comanip/events"]),
                15,
            )
        finally:
            raw_sub.undeclare()
            peer.close()
        assert bridge.alive()
        bridge.stop(timeout_s=10.0)
        assert bridge.returncode == 0, bridge.output()[-2000:]


def test_bad_arguments_are_refused_naming_them():
    z = ["--no-multicast-scouting"]
    cases = [
        (["--domain-id", "300"], "--domain-id 300"),
        (["--node-name", "bad-name"], "--node-name 'bad-name'"),
        (["--robot", "d9"], "--robot 'd9'"),
        (["--state-hz", "-1"], "--state-hz -1"),
        (["--clock-hz", "nan"], "--clock-hz nan"),
        (["--object", "a/b"], "object id 'a/b'"),
    ]
    for argv, named in cases:
        p = subprocess.run(
            [sys.executable, "-m", "comanip", "ros2-bridge", *argv, *z],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 2 and named in p.stderr, (argv, p.returncode, p.stderr[-500:])
