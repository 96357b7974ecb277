"""The bridge's pure core (comanip/ros2_bridge_core.py): comanip messages in, ROS 2 messages
out (serialized with rosbags and read back), goal poses in, carry requests or a named reason
out."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from comanip.ros2_bridge_core import (
    CLOCK,
    LOG,
    LOG_ERROR,
    LOG_INFO,
    MARKER_ARRAY,
    MARKER_DELETEALL,
    OBJECTS_PERIOD_S,
    PLAN_PERIOD_S,
    PLAN_POINTS,
    POSE_STAMPED,
    TF_MESSAGE,
    BridgeCore,
    GoalReject,
    GoalRejectedError,
    Source,
    yaw_of,
)
from comanip.ros2_wire import EntityKind, TypeStore
from common.messages import (
    Clock,
    EventKind,
    ObjectDetection,
    Plan,
    RobotState,
    Scan,
    TaskEvent,
    TaskOp,
)
from common.robot import load_robot

JAZZY = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(scope="module")
def types() -> TypeStore:
    return TypeStore()


@pytest.fixture(scope="module")
def models():
    arm, sensors = load_robot("dingo_gen3lite"), load_robot("dingo_sensors")
    return {"d1": arm, "d3": sensors}


def core(types, models, **kw) -> BridgeCore:
    return BridgeCore(types, models, ["d1", "d3"], **kw)


def state(rid: str, nq: int, x=1.0, y=2.0, yaw=0.5, stamp=12.25, cov=True) -> RobotState:
    q = np.zeros(nq)
    q[:3] = (x, y, yaw)
    if nq > 3:
        q[3:] = np.linspace(0.1, 0.6, nq - 3)
    return RobotState(
        robot_id=rid,
        variant="arm" if nq > 3 else "sensors",
        mode="idle",
        q=q,
        dq=np.full(nq, 0.01),
        base_twist=np.array([0.3, -0.1, 0.2]),
        gripper_position_rad=0.4,
        pose_covariance=np.diag([0.01, 0.02, 0.03]).ravel() if cov else np.zeros(0),
        stamp=stamp,
    )


def wire(types: TypeStore, out) -> object:
    """The message as a ROS 2 subscriber gets it: CDR, read back by rosbags."""
    return JAZZY.deserialize_cdr(types.serialize(out.message, out.ros_type), out.ros_type)


def test_a_state_is_joint_states_odometry_and_the_frame_chain(types, models):
    c = core(types, models)
    outs = {o.topic: wire(types, o) for o in c.on_state(state("d1", 9)).publish}
    assert set(outs) == {"/d1/joint_states", "/d1/odom", "/tf"}
    js = outs["/d1/joint_states"]
    assert list(js.name) == [*(f"joint_{i}" for i in range(1, 7)), "right_finger_bottom_joint"]
    assert js.position[:6] == pytest.approx(np.linspace(0.1, 0.6, 6))
    assert js.position[6] == pytest.approx(0.4)
    assert (js.header.stamp.sec, js.header.stamp.nanosec) == (12, 250_000_000)
    odom = outs["/d1/odom"]
    assert (odom.header.frame_id, odom.child_frame_id) == ("d1/odom", "d1/base_link")
    p, q = odom.pose.pose.position, odom.pose.pose.orientation
    assert (p.x, p.y) == (1.0, 2.0)
    assert yaw_of(q.x, q.y, q.z, q.w) == pytest.approx(0.5)
    cov = np.asarray(odom.pose.covariance).reshape(6, 6)
    assert (cov[0, 0], cov[1, 1], cov[5, 5], cov[2, 2]) == (0.01, 0.02, 0.03, 0.0)
    assert odom.twist.twist.linear.x == 0.3 and odom.twist.twist.angular.z == 0.2
    tf = {(t.header.frame_id, t.child_frame_id): t.transform for t in outs["/tf"].transforms}
    assert list(tf) == [
        ("map", "d1/odom"),
        ("d1/odom", "d1/base_link"),
        ("d1/base_link", "d1/tool"),
    ]
    assert tf[("map", "d1/odom")].rotation.w == 1.0
    assert tf[("d1/odom", "d1/base_link")].translation.x == 1.0
    tool = tf[("d1/base_link", "d1/tool")].translation
    T = models["d1"].frame_poses(np.r_[0, 0, 0, np.linspace(0.1, 0.6, 6)], ["tool_frame"])[0]
    assert (tool.x, tool.y, tool.z) == pytest.approx(T[:3, 3])


def test_states_update_their_messages_and_others_are_left_alone(types, models):
    c = core(types, models)
    first = wire(types, c.on_state(state("d1", 9, x=1.0)).publish[1])
    second = wire(types, c.on_state(state("d1", 9, x=3.0, cov=False, stamp=13.0)).publish[1])
    assert first.pose.pose.position.x == 1.0 and second.pose.pose.position.x == 3.0
    assert not np.any(second.pose.covariance)
    # A sensors-only robot: no joints, no tool.
    outs = {o.topic: wire(types, o) for o in c.on_state(state("d3", 3)).publish}
    assert list(outs["/d3/joint_states"].name) == []
    assert [t.child_frame_id for t in outs["/tf"].transforms] == ["d3/odom", "d3/base_link"]
    # A robot the bridge does not mirror.
    assert c.on_state(state("d9", 3)).publish == []


def test_plans_are_paths_of_base_and_tool_at_most_every_period(types, models):
    c = core(types, models)
    k = 120
    times = 10.0 + np.arange(k) * 0.02
    base = np.c_[np.linspace(0, 1, k), np.zeros(k), np.zeros(k)]
    ee = np.tile([0.5, 0.0, 0.6, 1.0, 0.0, 0.0, 0.0], (k, 1))
    plan = Plan(
        robot_id="d1",
        plan_id=3,
        times=times,
        base=base,
        ee=ee,
        sphere_centres=np.zeros((k, 0, 3)),
        sphere_radii=np.zeros(0),
        stamp=10.0,
    )
    assert c.plan_due("d1", 100.0)
    outs = {o.topic: wire(types, o) for o in c.on_plan(plan, 100.0).publish}
    path, tool = outs["/d1/plan"], outs["/d1/tool_plan"]
    assert path.header.frame_id == "map" and len(path.poses) == PLAN_POINTS
    assert path.poses[-1].pose.position.x == pytest.approx(1.0)
    assert path.poses[-1].header.stamp.sec == 12
    assert tool.poses[0].pose.position.z == pytest.approx(0.6)
    assert tool.poses[0].pose.orientation.w == 1.0
    assert not c.plan_due("d1", 100.0 + PLAN_PERIOD_S / 2)
    assert c.plan_due("d1", 100.0 + PLAN_PERIOD_S)
    assert not c.plan_due("d9", 100.0)


def test_scans_only_on_request(types, models):
    scan = Scan(
        robot_id="d3", points=np.array([[1.0, 0.0, 0.1], [0.0, 2.0, 0.1]], np.float32), stamp=5.0
    )
    assert core(types, models).on_scan(scan).publish == []
    c = core(types, models, scan=True)
    (out,) = c.on_scan(scan).publish
    cloud = wire(types, out)
    assert out.topic == "/d3/scan" and cloud.header.frame_id == "d3/lidar_link"
    assert (cloud.width, cloud.height, cloud.point_step, cloud.row_step) == (2, 1, 12, 24)
    assert [f.name for f in cloud.fields] == ["x", "y", "z"]
    pts = np.frombuffer(bytes(cloud.data), "<f4").reshape(-1, 3)
    assert pts[1, 1] == 2.0
    assert "/d3/scan" in {s.topic for s in c.endpoints()}


def test_objects_goals_and_grasps_as_markers(types, models):
    c = core(types, models)
    assert c.tick(1.0, 0.0).publish == []  # nothing yet
    det = ObjectDetection(
        robot_id="d3",
        position=np.array([1.0, 0.5, 0.125]),
        yaw=0.3,
        size=np.array([0.5, 0.35, 0.25]),
        covariance=np.full(4, 1e-4),
        quality=0.8,
        n_points=40,
    )
    c.on_detection(det)
    events = [
        TaskEvent(
            task_id="t1",
            kind=EventKind.SUBMITTED,
            data={"goal_x": 2.0, "goal_y": 1.0, "goal_yaw": 0.0},
        ),
        TaskEvent(
            task_id="t1", kind=EventKind.ASSIGNED, data={"d1_grasp_x": 0.8, "d1_grasp_y": 0.5}
        ),
        TaskEvent(task_id="t1", kind=EventKind.FAILED, detail="lost d1"),
    ]
    logs = [c.on_event(e).publish for e in events[:2]]
    assert [lst[0].ros_type for lst in logs] == [LOG, LOG]
    (out,) = c.tick(1.0, 7.0).publish
    assert out.ros_type == MARKER_ARRAY
    ma = wire(types, out)
    assert ma.markers[0].action == MARKER_DELETEALL
    by_ns = {m.ns: m for m in ma.markers[1:]}
    assert set(by_ns) == {"objects", "goals", "grasps"}
    assert by_ns["objects"].scale.x == 0.5 and by_ns["objects"].pose.position.x == 1.0
    assert by_ns["goals"].pose.position.x == 2.0
    assert by_ns["grasps"].pose.position.x == 0.8
    assert c.tick(1.0 + OBJECTS_PERIOD_S / 2, 7.0).publish == []  # unchanged and not due
    (log,) = c.on_event(events[2]).publish
    msg = wire(types, log)
    assert msg.level == LOG_ERROR and "lost d1" in msg.msg and msg.name == "comanip.task.t1"
    ma = wire(types, c.tick(1.01 + OBJECTS_PERIOD_S, 8.0).publish[0])
    assert {m.ns for m in ma.markers[1:]} == {"objects"}  # the failed task's marks are gone
    assert c.on_event(TaskEvent(task_id="t2", kind=EventKind.PROGRESS)).publish == []
    ok = wire(types, c.goal_outcome(8.0, "/comanip/box1/goal_pose", True, "task t3").publish[0])
    assert ok.level == LOG_INFO and "submitted task t3" in ok.msg


def pose_stamped(x=0.5, y=0.5, yaw=1.0, frame="map", quat=None) -> bytes:
    m = JAZZY.types
    qx, qy, qz, qw = quat if quat is not None else (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    msg = m[POSE_STAMPED](
        header=m["std_msgs/msg/Header"](
            stamp=m["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=frame
        ),
        pose=m["geometry_msgs/msg/Pose"](
            position=m["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=m["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        ),
    )
    return bytes(JAZZY.serialize_cdr(msg, POSE_STAMPED))


def test_a_goal_pose_is_a_carry_request(types, models):
    c = core(types, models, objects=("box1", "box2"))
    req = c.goal_request("/comanip/box2/goal_pose", pose_stamped(0.5, -1.5, 1.0))
    assert req.op == TaskOp.SUBMIT and req.task is not None
    assert req.task.object_id == "box2"
    assert req.task.goal == pytest.approx([0.5, -1.5, 1.0])
    # RViz's frame may come with a leading '/', or empty; a tilted pose keeps its heading.
    tilt = (math.sin(0.1), 0.0, 0.0, math.cos(0.1))
    assert c.goal_request(
        "/comanip/box1/goal_pose", pose_stamped(frame="/map", quat=tilt)
    ).task.goal[2] == pytest.approx(0.0)  # type: ignore[union-attr]
    subs = [s for s in c.endpoints() if s.kind == EntityKind.SUBSCRIPTION]
    assert [s.topic for s in subs] == ["/comanip/box1/goal_pose", "/comanip/box2/goal_pose"]


@pytest.mark.parametrize(
    ("topic", "raw", "reason"),
    [
        ("/comanip/box1/goal_pose", b"\x00\x01\x00\x00garbage", GoalReject.BAD_CDR),
        ("/comanip/box1/goal_pose", b"", GoalReject.BAD_CDR),
        ("/comanip/box1/goal_pose", pose_stamped(x=float("nan")), GoalReject.NOT_FINITE),
        (
            "/comanip/box1/goal_pose",
            pose_stamped(quat=(0.0, 0.0, float("inf"), 1.0)),
            GoalReject.NOT_FINITE,
        ),
        (
            "/comanip/box1/goal_pose",
            pose_stamped(quat=(0.0, 0.0, 0.0, 0.0)),
            GoalReject.BAD_QUATERNION,
        ),
        ("/comanip/box1/goal_pose", pose_stamped(frame="d1/base_link"), GoalReject.WRONG_FRAME),
        ("/comanip/nobox/goal_pose", pose_stamped(), GoalReject.UNKNOWN_OBJECT),
        ("/comanip/box1/other", pose_stamped(), GoalReject.UNKNOWN_OBJECT),
    ],
)
def test_bad_goal_poses_are_refused_naming_why(types, models, topic, raw, reason):
    with pytest.raises(GoalRejectedError) as exc:
        core(types, models).goal_request(topic, raw)
    assert exc.value.reason == reason


def test_a_robot_bridge_has_no_fleet_topics(types, models):
    fleet = {s.topic for s in core(types, models).endpoints()}
    assert {"/tf", "/d1/joint_states", "/d3/odom", "/comanip/objects", "/comanip/events"} <= fleet
    one = {s.topic for s in BridgeCore(types, models, ["d1"], fleet=False).endpoints()}
    assert one == {"/tf", "/tf_static", "/d1/joint_states", "/d1/odom", "/d1/plan", "/d1/tool_plan"}


def test_inputs_are_taken_while_their_topics_have_subscribers(types, models):
    c = core(types, models, scan=True)
    assert c.demand(set()) == set()
    assert c.demand({"/tf"}) == {(Source.STATE, "d1"), (Source.STATE, "d3")}
    assert c.demand({"/d3/odom", "/d1/tool_plan", "/d3/scan", "/comanip/events"}) == {
        (Source.STATE, "d3"),
        (Source.PLAN, "d1"),
        (Source.SCAN, "d3"),
    }
    assert core(types, models).demand({"/d3/scan"}) == set()  # no scans without --scan


def test_the_sim_clock_is_clock_on_its_topic_while_it_has_subscribers(types, models):
    c = core(types, models)
    out = c.on_clock(Clock(stamp=12.000000125, rate=0.5)).publish
    assert [(o.topic, o.ros_type) for o in out] == [("/clock", CLOCK)]
    msg = wire(types, out[0])
    assert (msg.clock.sec, msg.clock.nanosec) == (12, 125)
    assert [(s.topic, s.ros_type, s.kind) for s in c.endpoints() if s.topic == "/clock"] == [
        ("/clock", CLOCK, EntityKind.PUBLISHER)
    ]
    # rclcpp's ClockQoS: best effort, keep last 1 (token chunk '2::,1:,:,:,,').
    qos = next(s.qos for s in c.endpoints() if s.topic == "/clock")
    assert qos.keyexpr() == "2::,1:,:,:,,"
    assert c.demand({"/clock"}) == {(Source.CLOCK, "")}
    robot_bridge = BridgeCore(types, models, ["d1"], fleet=False)
    assert robot_bridge.demand({"/clock"}) == set()  # one /clock per fleet: its bridge's
    assert robot_bridge.on_clock(Clock(stamp=1.0)).publish == []
    assert "/clock" not in {s.topic for s in robot_bridge.endpoints()}


def test_fixed_frames_are_tf_static_for_late_subscribers(types, models):
    c = core(types, models)
    (out,) = c.static_transforms().publish
    assert (out.topic, out.ros_type) == ("/tf_static", TF_MESSAGE)
    tfs = {(t.header.frame_id, t.child_frame_id): t for t in wire(types, out).transforms}
    assert set(tfs) == {
        ("d1/base_link", "d1/lidar_link"),
        ("d1/base_link", "d1/arm_base_link"),
        ("d3/base_link", "d3/lidar_link"),
    }
    arm = models["d1"]
    mount = arm.frame_poses(np.zeros(arm.nq), ["arm_base_link"])[0]
    t = tfs[("d1/base_link", "d1/arm_base_link")].transform.translation
    assert (t.x, t.y, t.z) == pytest.approx(tuple(mount[:3, 3]))
    assert t.z > 0.1  # the arm sits on the base's top
    assert all(x.header.stamp.sec == 0 for x in tfs.values())
    # Moving frames stay on /tf; fixed ones are on /tf_static only.
    dyn = c.on_state(state("d3", 3)).publish[2].message
    assert "d3/lidar_link" not in {x.child_frame_id for x in dyn.transforms}
    # tf2's StaticBroadcasterQoS: reliable, transient local, keep last 1.
    qos = next(s.qos for s in c.endpoints() if s.topic == "/tf_static")
    assert qos.keyexpr() == ":1:,1:,:,:,,"
    assert BridgeCore(types, {}, ["d9"]).static_transforms().publish == []
