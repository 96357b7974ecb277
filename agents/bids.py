"""Bids for candidate grasps (pure): is a pose reachable by whole-body IK within limits, clear
of the object and (with the site's map) of the site's static obstacles, and how long would it
take to get there?

The time estimate is what a coordinator needs to compare robots: base travel at a fraction of
the velocity limit (with the acceleration ramps), the base turn, and the arm's largest joint
motion at its joint speed, whichever is longest (base and arm move together).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.control import press_capacity_n
from agents.mpc.constraints import footprint_points
from agents.mpc.kinematics import horizon_kinematics, robot_spheres
from agents.mpc.obstacles import StaticField
from agents.mpc.settings import MpcSettings
from agents.posture import BaseClearance
from common.footprint import FOOTPRINT_HALF_M
from common.ik import BaseNearPoint, JointCentering, WeightedSum, solve_ik
from common.messages import BidReply, BidRequest
from common.robot import RobotModel
from common.se3 import pose_from_xyzquat, wrap_angle

Array = NDArray[np.float64]
# A robot's collision spheres at q: centres (S, 3) and radii (S,) [m].
SpheresFn = Callable[[RobotModel, Array], tuple[Array, Array]]
# The last spheres of robot_spheres cover the gripper, which must touch the object.
GRIPPER_SPHERES = 3

# Base centre behind a (pre-)grasp pose along its approach [m], tried nearest first: the arm
# (mounted 0.16 m forward) reaches the pose low in front of the chassis, and the base's
# collision spheres stay off the object. The nearer the base, the less the shoulder holds of the
# arm's own weight and the load (a low face centre reached from 0.66 m leaves the Gen3 Lite's
# shoulder ~90 % of its 14 N m; from 0.54 m, ~70 %), but the wrist then comes down over the
# chassis' front edge: the nearest stance whose arm stays BID_SELF_CLEARANCE_M off the base wins.
BASE_STANDOFFS_M = (0.45, 0.475, 0.50, 0.525, 0.55, 0.575, 0.60, 0.625, 0.65, 0.70)
BID_SELF_CLEARANCE_M = 0.01
# A stance keeps this from the site's static obstacles (the base's outline and the arm's
# spheres, on the site map's distance field) [m]: past the MPC's static margin and the reach
# of its barrier beyond it, and 1 cm more, so that the barrier's push does not hold the robot
# off the stance it bid with (at a stance within its reach the robot settles centimetres short).
_MPC = MpcSettings()
BID_STATIC_CLEARANCE_M = _MPC.obstacle_margin_m + _MPC.collision_barrier.activation + 0.01
# The static clearance of a configuration q [m]: its least distance to the site's obstacles.
StaticClearanceFn = Callable[[RobotModel, Array], float]


@dataclass(frozen=True)
class PressNeed:
    """The push [N] a grasp asks along the tool's z at its pose, the least it accepts, and the
    share of each joint's effort limit the arm may press with (``contact_effort_fraction``)."""

    force_n: float
    min_force_n: float
    effort_fraction: float


@dataclass(frozen=True)
class Bid:
    feasible: bool
    eta_s: float
    q: Array
    reason: str


def travel_time_s(distance: float, v_max: float, a_max: float) -> float:
    """Time to cover ``distance`` from rest to rest with a trapezoidal speed profile."""
    d = abs(distance)
    if d < 1e-9:
        return 0.0
    d_ramp = v_max * v_max / a_max
    if d <= d_ramp:
        return 2.0 * math.sqrt(d / a_max)
    return 2.0 * v_max / a_max + (d - d_ramp) / v_max


def estimate_time_s(
    robot: RobotModel, q_from: Array, q_to: Array, speed_fraction: float = 0.6
) -> float:
    """Estimated time from ``q_from`` to ``q_to`` [s] (speed_fraction of the limits)."""
    base = robot.base
    dist = float(np.linalg.norm(q_to[:2] - q_from[:2]))
    t_lin = travel_time_s(dist, base.max_linear_m_s * speed_fraction, base.max_linear_accel_m_s2)
    t_yaw = travel_time_s(
        wrap_angle(float(q_to[2] - q_from[2])),
        base.max_yaw_rate_rad_s * speed_fraction,
        base.max_yaw_accel_rad_s2,
    )
    t_arm = 0.0
    if robot.nq > 3:
        dq = np.abs(q_to[3:] - q_from[3:])
        t_arm = float(np.max(dq / (robot.limits.velocity[3:] * speed_fraction)))
    if base.kind == "differential" and dist > 0.05:
        heading = math.atan2(q_to[1] - q_from[1], q_to[0] - q_from[0])
        t_yaw += travel_time_s(
            wrap_angle(heading - float(q_from[2])),
            base.max_yaw_rate_rad_s * speed_fraction,
            base.max_yaw_accel_rad_s2,
        )
    # Base and arm move together, but not fully in parallel (the arm settles as the base
    # arrives): the longer of the two plus half the shorter.
    t_base = max(t_lin + 0.3 * t_yaw, t_yaw)
    return max(t_base, t_arm) + 0.5 * min(t_base, t_arm)


def box_distance(points: Array, centre: Array, yaw: float, size: Array) -> Array:
    """Signed distance [m] from points (N, 3) to a yaw-rotated box (negative inside)."""
    c, s = math.cos(yaw), math.sin(yaw)
    d = points - centre
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    q = np.abs(local) - np.asarray(size) / 2
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(np.max(q, axis=1), 0.0)
    return outside + inside


def evaluate_bid(
    robot: RobotModel,
    q_now: Array,
    target: Array,
    spheres_fn: SpheresFn,
    object_centre: Array | None = None,
    object_yaw: float = 0.0,
    object_size: Array | None = None,
    clearance_m: float = 0.0,
    ignore_spheres: int = 0,
    static_clearance: StaticClearanceFn | None = None,
    press: PressNeed | None = None,
    staging_offset_m: float = 0.0,
) -> Bid:
    """Bid on one grasp pose (4, 4) in the world frame.

    ``spheres_fn(robot, q) -> (centres (S, 3), radii (S,))`` gives the robot's collision spheres;
    the last ``ignore_spheres`` of them (the gripper, which must touch the object) are not checked
    against the object. ``static_clearance(robot, q)``: the configuration's distance to the
    site's static obstacles; a stance nearer than ``BID_STATIC_CLEARANCE_M`` is not taken.
    ``press``: the push the grasp asks along the tool's z; the nearest stance that presses it
    wins, else the one that presses most, and none that cannot press its least is a bid.
    ``staging_offset_m``: the approach stops this far back along the approach, the base with
    it; the stance keeps its static clearance there too.
    """
    if not robot.has_arm:
        return Bid(False, -1.0, q_now.copy(), "robot has no arm")
    approach = target[:3, 2].copy()
    approach[2] = 0.0
    n = float(np.linalg.norm(approach))
    if n <= 1e-6:
        # A vertical approach: no stance to choose, the base starts where it is.
        base_cost = BaseNearPoint((float(q_now[0]), float(q_now[1])))
        return _bid_at(
            robot,
            q_now,
            target,
            q_now.copy(),
            base_cost,
            spheres_fn,
            object_centre,
            object_yaw,
            object_size,
            clearance_m,
            ignore_spheres,
            static_clearance,
        )
    approach /= n
    yaw = math.atan2(approach[1], approach[0])
    if static_clearance is not None and staging_offset_m > 0.0:
        static_clearance = _with_staging(static_clearance, staging_offset_m * approach[:2])
    fallback: Bid | None = None
    best_clearance = -math.inf
    strongest: tuple[float, Bid] | None = None  # the arm-clear stance that presses most
    for standoff in BASE_STANDOFFS_M:
        # Put the base behind the grasp along the approach (tool z), facing it; the arm does the rest.
        bx, by = target[0, 3] - standoff * approach[0], target[1, 3] - standoff * approach[1]
        base_cost = BaseNearPoint((float(bx), float(by)), yaw, yaw_weight=1.0)
        q_start = q_now.copy()
        q_start[:3] = (bx, by, q_now[2] + wrap_angle(yaw - float(q_now[2])))
        bid = _bid_at(
            robot,
            q_now,
            target,
            q_start,
            base_cost,
            spheres_fn,
            object_centre,
            object_yaw,
            object_size,
            clearance_m,
            ignore_spheres,
            static_clearance,
        )
        if not bid.feasible:
            fallback = fallback or bid
            continue
        own = float(np.min(base_clearance(robot, bid.q)))
        if own >= BID_SELF_CLEARANCE_M:
            if press is None:
                return bid
            cap = press_capacity_n(robot, bid.q, press.effort_fraction)
            if cap >= press.force_n:
                return bid
            if strongest is None or cap > strongest[0]:
                strongest = (cap, bid)
            continue
        if own > best_clearance:
            best_clearance, fallback = own, bid
    if strongest is not None:
        fallback = strongest[1]
    assert fallback is not None
    if press is None or not fallback.feasible:
        return fallback
    cap = (
        strongest[0]
        if strongest is not None
        else press_capacity_n(robot, fallback.q, press.effort_fraction)
    )
    if cap < press.min_force_n:
        return Bid(
            False,
            -1.0,
            fallback.q,
            f"too weak to press: at most {cap:.1f} N along the tool at any stance, "
            f"the grasp needs {press.min_force_n:.1f} N",
        )
    return fallback


def _with_staging(clearance: StaticClearanceFn, back: Array) -> StaticClearanceFn:
    """``clearance`` of a stance and of the same stance with the base moved by ``back`` (x, y)
    [m], whichever is less: the robot waits at its staging pose before it moves in."""

    def both(robot: RobotModel, q: Array) -> float:
        staged = np.array(q, dtype=float)
        staged[:2] -= back
        return min(clearance(robot, q), clearance(robot, staged))

    return both


def base_clearance(robot: RobotModel, q: Array) -> Array:
    """Clearances [m] of the arm's spheres from the robot's own base boxes (chassis, wheels,
    column, lidar), as the MPC's self-collision term sees them (without its margin)."""
    return BaseClearance(horizon_kinematics(robot)).distances(q)


def _bid_at(
    robot: RobotModel,
    q_now: Array,
    target: Array,
    q_start: Array,
    base_cost: BaseNearPoint,
    spheres_fn: SpheresFn,
    object_centre: Array | None,
    object_yaw: float,
    object_size: Array | None,
    clearance_m: float,
    ignore_spheres: int,
    static_clearance: StaticClearanceFn | None = None,
) -> Bid:
    # The base where it is put: joint centering would pull it back and stretch the arm out.
    cost = WeightedSum(((JointCentering(), 0.2), (base_cost, 10.0)))
    res = solve_ik(robot, target, q_start, "extended_jacobian", null_cost=cost)
    if not res.converged:
        return Bid(False, -1.0, res.q, f"unreachable: IK residual {res.position_error_m:.3f} m")
    if not robot.within_limits(res.q, tol=1e-6):
        return Bid(False, -1.0, res.q, "IK solution outside joint limits")
    if object_centre is not None and object_size is not None:
        centres, radii = spheres_fn(robot, res.q)
        n = len(radii) - ignore_spheres
        d = box_distance(centres[:n], object_centre, object_yaw, object_size) - radii[:n]
        if np.any(d < clearance_m):
            return Bid(
                False, -1.0, res.q, f"collides with the object (clearance {float(np.min(d)):.3f} m)"
            )
    if static_clearance is not None:
        gap = static_clearance(robot, res.q)
        if gap < BID_STATIC_CLEARANCE_M:
            return Bid(
                False,
                -1.0,
                res.q,
                f"stance too near a static obstacle ({gap:.3f} m < {BID_STATIC_CLEARANCE_M} m)",
            )
    return Bid(True, estimate_time_s(robot, q_now, res.q), res.q, "")


def bid_for_pose(
    robot: RobotModel,
    q_now: Array,
    pose: Array,
    request: BidRequest,
    static_clearance: StaticClearanceFn | None = None,
    effort_fraction: float = 1.0,
) -> Bid:
    """The bid on one of a request's poses (x, y, z, qw, qx, qy, qz), clear of its object except
    for the gripper, and of the site's obstacles with ``static_clearance``; for a request that
    presses, at a stance whose arm presses within ``effort_fraction`` of its joints' limits."""
    try:
        target = pose_from_xyzquat(pose)
    except Exception as exc:  # a malformed pose is an infeasible bid, with the reason
        return Bid(False, -1.0, q_now, str(exc))
    return evaluate_bid(
        robot,
        q_now,
        target,
        robot_spheres,
        request.object_position,
        request.object_yaw,
        request.object_size,
        clearance_m=0.0,
        ignore_spheres=GRIPPER_SPHERES,
        static_clearance=static_clearance,
        press=PressNeed(request.press_force_n, request.press_min_force_n, effort_fraction)
        if request.press_force_n > 0.0
        else None,
        staging_offset_m=request.staging_offset_m,
    )


def bid_reply(request: BidRequest, robot_id: str, bids: list[Bid], stamp: float) -> BidReply:
    """The reply to ``request``: one bid per pose, in order."""
    return BidReply(
        request_id=request.request_id,
        robot_id=robot_id,
        feasible=np.array([b.feasible for b in bids]),
        eta_s=np.array([b.eta_s for b in bids]),
        q=np.array([b.q for b in bids]),
        reasons=[b.reason for b in bids],
        stamp=stamp,
    )


def site_clearance(site_field: StaticField) -> StaticClearanceFn:
    """The static clearance of a configuration on the site's distance field, as the MPC's
    static barrier sees it: the base's outline (points 5 cm apart, less half their spacing) and
    the arm's spheres in the plane."""
    points, point_radius = footprint_points(FOOTPRINT_HALF_M, 0.05)

    def clearance(robot: RobotModel, q: Array) -> float:
        c, s = math.cos(float(q[2])), math.sin(float(q[2]))
        outline = points @ np.array([[c, s], [-s, c]]) + np.asarray(q[:2], dtype=float)
        gap = float(np.min(site_field.distance(outline))) - point_radius
        if robot.has_arm:
            centres, radii = robot_spheres(robot, q)
            arm = horizon_kinematics(robot).spheres.frame >= 1
            arm_gap = site_field.distance(centres[arm, :2]) - radii[arm]
            gap = min(gap, float(np.min(arm_gap)))
        return gap

    return clearance
