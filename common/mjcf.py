"""MJCF (MuJoCo) from a :class:`~common.description.RobotDescription`: what the simulator loads.

:func:`robot_mjcf` gives the parts of one robot (a body tree, actuators, equality constraints and
sensors) with every name prefixed, so a world can hold several robots; :func:`to_mjcf` wraps one
robot in a stand-alone model with a floor, as ``comanip model export --mjcf`` writes it.

Modelling choices, which the simulator relies on:

* The three planar base joints (``base_x``, ``base_y`` slides, ``base_yaw`` hinge) sit in the
  ``base_link`` body, in that order, so x and y stay world-aligned as in the URDF.
* The base does not rest on the floor (its z is held by the planar joints). The floor's traction
  is the base servo's force limit, mu * m * g, so a base can be pushed and can collide.
  Base geoms therefore do not collide with the floor; everything else does.
  Collision bits: floor ``contype=1 conaffinity=1``; base ``2/2``; all other geoms ``3/3``.
* The base servo is three velocity actuators on a ``base_site`` at the base origin (site
  transmission), so they act along the base frame's x, y and yaw: their controls are the body
  twist (v_x, v_y, omega_z) directly.
* Arm joints are servos as the Gen3 Lite's controller: a PD loop (``<joint>_pos`` position
  actuators with ``kp`` and ``kv``; a velocity reference enters as a lead on the position
  control, ``ctrl = q_ref + kv / kp * dq_ref``) plus gravity compensation (``gravcomp`` on the arm
  bodies, routed through the actuators), the sum clamped to the Gen3 Lite's effort limits by the
  joint's ``actuatorfrcrange``. The gripper's driven finger is a position servo, the other
  finger joints follow it by equality constraints (URDF mimic).
* Pad geoms (the finger tips) get high friction and torsional friction (condim 4).
* Friction: elliptic cones with ``impratio`` 50 (stiff friction against the normal force, so a
  squeezed box creeps by well under a millimetre per second), and the noslip post-solve
  (``noslip_iterations`` 5): the soft contacts otherwise let a box squeezed between two pads
  turn about the line through them, well inside the friction cone, by degrees over a carry
  (seeds 1000 and 1013 turned 13-16° and landed on an edge); with it 2°, at about 10-20 % of
  the simulator's speed (``comanip bench sim``). Implicitfast integration.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from common.description import Joint, Link, Origin, RobotDescription, Shape

GRAVITY_M_S2 = 9.81
FLOOR_FRICTION = 0.8
PAD_FRICTION = (1.5, 0.02, 0.0005)
DEFAULT_FRICTION = (0.6, 0.005, 0.0001)
# Arm joint servos: stiffness [N m/rad] and velocity gain [N m s/rad] of the PD loop; a little
# viscous joint damping [N m s/rad]; reflected rotor inertia [kg m^2].
ARM_KP = (1200.0, 1600.0, 1200.0, 400.0, 400.0, 200.0)
ARM_KV = (40.0, 60.0, 40.0, 8.0, 8.0, 4.0)
ARM_DAMPING = (0.5, 0.5, 0.5, 0.2, 0.2, 0.1)
ARM_ARMATURE = 0.02
# Yaw torque limit = traction force x this lever arm [m] (wheels about 0.35 m from the centre).
BASE_YAW_TRACTION_ARM_M = 0.3
BASE_KV_LINEAR = 2000.0
BASE_KV_YAW = 300.0
FINGER_KP = 8.0


def _fmt(values: tuple[float, ...] | list[float] | np.ndarray) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def rpy_to_quat(rpy: tuple[float, ...]) -> np.ndarray:
    """Quaternion (w, x, y, z) of the URDF rotation ``Rz(y) Ry(p) Rx(r)``."""
    r, p, y = (a / 2 for a in rpy)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def _pose_attrs(origin: Origin) -> dict[str, str]:
    attrs = {"pos": _fmt(origin.xyz)}
    if any(abs(a) > 0 for a in origin.rpy):
        attrs["quat"] = _fmt(rpy_to_quat(origin.rpy))
    return attrs


@dataclass
class RobotMjcf:
    """One robot's MJCF parts, names prefixed with ``prefix``."""

    prefix: str
    body: ET.Element
    actuators: list[ET.Element] = field(default_factory=list)
    equalities: list[ET.Element] = field(default_factory=list)
    sensors: list[ET.Element] = field(default_factory=list)
    sites: list[str] = field(default_factory=list)


def _geom(shape: Shape, name: str, rgba: tuple[float, ...], base_part: bool) -> ET.Element:
    attrs = {"name": name, "type": shape.kind, "rgba": _fmt(rgba)}
    attrs.update(_pose_attrs(shape.origin))
    if shape.kind == "box":
        attrs["size"] = _fmt([s / 2 for s in shape.size])
    elif shape.kind == "sphere":
        attrs["size"] = _fmt(shape.size[:1])
    else:  # cylinder, capsule: radius, half-length
        attrs["size"] = _fmt([shape.size[0], shape.size[1] / 2])
    if base_part:
        attrs.update(contype="2", conaffinity="2")
    else:
        attrs.update(contype="3", conaffinity="3")
    if shape.pad:
        attrs.update(
            friction=_fmt(PAD_FRICTION), condim="4", solref="0.004 1", solimp="0.95 0.99 0.001"
        )
    else:
        attrs.update(friction=_fmt(DEFAULT_FRICTION), condim="3")
    return ET.Element("geom", attrs)


def _inertial(link: Link) -> ET.Element | None:
    if link.inertial is None:
        return None
    return ET.Element(
        "inertial",
        pos=_fmt(link.inertial.com),
        mass=_fmt([link.inertial.mass_kg]),
        diaginertia=_fmt(link.inertial.inertia_diag),
    )


def robot_mjcf(
    desc: RobotDescription,
    prefix: str = "",
) -> RobotMjcf:
    """The MJCF parts of one robot. The planar joints' zero is the world origin, as in the URDF;
    the simulator sets a robot's start pose through ``qpos``."""
    p = prefix
    children: dict[str, list[Joint]] = {}
    for j in desc.joints:
        children.setdefault(j.parent, []).append(j)
    links = {link.name: link for link in desc.links}
    base_parts = {"base_link", "standoff_link", "lidar_link"}

    base = ET.Element("body", name=f"{p}base_link", pos="0 0 0")
    out = RobotMjcf(prefix=p, body=base)
    traction_n = desc_total_mass(desc) * GRAVITY_M_S2 * FLOOR_FRICTION
    for jname, jtype, axis in (
        ("base_x", "slide", "1 0 0"),
        ("base_y", "slide", "0 1 0"),
        ("base_yaw", "hinge", "0 0 1"),
    ):
        ET.SubElement(
            base,
            "joint",
            name=f"{p}{jname}",
            type=jtype,
            axis=axis,
            pos="0 0 0",
            damping="0",
            armature="0.01",
        )
    # The base servo acts in the base frame (site transmission), so a body-frame twist needs no
    # per-step rotation: actuator velocities are (v_x, v_y, omega_z) of base_link.
    ET.SubElement(base, "site", name=f"{p}base_site", pos="0 0 0", size="0.01")
    for name, gear, kv, limit in (
        ("base_vx", "1 0 0 0 0 0", BASE_KV_LINEAR, traction_n),
        ("base_vy", "0 1 0 0 0 0", BASE_KV_LINEAR, traction_n),
        ("base_wz", "0 0 0 0 0 1", BASE_KV_YAW, traction_n * BASE_YAW_TRACTION_ARM_M),
    ):
        out.actuators.append(
            ET.Element(
                "velocity",
                name=f"{p}{name}",
                site=f"{p}base_site",
                gear=gear,
                kv=_fmt([kv]),
                forcerange=_fmt([-limit, limit]),
                forcelimited="true",
            )
        )

    def fill(body: ET.Element, link_name: str) -> None:
        link = links[link_name]
        inertial = _inertial(link)
        if inertial is not None:
            body.append(inertial)
        for k, shape in enumerate(link.shapes):
            gname = f"{p}{shape.name or link_name}_{k}" if not shape.name else f"{p}{shape.name}"
            body.append(_geom(shape, gname, link.rgba, link_name in base_parts))
        if link_name in desc.sensor_frames or link_name == desc.tool_frame:
            ET.SubElement(body, "site", name=f"{p}{link_name}", pos="0 0 0", size="0.01")
            out.sites.append(f"{p}{link_name}")
        for joint in children.get(link_name, []):
            child = ET.SubElement(
                body, "body", {"name": f"{p}{joint.child}", **_pose_attrs(joint.origin)}
            )
            if joint.child not in base_parts:
                child.set("gravcomp", "1")  # the arm controller compensates gravity
            if joint.kind != "fixed":
                jt = "hinge" if joint.kind == "revolute" else "slide"
                attrs = {
                    "name": f"{p}{joint.name}",
                    "type": jt,
                    "axis": _fmt(joint.axis),
                    "range": _fmt([joint.lower, joint.upper]),
                    "limited": "true",
                }
                if joint.group == "arm":
                    # A joint servo as the Gen3 Lite's: PD on (position, velocity) targets plus
                    # gravity compensation, the total clamped to the joint's effort limit.
                    idx = int(joint.name.split("_")[1]) - 1
                    attrs.update(
                        damping=_fmt([ARM_DAMPING[idx]]),
                        armature=_fmt([ARM_ARMATURE]),
                        frictionloss="0.05",
                        actuatorgravcomp="true",
                        actuatorfrcrange=_fmt([-joint.effort, joint.effort]),
                    )
                    # tau = kp (ctrl - q) - kv dq: with ctrl = q_ref + (kv / kp) dq_ref this is
                    # kp (q_ref - q) + kv (dq_ref - dq), one actuator per joint.
                    out.actuators.append(
                        ET.Element(
                            "position",
                            name=f"{p}{joint.name}_pos",
                            joint=f"{p}{joint.name}",
                            kp=_fmt([ARM_KP[idx]]),
                            kv=_fmt([ARM_KV[idx]]),
                        )
                    )
                else:
                    attrs.update(damping="0.05", armature="0.001")
                    if joint.mimic is None:
                        out.actuators.append(
                            ET.Element(
                                "position",
                                name=f"{p}gripper_pos",
                                joint=f"{p}{joint.name}",
                                kp=_fmt([FINGER_KP]),
                                forcelimited="true",
                                forcerange=_fmt([-joint.effort, joint.effort]),
                                ctrlrange=_fmt([joint.lower, joint.upper]),
                                ctrllimited="true",
                            )
                        )
                    else:
                        m = joint.mimic
                        out.equalities.append(
                            ET.Element(
                                "joint",
                                name=f"{p}{joint.name}_mimic",
                                joint1=f"{p}{joint.name}",
                                joint2=f"{p}{m.joint}",
                                polycoef=_fmt([m.offset, m.multiplier, 0, 0, 0]),
                                solref="0.005 1",
                            )
                        )
                ET.SubElement(child, "joint", attrs)
            fill(child, joint.child)

    fill(base, "base_link")
    for jname in ("base_x", "base_y", "base_yaw"):
        out.sensors.append(ET.Element("jointpos", name=f"{p}{jname}_pos", joint=f"{p}{jname}"))
    return out


def desc_total_mass(desc: RobotDescription) -> float:
    """Total mass of the robot [kg]."""
    return float(sum(link.inertial.mass_kg for link in desc.links if link.inertial is not None))


def model_header(root: ET.Element, timestep_s: float = 0.002) -> ET.Element:
    """Compiler and option settings shared by every comanip world; returns the worldbody."""
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(
        root,
        "option",
        timestep=_fmt([timestep_s]),
        integrator="implicitfast",
        cone="elliptic",
        impratio="50",
        noslip_iterations="5",
        gravity=f"0 0 {-GRAVITY_M_S2}",
    )
    ET.SubElement(root, "size", memory="64M")
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth="1280", offheight="960")
    asset = ET.SubElement(root, "asset")
    ET.SubElement(
        asset,
        "texture",
        name="grid",
        type="2d",
        builtin="checker",
        rgb1=".25 .28 .32",
        rgb2=".35 .38 .42",
        width="512",
        height="512",
    )
    ET.SubElement(asset, "material", name="grid", texture="grid", texrepeat="6 6", reflectance=".1")
    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", name="sun", pos="0 0 6", dir="0 0 -1", directional="true")
    return world


def floor_geom(
    world: ET.Element, friction: float = FLOOR_FRICTION, half_size_m: float = 10.0
) -> None:
    ET.SubElement(
        world,
        "geom",
        name="floor",
        type="plane",
        size=f"{half_size_m} {half_size_m} 0.1",
        material="grid",
        contype="1",
        conaffinity="1",
        friction=f"{friction} 0.005 0.0001",
        condim="3",
    )


def to_mjcf(desc: RobotDescription, prefix: str = "") -> str:
    """A stand-alone MJCF document: one robot on a floor."""
    root = ET.Element("mujoco", model=desc.name)
    world = model_header(root)
    floor_geom(world)
    parts = robot_mjcf(desc, prefix)
    world.append(parts.body)
    attach_parts(root, [parts])
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def attach_parts(root: ET.Element, robots: list[RobotMjcf]) -> None:
    """Add the actuator, equality and sensor sections for ``robots`` to a ``<mujoco>`` root."""
    actuator = ET.SubElement(root, "actuator")
    equality = ET.SubElement(root, "equality")
    sensor = ET.SubElement(root, "sensor")
    for r in robots:
        actuator.extend(r.actuators)
        equality.extend(r.equalities)
        sensor.extend(r.sensors)
    for section in (actuator, equality, sensor):
        if len(section) == 0:
            root.remove(section)
