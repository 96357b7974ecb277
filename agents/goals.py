"""Checking a goal and turning it into what the controller tracks (pure).

A goal arrives as a :class:`common.messages.Goal`. :func:`check_goal` rejects what the robot
cannot do, with a reason (malformed, out of limits, unreachable, no arm); an accepted goal becomes
an :class:`ActiveGoal`: an end-effector reference over time and/or a base target, the gripper
command to keep sending, and the tolerance for "goal reached".

A goal with ``arrive_at`` in the future is time-parameterised: the reference moves from where
the robot is to the target along a minimum-jerk profile that ends at ``arrive_at``, so robots
told to arrive together do arrive together. A goal that corrects the target of the one in force
(same kind, same ``arrive_at``, no press) continues its profile: same start, same clock, new end.

An end-effector goal may carry its base's path (``traj_times``, ``traj_base``: the coordinator's
planned transit round the site's obstacles, timed): the base follows it, and the end effector
rides along with the base, held where it was relative to the base when the goal began, until
the path's last ``TRANSIT_BLEND_M``, over which it blends to the goal's pose
(:func:`transit_ee_poses`). So the arm does not reach for its target through an obstacle that
the base goes round.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from common.errors import ComanipError
from common.ik import solve_ik
from common.messages import Goal, GoalKind, GripperCommand
from common.robot import RobotModel
from common.se3 import (
    exp3,
    log3,
    planar_pose,
    pose_to_xyzquat,
    poses_from_xyzquat,
    wrap_angle,
)
from common.steering import differential_headings

Array = NDArray[np.float64]

GRIPPER_RANGE_RAD = (-0.09, 0.96)
GRIPPER_MAX_EFFORT = 2.0
ARENA_LIMIT_M = 100.0
MAX_SAMPLES = 2000
#: Over the last this much of an end-effector goal's base path [m] (of the base's travel in the
#: plane) the end effector goes from riding with the base to the goal's pose.
TRANSIT_BLEND_M = 0.6
#: An end-effector goal's base path must end this near its ``base_pose``, when it has one [m].
BASE_PATH_END_TOLERANCE_M = 0.05


class GoalRejectedError(ComanipError):
    """A goal the robot will not take; the message is the reason sent back."""


@dataclass
class ActiveGoal:
    goal: Goal
    kind: GoalKind
    start_t: float
    # End-effector reference: sample times (K,) and poses (K, 4, 4); constant after the last.
    ee_times: Array | None = None
    ee_poses: Array | None = None
    # Base reference: times (K,) and poses (K, 3) (x, y, yaw).
    base_times: Array | None = None
    base_poses: Array | None = None
    gripper: GripperCommand | None = None
    tolerance_m: float = 0.01
    tolerance_rad: float = 0.02
    initial_error: float = 1.0
    reached: bool = False
    reached_at: float = -1.0
    extra: dict[str, float] = field(default_factory=dict)
    # An end-effector goal along a base path: the end effector's pose in the base frame (4, 4)
    # it rides with (kept by a correction of the goal's target).
    ee_in_base: Array | None = None

    @property
    def final_ee(self) -> Array | None:
        return None if self.ee_poses is None else self.ee_poses[-1]

    @property
    def final_base(self) -> Array | None:
        return None if self.base_poses is None else self.base_poses[-1]

    @property
    def end_time(self) -> float:
        ends = [a[-1] for a in (self.ee_times, self.base_times) if a is not None]
        return max(ends) if ends else self.start_t

    def ee_at(self, t: float) -> Array | None:
        if self.ee_times is None or self.ee_poses is None:
            return None
        return interpolate_pose(self.ee_times, self.ee_poses, t)

    def base_at(self, t: float) -> Array | None:
        if self.base_times is None or self.base_poses is None:
            return None
        return interpolate_base(self.base_times, self.base_poses, t)


# A min-jerk profile's peak speed over its mean speed (at s = 1/2: 30 s^2 (1 - s)^2 = 15 / 8).
MIN_JERK_PEAK_RATIO = 1.875


def min_jerk(s: Array) -> Array:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def _segment(times: Array, t: float) -> tuple[int, float] | None:
    """(i, a): ``t`` lies a fraction ``a`` of the way from ``times[i]`` to ``times[i + 1]``;
    None outside the samples."""
    if t <= times[0] or t >= times[-1]:
        return None
    i = int(np.searchsorted(times, t) - 1)
    return i, float((t - times[i]) / (times[i + 1] - times[i]))


def interpolate_pose(times: Array, poses: Array, t: float) -> Array:
    seg = _segment(times, t)
    if seg is None:
        return poses[0] if t <= times[0] else poses[-1]
    i, a = seg
    T0, T1 = poses[i], poses[i + 1]
    out = np.eye(4)
    out[:3, 3] = (1 - a) * T0[:3, 3] + a * T1[:3, 3]
    out[:3, :3] = T0[:3, :3] @ exp3(a * log3(T0[:3, :3].T @ T1[:3, :3]))
    return out


def interpolate_base(times: Array, poses: Array, t: float) -> Array:
    seg = _segment(times, t)
    if seg is None:
        return poses[0] if t <= times[0] else poses[-1]
    i, a = seg
    p0, p1 = poses[i], poses[i + 1]
    yaw = p0[2] + a * wrap_angle(float(p1[2] - p0[2]))
    return np.array([(1 - a) * p0[0] + a * p1[0], (1 - a) * p0[1] + a * p1[1], yaw])


def _profile(t0: float, t1: float, n: int) -> tuple[Array, Array]:
    times = np.linspace(t0, t1, n)
    return times, min_jerk((times - t0) / max(t1 - t0, 1e-9))


# Two goals whose arrive_at agree within this [s] are on one schedule.
SAME_SCHEDULE_S = 1e-3


def continued_profile(goal: Goal, previous: ActiveGoal | None, now: float) -> ActiveGoal | None:
    """``previous`` if ``goal`` only moves its target: the coordinator re-sends its goals as
    the perceived box settles, and a profile restarted from where the robot is at each one
    would stand still (a min-jerk profile starts at rest) until arrive_at crushed the whole
    motion into its last second."""
    if (
        previous is None
        or previous.kind != goal.kind
        or goal.kind not in (GoalKind.EE, GoalKind.BASE)
        or goal.ee_force_n > 0.0
        or previous.goal.ee_force_n > 0.0
        or not goal.arrive_at > now + 0.1
        or abs(goal.arrive_at - previous.goal.arrive_at) > SAME_SCHEDULE_S
        or now >= previous.end_time
    ):
        return None
    times = previous.ee_times if goal.kind == GoalKind.EE else previous.base_times
    if times is None or len(times) < 2:
        return None
    if goal.kind == GoalKind.EE and (previous.base_poses is None) != (goal.base_pose.shape == (0,)):
        return None  # one tracks a base pose and the other not: a different goal
    if goal.kind == GoalKind.EE and (previous.goal.traj_base.shape[0] == 0) != (
        goal.traj_base.shape[0] == 0
    ):
        return None  # one follows a planned base path and the other goes straight
    return previous


def _straight_base_path(
    base: Array, q_now: Array, now: float, arrive_at: float, cont: ActiveGoal | None
) -> tuple[Array, Array]:
    """A timed end-effector goal with a base pose and no planned path: the base's straight line
    to that pose on the min-jerk profile (from where ``cont``, the profile it continues, began),
    as times (K,) and poses (K, 3). Its tool then goes with the base (:func:`transit_ee_poses`)
    instead of on a line of its own: from a start turned away from the stance, that line and
    the base's part ways, and the whole-body MPC swings the base round (full turns) to keep
    the tool on it."""
    if cont is not None and cont.ee_in_base is not None and cont.base_times is not None:
        assert cont.base_poses is not None
        t0, b0 = float(cont.base_times[0]), cont.base_poses[0]
    else:
        t0, b0 = now, np.asarray(q_now[:3], dtype=float)
    target = base.copy()
    target[2] = b0[2] + wrap_angle(float(target[2] - b0[2]))
    times, s = _profile(t0, arrive_at, 21)
    return times, b0[None, :] + s[:, None] * (target - b0)[None, :]


def check_goal(
    goal: Goal,
    robot: RobotModel,
    q_now: Array,
    now: float,
    ik_check: bool = True,
    previous: ActiveGoal | None = None,
) -> ActiveGoal:
    """Validate ``goal`` for ``robot`` at configuration ``q_now`` and time ``now``;
    ``previous``: the goal in force, whose profile a correction of its target continues
    (:func:`continued_profile`)."""
    kind = goal.kind
    needs_arm = kind in (GoalKind.EE, GoalKind.TRAJECTORY, GoalKind.GRIPPER)
    if needs_arm and not robot.has_arm:
        raise GoalRejectedError(f"{kind} goal rejected: {robot.name} has no arm")
    if goal.ee_force_n > 0.0 and kind not in (GoalKind.EE, GoalKind.TRAJECTORY):
        raise GoalRejectedError(
            f"ee_force_n {goal.ee_force_n} N needs an ee or trajectory goal, not {kind.value!r}"
        )
    if goal.arrive_at and goal.arrive_at < now - 0.5:
        raise GoalRejectedError(
            f"arrive_at {goal.arrive_at:.2f} s is in the past (now {now:.2f} s)"
        )
    active = ActiveGoal(
        goal, kind, now, tolerance_m=goal.tolerance_m, tolerance_rad=goal.tolerance_rad
    )
    if goal.gripper is not None:
        active.gripper = _check_gripper(goal.gripper)
    if kind == GoalKind.BASE:
        if goal.base_pose.shape != (3,):
            raise GoalRejectedError(
                f"base goal needs base_pose (x, y, yaw), got shape {goal.base_pose.shape}"
            )
        if np.any(np.abs(goal.base_pose[:2]) > ARENA_LIMIT_M):
            raise GoalRejectedError(
                f"base goal {goal.base_pose[:2].tolist()} is beyond {ARENA_LIMIT_M} m"
            )
        target = goal.base_pose.copy()
        start = q_now[:3].copy()
        target[2] = start[2] + wrap_angle(float(target[2] - start[2]))
        if (cont := continued_profile(goal, previous, now)) is not None:
            assert cont.base_times is not None and cont.base_poses is not None
            base0 = cont.base_poses[0]
            target[2] = base0[2] + wrap_angle(float(target[2] - base0[2]))
            times, s = _profile(float(cont.base_times[0]), goal.arrive_at, 21)
            active.base_times = times
            active.base_poses = base0[None, :] + s[:, None] * (target - base0)[None, :]
        elif goal.arrive_at > now + 0.1:
            times, s = _profile(now, goal.arrive_at, 21)
            active.base_times = times
            active.base_poses = start[None, :] + s[:, None] * (target - start)[None, :]
        else:
            active.base_times, active.base_poses = np.array([now]), target[None, :]
        active.base_poses = _steerable(robot, active.base_poses)
        active.initial_error = float(
            np.linalg.norm(target[:2] - start[:2]) + 0.3 * abs(target[2] - start[2])
        )
    elif kind == GoalKind.EE:
        pressing = goal.ee_force_n > 0.0
        if goal.ee_pose.shape != (7,):
            raise GoalRejectedError(
                f"ee goal needs ee_pose (x, y, z, qw, qx, qy, qz), got shape {goal.ee_pose.shape}"
            )
        T = _pose(goal.ee_pose)
        if ik_check:
            _reachable(robot, T, q_now)
        T_now = robot.fk(q_now)
        base = _optional_base(goal, q_now)
        path = _base_path(goal, q_now, now)
        cont = continued_profile(goal, previous, now)
        if path is None and base is not None and goal.arrive_at > now + 0.1 and not pressing:
            path = _straight_base_path(base, q_now, now, goal.arrive_at, cont)
        if path is not None:
            times, base_path = path
            base_path = _steerable(robot, base_path)
            if (
                base is not None
                and float(np.hypot(*(base_path[-1, :2] - base[:2]))) > BASE_PATH_END_TOLERANCE_M
            ):
                raise GoalRejectedError(
                    f"traj_base ends at {base_path[-1, :2].round(3).tolist()}, "
                    f"{float(np.hypot(*(base_path[-1, :2] - base[:2]))):.3f} m from base_pose "
                    f"{base[:2].round(3).tolist()}: it must end within "
                    f"{BASE_PATH_END_TOLERANCE_M} m of it"
                )
            M = np.asarray(
                cont.ee_in_base
                if cont is not None and cont.ee_in_base is not None
                else np.linalg.solve(_planar(q_now[:3]), T_now),
                dtype=np.float64,
            )
            active.ee_in_base = M
            active.base_times, active.base_poses = times, base_path
            active.ee_times = times
            active.ee_poses = transit_ee_poses(base_path, M, T)
        elif cont is not None:
            # A tool goal alone (a base pose on this timed profile goes straight, above).
            assert cont.ee_times is not None and cont.ee_poses is not None
            times, s = _profile(float(cont.ee_times[0]), goal.arrive_at, 21)
            T0 = cont.ee_poses[0]
            active.ee_times = times
            active.ee_poses = np.stack(
                [interpolate_pose(np.array([0.0, 1.0]), np.stack([T0, T]), float(a)) for a in s]
            )
        elif goal.arrive_at > now + 0.1:
            times, s = _profile(now, goal.arrive_at, 21)
            poses = np.stack(
                [interpolate_pose(np.array([0.0, 1.0]), np.stack([T_now, T]), float(a)) for a in s]
            )
            active.ee_times, active.ee_poses = times, poses
            if base is not None:
                active.base_times = times
                active.base_poses = q_now[None, :3] + s[:, None] * (base - q_now[:3])[None, :]
        else:
            active.ee_times, active.ee_poses = np.array([now]), T[None]
            if base is not None:
                active.base_times, active.base_poses = np.array([now]), base[None, :]
        active.initial_error = float(
            np.linalg.norm(T[:3, 3] - T_now[:3, 3])
            + 0.2 * np.linalg.norm(log3(T[:3, :3] @ T_now[:3, :3].T))
        )
    elif kind == GoalKind.TRAJECTORY:
        times, poses7 = goal.traj_times, goal.traj_poses
        if times.ndim != 1 or len(times) < 2 or poses7.shape != (len(times), 7):
            raise GoalRejectedError(
                f"trajectory needs K >= 2 times and (K, 7) poses; got {times.shape} and {poses7.shape}"
            )
        if np.any(np.diff(times) <= 0):
            raise GoalRejectedError("trajectory times must increase")
        if times[-1] < now:
            raise GoalRejectedError(
                f"trajectory ends at {times[-1]:.2f} s, before now ({now:.2f} s)"
            )
        if len(times) > MAX_SAMPLES:
            raise GoalRejectedError(f"trajectory has {len(times)} samples; at most {MAX_SAMPLES}")
        poses = _poses(poses7)
        if ik_check:
            _reachable(robot, poses[-1], q_now)
        active.ee_times, active.ee_poses = times.copy(), poses
        if goal.traj_base.shape[0]:
            if goal.traj_base.shape != (len(times), 3):
                raise GoalRejectedError(
                    f"traj_base has shape {goal.traj_base.shape}; expected ({len(times)}, 3)"
                )
            base = goal.traj_base.copy()
            base[:, 2] = (
                q_now[2]
                + np.unwrap(base[:, 2] - base[0, 2])
                + wrap_angle(float(base[0, 2] - q_now[2]))
            )
            active.base_times, active.base_poses = times.copy(), base
        T_now = robot.fk(q_now)
        active.initial_error = float(np.linalg.norm(poses[-1][:3, 3] - T_now[:3, 3]))
    elif kind == GoalKind.GRIPPER:
        if goal.gripper is None:
            raise GoalRejectedError("gripper goal needs a gripper command (position or force)")
    elif kind in (GoalKind.HOLD, GoalKind.STOP):
        pass
    else:  # pragma: no cover - Goal.kind is a GoalKind
        raise GoalRejectedError(f"unknown goal kind {kind!r}")
    active.initial_error = max(active.initial_error, 1e-6)
    return active


def _steerable(robot: RobotModel, poses: Array) -> Array:
    """``poses`` (K, 3) of a path from rest to rest as the robot's base can follow them: a
    differential base heads along its travel (:func:`common.steering.differential_headings`);
    an omnidirectional one takes them as they are. A carry's windows are not from rest to rest:
    the coordinator steers them along the whole carry."""
    return differential_headings(poses) if robot.base.kind == "differential" else poses


def _optional_base(goal: Goal, q_now: Array) -> Array | None:
    """An end-effector goal may also say where the base should be (e.g. the whole-body IK
    solution the robot bid with): the MPC then tracks both."""
    if goal.base_pose.shape == (0,):
        return None
    if goal.base_pose.shape != (3,) or np.any(np.abs(goal.base_pose[:2]) > ARENA_LIMIT_M):
        raise GoalRejectedError(
            f"base_pose {goal.base_pose.tolist()} is not valid: give x, y, yaw within {ARENA_LIMIT_M} m"
        )
    b = goal.base_pose.copy()
    b[2] = q_now[2] + wrap_angle(float(b[2] - q_now[2]))
    return b


def path_remaining_m(path: Array, xy: Array) -> float:
    """How far along the base ``path`` (K, 3) the robot at ``xy`` still has to go [m]: from its
    nearest point on the path to the path's end, plus its distance from that point. On a way
    round an obstacle this shrinks as the robot goes, where its distance to the end may not."""
    p = np.asarray(path, float)[:, :2]
    q = np.asarray(xy, float)[:2]
    if len(p) < 2:
        return float(np.linalg.norm(q - p[-1]))
    a, b = p[:-1], p[1:]
    d = b - a
    seg = np.hypot(d[:, 0], d[:, 1])
    t = np.clip(np.einsum("ij,ij->i", q - a, d) / np.maximum(seg**2, 1e-12), 0.0, 1.0)
    foot = a + t[:, None] * d
    k = int(np.argmin(np.hypot(*(foot - q).T)))
    after = float(np.sum(seg[k + 1 :]))
    return float(np.linalg.norm(q - foot[k])) + (1.0 - float(t[k])) * float(seg[k]) + after


def _base_path(goal: Goal, q_now: Array, now: float) -> tuple[Array, Array] | None:
    """An end-effector goal's base path, checked: times (K,) [s] and base poses (K, 3), the
    yaw unwrapped from the robot's; None when the goal has none."""
    times, base = goal.traj_times, goal.traj_base
    if times.size == 0 and base.shape[0] == 0:
        return None
    if times.ndim != 1 or len(times) < 2 or base.shape != (len(times), 3):
        raise GoalRejectedError(
            f"ee goal's base path needs K >= 2 traj_times (K,) and traj_base (K, 3) together; "
            f"got {times.shape} and {base.shape}"
        )
    if len(times) > MAX_SAMPLES:
        raise GoalRejectedError(f"base path has {len(times)} samples; at most {MAX_SAMPLES}")
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(base))):
        raise GoalRejectedError("base path times and poses must be finite")
    if np.any(np.diff(times) <= 0):
        raise GoalRejectedError("base path traj_times must increase")
    if times[-1] < now:
        raise GoalRejectedError(f"base path ends at {times[-1]:.2f} s, before now ({now:.2f} s)")
    out = np.flatnonzero(np.any(np.abs(base[:, :2]) > ARENA_LIMIT_M, axis=1))
    if out.size:
        raise GoalRejectedError(
            f"base path pose {base[out[0], :2].tolist()} is beyond {ARENA_LIMIT_M} m"
        )
    b = base.copy()
    b[:, 2] = q_now[2] + np.unwrap(b[:, 2] - b[0, 2]) + wrap_angle(float(b[0, 2] - q_now[2]))
    return times.copy(), b


def _planar(b: Array) -> Array:
    return planar_pose(float(b[0]), float(b[1]), float(b[2]))


def transit_ee_poses(
    base_path: Array, ee_in_base: Array, T_goal: Array, blend_m: float = TRANSIT_BLEND_M
) -> Array:
    """End-effector poses (K, 4, 4) for the base poses ``base_path`` (K, 3): the pose
    ``ee_in_base`` (4, 4) carried with the base, blended (minimum jerk in the base's travel)
    into ``T_goal`` (4, 4) over the path's last ``blend_m`` [m] of travel in the plane (the
    whole path, by sample, when it is shorter; at the last pose, ``T_goal``)."""
    steps = np.hypot(*np.diff(base_path[:, :2], axis=0).T)
    along = np.concatenate([[0.0], np.cumsum(steps)])
    total = float(along[-1])
    if total > 1e-6:
        blend = min(blend_m, total)
        w = min_jerk((along - (total - blend)) / blend)
    else:
        w = min_jerk(np.linspace(0.0, 1.0, len(base_path)))
    unit = np.array([0.0, 1.0])
    out = np.empty((len(base_path), 4, 4))
    for k, (b, a) in enumerate(zip(base_path, w, strict=True)):
        carried = _planar(b) @ ee_in_base
        out[k] = interpolate_pose(unit, np.stack([carried, T_goal]), float(a))
    return out


def _check_gripper(cmd: GripperCommand) -> GripperCommand:
    lo, hi = GRIPPER_RANGE_RAD
    if cmd.mode == "position" and not lo <= cmd.value <= hi:
        raise GoalRejectedError(f"gripper position {cmd.value} rad is out of range [{lo}, {hi}]")
    if cmd.mode == "force" and not 0.0 < cmd.value <= GRIPPER_MAX_EFFORT:
        raise GoalRejectedError(
            f"gripper force {cmd.value} N m is out of range (0, {GRIPPER_MAX_EFFORT}]"
        )
    return cmd


def _pose(p7: Array) -> Array:
    return _poses(p7[None])[0]


def _poses(p7: Array) -> Array:
    """(K, 4, 4) poses of (K, 7) rows x, y, z, qw, qx, qy, qz, each checked: a unit quaternion,
    a position inside the workspace."""
    n = np.linalg.norm(p7[:, 3:], axis=1)
    bad = np.flatnonzero(~np.isfinite(n) | (np.abs(n - 1.0) > 1e-3))
    if bad.size:
        raise GoalRejectedError(
            f"pose quaternion {p7[bad[0], 3:].tolist()} is not a unit quaternion"
        )
    out = np.flatnonzero(
        np.any(np.abs(p7[:, :2]) > ARENA_LIMIT_M, axis=1)
        | ~((p7[:, 2] >= -0.5) & (p7[:, 2] <= 3.0))
    )
    if out.size:
        raise GoalRejectedError(f"pose position {p7[out[0], :3].tolist()} is out of the workspace")
    return poses_from_xyzquat(p7)


def _reachable(robot: RobotModel, T: Array, q_now: Array) -> None:
    res = solve_ik(robot, T, q_now, "dls")
    if not res.converged:
        raise GoalRejectedError(
            f"unreachable: whole-body IK residual {res.position_error_m:.3f} m / "
            f"{res.rotation_error_rad:.3f} rad"
        )


def goal_error(active: ActiveGoal, robot: RobotModel, q: Array, t: float) -> tuple[float, float]:
    """(position error [m], rotation error [rad]) against the final target."""
    if active.final_ee is not None:
        T = robot.fk(q)
        Tg = active.final_ee
        return float(np.linalg.norm(Tg[:3, 3] - T[:3, 3])), float(
            np.linalg.norm(log3(Tg[:3, :3] @ T[:3, :3].T))
        )
    if active.final_base is not None:
        b = active.final_base
        return float(np.linalg.norm(b[:2] - q[:2])), abs(wrap_angle(float(b[2] - q[2])))
    return 0.0, 0.0


@dataclass(frozen=True)
class Tolerance:
    """When a goal counts as reached: within ``position_m`` [m] and ``rotation_rad`` [rad] of
    its target and slower than ``speed`` (in the unit of the speed it is given)."""

    position_m: float
    rotation_rad: float
    speed: float

    def met(self, position_error_m: float, rotation_error_rad: float, speed: float) -> bool:
        """The goal-reached rule, the termination state of thesis 1.3.3.3: on the target within
        tolerance, and at rest. Every "reached" in the agent and its MPC is this test."""
        return (
            position_error_m <= self.position_m
            and rotation_error_rad <= self.rotation_rad
            and speed <= self.speed
        )


def goal_reached(
    active: ActiveGoal, robot: RobotModel, q: Array, dq: Array, t: float, settle_speed: float
) -> bool:
    """Whether the robot at ``q`` moving at ``dq`` has reached ``active`` at time ``t`` [s]: its
    reference has ended, and it is settled on the final target (``settle_speed``: the largest
    joint-rate norm that counts as at rest)."""
    if t < active.end_time:
        return False
    err_m, err_rad = goal_error(active, robot, q, t)
    tolerance = Tolerance(active.tolerance_m, active.tolerance_rad, settle_speed)
    return tolerance.met(err_m, err_rad, float(np.linalg.norm(dq)))


def describe_goal(goal: Goal) -> str:
    """One line on what a goal asks for (for the debug log)."""
    return (
        f"goal {goal.goal_id} ({goal.kind.value}): ee {goal.ee_pose[:3].round(3).tolist()} "
        f"base {goal.base_pose.round(3).tolist()}; trajectory "
        f"{goal.traj_poses[:1, :3].round(3).tolist()} .. {goal.traj_poses[-1:, :3].round(3).tolist()}, "
        f"base {goal.traj_base[:1].round(3).tolist()} .. {goal.traj_base[-1:].round(3).tolist()}; "
        f"force {goal.ee_force_n:.1f} N"
    )


__all__ = [
    "ActiveGoal",
    "GoalRejectedError",
    "Tolerance",
    "check_goal",
    "continued_profile",
    "describe_goal",
    "goal_error",
    "goal_reached",
    "pose_to_xyzquat",
    "transit_ee_poses",
]
