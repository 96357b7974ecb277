"""Typed settings of the whole-body MPC, loaded once (units in the names)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class BarrierSettings(BaseModel):
    """A relaxed log barrier: weight ``mu`` and the relaxation distance ``delta`` below which the
    penalty is quadratic (units of the constraint: m, rad or m/s)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mu: float = Field(default=0.05, gt=0.0)
    delta: float = Field(default=2e-3, gt=0.0)
    activation: float = Field(
        default=0.1,
        gt=0.0,
        description="the penalty is zero (and pushes nothing) beyond this distance",
    )


class MpcSettings(BaseModel):
    """Settings of :class:`agents.mpc.Mpc`.

    The horizon ``horizon_s`` is split into ``nodes`` steps of ``dt = horizon_s / nodes``.
    ``iterations_per_step = 1`` is the real-time iteration mode (one SLQ iteration per cycle,
    warm-started from the shifted last solution); the first (cold) step iterates up to
    ``cold_iterations`` times or until the expected decrease is below ``tolerance``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    horizon_s: float = Field(default=2.0, gt=0.0, le=20.0, description="prediction horizon [s]")
    nodes: int = Field(default=40, ge=2, le=400, description="shooting intervals over the horizon")
    iterations_per_step: int = Field(
        default=1, ge=1, le=100, description="SLQ iterations per warm step"
    )
    cold_iterations: int = Field(
        default=60, ge=1, le=1000, description="SLQ iterations of a cold start"
    )
    tolerance: float = Field(
        default=1e-7, gt=0.0, description="stop when the expected decrease is below"
    )
    # Input cost 0.5 u' R u (eq. 3.7); the thesis uses R = I.
    input_weight_base_linear: float = Field(
        default=1.0, gt=0.0, description="R on v_x, v_y [s/m^2]"
    )
    input_weight_base_yaw: float = Field(default=0.5, gt=0.0, description="R on omega [s/rad^2]")
    input_weight_arm: float = Field(
        default=1.0, gt=0.0, description="R on arm joint rates [s/rad^2]"
    )
    posture_weight: float = Field(
        default=0.2,
        ge=0.0,
        description="arm posture regularisation towards the home posture [1/(rad^2 s)]",
    )
    joint_limit_margin_rad: float = Field(default=0.02, ge=0.0)
    self_collision_margin_m: float = Field(default=0.005, ge=0.0)
    obstacle_margin_m: float = Field(default=0.05, ge=0.0)
    limit_barrier: BarrierSettings = BarrierSettings(mu=0.1, delta=2e-3, activation=0.2)
    wheel_barrier: BarrierSettings = BarrierSettings(mu=0.1, delta=0.05, activation=4.0)
    collision_barrier: BarrierSettings = BarrierSettings(mu=1.0, delta=2e-3, activation=0.04)
    self_collision_barrier: BarrierSettings = BarrierSettings(mu=0.05, delta=2e-3, activation=0.015)
    use_joint_limits: bool = True
    use_input_limits: bool = True
    use_self_collision: bool = True
    use_obstacles: bool = True
    use_static_obstacles: bool = Field(
        default=True, description="the site map's static obstacles, when the MPC is given its field"
    )
    # Levenberg-Marquardt regularisation of Quu in the Riccati pass.
    regularization_init: float = Field(default=1e-8, ge=0.0)
    regularization_max: float = Field(default=1e6, gt=0.0)
    rti_line_search: bool = Field(
        default=False, description="line-search warm real-time iterations (else take the full step)"
    )
    line_search_min_step: float = Field(default=1.0 / 64.0, gt=0.0, le=1.0)
    armijo: float = Field(default=1e-4, ge=0.0, lt=1.0)
    # Goal-reached ("termination state"): tolerances met with near-zero commanded velocity.
    goal_position_tol_m: float = Field(default=0.01, gt=0.0)
    goal_orientation_tol_rad: float = Field(default=0.02, gt=0.0)
    goal_velocity_tol: float = Field(
        default=0.01, gt=0.0, description="max commanded task velocity component [m/s, rad/s]"
    )

    @property
    def dt_s(self) -> float:
        return self.horizon_s / self.nodes

    @model_validator(mode="after")
    def _step(self) -> MpcSettings:
        if self.dt_s < 1e-3:
            raise ValueError(
                f"horizon_s / nodes = {self.dt_s} s is below 1 ms; use fewer nodes or a longer horizon"
            )
        return self
