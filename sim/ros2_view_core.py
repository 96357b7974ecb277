"""A simulated robot as ROS 2 drivers: the robot's side of the topics the fleet file names for
``--driver ros2`` (``agents/ros2_settings.py``). Its joint states and odometry go out as
``sensor_msgs/msg/JointState`` and ``nav_msgs/msg/Odometry``; what comes in on its base, arm and
gripper command topics becomes the simulator's :class:`~common.messages.Command`.

Its lidar sweeps go out as ``sensor_msgs/msg/PointCloud2``.

A pure core: the simulator's JointState, Scan and CDR bytes in, ROS messages and Commands out, no
transport (``sim/ros2_view.py`` is the node). Each command topic is a part of the Command: the
latest of each that is younger than :data:`PART_TIMEOUT_S` (wall time) goes in, an older one is
dropped (the base stops, the arm holds), as a ros2_control forward controller or the Dingo's
``cmd_vel`` timeout would.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.driver import ArmMode
from agents.ros2_driver_core import (
    DRIVER_QOS,
    JOINT_TRAJECTORY,
    InputReject,
    InputRejectedError,
    Role,
    Ros2RobotTopics,
)
from agents.ros2_settings import ArmInterface
from comanip.ros2_bridge_core import (
    JOINT_STATE,
    ODOMETRY,
    POINT_CLOUD2,
    Outgoing,
    TopicSpec,
    xyz_cloud,
)
from comanip.ros2_wire import EntityKind, TypeStore, WireError, split_time
from common.errors import InvalidInputError
from common.messages import Command, GripperCommand, JointState, Scan

# A command part older than this no longer drives the robot [s of wall time] (the Dingo's
# cmd_vel timeout).
PART_TIMEOUT_S = 0.25
ODOM_FRAME, BASE_FRAME = "odom", "base_link"


@dataclass(frozen=True)
class _Part:
    received_wall_s: float
    value: Any


class SimRobotRos2Core:
    """One simulated robot's ROS 2 driver topics."""

    def __init__(self, topics: Ros2RobotTopics, types: TypeStore) -> None:
        self.topics = topics
        self.types = types
        self.robot_id = topics.robot_id
        self._parts: dict[Role, _Part] = {}
        m = types.message
        header = m("std_msgs/msg/Header")
        time_ = m("builtin_interfaces/msg/Time")
        v3 = m("geometry_msgs/msg/Vector3")
        self._Time = time_
        names = [*topics.arm_joints, *([topics.gripper_joint] if topics.gripper_joint else [])]
        self._joints = m(JOINT_STATE)(
            header=header(stamp=time_(sec=0, nanosec=0), frame_id=""),
            name=names,
            position=np.zeros(len(names)),
            velocity=np.zeros(len(names)),
            effort=np.zeros(len(names)),
        )
        self._odom = m(ODOMETRY)(
            header=header(stamp=time_(sec=0, nanosec=0), frame_id=ODOM_FRAME),
            child_frame_id=BASE_FRAME,
            pose=m("geometry_msgs/msg/PoseWithCovariance")(
                pose=m("geometry_msgs/msg/Pose")(
                    position=m("geometry_msgs/msg/Point")(x=0.0, y=0.0, z=0.0),
                    orientation=m("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
                ),
                covariance=np.zeros(36),
            ),
            twist=m("geometry_msgs/msg/TwistWithCovariance")(
                twist=m("geometry_msgs/msg/Twist")(
                    linear=v3(x=0.0, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0)
                ),
                covariance=np.zeros(36),
            ),
        )
        # Odometry first: the driver makes a state of each joint-state message and the latest
        # odometry, which is then this tick's.
        self._out: list[Outgoing] = []
        for role, msg in ((Role.ODOM, self._odom), (Role.JOINT_STATES, self._joints)):
            t = topics.topic(role)
            if t is not None:
                self._out.append(Outgoing(t.topic, t.ros_type, msg))
        self._header = header
        scan = topics.topic(Role.SCAN)
        if scan is not None and scan.ros_type != POINT_CLOUD2:
            raise InvalidInputError(
                f"ros2 scan_interface {topics.settings.scan_interface.value!r} of "
                f"{self.robot_id}: the simulator's lidar gives point clouds; give "
                "'point_cloud2' or 'none'"
            )
        self._scan_topic = scan

    def endpoints(self) -> list[TopicSpec]:
        """The robot's side: a publisher of each of the agent's inputs, a subscription of each
        of its commands."""
        return [
            TopicSpec(
                t.topic,
                t.ros_type,
                DRIVER_QOS,
                EntityKind.PUBLISHER if t.is_input else EntityKind.SUBSCRIPTION,
            )
            for t in self.topics.topics
        ]

    # --- the robot's readings out ---------------------------------------------------------
    def on_joint_state(self, js: JointState) -> list[Outgoing]:
        """The robot's joint states and odometry (messages updated in place: serialize them
        before the next call)."""
        sec, nanosec = split_time(js.stamp)
        stamp = self._Time(sec=sec, nanosec=nanosec)
        o = self._odom
        o.header.stamp = stamp
        x, y, yaw = (float(v) for v in js.q[:3])
        o.pose.pose.position.x, o.pose.pose.position.y = x, y
        o.pose.pose.orientation.z, o.pose.pose.orientation.w = np.sin(yaw / 2), np.cos(yaw / 2)
        tw = js.base_twist
        vx, vy, wz = (tw[0], tw[1], tw[2]) if tw.size >= 3 else (tw[0], 0.0, tw[1])
        t = o.twist.twist
        t.linear.x, t.linear.y, t.angular.z = float(vx), float(vy), float(wz)
        n = len(self.topics.arm_joints)
        if n:
            j = self._joints
            j.header.stamp = stamp
            j.position[:n], j.velocity[:n] = js.q[3 : 3 + n], js.dq[3 : 3 + n]
            j.effort[:n] = js.arm_effort[:n] if js.arm_effort.size >= n else 0.0
            if self.topics.gripper_joint:
                j.position[n], j.effort[n] = js.gripper_position_rad, js.gripper_effort
        return self._out

    def on_scan(self, scan: Scan) -> list[Outgoing]:
        """A lidar sweep as a PointCloud2 in its sensor's frame (none without a scan topic)."""
        t = self._scan_topic
        if t is None:
            return []
        sec, nanosec = split_time(scan.stamp)
        header = self._header(stamp=self._Time(sec=sec, nanosec=nanosec), frame_id=scan.frame)
        return [Outgoing(t.topic, t.ros_type, xyz_cloud(self.types, header, scan.points))]

    # --- commands in ----------------------------------------------------------------------
    def on_command(self, role: Role, raw: bytes, now_wall_s: float) -> Command:
        """A command topic's CDR: the robot's Command from it and the other topics' latest
        (InputRejectedError if it is unusable)."""
        t = self.topics.topic(role)
        assert t is not None and not t.is_input
        try:
            msg = self.types.deserialize(raw, t.ros_type)
        except WireError as exc:
            raise InputRejectedError(InputReject.BAD_CDR, exc.detail) from None
        if role is Role.CMD_VEL:
            tw = getattr(msg, "twist", msg)  # TwistStamped carries a Twist
            v = _finite(np.array([tw.linear.x, tw.linear.y, tw.angular.z], dtype=float))
            value: Any = v if self.topics.twist_dim == 3 else v[[0, 2]]
        elif role is Role.ARM:
            value = self._arm(msg, t.ros_type)
        else:
            data = _finite(np.asarray(msg.data, dtype=float))
            if data.shape != (1,):
                raise InputRejectedError(
                    InputReject.BAD_SIZE, f"gripper command has {data.size} values; give 1 [rad]"
                )
            value = GripperCommand(mode="position", value=float(data[0]))
        self._parts[role] = _Part(now_wall_s, value)
        return self.command(now_wall_s)

    def command(self, now_wall_s: float) -> Command:
        """The Command of the parts fresh at ``now_wall_s``."""
        fresh = {
            r: p.value
            for r, p in self._parts.items()
            if now_wall_s - p.received_wall_s <= PART_TIMEOUT_S
        }
        base = fresh.get(Role.CMD_VEL, np.zeros(self.topics.twist_dim))
        arm = fresh.get(Role.ARM)
        mode: ArmMode = "hold"
        values = np.zeros(0)
        if arm is not None and self.topics.arm_joints:
            mode, values = arm
        return Command(
            robot_id=self.robot_id,
            base_twist=base,
            arm_mode=mode,
            arm=values,
            gripper=fresh.get(Role.GRIPPER),
        )

    def _arm(self, msg: Any, ros_type: str) -> tuple[ArmMode, np.ndarray]:
        n = len(self.topics.arm_joints)
        if ros_type == JOINT_TRAJECTORY:
            if not msg.points:
                raise InputRejectedError(InputReject.BAD_SIZE, "joint trajectory has no points")
            names = list(msg.joint_names)
            missing = [j for j in self.topics.arm_joints if j not in names]
            if missing:
                raise InputRejectedError(
                    InputReject.MISSING_JOINT, f"joints {missing} are not in {names}"
                )
            pos = np.asarray(msg.points[-1].positions, dtype=float)
            if pos.size != len(names):
                raise InputRejectedError(
                    InputReject.BAD_SIZE, f"{pos.size} positions for {len(names)} joints"
                )
            return "position", _finite(pos[[names.index(j) for j in self.topics.arm_joints]])
        data = _finite(np.asarray(msg.data, dtype=float))
        if data.shape != (n,):
            raise InputRejectedError(
                InputReject.BAD_SIZE, f"arm command has {data.size} values; give {n}"
            )
        iface = self.topics.settings.arm_interface
        return ("velocity" if iface is ArmInterface.VELOCITY else "position"), data


def _finite(values: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(values)):
        raise InputRejectedError(InputReject.NOT_FINITE, f"command {values.tolist()} is not finite")
    return values
