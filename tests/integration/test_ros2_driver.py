"""``comanip agent --driver ros2`` as a real process on a loopback router, driving a ROS 2 robot
stand-in built on zenoh-ros2-sdk (an independent rmw_zenoh implementation: its keys, tokens,
type hashes and CDR are its own): to a base goal, checked on the stand-in's exact pose; the
watchdog when the stand-in goes quiet; the refusal to start without the robot's topics. The raw
commands are checked too: CDR against rosbags, the attachment's GID against the agent's
publisher token in the graph."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from agents.ros2_driver_core import TWIST
from comanip.ros2_wire import Attachment, TypeStore, gid_of
from common.messages import Goal, GoalReply, RobotState
from lab.loopback import Fleet
from lab.ros2_peer import Ros2Peer, write_definitions
from lab.ros2_robot import GRIPPER_JOINT as GRIPPER
from lab.ros2_robot import STAND_IN_TYPES, Ros2RobotStandIn
from tests.until import poll_until, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

FLEET_YAML = """\
fleet: test
agent:
  mpc_rate_hz: 50
  driver_timeout_s: 0.2
  ros2: {startup_timeout_s: 3, scan_interface: none}  # the stand-in has no lidar
robots:
  d1: {model: dingo_gen3lite, mount: {xyz: [0.16, 0.0, 0.20], rpy: [0.0, 0.0, 0.0]}}
  d2: {model: dingo_gen3lite, mount: {xyz: [0.16, 0.0, 0.20], rpy: [0.0, 0.0, 0.0]}}
"""


def agent_args(fleet_file) -> list[str]:
    return ["--fleet", str(fleet_file), "--driver", "ros2", "--map", "none"]


def state(f: Fleet) -> RobotState:
    m = f.latest(f.keys.robot_state("d1"))
    assert isinstance(m, RobotState)
    return m


@pytest.mark.timeout(120)
def test_agent_drives_a_ros2_robot_to_a_goal_and_faults_when_it_goes_quiet(tmp_path):
    fleet_file = tmp_path / "fleet.yaml"
    fleet_file.write_text(FLEET_YAML)
    types = TypeStore()
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    msgs = write_definitions(types, STAND_IN_TYPES, tmp_path / "msgs")
    with Fleet(tmp_path, observe=("robot/d1/state",)) as f:
        port = int(f.endpoint.rsplit(":", 1)[1])
        peer = Ros2Peer(port, msgs)
        robot = Ros2RobotStandIn(peer, "/d1", pose=(0.0, 0.0, 0.0))
        raw: list[tuple[bytes, bytes]] = []
        key = f"0/d1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{types.type_hash(TWIST)}"
        raw_sub = f.session.declare_subscriber(
            key, lambda s: raw.append((s.payload.to_bytes(), s.attachment.to_bytes()))
        )
        try:
            agent = f.start_agent("d1", *agent_args(fleet_file))
            f.wait_alive({f.keys.robot_alive("d1")}, timeout_s=60)
            f.wait_for(f.keys.robot_state("d1"), lambda m: m.mode != "fault", 30)
            st = state(f)
            # The state is the stand-in's: its odometry and joints.
            assert np.allclose(st.q[:3], 0.0, atol=1e-3)
            assert np.allclose(st.q[3:], robot.truth()[1], atol=0.05)

            # The agent's node and its endpoints in the ROS graph, as the SDK sees them.
            tokens = peer.tokens()
            assert any(t.endswith("/NN/%/%d1/comanip_agent") for t in tokens), tokens
            topics = peer.topics()
            assert topics.get("/d1/cmd_vel") == [TWIST]

            goal = np.array([0.5, 0.3, 0.3])
            reply = f.query(
                f.keys.robot_goal("d1"),
                Goal(goal_id="go1", kind="base", base_pose=goal, stamp=st.stamp),
                GoalReply,
            )
            assert isinstance(reply, GoalReply) and reply.accepted, reply
            f.wait_for(
                f.keys.robot_state("d1"), lambda m: m.goal_id == "go1" and m.goal_reached, 60
            )
            pose, _ = robot.truth()
            assert np.linalg.norm(pose[:2] - goal[:2]) < 0.03, pose
            assert abs(math.remainder(pose[2] - goal[2], math.tau)) < 0.05, pose
            assert robot.commands["cmd_vel"] > 50 and robot.commands["arm"] > 50

            # The raw commands: CDR rosbags decodes, rmw_zenoh's attachment with the GID of the
            # agent's publisher token.
            assert poll_until(lambda: len(raw) >= 10, 10)
            payload, att = raw[-1]
            assert len(att) == 33 and att[16] == 16
            assert payload[:4] == b"\x00\x01\x00\x00"
            twist = jazzy.deserialize_cdr(payload, TWIST)
            assert math.isfinite(twist.linear.x) and twist.linear.z == 0.0
            atts = [Attachment.decode(a) for _, a in raw[-5:]]
            seqs = [a.sequence_number for a in atts]
            assert seqs == list(range(seqs[0], seqs[0] + 5))
            cmd_token = next(t for t in tokens if "/MP/" in t and "/%d1%cmd_vel/" in t)
            assert atts[-1].gid == gid_of(cmd_token)

            # Malformed joint states are counted, logged and dropped; the agent goes on.
            js_key = (
                f"0/d1/joint_states/sensor_msgs::msg::dds_::JointState_/"
                f"{types.type_hash('sensor_msgs/msg/JointState')}"
            )
            f.put(js_key, b"\x00\x01\x00\x00garbage")
            wait_until(
                lambda: f"dropped message on {js_key} (bad_cdr, #1)" in agent.output(),
                10,
                "the garbage's reject",
            )

            # The stand-in goes quiet: the watchdog faults the robot and stops it.
            robot.publishing.clear()
            _, faulted = f.wait_for(f.keys.robot_state("d1"), lambda m: m.mode == "fault", 10)
            assert "no fresh state" in faulted.fault_reason
            wait_until(
                lambda: np.allclose(robot.twist, 0.0) and np.allclose(robot.arm_rate, 0.0),
                5,
                "a stop command",
                show=lambda: (robot.twist, robot.arm_rate),
            )
            # It speaks again: the fault clears.
            robot.publishing.set()
            f.wait_for(f.keys.robot_state("d1"), lambda m: m.mode != "fault", 10)
            assert agent.alive()
            agent.stop(timeout_s=10.0)
            assert agent.returncode == 0, agent.output()[-2000:]
        finally:
            raw_sub.undeclare()
            robot.close()
            peer.close()


@pytest.mark.timeout(90)
def test_agent_refuses_to_start_naming_the_missing_topics(tmp_path):
    fleet_file = tmp_path / "fleet.yaml"
    fleet_file.write_text(FLEET_YAML)
    types = TypeStore()
    msgs = write_definitions(types, STAND_IN_TYPES, tmp_path / "msgs")
    with Fleet(tmp_path, observe=()) as f:
        port = int(f.endpoint.rsplit(":", 1)[1])
        peer = Ros2Peer(port, msgs)
        # d2's odometry only: its joint states and every command subscription are missing.
        odom_only = peer.publisher("/d2/odom", "nav_msgs/msg/Odometry")
        try:
            agent = f.start_agent("d2", *agent_args(fleet_file))
            wait_until(lambda: not agent.alive(), 60, "the agent to exit", show=agent.output)
            out = agent.output()
            assert agent.returncode == 2, out[-2000:]
            assert "/d2/joint_states (sensor_msgs/msg/JointState): no publisher" in out, out
            assert "/d2/cmd_vel (geometry_msgs/msg/Twist): no subscription" in out, out
            assert "/d2/odom (" not in out, out
        finally:
            del odom_only
            peer.close()


@pytest.mark.timeout(120)
def test_agent_drives_a_simulated_robot_through_the_sims_ros2_view(tmp_path):
    """`comanip sim --ros2` (MuJoCo physics, its lidar) and `comanip agent --driver ros2` on the
    packaged fleet's topics, localizing on the site map: a short base goal, checked on the
    simulator's ground truth."""
    from common.messages import Truth
    from sim.site_map import agent_world_args
    from sim.world_config import Pose2D, RobotConfig, WorldConfig, load_world

    wf = tmp_path / "world.yaml"
    wf.write_text(
        WorldConfig(
            name="ros2_view",
            robots=[RobotConfig(id="d1", variant="arm", start=Pose2D(x=0.5, y=-0.5, yaw=0.0))],
        ).to_yaml()
    )
    types = TypeStore()
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    msgs = write_definitions(types, STAND_IN_TYPES, tmp_path / "msgs")
    with Fleet(tmp_path, observe=("robot/d1/state", "sim/truth")) as f:
        raw: list[bytes] = []
        js_key = (
            f"0/d1/joint_states/sensor_msgs::msg::dds_::JointState_/"
            f"{types.type_hash('sensor_msgs/msg/JointState')}"
        )
        raw_sub = f.session.declare_subscriber(js_key, lambda s: raw.append(s.payload.to_bytes()))
        sim = f.start("sim", "sim", "--world", str(wf), "--rate", "1.0", "--ros2")
        f.wait_alive({f.keys.sim_alive}, timeout_s=60)
        port = int(f.endpoint.rsplit(":", 1)[1])
        peer = Ros2Peer(port, msgs)
        try:
            # The simulated robot's drivers as a ROS 2 peer sees them.
            peer.subscribe("/d1/odom", "nav_msgs/msg/Odometry")
            odom = peer.wait("/d1/odom", 5, 20)[-1][1]
            assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
            assert odom.pose.pose.position.x == pytest.approx(0.5, abs=0.05)
            topics = peer.topics()
            assert topics.get("/d1/joint_states") == ["sensor_msgs/msg/JointState"]
            assert poll_until(lambda: len(raw) >= 1, 10)
            js = jazzy.deserialize_cdr(raw[-1], "sensor_msgs/msg/JointState")
            assert list(js.name) == [*[f"joint_{i}" for i in range(1, 7)], GRIPPER]
            assert len(js.position) == len(js.velocity) == len(js.effort) == 7

            # The agent localizes on the world's site map with the sweeps of /d1/scan.
            maps = agent_world_args(load_world(wf), tmp_path / "site")
            assert maps[0] == "--map" and maps[1] != "none"
            agent = f.start_agent("d1", "--driver", "ros2", *maps)
            f.wait_alive({f.keys.robot_alive("d1")}, timeout_s=60)
            _, st = f.wait_for(
                f.keys.robot_state("d1"),
                lambda m: m.mode != "fault" and m.pose_covariance.size == 9,
                30,
            )
            assert st.q[0] == pytest.approx(0.5, abs=0.05)
            goal = np.array([0.9, -0.3, 0.3])
            reply = f.query(
                f.keys.robot_goal("d1"),
                Goal(goal_id="sim1", kind="base", base_pose=goal, stamp=st.stamp),
                GoalReply,
            )
            assert isinstance(reply, GoalReply) and reply.accepted, reply
            _, done = f.wait_for(
                f.keys.robot_state("d1"), lambda m: m.goal_id == "sim1" and m.goal_reached, 60
            )
            _, truth = f.wait_for(f.keys.sim_truth, lambda m: m.stamp >= done.stamp, 10)
            assert isinstance(truth, Truth)
            x, y, yaw = truth.robots["d1"]
            assert np.hypot(x - goal[0], y - goal[1]) < 0.05, truth.robots
            assert abs(math.remainder(yaw - goal[2], math.tau)) < 0.05, truth.robots

            # Garbage on a command topic: counted, logged and dropped by the simulator.
            cmd_key = f"0/d1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{types.type_hash(TWIST)}"
            f.put(cmd_key, b"\x00\x01\x00\x00garbage")
            wait_until(
                lambda: f"dropped message on {cmd_key} (bad_cdr, #1)" in sim.output(),
                10,
                "the simulator's reject",
            )
            assert agent.alive() and sim.alive()
        finally:
            raw_sub.undeclare()
            peer.close()


def test_bad_ros2_arguments_and_settings_are_refused_naming_them(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "fleet.yaml"
    bad.write_text("robots:\n  d1:\n    agent: {ros2: {cmd_vel: 'cmd-vel'}}\n")
    z = ["--no-multicast-scouting"]
    cases = [
        (
            ["agent", "--robot", "d1", "--driver", "ros2", "--fleet", str(bad)],
            "ros2 cmd_vel 'cmd-vel'",
        ),
        (["agent", "--robot", "d1", "--driver", "ros3"], "invalid choice: 'ros3'"),
        (["sim", "--ros2-robot", "d9"], "--ros2-robot ['d9'] not in the world"),
        (["sim", "--ros2", "--fleet", str(bad)], "ros2 cmd_vel 'cmd-vel'"),
    ]
    for argv, named in cases:
        p = subprocess.run(
            [sys.executable, "-m", "comanip", *argv, *z], capture_output=True, text=True, timeout=60
        )
        assert p.returncode == 2 and named in p.stderr, (argv, p.returncode, p.stderr[-500:])
