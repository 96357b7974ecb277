"""What an agent publishes about itself (pure): its RobotState, and the Plan of each replan (the
MPC's predicted trajectory, with the collision spheres peers keep clear of, and the goal's ETA
and progress)."""

from __future__ import annotations

import numpy as np

from agents.control import ControlPlan, PeerObstacle
from agents.driver import DriverState
from agents.goals import ActiveGoal, goal_error
from agents.mpc import horizon_kinematics
from agents.settings import AgentSettings
from agents.supervisor import PLANNED_KINDS, AgentStatus
from common.messages import (
    SCHEMA_VERSION,
    Plan,
    RobotMode,
    RobotState,
    Variant,
    construct_trusted,
)
from common.robot import RobotModel
from common.se3 import batch_matrix_to_quat

# Progress counts a rotation error as this many metres per radian [m/rad].
ROTATION_PROGRESS_M_PER_RAD = 0.2


def robot_state(
    robot_id: str,
    variant: Variant,
    status: AgentStatus,
    st: DriverState,
    ee_force_n: float,
    rejected: int,
    mode: RobotMode | None = None,
    ee_load_n: np.ndarray | None = None,
) -> RobotState:
    """The RobotState at driver state ``st``; ``mode`` overrides the supervisor's;
    ``ee_load_n``: the measured tool force (:mod:`agents.tool_load`)."""
    # Made here, checked by every receiver: no validation on the way out (100 a second).
    return construct_trusted(
        RobotState,
        schema_=SCHEMA_VERSION,
        robot_id=robot_id,
        variant=variant,
        mode=mode or status.mode,
        q=st.q,
        dq=st.dq,
        base_twist=st.base_twist,
        gripper_position_rad=st.gripper_position_rad,
        gripper_effort=st.gripper_effort,
        goal_id=status.goal_id,
        ee_force_n=ee_force_n,
        goal_reached=status.goal_reached,
        fault_reason=status.fault_reason,
        mpc_rate_hz=status.mpc_rate_hz,
        rejected=rejected,
        pose_covariance=st.pose_covariance.ravel()
        if st.pose_covariance is not None
        else np.zeros(0),
        ee_load_n=np.zeros(0) if ee_load_n is None else ee_load_n,
        stamp=float(st.stamp),
    )


def plan_message(
    robot: RobotModel,
    settings: AgentSettings,
    plan_id: int,
    st: DriverState,
    plan: ControlPlan | None,
    goal: ActiveGoal | None,
    obstacles: list[PeerObstacle],
) -> Plan:
    """The Plan of one replan from driver state ``st``: ``plan_samples`` of the predicted
    trajectory, or standing still over the horizon without a plan. ``obstacles``: the peers'
    plans it accounts for."""
    if plan is not None and plan.ok:
        n = settings.plan_samples
        idx = np.unique(np.linspace(0, len(plan.times) - 1, n).round().astype(int))
        times, states = plan.times[idx], plan.states[idx]
    else:
        times = np.array([st.stamp, st.stamp + settings.horizon_s])
        states = np.stack([st.q, st.q])
    # Spheres and end-effector poses of every sample in one pass of the horizon kinematics.
    kin_model = horizon_kinematics(robot)
    kin = kin_model.compute(states, jacobians=False)
    ee = (
        np.concatenate([kin.ee_p, batch_matrix_to_quat(kin.ee_rot)], axis=1)
        if robot.has_arm
        else np.zeros((0, 7))
    )
    eta, progress = 0.0, 1.0
    if goal is not None and goal.kind in PLANNED_KINDS:
        err_m, err_rad = goal_error(goal, robot, st.q, st.stamp)
        err = err_m + ROTATION_PROGRESS_M_PER_RAD * err_rad
        progress = float(np.clip(1.0 - err / goal.initial_error, 0.0, 1.0))
        eta = 0.0 if goal.reached else (plan.eta_s if plan is not None else -1.0)
    return construct_trusted(
        Plan,
        schema_=SCHEMA_VERSION,
        robot_id=settings.robot_id,
        plan_id=plan_id,
        goal_id=goal.goal.goal_id if goal else "",
        times=times,
        base=states[:, :3],
        ee=ee,
        sphere_centres=kin.sphere_p,
        sphere_radii=kin_model.spheres.radius_m.copy(),
        eta_s=float(max(eta, 0.0)),
        progress=progress,
        goal_reached=bool(goal.reached) if goal else False,
        peer_plans={o.robot_id: o.plan_id for o in obstacles},
        stamp=float(st.stamp),
    )
