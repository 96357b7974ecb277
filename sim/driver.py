"""The simulated drivers' arithmetic (:mod:`sim.world`), compiled.

A control tick (100 Hz, every robot) and a joint-state report (100 Hz, every robot) each do a
few dozen operations on 3- and 6-vectors. As numpy calls or Python floats, their per-call cost
was more than the physics of the whole world; here each is one call. The operations are those of
the Python they replace, in the same order, so they give the same numbers.

Frames: ``(x, y, yaw)`` is the base's planar pose in the world, a twist ``(v_x, v_y, omega)``
is in the base frame. Units: m, rad, s.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

Pose = tuple[float, float, float]

# Arm target rates of a control tick (see :func:`arm_targets`).
ARM_HOLD, ARM_VELOCITY, ARM_POSITION = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def increment(last: Pose, x: float, y: float, yaw: float) -> Pose:
    """The motion from pose ``last`` to ``(x, y, yaw)``, in the base frame at ``last``."""
    lx, ly, lyaw = last
    cl, sl = math.cos(lyaw), math.sin(lyaw)
    dx, dy = x - lx, y - ly
    return cl * dx + sl * dy, -sl * dx + cl * dy, yaw - lyaw


@numba.njit(cache=True, nogil=True)
def compose(pose: Pose, delta: Pose) -> Pose:
    """``pose`` moved by ``delta`` (in its base frame): odometry's integration step."""
    ox, oy, oyaw = pose
    co, so = math.cos(oyaw), math.sin(oyaw)
    return ox + co * delta[0] - so * delta[1], oy + so * delta[0] + co * delta[1], oyaw + delta[2]


@numba.njit(cache=True, nogil=True)
def base_tick(
    qpos: NDArray[np.float64],
    qvel: NDArray[np.float64],
    qadr: NDArray[np.int64],
    vadr: NDArray[np.int64],
    target: Pose,
    accel_step: Pose,
    twist_ref: NDArray[np.float64],
    twist_int: NDArray[np.float64],
    dt: float,
    ki_per_s: float,
    integral_limit: float,
    ctrl: NDArray[np.float64],
    act: NDArray[np.int64],
    odom: Pose,
    last_true: Pose,
    odom_noise: tuple[float, float],
    odom_z: Pose,
) -> tuple[Pose, Pose]:
    """One control tick of a base. Its velocity loops: the reference twist ``twist_ref`` ramps
    towards ``target`` by at most ``accel_step`` per axis; PI on the twist error (integral
    ``twist_int``, clamped to ``integral_limit``) gives the velocity servos' controls, written to
    ``ctrl[act]``. Its odometry: ``odom`` moved by the true motion since ``last_true``, with
    noise ``odom_z`` (standard normal draws) scaled by ``odom_noise`` (fractions of the linear
    and the yaw increment). Returns the new odometry and the true pose."""
    x, y, yaw = qpos[qadr[0]], qpos[qadr[1]], qpos[qadr[2]]
    vx, vy, wz = qvel[vadr[0]], qvel[vadr[1]], qvel[vadr[2]]
    c, s = math.cos(yaw), math.sin(yaw)
    true_twist = (c * vx + s * vy, -s * vx + c * vy, wz)
    for i in range(3):
        lim = accel_step[i]
        ref = twist_ref[i] + min(max(target[i] - twist_ref[i], -lim), lim)
        twist_ref[i] = ref
        acc = twist_int[i] + (ref - true_twist[i]) * dt
        acc = min(max(acc, -integral_limit), integral_limit)
        twist_int[i] = acc
        ctrl[act[i]] = ref + ki_per_s * acc
    delta = increment(last_true, x, y, yaw)
    if odom_noise[0] > 0 or odom_noise[1] > 0:
        lin = odom_noise[0] * math.hypot(delta[0], delta[1]) + 1e-12
        ang = odom_noise[1] * abs(delta[2]) + 1e-12
        delta = (delta[0] + lin * odom_z[0], delta[1] + lin * odom_z[1], delta[2] + ang * odom_z[2])
    return compose(odom, delta), (x, y, yaw)


@numba.njit(cache=True, nogil=True)
def arm_targets(
    mode: int,
    clamp: bool,
    cmd_arm: NDArray[np.float64],
    target: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    vmax: NDArray[np.float64],
    qpos: NDArray[np.float64],
    qadr: NDArray[np.int64],
    reach: NDArray[np.float64],
    lead_s: NDArray[np.float64],
    ff_rad: NDArray[np.float64],
    dt: float,
    ctrl: NDArray[np.float64],
    act: NDArray[np.int64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One tick of the arm's joint targets: they move at a rate (``ARM_HOLD``: none,
    ``ARM_VELOCITY``: ``cmd_arm`` [rad/s], ``ARM_POSITION``: towards ``cmd_arm`` [rad]; within
    ``vmax``) inside the joint limits and, if ``clamp``, within ``reach`` of the joints. The
    servos' controls ``ctrl[act]`` are the targets plus the rate's lead and the feed-forward
    offset ``ff_rad``. Returns the new targets and their rate."""
    n = target.shape[0]
    new = np.empty(n)
    rate = np.empty(n)
    for j in range(n):
        r = 0.0
        if mode == ARM_VELOCITY:
            r = min(max(cmd_arm[j], -vmax[j]), vmax[j])
        elif mode == ARM_POSITION:
            r = min(max((cmd_arm[j] - target[j]) / dt, -vmax[j]), vmax[j])
        x = min(max(target[j] + r * dt, lower[j]), upper[j])
        if clamp:
            q = qpos[qadr[j]]
            x = min(max(x, q - reach[j]), q + reach[j])
        new[j] = x
        rate[j] = (x - target[j]) / dt
        ctrl[act[j]] = x + lead_s[j] * rate[j] + ff_rad[j]
    return new, rate


def joint_layout(n_arm: int, omni: bool) -> tuple[slice, slice, slice, slice, slice]:
    """Where :func:`joint_arrays` puts ``q``, ``dq``, the body twist, the wheel speeds and the
    arm's joint torques in its output."""
    out, start = [], 0
    for n in (3 + n_arm, 3 + n_arm, 3 if omni else 2, 4 if omni else 2, n_arm):
        out.append(slice(start, start + n))
        start += n
    q, dq, twist, wheels, effort = out
    return q, dq, twist, wheels, effort


@numba.njit(cache=True, nogil=True)
def joint_arrays(
    qpos: NDArray[np.float64],
    qvel: NDArray[np.float64],
    qfrc_actuator: NDArray[np.float64],
    qadr_base: NDArray[np.int64],
    vadr_base: NDArray[np.int64],
    qadr_arm: NDArray[np.int64],
    vadr_arm: NDArray[np.int64],
    odom: Pose,
    last_true: Pose,
    twist_noise: Pose,
    H: NDArray[np.float64],
    omni: bool,
) -> NDArray[np.float64]:
    """The arrays of a joint-state report, one after the other as :func:`joint_layout` says:
    ``q`` (odometry pose up to now, arm joints), ``dq`` (world-frame base rates, arm joint
    rates), the measured body twist (plus ``twist_noise``), the wheel speeds ``H`` gives for it
    and the arm's joint torques. ``odom`` is the estimate at the last tick, when the base was at
    ``last_true``."""
    x, y, yaw = qpos[qadr_base[0]], qpos[qadr_base[1]], qpos[qadr_base[2]]
    vx, vy, wz = qvel[vadr_base[0]], qvel[vadr_base[1]], qvel[vadr_base[2]]
    c, s = math.cos(yaw), math.sin(yaw)
    tx = c * vx + s * vy + twist_noise[0]
    ty = -s * vx + c * vy + twist_noise[1]
    tw = wz + twist_noise[2]
    na = qadr_arm.shape[0]
    n = 3 + na
    out = np.empty(2 * n + (3 if omni else 2) + H.shape[0] + na)
    out[0], out[1], out[2] = compose(odom, increment(last_true, x, y, yaw))
    co, so = math.cos(out[2]), math.sin(out[2])
    out[n], out[n + 1], out[n + 2] = co * tx - so * ty, so * tx + co * ty, tw
    k = 2 * n
    if omni:  # H acts on (omega, v_x, v_y)
        out[k], out[k + 1], out[k + 2] = tx, ty, tw
        k += 3
        for i in range(H.shape[0]):
            out[k + i] = H[i, 0] * tw + H[i, 1] * tx + H[i, 2] * ty
    else:  # H acts on (v, omega)
        out[k], out[k + 1] = tx, tw
        k += 2
        for i in range(H.shape[0]):
            out[k + i] = H[i, 0] * tx + H[i, 1] * tw
    k += H.shape[0]
    for j in range(na):
        out[3 + j] = qpos[qadr_arm[j]]
        out[n + 3 + j] = qvel[vadr_arm[j]]
        out[k + j] = qfrc_actuator[vadr_arm[j]]
    return out


_compiled = False


def compile_kernels() -> None:
    """Compile the kernels (or load them from numba's cache) once per process, before the
    simulator's loop runs."""
    global _compiled
    if _compiled:
        return
    _compiled = True
    zero = (0.0, 0.0, 0.0)
    q, i3, i6 = np.zeros(10), np.arange(3), np.arange(3, 9)
    compose(zero, increment(zero, 0.0, 0.0, 0.0))
    base_tick(
        q,
        q,
        i3,
        i3,
        zero,
        zero,
        np.zeros(3),
        np.zeros(3),
        0.01,
        1.0,
        1.0,
        q,
        i3,
        zero,
        zero,
        (0.0, 0.0),
        zero,
    )
    arm_targets(
        ARM_HOLD,
        False,
        np.zeros(0),
        np.zeros(6),
        q[:6],
        q[:6],
        q[:6],
        q,
        i6,
        q[:6],
        q[:6],
        q[:6],
        0.01,
        q,
        i6,
    )
    for H, omni in ((np.ones((4, 3)), True), (np.ones((2, 2)), False)):
        joint_arrays(q, q, q, i3, i3, i6, i6, zero, zero, zero, H, omni)
