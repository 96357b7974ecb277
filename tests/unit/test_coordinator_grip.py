"""The grip on a held box from the arms' measured loads: the squeeze follows the weight, a lift
is confirmed by the weight the pads hold up, a slip in the carry fails it with its reason."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from common.errors import InvalidInputError
from coordinator.grip import GripSettings, grip_reading, squeeze_for
from coordinator.phases import (
    CARRYING,
    CarryPlan,
    Observations,
    Phase,
    RobotObservation,
    start_task,
    step,
)
from tests.unit.test_coordinator_phases import CFG, FakeRobots, _plan, _run, _run_to

G = 9.81


def _facing(x: float, toward: float) -> np.ndarray:
    """A tool at (x, 0, 0.3) whose z axis points along +x (toward > 0) or -x."""
    T = np.eye(4)
    T[:3, :3] = (
        np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]])
        if toward > 0
        else np.array([[0, 0, -1], [0, -1, 0], [-1, 0, 0]])
    )
    T[:3, 3] = [x, 0.0, 0.3]
    return T


def test_grip_reading_of_a_box_held_between_two_pads() -> None:
    ee = {"a": _facing(-0.2, 1), "b": _facing(0.2, -1)}
    loads = {"a": np.array([20.0, 0.0, 6.0]), "b": np.array([-18.0, 0.0, 5.8])}
    g = grip_reading(loads, ee, GripSettings(pad_friction=0.8))
    assert g is not None
    assert g.weight_n == pytest.approx(11.8)
    assert g.squeeze_n == pytest.approx({"a": 20.0, "b": 18.0})
    assert g.friction_use == pytest.approx(11.8 / (0.8 * 38.0))
    assert grip_reading({"a": loads["a"], "b": None}, ee) is None
    # No squeeze at all: whatever it holds up, it is not by friction.
    assert grip_reading({"a": np.zeros(3), "b": np.zeros(3)}, ee).friction_use == float("inf")


def test_squeeze_for_and_bad_settings() -> None:
    s = GripSettings(pad_friction=0.8, friction_use=0.5)
    assert squeeze_for(19.6, 2, s) == pytest.approx(19.6 / 0.8)
    assert squeeze_for(-3.0, 2, s) == 0.0
    with pytest.raises(InvalidInputError, match="n_robots 0"):
        squeeze_for(5.0, 0, s)
    with pytest.raises(InvalidInputError, match="pad_friction 0"):
        GripSettings(pad_friction=0.0)
    with pytest.raises(InvalidInputError, match=r"friction_use 0\.95"):
        GripSettings(friction_use=0.95, slip_use=0.9)


class LoadedRobots(FakeRobots):
    """FakeRobots whose arms measure their loads as a box of ``mass_kg`` between pads of
    friction ``mu`` gives them: once lifted, each pushes up an equal share of the weight if the
    squeezes can hold it, else the sliding friction; along its tool axis, the squeeze asked."""

    def __init__(self, plan: CarryPlan, mass_kg: float, mu: float) -> None:
        super().__init__(plan)
        self.mass_kg, self.mu = mass_kg, mu
        self.lifted = False
        self.weight_scale = 1.0  # < 1: the box rests partly on something

    def held(self) -> bool:
        return self.mu * sum(self.force.values()) >= self.mass_kg * G

    def observe(self, now: float, **kw: object) -> Observations:
        obs = super().observe(now, **kw)
        n = len(self.ee)
        if not self.lifted:
            up = 0.0
        elif self.held():
            up = self.weight_scale * self.mass_kg * G / n
        else:
            up = self.mu * sum(self.force.values()) / n
        robots = {
            r: replace(o, ee_load_n=self.force[r] * self.ee[r][:3, 2] + np.array([0.0, 0.0, up]))
            for r, o in obs.robots.items()
        }
        return replace(obs, robots=robots)


def _to_lift(plan: CarryPlan, robots: LoadedRobots):
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.LIFT)
    robots.lifted = True
    return res


@pytest.mark.parametrize("mass_kg", [0.6, 1.0, 1.4, 1.8, 2.0])
@pytest.mark.parametrize("mu", [0.8, 1.5])
def test_a_held_box_of_every_mass_is_carried_with_a_squeeze_that_follows_its_weight(
    mass_kg: float, mu: float
) -> None:
    plan = _plan()
    robots = LoadedRobots(plan, mass_kg, mu)
    res = _to_lift(plan, robots)
    res, _ = _run(plan, robots, res, until=600.0)
    assert res.state.phase == Phase.DONE, res.state.reason
    need = mass_kg * G / (2 * CFG.grip.pad_friction * CFG.grip.friction_use)
    assert res.state.squeeze_n >= min(need, CFG.grip.max_squeeze_n) - 1e-9
    assert res.state.held_weight_n == pytest.approx(mass_kg * G)


def _phases_until_end(plan: CarryPlan, robots: LoadedRobots, res, until: float = 900.0):
    res, phases = _run(plan, robots, res, until=until)
    return res, phases


def test_a_box_the_pads_cannot_hold_is_set_down_regrasped_twice_then_failed() -> None:
    plan = _plan()
    # Pads of friction 0.85 (at or above the least the grip plans with, as every pad's must
    # be): even at the most squeeze, 30 N each, a 6 kg box slides in them.
    robots = LoadedRobots(plan, 6.0, 0.85)
    res = _to_lift(plan, robots)
    res, phases = _phases_until_end(plan, robots, res)
    assert res.state.phase == Phase.FAILED
    assert "box sliding in the pads" in res.state.reason
    assert "grasped again 2 times already" in res.state.reason
    assert res.state.regrasps == 2
    # Each regrasp set the box down, let go, backed off and grasped it again.
    again = [Phase.PLACE, Phase.RELEASE, Phase.RETREAT, Phase.PRE_GRASP, Phase.GRASP, Phase.LIFT]
    assert phases == [Phase.LIFT, *again, *again, Phase.FAILED]


def test_pads_that_rose_without_the_box_are_no_lift() -> None:
    plan = _plan()
    robots = LoadedRobots(plan, 1.2, 1.5)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res = _run_to(plan, robots, res, Phase.LIFT)
    robots.lifted, robots.weight_scale = True, 0.1  # the box stayed on the floor
    r = step(plan, res.state, robots.observe(res.state.entered_at + 0.05), CFG)
    res, _ = _phases_until_end(plan, robots, res)
    assert res.state.phase == Phase.FAILED and "box not held up" in res.state.reason
    assert r.state.phase == Phase.LIFT


@pytest.mark.parametrize("how", ["slides", "lands"])
def test_a_slip_in_the_carry_sets_the_box_down_and_grasps_it_again_and_a_blip_does_not(
    how: str,
) -> None:
    plan = _plan()
    robots = LoadedRobots(plan, 1.5, 0.9)
    res = _to_lift(plan, robots)
    res = _run_to(plan, robots, res, Phase.CARRY)
    assert res.state.held_weight_n == pytest.approx(1.5 * G)

    def slip() -> None:
        if how == "slides":
            robots.mass_kg = 6.0  # as if the box took on weight: more than the pads hold
        else:
            robots.weight_scale = 0.2

    def unslip() -> None:
        robots.mass_kg, robots.weight_scale = 1.5, 1.0

    clock = [res.state.entered_at]

    def run(seconds: float):
        nonlocal res
        end = clock[0] + seconds
        while clock[0] < end - 1e-9 and res.state.phase == Phase.CARRY:
            clock[0] += 0.05
            res = step(plan, res.state, robots.observe(clock[0]), CFG)
            robots.apply(res.goals)

    run(1.0)
    slip()
    run(0.15)
    assert res.state.phase == Phase.CARRY, res.state.reason
    unslip()
    run(1.0)
    assert res.state.phase == Phase.CARRY and res.state.slip_since is None
    slip()
    run(1.0)
    assert res.state.phase == Phase.PLACE and res.state.regrasps == 1
    word = "slipping" if how == "slides" else "slipped"
    assert f"grasp {word}" in res.state.reason and "grasp it again (1 of 2)" in res.state.reason
    # Set down straight where it is, from where the pads hold it.
    down = res.state.carry
    assert down is not None
    np.testing.assert_allclose(down.pose(0.0)[:2, 3], down.pose(down.duration_s)[:2, 3])
    assert down.pose(down.duration_s)[2, 3] == pytest.approx(plan.start_z_m)
    # The new grasp holds: the box goes to the goal, pressed harder.
    unslip()
    res, phases = _phases_until_end(plan, robots, res)
    assert res.state.phase == Phase.DONE, res.state.reason
    assert phases[:7] == [
        Phase.PLACE,
        Phase.RELEASE,
        Phase.RETREAT,
        Phase.PRE_GRASP,
        Phase.GRASP,
        Phase.LIFT,
        Phase.CARRY,
    ]
    assert res.state.regrasps == 1


def test_robots_that_do_not_measure_their_load_are_judged_as_before() -> None:
    plan = _plan()
    robots = FakeRobots(plan)
    res = start_task(plan, now=0.0, arrive_at=0.0, config=CFG)
    res, _ = _run(plan, robots, res, until=600.0)
    assert res.state.phase == Phase.DONE and res.state.held_weight_n == 0.0
    assert Phase.CARRY in CARRYING and isinstance(
        robots.observe(1.0).robots["d1"], RobotObservation
    )
