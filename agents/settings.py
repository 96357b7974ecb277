"""The agent's settings: one typed model, units in the field names, loaded once.

A fleet file (the packaged ``agents/fleet.yaml`` by default) names each robot's model and mount
and may override any agent setting for the whole fleet (``agent:``) or for one robot
(``robots.<id>.agent:``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from agents.ros2_settings import Ros2DriverSettings
from common.description import ROBOT_NAMES, Mount
from common.errors import InvalidInputError
from common.keys import check_name


class AgentSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    robot_id: str
    robot_model: str = "dingo_gen3lite"
    mount: Mount | None = None
    arm_velocity_rad_s: float = Field(default=0.5, gt=0, le=1.6)
    # Rates [Hz] on the driver clock (sim time in simulation).
    mpc_rate_hz: float = Field(default=50.0, ge=5.0, le=500.0)
    detection_rate_hz: float = Field(default=10.0, ge=0.5, le=50.0)
    # MPC problem.
    horizon_s: float = Field(default=2.0, gt=0.1, le=10.0)
    horizon_nodes: int = Field(default=40, ge=5, le=200)
    # SLQ iterations per cycle: two cost about 3 ms of the 20 ms period and keep a solution
    # that changes homotopy (a peer crossing the path) converged where one lags.
    mpc_iterations: int = Field(default=2, ge=1, le=50)
    plan_samples: int = Field(default=11, ge=2, le=100)
    # Posture regularisation trades end-effector accuracy for a comfortable arm: small.
    mpc_posture_weight: float = Field(default=0.01, ge=0.0, le=10.0)
    # Pressing on something (a goal's ee_force_n): the arm follows the MPC through joint position
    # targets at most this far from the joints [rad], level with them along the force axis,
    # and adds J' F; the press, the arm's own weight and its rated payload hanging from the tool
    # together within this fraction of every joint's effort limit (the rest for the motion).
    contact_max_lead_rad: float = Field(default=0.01, gt=0.0, le=0.2)
    contact_effort_fraction: float = Field(default=0.9, gt=0.0, le=1.0)
    # ... and presses more the farther short of its reference the pads are [N/m], up to one and a
    # half times the goal's force (never less than it: the coordinator waits for that squeeze):
    # force alone along the axis leaves a box squeezed between two robots free to drift along it
    # (equal pushes balance anywhere); the robot it drifts towards pushes it back. Mild: held,
    # nothing else resists the box along the axis, and the same spring turns a formation that
    # closes in on the box (bases a few centimetres nearer than planned) into more squeeze.
    contact_centring_n_per_m: float = Field(default=60.0, ge=0.0, le=5000.0)
    # Watchdog: below the Dingo's own 0.25 s command timeout, so the agent stops first.
    driver_timeout_s: float = Field(default=0.2, gt=0.0, le=5.0)
    mpc_deadline_factor: float = Field(default=5.0, ge=1.0, le=50.0)
    mpc_max_misses: int = Field(default=8, ge=1, le=100)
    # Peers.
    stale_plan_age_s: float = Field(default=0.5, gt=0.0, le=10.0)
    peer_margin_m: float = Field(default=0.15, ge=0.0, le=1.0)
    peer_obstacle_clearance_m: float = Field(default=0.10, ge=0.0, le=1.0)
    peer_yield_m: float = Field(default=0.10, ge=0.0, le=1.0)
    peer_base_clearance_m: float = Field(default=0.0, ge=0.0, le=1.0)
    # Safety filter on every base command (agents/safety.py): the footprint gap to every peer
    # kept at least this [m] (0: off), closing at most at this rate per metre of gap [1/s].
    safety_clearance_m: float = Field(default=0.12, ge=0.0, le=1.0)
    safety_rate_per_s: float = Field(default=2.0, gt=0.0, le=20.0)
    # Goals.
    goal_tolerance_m: float = Field(default=0.01, gt=0.0, le=0.5)
    goal_tolerance_rad: float = Field(default=0.02, gt=0.0, le=1.0)
    goal_settle_speed: float = Field(default=0.02, gt=0.0, le=1.0)
    # Slows the base (a fault flag for tests, or a cautious setting): scales base speed limits.
    base_speed_scale: float = Field(default=1.0, gt=0.0, le=1.0)
    # The other robots of the fleet, and the rate their states are taken at (Zenoh ingress
    # downsampling, per robot): a stale-plan fallback and perception need no more.
    fleet_robots: tuple[str, ...] = ()
    peer_state_rate_hz: float = Field(default=10.0, gt=0.0, le=1000.0)
    # The site map (map_server YAML) the base localizes against; None: the base pose is the
    # driver's odometry, which drifts.
    site_map: str | None = None
    # Where the robot starts in the site frame (x, y, yaw) [m, m, rad]; None: where the driver's
    # first odometry reading says (the simulator's odometry starts at the robot's site pose).
    initial_pose: tuple[float, float, float] | None = None
    # The MPC keeps the robot clear of the site map's obstacles (its distance field), with the
    # peers' margin; off: only the lidar-free local plan and the peers constrain it.
    mpc_static_obstacles: bool = True
    # Filter the arm's encoders (agents.joint_filter) before anything uses them.
    filter_joints: bool = True
    # Input limits for network input.
    max_payload_bytes: int = Field(default=1_048_576, ge=1024)
    max_queries_per_s: float = Field(default=200.0, gt=0.0)
    # Queries for the latest plan (observers: a view asks 5 times a second).
    max_plan_queries_per_s: float = Field(default=100.0, gt=0.0)
    # The robot's ROS 2 topics, for `comanip agent --driver ros2` (agents/ros2_settings.py).
    ros2: Ros2DriverSettings = Field(default_factory=Ros2DriverSettings)

    def __init__(self, **data: Any) -> None:
        super().__init__(**data)
        check_name(self.robot_id)
        if self.robot_model not in ROBOT_NAMES:
            raise InvalidInputError(
                f"robot model {self.robot_model!r} is not valid; use one of {list(ROBOT_NAMES)}"
            )

    @property
    def has_arm(self) -> bool:
        return not self.robot_model.startswith("dingo_sensors")


class FleetRobot(BaseModel):
    model_config = ConfigDict(extra="forbid")
    model: str = "dingo_gen3lite"
    mount: Mount | None = None
    agent: dict[str, Any] = Field(default_factory=dict)


class FleetConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fleet: str = "default"
    # The site's map (map_server YAML), relative to the fleet file: every robot localizes on it.
    site_map: str | None = None
    # Where the robot starts in the site frame (x, y, yaw) [m, m, rad]; None: where the driver's
    # first odometry reading says (the simulator's odometry starts at the robot's site pose).
    initial_pose: tuple[float, float, float] | None = None
    # Filter the arm's encoders (agents.joint_filter) before anything uses them.
    filter_joints: bool = True
    agent: dict[str, Any] = Field(default_factory=dict)
    robots: dict[str, FleetRobot]

    def settings_for(self, robot_id: str, **overrides: Any) -> AgentSettings:
        if robot_id not in self.robots:
            raise InvalidInputError(
                f"robot {robot_id!r} is not in the fleet; robots are {sorted(self.robots)}"
            )
        r = self.robots[robot_id]
        data: dict[str, Any] = {"site_map": self.site_map, **self.agent, **r.agent, **overrides}
        if isinstance(self.agent.get("ros2"), dict) and isinstance(r.agent.get("ros2"), dict):
            # A robot's ros2 settings add to the fleet's (its namespace, say), field by field.
            data["ros2"] = {**self.agent["ros2"], **r.agent["ros2"]}
        data.update(
            robot_id=robot_id,
            robot_model=r.model,
            mount=r.mount,
            fleet_robots=tuple(sorted(self.robots)),
        )
        try:
            return AgentSettings(**data)
        except ValidationError as exc:
            raise InvalidInputError(
                f"agent settings for {robot_id!r} are not valid: {exc}"
            ) from None


def load_fleet(path: str | Path) -> FleetConfig:
    p = Path(path)
    try:
        raw = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise InvalidInputError(f"cannot read fleet file {str(p)!r}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InvalidInputError(f"fleet file {str(p)!r} is not valid YAML: {exc}") from None
    try:
        fleet = FleetConfig.model_validate(raw)
    except ValidationError as exc:
        raise InvalidInputError(f"fleet file {str(p)!r} is not valid: {exc}") from None
    if fleet.site_map is not None:
        fleet = fleet.model_copy(update={"site_map": str((p.parent / fleet.site_map).resolve())})
    return fleet
