"""The phase machine: a full carry on synthetic observations, timeouts, holds, grasp loss."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.messages import Goal
from common.se3 import pose_from_xyzquat
from coordinator.grasps import object_pose, plan_grasps
from coordinator.phases import (
    SEQUENCE,
    CarryPlan,
    Observations,
    Phase,
    PhaseConfig,
    RobotObservation,
    StepResult,
    align_yaw,
    check_robots,
    fail,
    hold,
    hold_in_place,
    restore,
    resume_hold,
    resume_phase,
    retime,
    start_task,
    step,
)
from tests.until import run_until

CFG = PhaseConfig()
ROBOTS = ("d1", "d2")


def _plan(strategy: str = "flat") -> CarryPlan:
    cand = plan_grasps((0.6, 0.4, 0.3), strategy)[0]
    return CarryPlan(
        "t1",
        strategy,
        ROBOTS,
        cand.grasps,
        object_pose((1.0, 0.0, 0.15), 0.0),  # type: ignore[arg-type]
        np.array([2.0, 1.0, 0.4]),
    )


class FakeRobots:
    """Robots that reach every goal at once: ee goals exactly, trajectories at their first
    sample; grippers close on the box (two-finger) with a measured effort."""

    def __init__(self, plan: CarryPlan) -> None:
        self.ee = {
            r: plan.T_world_obj @ plan.grasp_of(r).T_obj_pregrasp @ _offset(0.3)
            for r in plan.robots
        }
        self.grip = dict.fromkeys(plan.robots, 0.0)
        self.effort = dict.fromkeys(plan.robots, 0.0)
        self.lag = dict.fromkeys(plan.robots, np.zeros(3))
        self.force = dict.fromkeys(plan.robots, 0.0)
        # The weight each robot's pads bear, as its joint efforts measure it [N]; None: not
        # measured.
        self.load: dict[str, float | None] = dict.fromkeys(plan.robots, None)
        self.push: dict[str, float | None] = dict.fromkeys(plan.robots, None)

    def apply(self, goals: dict[str, Goal]) -> None:
        for rid, g in goals.items():
            self.force[rid] = g.ee_force_n  # the agents press as soon as asked
            if g.kind == "ee":
                self.ee[rid] = pose_from_xyzquat(g.ee_pose)
            elif g.kind == "trajectory":
                self.ee[rid] = pose_from_xyzquat(g.traj_poses[0])
                self.ee[rid][:3, 3] += self.lag[rid]
            if g.gripper is not None:
                closing = g.gripper.mode == "force"
                # Pads on the two faces of an edge stop 0.08-0.17 rad closed (sim).
                self.grip[rid] = 0.1 if closing else CFG.gripper_open_rad
                self.effort[rid] = CFG.grip_force if closing else 0.0

    def observe(self, now: float, **kw: object) -> Observations:
        robots = {
            r: RobotObservation(
                r,
                now,
                self.ee[r],
                self.grip[r],
                self.effort[r],
                ee_force_n=self.force[r],
                lift_load_n=self.load[r],
                push_load_n=self.push[r],
            )
            for r in self.ee
        }
        return Observations(now=now, robots=robots, **kw)  # type: ignore[arg-type]


def _offset(dz: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = -dz
    return T


def _run(
    plan: CarryPlan, robots: FakeRobots, res: StepResult, until: float, dt: float = 0.05
) -> tuple[StepResult, list[Phase]]:
    phases = [res.state.phase]
    now = res.state.entered_at
    robots.apply(res.goals)
    while now < until and res.state.phase not in (Phase.DONE, Phase.FAILED, Phase.HELD):
        now += dt
        res = step(plan, res.state, robots.observe(now), CFG)
        robots.apply(res.goals)
        for tr in res.transitions:
            phases.append(tr.to_phase)
    return res, phases


def _run_to(plan: CarryPlan, robots: FakeRobots, res: StepResult, phase: Phase) -> StepResult:
    """Step in 0.1 s windows until the task is in ``phase``; a task stuck short of it (held,
    failed) fails the test with its phase and reason instead of looping."""
    return run_until(
        lambda r: _run(plan, robots, r, until=r.state.entered_at + 0.1)[0],
        res,
        lambda r: r.state.phase == phase,
        max_steps=2000,
        what=phase.value,
        show=lambda r: (r.state.phase, r.criterion.detail),
    )


@pytest.mark.parametrize("strategy", ["flat", "two-finger"])
def test_full_carry_runs_every_phase_in_order(strategy: str) -> None:
    plan = _plan(strategy)
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=5.0, config=CFG)
    assert res.state.phase == Phase.APPROACH and set(res.goals) == set(ROBOTS)
    assert all(g.arrive_at == 5.0 and g.kind == "ee" for g in res.goals.values())
    res, phases = _run(plan, robots, res, until=600.0)
    assert phases == [*SEQUENCE, Phase.DONE]
    assert res.state.phase == Phase.DONE and res.criterion.met
    # The box ended at the goal: the robots' final pre-grasps are around the placed box.
    placed = object_pose((2.0, 1.0, 0.15), 0.4)
    for r in ROBOTS:
        np.testing.assert_allclose(
            robots.ee[r], placed @ plan.grasp_of(r).T_obj_pregrasp, atol=1e-6
        )


def test_two_finger_grasp_needs_the_squeeze_confirmed() -> None:
    plan = _plan("two-finger")
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    now, reached = 0.0, False
    while not (res.state.phase == Phase.GRASP and res.state.gripper_closing):
        if res.state.phase == Phase.GRASP:
            reached = True
            # The open pads reach for the edge pressing lightly, the force ruling along the
            # approach over centimetres: perception's edge may be that far off.
            reach = res.goals["d1"]
            assert reach.ee_force_n == CFG.pinch_reach_n
            assert reach.press_slack_m == CFG.pinch_reach_slack_m >= 0.02
        robots.apply(res.goals)
        now += 0.05
        res = step(plan, res.state, robots.observe(now), CFG)
        assert now < 10.0, f"grippers not closing; last {res.state.phase}: {res.criterion.detail}"
    assert reached
    grip = res.goals["d1"].gripper
    assert grip is not None and grip.mode == "force" and grip.value == CFG.grip_force
    # The fingers closed on nothing (the pads met, pressing on each other): not a pinch.
    robots.apply(res.goals)
    robots.grip["d1"], robots.effort["d1"] = 0.27, 1.0
    crit = step(plan, res.state, robots.observe(now + 0.05), CFG).criterion
    assert not crit.met and "nothing between the fingers" in crit.detail
    robots.grip["d1"], robots.effort["d1"] = 0.1, 0.1
    crit = step(plan, res.state, robots.observe(now + 0.05), CFG).criterion
    assert not crit.met and "squeeze not confirmed" in crit.detail
    robots.effort["d1"] = CFG.grip_force
    res = step(plan, res.state, robots.observe(now + 0.05), CFG)
    assert res.criterion.met and res.state.phase == Phase.LIFT


def test_approach_waits_for_the_pose_and_times_out_after_the_scheduled_arrival() -> None:
    plan = _plan()
    robots = FakeRobots(plan)  # never moves: no goals applied
    res = start_task(plan, now=0.0, arrive_at=10.0, config=CFG)
    r = step(plan, res.state, robots.observe(50.0), CFG)
    assert r.state.phase == Phase.APPROACH and "staging pose" in r.criterion.detail
    r = step(plan, res.state, robots.observe(10.0 + CFG.timeout_s(Phase.APPROACH) + 1.0), CFG)
    assert r.state.phase == Phase.FAILED and "timeout in approach" in r.state.reason
    assert all(g.kind == "hold" for g in r.goals.values())


def test_re_times_of_a_robot_that_stays_late_do_not_put_the_approach_timeout_off() -> None:
    plan = _plan()
    robots = FakeRobots(plan)  # never moves: a robot stuck a little short of its staging pose
    res = start_task(plan, now=0.0, arrive_at=10.0, config=CFG)
    state, now = res.state, 0.0
    limit = 10.0 + CFG.timeout_s(Phase.APPROACH)
    while now < limit + 1.0 and state.phase == Phase.APPROACH:
        now += 4.0  # "predicted 1 s late" at every report: the arrival moves on by a second
        state = retime(plan, state, state.arrive_at + 1.0, now, CFG).state
        state = step(plan, state, robots.observe(now), CFG).state
    assert state.phase == Phase.FAILED and "timeout in approach" in state.reason
    assert now <= limit + 4.0


def test_a_lost_robot_holds_the_task_then_a_spare_resumes_it() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=5.0, config=CFG)
    r = step(plan, res.state, robots.observe(1.0, lost=frozenset({"d2"})), CFG)
    assert r.state.phase == Phase.HELD and "d2 lost" in r.state.reason
    assert r.state.held_from == Phase.APPROACH and all(g.kind == "hold" for g in r.goals.values())
    spare = plan.with_robot("d2", "d3")
    back = resume_hold(spare, r.state, now=2.0, arrive_at=12.0, reason="d3 replaces d2", config=CFG)
    assert back.state.phase == Phase.APPROACH and set(back.goals) == {"d1", "d3"}
    assert back.goals["d3"].arrive_at == 12.0


def test_fault_and_silence_hold_the_task() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=5.0, config=CFG)
    obs = robots.observe(1.0)
    faulty = dict(obs.robots)
    faulty["d1"] = RobotObservation(
        "d1", 1.0, robots.ee["d1"], mode="fault", fault_reason="mpc failed"
    )
    r = step(plan, res.state, Observations(1.0, faulty), CFG)
    assert r.state.phase == Phase.HELD and "mpc failed" in r.state.reason
    silent = {"d1": robots.observe(2.0).robots["d1"]}
    r = step(plan, res.state, Observations(2.0, silent), CFG)
    assert r.state.phase == Phase.HELD and "d2 silent" in r.state.reason


def test_check_robots_alone_holds_for_a_lost_robot_and_passes_a_well_fleet() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=5.0, config=CFG)
    assert check_robots(plan, res.state, robots.observe(1.0), CFG) is None
    r = check_robots(plan, res.state, robots.observe(1.0, lost=frozenset({"d1"})), CFG)
    assert r is not None and r.state.phase == Phase.HELD and "d1 lost" in r.state.reason
    assert [t.to_phase for t in r.transitions] == [Phase.HELD]


def test_a_stretching_grasp_fails_the_carry() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res, _ = _run(plan, robots, res, until=20.0)
    assert res.state.phase not in (Phase.FAILED, Phase.HELD)
    res = _run_to(plan, robots, res, Phase.CARRY)
    robots.lag["d2"] = np.array([0.05, 0.0, 0.0])
    failed, _ = _run(plan, robots, res, until=res.state.entered_at + 1.0)
    assert failed.state.phase == Phase.FAILED and "grasp lost" in failed.state.reason
    # Both pads still pressing with their squeeze as measured: the 5 cm are the robots'
    # localization, not the grasp; carried on. A pad that presses no more: lost.
    squeeze = res.goals["d1"].ee_force_n
    robots.push = dict.fromkeys(ROBOTS, squeeze)
    kept, _ = _run(plan, robots, res, until=res.state.entered_at + 1.0)
    assert kept.state.phase == Phase.CARRY, kept.state.reason
    robots.push = {"d1": squeeze, "d2": 0.3 * squeeze}
    failed, _ = _run(plan, robots, kept, until=kept.state.entered_at + 1.0)
    assert failed.state.phase == Phase.FAILED and "grasp lost" in failed.state.reason


def _step_until(
    plan: CarryPlan, robots: FakeRobots, res: StepResult, phase: Phase, dt: float = 0.05
) -> StepResult:
    """Step on one clock from the last step until the task enters ``phase`` (at most 300 s)."""
    now = res.state.last_step_at
    robots.apply(res.goals)
    for _ in range(int(300.0 / dt)):
        now += dt
        res = step(plan, res.state, robots.observe(now), CFG)
        robots.apply(res.goals)
        if any(tr.to_phase == phase for tr in res.transitions):
            return res
        assert res.state.phase not in (Phase.DONE, Phase.FAILED), res.state.reason
    raise AssertionError(f"{phase.value} not entered; last {res.state.phase}: {res.state.reason}")


def _lift_end(res: StepResult) -> float:
    assert res.state.carry is not None
    return float(res.state.carry.durations_s[0])


def test_a_box_the_pads_do_not_bear_once_lifted_is_grasped_again_twice_then_fails() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.LIFT)
    grasped_at = res.state.T_world_obj.copy()
    robots.load = {"d1": 0.4, "d2": 0.9}  # the box stayed on the floor: the efforts' noise
    # Rising, the pads may not bear it yet (the box leaves the floor on the way up).
    rising, _ = _run(plan, robots, res, until=res.state.entered_at + 0.8 * _lift_end(res))
    assert rising.state.phase == Phase.LIFT, rising.state.reason
    again = _step_until(plan, robots, rising, Phase.PRE_GRASP)
    # Within the unheld time of the rise's end: back to the pre-grasp, pads off the box.
    assert again.state.regrasps == 1
    assert "box not held" in again.state.reason and "d1 0.4 N" in again.state.reason
    assert "grasping it again (1 of 2)" in again.state.reason
    assert again.state.entered_at <= res.state.entered_at + _lift_end(res) + CFG.unheld_s + 0.2
    # Where the pads closed on it, and the pre-grasps of that pose.
    np.testing.assert_allclose(again.state.T_world_obj, grasped_at, atol=1e-9)
    assert again.state.carry is None and again.state.grasp_shift_m is None
    for rid, g in again.goals.items():
        want = grasped_at @ plan.grasp_of(rid).T_obj_pregrasp
        np.testing.assert_allclose(pose_from_xyzquat(g.ee_pose), want, atol=1e-9)
    # Still not borne after the second grasp: the task fails, saying so.
    failed, phases = _run(plan, robots, again, until=again.state.entered_at + 120.0)
    assert failed.state.phase == Phase.FAILED, failed.state.reason
    assert phases.count(Phase.PRE_GRASP) == 2, phases
    assert "box not held" in failed.state.reason and "after 2 regrasps" in failed.state.reason
    assert {g.kind for g in failed.goals.values()} == {"hold"}


def test_a_regrasp_that_holds_carries_the_box_and_a_box_lost_on_its_way_fails_at_once() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.LIFT)
    robots.load = dict.fromkeys(ROBOTS, 0.0)
    res = _step_until(plan, robots, res, Phase.PRE_GRASP)
    robots.load = {"d1": 6.0, "d2": 5.5}  # the second grasp holds
    done = _step_until(plan, robots, res, Phase.DONE)
    assert done.state.regrasps == 1
    # Dropped half way: the robots are not where it fell; no grasp from where they stand.
    robots = FakeRobots(plan)
    robots.load = {"d1": 6.0, "d2": 5.5}
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.CARRY)
    res, _ = _run(plan, robots, res, until=res.state.entered_at + 4.0)
    assert res.state.phase == Phase.CARRY
    robots.load = dict.fromkeys(ROBOTS, 0.0)
    failed, _ = _run(plan, robots, res, until=res.state.entered_at + 10.0)
    assert failed.state.phase == Phase.FAILED and failed.state.regrasps == 0
    assert "box not held" in failed.state.reason and "on its way" in failed.state.reason


def test_a_box_borne_by_the_pads_is_carried_and_a_short_dip_of_the_load_is_not_a_drop() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    robots.load = {"d1": 6.0, "d2": 5.5}
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.CARRY)
    robots.load = {"d1": 1.0, "d2": 1.0}  # a jolt, shorter than unheld_s
    res, _ = _run(plan, robots, res, until=res.state.entered_at + 0.6 * CFG.unheld_s)
    assert res.state.phase == Phase.CARRY and res.state.unheld_since is not None
    robots.load = {"d1": 6.0, "d2": 5.5}
    res, _ = _run(plan, robots, res, until=res.state.entered_at + 0.2)
    assert res.state.unheld_since is None
    # Pressed far harder than asked (the formation jolted), the pads read the weight wrong for
    # as long as that lasts: no verdict then, however long; settled, the check goes on.
    squeeze = res.goals["d1"].ee_force_n
    assert squeeze > 0.0
    robots.load = {"d1": -9.0, "d2": -12.0}
    robots.push = {"d1": 2.5 * squeeze, "d2": 2.3 * squeeze}
    res, _ = _run(plan, robots, res, until=res.state.entered_at + 3 * CFG.unheld_s)
    assert res.state.phase == Phase.CARRY and res.state.unheld_since is None
    robots.push = {"d1": 1.1 * squeeze, "d2": squeeze}  # settled, and still borne wrong: a drop
    dropped, _ = _run(plan, robots, res, until=res.state.entered_at + 2 * CFG.unheld_s)
    assert dropped.state.phase == Phase.FAILED and "box not held" in dropped.state.reason
    robots.load = {"d1": 6.0, "d2": 5.5}
    done, _ = _run(plan, robots, res, until=200.0)
    assert done.state.phase == Phase.DONE, done.state.reason
    # Without a measurement (a driver that reports no efforts) the check stands aside.
    robots = FakeRobots(plan)
    res = _run_to(plan, robots, start_task(plan, now=0.0, arrive_at=0.0, config=CFG), Phase.DONE)
    # And switched off it does too.
    off = replace(CFG, held_load_min_n=0.0)
    robots = FakeRobots(plan)
    robots.load = dict.fromkeys(ROBOTS, 0.0)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=off)
    now = 0.0
    while res.state.phase not in (Phase.DONE, Phase.FAILED) and now < 200.0:
        now += 0.05
        robots.apply(res.goals)
        res = step(plan, res.state, robots.observe(now), off)
    assert res.state.phase == Phase.DONE, res.state.reason


def test_a_carry_held_in_place_still_fails_a_stretching_grasp_and_holds_for_a_lost_robot() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.CARRY)
    now = res.state.entered_at + 0.5
    held = hold_in_place(plan, res.state, robots.observe(now), CFG)
    assert held.state.phase == Phase.CARRY and set(held.goals) == set(ROBOTS)
    assert "held where it is" in held.criterion.detail
    lost = hold_in_place(plan, held.state, robots.observe(now + 0.2, lost=frozenset({"d2"})), CFG)
    assert lost.state.phase == Phase.HELD and "d2 lost" in lost.state.reason
    # The box slipping out while the team waits, where it was grasped: not held, as on the
    # move, and grasped again.
    robots.load = {"d1": 0.2, "d2": 0.3}
    waiting = hold_in_place(plan, held.state, robots.observe(now + 0.2), CFG)
    assert waiting.state.phase == Phase.CARRY and waiting.state.unheld_since is not None
    dropped = hold_in_place(plan, waiting.state, robots.observe(now + 0.3 + CFG.unheld_s), CFG)
    assert dropped.state.phase == Phase.PRE_GRASP and "box not held" in dropped.state.reason
    robots.load = dict.fromkeys(ROBOTS, None)
    # A pad sliding off its face while the team waits: the grasp is lost, as on the move.
    robots.ee["d2"] = robots.ee["d2"] @ _offset(-0.05)
    failed = hold_in_place(plan, held.state, robots.observe(now + 0.2), CFG)
    assert failed.state.phase == Phase.FAILED and "grasp lost" in failed.state.reason


def test_a_robot_unheard_with_the_box_lifted_holds_rather_than_fails() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.LIFT)
    t = res.state.entered_at + 0.5
    obs = robots.observe(t)
    # d1 was last heard 0.35 s ago, where it stood; d2 has moved on: a stale "stretch".
    stale = dict(obs.robots)
    stale["d1"] = RobotObservation("d1", t - 0.35, robots.ee["d1"] @ _offset(-0.06))
    r = step(plan, res.state, Observations(t, stale), CFG)
    assert r.state.phase == Phase.HELD and "d1 silent" in r.state.reason, r.state.reason
    # Before the grasp the same silence is within the tolerance.
    approach = start_task(plan, now=0.0, arrive_at=5.0, config=CFG)
    early = dict(robots.observe(2.0).robots)
    early["d1"] = RobotObservation("d1", 2.0 - 0.35, robots.ee["d1"])
    assert step(plan, approach.state, Observations(2.0, early), CFG).state.phase == Phase.APPROACH


def test_tau_waits_for_a_lagging_robot() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.LIFT)
    robots.lag["d1"] = np.array([0.0, 0.0, -0.035])  # across the span: no stretch, slower
    tau0, t0 = res.state.tau, res.state.entered_at
    res, _ = _run(plan, robots, res, until=t0 + 1.0)
    assert 0 < res.state.tau - tau0 < 0.9  # slowed, not stopped
    assert res.metrics["rate"] < 1.0


def test_resume_points_retime_and_terminal_calls() -> None:
    assert resume_phase("pre_grasp") == Phase.APPROACH and resume_phase(Phase.CARRY) == Phase.CARRY
    plan = _plan()
    robots = FakeRobots(plan)
    mid_air = object_pose((1.5, 0.5, 0.25), 0.2)
    # The robots hold the box in mid-air; perception, its view blocked by them, is 5 cm off
    # and turned: the carry resumes from where the end effectors hold it.
    for rid in plan.robots:
        robots.ee[rid] = mid_air @ plan.grasp_of(rid).T_obj_grasp
    seen = mid_air @ object_pose((0.05, 0.0, 0.0), 0.3)
    r = restore(
        plan,
        "carry",
        now=100.0,
        arrive_at=0.0,
        obs=robots.observe(100.0, object_pose=seen, object_stamp=100.0),
        config=CFG,
    )
    assert r.state.phase == Phase.CARRY and r.state.carry is not None
    np.testing.assert_allclose(r.state.carry.waypoints[0, :3], [1.5, 0.5, 0.25], atol=1e-9)
    assert r.state.carry.waypoints[0, 3] == pytest.approx(0.2)
    assert r.state.carry.waypoints[1, 2] == pytest.approx(0.25)  # the original carry height
    assert all(g.kind == "trajectory" for g in r.goals.values())
    r = restore(plan, "pre_grasp", now=100.0, arrive_at=110.0, config=CFG)
    assert r.state.phase == Phase.APPROACH and r.goals["d1"].arrive_at == 110.0
    rt = retime(plan, r.state, 115.0, now=101.0, config=CFG)
    assert rt.goals["d1"].arrive_at == 115.0 and rt.state.arrive_at == 115.0
    h = hold(plan, r.state, 102.0, "operator")
    assert h.state.phase == Phase.HELD
    f = fail(plan, h.state, 103.0, "no spare robot")
    assert f.state.phase == Phase.FAILED and f.transitions[0].as_dict()["from"] == "held"
    assert step(plan, f.state, robots.observe(104.0), CFG).goals == {}


def test_a_perceived_box_turned_by_its_symmetry_keeps_each_robot_on_its_grasp() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=5.0, config=CFG)
    # Perception reports the same box with yaw + pi (a box looks the same), moved by 2 cm.
    seen = plan.T_world_obj @ object_pose((0.02, 0.0, 0.0), np.pi)
    r = step(plan, res.state, robots.observe(1.0, object_pose=seen, object_stamp=1.0), CFG)
    np.testing.assert_allclose(r.state.T_world_obj[:3, :3], plan.T_world_obj[:3, :3], atol=1e-9)
    np.testing.assert_allclose(r.state.T_world_obj[:3, 3], seen[:3, 3], atol=1e-9)
    assert align_yaw(seen, plan.T_world_obj, np.pi / 2)[0, 0] == pytest.approx(1.0)


@pytest.mark.parametrize("glitch", [np.pi / 2 - 0.1, np.pi / 2, np.pi / 2 + 0.1, 0.5])
def test_a_fit_turned_far_from_the_planned_box_moves_no_goal_and_turns_no_later_one(
    glitch: float,
) -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=5.0, config=CFG)
    # A fit that took a robot beside the box for part of it: turned most of a quarter turn.
    turned = plan.T_world_obj @ object_pose((0.03, 0.0, 0.0), glitch)
    r = step(plan, res.state, robots.observe(1.0, object_pose=turned, object_stamp=1.0), CFG)
    assert r.goals == {}
    np.testing.assert_allclose(r.state.T_world_obj, plan.T_world_obj, atol=1e-12)
    # The next fits are the box as it is, a little off and seen either way round: the goals
    # follow it on the planned box's side, never turned by half a turn.
    for k, flip in enumerate((0.0, np.pi)):
        seen = plan.T_world_obj @ object_pose((0.02, 0.0, 0.0), 0.05 + flip)
        r = step(
            plan, r.state, robots.observe(2.0 + k, object_pose=seen, object_stamp=2.0 + k), CFG
        )
        yaw = math.atan2(r.state.T_world_obj[1, 0], r.state.T_world_obj[0, 0])
        assert yaw == pytest.approx(0.05, abs=1e-9)


def test_an_approach_correction_moves_the_goals_and_a_small_one_does_not() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=5.0, config=CFG)
    small = plan.T_world_obj @ object_pose((0.005, 0.0, 0.0), 0.0)
    r = step(plan, res.state, robots.observe(1.0, object_pose=small, object_stamp=1.0), CFG)
    assert r.goals == {}
    np.testing.assert_allclose(r.state.T_world_obj, plan.T_world_obj)
    moved = plan.T_world_obj @ object_pose((0.03, 0.0, 0.0), 0.0)
    r = step(plan, r.state, robots.observe(1.1, object_pose=moved, object_stamp=1.1), CFG)
    # The goals follow the box the criterion now measures against, on the same schedule.
    assert set(r.goals) == set(ROBOTS) and r.state.goal_seq == res.state.goal_seq + 1
    for rid, g in r.goals.items():
        shift = (
            pose_from_xyzquat(g.ee_pose)[:3, 3] - pose_from_xyzquat(res.goals[rid].ee_pose)[:3, 3]
        )
        np.testing.assert_allclose(shift, moved[:3, 3] - plan.T_world_obj[:3, 3], atol=1e-9)
        assert g.arrive_at == res.goals[rid].arrive_at
    np.testing.assert_allclose(r.state.T_world_obj, moved)


def test_a_perceived_drift_in_the_pre_grasp_does_not_move_the_pre_grasps() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    now = 0.0
    while res.state.phase != Phase.PRE_GRASP:
        robots.apply(res.goals)
        now += 0.05
        res = step(plan, res.state, robots.observe(now), CFG)
        assert now < 60.0, f"pre-grasp not reached; last {res.state.phase}: {res.criterion.detail}"
    robots.apply(res.goals)  # every robot at its pre-grasp
    # The arms at the faces pull the lidars' view 2.5 cm off the box.
    drift = res.state.T_world_obj @ object_pose((0.0, 0.025, 0.0), 0.0)
    now = max(now, res.state.entered_at + CFG.staging_motion_s) + 0.05
    r = step(plan, res.state, robots.observe(now, object_pose=drift, object_stamp=now), CFG)
    assert r.state.phase == Phase.GRASP, r.criterion.detail
    np.testing.assert_allclose(r.state.T_world_obj, res.state.T_world_obj)


def test_a_hold_during_the_lift_resumes_along_the_same_trajectory() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.LIFT)
    # Pressing on the faces, with the squeeze the robots settled at, the squeeze ruling along
    # the tool axis centimetres either side (the bases do not hold the formation to 1 cm).
    assert res.goals["d1"].ee_force_n == res.state.squeeze_n == CFG.squeeze_force_n
    assert res.goals["d1"].press_slack_m == CFG.held_press_slack_m >= 0.02
    res, _ = _run(plan, robots, res, until=res.state.entered_at + 1.0)
    carry, tau = res.state.carry, res.state.tau
    assert res.state.phase == Phase.LIFT and tau > 0.5
    h = hold(plan, res.state, res.state.last_step_at + 0.1, "d1 in fault")
    back = resume_hold(
        plan, h.state, now=h.state.entered_at + 2.0, arrive_at=0.0, reason="robots back", config=CFG
    )
    # The box is where the lift left it: no new lift from the floor, no jump of the references.
    assert back.state.phase == Phase.LIFT and back.state.carry is carry and back.state.tau == tau
    assert back.state.grip_distances == res.state.grip_distances is not None
    np.testing.assert_allclose(
        back.goals["d1"].traj_poses[0], res.goals["d1"].traj_poses[0], atol=0.01
    )


def _pressing_on_the_faces() -> tuple[CarryPlan, FakeRobots, StepResult]:
    """A flat-grasp task run up to its grasp, the robots' pads on the faces."""
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.GRASP)
    robots.apply(res.goals)
    return plan, robots, res


def test_a_flat_grasp_waits_until_every_robot_presses_with_the_squeeze_force() -> None:
    plan, robots, res = _pressing_on_the_faces()
    robots.force["d2"] = 0.3 * CFG.squeeze_force_n  # d2's pads touch but it does not press yet
    now = res.state.entered_at + 0.5
    r = step(plan, res.state, robots.observe(now), CFG)
    assert r.state.phase == Phase.GRASP and "d2 presses with" in r.criterion.detail
    # A press below the asked force may still be ramping up: the grasp waits for it ...
    robots.force["d2"] = CFG.squeeze_min_force_n + 0.5
    assert robots.force["d2"] < CFG.squeeze_force_n
    r = step(plan, r.state, robots.observe(now + 0.1), CFG)
    assert r.state.phase == Phase.GRASP
    # ... until every press has long settled: an arm that can add only part of the asked force
    # to holding itself up reports that part, and enough to hold the box is enough to lift.
    settled = res.state.entered_at + CFG.grasp_motion_s + CFG.squeeze_settle_s
    r = step(plan, r.state, robots.observe(settled), CFG)
    assert r.state.phase == Phase.LIFT


def test_the_lift_starts_from_where_the_end_effectors_hold_the_box() -> None:
    # At the lift the lidars see the box half hidden by the robots that grip it, and a fit 6 cm
    # off and turned by 90 degrees would put the lift's references (and the bases' targets) on
    # the wrong faces. The pads are on the box: their poses place it.
    plan, robots, res = _pressing_on_the_faces()
    held = {r: robots.ee[r].copy() for r in plan.robots}
    wrong = plan.T_world_obj @ object_pose((0.06, 0.0, -0.01), np.pi / 2)
    now = res.state.entered_at + 0.5
    r = step(plan, res.state, robots.observe(now, object_pose=wrong, object_stamp=now), CFG)
    assert r.state.phase == Phase.LIFT and r.state.carry is not None
    for rid in plan.robots:
        first = pose_from_xyzquat(r.goals[rid].traj_poses[0])
        np.testing.assert_allclose(first[:3, 3], held[rid][:3, 3], atol=1e-6)
        np.testing.assert_allclose(first[:3, :3], held[rid][:3, :3], atol=1e-6)


def _along(plan: CarryPlan, rid: str, d: float) -> np.ndarray:
    """rid's end effector moved d [m] along its approach."""
    a = plan.T_world_obj[:3, :3] @ plan.grasp_of(rid).approach_obj
    return a * d


def test_a_flat_pair_is_judged_together_where_the_box_was_pushed_between_them() -> None:
    # Perception puts the box 1.6 cm off and 2 cm too wide; d1 meets its face 3.5 cm early and
    # pushes the box onto d2's pads. Both press on the box, which sits
    # 3.5 cm from where it was seen: that is a grasp.
    plan, robots, res = _pressing_on_the_faces()
    d1, d2 = plan.robots
    for rid, d in ((d1, -0.035), (d2, 0.035)):
        robots.ee[rid][:3, 3] += _along(plan, rid, d)
    now = res.state.entered_at + 0.5
    r = step(plan, res.state, robots.observe(now), CFG)
    assert r.state.phase == Phase.LIFT, r.criterion.detail


@pytest.mark.parametrize(
    ("d1_d", "d2_d", "needle"),
    [
        (-0.015, -0.015, None),  # a box 3 cm wider than seen: pressed on, a grasp
        (-0.03, -0.03, "short of their faces together"),
        (0.04, 0.04, "the box gave way"),
        (-0.07, 0.07, "it was pushed"),
    ],
)
def test_a_flat_pair_that_is_not_on_the_box_does_not_lift(
    d1_d: float, d2_d: float, needle: str | None
) -> None:
    plan, robots, res = _pressing_on_the_faces()
    d1, d2 = plan.robots
    for rid, d in ((d1, d1_d), (d2, d2_d)):
        robots.ee[rid][:3, 3] += _along(plan, rid, d)
    now = res.state.entered_at + 0.5
    r = step(plan, res.state, robots.observe(now), CFG)
    if needle is None:
        assert r.state.phase == Phase.LIFT, r.criterion.detail
    else:
        assert r.state.phase == Phase.GRASP and needle in r.criterion.detail, r.criterion.detail


@pytest.mark.parametrize(("short", "lifts"), [(0.03, True), (0.045, True), (0.06, False)])
def test_pads_short_of_the_faces_once_settled_hold_a_box_wider_than_seen(
    short: float, lifts: bool
) -> None:
    # Both pads press and stay short of the faces perception saw: once every press has
    # settled (a pad pressing on nothing would have moved on), they stand on a box that many
    # centimetres wider, within what the agents engage at.
    plan, robots, res = _pressing_on_the_faces()
    for rid in plan.robots:
        robots.ee[rid][:3, 3] += _along(plan, rid, -short)
    early = step(plan, res.state, robots.observe(res.state.entered_at + 0.5), CFG)
    assert early.state.phase == Phase.GRASP
    assert "short of their faces together" in early.criterion.detail
    settled = res.state.entered_at + CFG.grasp_motion_s + CFG.squeeze_settle_s
    r = step(plan, res.state, robots.observe(settled), CFG)
    if lifts:
        assert r.state.phase == Phase.LIFT, r.criterion.detail
        assert f"{2 * short:.3f} m wider than seen" in r.criterion.detail
    else:
        assert r.state.phase == Phase.GRASP
        assert "short of their faces together" in r.criterion.detail
        return
    # From the lift on, the references hold the pads where they are on the wider box: the
    # first sample where each pad stands, every later one as far out along its approach.
    assert r.state.grasp_shift_m == pytest.approx(dict.fromkeys(plan.robots, -short), abs=1e-9)
    for rid in plan.robots:
        traj = pose_from_xyzquat(r.goals[rid].traj_poses[0])
        np.testing.assert_allclose(traj[:3, 3], robots.ee[rid][:3, 3], atol=1e-6)
    robots.apply(r.goals)
    r2, _ = _run(plan, robots, r, until=settled + 30.0)
    assert r2.state.phase in (Phase.CARRY, Phase.PLACE, Phase.RELEASE, Phase.RETREAT, Phase.DONE)


def test_from_the_lift_on_both_robots_press_with_what_the_weaker_one_has() -> None:
    # d1 presses with 8.1 N, d2 with 20 N: the net 12 N would push the box into d1 and the
    # grasp would give way as the lift begins.
    plan, robots, res = _pressing_on_the_faces()
    d1 = plan.robots[0]
    robots.force[d1] = CFG.squeeze_min_force_n + 0.1
    now = res.state.entered_at + CFG.grasp_motion_s + CFG.squeeze_settle_s
    r = step(plan, res.state, robots.observe(now), CFG)
    assert r.state.phase == Phase.LIFT
    assert [g.ee_force_n for g in r.goals.values()] == pytest.approx(
        [CFG.squeeze_min_force_n + 0.1] * 2
    )
    # ... and on through the carry.
    robots.apply(r.goals)
    r2, _ = _run(plan, robots, r, until=now + 30.0)
    assert r2.state.squeeze_n == pytest.approx(CFG.squeeze_min_force_n + 0.1)


def test_a_flat_grasp_brings_both_pads_to_their_faces_on_one_timed_profile() -> None:
    # A robot that reaches its face 1.5 s before its partner and presses alone with 20 N pushes
    # the box 10 cm, and the grasp gives way as the lift begins.
    _, _, res = _pressing_on_the_faces()
    assert res.state.phase == Phase.GRASP
    arrive = {g.arrive_at for g in res.goals.values()}
    assert arrive == {res.state.entered_at + CFG.grasp_motion_s}
    assert all(g.ee_force_n > 0 for g in res.goals.values())


def test_the_carry_ends_where_the_end_effectors_hold_the_box_not_where_a_lidar_fit_jumps() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.CARRY)
    # The robots holding the box hide most of it: the fused fit is 0.3 m off and stays fresh.
    off = object_pose((1.3, 0.2, 0.15), 0.0)
    now = res.state.entered_at
    robots.apply(res.goals)
    while res.state.phase == Phase.CARRY and now < res.state.entered_at + 120.0:
        now += 0.05
        res = step(plan, res.state, robots.observe(now, object_pose=off, object_stamp=now), CFG)
        robots.apply(res.goals)
    assert res.state.phase == Phase.PLACE, res.criterion.detail
    assert "(contact;" in res.state.reason


def test_silence_is_judged_against_the_newest_news_not_a_starved_observers_clock() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.LIFT)
    t = res.state.entered_at + 0.5
    # The coordinator was itself starved: its clock ran 0.5 s past everything it has heard,
    # and both robots were heard until then.
    heard = robots.observe(t - 0.5)
    r = step(plan, res.state, Observations(t, heard.robots, heard_s=t - 0.5), CFG)
    assert r.state.phase == Phase.LIFT, r.state.reason
    # One robot lagging the news by as much is silent.
    lagging = dict(heard.robots)
    lagging["d1"] = RobotObservation("d1", t - 1.0, robots.ee["d1"])
    r = step(plan, res.state, Observations(t, lagging, heard_s=t - 0.5), CFG)
    assert r.state.phase == Phase.HELD and "d1 silent" in r.state.reason, r.state.reason


@pytest.mark.parametrize("slipped_m", [(0.05, 0.05), (0.05, 0.01)])
def test_a_box_the_floor_stops_above_the_place_height_is_down(
    slipped_m: tuple[float, float],
) -> None:
    """Pads that slipped up the box's faces in the carry hold it higher than the grasp says:
    lowering it, the end effectors stop above their references (the floor stopped the box) and
    stay there; that is the box down, not a place that waits for its timeout. One robot's pads
    may have slipped 5 cm and the other's 1 cm."""
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.PLACE)
    floor = {
        r: float(robots.ee[r][2, 3]) - 0.1 + up
        for r, up in zip(plan.robots, slipped_m, strict=True)
    }
    now = res.state.entered_at
    robots.apply(res.goals)
    while (
        res.state.phase == Phase.PLACE
        and now < res.state.entered_at + CFG.timeout_s(Phase.PLACE) - 1.0
    ):
        now += 0.05
        for r in plan.robots:
            robots.ee[r][2, 3] = max(float(robots.ee[r][2, 3]), floor[r])
        res = step(plan, res.state, robots.observe(now), CFG)
        robots.apply(res.goals)
    assert res.state.phase == Phase.RELEASE, res.criterion.detail
    assert "box down" in res.state.reason
    # The release starts from where the pads hold the box, not from the nominal place pose.
    assert res.state.T_world_obj[2, 3] == pytest.approx(
        plan.start_z_m + sum(slipped_m) / 2, abs=0.01
    )


def test_a_box_down_is_seen_when_the_robots_progress_holds_the_reference_back() -> None:
    """The agents report the reference time they have reached; the time scaling leads it by at
    most ``max_lead_s``, which near the end of the lowering is less than ``touchdown_m`` of
    height. A box whose pads slipped 3.4 cm (both ees standing still 1.5-2 cm above references
    that go no lower) is down all the same, not a place that times out."""
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.PLACE)
    traj = res.state.carry
    assert traj is not None
    place_z = traj.xyz_yaw(traj.duration_s)[2]
    floor = {
        r: float(robots.ee[r][2, 3]) - (float(traj.xyz_yaw(res.state.tau)[2]) - place_z) + 0.034
        for r in plan.robots
    }
    reached = dict.fromkeys(plan.robots, res.state.tau)
    now = res.state.entered_at
    robots.apply(res.goals)
    while (
        res.state.phase == Phase.PLACE
        and now < res.state.entered_at + CFG.timeout_s(Phase.PLACE) - 1.0
    ):
        now += 0.05
        for r in plan.robots:
            if float(robots.ee[r][2, 3]) < floor[r]:
                robots.ee[r][2, 3] = floor[r]
            else:
                reached[r] = res.state.tau
        obs = robots.observe(now)
        obs = Observations(
            now=now, robots={r: replace(o, reached_tau=reached[r]) for r, o in obs.robots.items()}
        )
        res = step(plan, res.state, obs, CFG)
        robots.apply(res.goals)
    assert res.state.phase == Phase.RELEASE, res.criterion.detail
    assert "box down" in res.state.reason


def test_a_box_still_lowered_by_one_robot_is_not_down() -> None:
    """One end effector held up (its pads slipped) while the other goes on below its own
    reference is no touchdown: the box is still coming down (or tilting) on that side."""
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.PLACE)
    a, b = plan.robots
    stop_a = float(robots.ee[a][2, 3]) - 0.05
    now = res.state.entered_at
    robots.apply(res.goals)
    while (
        res.state.phase == Phase.PLACE
        and now < res.state.entered_at + CFG.timeout_s(Phase.PLACE) - 1.0
    ):
        now += 0.05
        robots.ee[a][2, 3] = max(float(robots.ee[a][2, 3]), stop_a)
        res = step(plan, res.state, robots.observe(now), CFG)
        robots.apply(res.goals)
        if b in res.goals:
            robots.ee[b][2, 3] -= 0.02  # b goes on 2 cm below the reference it was just put on
    assert not (res.state.phase == Phase.RELEASE and "box down" in res.state.reason), (
        res.state.reason
    )


def test_the_approach_ends_short_of_the_pre_grasps_and_all_go_the_rest_together() -> None:
    """A robot re-timed to wait crept within tolerance of its pre-grasp seconds before a slowed
    partner came: the approach now ends ``staging_offset_m`` short of every pre-grasp (the
    partners wait there for the last one), and the pre-grasp phase takes them all the rest of
    the way on one timed profile from the same start."""
    plan = _plan("flat")
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=5.0, config=CFG)
    for r in ROBOTS:
        g = plan.grasp_of(r)
        pre = plan.T_world_obj @ g.T_obj_pregrasp
        staged = pose_from_xyzquat(res.goals[r].ee_pose)
        # Backed off along the approach, same orientation.
        np.testing.assert_allclose(
            pre[:3, 3] - staged[:3, 3],
            CFG.staging_offset_m * (plan.T_world_obj[:3, :3] @ g.approach_obj),
            atol=1e-9,
        )
        np.testing.assert_allclose(staged[:3, :3], pre[:3, :3], atol=1e-9)
    # d1 stands at its pre-grasp already (early, and past the staging): not an approach done.
    robots.ee["d1"] = plan.T_world_obj @ plan.grasp_of("d1").T_obj_pregrasp
    r = step(plan, res.state, robots.observe(3.0), CFG)
    assert r.state.phase == Phase.APPROACH
    # Both at staging: the pre-grasp phase starts, every robot's goal on the same profile.
    robots.apply(res.goals)
    r = step(plan, res.state, robots.observe(6.0), CFG)
    assert r.state.phase == Phase.PRE_GRASP
    arrivals = {g.arrive_at for g in r.goals.values()}
    assert arrivals == {6.0 + CFG.staging_motion_s}
    for rid, g in r.goals.items():
        np.testing.assert_allclose(
            pose_from_xyzquat(g.ee_pose),
            plan.T_world_obj @ plan.grasp_of(rid).T_obj_pregrasp,
            atol=1e-9,
        )


def test_the_stretch_limit_widens_with_the_robots_localization_uncertainty() -> None:
    from coordinator.phases import PhaseConfig, RobotObservation, stretch_limit_m

    cfg = PhaseConfig(max_stretch_m=0.04)
    exact = [RobotObservation("d1", 0.0, np.eye(4)), RobotObservation("d2", 0.0, np.eye(4))]
    assert stretch_limit_m(cfg, exact) == pytest.approx(0.04)
    sure = [
        RobotObservation("d1", 0.0, np.eye(4), position_sigma_m=0.006),
        RobotObservation("d2", 0.0, np.eye(4), position_sigma_m=0.008),
    ]
    assert stretch_limit_m(cfg, sure) == pytest.approx(0.04 + 3 * 0.01)
