"""The carry: an object trajectory (lift, move, place), per-robot end-effector references
``T_obj(tau) @ T_grasp``, and the time-scaling law that holds the object back to the slowest
robot.

    >>> from coordinator.carry import CarryLimits, plan_carry, ee_reference
    >>> from coordinator.grasps import object_pose
    >>> traj = plan_carry(object_pose((0, 0, 0.15), 0.0), goal_xy_yaw=(1.0, 0.5, 0.3))
    >>> traj.duration_s > 0, traj.pose(traj.duration_s)[:3, 3].round(3).tolist()
    (True, [1.0, 0.5, 0.15])

Nominal time ``tau`` [s] runs from 0 to ``duration_s`` along the trajectory at the nominal
speeds of :class:`CarryLimits`. The coordinator advances ``tau`` with :func:`advance_tau`:
``dtau/dt`` is 1 while every robot tracks well, falls linearly to 0 as the worst tracking error
grows from ``slow_error_m`` to ``stop_error_m``, and ``tau`` never runs more than ``max_lead_s``
ahead of the slowest robot's reached reference time. So the object waits for the slowest robot
and the grasp does not stretch.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import InvalidInputError
from common.se3 import check_se3, planar_pose, poses_to_xyzquat, wrap_angle

Array = NDArray[np.float64]
SEGMENTS = ("lift", "move", "place")
#: The quintic time scaling's peak speed over its mean.
QUINTIC_PEAK_RATIO = 1.875


@dataclass(frozen=True)
class CarryLimits:
    """Nominal carry motion: lift height [m], lift/place speed [m/s], carry speed [m/s] and yaw
    rate [rad/s], shortest segment [s]."""

    lift_height_m: float = 0.10
    lift_speed_m_s: float = 0.05
    carry_speed_m_s: float = 0.15
    carry_yaw_rate_rad_s: float = 0.3
    min_segment_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("lift_speed_m_s", "carry_speed_m_s", "carry_yaw_rate_rad_s", "min_segment_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InvalidInputError(f"{name} = {v} is not valid: it must be finite and > 0")
        if not (math.isfinite(self.lift_height_m) and self.lift_height_m >= 0):
            raise InvalidInputError(
                f"lift_height_m = {self.lift_height_m} is not valid: it must be finite and >= 0"
            )


@dataclass(frozen=True)
class TimeScaling:
    """The law of :func:`advance_tau`."""

    slow_error_m: float = 0.02
    stop_error_m: float = 0.05
    max_lead_s: float = 0.5

    def __post_init__(self) -> None:
        if not 0 <= self.slow_error_m < self.stop_error_m or not self.max_lead_s >= 0:
            raise InvalidInputError(
                f"time scaling {self} is not valid: need 0 <= slow_error_m < stop_error_m and "
                "max_lead_s >= 0"
            )


def quintic(u: ArrayLike) -> Array:
    """Smooth 0 -> 1 with zero velocity and acceleration at both ends, of ``u`` clipped to
    [0, 1] (elementwise)."""
    v = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
    return np.asarray(v * v * v * (10 - 15 * v + 6 * v * v), dtype=np.float64)


def _quintic(u: float) -> float:
    return float(quintic(u))


@dataclass(frozen=True)
class CarryTrajectory:
    """Waypoints (x, y, z, yaw) of the object's centroid: start, lifted, lifted at goal, placed;
    each segment takes ``durations_s[i]`` [s] with a quintic time scaling. With a ``path``
    (K, 3) of x, y, yaw (a planned path, :mod:`coordinator.planning`), the move follows it
    instead of the straight line: the quintic runs along ``path_s`` (K,), each pose's share
    of the move's nominal time."""

    waypoints: Array  # (4, 4): rows x, y, z, yaw
    durations_s: tuple[float, float, float]
    path: Array | None = None
    path_s: Array | None = None

    @property
    def duration_s(self) -> float:
        return float(sum(self.durations_s))

    def segment(self, tau: float) -> tuple[str, float]:
        """(segment name, fraction done in it) at nominal time ``tau`` [s]."""
        t = min(max(tau, 0.0), self.duration_s)
        for name, d in zip(SEGMENTS, self.durations_s, strict=True):
            if t <= d or name == SEGMENTS[-1]:
                return name, min(1.0, t / d)
            t -= d
        raise AssertionError("unreachable")  # pragma: no cover

    def xyz_yaw(self, tau: float) -> Array:
        name, u = self.segment(tau)
        i = SEGMENTS.index(name)
        a, b = self.waypoints[i], self.waypoints[i + 1]
        s = _quintic(u)
        if name == "move" and self.path is not None and self.path_s is not None:
            return np.array(
                [
                    np.interp(s, self.path_s, self.path[:, 0]),
                    np.interp(s, self.path_s, self.path[:, 1]),
                    a[2] + s * (b[2] - a[2]),
                    np.interp(s, self.path_s, self.path[:, 2]),
                ]
            )
        out = a + s * (b - a)
        out[3] = a[3] + s * wrap_angle(float(b[3] - a[3]))
        return out

    def pose(self, tau: float) -> Array:
        """(4, 4) world pose of the object at nominal time ``tau`` [s]."""
        x, y, z, yaw = self.xyz_yaw(tau)
        return planar_pose(float(x), float(y), float(yaw), float(z))


def plan_carry(
    T_world_obj: ArrayLike,
    goal_xy_yaw: ArrayLike,
    limits: CarryLimits | None = None,
    place_z_m: float | None = None,
    carry_z_m: float | None = None,
    path_xy_yaw: ArrayLike | None = None,
) -> CarryTrajectory:
    """Lift the object to ``carry_z_m`` (default: ``lift_height_m`` above the higher of its start
    and place heights), carry it to ``goal_xy_yaw`` (x, y [m], yaw [rad]) and lower it to
    ``place_z_m`` (default: its start height). Centroid heights [m]. A carry resumed in mid-air
    passes the heights of the original plan.

    ``path_xy_yaw`` (K, 3): the object's planned path in the plane (x, y [m], yaw [rad],
    unwrapped), from about its start to the goal; the move follows it at the carry's speed and
    yaw rate limits. Where the path's ends differ from the object's start and the goal (the
    box seen a few centimetres off at the grasp), the difference fades along it."""
    lim = limits or CarryLimits()
    T = check_se3(T_world_obj, "object pose")
    g = np.asarray(goal_xy_yaw, dtype=float)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise InvalidInputError(
            f"goal {np.asarray(goal_xy_yaw).tolist()} is not valid: give x, y [m], yaw [rad]"
        )
    x0, y0, z0 = (float(v) for v in T[:3, 3])
    yaw0 = math.atan2(T[1, 0], T[0, 0])
    zp = z0 if place_z_m is None else float(place_z_m)
    z_up = max(z0, zp) + lim.lift_height_m if carry_z_m is None else float(carry_z_m)
    if z_up < zp - 1e-9:
        raise InvalidInputError(
            f"carry height {carry_z_m} m is below the place height "
            f"{zp:.3f} m; it must be at least that"
        )
    yaw_goal = yaw0 + wrap_angle(float(g[2]) - yaw0)
    wps = np.array(
        [
            [x0, y0, z0, yaw0],
            [x0, y0, z_up, yaw0],
            [g[0], g[1], z_up, yaw_goal],
            [g[0], g[1], zp, yaw_goal],
        ]
    )
    lift_d = max(lim.min_segment_s, abs(z_up - z0) / lim.lift_speed_m_s)
    place_d = max(lim.min_segment_s, (z_up - zp) / lim.lift_speed_m_s)
    if path_xy_yaw is not None:
        path, path_s, nominal_s = _fit_path(path_xy_yaw, (x0, y0, yaw0), g, lim)
        wps[2, 3] = wps[3, 3] = path[-1, 2]
        move_d = max(lim.min_segment_s, QUINTIC_PEAK_RATIO * nominal_s)
        return CarryTrajectory(wps, (lift_d * 1.875, move_d, place_d * 1.875), path, path_s)
    dist = math.hypot(g[0] - x0, g[1] - y0)
    move_d = max(
        lim.min_segment_s,
        1.875 * dist / lim.carry_speed_m_s,
        1.875 * abs(yaw_goal - yaw0) / lim.carry_yaw_rate_rad_s,
    )
    # 1.875 = peak speed of the quintic over its mean: the peak stays within the limit.
    return CarryTrajectory(wps, (lift_d * 1.875, move_d, place_d * 1.875))


def _fit_path(
    path_xy_yaw: ArrayLike, start: tuple[float, float, float], goal: Array, lim: CarryLimits
) -> tuple[Array, Array, float]:
    """:func:`fit_path`, each pose's share of the nominal time (K,) and that time [s] at the
    carry's speed and yaw rate (:func:`path_timing`)."""
    p = fit_path(path_xy_yaw, start, goal, "carry path")
    shares, nominal_s = path_timing(p, lim.carry_speed_m_s, lim.carry_yaw_rate_rad_s)
    return p, shares, nominal_s


def fit_path(
    path_xy_yaw: ArrayLike, start: ArrayLike, goal: ArrayLike, what: str = "path"
) -> Array:
    """A planned path (K, 3) of x, y [m], yaw [rad] taken up from its pose nearest to
    ``start`` and moved to begin at ``start`` and end at ``goal`` (x, y, yaw), the differences
    fading along it; the yaw unwrapped from the start's."""
    p = np.array(path_xy_yaw, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise InvalidInputError(
            f"{what} of shape {np.shape(path_xy_yaw)} is not valid: give (K >= 2, 3) "
            "finite x, y [m], yaw [rad]"
        )
    s0 = np.asarray(start, dtype=np.float64).reshape(-1)
    g = np.asarray(goal, dtype=np.float64).reshape(-1)
    # A motion resumed on the way (a restarted coordinator, a re-timed approach) takes the
    # path up where the body is nearest to it.
    k = int(np.argmin(np.hypot(p[:, 0] - s0[0], p[:, 1] - s0[1])))
    p = p[min(k, len(p) - 2) :].copy()
    p[:, 2] = np.unwrap(p[:, 2])
    p[:, 2] += 2 * math.pi * round((s0[2] - p[0, 2]) / (2 * math.pi))  # the start's turn
    d_start = np.array([s0[0] - p[0, 0], s0[1] - p[0, 1], wrap_angle(float(s0[2] - p[0, 2]))])
    end_yaw = p[-1, 2] + wrap_angle(float(g[2]) - p[-1, 2])
    d_end = np.array([g[0] - p[-1, 0], g[1] - p[-1, 1], end_yaw - p[-1, 2]])
    step = np.diff(p, axis=0)
    along = np.concatenate([[0.0], np.cumsum(np.hypot(step[:, 0], step[:, 1]))])
    f = along / along[-1] if along[-1] > 1e-9 else np.linspace(0.0, 1.0, len(p))
    p += (1.0 - f)[:, None] * d_start + f[:, None] * d_end
    return p


def path_timing(path: Array, speed_m_s: float, yaw_rate_rad_s: float) -> tuple[Array, float]:
    """Each pose's share (K,) of the nominal time along ``path`` (K, 3) and that time [s]:
    per step, the longer of its distance at ``speed_m_s`` and its turn at ``yaw_rate_rad_s``.
    A quintic time scaling along the shares over ``1.875`` times the nominal time keeps both
    limits at its peak."""
    step = np.diff(path, axis=0)
    dt = np.maximum(
        np.hypot(step[:, 0], step[:, 1]) / speed_m_s, np.abs(step[:, 2]) / yaw_rate_rad_s
    )
    t = np.concatenate([[0.0], np.cumsum(dt)])
    if t[-1] <= 1e-12:
        return np.linspace(0.0, 1.0, len(path)), 0.0
    return t / t[-1], float(t[-1])


def symmetric_goals(
    goal_xy_yaw: ArrayLike, yaw: float, period_rad: float = math.pi
) -> tuple[Array, ...]:
    """The place pose ``goal_xy_yaw`` (x, y [m], yaw [rad]) as every way a box, the same under
    a turn of ``period_rad`` (pi; pi / 2 for a square one), can be set down there: the yaws
    the goal's turns by multiples of the period give in a full turn, first the one its present
    ``yaw`` [rad] turns the least to, the others by how far it turns (yaws in [-pi, pi))."""
    g = np.asarray(goal_xy_yaw, dtype=float).reshape(-1)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise InvalidInputError(
            f"goal {np.asarray(goal_xy_yaw).tolist()} is not valid: give x, y [m], yaw [rad]"
        )
    n = round(2 * math.pi / period_rad)
    if n < 1 or abs(n * period_rad - 2 * math.pi) > 1e-9:
        raise InvalidInputError(
            f"symmetry period {period_rad} rad is not valid: use 2 pi / n (pi, pi / 2)"
        )
    yaws = [wrap_angle(float(g[2]) + k * period_rad) for k in range(n)]
    yaws.sort(key=lambda y: (abs(wrap_angle(y - yaw)), y))
    return tuple(np.array([g[0], g[1], y]) for y in yaws)


def path_duration_s(
    path_xy_yaw: ArrayLike, speed_m_s: float, yaw_rate_rad_s: float, min_s: float = 0.5
) -> float:
    """How long a quintic time scaling along ``path_xy_yaw`` (K, 3) takes at peak speed
    ``speed_m_s`` [m/s] and yaw rate ``yaw_rate_rad_s`` [rad/s], at least ``min_s`` [s]."""
    p = np.array(path_xy_yaw, dtype=np.float64)
    p[:, 2] = np.unwrap(p[:, 2])
    return max(min_s, QUINTIC_PEAK_RATIO * path_timing(p, speed_m_s, yaw_rate_rad_s)[1])


def timed_path(
    path_xy_yaw: ArrayLike,
    start: ArrayLike,
    goal: ArrayLike,
    t0: float,
    speed_m_s: float,
    yaw_rate_rad_s: float,
    end_t: float = 0.0,
    dt_s: float = 0.1,
    max_samples: int = 1000,
) -> tuple[Array, Array]:
    """A body's planned path followed in time: the path (:func:`fit_path` from ``start`` to
    ``goal``) under the carry's quintic time scaling from ``t0`` [s], at peak speed
    ``speed_m_s`` [m/s] and yaw rate ``yaw_rate_rad_s`` [rad/s], ending at ``end_t`` [s] if
    that leaves more time (0: as soon as the limits allow). Absolute times (N,), about
    ``dt_s`` [s] apart (at most ``max_samples``), and poses (N, 3) of x, y, yaw (unwrapped)."""
    if not (speed_m_s > 0 and yaw_rate_rad_s > 0 and dt_s > 0 and max_samples >= 2):
        raise InvalidInputError(
            f"speed {speed_m_s} m/s, yaw rate {yaw_rate_rad_s} rad/s, dt {dt_s} s, "
            f"{max_samples} samples are not valid: need positive limits and >= 2 samples"
        )
    p = fit_path(path_xy_yaw, start, goal)
    shares, nominal_s = path_timing(p, speed_m_s, yaw_rate_rad_s)
    t1 = max(t0 + max(0.5, QUINTIC_PEAK_RATIO * nominal_s), end_t)
    n = int(np.clip(math.ceil((t1 - t0) / dt_s) + 1, 2, max_samples))
    times: Array = np.linspace(t0, t1, n)
    s = quintic((times - t0) / (t1 - t0))
    poses = np.column_stack([np.interp(s, shares, p[:, i]) for i in range(3)])
    return times, poses


# --- references ----------------------------------------------------------------------------


def ee_reference(traj: CarryTrajectory, T_obj_grasp: ArrayLike, tau: float) -> Array:
    """(4, 4) end-effector reference ``T_obj(tau) @ T_obj_grasp``."""
    return traj.pose(tau) @ check_se3(T_obj_grasp, "grasp pose")


def ee_reference_window(
    traj: CarryTrajectory,
    grasps: Mapping[str, ArrayLike],
    tau0: float,
    t0: float,
    rate: float,
    horizon_s: float = 2.0,
    dt_s: float = 0.1,
    tau_max: float | None = None,
) -> tuple[Array, dict[str, Array]]:
    """References for ``Goal(kind="trajectory")``: absolute times (K,) from ``t0`` over
    ``horizon_s`` and, per robot, poses (K, 7) at ``tau = tau0 + rate * (t - t0)``, held at
    ``tau_max`` (default: the trajectory's end)."""
    if not (dt_s > 0 and horizon_s > 0 and 0 <= rate <= 1):
        raise InvalidInputError(
            f"window dt_s={dt_s}, horizon_s={horizon_s}, rate={rate} is not "
            "valid: need dt_s > 0, horizon_s > 0, 0 <= rate <= 1"
        )
    k = round(horizon_s / dt_s) + 1
    times: Array = t0 + dt_s * np.arange(k, dtype=np.float64)
    end = traj.duration_s if tau_max is None else min(float(tau_max), traj.duration_s)
    taus = np.minimum(tau0 + rate * (times - t0), end)
    objs = np.stack([traj.pose(float(tau)) for tau in taus])
    out: dict[str, Array] = {}
    for rid, G in grasps.items():
        Tg = check_se3(G, f"grasp pose of {rid}")
        out[rid] = poses_to_xyzquat(objs @ Tg)
    return times, out


def advance_tau(
    tau: float,
    dt_s: float,
    traj: CarryTrajectory,
    tracking_error_m: Mapping[str, float],
    reached_tau: Mapping[str, float] | None = None,
    law: TimeScaling | None = None,
) -> tuple[float, float]:
    """One step of the time-scaling law: the new nominal time and the rate ``dtau/dt`` used.
    ``tracking_error_m``: each robot's end-effector distance to its reference [m];
    ``reached_tau``: the reference time each robot has reached [s] (from its Plan's progress)."""
    lw = law or TimeScaling()
    if not dt_s >= 0:
        raise InvalidInputError(f"dt_s = {dt_s} is not valid: it must be >= 0")
    worst = max(tracking_error_m.values(), default=0.0)
    rate = (lw.stop_error_m - worst) / (lw.stop_error_m - lw.slow_error_m)
    rate = min(1.0, max(0.0, rate))
    new = tau + rate * dt_s
    if reached_tau:
        new = min(new, min(reached_tau.values()) + lw.max_lead_s)
    new = min(max(new, tau), traj.duration_s)
    return new, rate


# --- grasp geometry during the carry -------------------------------------------------------


def inter_grasp_distance(T_a: ArrayLike, T_b: ArrayLike) -> float:
    """Distance between two end-effector positions [m]."""
    return float(np.linalg.norm(np.asarray(T_a, float)[:3, 3] - np.asarray(T_b, float)[:3, 3]))


def grasp_distances(T_world_ee: Mapping[str, ArrayLike]) -> dict[str, float]:
    """Every inter-grasp distance [m], keyed ``"a|b"`` (robot ids in sorted order)."""
    return {
        f"{a}|{b}": inter_grasp_distance(T_world_ee[a], T_world_ee[b])
        for a, b in itertools.combinations(sorted(T_world_ee), 2)
    }


def grasp_stretch_m(
    T_world_ee: Mapping[str, ArrayLike],
    T_obj_grasp: Mapping[str, ArrayLike],
    baseline: Mapping[str, float] | None = None,
) -> float:
    """The largest change of any inter-grasp distance [m]: 0 for a rigid grasp, growing as the
    grasp stretches or squeezes. Against ``baseline`` (the distances measured when the grasp
    closed, :func:`grasp_distances`) if given, else against the grasp set's nominal values
    (the tool frames sit where the pads touch, before any squeeze)."""
    worst = 0.0
    for a, b in itertools.combinations(sorted(T_obj_grasp), 2):
        key = f"{a}|{b}"
        if baseline is not None and key in baseline:
            nominal = float(baseline[key])
        else:
            nominal = inter_grasp_distance(T_obj_grasp[a], T_obj_grasp[b])
        measured = inter_grasp_distance(T_world_ee[a], T_world_ee[b])
        worst = max(worst, abs(measured - nominal))
    return worst


def object_from_grasps(
    T_world_ee: Mapping[str, ArrayLike], T_obj_grasp: Mapping[str, ArrayLike]
) -> Array:
    """The object pose implied by the end effectors, ``T_ee @ inv(T_grasp)`` averaged (mean
    position, circular-mean yaw, level): the box height confirmed from contact."""
    if not T_obj_grasp:
        raise InvalidInputError("object_from_grasps needs at least one grasp")
    ps, yaws = [], []
    for rid, G in T_obj_grasp.items():
        T = check_se3(T_world_ee[rid], f"end-effector pose of {rid}") @ np.linalg.inv(
            check_se3(G, f"grasp pose of {rid}")
        )
        ps.append(T[:3, 3])
        yaws.append(math.atan2(T[1, 0], T[0, 0]))
    p = np.mean(ps, axis=0)
    yaw = math.atan2(sum(math.sin(y) for y in yaws), sum(math.cos(y) for y in yaws))
    return planar_pose(float(p[0]), float(p[1]), yaw, float(p[2]))
