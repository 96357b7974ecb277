"""The one robot description: Dingo-O (or Dingo-D) base + Kinova Gen3 Lite + 2-finger gripper.

Written once from ``shared/reference/robots.md``. Both the URDF that Pinocchio loads
(:mod:`common.urdf`) and the MJCF that the simulator loads (:mod:`common.mjcf`) are generated from
the :class:`RobotDescription` built here, so the two cannot drift apart.

Conventions: lengths in m, angles in rad, masses in kg. Joint origins are parent-to-child with URDF
``rpy`` (fixed-axis roll, pitch, yaw). Every movable joint turns or slides about its local axis.
``base_link`` lies on the floor plane under the chassis centre; the planar base is three joints
(``base_x``, ``base_y`` prismatic, ``base_yaw`` revolute) so that ``nq == 9`` for the arm robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, field_validator

from common.errors import InvalidInputError
from common.mecanum import BaseKind, WheelBase

ShapeKind = Literal["box", "cylinder", "capsule", "sphere"]
JointKind = Literal["revolute", "prismatic", "fixed"]
Variant = Literal["arm", "sensors"]

# Base joints are unbounded in position; URDF needs numbers, so they get a large range.
BASE_RANGE_M = 1.0e3
BASE_YAW_RANGE_RAD = 1.0e3


@dataclass(frozen=True)
class Origin:
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def matrix(self) -> np.ndarray:
        """The (4, 4) homogeneous transform, URDF convention ``R = Rz(y) Ry(p) Rx(r)``."""
        return pose_matrix(self.xyz, self.rpy)


@dataclass(frozen=True)
class Shape:
    """A collision primitive in its link's frame.

    ``size``: box (lx, ly, lz) full lengths; cylinder and capsule (radius, length) along the local
    z axis, the capsule's length between its two sphere centres; sphere (radius,).
    """

    kind: ShapeKind
    size: tuple[float, ...]
    origin: Origin = Origin()
    name: str = ""
    # Pads are the gripper's contact surfaces: the simulator gives them high friction.
    pad: bool = False


@dataclass(frozen=True)
class Inertial:
    mass_kg: float
    com: tuple[float, float, float]
    inertia_diag: tuple[float, float, float]


@dataclass(frozen=True)
class Link:
    name: str
    inertial: Inertial | None = None
    shapes: tuple[Shape, ...] = ()
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)


@dataclass(frozen=True)
class Mimic:
    joint: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class Joint:
    name: str
    kind: JointKind
    parent: str
    child: str
    origin: Origin = Origin()
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    velocity: float = 0.0
    effort: float = 0.0
    mimic: Mimic | None = None
    # "base", "arm" or "gripper": which part of the robot the joint belongs to.
    group: str = "arm"


@dataclass(frozen=True)
class RobotDescription:
    name: str
    variant: Variant
    base: WheelBase
    mount: Mount
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    root: str = "world"
    tool_frame: str | None = "tool_frame"
    sensor_frames: tuple[str, ...] = ()
    extra: dict[str, float] = field(default_factory=dict)

    def joint(self, name: str) -> Joint:
        for j in self.joints:
            if j.name == name:
                return j
        raise InvalidInputError(
            f"no joint {name!r} in {self.name}; joints are {[j.name for j in self.joints]}"
        )

    def link(self, name: str) -> Link:
        for link in self.links:
            if link.name == name:
                return link
        raise InvalidInputError(
            f"no link {name!r} in {self.name}; links are {[k.name for k in self.links]}"
        )

    @property
    def movable_joints(self) -> tuple[Joint, ...]:
        return tuple(j for j in self.joints if j.kind != "fixed")

    @property
    def actuated_joints(self) -> tuple[Joint, ...]:
        """Base and arm joints: the whole-body model's configuration, in order."""
        return tuple(j for j in self.movable_joints if j.group in ("base", "arm"))

    @property
    def gripper_joints(self) -> tuple[Joint, ...]:
        return tuple(j for j in self.movable_joints if j.group == "gripper")


class Mount(BaseModel):
    """Pose of the arm's base link in ``base_link`` [m, rad]. The Gen3 Lite sits on a stand-off
    platform, so this is configuration, not a constant."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    xyz: tuple[float, float, float] = (0.16, 0.0, 0.20)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @field_validator("xyz", "rpy")
    @classmethod
    def _finite(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"mount values must be finite numbers, got {v}")
        return v

    @field_validator("xyz")
    @classmethod
    def _above_chassis(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not (CHASSIS_TOP_M <= v[2] <= 1.5):
            raise ValueError(
                f"mount height {v[2]} m is not valid: the arm sits on the chassis, between "
                f"{CHASSIS_TOP_M} m (accessory plate) and 1.5 m above base_link"
            )
        if abs(v[0]) > 0.345 or abs(v[1]) > 0.26:
            raise ValueError(
                f"mount position {v[:2]} m is off the 0.69 x 0.52 m footprint of the Dingo-O"
            )
        return v


def pose_matrix(xyz: tuple[float, ...], rpy: tuple[float, ...]) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    rot = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = xyz
    return out


# --- Dingo-O chassis (robots.md) -------------------------------------------------------------
CHASSIS_TOP_M = 0.069  # accessory mount height above base_link
#: Where the lidar sits on the base (base frame [m]): behind the arm's column on an arm robot,
#: on a short mast at the centre of a sensor robot.
LIDAR_XYZ_ARM = (-0.25, 0.0, 0.30)
LIDAR_XYZ_SENSORS = (0.0, 0.0, 0.15)
CHASSIS_MASS_KG = 14.0
WHEEL_MASS_KG = 0.4
FOOTPRINT_M = (0.69, 0.52)


def on_footprints(
    points_xy: np.ndarray,
    bases: list[tuple[float, float, float]] | list[np.ndarray],
    margin_m: float,
    half_lw: tuple[float, float] = (FOOTPRINT_M[0] / 2, FOOTPRINT_M[1] / 2),
) -> np.ndarray:
    """(N,) whether each of ``points_xy`` (N, >= 2) lies on the rectangular footprint (half
    length and width ``half_lw``, grown by ``margin_m``) of a robot standing at one of ``bases``
    (x, y, yaw each)."""
    on = np.zeros(len(points_xy), dtype=bool)
    hl, hw = half_lw[0] + margin_m, half_lw[1] + margin_m
    for b in bases:
        x, y, yaw = (float(v) for v in b[:3])
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = points_xy[:, 0] - x, points_xy[:, 1] - y
        on |= (np.abs(c * dx + s * dy) <= hl) & (np.abs(-s * dx + c * dy) <= hw)
    return on


# --- Gen3 Lite joint table (robots.md): name, parent, child, xyz, rpy, limit -----------------
_Vec3 = tuple[float, float, float]
GEN3_LITE_JOINTS: tuple[tuple[str, str, str, _Vec3, _Vec3, float], ...] = (
    ("joint_1", "arm_base_link", "shoulder_link", (0, 0, 0.12825), (0, 0, 0), 2.68),
    ("joint_2", "shoulder_link", "arm_link", (0, -0.03, 0.115), (1.5708, 0, 0), 2.61),
    ("joint_3", "arm_link", "forearm_link", (0, 0.28, 0), (-3.1416, 0, 0), 2.61),
    ("joint_4", "forearm_link", "lower_wrist_link", (0, -0.14, 0.02), (1.5708, 0, 0), 2.60),
    ("joint_5", "lower_wrist_link", "upper_wrist_link", (0.0285, 0, 0.105), (0, 1.5708, 0), 2.53),
    (
        "joint_6",
        "upper_wrist_link",
        "end_effector_link",
        (-0.105, 0, 0.0285),
        (0, -1.5708, 0),
        2.60,
    ),
)
GEN3_LITE_TOOL = ((0.0, 0.0, 0.130), (0.0, 0.0, 1.5708))
GEN3_LITE_EFFORT_NM = (10.0, 14.0, 10.0, 7.0, 7.0, 7.0)
GEN3_LITE_VELOCITY_RAD_S = 0.5
GEN3_LITE_PAYLOAD_KG = 0.5
# Link masses [kg] and a collision capsule (radius, from, to) in each link's own frame.
GEN3_LITE_LINKS: dict[str, tuple[float, float, tuple[float, ...], tuple[float, ...]]] = {
    "arm_base_link": (1.146, 0.050, (0, 0, 0.02), (0, 0, 0.11)),
    "shoulder_link": (0.960, 0.045, (0, 0, 0.0), (0, -0.03, 0.10)),
    "arm_link": (1.178, 0.042, (0, 0.0, 0.0), (0, 0.28, 0)),
    "forearm_link": (0.598, 0.038, (0, 0.0, 0.0), (0, -0.14, 0.02)),
    "lower_wrist_link": (0.527, 0.035, (0, 0, 0.0), (0, 0, 0.09)),
    "upper_wrist_link": (0.581, 0.035, (0, 0, 0.0), (-0.09, 0, 0.0)),
}
GRIPPER_MASS_KG = 0.14
GRIPPER_FINGER_RANGE_RAD = (-0.09, 0.96)
GRIPPER_FINGER_SPEED_RAD_S = 0.6
#: With nothing between them the pads meet at this driven-finger angle [rad], short of the
#: joint's 0.96: the fingers here are straight links, not Kinova's curved ones.
GRIPPER_PADS_MEET_RAD = 0.27
PROXIMAL_LENGTH_M = 0.05
DISTAL_LENGTH_M = 0.045


def _capsule_between(radius: float, a: tuple[float, ...], b: tuple[float, ...], name: str) -> Shape:
    """A capsule from point a to point b (link frame), expressed with an origin and z-axis."""
    pa, pb = np.asarray(a, float), np.asarray(b, float)
    d = pb - pa
    length = float(np.linalg.norm(d))
    mid = tuple(float(x) for x in (pa + pb) / 2)
    z = d / length
    # rpy that turns local z onto d: pitch about y then yaw about z.
    yaw = math.atan2(z[1], z[0])
    pitch = math.acos(max(-1.0, min(1.0, z[2])))
    return Shape("capsule", (radius, length), Origin(mid, (0.0, pitch, yaw)), name=name)  # type: ignore[arg-type]


def _cylinder_inertia(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    ixx = mass * (3 * radius**2 + length**2) / 12
    return (ixx, ixx, mass * radius**2 / 2)


def _box_inertia(mass: float, size: tuple[float, ...]) -> tuple[float, float, float]:
    x, y, z = size
    return (mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12)


def _base_links_and_joints(
    base: WheelBase, variant: Variant, mount: Mount
) -> tuple[list[Link], list[Joint], list[str]]:
    inf_m, inf_yaw = BASE_RANGE_M, BASE_YAW_RANGE_RAD
    links = [Link("world"), Link("base_x_link"), Link("base_y_link")]
    joints = [
        Joint(
            "base_x",
            "prismatic",
            "world",
            "base_x_link",
            axis=(1, 0, 0),
            lower=-inf_m,
            upper=inf_m,
            velocity=base.max_linear_m_s,
            effort=200.0,
            group="base",
        ),
        Joint(
            "base_y",
            "prismatic",
            "base_x_link",
            "base_y_link",
            axis=(0, 1, 0),
            lower=-inf_m,
            upper=inf_m,
            velocity=base.max_linear_m_s,
            effort=200.0,
            group="base",
        ),
        Joint(
            "base_yaw",
            "revolute",
            "base_y_link",
            "base_link",
            axis=(0, 0, 1),
            lower=-inf_yaw,
            upper=inf_yaw,
            velocity=base.max_yaw_rate_rad_s,
            effort=100.0,
            group="base",
        ),
    ]
    chassis_h = CHASSIS_TOP_M - 0.025
    chassis_size = (FOOTPRINT_M[0], FOOTPRINT_M[1] - 2 * base.wheel_width_m - 0.02, chassis_h)
    shapes = [
        Shape("box", chassis_size, Origin((0, 0, 0.025 + chassis_h / 2)), name="chassis"),
    ]
    half_l, half_w = base.wheelbase_m / 2, base.track_m / 2
    wheel_xy = (
        [(half_l, half_w), (half_l, -half_w), (-half_l, -half_w), (-half_l, half_w)]
        if base.kind == "omni"
        else [(0.0, half_w), (0.0, -half_w)]
    )
    names = ["fl", "fr", "rr", "rl"] if base.kind == "omni" else ["left", "right"]
    for (wx, wy), nm in zip(wheel_xy, names, strict=True):
        shapes.append(
            Shape(
                "cylinder",
                (base.wheel_radius_m, base.wheel_width_m),
                Origin((wx, wy, base.wheel_radius_m), (math.pi / 2, 0, 0)),
                name=f"wheel_{nm}",
            )
        )
    total_mass = CHASSIS_MASS_KG + base.n_wheels * WHEEL_MASS_KG
    links.append(
        Link(
            "base_link",
            Inertial(total_mass, (0, 0, 0.05), _box_inertia(total_mass, (0.69, 0.52, 0.1))),
            tuple(shapes),
            rgba=(0.85, 0.65, 0.1, 1.0),
        )
    )
    sensor_frames: list[str] = []
    if variant == "arm":
        # Stand-off column from the accessory plate up to the arm mount, and the lidar on a
        # short mast at the rear, clear of the arm's workspace over the front.
        col_h = mount.xyz[2] - CHASSIS_TOP_M
        if col_h > 1e-3:
            links.append(
                Link(
                    "standoff_link",
                    Inertial(1.0, (0, 0, 0), _box_inertia(1.0, (0.12, 0.12, col_h))),
                    (Shape("box", (0.12, 0.12, col_h), name="standoff"),),
                    rgba=(0.3, 0.3, 0.3, 1.0),
                )
            )
            joints.append(
                Joint(
                    "standoff_joint",
                    "fixed",
                    "base_link",
                    "standoff_link",
                    Origin((mount.xyz[0], mount.xyz[1], CHASSIS_TOP_M + col_h / 2)),
                    group="base",
                )
            )
        lidar_xyz = LIDAR_XYZ_ARM
    else:
        lidar_xyz = LIDAR_XYZ_SENSORS
    mast_h = lidar_xyz[2] - CHASSIS_TOP_M - 0.035
    links.append(
        Link(
            "lidar_link",
            Inertial(0.83, (0, 0, 0), _cylinder_inertia(0.83, 0.0515, 0.072)),
            (
                Shape("cylinder", (0.0515, 0.072), name="lidar"),
                Shape("cylinder", (0.02, mast_h), Origin((0, 0, -0.036 - mast_h / 2)), name="mast"),
            ),
            rgba=(0.2, 0.2, 0.25, 1.0),
        )
    )
    joints.append(
        Joint("lidar_joint", "fixed", "base_link", "lidar_link", Origin(lidar_xyz), group="base")
    )
    sensor_frames.append("lidar_link")
    return links, joints, sensor_frames


def _arm_links_and_joints(
    mount: Mount, arm_velocity_rad_s: float
) -> tuple[list[Link], list[Joint]]:
    links: list[Link] = []
    joints: list[Joint] = [
        Joint("arm_mount", "fixed", "base_link", "arm_base_link", Origin(mount.xyz, mount.rpy))
    ]
    for name, (mass, radius, a, b) in GEN3_LITE_LINKS.items():
        cap = _capsule_between(radius, a, b, name=name)
        com = cap.origin.xyz
        links.append(
            Link(
                name,
                Inertial(mass, com, _cylinder_inertia(mass, radius, cap.size[1] + radius)),
                (cap,),
                rgba=(0.75, 0.75, 0.78, 1.0),
            )
        )
    for (name, parent, child, xyz, rpy, lim), effort in zip(
        GEN3_LITE_JOINTS, GEN3_LITE_EFFORT_NM, strict=True
    ):
        joints.append(
            Joint(
                name,
                "revolute",
                parent,
                child,
                Origin(xyz, rpy),
                lower=-lim,
                upper=lim,
                velocity=arm_velocity_rad_s,
                effort=effort,
            )
        )
    # Gripper base: fixed to end_effector_link with no offset. Its body reaches z = 0.07, where
    # the two proximal finger joints sit at y = -/+ 0.0305. The fingers close about the x axis
    # towards the tool axis; each distal link carries a friction pad at its tip, whose outer face
    # (normal +z of the tool) is what presses on a box face in a flat grasp.
    grip_body = Shape("box", (0.07, 0.09, 0.07), Origin((0, 0, 0.035)), name="gripper_body")
    links.append(
        Link(
            "end_effector_link",
            Inertial(
                GRIPPER_MASS_KG, (0, 0, 0.035), _box_inertia(GRIPPER_MASS_KG, (0.07, 0.09, 0.07))
            ),
            (grip_body,),
            rgba=(0.2, 0.2, 0.2, 1.0),
        )
    )
    finger_mass = 0.02
    lo, hi = GRIPPER_FINGER_RANGE_RAD
    for side, y, sign in (("right", -0.0305, 1.0), ("left", 0.0305, -1.0)):
        prox, dist = f"{side}_finger_prox_link", f"{side}_finger_dist_link"
        links.append(
            Link(
                prox,
                Inertial(
                    finger_mass,
                    (0, 0, PROXIMAL_LENGTH_M / 2),
                    _box_inertia(finger_mass, (0.02, 0.012, PROXIMAL_LENGTH_M)),
                ),
                (
                    Shape(
                        "box",
                        (0.022, 0.012, PROXIMAL_LENGTH_M),
                        Origin((0, 0, PROXIMAL_LENGTH_M / 2)),
                        name=f"{side}_prox",
                    ),
                ),
                rgba=(0.15, 0.15, 0.15, 1.0),
            )
        )
        pad = Shape(
            "box",
            (0.03, 0.014, 0.012),
            Origin((0, 0, DISTAL_LENGTH_M - 0.006)),
            name=f"{side}_pad",
            pad=True,
        )
        links.append(
            Link(
                dist,
                Inertial(
                    finger_mass,
                    (0, 0, DISTAL_LENGTH_M / 2),
                    _box_inertia(finger_mass, (0.02, 0.012, DISTAL_LENGTH_M)),
                ),
                (
                    Shape(
                        "box",
                        (0.02, 0.010, DISTAL_LENGTH_M - 0.012),
                        Origin((0, 0, (DISTAL_LENGTH_M - 0.012) / 2)),
                        name=f"{side}_dist",
                    ),
                    pad,
                ),
                rgba=(0.1, 0.1, 0.1, 1.0),
            )
        )
        driven = side == "right"
        # Positive angle closes: the right finger (y < 0) turns about +x towards +y.
        # robots.md gives the left finger multiplier -1.0 on a shared axis; the mirrored axis here
        # makes it +1.0.
        mimic_b = None if driven else Mimic("right_finger_bottom_joint", 1.0, 0.0)
        joints.append(
            Joint(
                f"{side}_finger_bottom_joint",
                "revolute",
                "end_effector_link",
                prox,
                Origin((0.0, y, 0.070)),
                axis=(sign * -1.0, 0.0, 0.0),
                lower=lo,
                upper=hi,
                velocity=GRIPPER_FINGER_SPEED_RAD_S,
                effort=2.0,
                mimic=mimic_b,
                group="gripper",
            )
        )
        joints.append(
            Joint(
                f"{side}_finger_tip_joint",
                "revolute",
                prox,
                dist,
                Origin((0.0, 0.0, PROXIMAL_LENGTH_M)),
                axis=(sign * -1.0, 0.0, 0.0),
                lower=-1.05,
                upper=0.2,
                velocity=GRIPPER_FINGER_SPEED_RAD_S,
                effort=1.0,
                mimic=Mimic("right_finger_bottom_joint", -0.676, 0.149),
                group="gripper",
            )
        )
    links.append(Link("tool_frame"))
    joints.append(
        Joint("tool_joint", "fixed", "end_effector_link", "tool_frame", Origin(*GEN3_LITE_TOOL))
    )
    return links, joints


ROBOT_NAMES = ("dingo_gen3lite", "dingo_gen3lite_diff", "dingo_sensors", "dingo_sensors_diff")


def build_description(
    name: str = "dingo_gen3lite",
    mount: Mount | None = None,
    arm_velocity_rad_s: float = GEN3_LITE_VELOCITY_RAD_S,
) -> RobotDescription:
    """Build the description of one of :data:`ROBOT_NAMES`.

    ``dingo_gen3lite``: Dingo-O (mecanum) with the arm. ``dingo_gen3lite_diff``: Dingo-D
    (differential, inputs (v, omega), thesis eq. 3.5) with the arm. ``dingo_sensors``: the
    sensors-only Dingo-O of d3/d4 (lidar, no arm).
    """
    if name not in ROBOT_NAMES:
        raise InvalidInputError(f"unknown robot {name!r}; known robots are {list(ROBOT_NAMES)}")
    if not (math.isfinite(arm_velocity_rad_s) and 0 < arm_velocity_rad_s <= 1.6):
        raise InvalidInputError(
            f"arm velocity limit {arm_velocity_rad_s} rad/s is not valid: use (0, 1.6] rad/s"
        )
    mount = mount or Mount()
    base_kind: BaseKind = "differential" if name.endswith("_diff") else "omni"
    variant: Variant = "sensors" if name.startswith("dingo_sensors") else "arm"
    base = WheelBase(kind=base_kind)
    links, joints, sensors = _base_links_and_joints(base, variant, mount)
    tool: str | None = None
    if variant == "arm":
        arm_links, arm_joints = _arm_links_and_joints(mount, arm_velocity_rad_s)
        links += arm_links
        joints += arm_joints
        tool = "tool_frame"
    return RobotDescription(
        name=name,
        variant=variant,
        base=base,
        mount=mount,
        links=tuple(links),
        joints=tuple(joints),
        tool_frame=tool,
        sensor_frames=tuple(sensors),
    )
