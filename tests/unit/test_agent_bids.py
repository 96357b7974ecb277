"""Where a bid puts the base for a grasp that will hold a load (real Pinocchio model, pure)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.bids import (
    BASE_STANDOFFS_M,
    BID_SELF_CLEARANCE_M,
    BID_STATIC_CLEARANCE_M,
    PressNeed,
    _bid_at,
    base_clearance,
    evaluate_bid,
    site_clearance,
)
from agents.control import held_torques, press_capacity_n, press_scale
from agents.mpc.kinematics import horizon_kinematics, robot_spheres
from agents.mpc.obstacles import StaticField
from agents.posture import LoadedEffort
from common.description import CHASSIS_TOP_M
from common.ik import BaseNearPoint
from common.robot import home_configuration, load_robot
from common.se3 import planar_pose
from common.site_map import Cell, SiteMap
from coordinator.grasps import plan_grasps

GRIPPER_SPHERES = 4


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _pregrasp(size):
    T_obj = planar_pose(0.0, 0.0, 0.0, size[2] / 2)
    faces = next(c for c in plan_grasps(size, "flat") if c.name == "x faces").grasps
    g = next(g for g in faces if g.approach_obj[0] > 0)
    return T_obj @ g.T_obj_pregrasp


def test_the_base_boxes_are_the_descriptions_chassis_and_wheels(robot):
    boxes = horizon_kinematics(robot).base_boxes
    chassis = boxes.names.index("chassis")
    # The low chassis between the wheels, not one box up to the wheel tops: the wrist may pass
    # over its front edge.
    assert boxes.centre[chassis][2] + boxes.half[chassis][2] == pytest.approx(CHASSIS_TOP_M)
    assert sum(n.startswith("wheel_") for n in boxes.names) == 4
    assert "standoff_link" in boxes.names and "lidar_link" in boxes.names


# The largest loaded effort share at the chosen stance: a face centre 7.5 cm above the floor
# (the lowest box) is reached from behind the wheels and leaves the shoulder little.
@pytest.mark.parametrize(("height", "most"), [(0.15, 0.95), (0.25, 0.8), (0.40, 0.8)])
def test_the_bid_stands_near_enough_for_the_shoulder_and_clear_of_its_own_base(robot, height, most):
    size = np.array([0.5, 0.35, height])
    T = _pregrasp(size)
    q_now = home_configuration(robot)
    q_now[:3] = (-1.6, 0.3, 0.2)
    bid = evaluate_bid(
        robot,
        q_now,
        T,
        robot_spheres,
        np.array([0.0, 0.0, height / 2]),
        0.0,
        size,
        ignore_spheres=GRIPPER_SPHERES,
    )
    assert bid.feasible, bid.reason
    assert float(np.min(base_clearance(robot, bid.q))) >= BID_SELF_CLEARANCE_M
    # Holding its share: a 10 N squeeze and half a 1.2 kg box. From the farthest stance the
    # shoulder would hold more of it.
    load = LoadedEffort(press_n=10.0, weight_n=1.2 * 9.81 / 2)
    far = BASE_STANDOFFS_M[-1]
    q_far = q_now.copy()
    q_far[:3] = (T[0, 3] - far, 0.0, 0.0)
    bid_far = _bid_at(
        robot,
        q_now,
        T,
        q_far,
        BaseNearPoint((T[0, 3] - far, 0.0), 0.0, yaw_weight=1.0),
        robot_spheres,
        None,
        0.0,
        None,
        0.0,
        GRIPPER_SPHERES,
    )
    assert bid_far.feasible
    assert load.ratio(robot, bid.q) < load.ratio(robot, bid_far.q)
    print(
        f"loaded effort {load.ratio(robot, bid.q):.2f} (from {far} m: {load.ratio(robot, bid_far.q):.2f})"
    )
    assert load.ratio(robot, bid.q) <= most
    # The base faces the face it will grasp.
    assert abs(math.remainder(float(bid.q[2]), 2 * math.pi)) < 0.1


def _wall_west_of(x_wall: float) -> StaticField:
    """A 4 x 4 m map round the origin, occupied west of ``x_wall``."""
    res = 0.02
    n = round(4.0 / res)
    cells = np.full((n, n), Cell.FREE, dtype=np.int8)
    x = -2.0 + (np.arange(n) + 0.5) * res
    cells[:, x < x_wall] = Cell.OCCUPIED
    field = StaticField.from_site_map(SiteMap(cells, res, (-2.0, -2.0, 0.0)))
    assert field is not None
    return field


def _west_face_by_a_wall(robot, x_wall: float):  # type: ignore[no-untyped-def]
    """The bid's arguments for the -x face of a 0.5 x 0.35 x 0.25 box at the origin, the robot
    west of it, and the static clearance of a wall west of ``x_wall``."""
    size = np.array([0.5, 0.35, 0.25])
    q_now = home_configuration(robot)
    q_now[:3] = (-0.9, 0.6, 0.0)
    clearance = site_clearance(_wall_west_of(x_wall))
    args = (robot, q_now, _pregrasp(size), robot_spheres, np.array([0.0, 0.0, 0.125]), 0.0, size)
    return clearance, args


# The wall far enough for the stance the bid takes anyway; near enough that a nearer stance is
# taken; so near that no stance along the approach keeps clear.
@pytest.mark.parametrize(("x_wall", "outcome"), [(-1.4, "same"), (-1.3, "nearer"), (-1.15, "none")])
def test_a_stance_keeps_clear_of_the_sites_obstacles(robot, x_wall, outcome):
    # The grasp on the box's -x face: the base stands west of it, its back towards the wall.
    clearance, args = _west_face_by_a_wall(robot, x_wall)
    free = evaluate_bid(*args, ignore_spheres=GRIPPER_SPHERES)
    bid = evaluate_bid(*args, ignore_spheres=GRIPPER_SPHERES, static_clearance=clearance)
    assert free.feasible
    if outcome == "none":
        assert not bid.feasible and "stance too near a static obstacle" in bid.reason
        return
    assert bid.feasible, bid.reason
    assert clearance(robot, bid.q) >= BID_STATIC_CLEARANCE_M
    back = float(bid.q[0]) - 0.345  # the base's back edge (it faces +x)
    assert back - x_wall >= BID_STATIC_CLEARANCE_M - 0.03
    if outcome == "same":
        np.testing.assert_allclose(bid.q, free.q)
    else:
        assert clearance(robot, free.q) < BID_STATIC_CLEARANCE_M and bid.q[0] > free.q[0] + 0.01


@pytest.mark.parametrize("box_yaw", [-0.885, 0.4, 2.9])
def test_every_face_of_a_box_gets_the_same_stance_whatever_the_robots_heading(robot, box_yaw):
    # The box's faces alike, the robot's heading anywhere on the circle (and counted past a
    # turn): each face's stance stands as far from its pre-grasp as any other's.
    size = np.array([0.35, 0.345, 0.176])
    T_obj = planar_pose(0.0, 0.0, box_yaw, size[2] / 2)
    grasps = [g for c in plan_grasps(size, "flat") for g in c.grasps]
    reach = []
    for heading in (-3.1, -1.6, 0.0, 1.6, 3.1, 3.1 + 2 * math.pi):
        q_now = home_configuration(robot)
        q_now[:3] = (-1.5, 1.2, heading)
        for g in grasps:
            T = T_obj @ g.T_obj_pregrasp
            bid = evaluate_bid(
                robot,
                q_now,
                T,
                robot_spheres,
                T_obj[:3, 3],
                box_yaw,
                size,
                ignore_spheres=GRIPPER_SPHERES,
            )
            assert bid.feasible, bid.reason
            reach.append(math.hypot(bid.q[0] - T[0, 3], bid.q[1] - T[1, 3]))
    assert max(reach) - min(reach) < 0.01, np.round(reach, 3)


def _press_bid(robot, press):
    size = np.array([0.5, 0.35, 0.15])
    T = _pregrasp(size)
    q_now = home_configuration(robot)
    q_now[:3] = (-1.6, 0.3, 0.2)
    return evaluate_bid(
        robot,
        q_now,
        T,
        robot_spheres,
        np.array([0.0, 0.0, 0.075]),
        0.0,
        size,
        ignore_spheres=GRIPPER_SPHERES,
        press=press,
    )


def test_a_bid_that_presses_stands_where_its_arm_can_press(robot):
    free = _press_bid(robot, None)
    assert free.feasible
    can = press_capacity_n(robot, free.q, 0.9)
    # What the nearest arm-clear stance presses: the same stance, asked for that much or less.
    same = _press_bid(robot, PressNeed(can, 0.5 * can, 0.9))
    np.testing.assert_allclose(same.q, free.q)
    # Asked for more than any stance presses, it takes the strongest one, if that presses the
    # least the grasp accepts; no stance at all if none does, with both figures in the reason.
    strongest = _press_bid(robot, PressNeed(2 * can, 0.5 * can, 0.9))
    assert strongest.feasible and press_capacity_n(robot, strongest.q, 0.9) >= can - 1e-6
    weak = _press_bid(robot, PressNeed(2 * can, 1.5 * can, 0.9))
    assert not weak.feasible and "too weak to press" in weak.reason
    assert f"{1.5 * can:.1f} N" in weak.reason


def test_the_press_capacity_is_what_the_controller_scales_a_press_to(robot):
    # A press within capacity is not scaled; one past it is scaled down to it.
    q = home_configuration(robot)
    T = robot.fk(q)
    Jl = robot.jacobian(q)[:3, 3:]
    limit = 0.9 * np.array([j.effort for j in robot.description.actuated_joints[3:]])
    can = press_capacity_n(robot, q, 0.9)
    held = held_torques(robot, q, Jl)
    tau = Jl.T @ T[:3, 2]
    assert 0.0 < can < math.inf
    assert press_scale(tau * 0.9 * can, held, limit) == pytest.approx(1.0)
    assert press_scale(tau * 2 * can, held, limit) == pytest.approx(0.5)
    assert np.all(np.abs(held + can * tau) <= limit + 1e-9)


@pytest.mark.parametrize("x_wall", [-1.45, -1.4, -1.35, -1.3])
def test_a_stance_keeps_clear_of_the_sites_obstacles_at_its_staging_pose_too(robot, x_wall):
    # The approach waits 4 cm back along the approach before moving in, the base with it: a
    # stance clear only where it grasps would leave the barrier pushing the waiting robot.
    clearance, args = _west_face_by_a_wall(robot, x_wall)
    plain = evaluate_bid(*args, ignore_spheres=GRIPPER_SPHERES, static_clearance=clearance)
    staged = evaluate_bid(
        *args, ignore_spheres=GRIPPER_SPHERES, static_clearance=clearance, staging_offset_m=0.04
    )

    def back(q: np.ndarray) -> np.ndarray:
        out = q.copy()
        out[0] -= 0.04  # the approach is along +x
        return out

    if staged.feasible:
        assert clearance(robot, staged.q) >= BID_STATIC_CLEARANCE_M
        assert clearance(robot, back(staged.q)) >= BID_STATIC_CLEARANCE_M
    if plain.feasible and clearance(robot, back(plain.q)) < BID_STATIC_CLEARANCE_M:
        # Where the plain stance's staging pose is too near, the staged bid stands nearer
        # the box or is no bid.
        assert not staged.feasible or staged.q[0] > plain.q[0] + 0.01
