"""Every message that crosses the network: pydantic v2 models, encoded with msgpack.

* Each message has ``schema`` (the version, :data:`SCHEMA_VERSION`) and ``stamp`` (sim time when a
  simulator runs, wall time otherwise) [s], and its ``TYPE`` tag travels with it.
* Arrays travel as raw little-endian bytes plus shape and dtype, never as lists.
* Anything from the network goes through :func:`decode`, which checks size, type tag, schema,
  shapes, finiteness (no NaN or inf anywhere) and value ranges, and raises
  :class:`MessageError` with the reason. Receivers count and log rejects with
  :class:`RejectCounter` and keep running.
"""

from __future__ import annotations

import logging
import math
import re
import threading
from collections import Counter
from collections.abc import Callable
from enum import StrEnum
from typing import (
    Annotated,
    Any,
    ClassVar,
    Literal,
    TypeAlias,
    TypeVar,
    cast,
    get_args,
    get_origin,
)

import msgpack
import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainSerializer,
    ValidationError,
    ValidationInfo,
    WithJsonSchema,
)

from common.errors import ComanipError

SCHEMA_VERSION = 5  # 2: Clock.dropped_s; 3: RobotState.pose_covariance; 4: RobotState.ee_load_n;
# 5: TaskSpec.priority, deadline_s and object_at, strategy auto and pinch, TaskInfo.eta and
# waiting, EventKind waiting and preempted
MAX_PAYLOAD_BYTES = 4 * 1024 * 1024
MAX_ARRAY_ELEMENTS = 200_000

log = logging.getLogger(__name__)


class MessageError(ComanipError):
    """A payload that is not a valid message. ``reason`` is a short machine-readable kind."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


# --- arrays -------------------------------------------------------------------------------

_DTYPES = {"<f8": np.float64, "<f4": np.float32, "<i4": np.int32, "<i8": np.int64, "|b1": np.bool_}


def _nd_validator(
    dtype: str, ndim: int | None, max_elements: int
) -> Callable[[Any, ValidationInfo], np.ndarray]:
    target = np.dtype(_DTYPES[dtype])

    def validate(v: Any, info: ValidationInfo) -> np.ndarray:
        wire = bool(info.context and info.context.get("wire"))
        if wire and not isinstance(v, dict):
            raise ValueError(
                f"array must travel as {{dtype, shape, data}} raw bytes, not {type(v).__name__}"
            )
        if isinstance(v, dict):
            try:
                src = np.dtype(_DTYPES[v["dtype"]])
                raw_shape, data = v["shape"], v["data"]
            except (KeyError, TypeError, ValueError):
                raise ValueError(
                    f"array must be {{dtype, shape, data}} with dtype in {list(_DTYPES)}"
                ) from None
            # A list of ints, exactly: "3" or [True] would iterate or convert to a shape.
            if not isinstance(raw_shape, list | tuple) or any(
                type(s) is not int for s in raw_shape
            ):
                raise ValueError(f"array shape {raw_shape!r} is not valid; give a list of ints")
            shape = tuple(raw_shape)
            if not isinstance(data, bytes | bytearray | memoryview):
                raise ValueError("array data must be bytes")
            if shape and min(shape) < 0:
                raise ValueError(f"array shape {shape} has a negative size")
            n = math.prod(shape)
            if n > max_elements:
                raise ValueError(f"array of {n} elements exceeds the limit of {max_elements}")
            if len(data) != n * src.itemsize:
                raise ValueError(
                    f"array data has {len(data)} bytes; shape {shape} needs {n * src.itemsize}"
                )
            # One copy: frombuffer views the payload, astype below makes it a writable array.
            arr = np.frombuffer(data, dtype=src).reshape(shape)
        else:
            arr = np.asarray(v)
            if arr.size > max_elements:
                raise ValueError(
                    f"array of {arr.size} elements exceeds the limit of {max_elements}"
                )
        if arr.dtype.kind not in "fiub" or (target.kind != "b" and arr.dtype.kind == "b"):
            raise ValueError(f"array dtype {arr.dtype} is not valid; expected {target}")
        arr = arr.astype(target.newbyteorder("="), copy=True)
        if ndim is not None and arr.ndim != ndim:
            raise ValueError(
                f"array has {arr.ndim} dimensions (shape {arr.shape}); expected {ndim}"
            )
        if target.kind == "f" and arr.size and not np.isfinite(arr).all():
            raise ValueError("array contains NaN or inf")
        return arr

    return validate


def _nd_serialize(dtype: str) -> Callable[[np.ndarray], dict[str, Any]]:
    def serialize(arr: np.ndarray) -> dict[str, Any]:
        a = np.ascontiguousarray(arr, dtype=np.dtype(_DTYPES[dtype]).newbyteorder("<"))
        return {"dtype": dtype, "shape": list(a.shape), "data": a.tobytes()}

    return serialize


def NDArray(
    dtype: str = "<f8", ndim: int | None = None, max_elements: int = MAX_ARRAY_ELEMENTS
) -> Any:
    """An array field: validated from raw bytes (or an array-like), serialized to raw bytes."""
    return Annotated[
        np.ndarray,
        BeforeValidator(_nd_validator(dtype, ndim, max_elements)),
        PlainSerializer(_nd_serialize(dtype), when_used="always"),
        WithJsonSchema({"type": "object", "description": f"array {dtype}"}),
    ]


def _nd(dtype: str, ndim: int | None) -> tuple[Any, ...]:
    return (
        BeforeValidator(_nd_validator(dtype, ndim, MAX_ARRAY_ELEMENTS)),
        PlainSerializer(_nd_serialize(dtype), when_used="always"),
        WithJsonSchema({"type": "object", "description": f"array {dtype}"}),
    )


_F64_1, _F64_2, _F64_3 = _nd("<f8", 1), _nd("<f8", 2), _nd("<f8", 3)
_F32_2, _B1_1, _F64_N = _nd("<f4", 2), _nd("|b1", 1), _nd("<f8", None)
# Explicit aliases, so that type checkers see numpy arrays.
F64: TypeAlias = Annotated[np.ndarray, _F64_N[0], _F64_N[1], _F64_N[2]]
Vec: TypeAlias = Annotated[np.ndarray, _F64_1[0], _F64_1[1], _F64_1[2]]
Mat: TypeAlias = Annotated[np.ndarray, _F64_2[0], _F64_2[1], _F64_2[2]]
Tensor3: TypeAlias = Annotated[np.ndarray, _F64_3[0], _F64_3[1], _F64_3[2]]
Points32: TypeAlias = Annotated[np.ndarray, _F32_2[0], _F32_2[1], _F32_2[2]]
BoolVec: TypeAlias = Annotated[np.ndarray, _B1_1[0], _B1_1[1], _B1_1[2]]

RobotId = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_\-]{0,63}$")]
Stamp = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
#: The largest push a goal may ask of an end effector [N] (a Gen3 Lite's continuous payload is
#: 0.5 kg; a squeeze of a few tens of newtons is within its joints' effort limits).
MAX_EE_FORCE_N = 40.0
# A press's reach either side of its reference along the tool axis [m]: a face stops the pads
# within it (``Goal.press_slack_m``).
PRESS_SLACK_M = 0.01


Finite = Annotated[float, Field(allow_inf_nan=False)]
Short = Annotated[str, Field(max_length=512)]


class Message(BaseModel):
    """Base of every network message."""

    model_config = ConfigDict(
        extra="forbid", arbitrary_types_allowed=True, allow_inf_nan=False, populate_by_name=True
    )
    TYPE: ClassVar[str] = "message"

    schema_: int = Field(default=SCHEMA_VERSION, alias="schema")
    stamp: Stamp = 0.0


def _check_len(arr: np.ndarray, allowed: tuple[int, ...], what: str) -> None:
    if arr.shape[0] not in allowed:
        raise ValueError(f"{what} has length {arr.shape[0]}; expected one of {allowed}")


# --- simulator / driver interface ----------------------------------------------------------


class Clock(Message):
    TYPE: ClassVar[str] = "clock"
    rate: Finite = 1.0  # achieved real-time factor over the last second
    paused: bool = False
    # Sim time a paced simulator has dropped since it started [s]: behind its schedule by more
    # than it may lag, it moves the schedule on instead of catching up (``sim.node.pace``), so
    # the sim clock ran this much less than wall time x rate.
    dropped_s: Finite = 0.0


class JointState(Message):
    """What a robot driver reports, at 100 Hz: encoders and odometry."""

    TYPE: ClassVar[str] = "joint_state"
    robot_id: RobotId
    q: Vec  # (nq,) base_x, base_y, base_yaw (odometry), arm joints
    dq: Vec  # (nq,) world-frame base rates, arm joint rates
    base_twist: Vec  # (3,) measured v_x, v_y, omega_z in the base frame
    wheel_speeds: Vec  # (4,) or (2,) [rad/s]
    arm_effort: Vec  # (6,) or (0,) [N m]
    gripper_position_rad: Finite = 0.0
    gripper_effort: Finite = 0.0  # driven finger effort [N m]
    # False once the driver's command timeout (the Dingo's cmd_vel_timeout) has stopped the
    # robot; the age of its last command [s] (0 before the first).
    command_fresh: bool = True
    command_age_s: Finite = 0.0


class GripperCommand(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    mode: Literal["position", "force"] = "position"
    # position: driven finger angle [rad] in [-0.09, 0.96] (0.96 closed).
    # force: close with at most this effort [N m] on the driven finger, in (0, 2].
    value: Finite = 0.0


class Command(Message):
    """A command to a robot driver. The driver stops the base and holds the arm when no command
    has arrived for 0.25 s (the Dingo's ``cmd_vel_timeout``)."""

    TYPE: ClassVar[str] = "command"
    robot_id: RobotId
    seq: int = Field(default=0, ge=0)
    base_twist: Vec  # (3,) v_x, v_y, omega (omni) or (2,) v, omega (differential), base frame
    arm_mode: Literal["velocity", "position", "hold"] = "velocity"
    arm: Vec = Field(default_factory=lambda: np.zeros(0))  # (6,) [rad/s] or [rad], or (0,)
    # (6,) feed-forward joint torques [N m] on top of the servos' (within the effort limits),
    # e.g. J' F to press on something with a force F; or (0,).
    arm_torque: Vec = Field(default_factory=lambda: np.zeros(0))
    # (6,) with position targets: a joint-space direction c along which the servos follow the
    # joints, so they add no force along it: at its own rate the driver keeps the targets'
    # offset from the measured joints orthogonal to c (c = K v, with K the servos' stiffness and
    # v the joint motion along a pressing axis, leaves the press on that axis to arm_torque
    # alone, however stale the joint reading the targets were computed from); or (0,).
    arm_compliance: Vec = Field(default_factory=lambda: np.zeros(0))
    gripper: GripperCommand | None = None

    def model_post_init(self, _ctx: Any) -> None:
        _check_len(self.base_twist, (2, 3), "base_twist")
        _check_len(self.arm, (0, 6), "arm")
        _check_len(self.arm_torque, (0, 6), "arm_torque")
        _check_len(self.arm_compliance, (0, 6), "arm_compliance")
        if self.arm_mode != "hold" and self.arm.shape[0] == 0 and self.arm_mode == "position":
            raise ValueError("arm_mode 'position' needs 6 joint targets")
        if self.arm_compliance.shape[0] and self.arm_mode != "position":
            raise ValueError(f"arm_compliance needs arm_mode 'position', not {self.arm_mode!r}")


class Scan(Message):
    """A lidar sweep: points in the sensor frame [m]."""

    TYPE: ClassVar[str] = "scan"
    robot_id: RobotId
    frame: Short = "lidar_link"
    points: Points32  # (N, 3)

    def model_post_init(self, _ctx: Any) -> None:
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"points have shape {self.points.shape}; expected (N, 3)")


class SnapshotRequest(Message):
    TYPE: ClassVar[str] = "snapshot_request"
    width: int = Field(default=640, ge=16, le=1920)
    height: int = Field(default=480, ge=16, le=1080)
    camera: Short = "overview"


class SnapshotReply(Message):
    TYPE: ClassVar[str] = "snapshot_reply"
    ok: bool
    reason: Short = ""
    png: bytes = b""


class ObjectTruth(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True, allow_inf_nan=False)
    object_id: RobotId
    pose: Vec  # (7,) x, y, z, qw, qx, qy, qz
    size: Vec  # (3,) full lengths [m]
    # Normal contact force on the box from each robot that touches it [N]: the squeeze as the
    # physics has it, against what the agents report (``RobotState.ee_force_n``).
    contact_forces_n: dict[RobotId, float] = Field(default_factory=dict, max_length=64)


class StaticContact(BaseModel):
    """A robot or a box that has touched a static obstacle (a shelf, a pillar, a wall) since the
    simulation started: the first time, how many control ticks it was in contact, and the
    deepest penetration the physics had."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    who: RobotId  # a robot id, or the box's name
    obstacle: Short  # the obstacle's name in the world file, or wall/<side>
    first_t: Finite
    ticks: Annotated[int, Field(ge=1)]
    max_depth_m: Annotated[float, Field(ge=0.0)]


class Truth(Message):
    """Simulator ground truth (for ``--oracle`` and reports only)."""

    TYPE: ClassVar[str] = "truth"
    objects: list[ObjectTruth] = Field(default_factory=list, max_length=64)
    robots: dict[str, list[float]] = Field(default_factory=dict)  # id -> [x, y, yaw]
    # Every contact with a static obstacle so far, one entry per (who, obstacle).
    static_contacts: list[StaticContact] = Field(default_factory=list, max_length=256)


# --- agent ---------------------------------------------------------------------------------


class RobotMode(StrEnum):
    """What an agent is doing (``RobotState.mode``); on the wire, its value as a string."""

    IDLE = "idle"
    MOVING = "moving"
    HOLDING = "holding"
    STOPPED = "stopped"
    FAULT = "fault"


class Variant(StrEnum):
    """A robot's build: a base with the arm, or the sensor-only base."""

    ARM = "arm"
    SENSORS = "sensors"


Mode = RobotMode


class RobotState(Message):
    TYPE: ClassVar[str] = "robot_state"
    robot_id: RobotId
    variant: Variant
    mode: RobotMode
    q: Vec
    dq: Vec
    base_twist: Vec
    gripper_position_rad: Finite = 0.0
    gripper_effort: Finite = 0.0
    # The force the end effector presses with now [N] (a goal's ee_force_n, once engaged).
    ee_force_n: Annotated[float, Field(ge=0.0, le=MAX_EE_FORCE_N)] = 0.0
    goal_id: Short = ""
    goal_reached: bool = False
    fault_reason: Short = ""
    mpc_rate_hz: Finite = 0.0
    rejected: int = Field(default=0, ge=0)  # network messages this agent has rejected so far
    # (9,) row-major covariance of q[:3] (x, y, yaw) when it is a localized estimate; (0,) when
    # it is raw odometry.
    pose_covariance: Vec = Field(default_factory=lambda: np.zeros(0))
    # (3,) the force the tool exerts on what it touches [N], world axes, measured from the arm's
    # joint efforts (agents.tool_load); (0,) without an arm or efforts. Its -z is the weight of
    # what it holds up, its component along the tool's z axis the squeeze.
    ee_load_n: Vec = Field(default_factory=lambda: np.zeros(0))

    def model_post_init(self, _ctx: Any) -> None:
        if self.pose_covariance.shape not in ((0,), (9,)):
            raise ValueError(
                f"pose_covariance has shape {self.pose_covariance.shape}; expected (9,) or (0,)"
            )
        if self.ee_load_n.shape not in ((0,), (3,)):
            raise ValueError(f"ee_load_n has shape {self.ee_load_n.shape}; expected (3,) or (0,)")


class Plan(Message):
    """An agent's predicted trajectory, published on every replan. ``stamp`` is the time of the
    first sample; ``times`` are absolute [s]."""

    TYPE: ClassVar[str] = "plan"
    robot_id: RobotId
    plan_id: int = Field(ge=0)
    goal_id: Short = ""
    times: Vec  # (K,)
    base: Mat  # (K, 3) x, y, yaw
    ee: Mat  # (K, 7) x, y, z, qw, qx, qy, qz, or (0, 7) without an arm
    sphere_centres: Tensor3  # (K, S, 3)
    sphere_radii: Vec  # (S,)
    eta_s: Finite = 0.0
    progress: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    goal_reached: bool = False
    # The peers' plans this plan accounts for: peer id -> plan id (-1: the peer's last state).
    peer_plans: dict[RobotId, int] = Field(default_factory=dict, max_length=64)

    def model_post_init(self, _ctx: Any) -> None:
        k = self.times.shape[0]
        if self.base.shape != (k, 3):
            raise ValueError(f"base has shape {self.base.shape}; expected ({k}, 3)")
        if self.ee.shape not in ((k, 7), (0, 7)):
            raise ValueError(f"ee has shape {self.ee.shape}; expected ({k}, 7) or (0, 7)")
        s = self.sphere_radii.shape[0]
        if self.sphere_centres.shape != (k, s, 3):
            raise ValueError(
                f"sphere_centres has shape {self.sphere_centres.shape}; expected ({k}, {s}, 3)"
            )
        if k > 1 and np.any(np.diff(self.times) <= 0):
            raise ValueError("plan times must increase")
        if np.any(self.sphere_radii < 0):
            raise ValueError("sphere radii must be >= 0")


#: A detection of a single face (no depth seen) carries this factor on its quality: alone it
#: does not place the box behind the face.
FACE_VIEW_QUALITY = 0.25


class ObjectDetection(Message):
    """A box fitted to a robot's lidar points, in the world frame."""

    TYPE: ClassVar[str] = "object_detection"
    robot_id: RobotId
    object_id: RobotId = "box"
    position: Vec  # (3,) centre x, y, z [m]
    yaw: Finite  # [rad], the box's long axis
    size: Vec  # (3,) length, width, height [m]
    covariance: Vec  # (4,) variances of x, y, z, yaw
    quality: Annotated[float, Field(ge=0.0, le=1.0)]
    n_points: int = Field(ge=0)


class GoalKind(StrEnum):
    """What a Goal asks of an agent."""

    BASE = "base"
    EE = "ee"
    TRAJECTORY = "trajectory"
    GRIPPER = "gripper"
    HOLD = "hold"
    STOP = "stop"


class Goal(Message):
    """A goal for one agent (the agent's goal queryable checks it and replies)."""

    TYPE: ClassVar[str] = "goal"
    goal_id: RobotId
    kind: GoalKind
    base_pose: Vec = Field(default_factory=lambda: np.zeros(0))  # (3,) x, y, yaw
    ee_pose: Vec = Field(default_factory=lambda: np.zeros(0))  # (7,)
    traj_times: Vec = Field(default_factory=lambda: np.zeros(0))  # (K,) absolute [s]
    traj_poses: Mat = Field(default_factory=lambda: np.zeros((0, 7)))  # (K, 7)
    traj_base: Mat = Field(default_factory=lambda: np.zeros((0, 3)))  # (K, 3) x, y, yaw, or (0, 3)
    gripper: GripperCommand | None = None
    arrive_at: Finite = 0.0  # planned arrival time [s], 0 = as soon as possible
    tolerance_m: Annotated[float, Field(gt=0.0, le=1.0)] = 0.01
    tolerance_rad: Annotated[float, Field(gt=0.0, le=3.2)] = 0.02
    speed_scale: Annotated[float, Field(gt=0.0, le=1.0)] = 1.0
    # Press along the tool's z axis with this force [N] while tracking (a squeeze on a box face):
    # the agent holds the arm compliantly on the ee reference and adds J' F.
    ee_force_n: Annotated[float, Field(ge=0.0, le=MAX_EE_FORCE_N)] = 0.0
    # ... and let the force rule along that axis this far either side of the reference [m]:
    # the pads may stop short of it on a nearer face, or go on past it, without the arm's
    # position stiffness pressing them on or pulling them back.
    press_slack_m: Annotated[float, Field(gt=0.0, le=0.1)] = PRESS_SLACK_M
    # Objects to keep clear of while getting there: rows (x, y, z, yaw, length, width, height),
    # e.g. the box a robot approaches but must not push.
    avoid_boxes: Mat = Field(default_factory=lambda: np.zeros((0, 7)))
    # The robots this one works with on one object (holding a box together): their arms may come
    # as near its own as the object between them makes them; the agent keeps clear of their
    # bases only.
    partners: list[RobotId] = Field(default_factory=list, max_length=8)

    def model_post_init(self, _ctx: Any) -> None:
        if (
            self.avoid_boxes.ndim != 2
            or self.avoid_boxes.shape[1] != 7
            or self.avoid_boxes.shape[0] > 16
        ):
            raise ValueError(
                f"avoid_boxes has shape {self.avoid_boxes.shape}; expected (B, 7), B <= 16"
            )
        if self.avoid_boxes.shape[0] and np.any(self.avoid_boxes[:, 4:] <= 0):
            raise ValueError("avoid_boxes sizes must be > 0")


class GoalReply(Message):
    TYPE: ClassVar[str] = "goal_reply"
    goal_id: Short
    accepted: bool
    reason: Short = ""


class BidRequest(Message):
    """Candidate grasp poses (world frame) to bid on, with the object's box for clearance."""

    TYPE: ClassVar[str] = "bid_request"
    request_id: RobotId
    poses: Mat  # (C, 7)
    object_position: Vec = Field(default_factory=lambda: np.zeros(3))  # (3,)
    object_yaw: Finite = 0.0
    object_size: Vec = Field(default_factory=lambda: np.zeros(3))  # (3,)
    # The push along the tool's z the grasp will ask at these poses and the least it accepts
    # [N] (0: none, a pinch): a stance whose arm cannot add the least to holding itself up is
    # no bid, and one that presses the whole push is preferred.
    press_force_n: float = Field(default=0.0, ge=0.0, le=MAX_EE_FORCE_N)
    press_min_force_n: float = Field(default=0.0, ge=0.0, le=MAX_EE_FORCE_N)
    # The approach stops this far back along each pose's approach [m], the base with it: the
    # stance keeps its clearance of the site's obstacles there too.
    staging_offset_m: float = Field(default=0.0, ge=0.0, le=0.5)

    def model_post_init(self, _ctx: Any) -> None:
        if self.press_min_force_n > self.press_force_n:
            raise ValueError(
                f"press_min_force_n {self.press_min_force_n} N exceeds press_force_n "
                f"{self.press_force_n} N; the least accepted push is at most the one asked"
            )
        if self.poses.ndim != 2 or self.poses.shape[1] != 7 or not 1 <= self.poses.shape[0] <= 64:
            raise ValueError(f"poses have shape {self.poses.shape}; expected (C, 7), 1 <= C <= 64")


class BidReply(Message):
    TYPE: ClassVar[str] = "bid_reply"
    request_id: Short
    robot_id: RobotId
    feasible: BoolVec  # (C,)
    eta_s: Vec  # (C,) estimated time to reach [s], inf-free: infeasible entries are -1
    q: Mat  # (C, nq) whole-body IK solutions
    reasons: list[Short] = Field(default_factory=list, max_length=64)


# --- coordinator and the user CLI ----------------------------------------------------------


class TaskOp(StrEnum):
    SUBMIT = "submit"
    LIST = "list"
    SHOW = "show"
    CANCEL = "cancel"
    FLEET = "fleet"


class TaskStatus(StrEnum):
    PENDING = "pending"
    ACTIVE = "active"
    HELD = "held"
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def terminal(self) -> bool:
        return self in (TaskStatus.DONE, TaskStatus.FAILED, TaskStatus.CANCELLED)


class EventKind(StrEnum):
    """The kind of a TaskEvent."""

    SUBMITTED = "submitted"
    ASSIGNED = "assigned"
    PHASE = "phase"
    REPLAN = "replan"
    HELD = "held"
    RESUMED = "resumed"
    FAILED = "failed"
    DONE = "done"
    CANCELLED = "cancelled"
    PROGRESS = "progress"
    ARRIVED = "arrived"
    WAITING = "waiting"  # perceived, waiting for free robots
    PREEMPTED = "preempted"  # its robots went to a more urgent task: pending again


# How the robots hold the box: flat palms on two opposite faces, or two-finger grasps.
# auto: the coordinator picks the team and grasp from the object (coordinator.teams); pinch:
# one robot closes its fingers across a narrow object.
GraspStrategy: TypeAlias = Literal["auto", "flat", "two-finger", "pinch"]


#: How near a task's ``object_at`` point a perceived object must be [m].
OBJECT_AT_RADIUS_M = 0.5


class TaskSpec(BaseModel):
    """A carry task as a user submits it."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True, allow_inf_nan=False)
    object_id: RobotId = "box1"
    goal: Vec  # (3,) x, y, yaw of the object at the end [m, m, rad]
    # Instead of a name: the perceived object nearest this site point (x, y) [m], within
    # OBJECT_AT_RADIUS_M, that no other task has (perception names objects as it finds them).
    object_at: tuple[Finite, Finite] | None = None
    strategy: GraspStrategy = "auto"
    robots: list[RobotId] = Field(
        default_factory=list, max_length=32
    )  # empty: the coordinator picks
    # The object's mass as the user declares it [kg] (None: not known); a grasp that cannot
    # hold it is refused at submission.
    mass_kg: float | None = Field(default=None, gt=0.0, le=100.0)
    # A more urgent task gets robots first and may take them from a lower priority's task
    # that does not hold its box (coordinator.partition).
    priority: int = Field(default=0, ge=-1000, le=1000)
    # Seconds after submission by which the task should be done (None: none); an earlier
    # deadline goes first among equal priorities, and a task still waiting for robots at its
    # deadline fails.
    deadline_s: float | None = Field(default=None, gt=0.0, le=86400.0)

    def model_post_init(self, _ctx: Any) -> None:
        if self.goal.shape != (3,):
            raise ValueError(f"goal has shape {self.goal.shape}; expected (3,) x, y, yaw")

    def as_json(self) -> dict[str, Any]:
        """Plain JSON types (the goal as a list), for the store and for ``--json`` output."""
        return {
            "object_id": self.object_id,
            **({} if self.object_at is None else {"object_at": list(self.object_at)}),
            "goal": [float(v) for v in self.goal],
            "strategy": self.strategy,
            "robots": list(self.robots),
            **({} if self.mass_kg is None else {"mass_kg": self.mass_kg}),
            **({} if self.priority == 0 else {"priority": self.priority}),
            **({} if self.deadline_s is None else {"deadline_s": self.deadline_s}),
        }


class TaskInfo(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True, allow_inf_nan=False)
    task_id: RobotId
    spec: TaskSpec
    status: TaskStatus
    phase: Short = ""
    robots: list[RobotId] = Field(default_factory=list, max_length=32)
    failure_reason: Short = ""
    created: Finite = 0.0
    updated: Finite = 0.0
    history: list[dict[str, Any]] = Field(default_factory=list, max_length=1000)
    # When the task's current leg should end [s, sim time]: the synchronized arrival at the
    # pre-grasps while approaching, the carry trajectory's end while lifting, carrying or
    # placing; None otherwise.
    eta: Finite | None = None
    # Why a pending task has no team yet (waiting for robots in other tasks), or "".
    waiting: Short = ""

    def as_json(self) -> dict[str, Any]:
        out = self.model_dump(exclude={"spec"})
        out["spec"] = self.spec.as_json()
        return out


class FleetEntry(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    robot_id: RobotId
    alive: bool
    variant: Short = ""
    mode: Short = ""
    fault_reason: Short = ""
    base_pose: list[Finite] = Field(default_factory=list, max_length=3)
    stamp: Finite = 0.0
    task_id: Short = ""


class TaskRequest(Message):
    TYPE: ClassVar[str] = "task_request"
    op: TaskOp
    task: TaskSpec | None = None
    task_id: Short = ""


class TaskReply(Message):
    TYPE: ClassVar[str] = "task_reply"
    ok: bool
    reason: Short = ""
    tasks: list[TaskInfo] = Field(default_factory=list, max_length=1000)
    fleet: list[FleetEntry] = Field(default_factory=list, max_length=256)
    rejected: int = Field(default=0, ge=0)  # network messages the coordinator has rejected


class TaskEvent(Message):
    """A phase change, replan, assignment, hold, failure or progress report of one task."""

    TYPE: ClassVar[str] = "task_event"
    task_id: RobotId
    kind: EventKind
    phase: Short = ""
    detail: Short = ""
    data: dict[str, float] = Field(default_factory=dict, max_length=64)


# --- codec ---------------------------------------------------------------------------------

M = TypeVar("M", bound=Message)
MESSAGE_TYPES: dict[str, type[Message]] = {}


def register(cls: type[M]) -> type[M]:
    """Make a message type known to :func:`decode_any` (every class here is registered)."""
    MESSAGE_TYPES[cls.TYPE] = cls
    return cls


for _cls in (
    Clock,
    JointState,
    Command,
    Scan,
    SnapshotRequest,
    SnapshotReply,
    Truth,
    RobotState,
    Plan,
    ObjectDetection,
    Goal,
    GoalReply,
    BidRequest,
    BidReply,
    TaskRequest,
    TaskReply,
    TaskEvent,
):
    register(_cls)


def construct_trusted(cls: type[M], **values: Any) -> M:
    """A message from values this process made itself, unvalidated (receivers validate), like
    ``cls.model_construct``; with every field given it skips model_construct's per-field
    default handling (a third of the cost of the simulator's 400 joint states a second)."""
    if values.keys() != cls.model_fields.keys():
        return cls.model_construct(**values)
    msg = cls.__new__(cls)
    object.__setattr__(msg, "__dict__", values)
    object.__setattr__(msg, "__pydantic_fields_set__", set(values))
    object.__setattr__(msg, "__pydantic_extra__", None)
    object.__setattr__(msg, "__pydantic_private__", None)
    if cls.__pydantic_post_init__:
        msg.model_post_init(None)
    return msg


def encode(msg: Message) -> bytes:
    fields = _flat_fields(type(msg))
    body = msg.model_dump(by_alias=True) if fields is None else _flat_body(msg, fields)
    body["type"] = msg.TYPE
    return msgpack.packb(body, use_bin_type=True)


def _flat_body(
    msg: BaseModel, fields: list[tuple[str, str, Callable[[Any], Any] | None]]
) -> dict[str, Any]:
    """The same map model_dump builds, without its machinery: the hot types are flat."""
    values = msg.__dict__
    return {
        alias: (values[name] if ser is None else ser(values[name])) for name, alias, ser in fields
    }


def _optional_model(ann: Any) -> type[BaseModel] | None:
    """``M`` of a field annotated ``M | None`` with ``M`` a flat model, else None."""
    args = get_args(ann)
    if len(args) != 2 or type(None) not in args:
        return None
    (m,) = (a for a in args if a is not type(None))
    if isinstance(m, type) and issubclass(m, BaseModel) and _flat_fields(m) is not None:
        return m
    return None


def _nested_serializer(model: type[BaseModel]) -> Callable[[Any], Any]:
    fields = _flat_fields(model)
    assert fields is not None

    def serialize(v: Any) -> Any:
        return None if v is None else _flat_body(v, fields)

    return serialize


_FLAT: dict[type[BaseModel], list[tuple[str, str, Callable[[Any], Any] | None]] | None] = {}
_PLAIN = (str, int, float, bool, bytes)


def _plain(ann: Any) -> bool:
    """Whether model_dump writes values of type ``ann`` as they are: str, int, float, bool,
    bytes, a Literal of those, or a dict of them."""
    origin = get_origin(ann)
    if origin is Annotated:
        return _plain(get_args(ann)[0])
    if origin is Literal:
        return True
    if isinstance(ann, type) and issubclass(ann, StrEnum):
        return True  # msgpack writes a str subclass as a string
    if origin is dict:
        return all(_plain(a) for a in get_args(ann))
    return ann in _PLAIN


def _flat_fields(
    cls: type[BaseModel],
) -> list[tuple[str, str, Callable[[Any], Any] | None]] | None:
    """(name, wire key, array serializer or None) of each field of a message type whose fields
    are all arrays or plain values (what :func:`encode` can write without ``model_dump``), or
    None for the other types (nested models, lists, optionals)."""
    if cls in _FLAT:
        return _FLAT[cls]
    out: list[tuple[str, str, Callable[[Any], Any] | None]] | None = []
    for name, info in cls.model_fields.items():
        # Our array serializers take the value only (see _nd_serialize).
        ser = cast(
            "Callable[[Any], Any] | None",
            next((m.func for m in info.metadata if isinstance(m, PlainSerializer)), None),
        )
        if ser is None and not _plain(info.annotation):
            nested = _optional_model(info.annotation)
            if nested is None:
                out = None
                break
            ser = _nested_serializer(nested)
        assert out is not None
        out.append((name, info.alias or name, ser))
    _FLAT[cls] = out
    return out


def _unpack(payload: bytes | bytearray | memoryview, max_bytes: int) -> dict[str, Any]:
    n = len(payload)
    if n > max_bytes:
        raise MessageError("too_large", f"payload of {n} bytes exceeds the limit of {max_bytes}")
    try:
        obj = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises several unrelated types on bad input
        raise MessageError("not_msgpack", f"{type(exc).__name__}: {exc}"[:200]) from None
    if not isinstance(obj, dict):
        raise MessageError("not_a_map", f"payload decodes to {type(obj).__name__}, not a map")
    return obj


def _validate(cls: type[M], obj: dict[str, Any]) -> M:
    tag = obj.pop("type", None)
    if tag != cls.TYPE:
        raise MessageError("wrong_type", f"type tag {tag!r}; expected {cls.TYPE!r}")
    schema = obj.get("schema")
    # An int, exactly: 1.0 and True compare equal to 1 but are not a schema version.
    if type(schema) is not int or schema != SCHEMA_VERSION:
        raise MessageError("wrong_schema", f"schema {schema!r}; this build speaks {SCHEMA_VERSION}")
    fast = _validate_fast(cls, obj)
    if fast is not None:
        return fast
    # No NaN or inf anywhere, free-form fields included (arrays are bytes, checked per field).
    stack: list[tuple[str, Any]] = list(obj.items())
    while stack:
        where, v = stack.pop()
        if isinstance(v, float) and not math.isfinite(v):
            raise MessageError("invalid", f"{where}: NaN or inf is not a valid number")
        if isinstance(v, dict):
            stack.extend((where, x) for x in v.values())
        elif isinstance(v, list):
            stack.extend((where, x) for x in v)
    try:
        return cls.model_validate(obj, context={"wire": True})
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ()))
        raise MessageError("invalid", f"{where}: {first.get('msg', '')}"[:300]) from None
    except (ValueError, TypeError) as exc:
        raise MessageError("invalid", str(exc)[:300]) from None


# --- fast path for the hot message types --------------------------------------------------
#
# Plans, robot states and joint states arrive at tens to hundreds of hertz per peer. For them
# :func:`_validate` first tries a direct check of the canonical wire form, the one
# :func:`encode` writes: every key a field of the message, every value of its field's exact
# type (float, int, str, bool, arrays as {dtype, shape, data} of the field's dtype), within the
# field's constraints, arrays finite and of the field's rank, then the message's own checks
# (``model_post_init``). Anything else -- a missing or unknown key, an int where a float
# belongs, any value out of range -- goes to the full pydantic validation, which accepts or
# rejects it exactly as before. So the fast path accepts a subset of what pydantic accepts, and
# builds the same message.

_Check = Callable[[Any], Any]  # returns the field's value, or raises _NotCanonicalError


class _NotCanonicalError(Exception):
    pass


def _float(lo: float = -math.inf, hi: float = math.inf) -> _Check:
    def check(v: Any) -> float:
        if type(v) is not float or not (lo <= v <= hi) or not math.isfinite(v):
            raise _NotCanonicalError
        return v

    return check


def _int(lo: int) -> _Check:
    def check(v: Any) -> int:
        if type(v) is not int or v < lo:
            raise _NotCanonicalError
        return v

    return check


def _bool(v: Any) -> bool:
    if type(v) is not bool:
        raise _NotCanonicalError
    return v


_ROBOT_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]{0,63}$")


def _robot_id(v: Any) -> str:
    if type(v) is not str or _ROBOT_ID.fullmatch(v) is None:
        raise _NotCanonicalError
    return v


def _short(v: Any) -> str:
    if type(v) is not str or len(v) > 512:
        raise _NotCanonicalError
    return v


def _enum(cls: type[StrEnum]) -> _Check:
    members = {m.value: m for m in cls}

    def check(v: Any) -> StrEnum:
        m = members.get(v) if type(v) is str else None
        if m is None:
            raise _NotCanonicalError
        return m

    return check


def _f64(ndim: int) -> _Check:
    itemsize = 8

    def check(v: Any) -> np.ndarray:
        if type(v) is not dict or len(v) != 3 or v.get("dtype") != "<f8":
            raise _NotCanonicalError
        shape, data = v.get("shape"), v.get("data")
        if type(shape) is not list or len(shape) != ndim or type(data) is not bytes:
            raise _NotCanonicalError
        n = 1
        for k in shape:
            if type(k) is not int or k < 0:
                raise _NotCanonicalError
            n *= k
        if n > MAX_ARRAY_ELEMENTS or len(data) != n * itemsize:
            raise _NotCanonicalError
        arr = np.frombuffer(data, dtype="<f8").astype(np.float64).reshape(shape)
        if n and not np.isfinite(arr).all():
            raise _NotCanonicalError
        return arr

    return check


_STAMP = _float(0.0)
_FINITE = _float()
_VEC, _MAT, _TENSOR3 = _f64(1), _f64(2), _f64(3)


def _literal(*values: str) -> _Check:
    allowed = frozenset(values)

    def check(v: Any) -> str:
        if type(v) is not str or v not in allowed:
            raise _NotCanonicalError
        return v

    return check


_GRIPPER_MODE = _literal("position", "force")


def _gripper(v: Any) -> GripperCommand | None:
    if v is None:
        return None
    if type(v) is not dict or len(v) != 2:
        raise _NotCanonicalError
    return GripperCommand.model_construct(
        mode=_GRIPPER_MODE(v.get("mode")), value=_FINITE(v.get("value"))
    )


def _peer_plans(v: Any) -> dict[str, int]:
    if type(v) is not dict or len(v) > 64:
        raise _NotCanonicalError
    for k, x in v.items():
        _robot_id(k)
        if type(x) is not int:
            raise _NotCanonicalError
    return v


# Per type: wire key -> (field name, check), and the keys that must be there.
_FAST_FIELDS: dict[type[Message], tuple[dict[str, tuple[str, _Check]], frozenset[str]]] = {
    Plan: (
        {
            "schema": ("schema_", _int(0)),
            "stamp": ("stamp", _STAMP),
            "robot_id": ("robot_id", _robot_id),
            "plan_id": ("plan_id", _int(0)),
            "goal_id": ("goal_id", _short),
            "times": ("times", _VEC),
            "base": ("base", _MAT),
            "ee": ("ee", _MAT),
            "sphere_centres": ("sphere_centres", _TENSOR3),
            "sphere_radii": ("sphere_radii", _VEC),
            "eta_s": ("eta_s", _FINITE),
            "progress": ("progress", _float(0.0, 1.0)),
            "goal_reached": ("goal_reached", _bool),
            "peer_plans": ("peer_plans", _peer_plans),
        },
        frozenset({"robot_id", "plan_id", "times", "base", "ee", "sphere_centres", "sphere_radii"}),
    ),
    RobotState: (
        {
            "schema": ("schema_", _int(0)),
            "stamp": ("stamp", _STAMP),
            "robot_id": ("robot_id", _robot_id),
            "variant": ("variant", _enum(Variant)),
            "mode": ("mode", _enum(RobotMode)),
            "q": ("q", _VEC),
            "dq": ("dq", _VEC),
            "base_twist": ("base_twist", _VEC),
            "gripper_position_rad": ("gripper_position_rad", _FINITE),
            "gripper_effort": ("gripper_effort", _FINITE),
            "ee_force_n": ("ee_force_n", _float(0.0, MAX_EE_FORCE_N)),
            "goal_id": ("goal_id", _short),
            "goal_reached": ("goal_reached", _bool),
            "fault_reason": ("fault_reason", _short),
            "mpc_rate_hz": ("mpc_rate_hz", _FINITE),
            "rejected": ("rejected", _int(0)),
            "pose_covariance": ("pose_covariance", _VEC),
            "ee_load_n": ("ee_load_n", _VEC),
        },
        frozenset({"robot_id", "variant", "mode", "q", "dq", "base_twist"}),
    ),
    Command: (
        {
            "schema": ("schema_", _int(0)),
            "stamp": ("stamp", _STAMP),
            "robot_id": ("robot_id", _robot_id),
            "seq": ("seq", _int(0)),
            "base_twist": ("base_twist", _VEC),
            "arm_mode": ("arm_mode", _literal("velocity", "position", "hold")),
            "arm": ("arm", _VEC),
            "arm_torque": ("arm_torque", _VEC),
            "arm_compliance": ("arm_compliance", _VEC),
            "gripper": ("gripper", _gripper),
        },
        frozenset({"robot_id", "base_twist"}),
    ),
    JointState: (
        {
            "schema": ("schema_", _int(0)),
            "stamp": ("stamp", _STAMP),
            "robot_id": ("robot_id", _robot_id),
            "q": ("q", _VEC),
            "dq": ("dq", _VEC),
            "base_twist": ("base_twist", _VEC),
            "wheel_speeds": ("wheel_speeds", _VEC),
            "arm_effort": ("arm_effort", _VEC),
            "gripper_position_rad": ("gripper_position_rad", _FINITE),
            "gripper_effort": ("gripper_effort", _FINITE),
            "command_fresh": ("command_fresh", _bool),
            "command_age_s": ("command_age_s", _FINITE),
        },
        frozenset({"robot_id", "q", "dq", "base_twist", "wheel_speeds", "arm_effort"}),
    ),
}


def _validate_fast(cls: type[M], obj: dict[str, Any]) -> M | None:
    """``cls`` from its canonical wire form, or None (then the full validation decides)."""
    spec = _FAST_FIELDS.get(cls)
    if spec is None:
        return None
    fields, required = spec
    values: dict[str, Any] = {}
    try:
        for key, v in obj.items():
            entry = fields.get(key)
            if entry is None:
                return None
            values[entry[0]] = entry[1](v)
    except _NotCanonicalError:
        return None
    if not required.issubset(obj):
        return None
    try:
        return cls.model_construct(**values)  # runs model_post_init, the message's own checks
    except (ValueError, TypeError, IndexError):
        return None


def decode(
    cls: type[M], payload: bytes | bytearray | memoryview, max_bytes: int = MAX_PAYLOAD_BYTES
) -> M:
    """Decode and validate a ``cls`` message, or raise :class:`MessageError`."""
    return _validate(cls, _unpack(payload, max_bytes))


def decode_any(
    payload: bytes | bytearray | memoryview, max_bytes: int = MAX_PAYLOAD_BYTES
) -> Message:
    obj = _unpack(payload, max_bytes)
    cls = MESSAGE_TYPES.get(str(obj.get("type")))
    if cls is None:
        raise MessageError("wrong_type", f"unknown type tag {obj.get('type')!r}")
    return _validate(cls, obj)


def check_stamp(msg: Message, now: float, max_age_s: float, max_future_s: float = 0.5) -> None:
    """Reject a stale or future-stamped message (``now`` on the same clock)."""
    if msg.stamp < now - max_age_s:
        raise MessageError(
            "stale", f"stamp {msg.stamp:.3f} is older than {max_age_s} s at {now:.3f}"
        )
    if msg.stamp > now + max_future_s:
        raise MessageError(
            "future", f"stamp {msg.stamp:.3f} is ahead of now {now:.3f} by > {max_future_s} s"
        )


class RejectCounter:
    """Counts and logs rejected network input, per key and reason. Thread-safe.

    Logging is rate-limited: the first ``log_first`` rejects of each (key, reason), then every
    ``log_every``-th."""

    def __init__(
        self, logger: logging.Logger | None = None, log_first: int = 5, log_every: int = 100
    ):
        self.log = logger or log
        self.counts: Counter[tuple[str, str]] = Counter()
        self.accepted = 0
        self._lock = threading.Lock()
        self.log_first, self.log_every = log_first, log_every

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def reject(self, key: str, reason: str, detail: str = "") -> None:
        with self._lock:
            self.counts[(key, reason)] += 1
            n = self.counts[(key, reason)]
        if n <= self.log_first or n % self.log_every == 0:
            self.log.warning("dropped message on %s (%s, #%d): %s", key, reason, n, detail)

    def by_reason(self) -> dict[str, int]:
        out: Counter[str] = Counter()
        with self._lock:
            for (_key, reason), n in self.counts.items():
                out[reason] += n
        return dict(out)

    def decode(
        self,
        cls: type[M],
        key: str,
        payload: bytes | bytearray | memoryview,
        max_bytes: int = MAX_PAYLOAD_BYTES,
    ) -> M | None:
        """Decode, or count and log the reject and return None."""
        try:
            msg = decode(cls, payload, max_bytes)
        except MessageError as exc:
            self.reject(key, exc.reason, exc.detail)
            return None
        with self._lock:
            self.accepted += 1
        return msg
