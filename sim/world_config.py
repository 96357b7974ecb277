"""The typed world config: robots, boxes, floor, arena walls and obstacles.

A world is loaded once from YAML with :func:`load_world` (a file, or the name of one of the
worlds the package ships in ``sim/worlds/``), or built in Python (the demo makes random worlds)::

    WorldConfig(
        robots=[RobotConfig(id="d1", variant="arm", start=Pose2D(x=-1.0))],
        boxes=[BoxConfig(name="box", size=(0.5, 0.35, 0.25), mass_kg=1.2)],
    )

Units: m, rad, kg, s, Hz. A pose's ``yaw`` is about the world z axis. A box's ``pose.z`` is its
centre height; left out, the box rests on the floor (``z = size_z / 2``).
"""

from __future__ import annotations

import math
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from common.description import GEN3_LITE_VELOCITY_RAD_S, Mount
from common.errors import ComanipError, UnknownNameError
from common.footprint import FOOTPRINT_M
from common.robot import HOME_ARM_RAD

Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_\-]{0,63}$")]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]

#: The worlds that ship with the package (package data), found by a bare name.
WORLDS_DIR = Path(__file__).resolve().parent / "worlds"
# A robot starts at least its footprint's half-diagonal from an obstacle, whatever its yaw [m].
ROBOT_CLEARANCE_M = round(math.hypot(*FOOTPRINT_M) / 2, 3)


class WorldConfigError(ComanipError, ValueError):
    """A world config (YAML or Python) that is not valid. The message names the bad field and
    value and says what would be valid."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Pose2D(_Model):
    """A planar pose in the world [m, m, rad]."""

    x: Finite = 0.0
    y: Finite = 0.0
    yaw: Finite = 0.0


class BoxPose(_Model):
    """A box pose: centre (x, y, z) [m] and yaw [rad]; ``z`` None rests the box on the floor."""

    x: Finite = 0.0
    y: Finite = 0.0
    z: Finite | None = None
    yaw: Finite = 0.0


class NoiseConfig(_Model):
    """Sensor noise (standard deviations), by default at datasheet-like figures for the thesis
    robots; :meth:`ideal` gives exact readings.

    * ``lidar_range_m``: a VLP-16's range accuracy (about 3 cm).
    * ``encoder_rad``: a Gen3 Lite joint encoder; ``arm_effort_n_m``: its joint torque estimate
      (the press force is estimated from it).
    * ``odom_linear_frac`` / ``odom_yaw_frac``: wheel odometry's error as a fraction of each
      linear and yaw increment (mecanum slip). The slip wanders slowly (an Ornstein-Uhlenbeck
      process with correlation time ``odom_slip_time_s``), so odometry drifts by about that
      fraction of the distance driven, as a real base's does, not by a white noise that
      averages out.
    * ``twist_m_s``: the measured body twist; ``encoder_velocity_rad_s``: joint rates.

    Every draw comes from the robot's generator, seeded by the world's ``seed``."""

    encoder_rad: NonNegative = 0.002
    encoder_velocity_rad_s: NonNegative = 0.0
    arm_effort_n_m: NonNegative = 0.15
    odom_linear_frac: NonNegative = 0.03
    odom_yaw_frac: NonNegative = 0.03
    odom_slip_time_s: Positive = 20.0
    twist_m_s: NonNegative = 0.0
    lidar_range_m: NonNegative = 0.03

    @classmethod
    def ideal(cls) -> NoiseConfig:
        """Exact sensors (``--ideal-sensors``): every noise zero."""
        return cls(
            encoder_rad=0.0,
            encoder_velocity_rad_s=0.0,
            arm_effort_n_m=0.0,
            odom_linear_frac=0.0,
            odom_yaw_frac=0.0,
            twist_m_s=0.0,
            lidar_range_m=0.0,
        )

    @property
    def exact(self) -> bool:
        return self == NoiseConfig.ideal()


class LidarConfig(_Model):
    """A VLP-16-like spinning lidar: ``beams`` rows over ``vertical_fov_deg``, ``columns`` over
    360 degrees, cast against the world (:mod:`sim.lidar`) at ``rate_hz`` of sim time."""

    enabled: bool = True
    beams: int = Field(default=16, ge=1, le=128)
    columns: int = Field(default=360, ge=4, le=3600)
    vertical_fov_deg: tuple[Finite, Finite] = (-15.0, 15.0)
    min_range_m: NonNegative = 0.1
    max_range_m: Positive = 100.0
    rate_hz: Positive = 10.0

    @model_validator(mode="after")
    def _check(self) -> LidarConfig:
        lo, hi = self.vertical_fov_deg
        if not (-90.0 <= lo <= hi <= 90.0):
            raise ValueError(
                f"lidar vertical_fov_deg {self.vertical_fov_deg} is not valid: use (low, high) "
                "with -90 <= low <= high <= 90"
            )
        if self.min_range_m >= self.max_range_m:
            raise ValueError(
                f"lidar min_range_m {self.min_range_m} must be below max_range_m {self.max_range_m}"
            )
        if self.rate_hz > 50.0:
            raise ValueError(f"lidar rate_hz {self.rate_hz} is not valid: use (0, 50] Hz")
        return self

    @property
    def n_rays(self) -> int:
        return self.beams * self.columns if self.enabled else 0


class RobotConfig(_Model):
    """One robot: an id, a variant (``arm``: Gen3 Lite on the base; ``sensors``: lidar only), a
    base kind and a start pose. ``arm_start_rad`` defaults to the home posture."""

    id: Name
    variant: Literal["arm", "sensors"] = "arm"
    base: Literal["omni", "differential"] = "omni"
    start: Pose2D = Pose2D()
    arm_start_rad: tuple[Finite, Finite, Finite, Finite, Finite, Finite] | None = None
    gripper_start_rad: Finite = 0.0
    mount: Mount | None = None
    arm_velocity_rad_s: Positive = GEN3_LITE_VELOCITY_RAD_S
    lidar: LidarConfig = LidarConfig()
    noise: NoiseConfig = NoiseConfig()

    @property
    def model_name(self) -> str:
        """The robot description's name (``common.description.ROBOT_NAMES``)."""
        stem = "dingo_gen3lite" if self.variant == "arm" else "dingo_sensors"
        return stem + ("_diff" if self.base == "differential" else "")

    @property
    def arm_start(self) -> tuple[float, ...]:
        return tuple(self.arm_start_rad) if self.arm_start_rad is not None else HOME_ARM_RAD

    @field_validator("arm_velocity_rad_s")
    @classmethod
    def _arm_velocity(cls, v: float) -> float:
        if v > 1.6:
            raise ValueError(f"arm_velocity_rad_s {v} is not valid: use (0, 1.6] rad/s")
        return v

    @field_validator("gripper_start_rad")
    @classmethod
    def _gripper(cls, v: float) -> float:
        if not (-0.09 <= v <= 0.96):
            raise ValueError(f"gripper_start_rad {v} is not valid: use [-0.09, 0.96] rad")
        return v


class BoxConfig(_Model):
    """A free box: full side lengths ``size`` [m], mass [kg], pose and friction coefficient."""

    name: Name
    size: tuple[Positive, Positive, Positive]
    mass_kg: Positive
    pose: BoxPose = BoxPose()
    friction: Positive = 0.5
    rgba: tuple[float, float, float, float] = (0.72, 0.55, 0.35, 1.0)

    @field_validator("size")
    @classmethod
    def _size(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(0.01 <= s <= 3.0 for s in v):
            raise ValueError(f"box size {v} m is not valid: each side must be in [0.01, 3.0] m")
        return v

    @property
    def centre_z(self) -> float:
        return self.pose.z if self.pose.z is not None else self.size[2] / 2


class ObstacleShape(StrEnum):
    BOX = "box"
    CYLINDER = "cylinder"


class ObstacleConfig(_Model):
    """A static solid fixed to the floor: a box (a shelf, a table block; ``size`` its x, y, z
    extents in its own frame) or an upright cylinder (a pillar; ``size`` its diameter twice,
    then its height)."""

    name: Name
    shape: ObstacleShape = ObstacleShape.BOX
    size: tuple[Positive, Positive, Positive]
    pose: Pose2D = Pose2D()
    friction: Positive = 0.6
    rgba: tuple[float, float, float, float] = (0.45, 0.45, 0.5, 1.0)

    @model_validator(mode="after")
    def _round(self) -> ObstacleConfig:
        if self.shape == ObstacleShape.CYLINDER and self.size[0] != self.size[1]:
            raise ValueError(
                f"obstacle {self.name!r}: a cylinder's size is [diameter, diameter, height], "
                f"not {list(self.size)}"
            )
        return self

    def footprint_distance(self, x: float, y: float) -> float:
        """Distance from (x, y) to this obstacle's footprint on the floor [m] (0 inside)."""
        dx, dy = x - self.pose.x, y - self.pose.y
        if self.shape == ObstacleShape.CYLINDER:
            return max(0.0, math.hypot(dx, dy) - self.size[0] / 2)
        c, s = math.cos(self.pose.yaw), math.sin(self.pose.yaw)
        u, v = abs(c * dx + s * dy) - self.size[0] / 2, abs(-s * dx + c * dy) - self.size[1] / 2
        return math.hypot(max(u, 0.0), max(v, 0.0))


class ArenaConfig(_Model):
    """Walls round a ``size_m`` rectangle centred on the world origin."""

    walls: bool = True
    size_m: tuple[Positive, Positive] = (6.0, 6.0)
    wall_height_m: Positive = 0.5
    wall_thickness_m: Positive = 0.1


class WorldConfig(_Model):
    """A whole world. Rates are of sim time."""

    name: Name = "world"
    timestep_s: Positive = 0.002
    control_rate_hz: Positive = 100.0
    joint_state_rate_hz: Positive = 100.0
    clock_rate_hz: Positive = 100.0
    truth_rate_hz: Positive = 10.0
    command_timeout_s: Positive = 0.25
    floor_friction: Positive = 0.8
    arena: ArenaConfig = ArenaConfig()
    robots: list[RobotConfig] = Field(min_length=1, max_length=16)
    boxes: list[BoxConfig] = Field(default_factory=list, max_length=32)
    obstacles: list[ObstacleConfig] = Field(default_factory=list, max_length=64)
    seed: int = 0

    @field_validator("timestep_s")
    @classmethod
    def _timestep(cls, v: float) -> float:
        if not (1e-4 <= v <= 0.005):
            raise ValueError(
                f"timestep_s {v} is not valid: use [0.0001, 0.005] s (0.002 is 500 Hz)"
            )
        return v

    @model_validator(mode="after")
    def _check(self) -> WorldConfig:
        steps_per_s = 1.0 / self.timestep_s
        for field in ("control_rate_hz", "joint_state_rate_hz", "clock_rate_hz", "truth_rate_hz"):
            rate = getattr(self, field)
            if rate > steps_per_s:
                raise ValueError(
                    f"{field} {rate} Hz is not valid: at most the physics rate {steps_per_s:g} Hz"
                )
        names: dict[str, str] = {}
        for kind, items in (
            ("robot", [r.id for r in self.robots]),
            ("box", [b.name for b in self.boxes]),
            ("obstacle", [o.name for o in self.obstacles]),
        ):
            for n in items:
                if n in names:
                    raise ValueError(
                        f"name {n!r} is used twice ({names[n]} and {kind}); names must be unique"
                    )
                names[n] = kind
        if self.arena.walls:
            hx, hy = self.arena.size_m[0] / 2, self.arena.size_m[1] / 2
            for r in self.robots:
                if abs(r.start.x) > hx - 0.3 or abs(r.start.y) > hy - 0.3:
                    raise ValueError(
                        f"robot {r.id!r} starts at ({r.start.x}, {r.start.y}), outside the arena: "
                        f"use |x| <= {hx - 0.3:g} and |y| <= {hy - 0.3:g} m"
                    )
            for b in self.boxes:
                if abs(b.pose.x) > hx or abs(b.pose.y) > hy:
                    raise ValueError(
                        f"box {b.name!r} at ({b.pose.x}, {b.pose.y}) is outside the arena "
                        f"(|x| <= {hx:g}, |y| <= {hy:g} m)"
                    )
        # Nothing starts inside a fixed obstacle: a robot's footprint, a box's centre.
        for ob in self.obstacles:
            for r in self.robots:
                if ob.footprint_distance(r.start.x, r.start.y) < ROBOT_CLEARANCE_M:
                    raise ValueError(
                        f"robot {r.id!r} starts at ({r.start.x}, {r.start.y}), within "
                        f"{ROBOT_CLEARANCE_M} m of obstacle {ob.name!r}: move one of them"
                    )
            for b in self.boxes:
                if ob.footprint_distance(b.pose.x, b.pose.y) == 0.0:
                    raise ValueError(
                        f"box {b.name!r} at ({b.pose.x}, {b.pose.y}) is inside obstacle "
                        f"{ob.name!r}: move one of them"
                    )
        return self

    def with_ideal_sensors(self) -> WorldConfig:
        """This world with exact sensors on every robot (``--ideal-sensors``)."""
        robots = [r.model_copy(update={"noise": NoiseConfig.ideal()}) for r in self.robots]
        return self.model_copy(update={"robots": robots})

    def robot(self, robot_id: str) -> RobotConfig:
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise UnknownNameError(
            f"no robot {robot_id!r} in world {self.name!r}; robots are {[r.id for r in self.robots]}"
        )

    def box(self, name: str) -> BoxConfig:
        for b in self.boxes:
            if b.name == name:
                return b
        raise UnknownNameError(
            f"no box {name!r} in world {self.name!r}; boxes are {[b.name for b in self.boxes]}"
        )

    @classmethod
    def from_yaml(cls, path: str | Path) -> WorldConfig:
        return load_world(path)

    @classmethod
    def from_dict(cls, data: object, source: str = "<dict>") -> WorldConfig:
        """Validate a plain mapping (as read from YAML), raising :class:`WorldConfigError`."""
        if not isinstance(data, dict):
            raise WorldConfigError(
                f"world config {source} is a {type(data).__name__}; it must be a mapping with "
                "'robots' (and optionally 'boxes', 'obstacles', 'arena', 'floor_friction')"
            )
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise WorldConfigError(f"world config {source} is not valid: {_explain(exc)}") from None

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.model_dump(mode="json", exclude_none=True), sort_keys=False)


def _explain(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors()[:5]:
        where = ".".join(str(p) for p in err.get("loc", ())) or "(top level)"
        msg = str(err.get("msg", ""))
        if "input" in err and err.get("type") != "missing":
            msg += f" (got {err['input']!r})"
        parts.append(f"{where}: {msg}")
    more = len(exc.errors()) - 5
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def available_worlds(directory: Path = WORLDS_DIR) -> list[str]:
    return sorted(p.name for p in directory.glob("*.yaml")) if directory.is_dir() else []


def load_world(path: str | Path) -> WorldConfig:
    """Load and validate a world YAML. A bare name (``thesis`` or ``thesis.yaml``) that is not a
    file in the current directory is looked up in :data:`WORLDS_DIR`."""
    p = Path(path)
    # (is_file: a directory of the same name, such as the checkout's lab/, is not a world)
    if not p.is_file() and not p.is_absolute() and p.parent == Path("."):
        candidate = WORLDS_DIR / (p.name if p.suffix else f"{p.name}.yaml")
        if candidate.exists():
            p = candidate
    if not p.is_file():
        raise UnknownNameError(
            f"world file {str(path)!r} does not exist; worlds in {WORLDS_DIR} are "
            f"{available_worlds()}"
        )
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise WorldConfigError(f"world config {p} is not valid YAML: {exc}") from None
    return WorldConfig.from_dict(data, source=str(p))


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation by ``yaw`` about z."""
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
