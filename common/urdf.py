"""URDF text from a :class:`~common.description.RobotDescription` (what Pinocchio loads).

URDF has no capsule, so a capsule becomes a cylinder plus its two end spheres.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from common.description import Origin, RobotDescription, Shape


def _fmt(values: tuple[float, ...] | list[float]) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def _origin(parent: ET.Element, origin: Origin) -> None:
    ET.SubElement(parent, "origin", xyz=_fmt(origin.xyz), rpy=_fmt(origin.rpy))


def _geometry(parent: ET.Element, shape: Shape) -> list[tuple[Origin, ET.Element]]:
    """Collision elements for one shape (several for a capsule)."""
    out: list[tuple[Origin, ET.Element]] = []

    def geom(origin: Origin, tag: str, **attrs: str) -> None:
        col = ET.SubElement(parent, "collision", name=shape.name or shape.kind)
        _origin(col, origin)
        g = ET.SubElement(col, "geometry")
        out.append((origin, ET.SubElement(g, tag, attrs)))

    if shape.kind == "box":
        geom(shape.origin, "box", size=_fmt(shape.size))
    elif shape.kind == "sphere":
        geom(shape.origin, "sphere", radius=_fmt(shape.size[:1]))
    elif shape.kind == "cylinder":
        geom(shape.origin, "cylinder", radius=_fmt(shape.size[:1]), length=_fmt(shape.size[1:2]))
    else:  # capsule: cylinder + end spheres
        radius, length = shape.size
        geom(shape.origin, "cylinder", radius=_fmt([radius]), length=_fmt([length]))
        frame = shape.origin.matrix()
        for sign in (-1.0, 1.0):
            centre = frame[:3, 3] + sign * (length / 2) * frame[:3, 2]
            geom(Origin(tuple(float(c) for c in centre)), "sphere", radius=_fmt([radius]))  # type: ignore[arg-type]
    return out


def to_urdf(desc: RobotDescription) -> str:
    """The URDF document for ``desc`` as a string."""
    robot = ET.Element("robot", name=desc.name)
    for link in desc.links:
        el = ET.SubElement(robot, "link", name=link.name)
        if link.inertial is not None:
            inertial = ET.SubElement(el, "inertial")
            _origin(inertial, Origin(link.inertial.com))
            ET.SubElement(inertial, "mass", value=_fmt([link.inertial.mass_kg]))
            ixx, iyy, izz = link.inertial.inertia_diag
            ET.SubElement(
                inertial,
                "inertia",
                ixx=_fmt([ixx]),
                ixy="0",
                ixz="0",
                iyy=_fmt([iyy]),
                iyz="0",
                izz=_fmt([izz]),
            )
        for shape in link.shapes:
            _geometry(el, shape)
    for joint in desc.joints:
        el = ET.SubElement(robot, "joint", name=joint.name, type=joint.kind)
        ET.SubElement(el, "parent", link=joint.parent)
        ET.SubElement(el, "child", link=joint.child)
        _origin(el, joint.origin)
        if joint.kind != "fixed":
            axis = np.asarray(joint.axis, float)
            ET.SubElement(el, "axis", xyz=_fmt(list(axis / np.linalg.norm(axis))))
            ET.SubElement(
                el,
                "limit",
                lower=_fmt([joint.lower]),
                upper=_fmt([joint.upper]),
                velocity=_fmt([joint.velocity]),
                effort=_fmt([joint.effort]),
            )
            if joint.mimic is not None:
                ET.SubElement(
                    el,
                    "mimic",
                    joint=joint.mimic.joint,
                    multiplier=_fmt([joint.mimic.multiplier]),
                    offset=_fmt([joint.mimic.offset]),
                )
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


__all__ = ["to_urdf"]
