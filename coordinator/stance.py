"""Stance geometry: where each robot's base stands for the tool poses of a carry, and whether a
carry's end leaves room to the robots outside its team. Pure functions of the plan, the bids'
base poses and the robots' states."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from common.errors import InvalidInputError
from common.footprint import FOOTPRINT_HALF_M, footprint_gap_m
from common.messages import Goal, RobotState
from common.se3 import planar_pose, poses_from_xyzquat
from coordinator.carry import CarryTrajectory
from coordinator.phases import CarryPlan


class ForwardKinematics(Protocol):
    """What the coordinator needs of a robot model (:class:`common.robot.RobotModel`): its
    number of joint coordinates and the end effector's pose (4, 4) at ``q``."""

    nq: int

    def fk(self, q: ArrayLike) -> np.ndarray: ...


def _planar(T: np.ndarray) -> np.ndarray:
    """(x, y, yaw) of pose(s) ``T`` (4, 4) or (K, 4, 4)."""
    return np.stack([T[..., 0, 3], T[..., 1, 3], np.arctan2(T[..., 1, 0], T[..., 0, 0])], axis=-1)


def is_differential(state: RobotState) -> bool:
    """Whether the robot's base is differential: its twist is (v, omega), not (v_x, v_y,
    omega) (docs/wire.md)."""
    return state.base_twist.shape == (2,)


#: A stance turned for a differential carrier keeps its first arm joint this far inside its
#: limits [rad].
J1_MARGIN_RAD = 0.2


def differential_stance(
    base: Sequence[float],
    j1_rad: float,
    j1_limits: tuple[float, float],
    mount_xy: Sequence[float],
    box_start: Sequence[float],
    box_toward: Sequence[float],
) -> tuple[list[float], float]:
    """A differential carrier's stance turned to head along its carry: ``base`` (x, y, yaw),
    the bid's stance, turned about the arm's first joint axis (at ``mount_xy`` in the base
    frame) by the angle that points it, forwards or backwards, along the way its base starts
    to move when the box goes from ``box_start`` towards ``box_toward`` (x, y, yaw: its goal,
    or its pose a little way along a planned path). Turned about that axis, the arm reaches
    the same pre-grasp with its first joint turned back by as much, so the carrier need not
    turn on the spot with the box in its pads (which swings the arm against its squeeze).
    Returns the stance and the turn [rad]; the bid's stance and 0 when the first joint
    (``j1_rad`` at the bid, within ``j1_limits``) cannot take the turn either way, or the base
    barely moves."""
    bx, by, byaw = (float(v) for v in base)
    x0, y0, yaw0 = (float(v) for v in box_start)
    gx, gy, gyaw = (float(v) for v in box_toward)
    dyaw = gyaw - yaw0  # unwrapped: a path's yaw goes the way it turns
    # The base point's velocity at the move's start, rigid with the box: the box's translation
    # plus its turn about its centre (both start on the same time scaling).
    rx, ry = bx - x0, by - y0
    vx, vy = (gx - x0) - dyaw * ry, (gy - y0) + dyaw * rx
    if math.hypot(vx, vy) < 1e-3:
        return [bx, by, byaw], 0.0
    heading = math.atan2(vy, vx)
    lo, hi = j1_limits[0] + J1_MARGIN_RAD, j1_limits[1] - J1_MARGIN_RAD
    turns = [(heading - byaw + math.pi) % (2 * math.pi) - math.pi]
    turns.append(turns[0] - math.copysign(math.pi, turns[0]))  # the other way along
    for turn in sorted(turns, key=abs):
        if lo <= j1_rad - turn <= hi:
            mx, my = (float(v) for v in mount_xy[:2])
            c, s_ = math.cos(byaw), math.sin(byaw)
            ax, ay = bx + c * mx - s_ * my, by + s_ * mx + c * my  # the first joint's axis
            yaw = byaw + turn
            c, s_ = math.cos(yaw), math.sin(yaw)
            return [ax - (c * mx - s_ * my), ay - (s_ * mx + c * my), yaw], turn
    return [bx, by, byaw], 0.0


def stance_offset(
    plan: CarryPlan, base_targets: Mapping[str, Sequence[float]], rid: str
) -> np.ndarray | None:
    """The bid's base pose in its pre-grasp's frame (4, 4): T_tool times it is the stance.
    None without a bid for ``rid``."""
    if rid not in base_targets or rid not in plan.robots:
        return None
    T_pre = plan.T_world_obj @ plan.grasp_of(rid).T_obj_pregrasp
    b = base_targets[rid]
    return np.linalg.solve(T_pre, planar_pose(float(b[0]), float(b[1]), float(b[2])))


def stance(
    plan: CarryPlan, base_targets: Mapping[str, Sequence[float]], rid: str, T_tool: np.ndarray
) -> np.ndarray | None:
    """The base pose (x, y, yaw) that stands to the tool pose ``T_tool`` (4, 4) as the
    robot's bid stood to its pre-grasp: the bid chose that stance so that the arm holds
    its load with effort to spare and clear of its own base. None without a bid."""
    M = stance_offset(plan, base_targets, rid)
    if M is None:
        return None
    return _planar(T_tool @ M)


def carried_offset(
    plan: CarryPlan,
    base_targets: Mapping[str, Sequence[float]],
    base_in_obj: dict[str, np.ndarray],
    rid: str,
    state: RobotState | None,
    model: ForwardKinematics | None,
) -> np.ndarray | None:
    """While the box is carried, each base keeps its bid's stance to its end effector's
    reference (:func:`stance`), or, without one (a task restored from the store), the pose
    relative to the box it had when the carry began (kept in ``base_in_obj``, taken from
    ``state`` the first time): the base's pose in the tool's frame (4, 4)."""
    M = stance_offset(plan, base_targets, rid)
    if M is not None:
        return M
    G_inv = np.linalg.inv(plan.grasp_of(rid).T_obj_grasp)
    if rid not in base_in_obj:
        if state is None or model is None:
            return None
        T_obj = model.fk(state.q) @ G_inv
        T_base = planar_pose(float(state.q[0]), float(state.q[1]), float(state.q[2]))
        base_in_obj[rid] = np.linalg.inv(T_obj) @ T_base
    return G_inv @ base_in_obj[rid]


def carried_base(goal: Goal, M: np.ndarray) -> np.ndarray:
    """The base poses (K, 3) for a carry goal's samples, the base at ``M`` (4, 4) in the tool's
    frame (:func:`carried_offset`)."""
    return _planar(poses_from_xyzquat(goal.traj_poses) @ M)


def carried_base_path(
    carry: CarryTrajectory, T_obj_tool: np.ndarray, M: np.ndarray, samples: int = 150
) -> np.ndarray:
    """A base's whole path (N, 3) over the carry, its tool at ``T_obj_tool`` (4, 4) in the box's
    frame and the base at ``M`` (4, 4) in the tool's: what a differential base steers its
    carry's windows along (:func:`common.steering.steer_along`)."""
    taus = np.linspace(0.0, carry.duration_s, samples)
    X = T_obj_tool @ M
    return _planar(np.stack([carry.pose(float(t)) @ X for t in taus]))


def check_goal_clear(
    goal: np.ndarray,
    team: Sequence[str],
    T_obj: np.ndarray,
    size: np.ndarray,
    base_targets: Mapping[str, Sequence[float]],
    others: Mapping[str, RobotState],
    clearance_m: float,
) -> None:
    """Raise InvalidInputError for a carry that would end with its box or its robots within
    ``clearance_m`` [m] of a robot outside the team (``others``: a sensors robot parked by the
    goal): the carriers would push against it until the carry's timeout. ``goal``: the box's
    end pose (x, y, yaw); ``base_targets``: the team's bases at their pre-grasps."""
    x, y, yaw = (float(v) for v in goal)
    G = planar_pose(x, y, yaw, float(T_obj[2, 3])) @ np.linalg.inv(T_obj)
    ends: list[tuple[str, tuple[float, float, float], tuple[float, float]]] = [
        ("the box", (x, y, yaw), (float(size[0]) / 2, float(size[1]) / 2))
    ]
    for rid in team:
        bx, by, byaw = base_targets[rid]
        end = G @ planar_pose(bx, by, byaw, 0.0)
        ends.append(
            (
                rid,
                (float(end[0, 3]), float(end[1, 3]), math.atan2(end[1, 0], end[0, 0])),
                FOOTPRINT_HALF_M,
            )
        )
    for who, pose, half in ends:
        for other, st in others.items():
            gap = footprint_gap_m(pose, st.q[:3], half)
            if gap < clearance_m:
                raise InvalidInputError(
                    f"goal {[round(float(v), 3) for v in goal]} is not clear: {who} would end "
                    f"the carry at ({pose[0]:.2f}, {pose[1]:.2f}), {gap:.2f} m from {other} "
                    f"({st.variant}, {st.mode}) at ({st.q[0]:.2f}, {st.q[1]:.2f}), under the "
                    f"{clearance_m} m needed: choose a goal clear of {other} or move it away"
                )
