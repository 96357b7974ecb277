"""The lidar's fast cast (:mod:`sim.lidar`) against a plain reference: every ray cast with
``mj_ray`` against the whole model (floor and walls included), on the thesis world in poses
that put robots, arms and the box near and in front of each other's sensors."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from sim.lidar import Lidar
from sim.world import SimWorld
from sim.world_config import ObstacleConfig, Pose2D, load_world

pytestmark = pytest.mark.integration


def _reference(lidar: Lidar, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Hit points in the sensor frame, ray by ray with ``mj_ray`` over every geom group: the
    nearest hit counts, a hit on the robot's own body gives no point (but occludes), and so does
    a distance outside [min_range, max_range]."""
    R = data.site_xmat[lidar.site_id].reshape(3, 3)
    origin = data.site_xpos[lidar.site_id].copy()
    geomid = np.zeros(1, dtype=np.int32)
    lo, hi = lidar.config.min_range_m, lidar.config.max_range_m
    points = []
    for d_sensor in lidar.dirs:
        vec = R @ d_sensor
        dist = mujoco.mj_ray(model, data, origin, vec, None, 1, lidar.body_id, geomid)
        if geomid[0] < 0 or lidar.own_geoms[geomid[0]] or not lo <= dist <= hi:
            continue
        points.append(d_sensor * dist)
    return np.array(points, dtype=np.float32).reshape(-1, 3)


def _scatter(world: SimWorld, rng: np.random.Generator, spacing_m: float) -> None:
    """Robots at random poses at least ``spacing_m`` apart in the arena, arms at random joint
    angles, the box at a random pose (possibly lifted and tilted); kinematics only."""
    m, d = world.model, world.data
    half = world.config.arena.size_m[0] / 2 - 0.5
    placed: list[np.ndarray] = []
    for rid in world.robot_ids:
        r = world._robot(rid)
        for _ in range(10_000):
            xy = rng.uniform(-half, half, 2)
            if all(np.linalg.norm(xy - p) >= spacing_m for p in placed):
                break
        else:
            raise AssertionError(f"no place for {rid} {spacing_m} m from the others: {placed}")
        placed.append(xy)
        d.qpos[r.qadr_base] = [xy[0], xy[1], rng.uniform(-math.pi, math.pi)]
        if r.has_arm:
            d.qpos[r.qadr_arm] = rng.uniform(
                np.maximum(r.arm_lower, -2.5), np.minimum(r.arm_upper, 2.5)
            )
    box = world.box_names[0]
    quat = rng.normal(size=4) if rng.random() < 0.5 else np.array([1.0, 0.0, 0.0, rng.normal()])
    xy = rng.uniform(-1.0, 1.0, 2)
    world.set_box_pose(
        box, np.concatenate([xy, [rng.uniform(0.125, 0.8)], quat / np.linalg.norm(quat)])
    )
    mujoco.mj_kinematics(m, d)


def _assert_same(world: SimWorld) -> None:
    for rid in world.robot_ids:
        lidar = world._robot(rid).lidar
        assert lidar is not None
        fast = lidar.cast(world.data)
        ref = _reference(lidar, world.model, world.data)
        assert fast.dtype == np.float32
        assert fast.shape == ref.shape, f"{rid}: {fast.shape[0]} points, reference {ref.shape[0]}"
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-5, err_msg=rid)


def test_lidar_matches_mj_ray_at_the_thesis_start() -> None:
    world = SimWorld(load_world("thesis").with_ideal_sensors())  # ray by ray against mj_ray
    _assert_same(world)
    world.step_for(0.5)
    _assert_same(world)


@pytest.mark.parametrize("spacing_m", [0.9, 1.6])
def test_lidar_matches_mj_ray_with_robots_arms_and_box_scattered(spacing_m: float) -> None:
    world = SimWorld(load_world("thesis").with_ideal_sensors())  # ray by ray against mj_ray
    rng = np.random.default_rng(7 if spacing_m < 1 else 11)
    for _ in range(6):
        _scatter(world, rng, spacing_m)
        _assert_same(world)


def test_lidar_matches_mj_ray_among_static_obstacles() -> None:
    # Static obstacles on the world body (boxes, a cylinder), and one that is fully transparent (mj_ray does not
    # see it, so neither may the lidar).
    obstacles = [
        ObstacleConfig(name="pillar", size=(0.2, 0.2, 0.6), pose=Pose2D(x=1.0, y=-1.2)),
        ObstacleConfig(name="block", size=(0.5, 0.3, 0.15), pose=Pose2D(x=-1.1, y=1.3, yaw=0.4)),
        ObstacleConfig(name="glass", size=(0.4, 0.05, 0.4), pose=Pose2D(y=-2.0), rgba=(1, 1, 1, 0)),
        ObstacleConfig(
            name="column", shape="cylinder", size=(0.3, 0.3, 0.8), pose=Pose2D(x=-0.3, y=-1.4)
        ),
    ]
    world = SimWorld(
        load_world("thesis").with_ideal_sensors().model_copy(update={"obstacles": obstacles})
    )
    _assert_same(world)
    rng = np.random.default_rng(5)
    for _ in range(4):
        _scatter(world, rng, 0.9)
        _assert_same(world)


def test_returns_on_mapped_walls_are_not_boxes(tmp_path) -> None:
    """Datasheet noise, a sensor robot looking into an arena corner with a box 0.5 m off each
    wall: fitted alone, the corner's L of wall returns passes for a box; with the site map's
    distance field (the map a site ships, `comanip map export`), only the box is left."""
    from agents.perception import sweep_detections
    from common.site_map import load_site_map, save_site_map
    from sim.site_map import world_site_map

    config = load_world("thesis")
    site = load_site_map(save_site_map(world_site_map(config), tmp_path / "map.yaml"))
    world = SimWorld(config)
    world.set_box_pose(world.box_names[0], np.array([2.3, 2.3, 0.125, 1.0, 0.0, 0.0, 0.0]))
    corner_views = {False: 0, True: 0}
    box_seen = {False: 0, True: 0}
    for k in range(6):
        for rid in world.robot_ids:  # out of the way, the sensor robot 2 m from the corner
            q = world.q(rid).copy()
            q[:3] = (-2.0 + 0.8 * world.robot_ids.index(rid), -2.2, 0.0)
            if rid == "d3":
                q[:3] = (1.2, 1.0 + 0.05 * k, 0.9)
            world.set_configuration(rid, q)
        world.step_for(0.1)
        r = world._robot("d3")
        assert r.lidar is not None
        points = r.lidar.cast(world.data)
        T = np.eye(4)
        T[:3, :3] = world.data.site_xmat[r.lidar.site_id].reshape(3, 3)
        T[:3, 3] = world.data.site_xpos[r.lidar.site_id]
        poses = [tuple(float(v) for v in world.base_pose(x)[:3]) for x in world.robot_ids]
        own = poses[world.robot_ids.index("d3")]
        for with_map in (False, True):
            dets = sweep_detections(
                "d3",
                world.time,
                points,
                T,
                [own, *[p for p in poses if p != own]],
                static_distance=site.distance_to_occupied if with_map else None,
            )
            for d in dets:
                if np.linalg.norm(d.position[:2] - [2.3, 2.3]) < 0.15:
                    box_seen[with_map] += 1
                elif np.max(np.abs(d.position[:2])) > 2.6:
                    corner_views[with_map] += 1
    assert corner_views[False] > 0, "the corner never passed for a box: this test shows nothing"
    assert corner_views[True] == 0
    assert box_seen[True] == 6
