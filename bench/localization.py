"""Localization on the site map against dead reckoning, on the same drive.

Two arm robots (d1, d2) of the thesis world drive a course (circles, a sideways slalom, a turn
in place; :func:`course_twist`) for ``--seconds`` of sim time in MuJoCo with the world's sensor
noise (datasheet figures by default, ``--ideal-sensors`` for exact ones). Each robot's
:class:`~agents.localization.Localizer` takes its odometry at the joint-state rate and its lidar
sweeps at 10 Hz, exactly as the agent's :class:`~agents.estimating_driver.EstimatingDriver` feeds
it, against the site map exported from the world (``comanip map export``). The simulator's
ground truth is the reference.

Keys: ``pose_error_m_p50`` / ``_p95`` and ``yaw_error_rad_p95`` (the estimate at every joint
state, both robots), ``odometry_only_error_m_p95`` (the named peer: dead reckoning, the pose the
robot would have without localization), ``ratio_vs_odometry`` (p95 over p95),
``relative_pose_error_m_p95`` (the error of d2's position seen from d1, the quantity a carry
depends on), ``localize_cpu_ms_median`` / ``_p99`` (CPU of one update: predict, select,
register, correct, on the thread that runs it), ``matches`` / ``rejected_matches``.
Targets: 0.02 m p95, 0.01 rad p95, 0.02 m relative p95, 5 ms median.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.localization import LocalizationSettings, Localizer, MapMatcher
from common.messages import Command
from common.robot import load_robot
from common.se3 import wrap_angle
from common.site_map import load_site_map, save_site_map
from sim.site_map import world_site_map
from sim.world import SimWorld
from sim.world_config import WorldConfig, load_world

TARGET_POSE_ERROR_M_P95 = 0.02
TARGET_YAW_ERROR_RAD_P95 = 0.01
TARGET_RELATIVE_ERROR_M_P95 = 0.02
TARGET_CPU_MS_MEDIAN = 5.0
ROBOTS = ("d1", "d2")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=60.0, help="sim time of the course [s]")
    p.add_argument("--world", default="thesis", help="world name or YAML")
    p.add_argument(
        "--ideal-sensors", action="store_true", help="exact sensors (today's world without noise)"
    )


def course_twist(t: float) -> tuple[float, float, float]:
    """The course's base-frame twist (v_x, v_y, omega) at ``t`` [s], a 60 s cycle: a circle of
    1 m radius, a sideways slalom, a turn in place, then the circle the other way."""
    t = t % 60.0
    if t < 20.0:
        return (0.35, 0.0, 0.35)
    if t < 32.0:
        return (0.0, 0.3 if int((t - 20.0) // 3.0) % 2 == 0 else -0.3, 0.0)
    if t < 40.0:
        return (0.0, 0.0, 0.6)
    return (0.35, 0.0, -0.35)


@dataclass
class _Track:
    localizer: Localizer
    T_base_lidar: np.ndarray
    errors: list[float] = field(default_factory=list)
    yaw_errors: list[float] = field(default_factory=list)
    odom_errors: list[float] = field(default_factory=list)
    cpu_ms: list[float] = field(default_factory=list)
    scan_seq: int = 0


def _command(rid: str, twist: tuple[float, float, float], stamp: float) -> Command:
    return Command(robot_id=rid, stamp=stamp, base_twist=np.array(twist))


def run_course(
    config: WorldConfig, seconds: float, robots: tuple[str, ...] = ROBOTS
) -> dict[str, Any]:
    """Drive ``robots`` on the course for ``seconds`` and measure their localization."""
    world = SimWorld(config)
    with tempfile.TemporaryDirectory() as tmp:
        # The map goes through its file format, as an agent loads it.
        site_map = load_site_map(save_site_map(world_site_map(config), Path(tmp) / "map.yaml"))
    settings = LocalizationSettings()
    matcher = MapMatcher(site_map, settings)
    tracks: dict[str, _Track] = {}
    for rid in robots:
        rc = config.robot(rid)
        model = load_robot(world.description(rid).name, mount=rc.mount)
        T = model.fk(np.zeros(model.nq), "lidar_link")
        tracks[rid] = _Track(Localizer(matcher, settings), T)
    rel_errors: list[float] = []
    dt = 1.0 / config.joint_state_rate_hz
    steps = round(seconds / dt)
    for k in range(steps):
        t = world.time
        twist = course_twist(t)
        for rid in robots:
            # Each robot drives its own mirror of the course, so that the two never meet.
            sign = 1.0 if rid == robots[0] else -1.0
            world.set_command(rid, _command(rid, (twist[0], sign * twist[1], twist[2]), t))
        world.step_for(dt)
        est: dict[str, tuple[float, float, float]] = {}
        for rid, tr in tracks.items():
            js = world.joint_state(rid)
            odom = (float(js.q[0]), float(js.q[1]), float(js.q[2]))
            tr.localizer.on_odometry(js.stamp, odom)
            seq = world.scan_seq(rid)
            if seq != tr.scan_seq:
                tr.scan_seq = seq
                scan = world.scan(rid)
                c0 = time.thread_time()
                pts = np.asarray(scan.points, dtype=np.float64)
                pts = pts @ tr.T_base_lidar[:3, :3].T + tr.T_base_lidar[:3, 3]
                tr.localizer.on_scan(scan.stamp, pts)
                tr.cpu_ms.append((time.thread_time() - c0) * 1e3)
            e = tr.localizer.estimate(odom)
            truth = world.base_pose(rid)
            est[rid] = e
            if k * dt >= 1.0:  # after the first sweeps
                tr.errors.append(math.hypot(e[0] - truth[0], e[1] - truth[1]))
                tr.yaw_errors.append(abs(wrap_angle(e[2] - float(truth[2]))))
                tr.odom_errors.append(math.hypot(odom[0] - truth[0], odom[1] - truth[1]))
        if len(robots) >= 2 and k * dt >= 1.0:
            a, b = robots[0], robots[1]
            rel_est = _relative(est[a], est[b])
            rel_true = _relative(tuple(world.base_pose(a)), tuple(world.base_pose(b)))
            rel_errors.append(math.hypot(rel_est[0] - rel_true[0], rel_est[1] - rel_true[1]))
    err = np.concatenate([tr.errors for tr in tracks.values()])
    yaw = np.concatenate([tr.yaw_errors for tr in tracks.values()])
    odo = np.concatenate([tr.odom_errors for tr in tracks.values()])
    cpu = np.concatenate([tr.cpu_ms for tr in tracks.values()])
    p95 = float(np.percentile(err, 95))
    odo95 = float(np.percentile(odo, 95))
    out: dict[str, Any] = {
        "robots": list(robots),
        "course_s": seconds,
        "noise": config.robot(robots[0]).noise.model_dump(),
        "lidar_columns": config.robot(robots[0]).lidar.columns,
        "lidar_beams": config.robot(robots[0]).lidar.beams,
        "pose_error_m_p50": round(float(np.percentile(err, 50)), 4),
        "pose_error_m_p95": round(p95, 4),
        "pose_error_m_max": round(float(err.max()), 4),
        "yaw_error_rad_p95": round(float(np.percentile(yaw, 95)), 5),
        "odometry_only_error_m_p95": round(odo95, 4),
        "odometry_only_error_m_max": round(float(odo.max()), 4),
        "ratio_vs_odometry": round(p95 / odo95, 4) if odo95 > 0 else None,
        "relative_pose_error_m_p95": round(float(np.percentile(rel_errors, 95)), 4)
        if rel_errors
        else None,
        "localize_cpu_ms_median": round(float(np.median(cpu)), 3),
        "localize_cpu_ms_p99": round(float(np.percentile(cpu, 99)), 3),
        "updates": len(cpu),
        "matches": sum(tr.localizer.matches for tr in tracks.values()),
        "rejected_matches": sum(tr.localizer.rejected for tr in tracks.values()),
        "faults": [tr.localizer.fault for tr in tracks.values() if tr.localizer.fault],
        "targets": {
            "pose_error_m_p95": TARGET_POSE_ERROR_M_P95,
            "yaw_error_rad_p95": TARGET_YAW_ERROR_RAD_P95,
            "relative_pose_error_m_p95": TARGET_RELATIVE_ERROR_M_P95,
            "localize_cpu_ms_median": TARGET_CPU_MS_MEDIAN,
        },
        "method": "EKF (filterpy) over odometry, small_gicp point-to-point ICP of the sweep's "
        "wall-height points to the map's edges; ground truth from the simulator",
        "peer": "odometry_only: dead reckoning of the same drive",
    }
    return out


def _relative(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy)


def run(args: argparse.Namespace) -> dict[str, Any]:
    config = load_world(args.world)
    if args.ideal_sensors:
        config = config.with_ideal_sensors()
    return run_course(config, args.seconds)
