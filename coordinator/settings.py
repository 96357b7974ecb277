"""The coordinator's settings: one typed model, loaded once."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from common.messages import MAX_EE_FORCE_N
from coordinator.store import default_db_path


class CoordinatorSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    db_path: str = Field(default_factory=lambda: str(default_db_path()))
    oracle: bool = False
    tick_hz: float = Field(default=20.0, ge=1.0, le=200.0)
    progress_hz: float = Field(default=5.0, ge=0.1, le=50.0)
    bid_timeout_s: float = Field(default=15.0, gt=0.0)
    goal_timeout_s: float = Field(default=5.0, gt=0.0)
    perception_timeout_s: float = Field(default=30.0, gt=0.0)
    perception_min_quality: float = Field(default=0.2, ge=0.0, le=1.0)
    perception_settle_s: float = Field(default=1.0, ge=0.0)
    #: How long a bid round waits for the tasks submitted with the ready ones whose objects are
    #: still being perceived [s]: tasks submitted together are assigned together.
    round_gather_s: float = Field(default=5.0, ge=0.0)
    detection_max_age_s: float = Field(default=1.0, gt=0.0)
    association_radius_m: float = Field(default=0.4, gt=0.0)
    approach_max_correction_m: float = Field(default=0.05, gt=0.0)
    squeeze_dwell_s: float = Field(default=2.0, ge=0.0)
    # A flat grasp's squeeze [N] (None: the phase machine's, 20 N); the least it accepts is
    # then at most this. A softer one for a fragile box: friction 1.5 on two pads holds
    # 3 x F / 9.81 kg, and a box heavier than that slides out ("box not held").
    squeeze_force_n: float | None = Field(default=None, gt=0.0, le=MAX_EE_FORCE_N)
    # Perception names no new object until every robot of ``fleet_robots`` has sent its state
    # (a robot's body fits as a box), or for this long after the first detection [s, wall].
    fleet_wait_s: float = Field(default=20.0, ge=0.0)
    # Nor one longer than this [m]: no box two Gen3 Lites carry, but a wall's corner seen as an
    # L (a lidar sees the arena's corners as fragments about 1 m long).
    object_max_length_m: float = Field(default=0.85, gt=0.0)
    # A carry's robots must end at least this far [m] from every robot outside the team (the
    # footprints' gap at their stances round the goal box), or the task fails at once.
    goal_clearance_m: float = Field(default=0.10, ge=0.0)
    # The site map (map_server YAML) whose static obstacles a carry must pass: a task whose
    # goal the team's footprint cannot reach on it fails before anything moves (None: no map,
    # no such check). The clearance [m] the team's planned path keeps from them.
    site_map: str | None = None
    planning_margin_m: float = Field(default=0.05, ge=0.0, le=0.5)
    # A robot's transit and a team's carry keep this from the site's obstacles where they can
    # [m], less the 0.02 m a rounded corner may cut: beyond the reach of the MPC's static
    # barrier (its 0.05 m margin, the footprint points' 0.025 m, the 0.04 m activation), which
    # would push a base off its path (a carrier off its stance, squeezing the box), else
    # planning_margin_m.
    planning_room_m: float = Field(default=0.14, ge=0.0, le=0.5)
    lost_grace_s: float = Field(default=30.0, ge=0.0)
    # A carry's path against what blocks it (robots of no team standing still, perceived
    # objects no task carries): checked this often [s]; a robot slower than parked_speed_m_s
    # [m/s] is parked; an object unseen for blocker_max_age_s [s] is gone; with no way round,
    # the team holds the box for up to blocked_grace_s [s] before the task fails.
    path_check_period_s: float = Field(default=0.2, gt=0.0, le=5.0)
    parked_speed_m_s: float = Field(default=0.05, ge=0.0)
    blocker_max_age_s: float = Field(default=2.0, gt=0.0)
    blocked_grace_s: float = Field(default=60.0, ge=0.0)
    # A partner standing still this close to its staging stance [m] waits there: its
    # teammates' transits go round it.
    stance_reached_m: float = Field(default=0.15, gt=0.0)
    max_goal_rejections: int = Field(default=10, ge=1)
    max_payload_bytes: int = Field(default=1_048_576, ge=1024)
    mounts: dict[str, dict[str, Any]] = Field(default_factory=dict)
    # Robots' states are taken at this rate (Zenoh ingress downsampling, per robot of the fleet).
    fleet_robots: tuple[str, ...] = ()
    state_rate_hz: float = Field(default=25.0, gt=0.0, le=1000.0)
    plan_rate_hz: float = Field(default=10.0, gt=0.0, le=1000.0)
