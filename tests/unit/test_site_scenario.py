"""Scenarios on the cluttered sites, and the demo's static-obstacle metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from comanip.report import static_clearance, write_report
from comanip.scenario import SITE_GOALS, Scenario, site_scenario, world_for
from comanip.site_scenario import SENSOR_RANGE_M, random_site_scenario, site_world, team_bases
from common.errors import InvalidInputError
from common.footprint import FOOTPRINT_HALF_M
from coordinator import planning
from sim.world_config import load_world


@pytest.mark.parametrize("seed", [1000, 1001])
def test_a_lab_scenario_puts_obstacles_between_the_box_and_its_goal(seed: int) -> None:
    s = random_site_scenario("lab", seed)
    assert s == random_site_scenario("lab", seed), "a seed gives one scenario"
    cfg, site_map = site_world("lab")
    world = world_for(s)
    assert world.obstacles == cfg.obstacles and world.arena == cfg.arena
    assert {r.id: (r.start.x, r.start.y, r.start.yaw) for r in world.robots} == s.starts
    # Some pair of carriers can carry it, and not along the straight line.
    results = [
        planning.plan_team_carry(
            site_map, s.box_pose, s.goal, s.box_size, team_bases(s.box_pose, s.box_size, axis)
        )
        for axis in (0, 1)
    ]
    paths = [r for r in results if isinstance(r, planning.SE2Path)]
    assert paths and not any(p.straight for p in paths)
    robot = planning.FootprintChecker(site_map, planning.robot_footprint(), 0.05)
    for rid, p in s.starts.items():
        assert robot.clear(p, 0.25), rid
        d = math.dist(p[:2], s.box_pose[:2])
        if rid in ("d1", "d2"):
            assert d >= 1.5, "the carriers start away from the box"
        else:
            assert SENSOR_RANGE_M[0] <= d <= SENSOR_RANGE_M[1]


def test_a_sites_own_task_and_bad_sites() -> None:
    s = site_scenario("lab")
    cfg = load_world("lab")
    assert s.goal == SITE_GOALS["lab"] and s.box_pose == (-1.2, 0.3, 0.0)
    assert s.starts["d1"] == (cfg.robots[0].start.x, cfg.robots[0].start.y, 0.0)
    with pytest.raises(InvalidInputError, match="site 'moon' is not valid"):
        Scenario(site="moon").check()
    with pytest.raises(InvalidInputError, match=r"\|x\| <= 3.5 m .* site 'lab'"):
        Scenario(site="lab", box_pose=(3.8, 0.0, 0.0), goal=(0.0, 0.0, 0.0)).check()


def test_static_clearance_is_the_gap_to_the_nearest_obstacle_or_wall() -> None:
    world = load_world("lab")
    # pillar_1: a 0.3 m cylinder at (-1.5, -1.2); a robot facing +x with its front 0.1 m short.
    x = -1.5 - 0.15 - 0.1 - FOOTPRINT_HALF_M[0]
    gap, what = static_clearance(world, {"d1": [(x, -1.2, 0.0)]}, {"d1": FOOTPRINT_HALF_M})
    assert gap == pytest.approx(0.1, abs=1e-9) and what == "d1 and pillar_1"
    # The partition's west face is at x = 0.4; a box 0.5 m long, 0.05 m from it.
    gap, what = static_clearance(
        world, {"box": [(0.4 - 0.3, 0.0 + 0.9, 0.0)]}, {"box": (0.25, 0.1)}
    )
    assert gap == pytest.approx(0.05, abs=1e-9) and what == "box and partition_north"
    # Beside the west wall (x = -4).
    gap, what = static_clearance(
        world, {"d2": [(-3.6, 0.0, math.pi / 2)]}, {"d2": FOOTPRINT_HALF_M}
    )
    assert gap == pytest.approx(0.4 - FOOTPRINT_HALF_M[1], abs=1e-9) and what == "d2 and the wall"
    inside, _ = static_clearance(world, {"d1": [(-1.5, -1.2, 0.3)]}, {"d1": FOOTPRINT_HALF_M})
    assert inside == 0.0


class _Rec:
    def __init__(self) -> None:
        self.events = [
            {"t": 1.0, "kind": "submitted"},
            {"t": 2.0, "kind": "assigned", "path_length_m": 3.5, "plan_ms": 120.0},
            {"t": 31.0, "kind": "done"},
        ]
        self.box = [
            (0.0, [-1.2, 0.3, 0.125, 1, 0, 0, 0]),
            (15.0, [0.0, 0.0, 0.225, 1, 0, 0, 0]),
            (30.0, [2.0, -0.4, 0.125, 1, 0, 0, 0]),
        ]
        self.progress: list[dict[str, float]] = []
        self.states = {"d1": [(0.0, [-3.0, -1.0, 0.0], "moving")]}
        self.robot_truth = {"d1": [(0.0, [-3.0, -1.0, 0.0]), (0.1, [-2.9, -1.0, 0.0])]}
        self.mpc_rates: dict[str, list[float]] = {}
        self.static_contacts: list[dict[str, object]] = []


def test_a_done_task_that_touched_an_obstacle_is_no_success(tmp_path) -> None:
    s = site_scenario("lab")
    clean = write_report(tmp_path, s, _Rec(), {"success": True, "failure_reason": ""})
    assert "success" not in clean and clean["path_length_m"] == 3.5 and clean["plan_ms"] == 120.0
    assert clean["min_static_clearance_m"] > 0.0 and clean["static_contacts"] == []
    rec = _Rec()
    rec.static_contacts = [
        {
            "who": "box",
            "obstacle": "partition_north",
            "first_t": 14.2,
            "ticks": 31,
            "max_depth_m": 0.004,
        }
    ]
    hit = write_report(tmp_path, s, rec, {"success": True, "failure_reason": ""})
    assert hit["success"] is False
    assert "box touched partition_north at 14.2 s" in hit["failure_reason"]
    assert np.isfinite(hit["min_static_clearance_m"])
