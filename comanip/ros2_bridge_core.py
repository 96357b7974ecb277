"""The fleet as ROS 2 sees it: comanip's messages turned into ROS 2 Jazzy messages (rosbags'
classes), and a RViz goal pose turned into a carry request.

A pure core: messages and the time in, typed results out (the messages to publish, the
topics of the node, the carry a goal pose asks for), no transport. ``comanip ros2-bridge``
(``comanip/ros2_bridge.py``) feeds it from Zenoh and sends what it returns in rmw_zenoh's
format (``comanip/ros2_wire.py``).

Frames (REP-105, each robot's prefixed by its id): ``map`` -> ``<id>/odom`` -> ``<id>/base_link``
-> ``<id>/tool`` on ``/tf``; the fixed frames ``<id>/base_link`` -> ``<id>/lidar_link`` and
``<id>/arm_base_link`` (the arm's mount) on ``/tf_static``. A RobotState carries the localized
pose, so ``map`` -> ``<id>/odom`` is the identity and ``<id>/odom`` -> ``<id>/base_link`` is that
pose. Stamps are comanip's (sim time when a simulator runs, like ``use_sim_time``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from comanip.ros2_wire import (
    Durability,
    EntityKind,
    QosProfile,
    Reliability,
    TypeStore,
    WireError,
    check_topic,
)
from common.errors import ComanipError
from common.keys import check_name
from common.messages import (
    Clock,
    EventKind,
    ObjectDetection,
    Plan,
    RobotState,
    Scan,
    TaskEvent,
    TaskOp,
    TaskRequest,
    TaskSpec,
)
from common.robot import RobotModel
from common.se3 import matrix_to_quat

MAP_FRAME = "map"
# A plan goes out with at most this many poses (RViz draws 50 as well as the MPC's 100s).
PLAN_POINTS = 50
# A robot's plans go out at most this often [s of wall time]: the MPC replans 50 times a second.
PLAN_PERIOD_S = 0.2
# The objects' markers go out at most this often [s of wall time], when something changed.
OBJECTS_PERIOD_S = 0.2
# A goal pose's quaternion may be this far from unit length (RViz's are unit to 1e-7).
QUAT_NORM_TOL = 1e-3

JOINT_STATE = "sensor_msgs/msg/JointState"
ODOMETRY = "nav_msgs/msg/Odometry"
PATH = "nav_msgs/msg/Path"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
LOG = "rcl_interfaces/msg/Log"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
CLOCK = "rosgraph_msgs/msg/Clock"
CLOCK_TOPIC = "/clock"
TF_STATIC_TOPIC = "/tf_static"
POINT_FIELD_FLOAT32 = 7  # sensor_msgs/msg/PointField datatype

STATE_QOS = QosProfile(depth=10)
TF_QOS = QosProfile(depth=100)  # tf2's broadcaster default
# tf2's StaticBroadcasterQoS: reliable, transient local, keep last 1 (a late subscriber gets the
# latest message from the publisher's cache).
TF_STATIC_QOS = QosProfile(durability=Durability.TRANSIENT_LOCAL, depth=1)
SCAN_QOS = QosProfile(depth=5)
EVENTS_QOS = QosProfile(depth=100)
GOAL_QOS = QosProfile(depth=10)
# rclcpp's ClockQoS (what a node's time source subscribes with): best effort, keep last 1.
CLOCK_QOS = QosProfile(reliability=Reliability.BEST_EFFORT, depth=1)

# rcl_interfaces/msg/Log levels.
LOG_INFO, LOG_WARN, LOG_ERROR = 20, 30, 40
EVENT_LEVELS: dict[EventKind, int] = {
    EventKind.FAILED: LOG_ERROR,
    EventKind.HELD: LOG_WARN,
    EventKind.CANCELLED: LOG_WARN,
}
# visualization_msgs/msg/Marker types and actions.
MARKER_ARROW, MARKER_CUBE, MARKER_SPHERE = 0, 1, 2
MARKER_ADD, MARKER_DELETEALL = 0, 3


class Source(StrEnum):
    """A robot's comanip input that the bridge takes only while a ROS topic made of it has a
    subscriber."""

    STATE = "state"
    PLAN = "plan"
    SCAN = "scan"
    CLOCK = "clock"  # the sim clock (the fleet's, not a robot's: its id is "")


class GoalReject(StrEnum):
    """Why a goal pose was dropped (the reject counter's reason)."""

    BAD_CDR = "bad_cdr"
    NOT_FINITE = "not_finite"
    BAD_QUATERNION = "bad_quaternion"
    WRONG_FRAME = "wrong_frame"
    UNKNOWN_OBJECT = "unknown_object"
    REFUSED = "refused"  # the coordinator said no


class GoalRejectedError(ComanipError):
    """A goal pose that does not become a carry; ``reason`` says why."""

    def __init__(self, reason: GoalReject, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class TopicSpec:
    """One publisher or subscription of the bridge's node."""

    topic: str
    ros_type: str
    qos: QosProfile
    kind: EntityKind = EntityKind.PUBLISHER


@dataclass(frozen=True)
class Outgoing:
    """A message for one topic."""

    topic: str
    ros_type: str
    message: Any


@dataclass
class Actions:
    """What the node does after an input: publish these messages."""

    publish: list[Outgoing] = field(default_factory=list)


def robot_topics(robot_id: str, scan: bool = False) -> list[TopicSpec]:
    r = f"/{check_name(robot_id)}"
    out = [
        TopicSpec(f"{r}/joint_states", JOINT_STATE, STATE_QOS),
        TopicSpec(f"{r}/odom", ODOMETRY, STATE_QOS),
        TopicSpec(f"{r}/plan", PATH, STATE_QOS),
        TopicSpec(f"{r}/tool_plan", PATH, STATE_QOS),
    ]
    if scan:
        out.append(TopicSpec(f"{r}/scan", POINT_CLOUD2, SCAN_QOS))
    return out


def bridge_endpoints(
    robots: list[str], scan: bool = False, fleet: bool = True, objects: tuple[str, ...] = ()
) -> list[TopicSpec]:
    """The bridge node's publishers and subscriptions: ``/tf``, each robot's topics and
    ``/tf_static``; with ``fleet`` also ``/clock``, the fleet's topics and a goal-pose input per
    object."""
    out = [TopicSpec("/tf", TF_MESSAGE, TF_QOS)]
    for rid in sorted(robots):
        out += robot_topics(rid, scan)
    if fleet:
        out += [
            TopicSpec("/comanip/objects", MARKER_ARRAY, STATE_QOS),
            TopicSpec("/comanip/events", LOG, EVENTS_QOS),
            TopicSpec(CLOCK_TOPIC, CLOCK, CLOCK_QOS),
        ]
        out += [
            TopicSpec(goal_topic(o), POSE_STAMPED, GOAL_QOS, EntityKind.SUBSCRIPTION)
            for o in sorted(objects)
        ]
    out.append(TopicSpec(TF_STATIC_TOPIC, TF_MESSAGE, TF_STATIC_QOS))
    return out


def goal_topic(object_id: str) -> str:
    return check_topic(f"/comanip/{check_name(object_id, 'object id')}/goal_pose")


def object_of_goal_topic(topic: str) -> str:
    """The object of a ``/comanip/<object>/goal_pose`` topic."""
    parts = topic.strip("/").split("/")
    if len(parts) != 3 or parts[0] != "comanip" or parts[2] != "goal_pose":
        raise GoalRejectedError(
            GoalReject.UNKNOWN_OBJECT, f"{topic!r} is not /comanip/<object>/goal_pose"
        )
    return parts[1]


def base_frame(robot_id: str) -> str:
    return f"{robot_id}/base_link"


def odom_frame(robot_id: str) -> str:
    return f"{robot_id}/odom"


def tool_frame(robot_id: str) -> str:
    return f"{robot_id}/tool"


def lidar_frame(robot_id: str) -> str:
    return f"{robot_id}/lidar_link"


# A robot's fixed frames under its base_link, by the model's frame name: on /tf_static.
STATIC_FRAMES = ("lidar_link", "arm_base_link")


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """The rotation about z of a quaternion (its heading, whatever its tilt)."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def xyz_cloud(types: TypeStore, header: Any, points: np.ndarray) -> Any:
    """A PointCloud2 of (N, 3) points: float32 x, y, z, 12 bytes a point, one row."""
    pts = np.ascontiguousarray(points, dtype="<f4")
    n = int(pts.shape[0])
    field = types.message("sensor_msgs/msg/PointField")
    return types.message(POINT_CLOUD2)(
        header=header,
        height=1,
        width=n,
        fields=[
            field(name=axis, offset=4 * i, datatype=POINT_FIELD_FLOAT32, count=1)
            for i, axis in enumerate("xyz")
        ],
        is_bigendian=False,
        point_step=12,
        row_step=12 * n,
        data=np.frombuffer(pts.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


# Where comanip's (3, 3) covariance of x, y, yaw goes in ROS's row-major (6, 6) one of x, y, z,
# roll, pitch, yaw.
_COV_INDEX = np.array([6 * i + j for i in (0, 1, 5) for j in (0, 1, 5)])


@dataclass
class _RobotMsgs:
    """A robot's state messages, built once and updated in place."""

    joints: Any
    odom: Any
    tf: Any
    has_tool: bool
    outgoing: list[Outgoing]


@dataclass
class _TaskMarks:
    goal: tuple[float, float, float] | None = None
    grasps: dict[str, tuple[float, float]] = field(default_factory=dict)
    z: float = 0.15


class BridgeCore:
    """The latest of what the fleet said, and the ROS 2 messages that mirror it."""

    def __init__(
        self,
        types: TypeStore,
        models: dict[str, RobotModel],
        robots: list[str],
        scan: bool = False,
        fleet: bool = True,
        objects: tuple[str, ...] = ("box1",),
    ) -> None:
        """``models``: each robot's kinematic model by id (its tool frame comes from it);
        ``robots``: the robots to mirror; ``scan``: mirror their lidar sweeps too; ``fleet``:
        also the fleet's topics (objects, events) and the goal input (one bridge per fleet);
        ``objects``: the objects whose goal poses it takes (the coordinator's names: it calls
        the boxes it perceives box1, box2, ...)."""
        self.types = types
        self.models = models
        self.robots = sorted(check_name(r) for r in robots)
        self.scan = scan
        self.fleet = fleet
        self._cls = {
            t: types.message(t)
            for t in (
                JOINT_STATE,
                ODOMETRY,
                PATH,
                TF_MESSAGE,
                POINT_CLOUD2,
                MARKER_ARRAY,
                LOG,
                POSE_STAMPED,
                CLOCK,
            )
        }
        m = types.message
        self._Time = m("builtin_interfaces/msg/Time")
        self._Duration = m("builtin_interfaces/msg/Duration")
        self._Header = m("std_msgs/msg/Header")
        self._Point = m("geometry_msgs/msg/Point")
        self._Vector3 = m("geometry_msgs/msg/Vector3")
        self._Quaternion = m("geometry_msgs/msg/Quaternion")
        self._Pose = m("geometry_msgs/msg/Pose")
        self._PoseStamped = m(POSE_STAMPED)
        self._PoseCov = m("geometry_msgs/msg/PoseWithCovariance")
        self._Twist = m("geometry_msgs/msg/Twist")
        self._TwistCov = m("geometry_msgs/msg/TwistWithCovariance")
        self._Transform = m("geometry_msgs/msg/Transform")
        self._TransformStamped = m("geometry_msgs/msg/TransformStamped")
        self._Marker = m("visualization_msgs/msg/Marker")
        self._Color = m("std_msgs/msg/ColorRGBA")
        self._UV = m("visualization_msgs/msg/UVCoordinate")
        self._MeshFile = m("visualization_msgs/msg/MeshFile")
        self._CompressedImage = m("sensor_msgs/msg/CompressedImage")
        self._identity = self._Transform(
            translation=self._Vector3(x=0.0, y=0.0, z=0.0),
            rotation=self._Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        )
        # Robot id -> its arm joints' names (JointState); its fixed frames under base_link.
        self._joints: dict[str, list[str]] = {}
        self._static: dict[str, list[tuple[str, np.ndarray]]] = {}
        for rid in self.robots:
            model = models.get(rid)
            if model is None:
                self._joints[rid] = []
                continue
            names = list(model.joint_names[3:])
            if model.has_arm and model.description.gripper_joints:
                names.append(model.description.gripper_joints[0].name)
            self._joints[rid] = names
            frames = [f for f in STATIC_FRAMES if f in model._frame_ids]
            # At q = 0 the base is at the origin: each pose is the frame's under base_link.
            poses = model.frame_poses(np.zeros(model.nq), frames) if frames else []
            self._static[rid] = list(zip(frames, poses, strict=True))
        self.detections: dict[tuple[str, str], ObjectDetection] = {}
        self.objects = tuple(sorted({check_name(o, "object id") for o in objects}))
        self.tasks: dict[str, _TaskMarks] = {}
        self._objects_dirty = False
        self._objects_sent = -math.inf
        self._plan_sent: dict[str, float] = {}
        self._marker_ids: dict[str, int] = {}
        self._robot_msgs: dict[str, _RobotMsgs] = {}
        self._tool_arm: dict[str, bytes] = {}  # robot id -> the arm joints of its tool transform

    # --- the graph ----------------------------------------------------------------------
    def endpoints(self) -> list[TopicSpec]:
        """The node's publishers and subscriptions."""
        return bridge_endpoints(self.robots, self.scan, self.fleet, self.objects)

    def demand(self, subscribed: set[str]) -> set[tuple[Source, str]]:
        """The inputs to take, given the topics that have subscribers now: a robot's states
        while ``/tf`` or its joint states or odometry have one, its plans while a plan topic
        has one, its scans while its scan topic has one; the sim clock while ``/clock`` has
        one (``(Source.CLOCK, "")``)."""
        out: set[tuple[Source, str]] = set()
        if self.fleet and CLOCK_TOPIC in subscribed:
            out.add((Source.CLOCK, ""))
        for rid in self.robots:
            r = f"/{rid}"
            if {"/tf", f"{r}/joint_states", f"{r}/odom"} & subscribed:
                out.add((Source.STATE, rid))
            if {f"{r}/plan", f"{r}/tool_plan"} & subscribed:
                out.add((Source.PLAN, rid))
            if self.scan and f"{r}/scan" in subscribed:
                out.add((Source.SCAN, rid))
        return out

    # --- comanip in, ROS out --------------------------------------------------------------
    def on_state(self, st: RobotState) -> Actions:
        """A robot's joint states, odometry and transforms. The messages are the robot's own,
        updated in place: they hold until this robot's next state (serialize them before)."""
        rid = st.robot_id
        m = self._robot_msgs.get(rid)
        if m is None:
            if rid not in self._joints:
                return Actions()
            m = self._robot_msgs[rid] = self._new_robot_msgs(rid)
        stamp = self._time(st.stamp)
        x, y, yaw = (float(v) for v in st.q[:3])
        h = 0.5 * yaw
        qz, qw = math.sin(h), math.cos(h)
        odom = m.odom
        odom.header.stamp = stamp
        pose = odom.pose.pose
        pose.position.x, pose.position.y = x, y
        pose.orientation.z, pose.orientation.w = qz, qw
        cov = odom.pose.covariance
        if st.pose_covariance.size == 9:
            cov[_COV_INDEX] = st.pose_covariance
        else:
            cov[:] = 0.0
        tw = st.base_twist
        vx, vy, wz = (tw[0], tw[1], tw[2]) if tw.size >= 3 else (tw[0], 0.0, tw[1])
        twist = odom.twist.twist
        twist.linear.x, twist.linear.y, twist.angular.z = float(vx), float(vy), float(wz)
        joints = m.joints
        joints.header.stamp = stamp
        n = len(joints.name)
        if n and len(st.q) - 3 in (n, n - 1):
            joints.position[: len(st.q) - 3] = st.q[3:]
            joints.velocity[: len(st.q) - 3] = st.dq[3:]
            if len(st.q) - 3 == n - 1:  # the gripper
                joints.position[-1] = st.gripper_position_rad
        base = m.tf.transforms[1].transform
        base.translation.x, base.translation.y = x, y
        base.rotation.z, base.rotation.w = qz, qw
        for t in m.tf.transforms:
            t.header.stamp = stamp
        if m.has_tool:
            self._update_tool(rid, st, m.tf.transforms[2].transform)
        return Actions(publish=m.outgoing)

    def _new_robot_msgs(self, rid: str) -> _RobotMsgs:
        header = self._header(0.0, odom_frame(rid))
        odom = self._cls[ODOMETRY](
            header=header,
            child_frame_id=base_frame(rid),
            pose=self._PoseCov(pose=self._planar_pose(0.0, 0.0, 0.0), covariance=np.zeros(36)),
            twist=self._TwistCov(
                twist=self._Twist(
                    linear=self._Vector3(x=0.0, y=0.0, z=0.0),
                    angular=self._Vector3(x=0.0, y=0.0, z=0.0),
                ),
                covariance=np.zeros(36),
            ),
        )
        names = self._joints[rid]
        joints = self._cls[JOINT_STATE](
            header=self._header(0.0, ""),
            name=list(names),
            position=np.zeros(len(names)),
            velocity=np.zeros(len(names)),
            effort=np.zeros(0),
        )
        model = self.models.get(rid)
        has_tool = model is not None and model.has_arm
        tfs = [
            self._tf(0.0, MAP_FRAME, odom_frame(rid), self._transform(np.eye(4))),
            self._tf(0.0, odom_frame(rid), base_frame(rid), self._transform(np.eye(4))),
        ]
        if has_tool:
            tfs.append(self._tf(0.0, base_frame(rid), tool_frame(rid), self._transform(np.eye(4))))
        tf = self._cls[TF_MESSAGE](transforms=tfs)
        r = f"/{rid}"
        return _RobotMsgs(
            joints=joints,
            odom=odom,
            tf=tf,
            has_tool=has_tool,
            outgoing=[
                Outgoing(f"{r}/joint_states", JOINT_STATE, joints),
                Outgoing(f"{r}/odom", ODOMETRY, odom),
                Outgoing("/tf", TF_MESSAGE, tf),
            ],
        )

    def _update_tool(self, rid: str, st: RobotState, out: Any) -> None:
        """The tool's transform under the base, from the arm's joints (kept while they hold)."""
        model = self.models[rid]
        if st.q.shape != (model.nq,):
            return
        arm = st.q[3:].tobytes()
        if self._tool_arm.get(rid) == arm:
            return
        self._tool_arm[rid] = arm
        q = st.q.copy()
        q[:3] = 0.0
        T = model.frame_poses(q, [model.ee_frame])[0]
        w, x, y, z = matrix_to_quat(T[:3, :3])
        out.translation.x, out.translation.y, out.translation.z = (float(v) for v in T[:3, 3])
        out.rotation.x, out.rotation.y, out.rotation.z, out.rotation.w = (
            float(x),
            float(y),
            float(z),
            float(w),
        )

    def plan_due(self, robot_id: str, now: float) -> bool:
        """Whether a plan of ``robot_id`` goes out at wall time ``now`` (PLAN_PERIOD_S apart)."""
        return (
            robot_id in self._joints
            and now - self._plan_sent.get(robot_id, -math.inf) >= PLAN_PERIOD_S
        )

    def on_plan(self, plan: Plan, now: float) -> Actions:
        rid = plan.robot_id
        if rid not in self._joints or not plan.times.size:
            return Actions()
        self._plan_sent[rid] = now
        idx = np.unique(np.linspace(0, len(plan.times) - 1, PLAN_POINTS).round().astype(int))
        header = self._header(plan.stamp, MAP_FRAME)
        base = [
            self._PoseStamped(
                header=self._header(float(plan.times[i]), MAP_FRAME),
                pose=self._planar_pose(
                    float(plan.base[i, 0]), float(plan.base[i, 1]), float(plan.base[i, 2])
                ),
            )
            for i in idx
        ]
        out = [Outgoing(f"/{rid}/plan", PATH, self._cls[PATH](header=header, poses=base))]
        if plan.ee.shape[0] == len(plan.times):
            tool = [
                self._PoseStamped(
                    header=self._header(float(plan.times[i]), MAP_FRAME),
                    pose=self._pose_xyz_wxyz(plan.ee[i]),
                )
                for i in idx
            ]
            out.append(
                Outgoing(f"/{rid}/tool_plan", PATH, self._cls[PATH](header=header, poses=tool))
            )
        return Actions(publish=out)

    def static_transforms(self) -> Actions:
        """Every robot's fixed frames as one ``/tf_static`` message (stamp 0: a static
        transform holds at any time), for the publisher's cache to give each late subscriber."""
        tfs = [
            self._tf(0.0, base_frame(rid), f"{rid}/{frame}", self._transform(pose))
            for rid in self.robots
            for frame, pose in self._static.get(rid, [])
        ]
        if not tfs:
            return Actions()
        return Actions(
            [Outgoing(TF_STATIC_TOPIC, TF_MESSAGE, self._cls[TF_MESSAGE](transforms=tfs))]
        )

    def on_clock(self, clock: Clock) -> Actions:
        """The sim clock as ``/clock``: what a ROS node with ``use_sim_time`` runs on."""
        if not self.fleet:
            return Actions()
        msg = self._cls[CLOCK](clock=self._time(clock.stamp))
        return Actions([Outgoing(CLOCK_TOPIC, CLOCK, msg)])

    def on_scan(self, scan: Scan) -> Actions:
        rid = scan.robot_id
        if not self.scan or rid not in self._joints:
            return Actions()
        cloud = xyz_cloud(self.types, self._header(scan.stamp, lidar_frame(rid)), scan.points)
        return Actions(publish=[Outgoing(f"/{rid}/scan", POINT_CLOUD2, cloud)])

    def on_detection(self, d: ObjectDetection) -> Actions:
        """A robot's box fit: drawn on /comanip/objects at the next :meth:`tick`."""
        self.detections[(d.robot_id, d.object_id)] = d
        self._objects_dirty = True
        return Actions()

    def on_event(self, ev: TaskEvent) -> Actions:
        """A task's event: the goal and grasp markers it implies, and a Log line (none for
        progress)."""
        task = self.tasks.setdefault(ev.task_id, _TaskMarks())
        d = ev.data
        actions = Actions()
        if ev.kind == EventKind.PROGRESS:
            if "object_z" in d:
                task.z = d["object_z"]
            return actions
        if ev.kind == EventKind.SUBMITTED and {"goal_x", "goal_y", "goal_yaw"} <= d.keys():
            task.goal = (d["goal_x"], d["goal_y"], d["goal_yaw"])
            self._objects_dirty = True
        if ev.kind == EventKind.ASSIGNED:
            task.grasps = {
                k.removesuffix("_grasp_x"): (v, d.get(k.removesuffix("_x") + "_y", 0.0))
                for k, v in d.items()
                if k.endswith("_grasp_x")
            }
            self._objects_dirty = True
        if ev.kind in (EventKind.DONE, EventKind.FAILED, EventKind.CANCELLED):
            self.tasks.pop(ev.task_id, None)
            self._objects_dirty = True
        text = f"{ev.kind} {ev.phase} {ev.detail}".strip()
        actions.publish.append(
            self.log_line(
                ev.stamp, f"comanip.task.{ev.task_id}", text, EVENT_LEVELS.get(ev.kind, LOG_INFO)
            )
        )
        return actions

    def tick(self, now: float, stamp: float) -> Actions:
        """The objects' markers, when they changed and are due at wall time ``now``."""
        if not self._objects_dirty or now - self._objects_sent < OBJECTS_PERIOD_S:
            return Actions()
        self._objects_dirty = False
        self._objects_sent = now
        return Actions(publish=[Outgoing("/comanip/objects", MARKER_ARRAY, self.markers(stamp))])

    def log_line(self, stamp: float, name: str, text: str, level: int = LOG_INFO) -> Outgoing:
        msg = self._cls[LOG](
            stamp=self._time(stamp),
            level=level,
            name=name,
            msg=text,
            file="",
            function="",
            line=0,
        )
        return Outgoing("/comanip/events", LOG, msg)

    def markers(self, stamp: float) -> Any:
        """Every perceived object (a box per robot that sees it), each open task's goal (an
        arrow along the object's final heading) and its grasp points, after a DELETEALL so a
        finished task's marks go."""
        h = self._header(stamp, MAP_FRAME)
        out = [self._marker(h, "", 0, MARKER_DELETEALL)]
        for (rid, oid), d in sorted(self.detections.items()):
            m = self._marker(h, "objects", self._marker_id(f"{rid}/{oid}"), MARKER_CUBE)
            m.pose = self._planar_pose(
                float(d.position[0]), float(d.position[1]), float(d.yaw), z=float(d.position[2])
            )
            m.scale = self._Vector3(x=float(d.size[0]), y=float(d.size[1]), z=float(d.size[2]))
            m.color = self._Color(r=0.3, g=0.7, b=1.0, a=0.15 + 0.35 * float(d.quality))
            m.text = f"{oid} ({rid})"
            out.append(m)
        for tid, task in sorted(self.tasks.items()):
            if task.goal is not None:
                gx, gy, gyaw = task.goal
                m = self._marker(h, "goals", self._marker_id(tid), MARKER_ARROW)
                m.pose = self._planar_pose(gx, gy, gyaw, z=0.02)
                m.scale = self._Vector3(x=0.4, y=0.05, z=0.05)
                m.color = self._Color(r=0.2, g=0.85, b=0.3, a=0.9)
                m.text = tid
                out.append(m)
            for rid, (gx, gy) in sorted(task.grasps.items()):
                m = self._marker(h, "grasps", self._marker_id(f"{tid}/{rid}"), MARKER_SPHERE)
                m.pose = self._planar_pose(gx, gy, 0.0, z=task.z)
                m.scale = self._Vector3(x=0.05, y=0.05, z=0.05)
                m.color = self._Color(r=0.9, g=0.2, b=0.9, a=0.9)
                m.text = f"{tid} {rid}"
                out.append(m)
        return self._cls[MARKER_ARRAY](markers=out)

    # --- ROS in, comanip out --------------------------------------------------------------
    def goal_request(self, topic: str, raw: bytes) -> TaskRequest:
        """The carry a goal pose on ``/comanip/<object>/goal_pose`` asks for, or
        :class:`GoalRejectedError` naming why not."""
        object_id = object_of_goal_topic(topic)
        if object_id not in self.objects:
            raise GoalRejectedError(
                GoalReject.UNKNOWN_OBJECT,
                f"object {object_id!r} is not one this bridge takes goals for: give one of "
                f"{list(self.objects)} (--object)",
            )
        try:
            msg = self.types.deserialize(raw, POSE_STAMPED)
        except WireError as exc:
            raise GoalRejectedError(GoalReject.BAD_CDR, exc.detail) from None
        p, q = msg.pose.position, msg.pose.orientation
        values = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
        if not all(math.isfinite(v) for v in values):
            raise GoalRejectedError(
                GoalReject.NOT_FINITE, f"pose {values} has a NaN or an infinity"
            )
        norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            raise GoalRejectedError(
                GoalReject.BAD_QUATERNION,
                f"orientation has norm {norm:.4g}; give a unit quaternion",
            )
        frame = msg.header.frame_id.lstrip("/")
        if frame not in ("", MAP_FRAME):
            raise GoalRejectedError(
                GoalReject.WRONG_FRAME,
                f"frame {msg.header.frame_id!r}: give {MAP_FRAME!r} (RViz's fixed frame)",
            )
        yaw = yaw_of(q.x / norm, q.y / norm, q.z / norm, q.w / norm)
        spec = TaskSpec(object_id=object_id, goal=np.array([p.x, p.y, yaw]))
        return TaskRequest(op=TaskOp.SUBMIT, task=spec)

    def goal_outcome(self, stamp: float, topic: str, ok: bool, detail: str) -> Actions:
        """A Log line on /comanip/events for a goal pose's fate (RViz's user sees why)."""
        text = f"{topic}: " + ("submitted " if ok else "refused: ") + detail
        return Actions(
            publish=[
                self.log_line(stamp, "comanip.ros2_bridge", text, LOG_INFO if ok else LOG_WARN)
            ]
        )

    # --- parts ----------------------------------------------------------------------------
    def _marker_id(self, name: str) -> int:
        return self._marker_ids.setdefault(name, len(self._marker_ids) + 1)

    def _marker(self, header: Any, ns: str, mid: int, kind: int) -> Any:
        action = MARKER_DELETEALL if kind == MARKER_DELETEALL else MARKER_ADD
        return self._Marker(
            header=header,
            ns=ns,
            id=mid,
            type=MARKER_CUBE if kind == MARKER_DELETEALL else kind,
            action=action,
            pose=self._planar_pose(0.0, 0.0, 0.0),
            scale=self._Vector3(x=1.0, y=1.0, z=1.0),
            color=self._Color(r=1.0, g=1.0, b=1.0, a=1.0),
            lifetime=self._Duration(sec=0, nanosec=0),
            frame_locked=False,
            points=[],
            colors=[],
            texture_resource="",
            texture=self._CompressedImage(
                header=self._header(0.0, ""), format="", data=np.zeros(0, np.uint8)
            ),
            uv_coordinates=[],
            text="",
            mesh_resource="",
            mesh_file=self._MeshFile(filename="", data=np.zeros(0, np.uint8)),
            mesh_use_embedded_materials=False,
        )

    def _time(self, t: float) -> Any:
        t = max(0.0, float(t))
        sec = math.floor(t)
        return self._Time(sec=int(sec), nanosec=min(999_999_999, round((t - sec) * 1e9)))

    def _header(self, t: float, frame: str) -> Any:
        return self._Header(stamp=self._time(t), frame_id=frame)

    def _tf(self, t: float, parent: str, child: str, transform: Any) -> Any:
        return self._TransformStamped(
            header=self._header(t, parent), child_frame_id=child, transform=transform
        )

    def _transform(self, T: np.ndarray) -> Any:
        w, x, y, z = matrix_to_quat(T[:3, :3])
        return self._Transform(
            translation=self._Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=self._Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)),
        )

    def _planar_pose(self, x: float, y: float, yaw: float, z: float = 0.0) -> Any:
        h = 0.5 * float(yaw)
        return self._Pose(
            position=self._Point(x=float(x), y=float(y), z=float(z)),
            orientation=self._Quaternion(x=0.0, y=0.0, z=math.sin(h), w=math.cos(h)),
        )

    def _pose_xyz_wxyz(self, v: np.ndarray) -> Any:
        """A pose from comanip's (x, y, z, qw, qx, qy, qz)."""
        return self._Pose(
            position=self._Point(x=float(v[0]), y=float(v[1]), z=float(v[2])),
            orientation=self._Quaternion(
                x=float(v[4]), y=float(v[5]), z=float(v[6]), w=float(v[3])
            ),
        )
