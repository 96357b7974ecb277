"""The agent's supervisor (pure): goals, the goal-reached rule, faults and their recovery, driven
with made-up driver states and plans on a fake clock (no Zenoh, no threads)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.control import ControlPlan, Drive
from agents.driver import DriverState
from agents.goals import ActiveGoal, Tolerance, min_jerk
from agents.settings import AgentSettings
from agents.supervisor import (
    AgentSupervisor,
    Fault,
    GoalCheck,
    GoalRejected,
    MpcGrid,
    MpcStep,
)
from common.messages import Goal, GoalKind, GripperCommand, RobotMode
from common.robot import home_configuration, load_robot
from common.se3 import pose_to_xyzquat

ROBOT = load_robot()
SETTINGS = AgentSettings(robot_id="d1")
Q0 = home_configuration(ROBOT)
PERIOD_S = 1.0 / SETTINGS.mpc_rate_hz
CLOSE = GripperCommand(mode="force", value=1.0)


def state(t: float, q: np.ndarray = Q0, dq: np.ndarray | None = None) -> DriverState:
    """A driver state at driver time ``t`` [s], received at wall time ``t`` too."""
    return DriverState(
        stamp=t,
        received_wall_s=t,
        q=q,
        dq=np.zeros(ROBOT.nq) if dq is None else dq,
        base_twist=np.zeros(3),
        gripper_position_rad=0.0,
        gripper_effort=0.0,
    )


def plan(t: float, ok: bool = True) -> ControlPlan:
    return ControlPlan(
        ok=ok,
        times=np.array([t, t + SETTINGS.horizon_s]),
        states=np.stack([Q0, Q0]),
        policy=None,
        eta_s=1.0,
        iterations=1,
        solve_ms=2.0,
        base_scale=np.ones(ROBOT.nq),
    )


def supervisor(t: float = 10.0) -> AgentSupervisor:
    sup = AgentSupervisor(ROBOT, SETTINGS)
    sup.on_driver_state(state(t))
    return sup


def offer(sup: AgentSupervisor, goal: Goal) -> ActiveGoal | GoalRejected:
    """What the node does with a goal: screen, check, accept."""
    verdict = sup.screen_goal(goal)
    if isinstance(verdict, GoalCheck):
        verdict = verdict.run(ROBOT)
    if isinstance(verdict, ActiveGoal):
        sup.accept_goal(verdict)
    return verdict


def base_goal(t: float, x: float = 1.0, **kw: object) -> Goal:
    return Goal(
        stamp=t,
        goal_id=f"base-{x:g}".replace(".", "_"),
        kind="base",
        base_pose=np.array([x, 0.0, 0.0]),
        **kw,
    )


def ee_trajectory(t: float, end: np.ndarray, goal_id: str = "traj") -> Goal:
    """A two-sample trajectory from the tool's pose now to ``end`` (x, y, z) over a second."""
    T = ROBOT.fk(Q0)
    start = pose_to_xyzquat(T)
    T[:3, 3] = end
    poses = np.stack([start, pose_to_xyzquat(T)])
    return Goal(
        stamp=t,
        goal_id=goal_id,
        kind="trajectory",
        traj_times=np.array([t, t + 1.0]),
        traj_poses=poses,
    )


def test_starts_idle_and_rejects_goals_before_a_driver_state() -> None:
    sup = AgentSupervisor(ROBOT, SETTINGS)
    assert sup.mode is RobotMode.IDLE
    verdict = sup.screen_goal(base_goal(0.0))
    assert isinstance(verdict, GoalRejected)
    assert verdict.reason == "no driver state yet" and not verdict.count_as
    assert sup.mpc_job().step is MpcStep.IDLE


@pytest.mark.parametrize(("stamp", "why"), [(4.0, "stale"), (13.5, "future")])
def test_a_goal_stamped_too_old_or_too_far_ahead_is_rejected_and_counted(
    stamp: float, why: str
) -> None:
    sup = supervisor(10.0)
    verdict = offer(sup, base_goal(stamp))
    assert isinstance(verdict, GoalRejected)
    assert verdict.count_as == why
    assert "stale or in the future" in verdict.reason
    assert sup.goal is None and sup.mode is RobotMode.IDLE


def test_a_goal_a_little_ahead_of_the_driver_clock_is_taken() -> None:
    sup = supervisor(10.0)
    assert isinstance(offer(sup, base_goal(12.5)), ActiveGoal)
    assert sup.mode is RobotMode.MOVING


def test_a_goal_the_robot_cannot_do_is_rejected_with_the_checks_reason() -> None:
    sup = supervisor()
    bad = Goal(stamp=10.0, goal_id="g", kind="gripper")  # no gripper command
    verdict = offer(sup, bad)
    assert isinstance(verdict, GoalRejected)
    assert verdict.count_as == "goal_rejected"
    assert "gripper goal needs a gripper command" in verdict.reason
    assert sup.goal is None


def test_a_trajectory_that_continues_the_current_one_skips_the_ik_check() -> None:
    sup = supervisor()
    end = ROBOT.fk(Q0)[:3, 3] + np.array([0.05, 0.0, 0.0])
    first = sup.screen_goal(ee_trajectory(10.0, end, "w1"))
    assert isinstance(first, GoalCheck) and first.ik_check
    active = first.run(ROBOT)
    assert isinstance(active, ActiveGoal)
    sup.accept_goal(active)
    near = sup.screen_goal(ee_trajectory(10.1, end + np.array([0.1, 0.0, 0.0]), "w2"))
    assert isinstance(near, GoalCheck) and not near.ik_check
    far = sup.screen_goal(ee_trajectory(10.1, end + np.array([0.0, 0.4, 0.0]), "w3"))
    assert isinstance(far, GoalCheck) and far.ik_check
    # A base goal after a trajectory is checked in full.
    base = sup.screen_goal(base_goal(10.1))
    assert isinstance(base, GoalCheck) and base.ik_check


def ee_goal(t: float, end: np.ndarray, arrive_at: float, goal_id: str) -> Goal:
    T = ROBOT.fk(Q0)
    T[:3, 3] = end
    return Goal(
        stamp=t, goal_id=goal_id, kind="ee", ee_pose=pose_to_xyzquat(T), arrive_at=arrive_at
    )


@pytest.mark.parametrize("kind", ["ee", "base"])
def test_a_corrected_target_on_the_same_schedule_continues_the_profile(kind: str) -> None:
    """Goals re-sent every sweep with a target moved by a centimetre (a perceived box settling)
    keep the reference moving on its schedule; a restart from the robot at each would hold
    it near the start, where a min-jerk profile is at rest."""
    sup = supervisor(10.0)
    start = ROBOT.fk(Q0)[:3, 3]
    sent = []
    for k in range(10):
        t = 10.0 + 0.1 * k
        dy = 0.01 * (-1) ** k
        if kind == "ee":
            g = ee_goal(t, start + np.array([0.3, dy, 0.0]), 14.0, f"g{k}")
        else:
            g = Goal(
                stamp=t,
                goal_id=f"g{k}",
                kind="base",
                base_pose=np.array([1.0, dy, 0.0]),
                arrive_at=14.0,
            )
        sup.on_driver_state(state(t))  # the robot has not moved: only the reference did
        active = offer(sup, g)
        assert isinstance(active, ActiveGoal)
        sent.append(active)
    last = sent[-1]
    ref = last.ee_at(10.95) if kind == "ee" else last.base_at(10.95)
    assert ref is not None
    moved = (ref[0, 3] - start[0]) if kind == "ee" else ref[0]
    full = 0.3 if kind == "ee" else 1.0
    # The profile that started at 10.0 is at min_jerk(0.95 / 4) of the way at 10.95.
    s = float(min_jerk(np.array([0.95 / 4.0]))[0])
    assert moved == pytest.approx(s * full, abs=0.02 * full)
    assert (last.ee_times if kind == "ee" else last.base_times)[0] == pytest.approx(10.0)
    # A new schedule (another arrive_at) starts a new profile from where the robot is.
    sup.on_driver_state(state(11.0))
    if kind == "ee":
        g = ee_goal(11.0, start + np.array([0.3, 0.0, 0.0]), 15.0, "later")
    else:
        g = Goal(
            stamp=11.0,
            goal_id="later",
            kind="base",
            base_pose=np.array([1.0, 0.0, 0.0]),
            arrive_at=15.0,
        )
    fresh = offer(sup, g)
    assert isinstance(fresh, ActiveGoal)
    assert (fresh.ee_times if kind == "ee" else fresh.base_times)[0] == pytest.approx(11.0)


def test_moving_then_holding_once_settled_on_the_target_after_the_reference_ends() -> None:
    sup = supervisor(10.0)
    target = Q0.copy()
    target[0] = 1.0
    goal = offer(sup, base_goal(10.0, x=1.0, arrive_at=12.0))
    assert isinstance(goal, ActiveGoal)
    assert sup.mode is RobotMode.MOVING and not sup.status().goal_reached
    job = sup.mpc_job()
    assert job.step is MpcStep.PLAN and job.goal is goal and not job.cold_start
    # On the target but before the timed reference ends: not reached.
    sup.on_plan(goal, plan(11.0), state(11.0, target), 0.0, 0.002)
    assert sup.mode is RobotMode.MOVING
    # After it, but still moving faster than the settle speed: not reached.
    fast = np.zeros(ROBOT.nq)
    fast[0] = 2 * SETTINGS.goal_settle_speed
    sup.on_plan(goal, plan(12.5), state(12.5, target, fast), 0.0, 0.002)
    assert sup.mode is RobotMode.MOVING
    # Off the target by more than the tolerance: not reached.
    off = target.copy()
    off[0] += 2 * goal.tolerance_m
    sup.on_plan(goal, plan(12.6), state(12.6, off), 0.0, 0.002)
    assert sup.mode is RobotMode.MOVING
    sup.on_plan(goal, plan(12.7), state(12.7, target), 0.0, 0.002)
    assert sup.mode is RobotMode.HOLDING
    assert goal.reached and goal.reached_at == 12.7
    assert sup.status().goal_reached and sup.status().goal_id == "base-1"
    # Reached stays reached.
    sup.on_plan(goal, plan(12.8), state(12.8, off), 0.0, 0.002)
    assert sup.mode is RobotMode.HOLDING


def test_a_plan_for_a_goal_that_was_replaced_is_not_used() -> None:
    sup = supervisor()
    first = offer(sup, base_goal(10.0, x=1.0))
    second = offer(sup, base_goal(10.0, x=2.0))
    assert isinstance(first, ActiveGoal) and isinstance(second, ActiveGoal)
    sup.on_plan(first, plan(10.0), state(10.0), 0.0, 0.002)
    assert sup.plan is None and sup.goal is second


def test_the_command_holds_without_a_plan_and_tracks_a_good_one() -> None:
    sup = supervisor()
    assert sup.drive(10.0).drive is Drive.HOLD
    goal = offer(sup, base_goal(10.0))
    assert isinstance(goal, ActiveGoal)
    assert sup.drive(10.0).drive is Drive.HOLD  # no plan yet
    sup.on_plan(goal, plan(10.0, ok=False), state(10.0), 0.0, 0.002)
    assert sup.drive(10.0).drive is Drive.HOLD  # a plan without a solution
    p = plan(10.02)
    sup.on_plan(goal, p, state(10.02), 0.0, 0.002)
    d = sup.drive(10.02)
    assert d.drive is Drive.TRACK and d.plan is p and d.goal is goal and d.end_contact


def test_a_pressing_goal_presses_with_the_time_since_the_last_command() -> None:
    sup = supervisor()
    goal = Goal(
        stamp=10.0, goal_id="press", kind="ee", ee_pose=pose_to_xyzquat(ROBOT.fk(Q0)), ee_force_n=5
    )
    verdict = sup.screen_goal(goal)
    assert isinstance(verdict, GoalCheck)
    active = verdict.run(ROBOT)
    assert isinstance(active, ActiveGoal)
    sup.accept_goal(active)
    sup.on_plan(active, plan(10.0), state(10.0), 0.0, 0.002)
    first, second = sup.drive(10.0), sup.drive(10.01)
    assert first.drive is second.drive is Drive.PRESS
    assert first.dt_s == 0.0 and second.dt_s == pytest.approx(0.01)
    assert not second.end_contact
    assert sup.drive(15.0).dt_s == pytest.approx(0.1)  # after a stall: one cycle's worth


def test_mpc_deadline_misses_fault_the_robot_and_a_plan_in_time_recovers_it() -> None:
    sup = supervisor(10.0)
    goal = offer(sup, base_goal(10.0))
    assert isinstance(goal, ActiveGoal)
    late = 2 * SETTINGS.mpc_deadline_factor * PERIOD_S
    t = 10.0
    for _ in range(SETTINGS.mpc_max_misses - 1):
        t += PERIOD_S
        sup.on_plan(goal, plan(t), state(t), late, 0.05)
    assert sup.mode is RobotMode.MOVING and sup.mpc_misses == SETTINGS.mpc_max_misses - 1
    t += PERIOD_S
    sup.on_plan(goal, plan(t), state(t), late, 0.05)
    assert sup.mode is RobotMode.FAULT and sup.faults == {Fault.MPC}
    assert f"MPC missed its deadline {SETTINGS.mpc_max_misses} times" in sup.fault_reason
    assert sup.drive(t).drive is Drive.HOLD
    # The MPC keeps planning through its own fault.
    assert sup.mpc_job().step is MpcStep.PLAN
    assert sup.mpc_rate_hz == pytest.approx(SETTINGS.mpc_rate_hz)
    t += PERIOD_S
    sup.on_plan(goal, plan(t), state(t), 0.0, 0.002)
    assert sup.mode is RobotMode.MOVING and sup.fault_reason == "" and sup.mpc_misses == 0
    assert sup.mpc_job().cold_start  # once, after the fault
    assert not sup.mpc_job().cold_start


def test_plans_without_a_solution_count_as_misses_and_an_mpc_error_faults_at_once() -> None:
    sup = supervisor()
    goal = offer(sup, base_goal(10.0))
    assert isinstance(goal, ActiveGoal)
    for k in range(SETTINGS.mpc_max_misses):
        sup.on_plan(goal, plan(10.0 + k * PERIOD_S, ok=False), state(10.0), 0.0, 0.002)
    assert sup.mode is RobotMode.FAULT and "no solution" in sup.fault_reason
    sup = supervisor()
    sup.on_mpc_error(FloatingPointError("overflow"))
    assert sup.mode is RobotMode.FAULT
    assert sup.fault_reason == "MPC failed: FloatingPointError: overflow"


def test_a_silent_driver_faults_the_robot_and_a_fresh_state_recovers_it() -> None:
    sup = supervisor(10.0)
    goal = offer(sup, base_goal(10.0))
    assert isinstance(goal, ActiveGoal)
    sup.on_plan(goal, plan(10.0), state(10.0), 0.0, 0.002)
    latest = sup.state
    timeout = SETTINGS.driver_timeout_s
    assert not sup.driver_silent(latest, 10.0 + timeout)
    assert sup.driver_silent(latest, 10.0 + timeout + 0.01)
    assert sup.driver_silent(None, 0.0)
    sup.on_driver_silent()
    assert sup.mode is RobotMode.FAULT and sup.faults == {Fault.DRIVER}
    assert "no fresh state from the driver" in sup.fault_reason
    assert sup.plan is None and sup.drive(10.3).drive is Drive.HOLD
    assert sup.mpc_job().step is MpcStep.SKIP
    # A goal taken while in fault waits for the recovery.
    assert isinstance(offer(sup, base_goal(10.3, x=2.0)), ActiveGoal)
    assert sup.mode is RobotMode.FAULT
    sup.on_driver_state(state(10.5))
    assert sup.mode is RobotMode.MOVING and sup.fault_reason == ""
    job = sup.mpc_job()
    assert job.step is MpcStep.PLAN and job.cold_start


def test_one_fault_ending_leaves_the_other_standing() -> None:
    sup = supervisor()
    sup.on_mpc_error(RuntimeError("boom"))
    sup.on_driver_silent()
    assert sup.faults == {Fault.DRIVER, Fault.MPC}
    assert sup.mpc_job().step is MpcStep.IDLE  # no goal; with the MPC faulted it is not skipped
    sup.on_driver_state(state(10.5))
    assert sup.mode is RobotMode.FAULT and sup.faults == {Fault.MPC}
    assert sup.fault_reason == "MPC failed: RuntimeError: boom"


def test_stop_drops_the_plan_and_holds_until_the_next_goal() -> None:
    sup = supervisor()
    goal = offer(sup, base_goal(10.0))
    assert isinstance(goal, ActiveGoal)
    sup.on_plan(goal, plan(10.0), state(10.0), 0.0, 0.002)
    sup.on_mpc_error(RuntimeError("boom"))
    assert isinstance(offer(sup, Goal(stamp=10.0, goal_id="stop", kind="stop")), ActiveGoal)
    # A stopped robot has nothing to track: the MPC's fault ends with the goal.
    assert sup.mode is RobotMode.STOPPED and sup.plan is None
    assert sup.drive(10.1).drive is Drive.HOLD
    assert sup.mpc_job().step is MpcStep.IDLE
    assert sup.status().goal_id == "stop" and not sup.status().goal_reached
    # A silent driver while stopped is a fault; its end is stopped again.
    sup.on_driver_silent()
    assert sup.mode is RobotMode.FAULT
    sup.on_driver_state(state(10.5))
    assert sup.mode is RobotMode.STOPPED
    assert isinstance(offer(sup, base_goal(10.5)), ActiveGoal)
    assert sup.mode is RobotMode.MOVING


def test_hold_and_gripper_goals_are_reached_at_once_and_the_gripper_carries_over() -> None:
    sup = supervisor()
    grip = offer(sup, Goal(stamp=10.0, goal_id="close", kind="gripper", gripper=CLOSE))
    assert isinstance(grip, ActiveGoal) and grip.reached
    assert sup.mode is RobotMode.HOLDING and sup.gripper == CLOSE
    d = sup.drive(10.0)
    assert d.drive is Drive.HOLD and d.gripper == CLOSE and d.end_contact
    assert sup.mpc_job().step is MpcStep.IDLE
    # A goal without a gripper command keeps the gripper closed.
    move = offer(sup, base_goal(10.0))
    assert isinstance(move, ActiveGoal) and move.gripper == CLOSE
    assert sup.mode is RobotMode.MOVING
    # A hold keeps it too, and the squeeze: the press is not forgotten.
    hold = offer(sup, Goal(stamp=10.0, goal_id="hold", kind="hold"))
    assert isinstance(hold, ActiveGoal) and hold.reached and hold.gripper == CLOSE
    assert sup.mode is RobotMode.HOLDING
    d = sup.drive(10.1)
    assert d.drive is Drive.HOLD and not d.end_contact and d.gripper == CLOSE
    # A goal with its own gripper command replaces it.
    opened = GripperCommand(mode="position", value=0.0)
    again = offer(sup, base_goal(10.2, gripper=opened))
    assert isinstance(again, ActiveGoal) and sup.gripper == opened


def test_a_driver_clock_that_goes_back_drops_goal_plan_and_faults() -> None:
    sup = supervisor(50.0)
    goal = offer(sup, base_goal(50.0))
    assert isinstance(goal, ActiveGoal)
    sup.on_plan(goal, plan(50.0), state(50.0), 0.0, 0.002)
    sup.on_mpc_error(RuntimeError("boom"))
    assert not sup.on_driver_state(state(49.5))  # a late state is no restart
    assert sup.goal is goal
    assert sup.on_driver_state(state(0.2))
    assert sup.mode is RobotMode.IDLE and sup.goal is None and sup.plan is None
    assert sup.fault_reason == "" and sup.mpc_misses == 0
    assert sup.now == 0.2
    # Goals are judged on the new clock, and the MPC starts cold, its rate measured afresh.
    again = offer(sup, base_goal(0.2))
    assert isinstance(again, ActiveGoal)
    assert sup.mpc_job().cold_start
    for t in (0.2, 0.2 + PERIOD_S):
        sup.on_plan(again, plan(t), state(t), 0.0, 0.002)
    assert sup.mpc_rate_hz == pytest.approx(SETTINGS.mpc_rate_hz)


def test_the_mpc_grid_keeps_its_period_and_runs_at_once_when_woken() -> None:
    grid = MpcGrid(0.02)
    states = np.round(np.arange(0.0, 0.1, 0.002), 6)  # driver states every 2 ms
    due = [t for t in states if grid.due(float(t), woken=False)]
    assert due == pytest.approx([0.0, 0.02, 0.04, 0.06, 0.08])
    assert grid.due(0.091, woken=True)  # a peer's new goal: now, and the grid restarts
    assert not grid.due(0.1, woken=False)
    assert grid.due(0.111, woken=False)
    assert grid.due(0.5, woken=False)  # far behind: from now
    assert not grid.due(0.51, woken=False)
    assert grid.due(3.0, woken=False)
    assert grid.due(1.0, woken=False)  # the clock went back: from now
    assert not grid.due(1.01, woken=False)


def test_the_goal_reached_rule() -> None:
    tol = Tolerance(position_m=0.01, rotation_rad=0.02, speed=0.05)
    assert tol.met(0.01, 0.02, 0.05)
    assert not tol.met(0.011, 0.0, 0.0)
    assert not tol.met(0.0, 0.021, 0.0)
    assert not tol.met(0.0, 0.0, 0.051)
    assert not tol.met(float("nan"), 0.0, 0.0)


def test_kinds_the_mpc_plans_for() -> None:
    sup = supervisor()
    for kind, step in [
        (GoalKind.HOLD, MpcStep.IDLE),
        (GoalKind.STOP, MpcStep.IDLE),
        (GoalKind.BASE, MpcStep.PLAN),
    ]:
        goal = Goal(stamp=10.0, goal_id="k", kind=kind, base_pose=np.array([1.0, 0.0, 0.0]))
        assert isinstance(offer(sup, goal), ActiveGoal)
        assert sup.mpc_job().step is step
