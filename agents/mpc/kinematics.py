"""Vectorised whole-body kinematics over the MPC horizon.

The chain of every comanip robot is a planar base ``(x, y, yaw)`` followed (with an arm) by a fixed
mount and six revolute joints about their local z axes with fixed origins, then a fixed tool
frame. :class:`HorizonKinematics` (the model) reads those fixed transforms and the collision
geometry once from the robot description; :meth:`HorizonKinematics.compute` evaluates, for B
configurations at once (one per MPC node), the end-effector pose and Jacobian, the arm's joint
axes and origins, and the centres of the robot's collision spheres. The result is a
:class:`KinematicsData` (the data) that every cost and constraint term of the node shares,
computed once per node and iteration. The compiled barrier kernels build the sphere Jacobian rows
from it, only for the (node, sphere) entries a constraint finds near its bound.

Jacobians are in world-aligned axes, linear rows first, as
:meth:`common.robot.RobotModel.jacobian`. They are checked against Pinocchio (poses, EE
Jacobian) and finite differences (sphere Jacobians) in the tests.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.mpc import kernels
from common.description import (
    DISTAL_LENGTH_M,
    FOOTPRINT_M,
    PROXIMAL_LENGTH_M,
    Origin,
    RobotDescription,
    Shape,
)
from common.errors import InvalidInputError
from common.robot import RobotModel

Array = NDArray[np.float64]

# Height of the spheres that cover the base footprint for peers and obstacles [m].
BASE_SPHERE_Z_M = 0.06


@dataclass(frozen=True)
class SphereSet:
    """Collision spheres of a robot, each fixed in one kinematic frame.

    Attributes:
        names: one label per sphere (the link it covers).
        frame: (S,) index of the frame the sphere rides on (0 base_link, 1 arm base, 1 + i the
            child link of arm joint i, 8 the tool frame).
        centre_local: (S, 3) centre in that frame [m].
        radius_m: (S,) radii [m].
        n_joints: (S,) how many arm joints move the sphere (0 for spheres on the base).
    """

    names: tuple[str, ...]
    frame: NDArray[np.int64]
    centre_local: Array
    radius_m: Array
    n_joints: NDArray[np.int64]

    @property
    def size(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class BaseBoxes:
    """Axis-aligned boxes fixed in ``base_link`` (chassis with wheels, stand-off, lidar) that the
    arm must keep clear of: centres (P, 3) and half extents (P, 3) [m]."""

    names: tuple[str, ...]
    centre: Array
    half: Array


@dataclass(frozen=True)
class ArmChain:
    """The fixed transforms of an arm of six revolute joints about their local z axes.

    Attributes:
        mount_rot, mount_p: the arm base in base_link, (3, 3) and (3,) [m].
        joint_rot, joint_p: (6, 3, 3) and (6, 3) [m], the fixed transform from the parent frame of
            joint i to its frame before the rotation about z (joint 1's parent is the arm base).
        tool_rot, tool_p: the tool frame in the child frame of joint 6.

    Without an arm the mount and tool are identities and there are no joints.
    """

    mount_rot: Array
    mount_p: Array
    joint_rot: Array
    joint_p: Array
    tool_rot: Array
    tool_p: Array


@dataclass
class KinematicsData:
    """Kinematics of B configurations (one per node), shared by every term of a node.

    Sphere Jacobians are not stored: a constraint builds them for the few (node, sphere) entries
    near a bound from the joint axes and origins kept here. ``ee_jac`` is ``None`` when computed
    without Jacobians.
    """

    q: Array  # (B, nq)
    cos_yaw: Array  # (B,)
    sin_yaw: Array  # (B,)
    ee_p: Array  # (B, 3) world position of the end-effector frame [m]
    ee_rot: Array  # (B, 3, 3) world rotation of the end-effector frame
    ee_jac: Array | None  # (B, 6, nq) world-aligned, linear rows first
    sphere_p: Array  # (B, S, 3) world sphere centres [m]
    sphere_p_base: Array  # (B, S, 3) sphere centres in base_link [m]
    joint_z: Array | None  # (B, 6, 3) arm joint axes in base_link (None without an arm)
    joint_o: Array | None  # (B, 6, 3) arm joint origins in base_link [m]


def _shape_aabb(shape: Shape, parent: Array) -> tuple[Array, Array] | None:
    """Centre and half extents (3,) of the axis-aligned box around a box or cylinder shape,
    in the frame that ``parent`` (4, 4) maps the shape's link frame to; None for other kinds."""
    if shape.kind == "box":
        half = 0.5 * np.asarray(shape.size, dtype=float)
    elif shape.kind == "cylinder":
        half = np.array([shape.size[0], shape.size[0], shape.size[1] / 2])
    else:
        return None
    T = parent @ shape.origin.matrix()
    return T[:3, 3].copy(), np.abs(T[:3, :3]) @ half


def _shape_endpoints(shape: Shape) -> tuple[Array, Array]:
    """End points (link frame) of the axis of a capsule or cylinder."""
    M = shape.origin.matrix()
    half = 0.5 * shape.size[1]
    axis = M[:3, 2]
    return M[:3, 3] - half * axis, M[:3, 3] + half * axis


def _spheres_along(a: Array, b: Array, radius: float) -> tuple[list[Array], float]:
    """Spheres that cover a capsule of ``radius`` from a to b: spacing at most the radius, each
    sphere grown so that the capsule's cylinder stays inside the union."""
    length = float(np.linalg.norm(b - a))
    n = max(2, math.ceil(length / radius) + 1)
    spacing = length / (n - 1)
    grown = math.sqrt(radius**2 + (spacing / 2.0) ** 2)
    return [a + (b - a) * (i / (n - 1)) for i in range(n)], grown


class HorizonKinematics:
    """The kinematic model of one robot, vectorised over configurations.

    Args:
        robot: the Pinocchio-backed model (only its description and ``nq`` are read).
    """

    def __init__(self, robot: RobotModel) -> None:
        kernels.compile_kernels()  # now, not in the first control cycle
        self.robot = robot
        self.nq = robot.nq
        self.has_arm = robot.has_arm
        desc = robot.description
        self._chain: list[tuple[Array, Array]] = []  # fixed (R, p) before each arm joint
        self._arm_joint_idx: list[int] = []
        self._mount = (np.eye(3), np.zeros(3))
        self._tool = (np.eye(3), np.zeros(3))
        if self.has_arm:
            self._read_chain(desc)
        n = len(self._chain)
        self.chain = ArmChain(
            mount_rot=self._mount[0],
            mount_p=self._mount[1],
            joint_rot=np.ascontiguousarray([R for R, _ in self._chain], dtype=float).reshape(
                n, 3, 3
            ),
            joint_p=np.ascontiguousarray([p for _, p in self._chain], dtype=float).reshape(n, 3),
            tool_rot=self._tool[0],
            tool_p=self._tool[1],
        )
        self.spheres = self._build_spheres(desc)
        self.base_boxes = self._build_boxes(desc)

    # --- model construction --------------------------------------------------------------
    def _read_chain(self, desc: RobotDescription) -> None:
        by_child = {j.child: j for j in desc.joints}
        tool = desc.tool_frame or "tool_frame"
        path = []
        link = tool
        while link != "base_link":
            if link not in by_child:
                raise InvalidInputError(
                    f"frame {tool!r} of {desc.name} does not hang from base_link"
                )
            j = by_child[link]
            path.append(j)
            link = j.parent
        path.reverse()
        R_acc, p_acc = np.eye(3), np.zeros(3)
        names = self.robot.joint_names
        seen_joint = False
        for j in path:
            M = j.origin.matrix()
            # Accumulate fixed transforms until the next movable joint.
            p_acc = p_acc + R_acc @ M[:3, 3]
            R_acc = R_acc @ M[:3, :3]
            if j.kind == "fixed":
                continue
            if j.kind != "revolute" or tuple(float(a) for a in j.axis) != (0.0, 0.0, 1.0):
                raise InvalidInputError(
                    f"joint {j.name!r} is {j.kind} about {j.axis}; the horizon kinematics needs "
                    "revolute arm joints about their local z axis"
                )
            if not seen_joint:
                # The transform up to joint_1's origin splits into the mount (to arm_base_link)
                # and joint_1's own origin.
                mount_M = desc.joint("arm_mount").origin.matrix()
                self._mount = (mount_M[:3, :3].copy(), mount_M[:3, 3].copy())
                R_m, p_m = self._mount
                self._chain.append((R_m.T @ R_acc, R_m.T @ (p_acc - p_m)))
                seen_joint = True
            else:
                self._chain.append((R_acc, p_acc))
            self._arm_joint_idx.append(names.index(j.name))
            R_acc, p_acc = np.eye(3), np.zeros(3)
        self._tool = (R_acc, p_acc)
        if self._arm_joint_idx != list(range(3, 9)):
            raise InvalidInputError(
                f"arm joints sit at q indices {self._arm_joint_idx}; expected 3..8 after the base"
            )

    def _build_spheres(self, desc: RobotDescription) -> SphereSet:
        names: list[str] = []
        frames: list[int] = []
        centres: list[Array] = []
        radii: list[float] = []
        n_joints: list[int] = []

        def add(name: str, frame: int, c: ArrayLike, r: float, nj: int) -> None:
            names.append(name)
            frames.append(frame)
            centres.append(np.asarray(c, dtype=float))
            radii.append(float(r))
            n_joints.append(nj)

        # Base footprint: three spheres along x that cover the 0.69 x 0.52 m footprint.
        half_l, half_w = FOOTPRINT_M[0] / 2, FOOTPRINT_M[1] / 2
        seg = 2 * half_l / 3
        r_base = math.hypot(seg / 2, half_w)
        for i in (-1, 0, 1):
            add("base_footprint", 0, (i * seg, 0.0, BASE_SPHERE_Z_M), r_base, 0)
        lidar = desc.link("lidar_link")
        lidar_xyz = np.asarray(desc.joint("lidar_joint").origin.xyz, dtype=float)
        lid = lidar.shapes[0]
        add("lidar", 0, lidar_xyz, math.hypot(lid.size[0], lid.size[1] / 2), 0)
        if self.has_arm:
            link_frame = {"arm_base_link": 1}
            for i, j in enumerate(
                ("joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6")
            ):
                link_frame[desc.joint(j).child] = 2 + i
            for link_name, frame in link_frame.items():
                link = desc.link(link_name)
                for shape in link.shapes:
                    if shape.kind != "capsule":
                        continue
                    a, b = _shape_endpoints(shape)
                    pts, r = _spheres_along(a, b, shape.size[0])
                    for p in pts:
                        add(link_name, frame, p, r, max(0, frame - 1))
            # Gripper body and open fingers, in end_effector_link (frame 7, after joint 6).
            body = desc.link("end_effector_link").shapes[0]
            bx, by, bz = body.size
            add("gripper_body", 7, body.origin.xyz, 0.5 * math.sqrt(bx**2 + by**2 + bz**2), 6)
            z0 = 0.070
            z1 = z0 + PROXIMAL_LENGTH_M + DISTAL_LENGTH_M
            add("gripper_fingers", 7, (0.0, 0.0, 0.5 * (z0 + z1)), 0.5 * (z1 - z0) + 0.01, 6)
        return SphereSet(
            tuple(names),
            np.asarray(frames, dtype=np.int64),
            np.asarray(centres, dtype=float),
            np.asarray(radii, dtype=float),
            np.asarray(n_joints, dtype=np.int64),
        )

    def _build_boxes(self, desc: RobotDescription) -> BaseBoxes:
        """Axis-aligned boxes in base_link around the base's collision shapes: each of
        base_link's own (the chassis below the accessory plate and each wheel, so the wrist may
        pass over the low chassis between the wheels), and one around each mounted link (the
        stand-off column; the lidar with its mast)."""
        names: list[str] = []
        centres: list[Array] = []
        halves: list[Array] = []
        for shape in desc.link("base_link").shapes:
            box = _shape_aabb(shape, np.eye(4))
            if box is not None:
                names.append(shape.name or f"base_{len(names)}")
                centres.append(box[0])
                halves.append(box[1])
        for link_name, joint_name in (
            ("standoff_link", "standoff_joint"),
            ("lidar_link", "lidar_joint"),
        ):
            try:
                link = desc.link(link_name)
                origin: Origin = desc.joint(joint_name).origin
            except InvalidInputError:
                continue
            lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
            for shape in link.shapes:
                box = _shape_aabb(shape, origin.matrix())
                if box is not None:
                    lo, hi = np.minimum(lo, box[0] - box[1]), np.maximum(hi, box[0] + box[1])
            if np.all(np.isfinite(lo)):
                # One box around the link's shapes (the lidar with its mast).
                names.append(link_name)
                centres.append((lo + hi) / 2)
                halves.append((hi - lo) / 2)
        return BaseBoxes(tuple(names), np.asarray(centres), np.asarray(halves))

    # --- evaluation ----------------------------------------------------------------------
    def compute(self, q: ArrayLike, jacobians: bool = True) -> KinematicsData:
        """Kinematics of configurations ``q`` (B, nq) (or one (nq,) configuration as B = 1);
        ``jacobians`` adds the end-effector Jacobian."""
        Q = np.atleast_2d(np.asarray(q, dtype=float))
        B, nq = Q.shape
        if nq != self.nq:
            raise InvalidInputError(f"q has {nq} columns; {self.robot.name} has nq = {self.nq}")
        if self.has_arm:
            return self._compute_arm(Q, jacobians)
        c, s = np.cos(Q[:, 2]), np.sin(Q[:, 2])
        sph = self.spheres
        S = sph.size
        # No arm: every sphere rides on base_link; the EE frame is the base frame.
        p_base = np.broadcast_to(sph.centre_local, (B, S, 3)).copy()
        ee_rot = _yaw_rotations(c, s)
        ee_p = np.zeros((B, 3))
        ee_p[:, :2] = Q[:, :2]
        cb, sb = c[:, None], s[:, None]
        sphere_p = np.empty((B, S, 3))
        sphere_p[..., 0] = cb * p_base[..., 0] - sb * p_base[..., 1] + Q[:, 0, None]
        sphere_p[..., 1] = sb * p_base[..., 0] + cb * p_base[..., 1] + Q[:, 1, None]
        sphere_p[..., 2] = p_base[..., 2]
        ee_jac = None
        if jacobians:
            ee_jac = np.zeros((B, 6, nq))
            ee_jac[:, 0, 0] = 1.0
            ee_jac[:, 1, 1] = 1.0
            ee_jac[:, 5, 2] = 1.0
        return KinematicsData(
            q=Q,
            cos_yaw=c,
            sin_yaw=s,
            ee_p=ee_p,
            ee_rot=ee_rot,
            ee_jac=ee_jac,
            sphere_p=sphere_p,
            sphere_p_base=p_base,
            joint_z=None,
            joint_o=None,
        )

    def _compute_arm(self, Q: Array, jacobians: bool) -> KinematicsData:
        """:meth:`compute` with an arm: one compiled pass over the nodes
        (:func:`agents.mpc.kernels.arm_kinematics`)."""
        B, nq = Q.shape
        Q = np.ascontiguousarray(Q)
        S = self.spheres.size
        ee_p = np.empty((B, 3))
        ee_rot = np.empty((B, 3, 3))
        ee_jac = np.empty((B, 6, nq)) if jacobians else np.empty((0, 6, nq))
        sphere_p = np.empty((B, S, 3))
        sphere_p_base = np.empty((B, S, 3))
        joint_z = np.empty((B, 6, 3))
        joint_o = np.empty((B, 6, 3))
        ch = self.chain
        kernels.arm_kinematics(
            Q,
            ch.mount_rot,
            ch.mount_p,
            ch.joint_rot,
            ch.joint_p,
            ch.tool_rot,
            ch.tool_p,
            self.spheres.frame,
            self.spheres.centre_local,
            jacobians,
            ee_p,
            ee_rot,
            ee_jac,
            sphere_p,
            sphere_p_base,
            joint_z,
            joint_o,
        )
        return KinematicsData(
            q=Q,
            cos_yaw=np.cos(Q[:, 2]),
            sin_yaw=np.sin(Q[:, 2]),
            ee_p=ee_p,
            ee_rot=ee_rot,
            ee_jac=ee_jac if jacobians else None,
            sphere_p=sphere_p,
            sphere_p_base=sphere_p_base,
            joint_z=joint_z,
            joint_o=joint_o,
        )


def _yaw_rotations(c: Array, s: Array) -> Array:
    """(B, 3, 3) rotations about z from their cosines and sines (B,)."""
    R = np.zeros((c.shape[0], 3, 3))
    R[:, 0, 0] = c
    R[:, 0, 1] = -s
    R[:, 1, 0] = s
    R[:, 1, 1] = c
    R[:, 2, 2] = 1.0
    return R


_MODELS: weakref.WeakKeyDictionary[RobotModel, HorizonKinematics] = weakref.WeakKeyDictionary()


def horizon_kinematics(robot: RobotModel) -> HorizonKinematics:
    """The (shared, stateless) :class:`HorizonKinematics` of ``robot``, built on first use."""
    model = _MODELS.get(robot)
    if model is None:
        model = HorizonKinematics(robot)
        _MODELS[robot] = model
    return model


def robot_spheres(robot: RobotModel, q: ArrayLike) -> tuple[Array, Array]:
    """Collision-sphere summary of one configuration: world centres (S, 3) [m] and radii (S,) [m],
    covering the base footprint, the lidar mast and (with an arm) every arm link and the gripper.
    An agent publishes these in its plan; peers treat them as moving obstacles."""
    model = horizon_kinematics(robot)
    qa = robot.check_q(q)
    data = model.compute(qa, jacobians=False)
    return data.sphere_p[0].copy(), model.spheres.radius_m.copy()
