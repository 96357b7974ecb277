"""The agent's goal check and reference for an end-effector goal along a base path (pure): the
base follows the path's timed poses, the end effector rides with the base and blends to its
target over the path's last part; malformed paths are rejected with their reason."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from agents.goals import (
    TRANSIT_BLEND_M,
    GoalRejectedError,
    check_goal,
    path_remaining_m,
    transit_ee_poses,
)
from common.messages import Goal, GoalKind
from common.robot import home_configuration, load_robot
from common.se3 import log3, planar_pose, pose_from_xyzquat, pose_to_xyzquat

ROBOT = load_robot()
NOW = 10.0


def _q(x: float, y: float, yaw: float) -> np.ndarray:
    q = home_configuration(ROBOT).copy()
    q[:3] = (x, y, yaw)
    return q


def _path() -> tuple[np.ndarray, np.ndarray]:
    """Round a corner: 2 m east, then 1.5 m north, turning a quarter on the way; 0.1 s apart."""
    leg1 = np.column_stack([np.linspace(0, 2, 41), np.zeros(41), np.linspace(0, math.pi / 4, 41)])
    leg2 = np.column_stack(
        [np.full(30, 2.0), np.linspace(0.05, 1.5, 30), np.linspace(math.pi / 4, math.pi / 2, 30)]
    )
    path = np.vstack([leg1, leg2])
    return NOW + 0.1 * np.arange(len(path)), path


def _goal(times: np.ndarray, path: np.ndarray, **kw: object) -> Goal:
    T = ROBOT.fk(_q(*path[-1]))
    T[:3, 3] += (0.05, 0.02, -0.05)  # the staging pose: not where the arm rides
    fields: dict[str, object] = {
        "goal_id": "approach",
        "kind": GoalKind.EE,
        "ee_pose": pose_to_xyzquat(T),
        "base_pose": path[-1].copy(),
        "traj_times": times,
        "traj_base": path,
        "arrive_at": float(times[-1]),
        "stamp": NOW,
    }
    fields.update(kw)
    return Goal.model_validate(fields)


def _relative(b: np.ndarray, T: np.ndarray) -> np.ndarray:
    return np.linalg.solve(planar_pose(*b), T)


def test_the_base_follows_the_path_and_the_ee_rides_with_it_then_blends_to_its_target() -> None:
    times, path = _path()
    q0 = _q(*path[0])
    g = _goal(times, path)
    active = check_goal(g, ROBOT, q0, NOW, ik_check=False)
    # The base: the path's timed poses.
    for k in (0, 20, 40, 55, len(times) - 1):
        np.testing.assert_allclose(active.base_at(float(times[k])), path[k], atol=1e-9)
    assert active.end_time == pytest.approx(times[-1])
    # The end effector: where it was relative to the base at the start, until the path's last
    # TRANSIT_BLEND_M ...
    M0 = _relative(path[0], ROBOT.fk(q0))
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path[:, :2], axis=0).T))])
    riding = np.flatnonzero(along <= along[-1] - TRANSIT_BLEND_M)
    assert riding.size > 50
    for k in riding:
        T = active.ee_at(float(times[k]))
        assert T is not None
        np.testing.assert_allclose(_relative(path[k], T), M0, atol=1e-9)
    # ... then to the goal's pose, which it reaches with the path's end.
    T_goal = active.final_ee
    assert T_goal is not None
    np.testing.assert_allclose(T_goal[:3, 3], g.ee_pose[:3], atol=1e-9)
    mid = active.ee_at(float(times[-4]))
    assert mid is not None
    carried = planar_pose(*path[-4]) @ M0
    d_goal = float(np.linalg.norm(mid[:3, 3] - T_goal[:3, 3]))
    d_carried = float(np.linalg.norm(mid[:3, 3] - carried[:3, 3]))
    assert d_goal > 0 and d_carried > 0  # between the two
    # The blend is smooth: no sample moves the ee much more than the base moves.
    steps = np.linalg.norm(np.diff(active.ee_poses[:, :3, 3], axis=0), axis=1)
    assert steps.max() < 0.12


def test_a_correction_on_the_same_schedule_keeps_the_ee_where_it_rode() -> None:
    times, path = _path()
    first = check_goal(_goal(times, path), ROBOT, _q(*path[0]), NOW, ik_check=False)
    # Later, mid-path, with the arm moved a little (tracking error): the same ride, not a new one.
    q = _q(*path[30])
    q[4] += 0.1
    corrected = _goal(times, path, goal_id="approach-2")
    second = check_goal(corrected, ROBOT, q, float(times[30]), ik_check=False, previous=first)
    assert second.ee_in_base is not None and first.ee_in_base is not None
    np.testing.assert_allclose(second.ee_in_base, first.ee_in_base)
    # A goal on another schedule rides from where the arm is now.
    later = times + 5.0
    third = check_goal(
        _goal(later, path, goal_id="approach-3"),
        ROBOT,
        q,
        float(times[30]),
        ik_check=False,
        previous=first,
    )
    assert third.ee_in_base is not None
    assert not np.allclose(third.ee_in_base, first.ee_in_base)


def test_transit_ee_poses_of_a_turn_on_the_spot_blend_by_sample() -> None:
    base = np.column_stack([np.zeros(11), np.zeros(11), np.linspace(0, 1, 11)])
    M = planar_pose(0.5, 0.0, 0.0, 0.6)
    T_goal = planar_pose(0.6, 0.2, 0.3, 0.5)
    poses = transit_ee_poses(base, M, T_goal)
    np.testing.assert_allclose(poses[0], M, atol=1e-12)
    np.testing.assert_allclose(poses[-1], T_goal, atol=1e-12)
    assert np.linalg.norm(log3(poses[5][:3, :3].T @ T_goal[:3, :3])) > 0.05


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"traj_base": np.zeros((0, 3))}, "needs K >= 2 traj_times (K,) and traj_base (K, 3)"),
        ({"traj_times": np.zeros(0)}, "needs K >= 2 traj_times (K,) and traj_base (K, 3)"),
        ({"traj_base": np.zeros((5, 3))}, "got (71,) and (5, 3)"),
        ({"traj_times": NOW + np.r_[0.0, 0.1, 0.1, 0.3, 0.2 + np.arange(67) * 0.1]}, "increase"),
        ({"traj_times": NOW - 20 + 0.1 * np.arange(71)}, "before now"),
        ({"traj_times": NOW + 0.01 * np.arange(2001)}, "at most 2000"),
        ({"shift": (150.0, 0.0)}, "beyond 100.0 m"),
        ({"base_pose": np.array([2.5, 1.5, 0.0])}, "from base_pose [2.5, 1.5]: it must end within"),
    ],
)
def test_a_malformed_base_path_is_rejected_with_its_reason(
    change: dict[str, object], reason: str
) -> None:
    times, path = _path()
    fields = dict(change)
    if "shift" in fields:
        dx, dy = fields.pop("shift")  # type: ignore[misc]
        path = path.copy()
        path[10, :2] += (dx, dy)
    if "traj_times" in fields and len(fields["traj_times"]) == 2001:  # type: ignore[arg-type]
        fields["traj_base"] = np.zeros((2001, 3))
    g = _goal(times, path, **fields)
    with pytest.raises(GoalRejectedError) as err:
        check_goal(g, ROBOT, _q(*path[0]), NOW, ik_check=False)
    assert reason in str(err.value), str(err.value)


def test_an_ee_goal_without_a_path_goes_straight_with_the_tool_carried_by_the_base() -> None:
    times, path = _path()
    g = _goal(times, path, traj_times=np.zeros(0), traj_base=np.zeros((0, 3)))
    q0 = _q(*path[0])
    active = check_goal(g, ROBOT, q0, NOW, ik_check=False)
    assert active.ee_times is not None and len(active.ee_times) == 21
    assert active.base_poses is not None and active.ee_in_base is not None
    # The base goes straight at its target, on the min-jerk profile to arrive_at.
    mid_t = float(active.ee_times[10])
    mid = active.base_at(mid_t)
    assert mid is not None
    a, b = path[-1, :2] - path[0, :2], mid[:2] - path[0, :2]
    assert abs(float(a[0] * b[1] - a[1] * b[0])) < 1e-9
    # The tool rides where the base reference carries it (the arm as it was), not on a line of
    # its own, until it blends into its target over the last TRANSIT_BLEND_M of the way.
    np.testing.assert_allclose(
        active.ee_in_base, np.linalg.solve(planar_pose(*q0[:3]), ROBOT.fk(q0))
    )
    ee_mid = active.ee_at(mid_t)
    assert ee_mid is not None
    np.testing.assert_allclose(ee_mid, planar_pose(*mid) @ active.ee_in_base, atol=1e-9)
    end = active.ee_at(float(active.ee_times[-1]))
    assert end is not None
    np.testing.assert_allclose(end, pose_from_xyzquat(g.ee_pose), atol=1e-9)
    # A correction of the target continues the profile: same start, same clock, same arm pose.
    moved = g.model_copy(update={"ee_pose": g.ee_pose + np.r_[0.03, 0.0, 0.0, np.zeros(4)]})
    later = check_goal(moved, ROBOT, _q(*mid), mid_t, ik_check=False, previous=active)
    assert later.ee_times is not None and later.ee_times[0] == active.ee_times[0]
    assert later.ee_in_base is not None
    np.testing.assert_allclose(later.ee_in_base, active.ee_in_base)
    # Pressing goals keep their straight tool line (the pads' way onto the face).
    press = g.model_copy(update={"ee_force_n": 10.0})
    assert check_goal(press, ROBOT, q0, NOW, ik_check=False).ee_in_base is None


def test_the_way_left_along_a_path_shrinks_as_the_robot_goes_round() -> None:
    # A U round a wall: start and end 1 m apart, the path 3 m long. Going down the first leg the
    # robot's distance to the end grows while the way left along the path shrinks.
    path = np.array([[0.0, 0.0, 0.0], [0.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
    along = [path_remaining_m(path, np.array([0.02, -y])) for y in np.linspace(0.0, 1.0, 11)]
    straight = [float(np.hypot(1.0 - 0.02, y)) for y in np.linspace(0.0, 1.0, 11)]
    assert all(b < a for a, b in itertools.pairwise(along))
    assert straight[-1] > straight[0]  # what the distance to the end says
    assert along[0] == pytest.approx(3.02, abs=1e-9)
    assert along[-1] == pytest.approx(1.98, abs=1e-9)  # at the corner, past 0.02 m of the base
    assert path_remaining_m(path, np.array([1.0, 0.0])) == pytest.approx(0.0)
    assert path_remaining_m(path[:1], np.array([0.3, 0.4])) == pytest.approx(0.5)
