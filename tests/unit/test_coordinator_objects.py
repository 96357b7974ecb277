"""The coordinator's object tracking: robots' bodies are never boxes, even before their states."""

from __future__ import annotations

import numpy as np

from common.messages import ObjectDetection, RobotState
from common.zenoh_config import ZenohSettings
from coordinator.node import Coordinator, CoordinatorSettings, RobotEntry

ROBOTS = {
    "d1": (-1.6, -0.4, 0.0),
    "d2": (1.6, 0.4, np.pi),
    "d3": (-1.5, -1.5, 0.785),
    "d4": (1.5, 1.5, -2.356),
}
BOX = (0.0, 0.0, 0.141)


def _state(rid: str, stamp: float) -> RobotState:
    x, y, yaw = ROBOTS[rid]
    variant = "arm" if rid in ("d1", "d2") else "sensors"
    n = 9 if variant == "arm" else 3
    q = np.zeros(n)
    q[:3] = (x, y, yaw)
    return RobotState(
        stamp=stamp,
        robot_id=rid,
        variant=variant,
        mode="idle",
        q=q,
        dq=np.zeros(n),
        base_twist=np.zeros(3),
    )


def _det(rid: str, xyz, size, stamp: float, quality: float = 1.0) -> ObjectDetection:
    return ObjectDetection(
        stamp=stamp,
        robot_id=rid,
        object_id="box",
        position=np.asarray(xyz, float),
        yaw=0.0,
        size=np.asarray(size, float),
        covariance=np.full(4, 1e-3),
        quality=quality,
        n_points=50,
    )


def _coordinator(tmp_path, fleet_wait_s: float) -> Coordinator:
    s = CoordinatorSettings(
        db_path=str(tmp_path / "tasks.db"), fleet_robots=tuple(ROBOTS), fleet_wait_s=fleet_wait_s
    )
    return Coordinator(s, ZenohSettings(mode="peer", multicast_scouting=False))


def _sweep(c: Coordinator, t: float, placed: set[str]) -> None:
    """d3 sees the box and d4's body, d4 sees the box and d3's body; ``placed``: robots whose
    states the coordinator has."""
    for rid in ROBOTS:
        e = c.robots.setdefault(rid, RobotEntry(rid, alive=True))
        if rid in placed:
            e.state = _state(rid, t)
    c.robots["d3"].detections = {
        0: _det("d3", BOX, (0.47, 0.36, 0.28), t),
        1: _det("d3", (1.5, 1.5, 0.09), (0.67, 0.47, 0.18), t),
    }
    c.robots["d4"].detections = {
        0: _det("d4", BOX, (0.47, 0.36, 0.28), t),
        1: _det("d4", (-1.5, -1.5, 0.09), (0.67, 0.47, 0.18), t),
    }
    c._update_objects(t)


def test_no_object_is_named_before_every_robot_has_said_where_it_stands(tmp_path) -> None:
    c = _coordinator(tmp_path, fleet_wait_s=60.0)
    _sweep(c, 1.0, placed={"d1", "d2"})  # d3's and d4's states not in yet
    assert c.objects == {}
    _sweep(c, 1.1, placed=set(ROBOTS))
    assert sorted(c.objects) == ["box1"]
    assert np.linalg.norm(c.objects["box1"].fused.position[:2]) < 0.01


def test_an_object_that_turns_out_to_be_a_robot_is_dropped_and_its_name_freed(tmp_path) -> None:
    c = _coordinator(tmp_path, fleet_wait_s=0.0)  # no wait: the old behaviour's race
    _sweep(c, 1.0, placed={"d1", "d2"})
    assert len(c.objects) == 3  # the box and both sensors robots' bodies
    _sweep(c, 1.1, placed=set(ROBOTS))
    assert len(c.objects) == 1
    (obj,) = c.objects.values()
    assert np.linalg.norm(obj.fused.position[:2]) < 0.01
    # A new object takes the lowest free name.
    c.robots["d3"].detections[2] = _det("d3", (0.0, 1.5, 0.1), (0.4, 0.3, 0.2), 1.2)
    c.robots["d4"].detections[2] = _det("d4", (0.0, 1.5, 0.1), (0.4, 0.3, 0.2), 1.2)
    c._update_objects(1.2)
    assert len(c.objects) == 2 and len(set(c.objects)) == 2
    assert all(n.startswith("box") for n in c.objects)


def test_a_wall_corner_seen_as_an_l_is_no_object(tmp_path) -> None:
    # Seed 1012: two robots' lidars saw the arena's corner as a 1.02 x 0.14 x 0.47 m "box"
    # before the box itself, and it took the name box1.
    c = _coordinator(tmp_path, fleet_wait_s=0.0)
    for rid in ROBOTS:
        c.robots[rid] = RobotEntry(rid, alive=True, state=_state(rid, 1.0))
    c.robots["d3"].detections = {
        0: _det("d3", (2.49, -2.93, 0.32), (1.02, 0.14, 0.47), 1.0),
        1: _det("d3", BOX, (0.47, 0.36, 0.28), 1.0),
    }
    c._update_objects(1.0)
    assert sorted(c.objects) == ["box1"]
    assert np.linalg.norm(c.objects["box1"].fused.position[:2]) < 0.01
