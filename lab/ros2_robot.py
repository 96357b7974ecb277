"""A ROS 2 robot stand-in for tests: what the Dingo's and ros2_kortex's drivers expose, built on
zenoh-ros2-sdk (an rmw_zenoh implementation of its own, not comanip's wire code) through
:class:`lab.ros2_peer.Ros2Peer`.

It publishes ``<ns>/joint_states`` (``sensor_msgs/msg/JointState``) and ``<ns>/odom``
(``nav_msgs/msg/Odometry``) at ``rate_hz`` of wall time, stamped with the wall clock, and
integrates what arrives on ``<ns>/cmd_vel`` (``geometry_msgs/msg/Twist``, base frame),
``<ns>/joint_velocity_controller/commands`` (``std_msgs/msg/Float64MultiArray``, [rad/s]) and
``<ns>/gripper_controller/commands`` (``std_msgs/msg/Float64MultiArray``, [rad]). Like the Dingo,
it stops the base and the arm when no command came for ``command_timeout_s``. Its pose and
joints are exact: they are the test's ground truth.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from agents.ros2_driver_core import FLOAT64_MULTI_ARRAY, TWIST
from comanip.ros2_bridge_core import JOINT_STATE, ODOMETRY
from lab.ros2_peer import Ros2Peer

#: The types the stand-in uses (for :func:`lab.ros2_peer.write_definitions`).
STAND_IN_TYPES = [JOINT_STATE, ODOMETRY, TWIST, FLOAT64_MULTI_ARRAY]
ARM_JOINTS = tuple(f"joint_{i}" for i in range(1, 7))
GRIPPER_JOINT = "right_finger_bottom_joint"


class Ros2RobotStandIn:
    """A robot's ROS 2 drivers on ``peer`` under ``namespace`` (e.g. ``/d1``)."""

    def __init__(
        self,
        peer: Ros2Peer,
        namespace: str,
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        arm: tuple[float, ...] = (0.0, 0.4, 2.2, 0.0, 0.9, 0.0),
        rate_hz: float = 50.0,
        command_timeout_s: float = 0.25,
    ) -> None:
        self.peer = peer
        ns = namespace.rstrip("/")
        self.lock = threading.Lock()
        self.pose = np.array(pose, dtype=float)  # x, y, yaw in the odometry frame
        self.q = np.array(arm, dtype=float)
        self.gripper = 0.0
        self.twist = np.zeros(3)  # commanded v_x, v_y, omega_z (base frame)
        self.arm_rate = np.zeros(len(arm))
        self.twist_time = self.arm_time = -math.inf
        self.commands = {"cmd_vel": 0, "arm": 0, "gripper": 0}
        self.rate_hz = rate_hz
        self.command_timeout_s = command_timeout_s
        self.publishing = threading.Event()
        self.publishing.set()
        self._stop = threading.Event()
        c = peer.message_class
        self._Header, self._Time = c("std_msgs/msg/Header"), c("builtin_interfaces/msg/Time")
        self._Pose, self._Point = c("geometry_msgs/msg/Pose"), c("geometry_msgs/msg/Point")
        self._Quat = c("geometry_msgs/msg/Quaternion")
        self._PoseCov = c("geometry_msgs/msg/PoseWithCovariance")
        self._Twist, self._Vector3 = c(TWIST), c("geometry_msgs/msg/Vector3")
        self._TwistCov = c("geometry_msgs/msg/TwistWithCovariance")
        self.pub_js = peer.publisher(f"{ns}/joint_states", JOINT_STATE)
        self.pub_odom = peer.publisher(f"{ns}/odom", ODOMETRY)
        peer.subscribe(f"{ns}/cmd_vel", TWIST, self._on_twist)
        peer.subscribe(
            f"{ns}/joint_velocity_controller/commands", FLOAT64_MULTI_ARRAY, self._on_arm
        )
        peer.subscribe(f"{ns}/gripper_controller/commands", FLOAT64_MULTI_ARRAY, self._on_gripper)
        self._thread = threading.Thread(target=self._run, name="ros2-robot", daemon=True)
        self._thread.start()

    # --- commands (the SDK's threads) ---------------------------------------------------------
    def _on_twist(self, msg: Any) -> None:
        with self.lock:
            self.twist = np.array([msg.linear.x, msg.linear.y, msg.angular.z], dtype=float)
            self.twist_time = time.monotonic()
            self.commands["cmd_vel"] += 1

    def _on_arm(self, msg: Any) -> None:
        data = np.asarray(msg.data, dtype=float)
        if data.shape != self.q.shape:
            return
        with self.lock:
            self.arm_rate = data
            self.arm_time = time.monotonic()
            self.commands["arm"] += 1

    def _on_gripper(self, msg: Any) -> None:
        if len(msg.data) == 1:
            with self.lock:
                self.gripper = float(msg.data[0])
                self.commands["gripper"] += 1

    # --- the loop -------------------------------------------------------------------------
    def _run(self) -> None:
        dt = 1.0 / self.rate_hz
        last = time.monotonic()
        while not self._stop.wait(max(0.0, last + dt - time.monotonic())):
            now = time.monotonic()
            step, last = now - last, now
            with self.lock:
                twist = (
                    self.twist
                    if now - self.twist_time <= self.command_timeout_s
                    else 0 * self.twist
                )
                rate = (
                    self.arm_rate if now - self.arm_time <= self.command_timeout_s else 0 * self.q
                )
                yaw = float(self.pose[2])
                c, s = math.cos(yaw), math.sin(yaw)
                self.pose += step * np.array(
                    [c * twist[0] - s * twist[1], s * twist[0] + c * twist[1], twist[2]]
                )
                self.q += step * rate
                pose, q, grip = self.pose.copy(), self.q.copy(), self.gripper
            if self.publishing.is_set():
                self._publish(pose, twist, q, rate, grip)

    def _publish(
        self, pose: np.ndarray, twist: np.ndarray, q: np.ndarray, rate: np.ndarray, grip: float
    ) -> None:
        t = time.time()
        stamp = self._Time(sec=int(t), nanosec=int((t % 1.0) * 1e9))
        self.pub_js.publish(
            header=self._Header(stamp=stamp, frame_id=""),
            name=[*ARM_JOINTS, GRIPPER_JOINT],
            position=np.array([*q, grip]),
            velocity=np.array([*rate, 0.0]),
            effort=np.zeros(0),
        )
        h = 0.5 * float(pose[2])
        v3 = self._Vector3
        self.pub_odom.publish(
            header=self._Header(stamp=stamp, frame_id="odom"),
            child_frame_id="base_link",
            pose=self._PoseCov(
                pose=self._Pose(
                    position=self._Point(x=float(pose[0]), y=float(pose[1]), z=0.0),
                    orientation=self._Quat(x=0.0, y=0.0, z=math.sin(h), w=math.cos(h)),
                ),
                covariance=np.zeros(36),
            ),
            twist=self._TwistCov(
                twist=self._Twist(
                    linear=v3(x=float(twist[0]), y=float(twist[1]), z=0.0),
                    angular=v3(x=0.0, y=0.0, z=float(twist[2])),
                ),
                covariance=np.zeros(36),
            ),
        )

    def truth(self) -> tuple[np.ndarray, np.ndarray]:
        """The base pose (x, y, yaw) and the arm's joints, exact."""
        with self.lock:
            return self.pose.copy(), self.q.copy()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
