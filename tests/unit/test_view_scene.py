"""The fleet as Foxglove sees it (comanip/scene.py), read back through protobuf's own decoder,
and the operator services' request checks (comanip/view.py)."""

from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import numpy as np
import pytest

from comanip.scene import ARM_DRAW_TOL_RAD, PLAN_POINTS, FleetScene, occupied_rectangles
from comanip.view import cancel_request, carry_request
from common.errors import InvalidInputError
from common.messages import (
    ObjectDetection,
    ObjectTruth,
    Plan,
    RobotState,
    TaskEvent,
    TaskOp,
    Truth,
)
from common.robot import home_configuration, load_robot
from common.site_map import SiteMap
from lab.foxglove_decode import decode_sdk

ARM = load_robot()
SENSORS = load_robot("dingo_sensors")


def state(rid: str, x: float, y: float, yaw: float, mode: str = "moving") -> RobotState:
    model = ARM if rid == "d1" else SENSORS
    q = home_configuration(model)
    q[:3] = (x, y, yaw)
    return RobotState(
        stamp=3.0,
        robot_id=rid,
        variant="arm" if model.has_arm else "sensors",
        mode=mode,
        q=q,
        dq=np.zeros(model.nq),
        base_twist=np.zeros(3),
        ee_force_n=12.5,
        pose_covariance=np.diag([1e-4, 4e-4, 1e-5]).ravel(),
    )


def scene() -> FleetScene:
    return FleetScene({"d1": ARM, "d3": SENSORS})


def by_child(tf: dict) -> dict[str, dict]:
    return {t["child_frame_id"]: t for t in tf["transforms"]}


def yaw_of(q: dict) -> float:
    return 2.0 * math.atan2(q["z"], q["w"])


def test_transforms_put_each_base_where_its_state_says_and_the_tool_under_it():
    s = scene()
    s.on_state(state("d1", 1.0, 2.0, 0.5))
    s.on_state(state("d3", -1.0, 0.0, -2.0))
    s.on_truth(Truth(stamp=3.0, robots={"d1": [1.01, 2.0, 0.5]}))
    tf = by_child(decode_sdk(s.transforms(3.0)))
    assert set(tf) == {"d1/base_link", "d1/tool", "d3/base_link", "d1/base_link_true"}
    b = tf["d1/base_link"]
    assert b["parent_frame_id"] == "site"
    assert (b["translation"]["x"], b["translation"]["y"]) == pytest.approx((1.0, 2.0))
    assert yaw_of(b["rotation"]) == pytest.approx(0.5)
    assert yaw_of(tf["d3/base_link"]["rotation"]) == pytest.approx(-2.0)
    assert tf["d1/base_link_true"]["translation"]["x"] == pytest.approx(1.01)
    # The tool in the base frame: where the arm's kinematics put it for a base at the origin.
    q = state("d1", 0.0, 0.0, 0.0).q
    T = ARM.fk(q)
    tool = tf["d1/tool"]
    assert tool["parent_frame_id"] == "d1/base_link"
    got = [tool["translation"][k] for k in "xyz"]
    assert got == pytest.approx(T[:3, 3].tolist(), abs=1e-9)
    # The timestamp is the time given, to the nanosecond.
    assert b["timestamp"] == "1970-01-01T00:00:03Z"


def test_scene_has_robots_plans_detections_truth_and_the_task():
    s = scene()
    s.on_state(state("d1", 1.0, 2.0, 0.5))
    s.on_state(state("d3", 0.0, 0.0, 0.0, mode="fault"))
    K = 200
    base = np.column_stack([np.linspace(0, 2, K), np.zeros(K), np.zeros(K)])
    ee = np.column_stack([np.linspace(0, 2, K), np.zeros(K), np.full(K, 0.5), np.ones(K)])
    ee = np.column_stack([ee, np.zeros((K, 3))])
    s.on_plan(
        Plan(
            robot_id="d1",
            plan_id=1,
            times=np.linspace(3, 5, K),
            base=base,
            ee=ee,
            sphere_centres=np.zeros((K, 1, 3)),
            sphere_radii=np.array([0.2]),
            stamp=3.0,
        )
    )
    s.on_detection(
        ObjectDetection(
            stamp=3.0,
            robot_id="d3",
            object_id="box1",
            position=np.array([2.0, 1.0, 0.125]),
            yaw=0.3,
            size=np.array([0.5, 0.35, 0.25]),
            covariance=np.array([1e-4, 1e-4, 1e-4, 1e-3]),
            quality=0.8,
            n_points=120,
        )
    )
    s.on_truth(
        Truth(
            stamp=3.0,
            objects=[
                ObjectTruth(
                    object_id="box1",
                    pose=np.array([2.0, 1.01, 0.125, 1.0, 0, 0, 0]),
                    size=np.array([0.5, 0.35, 0.25]),
                )
            ],
        )
    )
    goal = {"goal_x": 1.0, "goal_y": -1.0, "goal_yaw": 0.0}
    assert s.on_event(TaskEvent(stamp=1.0, task_id="t1", kind="submitted", data=goal))
    grasps = {"d1_grasp_x": 1.75, "d1_grasp_y": 1.0, "d2_grasp_x": 2.25, "d2_grasp_y": 1.0}
    s.on_event(TaskEvent(stamp=2.0, task_id="t1", kind="assigned", phase="approach", data=grasps))
    progress = {"object_x": 2.0, "object_y": 1.0, "object_z": 0.125, "inter_grasp_m": 0.5}
    assert s.on_event(TaskEvent(stamp=3.0, task_id="t1", kind="progress", data=progress)) is None
    ents = {e["id"]: e for e in decode_sdk(s.scene(3.0))["entities"]}
    assert set(ents) == {
        "robot/d1",
        "arm/d1",
        "robot/d3",
        "plan/d1",
        "detection/d3/box1",
        "truth/box1",
        "task/t1",
    }
    assert ents["robot/d1"]["frame_id"] == ents["arm/d1"]["frame_id"] == "d1/base_link"
    assert len(ents["arm/d1"]["lines"][0]["points"]) == 8  # the arm's links, base to tool
    assert "fault" in ents["robot/d3"]["texts"][0]["text"]
    # A fault is drawn red, a moving robot blue.
    assert ents["robot/d3"]["cubes"][0]["color"]["r"] > 0.8
    assert ents["robot/d1"]["cubes"][0]["color"]["b"] > 0.8
    base_line, tool_line = ents["plan/d1"]["lines"]
    assert len(base_line["points"]) == PLAN_POINTS
    assert base_line["points"][-1]["x"] == pytest.approx(2.0)
    assert tool_line["points"][0]["z"] == pytest.approx(0.5)
    det = ents["detection/d3/box1"]
    assert det["cubes"][0]["size"] == pytest.approx({"x": 0.5, "y": 0.35, "z": 0.25})
    assert det["spheres"][0]["size"]["x"] == pytest.approx(0.04)  # 2 sigma each way
    assert ents["truth/box1"]["cubes"][0]["pose"]["position"]["y"] == pytest.approx(1.01)
    task = ents["task/t1"]
    assert task["arrows"][0]["pose"]["position"]["y"] == pytest.approx(-1.0)
    xs = sorted(sp["pose"]["position"]["x"] for sp in task["spheres"])
    assert xs == pytest.approx([1.75, 2.0, 2.25])  # the grasps and the estimate between them
    table = s.task_table()["tasks"]
    assert table[0]["robots"] == "d1,d2" and table[0]["status"] == "active"
    assert table[0]["inter_grasp_m"] == 0.5
    # A finished task leaves the scene; its end is an error line when it failed.
    line = s.on_event(TaskEvent(stamp=4.0, task_id="t1", kind="failed", detail="box not held"))
    assert line is not None
    logged = decode_sdk(line)
    assert logged["level"] == "ERROR" and "box not held" in logged["message"]
    ids = {e["id"] for e in decode_sdk(s.scene(4.0))["entities"]}
    assert "task/t1" not in ids


def test_the_arm_is_redrawn_when_a_joint_moves_a_milliradian():
    """Below ARM_DRAW_TOL_RAD of every joint since the last drawing the arm and its tool frame
    stay as drawn; at it, both follow the joints."""
    s = scene()
    st = state("d1", 0.0, 0.0, 0.0)
    s.on_state(st)

    def tool() -> dict:
        return by_child(decode_sdk(s.transforms(3.0)))["d1/tool"]["rotation"]

    def arm() -> list[dict]:
        ents = {e["id"]: e for e in decode_sdk(s.scene(3.0))["entities"]}
        return ents["arm/d1"]["lines"][0]["points"]

    tool0, points0 = tool(), arm()
    for dq, redrawn in ((0.5 * ARM_DRAW_TOL_RAD, False), (ARM_DRAW_TOL_RAD, True)):
        moved = st.model_copy(update={"q": st.q.copy()})
        moved.q[3] += dq  # the first arm joint
        s.on_state(moved)
        assert (tool() != tool0) == redrawn and (arm() != points0) == redrawn


def test_robot_series_has_what_a_plot_shows():
    s = scene()
    s.on_state(state("d1", 1.0, 2.0, 0.5))
    s.on_truth(Truth(stamp=3.0, robots={"d1": [1.03, 2.04, 0.5]}))
    row = s.robot_series("d1")
    assert row["press_force_n"] == 12.5
    assert row["position_sigma_m"] == pytest.approx(math.sqrt(5e-4))
    assert row["localization_error_m"] == pytest.approx(0.05)
    assert "inter_grasp_m" not in row  # in no task
    grasps = {"d1_grasp_x": 1.75, "d1_grasp_y": 1.0, "d2_grasp_x": 2.25, "d2_grasp_y": 1.0}
    s.on_event(TaskEvent(stamp=2.0, task_id="t1", kind="assigned", phase="lift", data=grasps))
    s.on_event(TaskEvent(stamp=3.0, task_id="t1", kind="progress", data={"inter_grasp_m": 0.502}))
    assert s.robot_series("d1")["inter_grasp_m"] == 0.502  # the grip's stretch, for a plot
    s.on_event(TaskEvent(stamp=4.0, task_id="t1", kind="done", phase="place"))
    assert "inter_grasp_m" not in s.robot_series("d1")


def test_carry_requests_are_checked_field_by_field():
    req = carry_request({"object": "box1", "x": 1.0, "y": -1, "yaw": 0.5})
    assert req.op == TaskOp.SUBMIT and req.task is not None
    assert req.task.goal.tolist() == [1.0, -1.0, 0.5] and req.task.strategy == "auto"
    assert (
        carry_request(
            {"object": "box1", "x": 1, "y": 0, "yaw": 0, "strategy": "two-finger"}
        ).task.strategy
        == "two-finger"
    )  # type: ignore[union-attr]
    urgent = carry_request(
        {"object": "box1", "x": 1, "y": 0, "yaw": 0, "priority": 5, "deadline_s": 90}
    ).task
    assert urgent is not None and (urgent.priority, urgent.deadline_s) == (5, 90.0)
    bad = [
        ({"object": "box1", "x": 1, "y": 0, "yaw": 0, "priority": 2.5}, "'priority'"),
        ({"object": "box1", "x": 1, "y": 0, "yaw": 0, "priority": 5000}, "'priority'"),
        ({"object": "box1", "x": 1, "y": 0, "yaw": 0, "deadline_s": 0}, "'deadline_s'"),
        ({"object": "box1", "x": 1, "y": 0, "yaw": 0, "deadline_s": "soon"}, "'deadline_s'"),
        ({"x": 1, "y": 0, "yaw": 0}, "'object' is missing"),
        ({"object": "", "x": 1, "y": 0, "yaw": 0}, "'object'"),
        ({"object": "box1", "x": "1", "y": 0, "yaw": 0}, "'x'"),
        ({"object": "box1", "x": 1, "y": float("nan"), "yaw": 0}, "'y'"),
        ({"object": "box1", "x": 1, "y": 0, "yaw": True}, "'yaw'"),
        ({"object": "box1", "x": 1, "y": 0, "yaw": 0, "strategy": "weld"}, "'strategy'"),
        ({"object": "box1", "x": 1, "y": 0, "yaw": 0, "speed": 2}, "['speed']"),
        ({"object": "bad key/*", "x": 1, "y": 0, "yaw": 0}, "not valid"),
    ]
    for body, named in bad:
        with pytest.raises(InvalidInputError, match=None) as exc:
            carry_request(body)
        assert named in str(exc.value), (body, str(exc.value))
    assert cancel_request({"task_id": "t3"}).task_id == "t3"
    with pytest.raises(InvalidInputError, match="'task_id'"):
        cancel_request({})


def test_the_shipped_layout_is_the_generators_for_the_packaged_fleet():
    from agents.cli import DEFAULT_FLEET_FILE
    from agents.settings import load_fleet
    from comanip.layout import layout_json

    shipped = (Path(__file__).resolve().parents[2] / "deploy/foxglove/comanip.json").read_text()
    robots = sorted(load_fleet(DEFAULT_FLEET_FILE).robots)
    assert shipped == layout_json(robots), (
        "regenerate: comanip view --write-layout deploy/foxglove/comanip.json"
    )
    # Every topic it plots is one the view publishes.
    layout = json.loads(shipped)
    text = json.dumps(layout)
    for r in robots:
        assert f"/robots/{r}/state.press_force_n" in text
    assert '"/tasks.tasks"' in text and '"/events"' in text


def test_truth_series_has_the_physics_contact_forces():
    s = scene()
    assert s.truth_series() == {}
    s.on_truth(
        Truth(
            stamp=5.0,
            objects=[
                ObjectTruth(
                    object_id="box1",
                    pose=np.array([1.0, 0.5, 0.3, math.cos(0.25), 0, 0, math.sin(0.25)]),
                    size=np.array([0.5, 0.35, 0.25]),
                    contact_forces_n={"d1": 18.5, "d2": 21.0},
                )
            ],
            robots={"d1": [0.2, 0.5, 0.0]},
        )
    )
    row = s.truth_series()
    (box,) = row["objects"]
    assert box["contact_forces_n"] == {"d1": 18.5, "d2": 21.0}
    assert (box["z"], box["yaw"]) == pytest.approx((0.3, 0.5))
    assert row["robots"]["d1"] == [0.2, 0.5, 0.0]


def test_the_site_map_is_a_grid_of_its_cells_at_its_origin():
    cells = np.zeros((4, 6), dtype=np.int8)
    cells[0, :] = 100  # the bottom row: a wall
    cells[3, 5] = -1
    site = SiteMap(cells=cells, resolution_m=0.05, origin=(-3.0, -2.0, 0.0))
    assert FleetScene({}).map_grid(0.0) is None
    grid = decode_sdk(FleetScene({}, site).map_grid(1.0))
    assert grid["frame_id"] == "site" and grid["column_count"] == 6
    assert grid["row_stride"] == 6 and grid["cell_stride"] == 1
    assert grid["cell_size"] == pytest.approx({"x": 0.05, "y": 0.05})
    assert (grid["pose"]["position"]["x"], grid["pose"]["position"]["y"]) == (-3.0, -2.0)
    assert grid["fields"][0]["name"] == "occupancy" and grid["fields"][0]["type"] == "INT8"
    data = np.frombuffer(base64.b64decode(grid["data"]), dtype=np.int8).reshape(4, 6)
    assert (data == cells).all()


def test_occupied_cells_are_covered_by_rectangles_exactly_once():
    rng = np.random.default_rng(5)
    for density in (0.0, 0.1, 0.5, 0.9, 1.0):
        occ = rng.random((23, 17)) < density
        cover = np.zeros(occ.shape, dtype=int)
        for i0, i1, j0, j1 in occupied_rectangles(occ):
            assert 0 <= i0 < i1 <= occ.shape[0] and 0 <= j0 < j1 <= occ.shape[1]
            cover[i0:i1, j0:j1] += 1
        assert (cover == occ).all(), density
    walls = np.zeros((40, 60), dtype=bool)
    walls[[0, -1], :] = walls[:, [0, -1]] = True
    walls[10:20, 25:30] = True  # a pillar
    assert len(occupied_rectangles(walls)) == 5  # two long walls, two short ones, the pillar


def test_map_obstacles_are_blocks_where_the_map_is_occupied():
    """``/map/obstacles``: each block sits on the map's occupied cells, in the site frame of the
    map's origin (turned by its yaw), and together they cover the occupied area."""
    cells = np.zeros((20, 30), dtype=np.int8)
    cells[5:9, 10:20] = 100  # a shelf, 0.5 x 0.2 m
    cells[15, 3] = 100
    yaw = 0.5
    site = SiteMap(cells=cells, resolution_m=0.05, origin=(1.0, -2.0, yaw))
    assert FleetScene({}).map_obstacles(0.0) is None
    (entity,) = decode_sdk(FleetScene({}, site).map_obstacles(1.0))["entities"]
    assert entity["frame_id"] == "site" and entity["id"] == "map/obstacles"
    cubes = sorted(entity["cubes"], key=lambda c: -c["size"]["x"])
    assert len(cubes) == 2
    area = sum(c["size"]["x"] * c["size"]["y"] for c in cubes)
    assert area == pytest.approx((cells == 100).sum() * 0.05**2)
    shelf = cubes[0]
    assert (shelf["size"]["x"], shelf["size"]["y"]) == pytest.approx((0.5, 0.2))
    # Its centre: 15 cells along the map's x, 7 along its y, from the origin, turned by yaw.
    lx, ly = 15 * 0.05, 7 * 0.05
    want = (
        1.0 + math.cos(yaw) * lx - math.sin(yaw) * ly,
        -2.0 + math.sin(yaw) * lx + math.cos(yaw) * ly,
    )
    got = shelf["pose"]["position"]
    assert (got["x"], got["y"]) == pytest.approx(want)
    assert yaw_of(shelf["pose"]["orientation"]) == pytest.approx(yaw)


def test_every_truth_taken_in_is_logged_whatever_tick_the_series_fall_on(tmp_path) -> None:
    # The simulator's truth (10 Hz) and the series' rows (10 Hz of the fleet's clock) alias:
    # a truth that arrives on a tick between two series rows is logged with the next row.
    import foxglove
    from mcap.reader import make_reader

    from comanip.view import Inbox, SceneLogger
    from common.messages import encode

    ctx = foxglove.Context()
    out = tmp_path / "run.mcap"
    writer = foxglove.open_mcap(str(out), context=ctx)
    logger = SceneLogger(ctx, scene())
    truths = 0
    for k in range(40):  # ticks 50 ms apart
        t = 3.0 + 0.05 * k
        inbox = Inbox()
        st = state("d1", 1.0, 2.0, 0.5).model_copy(update={"stamp": t})
        inbox.latest["robot/d1/state"] = (RobotState, encode(st))
        if k % 2 == 1:  # a truth on every other tick, the series due on the others
            truth = Truth(stamp=t, robots={"d1": [1.0, 2.0, 0.5]})
            inbox.latest["sim/truth"] = (Truth, encode(truth))
            truths += 1
        logger.tick(inbox)
    writer.close()
    topics = [ch.topic for _, ch, _ in make_reader(out.open("rb")).iter_messages()]
    # With every series row after the first truth: as many as the robot's rows, less the first.
    assert topics.count("/truth") >= topics.count("/robots/d1/state") - 1 > truths / 2, topics
