"""Demo scenarios and report metrics (pure)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from comanip.report import compute_metrics, footprint_distance, min_clearance, true_grasp_stretch
from comanip.scenario import (
    BOX_HEIGHT_M,
    BOX_LENGTH_M,
    BOX_MASS_KG,
    BOX_WIDTH_M,
    Scenario,
    random_scenario,
    world_for,
)
from common.errors import InvalidInputError
from common.robot import home_configuration, load_robot


@pytest.mark.parametrize("seed", range(40))
def test_random_scenarios_stay_in_range(seed):
    s = random_scenario(seed)
    L, W, H = s.box_size
    assert BOX_LENGTH_M[0] <= L <= BOX_LENGTH_M[1] and BOX_WIDTH_M[0] <= W <= min(L, BOX_WIDTH_M[1])
    assert BOX_HEIGHT_M[0] <= H <= BOX_HEIGHT_M[1]
    assert BOX_MASS_KG[0] <= s.box_mass_kg <= BOX_MASS_KG[1] and s.box_mass_kg > 0.5
    assert math.hypot(s.goal[0] - s.box_pose[0], s.goal[1] - s.box_pose[1]) >= 1.0
    starts = s.starts
    assert set(starts) == {"d1", "d2", "d3", "d4"}
    for a, b in itertools.combinations(starts, 2):
        assert footprint_distance(starts[a], starts[b]) > 0.3, (a, b)
    w = world_for(s)
    assert [r.id for r in w.robots] == ["d1", "d2", "d3", "d4"]
    assert w.robots[0].variant == "arm" and w.robots[2].variant == "sensors"


def test_bad_scenarios_are_named():
    with pytest.raises(InvalidInputError, match=r"box length 0\.9"):
        Scenario(box_size=(0.9, 0.3, 0.2)).check()
    with pytest.raises(InvalidInputError, match=r"mass 0\.3"):
        Scenario(box_mass_kg=0.3).check()
    with pytest.raises(InvalidInputError, match=r"at least 1\.0 m"):
        Scenario(goal=(0.5, 0.0, 0.0)).check()


def test_footprints_and_clearance():
    assert footprint_distance((0, 0, 0), (0.69 + 0.2, 0, 0)) == pytest.approx(0.2, abs=0.01)
    assert footprint_distance((0, 0, 0), (0.3, 0, 0)) == 0.0
    states = {"a": [(0.0, [0.0, 0.0, 0.0], "idle")], "b": [(0.0, [1.0, 0.0, 0.0], "idle")]}
    assert min_clearance(states) == pytest.approx(0.31, abs=0.01)


class _Rec:
    def __init__(self):
        self.events = [{"t": 1.0, "kind": "submitted"}, {"t": 31.0, "kind": "done"}]
        self.box = [(30.0, [1.19, 0.61, 0.125, math.cos(0.25), 0, 0, math.sin(0.25)])]
        self.progress = [{"t": 10.0, "inter_grasp_m": 0.57}, {"t": 11.0, "inter_grasp_m": 0.585}]
        self.states = {
            "d1": [(0.0, [0.0, 1.5, 0.0], "moving")],
            "d2": [(0.0, [0.0, -1.5, 0.0], "moving")],
        }
        self.mpc_rates = {"d1": [60.0] * 20, "d2": [55.0] * 20}


def test_metrics():
    m = compute_metrics(Scenario(goal=(1.2, 0.6, 0.5)), _Rec(), {})
    assert m["sim_duration_s"] == 30.0
    assert m["box_final_error_m"] == pytest.approx(math.hypot(0.01, 0.01), abs=1e-4)
    assert m["box_final_yaw_error_rad"] == pytest.approx(0.0, abs=1e-3)
    assert m["max_grasp_stretch_m"] == pytest.approx(0.015, abs=1e-6)
    assert m["mpc_rate_hz_min"] == 55.0
    assert m["regrasps"] == 0


def test_regrasps_are_the_returns_to_the_pre_grasp_after_a_lift():
    from comanip.report import regrasps

    phases = ["approach", "pre_grasp", "grasp", "lift", "carry", "pre_grasp", "grasp", "lift"]
    events = [{"t": float(i), "kind": "phase", "phase": p} for i, p in enumerate(phases)]
    assert regrasps(events) == 1
    assert regrasps(events[:5]) == 0
    assert regrasps([*events, {"t": 9.0, "kind": "phase", "phase": "pre_grasp"}]) == 2


def test_a_done_task_that_never_lifted_the_box_is_no_success(tmp_path):
    from comanip.report import MIN_LIFT_M, write_report

    dragged = _Rec()
    dragged.box = [(t, [0.1 * t, 0.05 * t, 0.125, 1.0, 0.0, 0.0, 0.0]) for t in range(13)]
    m = write_report(
        tmp_path, Scenario(goal=(1.2, 0.6, 0.5)), dragged, {"success": True, "failure_reason": ""}
    )
    assert m["box_max_lift_m"] == 0.0 and m["success"] is False
    assert "never lifted" in m["failure_reason"] and "dragged" in m["failure_reason"]
    carried = _Rec()
    carried.box = [
        (0.0, [0.0, 0.0, 0.125, 1, 0, 0, 0]),
        (5.0, [0.5, 0.2, 0.225, 1, 0, 0, 0]),
        (9.0, [1.19, 0.61, 0.125, 1, 0, 0, 0]),
    ]
    m = write_report(
        tmp_path, Scenario(goal=(1.2, 0.6, 0.5)), carried, {"success": True, "failure_reason": ""}
    )
    assert (
        m["box_max_lift_m"] == pytest.approx(0.1)
        and m["box_max_lift_m"] >= MIN_LIFT_M
        and "success" not in m
    )


def test_a_done_task_with_the_box_off_its_goal_is_no_success(tmp_path):
    """Lifted, then slid through the pads and dragged along the floor to 9 cm short of its goal:
    the coordinator finished the task, the ground truth says the box is not there."""
    from comanip.report import write_report

    short = _Rec()
    short.box = [
        (0.0, [0.0, 0.0, 0.125, 1, 0, 0, 0]),
        (5.0, [0.3, 0.1, 0.21, 1, 0, 0, 0]),
        (9.0, [1.12, 0.54, 0.125, 1, 0, 0, 0]),
    ]
    m = write_report(
        tmp_path, Scenario(goal=(1.2, 0.6, 0.5)), short, {"success": True, "failure_reason": ""}
    )
    assert m["success"] is False and m["box_final_error_m"] == pytest.approx(0.1, abs=1e-3)
    assert "0.100 m from its goal" in m["failure_reason"] and "ground truth" in m["failure_reason"]
    failed = write_report(
        tmp_path,
        Scenario(goal=(1.2, 0.6, 0.5)),
        short,
        {"success": False, "failure_reason": "grasp lost"},
    )
    assert (
        "success" not in failed and "failure_reason" not in failed
    )  # the task's own reason stands


def test_the_true_stretch_takes_the_simulators_bases_and_the_reported_arms():
    robot = load_robot("dingo_gen3lite")
    arm = list(home_configuration(robot)[3:])
    times = [10.0 + 0.1 * k for k in range(11)]
    # The two robots face each other 1.2 m apart and drive together along +y (a rigid grasp).
    truth = {
        "d1": [(t, [-0.6, 0.05 * k, 0.0]) for k, t in enumerate(times)],
        "d2": [(t, [0.6, 0.05 * k, math.pi]) for k, t in enumerate(times)],
    }
    # Their estimates disagree by up to 3 cm along the grasp line: a stretch only on paper.
    states = {
        "d1": [(t, [-0.6 - 0.003 * k, 0.05 * k, 0.0, *arm], "moving") for k, t in enumerate(times)],
        "d2": [(t, [0.6, 0.05 * k, math.pi, *arm], "moving") for k, t in enumerate(times)],
    }
    models = {"d1": robot, "d2": robot}
    assert true_grasp_stretch(states, truth, 10.0, 11.0, models) == pytest.approx(0.0, abs=1e-9)
    # A true base that backs off 2 cm pulls its tool 2 cm off the other's.
    truth["d2"] = [(t, [0.6 + 0.002 * k, 0.05 * k, math.pi]) for k, t in enumerate(times)]

    def tool(base):
        return robot.fk(np.array([*base, *arm]))[:3, 3]

    d0 = np.linalg.norm(tool([-0.6, 0.0, 0.0]) - tool([0.6, 0.0, math.pi]))
    d1 = np.linalg.norm(tool([-0.6, 0.5, 0.0]) - tool([0.62, 0.5, math.pi]))
    assert d1 - d0 > 0.01
    assert true_grasp_stretch(states, truth, 10.0, 11.0, models) == pytest.approx(d1 - d0)
    # Only one robot with truth: nothing to compare.
    assert true_grasp_stretch(states, {"d1": truth["d1"]}, 10.0, 11.0, models) is None


def test_a_site_task_gets_twice_the_sim_time_of_the_open_arena() -> None:
    from comanip.demo import task_timeout_s

    assert task_timeout_s("1.00", None) == pytest.approx(170.0)
    assert task_timeout_s("0.50", None) == pytest.approx(320.0)
    assert task_timeout_s("0.50", None, "lab") == pytest.approx(620.0)
    assert task_timeout_s("max", None, "warehouse") == pytest.approx(320.0)
    assert task_timeout_s("0.50", 42.0, "lab") == 42.0


@pytest.mark.parametrize(
    ("choice", "bases"),
    [
        ("omni", ("omni", "omni")),
        ("differential", ("differential", "differential")),
        ("mixed", ("omni", "differential")),
    ],
)
@pytest.mark.parametrize("site", ["thesis", "lab"])
def test_the_carriers_bases_go_to_the_world_and_the_agents_fleet_file(
    tmp_path, choice, bases, site
):
    from agents.settings import load_fleet
    from sim.site_map import agent_world_args

    s = Scenario(base=choice, site=site).check()
    world = world_for(s)
    arms = {r.id: r for r in world.robots if r.variant == "arm"}
    assert tuple(arms[r].base for r in ("d1", "d2")) == bases
    assert all(r.base == "omni" for r in world.robots if r.variant == "sensors")
    args = agent_world_args(world, tmp_path)
    if choice == "omni":
        assert "--fleet" not in args  # the packaged fleet file's models are the world's
        return
    fleet = load_fleet(args[args.index("--fleet") + 1])
    for rid, r in arms.items():
        settings = fleet.settings_for(rid)
        assert settings.robot_model == r.model_name
        assert settings.mount is not None  # the packaged fleet's mounts and settings stay
    assert fleet.settings_for("d3").robot_model == "dingo_sensors"


def test_a_base_choice_that_is_not_one_is_refused_with_the_choices():
    with pytest.raises(InvalidInputError, match=r"base 'tracked' is not valid: use one of"):
        Scenario(base="tracked").check()  # type: ignore[arg-type]
