"""Plain numpy versions of what the MPC computes in compiled loops (:mod:`agents.mpc.kernels`),
written from the same definitions as whole-array expressions: the tests compare the kernels with
them, and check these against Pinocchio and finite differences."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from agents.mpc.constraints import ObstacleClearance, SelfCollision
from agents.mpc.costs import NodeContext
from agents.mpc.dynamics import KinematicDynamics
from agents.mpc.kinematics import HorizonKinematics, KinematicsData

Array = NDArray[np.float64]
Index = NDArray[np.int64]

# Below this distance between two sphere centres the contact normal is taken along +z.
_MIN_NORM = 1e-9


# --- dynamics (kernels.rollout_policy) --------------------------------------------------------
def step_batch(dyn: KinematicDynamics, Q: Array, U: Array, dt: float) -> Array:
    """Midpoint-yaw steps of B states (B, nx) under inputs (B, nu) over ``dt`` [s]."""
    yaw_m = Q[:, 2] + 0.5 * dt * U[:, dyn.omega_index]
    c, s = np.cos(yaw_m), np.sin(yaw_m)
    out = Q.copy()
    if dyn.kind == "omni":
        out[:, 0] += dt * (c * U[:, 0] - s * U[:, 1])
        out[:, 1] += dt * (s * U[:, 0] + c * U[:, 1])
    else:
        out[:, 0] += dt * c * U[:, 0]
        out[:, 1] += dt * s * U[:, 0]
    out[:, 2] += dt * U[:, dyn.omega_index]
    out[:, 3:] += dt * U[:, dyn.nb :]
    return out


def step(dyn: KinematicDynamics, q: Array, u: Array, dt: float) -> Array:
    """One midpoint-yaw step of a single state."""
    return step_batch(dyn, q[None], u[None], dt)[0]


# --- kinematics (kernels.arm_kinematics) ------------------------------------------------------
def _rot_z(theta: Array) -> Array:
    """(B, 3, 3) rotations about z."""
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros((theta.shape[0], 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = c, -s, s, c
    R[:, 2, 2] = 1.0
    return R


def arm_frames(kin: HorizonKinematics, theta: Array) -> tuple[Array, Array]:
    """Rotations (B, 8, 3, 3) and origins (B, 8, 3) in base_link of the arm's frames: arm base,
    the child link of each of the six joints, and the tool frame."""
    ch = kin.chain
    B = theta.shape[0]
    Rs = np.empty((B, 8, 3, 3))
    ps = np.empty((B, 8, 3))
    R = np.broadcast_to(ch.mount_rot, (B, 3, 3))
    p = np.broadcast_to(ch.mount_p, (B, 3))
    Rs[:, 0], ps[:, 0] = R, p
    for i in range(6):
        p = p + R @ ch.joint_p[i]
        R = R @ ch.joint_rot[i] @ _rot_z(theta[:, i])
        Rs[:, 1 + i], ps[:, 1 + i] = R, p
    ps[:, 7] = p + R @ ch.tool_p
    Rs[:, 7] = R @ ch.tool_rot
    return Rs, ps


def sphere_jacobian(
    kin: HorizonKinematics, data: KinematicsData, nodes: Index, spheres: Index, world: bool
) -> Array:
    """Jacobians (M, 3, nq) of the centres of ``spheres`` at ``nodes`` (M each): in world axes
    with respect to all of q, or in base_link axes (where only the arm joints move a sphere)."""
    M = nodes.shape[0]
    J = np.zeros((M, 3, kin.nq))
    if kin.has_arm and data.joint_z is not None and data.joint_o is not None:
        z = data.joint_z[nodes]  # (M, 6, 3)
        lever = data.sphere_p_base[nodes, spheres][:, None, :] - data.joint_o[nodes]
        moves = np.arange(6)[None, :] < kin.spheres.n_joints[spheres][:, None]  # (M, 6)
        Ja = np.swapaxes(np.cross(z, lever), 1, 2) * moves[:, None, :]  # (M, 3, 6)
        if world:
            c = data.cos_yaw[nodes][:, None]
            s = data.sin_yaw[nodes][:, None]
            J[:, 0, 3:9] = c * Ja[:, 0] - s * Ja[:, 1]
            J[:, 1, 3:9] = s * Ja[:, 0] + c * Ja[:, 1]
            J[:, 2, 3:9] = Ja[:, 2]
        else:
            J[:, :, 3:9] = Ja
    if world:
        r = data.sphere_p[nodes, spheres, :2] - data.q[nodes, :2]
        J[:, 0, 0] = 1.0
        J[:, 1, 1] = 1.0
        J[:, 0, 2] = -r[:, 1]
        J[:, 1, 2] = r[:, 0]
    return J


# --- collision constraints (kernels.self_collision_quadratic, sphere_clearance_quadratic) -----
def box_sdf(p: Array, centre: Array, half: Array) -> tuple[Array, Array]:
    """Signed distance (...,) from points p (..., 3) to axis-aligned boxes, and its gradient
    with respect to p (..., 3): along the nearest point outside, the nearest face's normal
    inside (split evenly on ties). Negative inside."""
    d = p - centre
    sgn = np.where(d >= 0.0, 1.0, -1.0)
    q = np.abs(d) - half
    qpos = np.maximum(q, 0.0)
    out_norm = np.sqrt(np.sum(qpos * qpos, axis=-1))
    qmax = np.max(q, axis=-1)
    outside = qmax > 0.0
    dist = np.where(outside, out_norm, qmax)
    grad_out = qpos / np.maximum(out_norm, _MIN_NORM)[..., None]
    onehot = (q == qmax[..., None]).astype(float)
    onehot /= np.sum(onehot, axis=-1, keepdims=True)
    grad = np.where(outside[..., None], grad_out, onehot) * sgn
    return dist, grad


def _unit(diff: Array) -> Array:
    """Unit vectors of vectors (..., 3) (+z where the norm vanishes)."""
    dist = np.sqrt(np.sum(diff * diff, axis=-1))
    safe = dist > _MIN_NORM
    return np.where(safe[..., None], diff / np.where(safe, dist, 1.0)[..., None], [0.0, 0.0, 1.0])


def self_collision_constraint(
    term: SelfCollision, ctx: NodeContext, jacobian: bool
) -> tuple[Array, Array | None]:
    """Every self-collision constraint value (B, P) and, if asked, its gradient (B, P, nq)."""
    h = term.constraint_values(ctx)
    if not jacobian:
        return h, None
    kin, data = term.kinematics, ctx.kin
    B = h.shape[0]
    P = data.sphere_p_base
    b, a, k = (x.ravel() for x in np.indices((B, len(term.arm), term.n_box)))
    sph = term.arm[a]
    _, g = box_sdf(P[b, sph], term.box_centre[k], term.box_half[k])
    G_box = (g[:, None, :] @ sphere_jacobian(kin, data, b, sph, world=False))[:, 0]
    b, d, p = (x.ravel() for x in np.indices((B, len(term.distal), len(term.proximal))))
    sa, sb = term.distal[d], term.proximal[p]
    n = _unit(P[b, sa] - P[b, sb])
    Jd = sphere_jacobian(kin, data, b, sa, world=False)
    Jd -= sphere_jacobian(kin, data, b, sb, world=False)
    G_pair = (n[:, None, :] @ Jd)[:, 0]
    nq = kin.nq
    return h, np.concatenate([G_box.reshape(B, -1, nq), G_pair.reshape(B, -1, nq)], axis=1)


def obstacle_constraint(
    term: ObstacleClearance, ctx: NodeContext, jacobian: bool
) -> tuple[Array, Array | None]:
    """Every obstacle clearance value (B, S * O) and, if asked, its gradient (B, S * O, nq)."""
    h = term.constraint_values(ctx)
    if not jacobian:
        return h, None
    B, nx = ctx.x.shape
    b, s, o = (x.ravel() for x in np.indices((B, term.radius.shape[0], ctx.obstacle_r.shape[0])))
    n = _unit(ctx.kin.sphere_p[b, s] - ctx.obstacle_c[b, o])
    J = sphere_jacobian(term.kinematics, ctx.kin, b, s, world=True)
    return h, (n[:, None, :] @ J)[:, 0].reshape(B, -1, nx)
