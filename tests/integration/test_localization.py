"""Localization in the physics: two robots drive a course in the thesis world with datasheet
noise, their lidars cast in MuJoCo. Odometry alone drifts by decimetres; the estimate on the
site map stays within 2 cm of the ground truth. A map of another site is detected."""

from __future__ import annotations

import numpy as np
import pytest

from agents.localization import LocalizationSettings, Localizer, MapMatcher
from bench.localization import course_twist, run_course
from common.messages import Command
from common.robot import load_robot
from sim.site_map import world_site_map
from sim.world import SimWorld
from sim.world_config import ArenaConfig, load_world

pytestmark = pytest.mark.integration


def test_the_estimate_holds_where_odometry_drifts() -> None:
    out = run_course(load_world("thesis"), seconds=20.0)
    assert out["noise"]["odom_linear_frac"] == 0.03 and out["noise"]["lidar_range_m"] == 0.03
    assert out["odometry_only_error_m_max"] > 0.05
    assert out["pose_error_m_max"] < 0.02
    assert out["yaw_error_rad_p95"] < 0.01
    assert out["relative_pose_error_m_p95"] < 0.02
    assert out["rejected_matches"] <= 0.05 * out["updates"] and not out["faults"]


def test_a_map_of_another_site_faults_the_localizer() -> None:
    config = load_world("thesis")
    world = SimWorld(config)
    # The map of a 5 x 5 m room, for a robot in the 6 x 6 m arena.
    wrong = world_site_map(config.model_copy(update={"arena": ArenaConfig(size_m=(5.0, 5.0))}))
    settings = LocalizationSettings()
    loc = Localizer(MapMatcher(wrong, settings), settings)
    model = load_robot(world.description("d1").name)
    T = model.fk(np.zeros(model.nq), "lidar_link")
    seq = -1
    for _ in range(400):  # 4 s
        t = world.time
        world.set_command(
            "d1", Command(robot_id="d1", stamp=t, base_twist=np.array(course_twist(t)))
        )
        world.step_for(0.01)
        js = world.joint_state("d1")
        loc.on_odometry(js.stamp, (float(js.q[0]), float(js.q[1]), float(js.q[2])))
        if world.scan_seq("d1") != seq:
            seq = world.scan_seq("d1")
            scan = world.scan("d1")
            loc.on_scan(scan.stamp, np.asarray(scan.points, dtype=float) @ T[:3, :3].T + T[:3, 3])
    assert loc.fault.startswith("localization lost") and "do not match the site map" in loc.fault
