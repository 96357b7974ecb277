"""What an agent publishes about itself (pure): RobotState from the supervisor's status, Plans
from the controller's plans."""

from __future__ import annotations

import numpy as np
import pytest

from agents.control import ControlPlan
from agents.driver import DriverState
from agents.goals import check_goal
from agents.reports import plan_message, robot_state
from agents.settings import AgentSettings
from agents.supervisor import AgentStatus
from common.messages import Goal, RobotMode, Variant, decode, encode
from common.robot import home_configuration, load_robot

ROBOT = load_robot()
SETTINGS = AgentSettings(robot_id="d1")
Q0 = home_configuration(ROBOT)


def state(t: float) -> DriverState:
    return DriverState(t, t, Q0, np.zeros(ROBOT.nq), np.zeros(3), 0.1, 0.0)


def test_robot_state_reports_the_status_and_a_mode_override() -> None:
    status = AgentStatus(RobotMode.FAULT, "g1", False, "no fresh state", 49.5)
    msg = robot_state("d1", Variant.ARM, status, state(3.0), 4.5, 7)
    assert msg.mode is RobotMode.FAULT and msg.fault_reason == "no fresh state"
    assert msg.goal_id == "g1" and msg.mpc_rate_hz == 49.5 and msg.rejected == 7
    assert msg.ee_force_n == 4.5 and msg.stamp == 3.0
    stopped = robot_state("d1", Variant.ARM, status, state(3.0), 0.0, 0, RobotMode.STOPPED)
    assert stopped.mode is RobotMode.STOPPED


def test_a_plan_without_a_solution_stands_still_over_the_horizon() -> None:
    msg = plan_message(ROBOT, SETTINGS, 5, state(2.0), None, None, [])
    assert msg.plan_id == 5 and msg.goal_id == ""
    assert msg.times.tolist() == [2.0, 2.0 + SETTINGS.horizon_s]
    assert np.allclose(msg.base, Q0[:3])
    assert msg.progress == 1.0 and msg.eta_s == 0.0 and not msg.goal_reached
    assert msg.ee.shape == (2, 7) and msg.sphere_centres.shape[0] == 2


def test_a_plan_samples_the_prediction_and_reports_progress_and_eta() -> None:
    goal = Goal(stamp=0.0, goal_id="g", kind="base", base_pose=np.array([1.0, 0.0, 0.0]))
    active = check_goal(goal, ROBOT, Q0, 0.0)
    n = SETTINGS.horizon_nodes + 1
    times = np.linspace(2.0, 2.0 + SETTINGS.horizon_s, n)
    states = np.repeat(Q0[None], n, axis=0)
    plan = ControlPlan(True, times, states, None, 3.5, 1, 2.0, np.ones(ROBOT.nq))
    msg = plan_message(ROBOT, SETTINGS, 6, state(2.0), plan, active, [])
    assert len(msg.times) == SETTINGS.plan_samples
    assert msg.times[0] == 2.0 and msg.times[-1] == pytest.approx(times[-1])
    assert msg.progress == pytest.approx(0.0) and msg.eta_s == 3.5
    active.reached = True
    assert plan_message(ROBOT, SETTINGS, 7, state(2.0), plan, active, []).eta_s == 0.0


def test_what_is_published_unvalidated_is_what_a_receiver_accepts_and_validation_builds() -> None:
    goal = Goal(stamp=0.0, goal_id="g", kind="base", base_pose=np.array([1.0, 0.0, 0.0]))
    active = check_goal(goal, ROBOT, Q0, 0.0)
    n = SETTINGS.horizon_nodes + 1
    plan = ControlPlan(
        True,
        np.linspace(2.0, 2.0 + SETTINGS.horizon_s, n),
        np.repeat(Q0[None], n, axis=0),
        None,
        3.5,
        1,
        2.0,
        np.ones(ROBOT.nq),
    )
    status = AgentStatus(RobotMode.MOVING, "g", False, "", 49.5)
    for msg in (
        robot_state("d1", Variant.ARM, status, state(3.0), 4.5, 7, ee_load_n=np.ones(3)),
        plan_message(ROBOT, SETTINGS, 6, state(2.0), plan, active, []),
    ):
        cls = type(msg)
        validated = cls.model_validate(msg.model_dump(), context={"wire": False})
        assert encode(decode(cls, encode(msg))) == encode(msg) == encode(validated)
