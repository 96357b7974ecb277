"""The simulator's ROS 2 view core (sim/ros2_view_core.py): a simulator JointState out as
JointState and Odometry CDR (read back by rosbags, and by the driver core into the same state),
and command CDR in as the simulator's Command, each part timing out on its own; a DriverCommand
through the driver core's messages and back is the Command SimDriver would have sent."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from agents.driver import DriverCommand
from agents.ros2_driver_core import (
    FLOAT64_MULTI_ARRAY,
    InputReject,
    InputRejectedError,
    Role,
    Ros2DriverCore,
    robot_topics,
)
from agents.ros2_settings import ArmInterface, Ros2DriverSettings
from comanip.ros2_wire import EntityKind, TypeStore
from common.messages import GripperCommand, JointState
from sim.ros2_view_core import PART_TIMEOUT_S, SimRobotRos2Core

JAZZY = get_typestore(Stores.ROS2_JAZZY)
STORE = TypeStore()
ARM = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])


def topics(model: str = "dingo_gen3lite", **kw: object):
    return robot_topics("d1", model, Ros2DriverSettings(**kw))  # type: ignore[arg-type]


def sim_js(stamp: float = 3.25) -> JointState:
    return JointState(
        robot_id="d1",
        stamp=stamp,
        q=np.array([1.0, -2.0, 0.7, *ARM]),
        dq=np.array([0.1, 0.0, 0.2, *(ARM / 10)]),
        base_twist=np.array([0.3, -0.1, 0.2]),
        wheel_speeds=np.zeros(4),
        arm_effort=ARM * 3,
        gripper_position_rad=0.4,
        gripper_effort=0.5,
    )


def cdr(msg: object, ros_type: str) -> bytes:
    return STORE.serialize(msg, ros_type)


def test_joint_states_and_odometry_out_and_read_back_as_the_same_state():
    view = SimRobotRos2Core(topics(), STORE)
    kinds = {s.topic: s.kind for s in view.endpoints()}
    assert kinds["/d1/odom"] is EntityKind.PUBLISHER
    assert kinds["/d1/cmd_vel"] is EntityKind.SUBSCRIPTION
    out = {o.topic: o for o in view.on_joint_state(sim_js())}
    js = JAZZY.deserialize_cdr(
        cdr(out["/d1/joint_states"].message, out["/d1/joint_states"].ros_type),
        "sensor_msgs/msg/JointState",
    )
    assert list(js.name) == [f"joint_{i}" for i in range(1, 7)] + ["right_finger_bottom_joint"]
    assert np.allclose(js.position, [*ARM, 0.4]) and np.allclose(js.effort, [*(ARM * 3), 0.5])
    assert (js.header.stamp.sec, js.header.stamp.nanosec) == (3, 250_000_000)
    od = JAZZY.deserialize_cdr(
        cdr(out["/d1/odom"].message, "nav_msgs/msg/Odometry"), "nav_msgs/msg/Odometry"
    )
    assert (od.pose.pose.position.x, od.pose.pose.position.y) == (1.0, -2.0)
    assert 2 * math.atan2(od.pose.pose.orientation.z, od.pose.pose.orientation.w) == pytest.approx(
        0.7
    )
    assert (od.twist.twist.linear.x, od.twist.twist.angular.z) == (0.3, 0.2)

    driver = Ros2DriverCore(topics(), STORE)
    for o in out.values():
        role = Role.ODOM if o.topic.endswith("odom") else Role.JOINT_STATES
        st = driver.on_sample(role, cdr(o.message, o.ros_type), 1.0)
    assert st is not None
    assert np.allclose(st.q, sim_js().q) and np.allclose(st.base_twist, [0.3, -0.1, 0.2])
    assert st.gripper_position_rad == 0.4 and st.stamp == 3.25


def array(values) -> bytes:
    A = JAZZY.types[FLOAT64_MULTI_ARRAY]
    L = JAZZY.types["std_msgs/msg/MultiArrayLayout"]
    return bytes(
        JAZZY.serialize_cdr(
            A(layout=L(dim=[], data_offset=0), data=np.asarray(values, dtype=float)),
            FLOAT64_MULTI_ARRAY,
        )
    )


def twist(vx: float, vy: float, wz: float) -> bytes:
    T, V = JAZZY.types["geometry_msgs/msg/Twist"], JAZZY.types["geometry_msgs/msg/Vector3"]
    msg = T(linear=V(x=vx, y=vy, z=0.0), angular=V(x=0.0, y=0.0, z=wz))
    return bytes(JAZZY.serialize_cdr(msg, "geometry_msgs/msg/Twist"))


def test_command_parts_make_one_command_and_each_times_out_on_its_own():
    view = SimRobotRos2Core(topics(), STORE)
    cmd = view.on_command(Role.CMD_VEL, twist(0.2, 0.1, -0.3), 10.0)
    assert np.allclose(cmd.base_twist, [0.2, 0.1, -0.3]) and cmd.arm_mode == "hold"
    cmd = view.on_command(Role.ARM, array(ARM / 10), 10.1)
    assert cmd.arm_mode == "velocity" and np.allclose(cmd.arm, ARM / 10)
    cmd = view.on_command(Role.GRIPPER, array([0.3]), 10.2)
    assert cmd.gripper == GripperCommand(mode="position", value=0.3)
    assert np.allclose(cmd.base_twist, [0.2, 0.1, -0.3])
    late = view.command(10.0 + PART_TIMEOUT_S + 0.05)  # the twist is stale, the arm is not
    assert np.allclose(late.base_twist, 0.0) and late.arm_mode == "velocity"
    assert view.command(11.0).arm_mode == "hold" and view.command(11.0).gripper is None


@pytest.mark.parametrize(
    ("role", "raw", "reason"),
    [
        (Role.CMD_VEL, b"\x00\x01\x00\x00xx", InputReject.BAD_CDR),
        (Role.CMD_VEL, twist(float("nan"), 0.0, 0.0), InputReject.NOT_FINITE),
        (Role.ARM, array([0.1] * 5), InputReject.BAD_SIZE),
        (Role.ARM, array([0.1, 0.1, 0.1, 0.1, 0.1, float("inf")]), InputReject.NOT_FINITE),
        (Role.GRIPPER, array([0.1, 0.2]), InputReject.BAD_SIZE),
        (Role.GRIPPER, array([float("nan")]), InputReject.NOT_FINITE),
    ],
)
def test_a_malformed_command_is_rejected_with_its_reason(role, raw, reason):
    view = SimRobotRos2Core(topics(), STORE)
    with pytest.raises(InputRejectedError) as exc:
        view.on_command(role, raw, 1.0)
    assert exc.value.reason is reason
    assert view.command(1.0).arm_mode == "hold"  # nothing of it was kept


@pytest.mark.parametrize("iface", list(ArmInterface))
def test_a_driver_command_through_ros_and_back_is_the_sims_command(iface):
    t = topics(arm_interface=iface)
    driver, view = Ros2DriverCore(t, STORE), SimRobotRos2Core(t, STORE)
    for o in view.on_joint_state(sim_js()):
        role = Role.ODOM if o.topic.endswith("odom") else Role.JOINT_STATES
        driver.on_sample(role, cdr(o.message, o.ros_type), 1.0)
    v = np.array([0.1, -0.1, 0.2, 0.0, 0.05, 0.0])
    sent = DriverCommand(np.array([0.2, 0.0, 0.1]), v, GripperCommand(mode="position", value=0.5))
    cmd = None
    for o in driver.command(sent, 3.3):
        role = next(x.role for x in t.topics if x.topic == o.topic)
        cmd = view.on_command(role, cdr(o.message, o.ros_type), 2.0)
    assert cmd is not None
    assert np.allclose(cmd.base_twist, [0.2, 0.0, 0.1]) and cmd.gripper.value == 0.5
    if iface is ArmInterface.VELOCITY:
        assert cmd.arm_mode == "velocity" and np.allclose(cmd.arm, v)
    else:
        assert cmd.arm_mode == "position" and np.allclose(cmd.arm, ARM + 0.1 * v)


def test_a_differential_base_takes_v_and_omega_and_a_sensors_base_no_arm():
    view = SimRobotRos2Core(topics("dingo_gen3lite_diff"), STORE)
    assert np.allclose(
        view.on_command(Role.CMD_VEL, twist(0.3, 0.0, 0.2), 1.0).base_twist, [0.3, 0.2]
    )
    sensors = SimRobotRos2Core(robot_topics("d3", "dingo_sensors", Ros2DriverSettings()), STORE)
    assert [
        o.topic
        for o in sensors.on_joint_state(
            sim_js().model_copy(
                update={
                    "robot_id": "d3",
                    "q": np.zeros(3),
                    "dq": np.zeros(3),
                    "arm_effort": np.zeros(0),
                }
            )
        )
    ] == ["/d3/odom"]
    cmd = sensors.on_command(Role.CMD_VEL, twist(0.1, 0.0, 0.0), 1.0)
    assert cmd.arm_mode == "hold" and cmd.arm.size == 0 and cmd.gripper is None


def test_a_sweep_goes_out_as_a_point_cloud_and_a_laser_scan_interface_is_refused():
    from common.errors import InvalidInputError
    from common.messages import Scan

    view = SimRobotRos2Core(topics(), STORE)
    pts = np.array([[1.0, 2.0, 0.3], [0.5, -0.5, 0.2]], dtype=np.float32)
    (out,) = view.on_scan(Scan(robot_id="d1", stamp=2.5, frame="lidar_link", points=pts))
    assert out.topic == "/d1/scan"
    cloud = JAZZY.deserialize_cdr(cdr(out.message, out.ros_type), "sensor_msgs/msg/PointCloud2")
    assert cloud.header.frame_id == "lidar_link" and cloud.width == 2
    assert np.allclose(np.frombuffer(cloud.data.tobytes(), "<f4").reshape(-1, 3), pts)
    assert (
        SimRobotRos2Core(topics(scan_interface="none"), STORE).on_scan(
            Scan(robot_id="d1", stamp=2.5, frame="lidar_link", points=pts)
        )
        == []
    )
    with pytest.raises(InvalidInputError, match="scan_interface 'laser_scan'"):
        SimRobotRos2Core(topics(scan_interface="laser_scan"), STORE)
