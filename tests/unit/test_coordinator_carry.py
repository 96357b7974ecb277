"""Carry trajectory, end-effector references, time scaling by the slowest robot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.errors import InvalidInputError
from common.se3 import pose_from_xyzquat, wrap_angle
from coordinator.carry import (
    CarryLimits,
    TimeScaling,
    advance_tau,
    ee_reference,
    ee_reference_window,
    grasp_distances,
    grasp_stretch_m,
    inter_grasp_distance,
    object_from_grasps,
    plan_carry,
    symmetric_goals,
)
from coordinator.grasps import object_pose, plan_grasps

LIM = CarryLimits(
    lift_height_m=0.1, lift_speed_m_s=0.05, carry_speed_m_s=0.2, carry_yaw_rate_rad_s=0.3
)


def _traj():  # type: ignore[no-untyped-def]
    return plan_carry(object_pose((0.0, 0.0, 0.15), 0.2), (2.0, 1.0, -0.5), LIM)


def test_lift_move_place_waypoints_and_segment_order() -> None:
    traj = _traj()
    np.testing.assert_allclose(traj.pose(0.0)[:3, 3], [0, 0, 0.15], atol=1e-12)
    d = traj.durations_s
    np.testing.assert_allclose(traj.pose(d[0])[:3, 3], [0, 0, 0.25], atol=1e-12)
    np.testing.assert_allclose(traj.pose(d[0] + d[1])[:3, 3], [2, 1, 0.25], atol=1e-12)
    end = traj.pose(traj.duration_s)
    np.testing.assert_allclose(end[:3, 3], [2, 1, 0.15], atol=1e-12)
    assert math.atan2(end[1, 0], end[0, 0]) == pytest.approx(-0.5)
    assert [traj.segment(t)[0] for t in (0.1, d[0] + 0.1, traj.duration_s)] == [
        "lift",
        "move",
        "place",
    ]


def test_speeds_stay_within_the_limits() -> None:
    traj = _traj()
    ts = np.linspace(0, traj.duration_s, 4001)
    xyz = np.array([traj.xyz_yaw(float(t)) for t in ts])
    v = np.diff(xyz, axis=0) / np.diff(ts)[:, None]
    assert np.max(np.abs(v[:, 2])) <= LIM.lift_speed_m_s * 1.001
    assert np.max(np.hypot(v[:, 0], v[:, 1])) <= LIM.carry_speed_m_s * 1.001
    assert np.max(np.abs(v[:, 3])) <= LIM.carry_yaw_rate_rad_s * 1.001


def test_ee_references_are_object_pose_times_grasp_and_never_stretch() -> None:
    traj = _traj()
    cand = plan_grasps((0.6, 0.4, 0.3), "flat")[0]
    grasps = {"d1": cand.grasps[0].T_obj_grasp, "d2": cand.grasps[1].T_obj_grasp}
    nominal = inter_grasp_distance(grasps["d1"], grasps["d2"])
    for tau in np.linspace(0, traj.duration_s, 50):
        refs = {r: ee_reference(traj, G, float(tau)) for r, G in grasps.items()}
        np.testing.assert_allclose(refs["d1"], traj.pose(float(tau)) @ grasps["d1"])
        assert inter_grasp_distance(refs["d1"], refs["d2"]) == pytest.approx(nominal)
        assert grasp_stretch_m(refs, grasps) < 1e-9
        np.testing.assert_allclose(
            object_from_grasps(refs, grasps), traj.pose(float(tau)), atol=1e-9
        )
    moved = dict(refs)
    moved["d2"] = refs["d2"].copy()
    moved["d2"][0, 3] += 0.02
    assert grasp_stretch_m(moved, grasps) == pytest.approx(0.02, abs=5e-3)


def test_reference_window_follows_the_rate() -> None:
    traj = _traj()
    G = plan_grasps((0.6, 0.4, 0.3), "flat")[0].grasps[0].T_obj_grasp
    times, poses = ee_reference_window(
        traj, {"d1": G}, tau0=1.0, t0=50.0, rate=0.5, horizon_s=2.0, dt_s=0.5
    )
    np.testing.assert_allclose(times, [50.0, 50.5, 51.0, 51.5, 52.0])
    assert poses["d1"].shape == (5, 7)
    np.testing.assert_allclose(
        pose_from_xyzquat(poses["d1"][-1]), ee_reference(traj, G, 2.0), atol=1e-9
    )
    _, frozen = ee_reference_window(traj, {"d1": G}, tau0=1.0, t0=50.0, rate=0.0)
    np.testing.assert_allclose(frozen["d1"], np.repeat(frozen["d1"][:1], len(frozen["d1"]), axis=0))
    with pytest.raises(InvalidInputError, match="rate"):
        ee_reference_window(traj, {"d1": G}, 1.0, 50.0, rate=1.5)


def test_time_scaling_advances_only_as_fast_as_the_slowest_robot() -> None:
    traj = _traj()
    law = TimeScaling(slow_error_m=0.02, stop_error_m=0.05, max_lead_s=0.5)
    tau, rate = advance_tau(1.0, 0.1, traj, {"d1": 0.0, "d2": 0.01}, law=law)
    assert rate == 1.0 and tau == pytest.approx(1.1)
    tau, rate = advance_tau(1.0, 0.1, traj, {"d1": 0.0, "d2": 0.035}, law=law)
    assert rate == pytest.approx(0.5) and tau == pytest.approx(1.05)
    tau, rate = advance_tau(1.0, 0.1, traj, {"d1": 0.0, "d2": 0.08}, law=law)
    assert rate == 0.0 and tau == 1.0
    # The slowest robot has only reached tau = 0.3: the reference waits for it ...
    tau, _ = advance_tau(1.0, 0.1, traj, {"d1": 0.0, "d2": 0.0}, {"d1": 1.0, "d2": 0.3}, law)
    assert tau == 1.0  # ... and never runs backwards.
    tau, _ = advance_tau(0.5, 0.5, traj, {"d1": 0.0}, {"d1": 0.6}, law)
    assert tau == pytest.approx(1.0)  # 0.6 + max_lead 0.5 caps at 1.1; rate gives 1.0
    tau, _ = advance_tau(traj.duration_s - 0.01, 1.0, traj, {"d1": 0.0}, law=law)
    assert tau == traj.duration_s
    with pytest.raises(InvalidInputError, match="stop_error_m"):
        TimeScaling(slow_error_m=0.05, stop_error_m=0.02)


def test_resumed_carry_keeps_the_original_heights_and_rejects_bad_goals() -> None:
    mid_air = object_pose((1.0, 0.5, 0.26), 0.0)
    traj = plan_carry(mid_air, (2.0, 1.0, 0.0), LIM, place_z_m=0.15, carry_z_m=0.25)
    assert traj.waypoints[1, 2] == pytest.approx(0.25) and traj.waypoints[3, 2] == pytest.approx(
        0.15
    )
    with pytest.raises(InvalidInputError, match="goal"):
        plan_carry(mid_air, (1.0, float("nan"), 0.0))
    with pytest.raises(InvalidInputError, match="carry_speed_m_s"):
        CarryLimits(carry_speed_m_s=0.0)


def test_stretch_counts_from_the_grasp_as_it_closed() -> None:
    T_obj = object_pose([0.0, 0.0, 0.125], 0.0)
    grasps = {
        f"d{i + 1}": g.T_obj_grasp
        for i, g in enumerate(plan_grasps((0.5, 0.35, 0.25), "flat")[0].grasps)
    }
    ee = {r: T_obj @ G for r, G in grasps.items()}
    # The pads settled 6 mm inside nominal on each side: 12 mm off nominal, 0 off the baseline.
    for T in ee.values():
        T[:3, 3] += 0.006 * T[:3, 2]
    base = grasp_distances(ee)
    assert list(base) == ["d1|d2"]
    assert grasp_stretch_m(ee, grasps) == pytest.approx(0.012)
    assert grasp_stretch_m(ee, grasps, base) == pytest.approx(0.0, abs=1e-12)
    ee["d2"][:3, 3] -= 0.02 * ee["d2"][:3, 2]  # d2's pads slide 2 cm back off the face
    assert grasp_stretch_m(ee, grasps, base) == pytest.approx(0.02)


def _l_path(start_xy: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """North 1 m, then east to (2, 1), turning from 0.2 to -0.5 rad on the second leg."""
    a = np.linspace(0, 1, 21)
    north = np.column_stack((start_xy[0] + 0 * a, start_xy[1] + a * (1 - start_xy[1]), 0.2 + 0 * a))
    east = np.column_stack((2 * a, 1 + 0 * a, 0.2 - 0.7 * a))
    return np.concatenate([north, east[1:]])


def _on_polyline(xy: np.ndarray, line: np.ndarray) -> float:
    """Distance [m] from ``xy`` to the polyline ``line`` (K, 2)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(((xy - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
    return float(np.min(np.hypot(*(a + t[:, None] * ab - xy).T)))


def test_a_planned_path_is_followed_within_the_limits() -> None:
    path = _l_path()
    traj = plan_carry(object_pose((0.0, 0.0, 0.15), 0.2), (2.0, 1.0, -0.5), LIM, path_xy_yaw=path)
    d = traj.durations_s
    np.testing.assert_allclose(traj.pose(d[0])[:3, 3], [0, 0, 0.25], atol=1e-12)
    np.testing.assert_allclose(traj.pose(d[0] + d[1])[:3, 3], [2, 1, 0.25], atol=1e-12)
    end = traj.pose(traj.duration_s)
    np.testing.assert_allclose(end[:3, 3], [2, 1, 0.15], atol=1e-12)
    assert math.atan2(end[1, 0], end[0, 0]) == pytest.approx(-0.5)
    ts = np.linspace(d[0], d[0] + d[1], 2001)
    xyz = np.array([traj.xyz_yaw(float(t)) for t in ts])
    assert max(_on_polyline(p[:2], path[:, :2]) for p in xyz) < 1e-9
    assert d[1] > _traj().durations_s[1]  # 3 m along the path, not 2.24 m straight
    ts = np.linspace(0, traj.duration_s, 6001)
    xyz = np.array([traj.xyz_yaw(float(t)) for t in ts])
    v = np.diff(xyz, axis=0) / np.diff(ts)[:, None]
    assert np.max(np.hypot(v[:, 0], v[:, 1])) <= LIM.carry_speed_m_s * 1.01
    assert np.max(np.abs(v[:, 3])) <= LIM.carry_yaw_rate_rad_s * 1.01
    assert np.max(np.abs(np.diff(xyz[:, 3]))) < 0.01  # no 2 pi jump in yaw


def test_a_path_off_the_start_joins_it_and_a_resumed_carry_goes_on_from_where_it_is() -> None:
    path = _l_path()
    path[:, 2] += 2 * math.pi  # the planner's unwrapped yaw: a turn ahead of the box's
    traj = plan_carry(
        object_pose((0.03, -0.02, 0.15), 0.2), (2.0, 1.0, -0.5), LIM, path_xy_yaw=path
    )
    d = traj.durations_s
    np.testing.assert_allclose(traj.xyz_yaw(d[0]), traj.xyz_yaw(d[0] + 1e-9), atol=1e-6)
    assert traj.xyz_yaw(d[0])[3] == pytest.approx(0.2)
    # Resumed 0.8 m along: it goes on north and east, not back to the path's start.
    traj = plan_carry(object_pose((0.0, 0.8, 0.25), 0.2), (2.0, 1.0, -0.5), LIM, path_xy_yaw=path)
    ys = [traj.xyz_yaw(float(t))[1] for t in np.linspace(0, traj.duration_s, 200)]
    assert min(ys) >= 0.8 - 1e-9


def test_a_malformed_path_is_refused_naming_its_shape() -> None:
    with pytest.raises(InvalidInputError, match=r"carry path of shape \(4, 2\) is not valid"):
        plan_carry(
            object_pose((0, 0, 0.15), 0.0), (1.0, 0.0, 0.0), LIM, path_xy_yaw=np.zeros((4, 2))
        )


@pytest.mark.parametrize("period", [math.pi, math.pi / 2])
@pytest.mark.parametrize("yaw", np.linspace(-math.pi, math.pi, 13))
@pytest.mark.parametrize("goal_yaw", np.linspace(-3.1, 3.1, 9))
def test_a_box_is_set_down_the_way_round_it_turns_the_least_to(
    yaw: float, goal_yaw: float, period: float
) -> None:
    goals = symmetric_goals((1.0, 2.0, goal_yaw), yaw, period)
    assert len(goals) == round(2 * math.pi / period)
    for g in goals:  # the same box in the same place: the goal's yaw modulo the period
        assert g[:2].tolist() == [1.0, 2.0]
        assert -math.pi <= g[2] < math.pi
        k = wrap_angle(g[2] - goal_yaw) / period
        assert abs(k - round(k)) < 1e-9
    turns = [abs(wrap_angle(g[2] - yaw)) for g in goals]
    assert turns == sorted(turns) and turns[0] <= period / 2 + 1e-9
    assert len({round(float(g[2]), 9) for g in goals}) == len(goals)


def test_a_goal_that_is_not_a_pose_is_refused_naming_it() -> None:
    with pytest.raises(InvalidInputError, match=r"goal \[1.0, nan\] is not valid"):
        symmetric_goals((1.0, float("nan")), 0.0)
    with pytest.raises(InvalidInputError, match=r"symmetry period 1.0 rad is not valid"):
        symmetric_goals((1.0, 2.0, 0.0), 0.0, 1.0)
