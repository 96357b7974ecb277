"""A robot whose drivers are ROS 2 nodes, as the agent sees it: the topic configuration (names,
types, namespacing, validated), the conversion of ROS 2 Jazzy messages to a
:class:`~agents.driver.DriverState` and of a :class:`~agents.driver.DriverCommand` to ROS 2
messages, and the check of the ROS graph for the robot's topics.

A pure core: CDR bytes, messages and the time in, typed results out, no transport.
``agents/ros2_driver.py`` feeds it from Zenoh in rmw_zenoh's format (``comanip/ros2_wire.py``);
``sim/ros2_view.py`` uses the same configuration for the simulator's side of the topics.

Defaults are those of the Dingo-O (Clearpath) and the Gen3 Lite (``ros2_kortex`` with
ros2_control forward controllers), relative to the robot's namespace (``/<id>`` by default):

=================  ===================================  =========================================
role               topic                                type
=================  ===================================  =========================================
joint states (in)  ``joint_states``                     ``sensor_msgs/msg/JointState``
odometry (in)      ``odom``                             ``nav_msgs/msg/Odometry``
base (out)         ``cmd_vel``                          ``geometry_msgs/msg/Twist`` (or Stamped)
arm (out)          ``joint_velocity_controller/commands``  ``std_msgs/msg/Float64MultiArray`` (or
                                                        a position controller's, or a
                                                        ``trajectory_msgs/msg/JointTrajectory``)
gripper (out)      ``gripper_controller/commands``      ``std_msgs/msg/Float64MultiArray``
=================  ===================================  =========================================

Names resolve as ROS resolves them: a relative name under the namespace, an absolute one
(``/joint_states``) as it is. A state goes out with each joint-state message (each odometry
message for a robot without an arm), with the latest odometry; its ``received_wall_s`` is that
of the older of the two, so that either topic going quiet trips the agent's watchdog.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, StrEnum
from typing import Any

import numpy as np

from agents.driver import DriverCommand, DriverState, ScanReading
from agents.ros2_settings import (
    ROBOT_PLACEHOLDER,
    ArmInterface,
    BaseInterface,
    GripperInterface,
    Ros2DriverSettings,
    ScanInterface,
)
from comanip.ros2_bridge_core import (
    JOINT_STATE,
    ODOMETRY,
    POINT_CLOUD2,
    POINT_FIELD_FLOAT32,
    Outgoing,
    TopicSpec,
    yaw_of,
)
from comanip.ros2_wire import (
    EntityKind,
    GraphEntity,
    QosProfile,
    TypeStore,
    WireError,
    check_topic,
    dds_type_name,
    split_time,
)
from common.description import GRIPPER_FINGER_RANGE_RAD, build_description
from common.errors import ComanipError, InvalidInputError
from common.keys import check_name

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
SCAN_TYPES = {ScanInterface.POINT_CLOUD2: POINT_CLOUD2, ScanInterface.LASER_SCAN: LASER_SCAN}
# A robot driver's topics: keep last 10 (ros2_control's and Clearpath's publishers' depth).
DRIVER_QOS = QosProfile(depth=10)


class Role(Enum):
    """What a topic is for the driver."""

    JOINT_STATES = "joint_states"
    ODOM = "odom"
    CMD_VEL = "cmd_vel"
    ARM = "arm"
    GRIPPER = "gripper"
    SCAN = "scan"


INPUTS = (Role.JOINT_STATES, Role.ODOM, Role.SCAN)


class InputReject(StrEnum):
    """Why a ROS message was dropped (the reject counter's reason)."""

    BAD_CDR = "bad_cdr"
    MISSING_JOINT = "missing_joint"
    BAD_SIZE = "bad_size"
    NOT_FINITE = "not_finite"
    UNSUPPORTED = "unsupported"  # e.g. a big-endian point cloud, one without float32 x, y, z


class InputRejectedError(ComanipError):
    def __init__(self, reason: InputReject, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class GraphProblem(StrEnum):
    """What the ROS graph lacks for one of the robot's topics."""

    NO_PUBLISHER = "no publisher"
    NO_SUBSCRIPTION = "no subscription"
    WRONG_TYPE = "wrong type"


@dataclass(frozen=True)
class DriverTopic:
    """One of the robot's topics, resolved: who publishes it is the robot (an input of the
    agent) or the agent (an output)."""

    role: Role
    topic: str
    ros_type: str

    @property
    def is_input(self) -> bool:
        return self.role in INPUTS

    @property
    def spec(self) -> TopicSpec:
        """The agent's endpoint on it: a subscription of an input, a publisher of an output."""
        kind = EntityKind.SUBSCRIPTION if self.is_input else EntityKind.PUBLISHER
        return TopicSpec(self.topic, self.ros_type, DRIVER_QOS, kind)


@dataclass(frozen=True)
class Ros2RobotTopics:
    """A robot's ROS 2 interface, resolved and validated from :class:`Ros2DriverSettings`."""

    robot_id: str
    domain_id: int
    namespace: str
    topics: tuple[DriverTopic, ...]
    arm_joints: tuple[str, ...]
    gripper_joint: str | None
    twist_dim: int
    settings: Ros2DriverSettings

    def topic(self, role: Role) -> DriverTopic | None:
        return next((t for t in self.topics if t.role is role), None)


def resolve_name(namespace: str, name: str, what: str) -> str:
    """``name`` resolved in ``namespace`` (ROS: a relative name goes under the namespace)."""
    if name.startswith("~"):
        raise InvalidInputError(f"ros2 {what} {name!r} is not valid: private names (~) are not")
    full = name if name.startswith("/") else f"{namespace.rstrip('/')}/{name}"
    try:
        return check_topic(full)
    except WireError:
        raise InvalidInputError(
            f"ros2 {what} {name!r} (resolved {full!r}) is not valid: give a ROS name, "
            "[/]token[/token...], tokens of [A-Za-z0-9_] not starting with a digit"
        ) from None


def robot_topics(robot_id: str, robot_model: str, settings: Ros2DriverSettings) -> Ros2RobotTopics:
    """The robot's topics, types and joint names, or InvalidInputError naming what is wrong."""
    check_name(robot_id)
    desc = build_description(robot_model)
    ns = settings.namespace.replace(ROBOT_PLACEHOLDER, robot_id)
    ns = "/" if ns in ("", "/") else resolve_name("/", ns, "namespace")
    has_arm = any(j.group == "arm" for j in desc.actuated_joints)
    model_arm = tuple(j.name for j in desc.actuated_joints if j.group == "arm")
    arm = settings.arm_joints if settings.arm_joints is not None else model_arm
    if has_arm and len(arm) != len(model_arm):
        raise InvalidInputError(
            f"ros2 arm_joints {list(arm)} is not valid for {robot_model}: give "
            f"{len(model_arm)} names (the model's are {list(model_arm)})"
        )
    grip = settings.gripper_joint
    if grip is None and desc.gripper_joints:
        grip = desc.gripper_joints[0].name
    base_type = TWIST if settings.base_interface is BaseInterface.TWIST else TWIST_STAMPED
    arm_type = (
        JOINT_TRAJECTORY
        if settings.arm_interface is ArmInterface.TRAJECTORY
        else FLOAT64_MULTI_ARRAY
    )
    topics = [
        DriverTopic(Role.ODOM, resolve_name(ns, settings.odom, "odom"), ODOMETRY),
        DriverTopic(Role.CMD_VEL, resolve_name(ns, settings.cmd_vel, "cmd_vel"), base_type),
    ]
    if has_arm:
        topics += [
            DriverTopic(
                Role.JOINT_STATES,
                resolve_name(ns, settings.joint_states, "joint_states"),
                JOINT_STATE,
            ),
            DriverTopic(Role.ARM, resolve_name(ns, settings.arm_command, "arm_command"), arm_type),
        ]
        if settings.gripper_interface is GripperInterface.POSITION and grip is not None:
            topics.append(
                DriverTopic(
                    Role.GRIPPER,
                    resolve_name(ns, settings.gripper_command, "gripper_command"),
                    FLOAT64_MULTI_ARRAY,
                )
            )
    if settings.scan_interface is not ScanInterface.NONE:
        topics.append(
            DriverTopic(
                Role.SCAN,
                resolve_name(ns, settings.scan, "scan"),
                SCAN_TYPES[settings.scan_interface],
            )
        )
    names = [t.topic for t in topics]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InvalidInputError(f"ros2 topics {dup} are given for more than one role")
    return Ros2RobotTopics(
        robot_id=robot_id,
        domain_id=settings.domain_id,
        namespace=ns,
        topics=tuple(topics),
        arm_joints=tuple(arm) if has_arm else (),
        gripper_joint=grip if has_arm else None,
        twist_dim=desc.base.twist_dim,
        settings=settings,
    )


@dataclass(frozen=True)
class MissingTopic:
    topic: DriverTopic
    problem: GraphProblem
    detail: str = ""

    def __str__(self) -> str:
        text = f"{self.topic.topic} ({self.topic.ros_type}): {self.problem.value}"
        if self.problem is GraphProblem.WRONG_TYPE:
            return f"{text}: {self.detail}"
        return f"{text} in any node of the ROS graph"


def check_graph(
    topics: Ros2RobotTopics, graph: list[GraphEntity], types: TypeStore, own_zid: str = ""
) -> list[MissingTopic]:
    """What the graph (every liveliness token of the domain) lacks for the robot: a publisher
    of each input, a subscription of each output, of the type (and type hash) the agent uses.
    Entities of the session ``own_zid`` (the agent's own) do not count."""
    out: list[MissingTopic] = []
    for t in topics.topics:
        want = EntityKind.PUBLISHER if t.is_input else EntityKind.SUBSCRIPTION
        peers = [
            e
            for e in graph
            if e.kind is want
            and e.topic == t.topic
            and e.domain_id == topics.domain_id
            and e.zid != own_zid
        ]
        if not peers:
            problem = GraphProblem.NO_PUBLISHER if t.is_input else GraphProblem.NO_SUBSCRIPTION
            out.append(MissingTopic(t, problem))
            continue
        dds, hash_ = dds_type_name(t.ros_type), types.type_hash(t.ros_type)
        if not any(e.dds_type == dds and e.type_hash == hash_ for e in peers):
            seen = sorted({f"{e.dds_type} {e.type_hash[:14]}…" for e in peers})
            out.append(
                MissingTopic(
                    t,
                    GraphProblem.WRONG_TYPE,
                    f"the graph has it as {seen}, the agent needs {dds} {hash_[:14]}… "
                    f"(ROS 2 Jazzy)",
                )
            )
    return out


def shared_inputs(
    topics: Ros2RobotTopics, graph: list[GraphEntity], own_zid: str = ""
) -> dict[str, list[str]]:
    """The input topics that more than one node publishes, with those nodes' names: samples of
    each would be taken as the robot's (``comanip ros2-bridge`` in the same domain publishes
    ``/<id>/joint_states`` and ``/<id>/odom`` of the agents' states)."""
    out: dict[str, list[str]] = {}
    for t in topics.topics:
        if not t.is_input:
            continue
        nodes = sorted(
            {
                f"{e.namespace.rstrip('/')}/{e.node_name}"
                for e in graph
                if e.kind is EntityKind.PUBLISHER
                and e.topic == t.topic
                and e.domain_id == topics.domain_id
                and e.zid != own_zid
            }
        )
        if len(nodes) > 1:
            out[t.topic] = nodes
    return out


def stamp_of(t: Any) -> float:
    """A builtin_interfaces/msg/Time in seconds."""
    return float(t.sec) + 1e-9 * float(t.nanosec)


def _finite(values: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(values)):
        raise InputRejectedError(InputReject.NOT_FINITE, f"{what} {values.tolist()} is not finite")
    return values


def cloud_points(msg: Any) -> np.ndarray:
    """The finite (N, 3) float32 points of a PointCloud2 with float32 x, y, z fields."""
    fields = {f.name: f for f in msg.fields}
    bad = [
        a
        for a in "xyz"
        if a not in fields or fields[a].datatype != POINT_FIELD_FLOAT32 or fields[a].count != 1
    ]
    if bad or msg.is_bigendian:
        raise InputRejectedError(
            InputReject.UNSUPPORTED,
            f"point cloud with fields {sorted(fields)} (big-endian: {msg.is_bigendian}): give "
            "little-endian float32 x, y, z",
        )
    n, step = int(msg.width) * int(msg.height), int(msg.point_step)
    data = np.asarray(msg.data, dtype=np.uint8)
    offsets = [int(fields[a].offset) for a in "xyz"]
    if step < 12 or max(offsets) + 4 > step or data.size < n * step:
        raise InputRejectedError(
            InputReject.BAD_SIZE,
            f"{data.size} bytes for {n} points of {step} bytes (x, y, z at {offsets})",
        )
    rows = data[: n * step].reshape(n, step)
    pts = np.stack(
        [np.ascontiguousarray(rows[:, o : o + 4]).view("<f4").ravel() for o in offsets], axis=1
    )
    return pts[np.all(np.isfinite(pts), axis=1)]


def laser_points(msg: Any) -> np.ndarray:
    """The (N, 3) float32 points of a LaserScan's ranges within its range limits, in its
    plane (z = 0)."""
    r = np.asarray(msg.ranges, dtype=np.float64)
    a = msg.angle_min + msg.angle_increment * np.arange(r.size)
    ok = np.isfinite(r) & (r >= msg.range_min) & (r <= msg.range_max)
    r, a = r[ok], a[ok]
    return np.stack([r * np.cos(a), r * np.sin(a), np.zeros(r.size)], axis=1).astype(np.float32)


@dataclass(frozen=True)
class _Odometry:
    stamp: float
    received_wall_s: float
    pose: np.ndarray  # (3,) x, y, yaw in the odometry frame
    twist: np.ndarray  # (3,) v_x, v_y, omega_z in the base frame


@dataclass(frozen=True)
class _Joints:
    stamp: float
    received_wall_s: float
    q: np.ndarray
    dq: np.ndarray
    effort: np.ndarray | None
    gripper_position_rad: float
    gripper_effort: float


class Ros2DriverCore:
    """The latest odometry and joints, the states they make, and the messages of a command."""

    def __init__(self, topics: Ros2RobotTopics, types: TypeStore) -> None:
        self.topics = topics
        self.types = types
        self.has_arm = bool(topics.arm_joints)
        self._odom: _Odometry | None = None
        self._joints: _Joints | None = None
        self._hold: np.ndarray | None = None  # the arm's target while it holds (positions)
        m = types.message
        self._Twist, self._Vector3 = m(TWIST), m("geometry_msgs/msg/Vector3")
        self._TwistStamped, self._Header = m(TWIST_STAMPED), m("std_msgs/msg/Header")
        self._Time, self._Duration = (
            m("builtin_interfaces/msg/Time"),
            m("builtin_interfaces/msg/Duration"),
        )
        self._Array, self._Layout = m(FLOAT64_MULTI_ARRAY), m("std_msgs/msg/MultiArrayLayout")
        self._Trajectory = m(JOINT_TRAJECTORY)
        self._Point = m("trajectory_msgs/msg/JointTrajectoryPoint")
        self._role_of = {t.topic: t for t in topics.topics}

    # --- ROS in ---------------------------------------------------------------------------
    def on_sample(self, role: Role, raw: bytes, received_wall_s: float) -> DriverState | None:
        """An input's CDR: the state it completes, if any (InputRejectedError if unusable)."""
        t = self.topics.topic(role)
        assert t is not None and t.is_input
        try:
            msg = self.types.deserialize(raw, t.ros_type)
        except WireError as exc:
            raise InputRejectedError(InputReject.BAD_CDR, exc.detail) from None
        if role is Role.ODOM:
            return self.on_odometry(msg, received_wall_s)
        if role is Role.JOINT_STATES:
            return self.on_joint_state(msg, received_wall_s)
        raise ValueError(f"{role} is not a state topic: give its samples to on_scan")

    def on_scan(self, raw: bytes) -> ScanReading:
        """A lidar sweep's CDR: its finite points in the sensor's frame."""
        t = self.topics.topic(Role.SCAN)
        assert t is not None
        try:
            msg = self.types.deserialize(raw, t.ros_type)
        except WireError as exc:
            raise InputRejectedError(InputReject.BAD_CDR, exc.detail) from None
        pts = cloud_points(msg) if t.ros_type == POINT_CLOUD2 else laser_points(msg)
        return ScanReading(stamp_of(msg.header.stamp), msg.header.frame_id, pts)

    def on_odometry(self, msg: Any, received_wall_s: float) -> DriverState | None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        quat = _finite(np.array([q.x, q.y, q.z, q.w], dtype=float), "odometry orientation")
        norm = float(np.linalg.norm(quat))
        if norm < 1e-6:
            raise InputRejectedError(InputReject.NOT_FINITE, "odometry orientation is zero")
        quat /= norm
        pose = _finite(np.array([p.x, p.y, yaw_of(*quat)], dtype=float), "odometry pose")
        tw = msg.twist.twist
        twist = _finite(
            np.array([tw.linear.x, tw.linear.y, tw.angular.z], dtype=float), "odometry twist"
        )
        self._odom = _Odometry(stamp_of(msg.header.stamp), received_wall_s, pose, twist)
        return None if self.has_arm else self.state()

    def on_joint_state(self, msg: Any, received_wall_s: float) -> DriverState | None:
        names = list(msg.name)
        pos = np.asarray(msg.position, dtype=float)
        vel = np.asarray(msg.velocity, dtype=float)
        eff = np.asarray(msg.effort, dtype=float)
        if (
            len(pos) != len(names)
            or len(vel) not in (0, len(names))
            or len(eff)
            not in (
                0,
                len(names),
            )
        ):
            raise InputRejectedError(
                InputReject.BAD_SIZE,
                f"{len(names)} names, {len(pos)} positions, {len(vel)} velocities, "
                f"{len(eff)} efforts",
            )
        index = {n: i for i, n in enumerate(names)}
        arm = self.topics.arm_joints
        missing = [j for j in arm if j not in index]
        if missing:
            raise InputRejectedError(
                InputReject.MISSING_JOINT, f"joints {missing} are not in {names}"
            )
        idx = np.array([index[j] for j in arm], dtype=int)
        q = _finite(pos[idx], "joint positions")
        dq = _finite(vel[idx], "joint velocities") if len(vel) else np.zeros(len(arm))
        effort = _finite(eff[idx], "joint efforts") if len(eff) else None
        gi = index.get(self.topics.gripper_joint or "")
        grip_q = float(pos[gi]) if gi is not None and math.isfinite(pos[gi]) else 0.0
        grip_f = float(eff[gi]) if gi is not None and len(eff) and math.isfinite(eff[gi]) else 0.0
        self._joints = _Joints(
            stamp_of(msg.header.stamp), received_wall_s, q, dq, effort, grip_q, grip_f
        )
        return self.state()

    def state(self) -> DriverState | None:
        """The robot's state from the latest odometry and joints (None before both)."""
        o, j = self._odom, self._joints
        if o is None or (self.has_arm and j is None):
            return None
        yaw = float(o.pose[2])
        c, s = math.cos(yaw), math.sin(yaw)
        vx, vy, wz = o.twist
        base_rates = np.array([c * vx - s * vy, s * vx + c * vy, wz])
        twist = o.twist if self.topics.twist_dim == 3 else np.array([vx, wz])
        if j is None:
            return DriverState(
                o.stamp, o.received_wall_s, o.pose.copy(), base_rates, twist, 0.0, 0.0
            )
        return DriverState(
            stamp=j.stamp,
            received_wall_s=min(o.received_wall_s, j.received_wall_s),
            q=np.concatenate([o.pose, j.q]),
            dq=np.concatenate([base_rates, j.dq]),
            base_twist=twist,
            gripper_position_rad=j.gripper_position_rad,
            gripper_effort=j.gripper_effort,
            arm_effort=j.effort,
        )

    # --- ROS out --------------------------------------------------------------------------
    def command(self, cmd: DriverCommand, stamp: float) -> list[Outgoing]:
        """The messages of a command: the base's twist, the arm's command (a velocity, or a
        position target: the command's own, or the measured joints led by the velocity; a hold
        keeps the target it started with) and the gripper's, when it has one. Feed-forward
        torques and compliance have no ros2_control forward topic and are not sent."""
        out = [self._base(cmd.base_twist, stamp)]
        if not self.has_arm:
            return out
        arm = self._arm(cmd)
        if arm is not None:
            out.append(arm)
        grip = self.topics.topic(Role.GRIPPER)
        if grip is not None and cmd.gripper is not None:
            lo, hi = GRIPPER_FINGER_RANGE_RAD
            # A force-mode squeeze closes the finger as far as it goes (the gripper's own
            # current limit stands for the effort).
            value = cmd.gripper.value if cmd.gripper.mode == "position" else hi
            out.append(Outgoing(grip.topic, grip.ros_type, self._array([min(max(value, lo), hi)])))
        return out

    def stop(self, stamp: float) -> list[Outgoing]:
        """Stop the base and hold the arm where it is."""
        return self.command(
            DriverCommand(np.zeros(self.topics.twist_dim), np.zeros(0), None, hold_arm=True), stamp
        )

    def _base(self, twist: np.ndarray, stamp: float) -> Outgoing:
        v = [float(x) for x in twist]
        vx, vy, wz = (v[0], v[1], v[2]) if len(v) == 3 else (v[0], 0.0, v[1])
        msg = self._Twist(
            linear=self._Vector3(x=vx, y=vy, z=0.0), angular=self._Vector3(x=0.0, y=0.0, z=wz)
        )
        t = self.topics.topic(Role.CMD_VEL)
        assert t is not None
        if t.ros_type == TWIST_STAMPED:
            msg = self._TwistStamped(header=self._header(stamp, "base_link"), twist=msg)
        return Outgoing(t.topic, t.ros_type, msg)

    def _arm(self, cmd: DriverCommand) -> Outgoing | None:
        t = self.topics.topic(Role.ARM)
        assert t is not None
        n = len(self.topics.arm_joints)
        iface = self.topics.settings.arm_interface
        lead = self.topics.settings.position_lead_s
        q_now = self._joints.q if self._joints is not None else None
        vel = cmd.arm_velocity if cmd.arm_velocity.size == n else np.zeros(n)
        if cmd.hold_arm:
            vel = np.zeros(n)
            if self._hold is None:
                self._hold = q_now.copy() if q_now is not None else None
            target = self._hold
        else:
            self._hold = None
            if cmd.arm_position is not None:
                target = np.asarray(cmd.arm_position, dtype=float)
                if q_now is not None and iface is ArmInterface.VELOCITY:
                    vel = (target - q_now) / lead
            else:
                target = q_now + lead * vel if q_now is not None else None
        if iface is ArmInterface.VELOCITY:
            return Outgoing(t.topic, t.ros_type, self._array(vel))
        if target is None:
            return None  # no joints measured yet: no position to hold or lead from
        if iface is ArmInterface.POSITION:
            return Outgoing(t.topic, t.ros_type, self._array(target))
        point = self._Point(
            positions=np.asarray(target, dtype=float),
            velocities=np.asarray(vel, dtype=float),
            accelerations=np.zeros(0),
            effort=np.zeros(0),
            time_from_start=self._duration(lead),
        )
        msg = self._Trajectory(
            header=self._header(0.0, ""), joint_names=list(self.topics.arm_joints), points=[point]
        )
        return Outgoing(t.topic, t.ros_type, msg)

    # --- parts ----------------------------------------------------------------------------
    def _array(self, values: Any) -> Any:
        return self._Array(
            layout=self._Layout(dim=[], data_offset=0), data=np.asarray(values, dtype=np.float64)
        )

    def _time(self, t: float) -> Any:
        sec, nanosec = split_time(t)
        return self._Time(sec=sec, nanosec=nanosec)

    def _duration(self, t: float) -> Any:
        sec, nanosec = split_time(t)
        return self._Duration(sec=sec, nanosec=nanosec)

    def _header(self, t: float, frame: str) -> Any:
        return self._Header(stamp=self._time(t), frame_id=frame)
