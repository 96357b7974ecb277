"""Whole-body kinematic model of a mobile manipulator, from the one description, via Pinocchio.

    >>> from common.robot import load_robot
    >>> robot = load_robot()                      # Dingo-O + Gen3 Lite, arm mounted at (0.16, 0, 0.20)
    >>> robot.nq, robot.joint_names[:3]
    (9, ['base_x', 'base_y', 'base_yaw'])
    >>> T = robot.fk(robot.neutral())             # (4, 4) pose of tool_frame in the world
    >>> J = robot.jacobian(robot.neutral())       # (6, 9): linear rows first, world-aligned axes

The configuration is ``q = (x, y, yaw, theta_1 .. theta_6)`` (thesis eq. 2.15); the gripper's
finger joints are locked open in this model (the simulator actuates them).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from common.description import (
    GEN3_LITE_PAYLOAD_KG,
    ROBOT_NAMES,
    Mount,
    RobotDescription,
    build_description,
)
from common.errors import InvalidInputError, UnknownNameError
from common.mecanum import WheelBase
from common.mjcf import to_mjcf
from common.urdf import to_urdf

Array = NDArray[np.float64]

#: A ready posture of the Gen3 Lite, the arm bent forward over the base [rad]: the arm's start in
#: a world that names none, and the IK start by default.
HOME_ARM_RAD = (0.0, 0.4, 2.2, 0.0, 0.9, 0.0)


@dataclass(frozen=True)
class Limits:
    """Position [rad or m] and velocity [rad/s or m/s] limits, one entry per joint of q.
    Base position limits are infinite."""

    lower: Array
    upper: Array
    velocity: Array


class RobotModel:
    """Kinematics of one robot. Not thread-safe: each thread should load its own."""

    def __init__(self, description: RobotDescription) -> None:
        self.description = description
        self.urdf = to_urdf(description)
        full = pin.buildModelFromXML(self.urdf)
        lock = [full.getJointId(j.name) for j in description.gripper_joints]
        if lock:
            self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        else:
            self.model = full
        self.data = self.model.createData()
        self.joint_names: list[str] = [self.model.names[i] for i in range(1, self.model.njoints)]
        expected = [j.name for j in description.actuated_joints]
        if self.joint_names != expected:  # pragma: no cover - guards the generator
            raise InvalidInputError(f"model joints {self.joint_names} != description {expected}")
        self.nq: int = int(self.model.nq)
        self.nv: int = int(self.model.nv)
        self._frame_ids = {
            f.name: i for i, f in enumerate(self.model.frames) if f.name not in ("universe",)
        }
        lower = np.array(self.model.lowerPositionLimit, dtype=float)
        upper = np.array(self.model.upperPositionLimit, dtype=float)
        lower[:3], upper[:3] = -np.inf, np.inf
        self.limits = Limits(lower, upper, np.array(self.model.velocityLimit, dtype=float))

    # --- identity ------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.description.name

    @property
    def base(self) -> WheelBase:
        return self.description.base

    @property
    def has_arm(self) -> bool:
        return self.description.variant == "arm"

    @property
    def ee_frame(self) -> str:
        """The default frame of :meth:`fk` and :meth:`jacobian`: ``tool_frame`` with an arm,
        ``base_link`` without one."""
        return self.description.tool_frame or "base_link"

    @property
    def payload_kg(self) -> float:
        return GEN3_LITE_PAYLOAD_KG if self.has_arm else 0.0

    @cached_property
    def frames(self) -> list[str]:
        return sorted(self._frame_ids)

    @property
    def H(self) -> Array:
        """Wheel speeds from the chassis twist (see :mod:`common.mecanum`)."""
        return self.base.H

    @property
    def F(self) -> Array:
        """Chassis twist from wheel speeds (thesis eq. 2.17)."""
        return self.base.F

    def twist_to_wheels(self, v: ArrayLike) -> Array:
        """Wheel speeds [rad/s] from the base twist (v_x, v_y, omega_z) or (v, omega_z)."""
        return self.base.twist_to_wheels(v)

    def wheels_to_twist(self, u: ArrayLike) -> Array:
        """Base twist, in comanip's order, from wheel speeds [rad/s]."""
        return self.base.wheels_to_twist(u)

    def neutral(self) -> Array:
        return np.zeros(self.nq)

    def mjcf(self, prefix: str = "") -> str:
        """The stand-alone MJCF of the same description."""
        return to_mjcf(self.description, prefix)

    # --- checks --------------------------------------------------------------------------
    def check_q(self, q: ArrayLike) -> Array:
        """``q`` as a float array of length ``nq``, or a clear error."""
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.nq,):
            raise InvalidInputError(
                f"q has shape {arr.shape}; {self.name} needs {self.nq} values ordered "
                f"{self.joint_names}"
            )
        bad = ~np.isfinite(arr)
        if np.any(bad):
            names = [self.joint_names[i] for i in np.flatnonzero(bad)]
            raise InvalidInputError(f"q = {arr.tolist()} has NaN or inf at {names}")
        return arr

    def frame_id(self, frame: str) -> int:
        try:
            return self._frame_ids[frame]
        except KeyError:
            raise UnknownNameError(
                f"unknown frame {frame!r} for {self.name}; known frames are {self.frames}"
            ) from None

    def within_limits(self, q: ArrayLike, tol: float = 0.0) -> bool:
        arr = self.check_q(q)
        return bool(
            np.all(arr >= self.limits.lower - tol) and np.all(arr <= self.limits.upper + tol)
        )

    def clamp(self, q: Array) -> Array:
        return np.clip(q, self.limits.lower, self.limits.upper)

    # --- kinematics ----------------------------------------------------------------------
    def fk(self, q: ArrayLike, frame: str | None = None) -> Array:
        """(4, 4) pose of ``frame`` (default :attr:`ee_frame`) in the world."""
        fid = self.frame_id(frame or self.ee_frame)
        arr = self.check_q(q)
        pin.forwardKinematics(self.model, self.data, arr)
        return np.array(pin.updateFramePlacement(self.model, self.data, fid).homogeneous)

    def jacobian(self, q: ArrayLike, frame: str | None = None) -> Array:
        """(6, nq) Jacobian of ``frame``: rows (v, omega) of the frame origin in world-aligned axes,
        columns the joints of q (thesis eq. 2.16, ``[J_base J_arm]``)."""
        fid = self.frame_id(frame or self.ee_frame)
        arr = self.check_q(q)
        return np.array(
            pin.computeFrameJacobian(self.model, self.data, arr, fid, pin.LOCAL_WORLD_ALIGNED)
        )

    def gravity_torques(self, q: ArrayLike) -> Array:
        """(nv,) generalized gravity torques at ``q`` [N m]: what the joints must hold against
        the links' weight (zero for the planar base joints)."""
        arr = self.check_q(q)
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, arr))

    def fk_and_jacobian(self, q: ArrayLike, frames: list[str]) -> list[tuple[Array, Array]]:
        """Poses and Jacobians of several frames from one kinematics pass."""
        arr = self.check_q(q)
        ids = [self.frame_id(f) for f in frames]
        pin.computeJointJacobians(self.model, self.data, arr)
        pin.updateFramePlacements(self.model, self.data)
        out = []
        for fid in ids:
            J = pin.getFrameJacobian(self.model, self.data, fid, pin.LOCAL_WORLD_ALIGNED)
            out.append((np.array(self.data.oMf[fid].homogeneous), np.array(J)))
        return out

    def frame_poses(self, q: ArrayLike, frames: list[str]) -> list[Array]:
        """(4, 4) poses of several frames in the world from one kinematics pass."""
        arr = self.check_q(q)
        ids = [self.frame_id(f) for f in frames]
        pin.forwardKinematics(self.model, self.data, arr)
        # Only the frames asked for (a third of the cost of placing all of them).
        return [
            np.array(pin.updateFramePlacement(self.model, self.data, fid).homogeneous)
            for fid in ids
        ]

    def base_pose(self, q: ArrayLike) -> Array:
        """(x, y, yaw) of base_link."""
        return self.check_q(q)[:3].copy()

    def summary(self) -> dict[str, object]:
        """A description of the model: joints, limits, frames, base."""
        lim = self.limits
        return {
            "name": self.name,
            "variant": self.description.variant,
            "base": self.base.kind,
            "nq": self.nq,
            "mount": {
                "xyz": list(self.description.mount.xyz),
                "rpy": list(self.description.mount.rpy),
            },
            "joints": [
                {
                    "name": n,
                    "lower": None if not np.isfinite(lim.lower[i]) else float(lim.lower[i]),
                    "upper": None if not np.isfinite(lim.upper[i]) else float(lim.upper[i]),
                    "velocity": float(lim.velocity[i]),
                }
                for i, n in enumerate(self.joint_names)
            ],
            "frames": self.frames,
            "ee_frame": self.ee_frame,
            "payload_kg": self.payload_kg,
        }


def load_robot(
    name: str = "dingo_gen3lite",
    mount: Mount | dict[str, object] | None = None,
    arm_velocity_rad_s: float | None = None,
) -> RobotModel:
    """Load a robot model by name (one of ``common.description.ROBOT_NAMES``).

    Args:
        name: ``dingo_gen3lite`` (Dingo-O + arm), ``dingo_gen3lite_diff`` (differential base +
            arm), ``dingo_sensors`` (sensors only, as d3/d4), ``dingo_sensors_diff``.
        mount: arm mount pose in ``base_link`` (default (0.16, 0, 0.20) m, identity rotation);
            a :class:`~common.description.Mount` or a dict with ``xyz`` / ``rpy``.
        arm_velocity_rad_s: per-joint arm velocity limit (default 0.5 rad/s).
    """
    if name not in ROBOT_NAMES:
        raise UnknownNameError(f"unknown robot {name!r}; known robots are {list(ROBOT_NAMES)}")
    if isinstance(mount, dict):
        try:
            mount = Mount.model_validate(mount)
        except ValueError as exc:
            raise InvalidInputError(f"mount {mount!r} is not valid: {exc}") from None
    kwargs: dict[str, float] = (
        {} if arm_velocity_rad_s is None else {"arm_velocity_rad_s": arm_velocity_rad_s}
    )
    return RobotModel(build_description(name, mount=mount, **kwargs))


def home_configuration(robot: RobotModel) -> Array:
    """The robot's neutral configuration with the arm (if it has one) at :data:`HOME_ARM_RAD`."""
    q = robot.neutral()
    if robot.has_arm:
        q[3:9] = HOME_ARM_RAD
    return q
