"""The ROS 2 driver's pure core (agents/ros2_driver_core.py): topic configuration resolved and
validated, JointState and Odometry CDR in (built and serialized with rosbags' own classes) to a
DriverState, a DriverCommand to Twist / Float64MultiArray / JointTrajectory CDR that rosbags
reads back, and the graph check."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from agents.driver import DriverCommand
from agents.ros2_driver_core import (
    FLOAT64_MULTI_ARRAY,
    JOINT_TRAJECTORY,
    LASER_SCAN,
    TWIST,
    TWIST_STAMPED,
    DriverTopic,
    GraphProblem,
    InputReject,
    InputRejectedError,
    Role,
    Ros2DriverCore,
    check_graph,
    robot_topics,
    shared_inputs,
)
from agents.ros2_settings import (
    ArmInterface,
    BaseInterface,
    GripperInterface,
    Ros2DriverSettings,
    ScanInterface,
)
from agents.settings import load_fleet
from comanip.ros2_bridge_core import JOINT_STATE, ODOMETRY, POINT_CLOUD2, xyz_cloud
from comanip.ros2_wire import Endpoint, EntityKind, GraphEntity, Node, QosProfile, TypeStore
from common.errors import InvalidInputError
from common.messages import GripperCommand

JAZZY = get_typestore(Stores.ROS2_JAZZY)
STORE = TypeStore()
ARM = [f"joint_{i}" for i in range(1, 7)]
GRIP = "right_finger_bottom_joint"


@pytest.fixture(scope="module")
def types() -> TypeStore:
    return STORE


def topics(robot_model: str = "dingo_gen3lite", **kw: object):
    return robot_topics("d1", robot_model, Ros2DriverSettings(**kw))  # type: ignore[arg-type]


def time_msg(t: float):
    T = JAZZY.types["builtin_interfaces/msg/Time"]
    return T(sec=int(t), nanosec=round((t % 1.0) * 1e9))


def joint_state_cdr(t: float, names, pos, vel=None, eff=None) -> bytes:
    c = JAZZY.types
    msg = c[JOINT_STATE](
        header=c["std_msgs/msg/Header"](stamp=time_msg(t), frame_id=""),
        name=list(names),
        position=np.asarray(pos, dtype=float),
        velocity=np.asarray(vel if vel is not None else [], dtype=float),
        effort=np.asarray(eff if eff is not None else [], dtype=float),
    )
    return bytes(JAZZY.serialize_cdr(msg, JOINT_STATE))


def odom_cdr(t: float, x: float, y: float, yaw: float, twist=(0.0, 0.0, 0.0)) -> bytes:
    c = JAZZY.types
    V = c["geometry_msgs/msg/Vector3"]
    msg = c[ODOMETRY](
        header=c["std_msgs/msg/Header"](stamp=time_msg(t), frame_id="odom"),
        child_frame_id="base_link",
        pose=c["geometry_msgs/msg/PoseWithCovariance"](
            pose=c["geometry_msgs/msg/Pose"](
                position=c["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                orientation=c["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                ),
            ),
            covariance=np.zeros(36),
        ),
        twist=c["geometry_msgs/msg/TwistWithCovariance"](
            twist=c[TWIST](
                linear=V(x=twist[0], y=twist[1], z=0.0), angular=V(x=0, y=0, z=twist[2])
            ),
            covariance=np.zeros(36),
        ),
    )
    return bytes(JAZZY.serialize_cdr(msg, ODOMETRY))


# --- configuration ------------------------------------------------------------------------
def test_defaults_are_the_dingo_and_ros2_kortex_topics_under_the_robot_namespace():
    t = topics()
    assert t.namespace == "/d1"
    assert {x.role: (x.topic, x.ros_type) for x in t.topics} == {
        Role.JOINT_STATES: ("/d1/joint_states", JOINT_STATE),
        Role.ODOM: ("/d1/odom", ODOMETRY),
        Role.CMD_VEL: ("/d1/cmd_vel", TWIST),
        Role.ARM: ("/d1/joint_velocity_controller/commands", FLOAT64_MULTI_ARRAY),
        Role.GRIPPER: ("/d1/gripper_controller/commands", FLOAT64_MULTI_ARRAY),
        Role.SCAN: ("/d1/scan", POINT_CLOUD2),
    }
    assert t.arm_joints == tuple(ARM) and t.gripper_joint == GRIP
    specs = {x.topic: x.spec.kind for x in t.topics}
    assert specs["/d1/odom"] is EntityKind.SUBSCRIPTION
    assert specs["/d1/cmd_vel"] is EntityKind.PUBLISHER


def test_namespaces_and_absolute_names_resolve_as_ros_does():
    t = topics(namespace="", odom="platform/odom/filtered")
    assert t.topic(Role.JOINT_STATES).topic == "/joint_states"
    assert t.topic(Role.ODOM).topic == "/platform/odom/filtered"
    t = topics(namespace="/site_a/{robot}", joint_states="/d1_arm/joint_states")
    assert t.topic(Role.ODOM).topic == "/site_a/d1/odom"
    assert t.topic(Role.JOINT_STATES).topic == "/d1_arm/joint_states"
    t = topics(
        base_interface=BaseInterface.TWIST_STAMPED,
        arm_interface=ArmInterface.TRAJECTORY,
        arm_command="joint_trajectory_controller/joint_trajectory",
        gripper_interface=GripperInterface.NONE,
    )
    assert t.topic(Role.CMD_VEL).ros_type == TWIST_STAMPED
    assert t.topic(Role.ARM).ros_type == JOINT_TRAJECTORY
    assert t.topic(Role.GRIPPER) is None
    sensors = robot_topics("d3", "dingo_sensors", Ros2DriverSettings())
    assert [x.role for x in sensors.topics] == [Role.ODOM, Role.CMD_VEL, Role.SCAN]
    planar = topics(scan_interface=ScanInterface.LASER_SCAN, scan="front_laser/scan")
    assert planar.topic(Role.SCAN) == DriverTopic(Role.SCAN, "/d1/front_laser/scan", LASER_SCAN)
    assert topics(scan_interface=ScanInterface.NONE).topic(Role.SCAN) is None


@pytest.mark.parametrize(
    ("kw", "named"),
    [
        ({"odom": "odom-filtered"}, "ros2 odom 'odom-filtered'"),
        ({"namespace": "/9robots"}, "ros2 namespace '/9robots'"),
        ({"cmd_vel": "~/cmd_vel"}, "ros2 cmd_vel '~/cmd_vel'"),
        ({"odom": "cmd_vel"}, "['/d1/cmd_vel'] are given for more than one role"),
        ({"arm_joints": ("a", "b")}, "ros2 arm_joints ['a', 'b']"),
    ],
)
def test_bad_topic_config_is_refused_naming_the_value(kw, named):
    with pytest.raises(InvalidInputError) as exc:
        topics(**kw)
    assert named in str(exc.value)


def test_bad_ros2_settings_in_the_fleet_file_name_the_value_and_the_valid_ones(tmp_path):
    f = tmp_path / "fleet.yaml"
    f.write_text("robots:\n  d1:\n    agent: {ros2: {arm_interface: torque}}\n")
    with pytest.raises(InvalidInputError) as exc:
        load_fleet(f).settings_for("d1")
    text = str(exc.value)
    assert "arm_interface" in text and "torque" in text and "'velocity'" in text
    f.write_text("agent: {ros2: {domain_id: 300}}\nrobots: {d1: {}}\n")
    with pytest.raises(InvalidInputError, match="domain_id"):
        load_fleet(f).settings_for("d1")
    f.write_text("agent: {ros2: {namespace: /fleet, node_name: '1x'}}\nrobots: {d1: {}}\n")
    with pytest.raises(InvalidInputError, match="node_name '1x'"):
        load_fleet(f).settings_for("d1")


# --- ROS in ---------------------------------------------------------------------------------
def test_joint_states_and_odometry_make_a_state_by_joint_name(types):
    core = Ros2DriverCore(topics(), types)
    q = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    names = [GRIP, *reversed(ARM), "wheel_front_left"]
    pos = [0.5, *reversed(q), 9.0]
    vel = [0.0, *reversed(q / 10), 1.0]
    eff = [0.7, *reversed(q * 2), 0.0]
    assert (
        core.on_sample(Role.JOINT_STATES, joint_state_cdr(5.0, names, pos, vel, eff), 1.0) is None
    )
    yaw = 0.5
    assert core.on_sample(Role.ODOM, odom_cdr(4.99, 1.0, 2.0, yaw, (0.2, 0.1, 0.3)), 2.0) is None
    st = core.on_sample(Role.JOINT_STATES, joint_state_cdr(5.01, names, pos, vel, eff), 3.0)
    assert st is not None
    assert st.stamp == pytest.approx(5.01)
    assert st.received_wall_s == 2.0  # the older input's: the odometry's
    assert np.allclose(st.q, [1.0, 2.0, yaw, *q])
    c, s = math.cos(yaw), math.sin(yaw)
    assert np.allclose(st.dq[:3], [c * 0.2 - s * 0.1, s * 0.2 + c * 0.1, 0.3])
    assert np.allclose(st.dq[3:], q / 10)
    assert np.allclose(st.base_twist, [0.2, 0.1, 0.3])
    assert st.arm_effort is not None and np.allclose(st.arm_effort, q * 2)
    assert (st.gripper_position_rad, st.gripper_effort) == (0.5, 0.7)


def test_a_base_without_an_arm_states_on_odometry_and_a_differential_one_has_v_omega(types):
    core = Ros2DriverCore(robot_topics("d3", "dingo_sensors", Ros2DriverSettings()), types)
    st = core.on_sample(Role.ODOM, odom_cdr(1.0, 0.5, 0.0, 0.0, (0.1, 0.0, 0.0)), 1.0)
    assert st is not None and st.q.shape == (3,) and st.arm_effort is None
    diff = Ros2DriverCore(topics("dingo_gen3lite_diff"), types)
    diff.on_sample(Role.ODOM, odom_cdr(1.0, 0.0, 0.0, 0.0, (0.3, 0.0, 0.2)), 1.0)
    st = diff.on_sample(Role.JOINT_STATES, joint_state_cdr(1.0, ARM, np.zeros(6)), 1.0)
    assert st is not None and np.allclose(st.base_twist, [0.3, 0.2]) and st.q.shape == (9,)
    assert st.arm_effort is None and np.allclose(st.dq[3:], 0.0)  # no velocities given


@pytest.mark.parametrize(
    ("role", "raw", "reason"),
    [
        (Role.JOINT_STATES, b"\x00\x01\x00\x00garbage", InputReject.BAD_CDR),
        (Role.ODOM, b"", InputReject.BAD_CDR),
        (Role.JOINT_STATES, joint_state_cdr(1.0, ARM[:5], np.zeros(5)), InputReject.MISSING_JOINT),
        (Role.JOINT_STATES, joint_state_cdr(1.0, ARM, np.zeros(5)), InputReject.BAD_SIZE),
        (
            Role.JOINT_STATES,
            joint_state_cdr(1.0, ARM, [0, 0, float("nan"), 0, 0, 0]),
            InputReject.NOT_FINITE,
        ),
        (Role.ODOM, odom_cdr(1.0, float("inf"), 0.0, 0.0), InputReject.NOT_FINITE),
    ],
)
def test_a_malformed_message_is_rejected_with_its_reason(types, role, raw, reason):
    core = Ros2DriverCore(topics(), types)
    with pytest.raises(InputRejectedError) as exc:
        core.on_sample(role, raw, 1.0)
    assert exc.value.reason is reason
    assert core.state() is None


# --- ROS out --------------------------------------------------------------------------------
def ready(core: Ros2DriverCore, q: np.ndarray) -> None:
    core.on_sample(Role.ODOM, odom_cdr(1.0, 0.0, 0.0, 0.0), 1.0)
    core.on_sample(Role.JOINT_STATES, joint_state_cdr(1.0, ARM, q), 1.0)


def read_back(out) -> dict[str, object]:
    """Each outgoing message serialized (by comanip's type store) and read back by rosbags'
    own, by topic."""
    return {
        o.topic: JAZZY.deserialize_cdr(STORE.serialize(o.message, o.ros_type), o.ros_type)
        for o in out
    }


def test_velocity_commands_as_twist_and_forward_controller_arrays(types):
    core = Ros2DriverCore(topics(), types)
    ready(core, np.zeros(6))
    v = np.array([0.1, -0.2, 0.3, 0.0, 0.05, -0.05])
    cmd = DriverCommand(np.array([0.3, -0.1, 0.2]), v, GripperCommand(mode="position", value=0.4))
    msgs = read_back(core.command(cmd, 2.0))
    tw = msgs["/d1/cmd_vel"]
    assert (tw.linear.x, tw.linear.y, tw.angular.z) == (0.3, -0.1, 0.2)
    assert np.allclose(msgs["/d1/joint_velocity_controller/commands"].data, v)
    assert list(msgs["/d1/gripper_controller/commands"].data) == [0.4]
    squeeze = DriverCommand(np.zeros(3), v, GripperCommand(mode="force", value=1.0))
    grip = read_back(core.command(squeeze, 2.0))["/d1/gripper_controller/commands"]
    assert list(grip.data) == [0.96]  # closed as far as it goes
    stop = read_back(core.stop(2.0))
    assert stop["/d1/cmd_vel"].linear.x == 0.0
    assert np.allclose(stop["/d1/joint_velocity_controller/commands"].data, 0.0)
    assert "/d1/gripper_controller/commands" not in stop


def test_position_and_trajectory_interfaces_lead_from_the_joints_and_hold_still(types):
    q = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    v = np.full(6, 0.5)
    core = Ros2DriverCore(topics(arm_interface=ArmInterface.POSITION, position_lead_s=0.2), types)
    ready(core, q)
    arm = "/d1/joint_velocity_controller/commands"
    msgs = read_back(core.command(DriverCommand(np.zeros(3), v), 2.0))
    assert np.allclose(msgs[arm].data, q + 0.2 * v)
    target = q + 0.01
    msgs = read_back(core.command(DriverCommand(np.zeros(3), v, arm_position=target), 2.0))
    assert np.allclose(msgs[arm].data, target)
    held = read_back(core.stop(2.0))[arm].data
    assert np.allclose(held, q)
    ready(core, q + 0.05)  # the arm sags: the hold keeps the target it started with
    assert np.allclose(read_back(core.stop(2.1))[arm].data, q)

    traj = Ros2DriverCore(
        topics(arm_interface=ArmInterface.TRAJECTORY, base_interface=BaseInterface.TWIST_STAMPED),
        types,
    )
    ready(traj, q)
    msgs = read_back(traj.command(DriverCommand(np.array([0.1, 0.0, 0.0]), v), 12.5))
    jt = msgs[arm]
    assert list(jt.joint_names) == ARM and len(jt.points) == 1
    p = jt.points[0]
    assert np.allclose(p.positions, q + 0.1 * v) and np.allclose(p.velocities, v)
    assert (p.time_from_start.sec, p.time_from_start.nanosec) == (0, 100_000_000)
    ts = msgs["/d1/cmd_vel"]
    assert (ts.header.stamp.sec, ts.header.stamp.nanosec, ts.twist.linear.x) == (12, 5e8, 0.1)


def test_no_position_command_before_the_first_joint_reading(types):
    core = Ros2DriverCore(topics(arm_interface=ArmInterface.POSITION), types)
    out = core.stop(0.0)
    assert [o.topic for o in out] == ["/d1/cmd_vel"]


# --- the graph ----------------------------------------------------------------------------
def robot_graph(types: TypeStore, zid: str, entries) -> list[GraphEntity]:
    node = Node(0, zid, 0, "robot_driver", namespace="/d1")
    return [
        GraphEntity.parse(
            Endpoint(
                node, i + 1, kind, topic, ros_type, h or types.type_hash(ros_type), QosProfile()
            ).token
        )
        for i, (kind, topic, ros_type, h) in enumerate(entries)
    ] + [GraphEntity.parse(node.token)]


def test_the_graph_check_names_what_is_missing_or_of_another_type(types):
    t = topics()
    pub, sub = EntityKind.PUBLISHER, EntityKind.SUBSCRIPTION
    full = [
        (pub, "/d1/joint_states", JOINT_STATE, None),
        (pub, "/d1/odom", ODOMETRY, None),
        (sub, "/d1/cmd_vel", TWIST, None),
        (sub, "/d1/joint_velocity_controller/commands", FLOAT64_MULTI_ARRAY, None),
        (sub, "/d1/gripper_controller/commands", FLOAT64_MULTI_ARRAY, None),
        (pub, "/d1/scan", POINT_CLOUD2, None),
    ]
    assert check_graph(t, robot_graph(types, "aa11", full), types, own_zid="bb22") == []
    # The agent's own endpoints do not count.
    assert len(check_graph(t, robot_graph(types, "bb22", full), types, own_zid="bb22")) == 6
    partial = [
        (sub, "/d1/joint_states", JOINT_STATE, None),  # a subscriber, not a publisher
        (pub, "/d1/odom", ODOMETRY, "RIHS01_" + "0" * 64),  # another distribution's type
        (sub, "/d1/cmd_vel", TWIST_STAMPED, None),
        *full[3:],
    ]
    missing = {m.topic.topic: m for m in check_graph(t, robot_graph(types, "aa11", partial), types)}
    assert set(missing) == {"/d1/joint_states", "/d1/odom", "/d1/cmd_vel"}
    assert missing["/d1/joint_states"].problem is GraphProblem.NO_PUBLISHER
    assert missing["/d1/odom"].problem is GraphProblem.WRONG_TYPE
    assert "TwistStamped_" in str(missing["/d1/cmd_vel"])
    assert str(missing["/d1/joint_states"]).startswith(
        "/d1/joint_states (sensor_msgs/msg/JointState): no publisher"
    )


def test_a_robots_ros2_settings_add_to_the_fleets(tmp_path):
    f = tmp_path / "fleet.yaml"
    f.write_text(
        "agent: {ros2: {arm_interface: position, namespace: '/fleet/{robot}'}}\n"
        "robots:\n  d1: {agent: {ros2: {namespace: ''}}}\n  d2: {}\n"
    )
    fleet = load_fleet(f)
    d1, d2 = fleet.settings_for("d1").ros2, fleet.settings_for("d2").ros2
    assert (d1.namespace, d1.arm_interface) == ("", ArmInterface.POSITION)
    assert robot_topics("d2", "dingo_gen3lite", d2).topic(Role.ODOM).topic == "/fleet/d2/odom"


# --- the lidar ------------------------------------------------------------------------------
def test_point_clouds_and_laser_scans_become_finite_points_in_their_frame(types):
    core = Ros2DriverCore(topics(), types)
    pts = np.array([[1.0, 2.0, 0.5], [np.nan, 0.0, 0.0], [-1.0, 0.5, 0.1]], dtype=np.float32)
    header = JAZZY.types["std_msgs/msg/Header"](stamp=time_msg(7.5), frame_id="d1/lidar_link")
    cloud = xyz_cloud(types, header, pts)
    scan = core.on_scan(types.serialize(cloud, POINT_CLOUD2))
    assert (scan.stamp, scan.frame) == (7.5, "d1/lidar_link")
    assert np.allclose(scan.points, pts[[0, 2]])
    # A cloud with an intensity field between y and z, 16 bytes a point (as a Velodyne's).
    F = JAZZY.types["sensor_msgs/msg/PointField"]
    rows = np.zeros(2, dtype=[("x", "<f4"), ("y", "<f4"), ("i", "<f4"), ("z", "<f4")])
    rows["x"], rows["y"], rows["i"], rows["z"] = [1, 2], [3, 4], [9, 9], [5, 6]
    cloud.fields = [F(name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate("xyiz")]
    cloud.point_step, cloud.width = 16, 2
    cloud.data = np.frombuffer(rows.tobytes(), dtype=np.uint8)
    scan = core.on_scan(types.serialize(cloud, POINT_CLOUD2))
    assert np.allclose(scan.points, [[1, 3, 5], [2, 4, 6]])
    cloud.fields = cloud.fields[:2]
    with pytest.raises(InputRejectedError) as exc:
        core.on_scan(types.serialize(cloud, POINT_CLOUD2))
    assert exc.value.reason is InputReject.UNSUPPORTED

    planar = Ros2DriverCore(topics(scan_interface=ScanInterface.LASER_SCAN), types)
    laser = JAZZY.types[LASER_SCAN](
        header=header,
        angle_min=0.0,
        angle_max=math.pi,
        angle_increment=math.pi / 2,
        time_increment=0.0,
        scan_time=0.1,
        range_min=0.1,
        range_max=10.0,
        ranges=np.array([1.0, 2.0, 20.0], dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32),
    )
    scan = planar.on_scan(types.serialize(laser, LASER_SCAN))
    assert np.allclose(scan.points, [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]], atol=1e-6)


def test_an_input_published_by_two_nodes_is_named_with_them(types):
    t = topics()
    pub = EntityKind.PUBLISHER
    robot = robot_graph(types, "aa11", [(pub, "/d1/odom", ODOMETRY, None)])
    bridge_node = Node(0, "cc33", 0, "comanip_ros2_bridge")
    bridge = [
        GraphEntity.parse(
            Endpoint(bridge_node, 1, pub, "/d1/odom", ODOMETRY, types.type_hash(ODOMETRY)).token
        )
    ]
    assert shared_inputs(t, robot) == {}
    assert shared_inputs(t, robot + bridge) == {
        "/d1/odom": ["/comanip_ros2_bridge", "/d1/robot_driver"]
    }
