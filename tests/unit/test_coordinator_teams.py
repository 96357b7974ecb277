"""Object classes: the team and grasp a carry takes from the object's size and mass."""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.grasps import (
    ONE_ROBOT_MAX_MASS_KG,
    PINCH_MAX_DEPTH_M,
    PINCH_MAX_SIDE_M,
    hold_capacity_kg,
    plan_grasps,
)
from coordinator.teams import TeamRefusedError, choose_team, heaviest_kg, min_team_size

SQUEEZE_N = 8.0
FLAT_KG = hold_capacity_kg("flat", SQUEEZE_N)
SMALL = [
    (depth, side, h)
    for side in np.linspace(0.01, PINCH_MAX_SIDE_M, 4)
    for depth in np.linspace(side, PINCH_MAX_DEPTH_M, 3)
    for h in (0.1, 0.2, 0.3)
]
LARGE = [
    (0.3, 0.25, 0.15),
    (0.7, 0.5, 0.4),
    (0.12, PINCH_MAX_SIDE_M + 0.005, 0.2),
    (0.3, 0.03, 0.2),
]


@pytest.mark.parametrize("size", SMALL)
@pytest.mark.parametrize("mass", [None, 0.05, ONE_ROBOT_MAX_MASS_KG])
def test_a_small_light_object_goes_to_one_robot_that_pinches_it(
    size: tuple[float, float, float], mass: float | None
) -> None:
    choice = choose_team("auto", size, mass, squeeze_min_n=SQUEEZE_N)
    assert (choice.strategy, choice.n_robots) == ("pinch", 1)
    assert plan_grasps(size, choice.strategy)  # and its grasp exists


@pytest.mark.parametrize("size", SMALL[::5])
def test_a_small_object_heavier_than_one_arm_s_payload_goes_to_two(
    size: tuple[float, float, float],
) -> None:
    choice = choose_team("auto", size, ONE_ROBOT_MAX_MASS_KG + 0.01, squeeze_min_n=SQUEEZE_N)
    assert (choice.strategy, choice.n_robots) == ("flat", 2)
    assert "heavier than one arm" in choice.why


@pytest.mark.parametrize("size", LARGE)
@pytest.mark.parametrize("mass", [None, 0.2, 1.5, FLAT_KG])
def test_anything_a_gripper_does_not_close_round_goes_to_two_pressing_its_faces(
    size: tuple[float, float, float], mass: float | None
) -> None:
    choice = choose_team("auto", size, mass, squeeze_min_n=SQUEEZE_N)
    assert (choice.strategy, choice.n_robots) == ("flat", 2)
    assert "larger than one gripper takes" in choice.why


@pytest.mark.parametrize("size", [SMALL[0], LARGE[1]])
def test_too_heavy_for_two_is_refused_with_what_the_grasps_hold(
    size: tuple[float, float, float],
) -> None:
    with pytest.raises(TeamRefusedError, match=f"holds at most {FLAT_KG:.2f} kg"):
        choose_team("auto", size, FLAT_KG + 0.1, squeeze_min_n=SQUEEZE_N)


def test_a_strategy_asked_for_is_kept_and_checked() -> None:
    small, large = SMALL[3], LARGE[1]
    assert choose_team("two-finger", large, 1.0, squeeze_min_n=SQUEEZE_N).n_robots == 2
    assert choose_team("flat", small, None, squeeze_min_n=SQUEEZE_N).strategy == "flat"
    assert choose_team("pinch", small, None, squeeze_min_n=SQUEEZE_N).n_robots == 1
    with pytest.raises(TeamRefusedError, match="does not fit one gripper"):
        choose_team("pinch", large, None, squeeze_min_n=SQUEEZE_N)
    with pytest.raises(TeamRefusedError, match="too heavy for one robot"):
        choose_team("pinch", small, 0.45, squeeze_min_n=SQUEEZE_N)
    with pytest.raises(TeamRefusedError, match="too heavy for a two-finger grasp"):
        choose_team("two-finger", large, 1.6, squeeze_min_n=SQUEEZE_N)
    with pytest.raises(TeamRefusedError, match="'suction' is not valid"):
        choose_team("suction", large, None, squeeze_min_n=SQUEEZE_N)


def test_before_the_object_is_seen() -> None:
    assert [min_team_size(s) for s in ("auto", "pinch", "flat", "two-finger")] == [1, 1, 2, 2]
    assert heaviest_kg("auto", SQUEEZE_N) == FLAT_KG
    assert heaviest_kg("pinch", SQUEEZE_N) == ONE_ROBOT_MAX_MASS_KG
