"""The boundary to the hardware: an abstract :class:`Driver`, and :class:`SimDriver`, which speaks
the simulator's robot interface (``sim/robot/<id>/{joint_state,cmd,scan}``) exactly as a real
robot driver would be spoken to. The agent above runs unchanged on either.

A hardware driver implements the same five methods: ``latest()``, ``wait_state()``, ``send()``,
``stop()``, ``latest_scan()`` (and ``close()``).
"""

from __future__ import annotations

import abc
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import zenoh
from numpy.typing import NDArray

from common.keys import Keys
from common.messages import (
    SCHEMA_VERSION,
    Command,
    GripperCommand,
    JointState,
    RejectCounter,
    Scan,
    construct_trusted,
    encode,
)

Array = NDArray[np.float64]
ArmMode = Literal["velocity", "position", "hold"]  # Command.arm_mode
log = logging.getLogger(__name__)
SCAN_POLL_S = 0.02  # Driver.wait_scan's poll, for drivers without a scan event


@dataclass(frozen=True)
class DriverState:
    """One reading of the robot. ``stamp`` is on the driver's clock (sim time in simulation);
    ``received_wall_s`` is this process's monotonic clock when it arrived."""

    stamp: float
    received_wall_s: float
    q: Array
    dq: Array
    base_twist: Array
    gripper_position_rad: float
    gripper_effort: float
    # (3, 3) covariance of the base pose q[:3] (x, y, yaw) when it is an estimate; None for raw
    # odometry, whose error has no bound.
    pose_covariance: Array | None = None
    # (6,) the arm's joint efforts [N m] when the driver reports them.
    arm_effort: Array | None = None


@dataclass(frozen=True)
class DriverCommand:
    """``arm_position`` (6,) [rad], when given, commands joint position targets instead of
    ``arm_velocity``; ``arm_torque`` (6,) [N m] is a feed-forward torque on top of the servos';
    ``arm_compliance`` (6,), with ``arm_position``: the joint-space direction the servos follow
    the joints along (:class:`common.messages.Command`)."""

    base_twist: Array  # base frame: (v_x, v_y, omega) or (v, omega)
    arm_velocity: Array  # (6,) [rad/s] or (0,)
    gripper: GripperCommand | None = None
    hold_arm: bool = False
    arm_position: Array | None = None
    arm_torque: Array | None = None
    arm_compliance: Array | None = None


@dataclass(frozen=True)
class ScanReading:
    stamp: float
    frame: str
    points: NDArray[np.float32]


class Driver(abc.ABC):
    """What the agent needs from a robot."""

    @abc.abstractmethod
    def latest(self) -> DriverState | None:
        """The newest reading, or None before the first one."""

    @abc.abstractmethod
    def wait_state(self, newer_than: float, timeout_s: float) -> DriverState | None:
        """Block until a reading newer than ``newer_than`` (driver clock) arrives."""

    @abc.abstractmethod
    def send(self, command: DriverCommand, stamp: float) -> None:
        """Send a motion command stamped on the driver clock."""

    @abc.abstractmethod
    def stop(self, stamp: float) -> None:
        """Stop the base and hold the arm where it is."""

    @abc.abstractmethod
    def latest_scan(self) -> ScanReading | None:
        """The newest lidar sweep, if the robot has a lidar."""

    def wait_scan(self, newer_than: float, timeout_s: float) -> ScanReading | None:
        """The newest sweep once one newer than ``newer_than`` has come, or after
        ``timeout_s`` whatever :meth:`latest_scan` has. Polls (a driver without a scan event
        overrides it if it can do better)."""
        deadline = time.monotonic() + timeout_s
        scan = self.latest_scan()
        while not newer_scan(scan, newer_than) and time.monotonic() < deadline:
            time.sleep(SCAN_POLL_S)
            scan = self.latest_scan()
        return scan

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the driver's resources."""

    def on_every_state(self, listener: Callable[[DriverState], None]) -> bool:
        """Call ``listener`` with every reading as it arrives (an estimator that must see each
        one, not only the latest a loop asks for); False if this driver cannot."""
        return False


def newer_scan(scan: ScanReading | None, than: float) -> bool:
    # A restarted simulator starts its clock again: a jump back in time is new too.
    return scan is not None and (scan.stamp > than or scan.stamp < than - 1.0)


class StateFeedDriver(Driver):
    """A driver whose readings arrive on network threads: the newest one, a wait for the next,
    and listeners that see each (:meth:`_take`)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._state: DriverState | None = None
        self._listeners: list[Callable[[DriverState], None]] = []
        self._scan_cond = threading.Condition()  # apart: a sweep wakes no state waiter
        self._scan: ScanReading | None = None

    def _take(self, st: DriverState) -> None:
        """A new reading (a network thread's call)."""
        with self._cond:
            prev = self._state
            # A restarted simulator or driver starts its clock again: accept a jump back.
            self._state = st
            if prev is None or st.stamp != prev.stamp:
                self._cond.notify_all()
        for listener in self._listeners:
            listener(st)

    def on_every_state(self, listener: Callable[[DriverState], None]) -> bool:
        self._listeners.append(listener)
        return True

    def _take_scan(self, scan: ScanReading) -> None:
        """A new sweep (a network thread's call)."""
        with self._scan_cond:
            self._scan = scan
            self._scan_cond.notify_all()

    def latest_scan(self) -> ScanReading | None:
        with self._scan_cond:
            return self._scan

    def wait_scan(self, newer_than: float, timeout_s: float) -> ScanReading | None:
        with self._scan_cond:
            self._scan_cond.wait_for(lambda: newer_scan(self._scan, newer_than), timeout_s)
            return self._scan

    def latest(self) -> DriverState | None:
        with self._cond:
            return self._state

    def wait_state(self, newer_than: float, timeout_s: float) -> DriverState | None:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                st = self._state
                if st is not None and (st.stamp > newer_than or st.stamp < newer_than - 1.0):
                    return st
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)


class SimDriver(StateFeedDriver):
    """The simulator's robot interface over an open Zenoh session."""

    def __init__(
        self, session: Any, keys: Keys, robot_id: str, rejects: RejectCounter, twist_dim: int = 3
    ) -> None:
        super().__init__()
        self.robot_id = robot_id
        self.twist_dim = twist_dim
        self.keys = keys
        self.rejects = rejects
        self._seq = 0
        # Commands go ahead of bulk data on every link (the driver stops without them).
        self._pub = session.declare_publisher(
            keys.sim_cmd(robot_id), priority=zenoh.Priority.REAL_TIME, express=True
        )
        self._subs = [
            session.declare_subscriber(keys.sim_joint_state(robot_id), self._on_state),
            session.declare_subscriber(keys.sim_scan(robot_id), self._on_scan),
        ]

    def _on_state(self, sample: Any) -> None:
        key = str(sample.key_expr)
        msg = self.rejects.decode(JointState, key, sample.payload.to_bytes())
        if msg is None:
            return
        if msg.robot_id != self.robot_id:
            self.rejects.reject(key, "wrong_robot", f"joint_state for {msg.robot_id!r}")
            return
        st = DriverState(
            stamp=msg.stamp,
            received_wall_s=time.monotonic(),
            q=msg.q,
            dq=msg.dq,
            base_twist=msg.base_twist,
            gripper_position_rad=msg.gripper_position_rad,
            gripper_effort=msg.gripper_effort,
            arm_effort=msg.arm_effort if msg.arm_effort.size else None,
        )
        self._take(st)

    def _on_scan(self, sample: Any) -> None:
        msg = self.rejects.decode(Scan, str(sample.key_expr), sample.payload.to_bytes())
        if msg is None:
            return
        self._take_scan(ScanReading(msg.stamp, msg.frame, msg.points))

    def send(self, command: DriverCommand, stamp: float) -> None:
        self._seq += 1
        arm = command.arm_velocity if command.arm_velocity.size else np.zeros(0)
        mode: ArmMode = "hold" if command.hold_arm else "velocity"
        if command.arm_position is not None and not command.hold_arm:
            mode, arm = "position", command.arm_position
        torque = (
            command.arm_torque if command.arm_torque is not None and not command.hold_arm else None
        )
        # Made here, checked by the driver that takes it: no validation on the way out.
        msg = construct_trusted(
            Command,
            schema_=SCHEMA_VERSION,
            robot_id=self.robot_id,
            stamp=max(float(stamp), 0.0),
            seq=self._seq,
            base_twist=command.base_twist,
            arm_mode=mode,
            arm=arm if not command.hold_arm else np.zeros(0),
            arm_torque=torque if torque is not None else np.zeros(0),
            arm_compliance=command.arm_compliance
            if mode == "position" and command.arm_compliance is not None
            else np.zeros(0),
            gripper=command.gripper,
        )
        self._pub.put(encode(msg))

    def stop(self, stamp: float) -> None:
        self.send(DriverCommand(np.zeros(self.twist_dim), np.zeros(0), None, hold_arm=True), stamp)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._pub.undeclare()
