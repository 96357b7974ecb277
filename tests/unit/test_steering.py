"""Headings a differential base can drive (common.steering, pure), and the agent's and the
coordinator's use of them: a path that asks the base to move sideways becomes one it drives
along, turning on the spot where its travel starts and ends."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.goals import check_goal
from common.messages import Goal, GoalKind
from common.robot import home_configuration, load_robot
from common.steering import (
    HEADING_BLEND_M,
    MIN_STEERED_TRAVEL_M,
    differential_headings,
    heading_offsets,
    steer_along,
)
from coordinator.carry import plan_carry
from coordinator.stance import carried_base_path

NOW = 5.0


def _min_jerk(n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return s**3 * (10 - 15 * s + 6 * s * s)


def _line(start: tuple[float, float, float], end: tuple[float, float, float], n: int = 41):
    s = _min_jerk(n)[:, None]
    return np.asarray(start) + s * (np.asarray(end) - np.asarray(start))


def _lateral_speed(poses: np.ndarray) -> np.ndarray:
    """Each step's motion across the base's heading [m] (zero for a path a differential base
    drives)."""
    d = np.diff(poses[:, :2], axis=0)
    yaw = poses[:-1, 2]
    return np.abs(-np.sin(yaw) * d[:, 0] + np.cos(yaw) * d[:, 1])


def _along(poses: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])


@pytest.mark.parametrize("heading", [0.0, math.pi / 2, -2.0, math.pi])
@pytest.mark.parametrize("direction", [0.0, 0.7, math.pi / 2, -2.5])
def test_a_path_in_any_direction_is_driven_along_its_travel_between_turns_on_the_spot(
    heading: float, direction: float
) -> None:
    # The base faces ``heading`` and its path goes 1.2 m towards ``direction``, keeping the
    # heading: sideways, backwards, at any angle.
    end = (1.2 * math.cos(direction), 1.2 * math.sin(direction), heading)
    path = _line((0.0, 0.0, heading), end, 201)
    out = differential_headings(path)
    np.testing.assert_allclose(out[:, :2], path[:, :2])
    # Where it starts and stops it has the path's heading.
    assert out[0, 2] == pytest.approx(heading)
    assert out[-1, 2] == pytest.approx(heading)
    along = _along(path)
    middle = (along > HEADING_BLEND_M) & (along < along[-1] - HEADING_BLEND_M)
    # In between it heads along the line, forwards or backwards, whichever is the smaller turn
    # from its heading: at most a quarter turn.
    turn = (out[middle, 2] - heading + math.pi) % (2 * math.pi) - math.pi
    assert np.all(np.abs(turn) <= math.pi / 2 + 1e-9)
    assert np.max(_lateral_speed(out)[middle[:-1]]) < 1e-9
    # The original path moves sideways wherever its line is not along its heading.
    if abs(math.sin(direction - heading)) > 0.1:
        assert np.max(_lateral_speed(path)[middle[:-1]]) > 1e-3


def test_a_path_too_short_to_steer_keeps_its_headings() -> None:
    path = _line((0.0, 0.0, 0.3), (0.0, 0.8 * MIN_STEERED_TRAVEL_M, 0.3))
    np.testing.assert_array_equal(heading_offsets(path), np.zeros(len(path)))
    np.testing.assert_array_equal(differential_headings(path), path)
    # A turn on the spot is what a differential base does anyway.
    spin = _line((1.0, 1.0, 0.0), (1.0, 1.0, 2.0))
    np.testing.assert_array_equal(differential_headings(spin), spin)


def test_a_curved_path_is_driven_along_its_tangent() -> None:
    # A quarter circle of radius 1 m, the base's heading fixed: the steered heading follows the
    # tangent, so the base drives it without moving sideways.
    a = 0.5 * math.pi * _min_jerk(301)
    path = np.column_stack([np.sin(a), 1.0 - np.cos(a), np.full_like(a, 0.2)])
    out = differential_headings(path)
    along = _along(path)
    middle = (along > HEADING_BLEND_M) & (along < along[-1] - HEADING_BLEND_M)
    assert np.max(_lateral_speed(out)[middle[:-1]] / np.diff(along)[middle[:-1]]) < 0.02


def test_a_window_of_a_carry_steers_as_the_whole_carry_does() -> None:
    # A base beside the box (its stance faces +y) carries it 1.5 m along x: sideways for it.
    T_obj = np.eye(4)
    T_obj[2, 3] = 0.12
    carry = plan_carry(T_obj, (1.5, 0.0, 0.0))
    T_obj_tool = np.eye(4)
    T_obj_tool[:3, 3] = (0.0, -0.2, 0.0)
    M = np.eye(4)
    M[:3, :3] = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=float)  # faces +y
    M[:3, 3] = (0.0, -0.5, 0.0)
    full = carried_base_path(carry, T_obj_tool, M, samples=400)
    assert full[0, 2] == pytest.approx(math.pi / 2)
    # A window in the middle of the move: on its own too short to see where travel starts or
    # ends; along the whole carry the base heads along x there.
    taus = np.linspace(0.45, 0.55, 11) * carry.duration_s
    window = np.stack(
        [full[np.argmin(np.abs(np.linspace(0, carry.duration_s, 400) - t))] for t in taus]
    )
    steered = steer_along(full, window)
    assert np.all(np.abs(np.sin(steered[:, 2])) < 1e-6)  # along x, forwards or backwards
    np.testing.assert_allclose(steered[:, :2], window[:, :2])
    # Its own headings, steered as if it went from rest to rest, would turn back at its ends.
    alone = differential_headings(window)
    assert np.max(np.abs(np.sin(alone[[0, -1], 2]))) > 0.99
    # The lift keeps the stance's heading; the place keeps the heading the base travelled with
    # (holding the box, it does not turn back on the spot).
    ends = steer_along(full, full[[0, -1]])
    assert ends[0, 2] == pytest.approx(full[0, 2])
    assert abs(math.sin(ends[1, 2])) < 1e-6


def _base_goal(target: tuple[float, float, float]) -> Goal:
    return Goal(
        stamp=NOW,
        goal_id="b",
        kind=GoalKind.BASE,
        base_pose=np.array(target),
        arrive_at=NOW + 8.0,
    )


def test_the_agent_of_a_differential_base_steers_its_own_profiles_and_an_omni_one_does_not() -> (
    None
):
    diff, omni = load_robot("dingo_gen3lite_diff"), load_robot("dingo_gen3lite")
    q = home_configuration(diff)
    q[:3] = (0.0, 0.0, math.pi / 2)
    goal = _base_goal((1.0, 0.0, math.pi / 2))  # 1 m to its right
    straight = check_goal(goal, omni, q, NOW)
    steered = check_goal(goal, diff, q, NOW)
    assert straight.base_poses is not None and steered.base_poses is not None
    np.testing.assert_allclose(straight.base_poses[:, 2], math.pi / 2)
    np.testing.assert_allclose(steered.base_poses[:, :2], straight.base_poses[:, :2])
    mid = steered.base_poses[len(steered.base_poses) // 2]
    assert abs(math.sin(mid[2])) < 1e-9  # heading along x
    assert steered.base_poses[-1, 2] == pytest.approx(math.pi / 2)


def test_a_differential_carriers_stance_turns_about_its_first_joint_to_head_along_the_carry():
    from coordinator.stance import J1_MARGIN_RAD, differential_stance

    robot = load_robot("dingo_gen3lite_diff")
    q = home_configuration(robot)
    q[:3] = (0.0, 0.75, -math.pi / 2)  # on the box's +y side, facing it
    mount = robot.description.mount.xyz
    lo, hi = float(robot.limits.lower[3]), float(robot.limits.upper[3])
    box, goal = (0.0, 0.0, 0.0), (1.2, 0.6, 0.5)
    base, turn = differential_stance(q[:3], float(q[3]), (lo, hi), mount, box, goal)
    # It heads, forwards or backwards, along where its base point starts to go with the box:
    # the box's translation plus its turn about its centre.
    v = np.array([1.2 - 0.5 * 0.75, 0.6 + 0.5 * 0.0])
    assert abs(math.sin(base[2] - math.atan2(v[1], v[0]))) < 1e-9
    assert abs(turn) <= math.pi / 2 and base[2] == pytest.approx(q[2] + turn)
    # The arm, its first joint turned back by as much, has the tool exactly where it was.
    q2 = q.copy()
    q2[:3] = base
    q2[3] -= turn
    np.testing.assert_allclose(robot.fk(q2), robot.fk(q), atol=1e-9)
    # A first joint that cannot turn that way takes the other way along (backwards).
    near_limit = lo + J1_MARGIN_RAD + 0.1 if turn > 0 else hi - J1_MARGIN_RAD - 0.1
    other, turn2 = differential_stance(q[:3], near_limit, (lo, hi), mount, box, goal)
    assert turn2 == pytest.approx(turn - math.copysign(math.pi, turn))
    assert other[2] == pytest.approx(q[2] + turn2)
    assert lo + J1_MARGIN_RAD <= near_limit - turn2 <= hi - J1_MARGIN_RAD
    # Neither way: the bid's stance. A box turned on the spot about the base: no travel.
    assert differential_stance(q[:3], 0.0, (-0.5, 0.5), mount, box, goal) == (list(q[:3]), 0.0)
    still = differential_stance(q[:3], 0.0, (lo, hi), mount, box, (0.0, 0.0, 0.0))
    assert still == (list(q[:3]), 0.0)


def test_a_carrier_steers_about_its_arms_first_joint_which_keeps_to_the_stances_way():
    # A stance carried round a quarter turn of the box: the base heads along its travel, and
    # the point 0.16 m ahead of its centre (the arm's first joint axis) stays where the rigid
    # stance put it, so the arm reaches its tool as it did at the grasp.
    a = 0.5 * math.pi * _min_jerk(201)
    r = 0.8
    path = np.column_stack([r * np.cos(a), r * np.sin(a), a + math.pi])  # facing the centre
    pivot = np.array([0.16, 0.0])
    out = steer_along(path, path[50:150], pivot_xy=pivot)

    def axis(p):
        return p[:, :2] + np.column_stack([np.cos(p[:, 2]) * pivot[0], np.sin(p[:, 2]) * pivot[0]])

    np.testing.assert_allclose(axis(out), axis(path[50:150]), atol=1e-9)
    # Mid-way it heads along the circle (tangent), a quarter turn from facing the centre.
    mid = out[50]
    assert abs(math.cos(mid[2] - (a[100] + math.pi))) < 0.2
