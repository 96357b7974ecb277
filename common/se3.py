"""Small SE(3)/SO(3) helpers on plain (4, 4) and (3, 3) numpy arrays, with input checks."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import InvalidInputError

Array = NDArray[np.float64]


def check_se3(T: ArrayLike, what: str = "target", tol: float = 1e-6) -> Array:
    """Return ``T`` as a float (4, 4) array, or raise naming what is wrong with it."""
    M = np.asarray(T, dtype=float)
    if M.shape != (4, 4):
        raise InvalidInputError(f"{what} has shape {M.shape}; an SE(3) pose is a (4, 4) matrix")
    if not np.all(np.isfinite(M)):
        raise InvalidInputError(f"{what} contains NaN or inf: {M.tolist()}")
    if not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0], atol=tol):
        raise InvalidInputError(f"{what} last row is {M[3].tolist()}; it must be [0, 0, 0, 1]")
    R = M[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    det = float(np.linalg.det(R))
    if err > tol or abs(det - 1.0) > tol:
        raise InvalidInputError(
            f"{what} rotation is not in SO(3) (|R'R - I| = {err:.3g}, det = {det:.6g}); "
            "it must be orthonormal with determinant +1"
        )
    return M


def check_se3_batch(P: ArrayLike, what: str = "pose", tol: float = 1e-6) -> Array:
    """:func:`check_se3` of every pose of ``P`` (K, 4, 4) at once: ``P`` as a float array, or
    the error of the first pose that fails, named ``"<what> <k>"``."""
    M = np.asarray(P, dtype=float)
    if M.ndim != 3 or M.shape[1:] != (4, 4):
        raise InvalidInputError(f"{what}s have shape {M.shape}; SE(3) poses are (K, 4, 4)")
    finite = np.isfinite(M).all(axis=(1, 2))
    R = np.where(finite[:, None, None], M[:, :3, :3], 0.0)
    err = np.max(np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)), axis=(1, 2))
    ok = (
        finite
        & (np.max(np.abs(M[:, 3] - (0.0, 0.0, 0.0, 1.0)), axis=1) <= tol)
        & (err <= tol)
        & (np.abs(np.linalg.det(R) - 1.0) <= tol)
    )
    if not ok.all():
        k = int(np.flatnonzero(~ok)[0])
        check_se3(M[k], f"{what} {k}", tol)
    return M


def batch_log3(R: Array) -> Array:
    """(B, 3) rotation vectors of rotations (B, 3, 3), as :func:`log3` gives each."""
    R = np.asarray(R, dtype=float)
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.stack((R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]), 1)
    small = angle < 1e-6
    scale = np.where(small, 0.5, angle / (2.0 * np.sin(np.where(small, 1.0, angle))))
    out = w * scale[:, None]
    for k in np.flatnonzero(math.pi - angle < 1e-4):  # near pi: log3's own axis recovery
        out[k] = log3(R[k])
    return out


def skew(v: ArrayLike) -> Array:
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def log3(R: Array) -> Array:
    """Rotation vector (axis * angle) of R, robust near 0 and pi."""
    cos = max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))
    angle = math.acos(cos)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-6:
        return 0.5 * w
    if math.pi - angle < 1e-4:
        # Near pi: axis from the largest diagonal term of (R + I) / 2.
        B = (R + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / math.sqrt(max(B[k, k], 1e-12))
        if np.dot(axis, w) < 0:
            axis = -axis
        return axis * angle
    return w * (angle / (2.0 * math.sin(angle)))


def exp3(w: ArrayLike) -> Array:
    w = np.asarray(w, dtype=float)
    angle = float(np.linalg.norm(w))
    K = skew(w)
    if angle < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + (math.sin(angle) / angle) * K + ((1 - math.cos(angle)) / angle**2) * (K @ K)


def pose_error(T: Array, T_target: Array) -> Array:
    """6-vector (position error, rotation error), both in world axes, that a step along the
    world-aligned Jacobian reduces: ``[p_t - p, log3(R_t R')]``."""
    e = np.empty(6)
    e[:3] = T_target[:3, 3] - T[:3, 3]
    e[3:] = log3(T_target[:3, :3] @ T[:3, :3].T)
    return e


def quat_to_matrix(q_wxyz: ArrayLike) -> Array:
    q = np.asarray(q_wxyz, dtype=float)
    n = float(np.linalg.norm(q))
    if q.shape != (4,) or not np.all(np.isfinite(q)) or n < 1e-9:
        raise InvalidInputError(
            f"quaternion {q.tolist()} is not valid: give 4 finite numbers w,x,y,z"
        )
    return _unit_quats_to_matrices((q / n)[None])[0]


def _unit_quats_to_matrices(q: Array) -> Array:
    """(K, 3, 3) rotations of unit quaternions (K, 4) w, x, y, z."""
    w, x, y, z = q.T
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = (
        1 - 2 * (y * y + z * z),
        2 * (x * y - z * w),
        2 * (x * z + y * w),
    )
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = (
        2 * (x * y + z * w),
        1 - 2 * (x * x + z * z),
        2 * (y * z - x * w),
    )
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = (
        2 * (x * z - y * w),
        2 * (y * z + x * w),
        1 - 2 * (x * x + y * y),
    )
    return R


def matrix_to_quat(R: Array) -> Array:
    """Quaternion (w, x, y, z) with w >= 0."""
    t = float(np.trace(R))
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = np.array(
            [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
        )
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-12)) * 2
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def pose_from_xyzquat(values: ArrayLike) -> Array:
    """(4, 4) pose from x, y, z [m], qw, qx, qy, qz."""
    v = np.asarray(values, dtype=float)
    if v.shape != (7,):
        raise InvalidInputError(f"pose {v.tolist()} is not valid: give 7 numbers x,y,z,qw,qx,qy,qz")
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(v[3:])
    T[:3, 3] = v[:3]
    return T


def poses_from_xyzquat(values: ArrayLike) -> Array:
    """(K, 4, 4) poses from (K, 7) rows x, y, z [m], qw, qx, qy, qz (each quaternion
    normalised), as :func:`pose_from_xyzquat` row by row."""
    v = np.asarray(values, dtype=float)
    if v.ndim != 2 or v.shape[1] != 7:
        raise InvalidInputError(f"poses have shape {v.shape}; give (K, 7) rows x,y,z,qw,qx,qy,qz")
    n = np.linalg.norm(v[:, 3:], axis=1)
    bad = np.flatnonzero(~np.all(np.isfinite(v[:, 3:]), axis=1) | ~(n >= 1e-9))
    if bad.size:
        raise InvalidInputError(
            f"quaternion {v[bad[0], 3:].tolist()} (row {int(bad[0])}) is not valid: give 4 finite numbers w,x,y,z"
        )
    T = np.zeros((v.shape[0], 4, 4))
    T[:, :3, :3] = _unit_quats_to_matrices(v[:, 3:] / n[:, None])
    T[:, :3, 3] = v[:, :3]
    T[:, 3, 3] = 1.0
    return T


def pose_to_xyzquat(T: Array) -> Array:
    return np.concatenate([T[:3, 3], matrix_to_quat(T[:3, :3])])


def batch_matrix_to_quat(R: Array) -> Array:
    """(B, 4) quaternions (w, x, y, z), w >= 0, of rotations (B, 3, 3), as
    :func:`matrix_to_quat` gives each: from the largest of the four squared components (the
    well-conditioned one)."""
    R = np.asarray(R, dtype=float)
    d0, d1, d2 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    # 4 * component^2 for w, x, y, z.
    sq = np.stack((1 + d0 + d1 + d2, 1 + d0 - d1 - d2, 1 - d0 + d1 - d2, 1 - d0 - d1 + d2), 1)
    a = R[:, 2, 1] - R[:, 1, 2]  # 4 w x
    b = R[:, 0, 2] - R[:, 2, 0]  # 4 w y
    c = R[:, 1, 0] - R[:, 0, 1]  # 4 w z
    xy = R[:, 1, 0] + R[:, 0, 1]  # 4 x y
    xz = R[:, 0, 2] + R[:, 2, 0]  # 4 x z
    yz = R[:, 2, 1] + R[:, 1, 2]  # 4 y z
    # Row k: 4 * component_k times (w, x, y, z).
    rows = np.stack(
        (
            np.stack((sq[:, 0], a, b, c), 1),
            np.stack((a, sq[:, 1], xy, xz), 1),
            np.stack((b, xy, sq[:, 2], yz), 1),
            np.stack((c, xz, yz, sq[:, 3]), 1),
        ),
        1,
    )
    q = rows[np.arange(R.shape[0]), np.argmax(sq, axis=1)]
    q /= np.linalg.norm(q, axis=1)[:, None]
    return np.where(q[:, :1] < 0, -q, q)


def poses_to_xyzquat(T: Array) -> Array:
    """(K, 7) rows x, y, z, qw, qx, qy, qz of poses (K, 4, 4), as :func:`pose_to_xyzquat`."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[:, :3, 3], batch_matrix_to_quat(T[:, :3, :3])], axis=1)


def planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> Array:
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (x, y, z)
    return T


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi
