"""World builder: a :class:`~sim.world_config.WorldConfig` to one MJCF document and ``MjModel``.

Every robot comes from the one robot description (:mod:`common.description`) through
:func:`common.mjcf.robot_mjcf`, its names prefixed with ``<id>/``. The world adds the floor (its
friction from the config), the arena walls, static obstacles, free boxes and cameras:

* ``overview`` and ``top``: fixed cameras over the arena;
* ``<id>/camera``: a forward-looking camera on each robot's base.

The floor and the walls are in geom group :data:`sim.lidar.STATIC_GROUP` (the lidar intersects
them analytically); renderers must show that group.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco

from common.description import RobotDescription, build_description
from common.errors import ComanipError
from common.mjcf import RobotMjcf, attach_parts, floor_geom, model_header, robot_mjcf
from sim.lidar import STATIC_GROUP
from sim.world_config import ObstacleShape, WorldConfig, yaw_quat

# Pairs of geoms (by name, without the robot prefix) that touch by construction in some
# postures and are not a collision a real arm would have: neighbouring links' shells and the
# finger parts among themselves.
SELF_CONTACT_EXCLUDES: tuple[tuple[str, str], ...] = (
    ("lower_wrist_link", "end_effector_link"),
    ("forearm_link", "upper_wrist_link"),
    ("right_finger_dist_link", "end_effector_link"),
    ("left_finger_dist_link", "end_effector_link"),
    ("right_finger_prox_link", "left_finger_prox_link"),
    ("upper_wrist_link", "right_finger_prox_link"),
    ("upper_wrist_link", "left_finger_prox_link"),
)


class WorldBuildError(ComanipError):
    """MuJoCo refused the generated world."""


@dataclass
class BuiltWorld:
    """The compiled world: the model, its MJCF text and each robot's description and prefix."""

    model: mujoco.MjModel
    xml: str
    descriptions: dict[str, RobotDescription]
    prefixes: dict[str, str]


def _f(values: tuple[float, ...] | list[float]) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def prefix_of(robot_id: str) -> str:
    return f"{robot_id}/"


def world_mjcf(config: WorldConfig) -> tuple[str, dict[str, RobotDescription]]:
    """The world's MJCF text and the description of each robot."""
    root = ET.Element("mujoco", model=config.name)
    world = model_header(root, timestep_s=config.timestep_s)
    hx, hy = config.arena.size_m[0] / 2, config.arena.size_m[1] / 2
    floor_geom(world, friction=config.floor_friction, half_size_m=max(hx, hy) + 2.0)
    world.find("geom[@name='floor']").set("group", str(STATIC_GROUP))  # type: ignore[union-attr]
    _cameras(world, max(hx, hy))
    if config.arena.walls:
        _walls(world, hx, hy, config.arena.wall_height_m, config.arena.wall_thickness_m)
    for ob in config.obstacles:
        # MuJoCo's cylinder size is (radius, half height); a box's its half extents.
        cylinder = ob.shape == ObstacleShape.CYLINDER
        ET.SubElement(
            world,
            "geom",
            name=f"obstacle/{ob.name}",
            type=str(ob.shape),
            size=_f([ob.size[0] / 2, ob.size[2] / 2] if cylinder else [s / 2 for s in ob.size]),
            pos=_f([ob.pose.x, ob.pose.y, ob.size[2] / 2]),
            quat=_f(yaw_quat(ob.pose.yaw)),
            rgba=_f(ob.rgba),
            friction=f"{ob.friction} 0.005 0.0001",
            contype="3",
            conaffinity="3",
        )
    for box in config.boxes:
        body = ET.SubElement(
            world,
            "body",
            name=f"box/{box.name}",
            pos=_f([box.pose.x, box.pose.y, box.centre_z]),
            quat=_f(yaw_quat(box.pose.yaw)),
        )
        ET.SubElement(body, "freejoint", name=f"box/{box.name}")
        ET.SubElement(
            body,
            "geom",
            name=f"box/{box.name}",
            type="box",
            size=_f([s / 2 for s in box.size]),
            mass=_f([box.mass_kg]),
            rgba=_f(box.rgba),
            friction=f"{box.friction} 0.005 0.0001",
            condim="4",
            contype="3",
            conaffinity="3",
        )
    parts: list[RobotMjcf] = []
    descriptions: dict[str, RobotDescription] = {}
    for rc in config.robots:
        desc = build_description(
            rc.model_name, mount=rc.mount, arm_velocity_rad_s=rc.arm_velocity_rad_s
        )
        p = prefix_of(rc.id)
        robot = robot_mjcf(desc, p)
        ET.SubElement(
            robot.body,
            "camera",
            name=f"{p}camera",
            pos="0.36 0 0.3",
            xyaxes="0 -1 0 0.342 0 0.94",
            fovy="70",
        )
        world.append(robot.body)
        parts.append(robot)
        descriptions[rc.id] = desc
    attach_parts(root, parts)
    contact = ET.SubElement(root, "contact")
    for rc in config.robots:
        if rc.variant != "arm":
            continue
        p = prefix_of(rc.id)
        for a, b in SELF_CONTACT_EXCLUDES:
            ET.SubElement(contact, "exclude", body1=f"{p}{a}", body2=f"{p}{b}")
    if len(contact) == 0:
        root.remove(contact)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n", descriptions


def _cameras(world: ET.Element, half: float) -> None:
    d = half * 1.6
    h = half * 1.4
    n = math.hypot(d, h)
    ET.SubElement(
        world,
        "camera",
        name="overview",
        pos=_f([0.0, -d, h]),
        xyaxes=_f([1, 0, 0, 0, h / n, d / n]),
        fovy="60",
    )
    ET.SubElement(
        world, "camera", name="top", pos=_f([0.0, 0.0, half * 2.6]), xyaxes="1 0 0 0 1 0", fovy="60"
    )


# Longest piece of an arena wall [m]. A wall is built from boxes this long or shorter: MuJoCo's
# collision pass tests a pair of geoms in detail when their bounding spheres overlap, and a
# wall-long box's sphere would hold the whole arena.
WALL_SEGMENT_M = 0.75


def _walls(world: ET.Element, hx: float, hy: float, height: float, thick: float) -> None:
    for name, pos, size in (
        ("wall/north", (0.0, hy + thick / 2, height / 2), (hx + thick, thick / 2, height / 2)),
        ("wall/south", (0.0, -hy - thick / 2, height / 2), (hx + thick, thick / 2, height / 2)),
        ("wall/east", (hx + thick / 2, 0.0, height / 2), (thick / 2, hy, height / 2)),
        ("wall/west", (-hx - thick / 2, 0.0, height / 2), (thick / 2, hy, height / 2)),
    ):
        axis = 0 if size[0] > size[1] else 1
        n = max(1, math.ceil(2 * size[axis] / WALL_SEGMENT_M))
        half = size[axis] / n
        for i in range(n):
            centre = list(pos)
            centre[axis] = pos[axis] - size[axis] + (2 * i + 1) * half
            seg = list(size)
            seg[axis] = half
            ET.SubElement(
                world,
                "geom",
                name=f"{name}/{i}",
                type="box",
                pos=_f(centre),
                size=_f(seg),
                rgba="0.55 0.57 0.6 1",
                friction="0.6 0.005 0.0001",
                contype="3",
                conaffinity="3",
                group=str(STATIC_GROUP),
            )


def build_world(config: WorldConfig) -> BuiltWorld:
    """Compile the world; a MuJoCo error becomes :class:`WorldBuildError`."""
    xml, descriptions = world_mjcf(config)
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        raise WorldBuildError(f"MuJoCo rejected world {config.name!r}: {exc}") from None
    return BuiltWorld(model, xml, descriptions, {r.id: prefix_of(r.id) for r in config.robots})
