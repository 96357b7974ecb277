"""Closed loop of the whole-body MPC on the kinematic model, integrated at 1 kHz.

The MPC replans at 50 Hz (the agent's rate); between replans the plant applies the MPC's affine
policy ``u = u_ff(t) + K(t) (q - q_nom(t))``. Real Pinocchio models, no mocks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from agents.mpc import Mpc, MpcSettings, Reference, SphereObstacles, TrackingWeights, robot_spheres
from agents.mpc.kinematics import HorizonKinematics
from agents.settings import AgentSettings
from common.robot import RobotModel, home_configuration, load_robot
from common.se3 import exp3, log3

pytestmark = pytest.mark.slow

PLANT_DT_S = 1e-3
REPLAN_EVERY = 20  # plant steps: 50 Hz


@dataclass
class Run:
    times: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    goal_time: float | None = None

    @property
    def Q(self) -> np.ndarray:
        return np.array(self.q)


def closed_loop(
    robot: RobotModel,
    q0: np.ndarray,
    reference: Reference,
    duration_s: float,
    obstacles: SphereObstacles | None = None,
    settings: MpcSettings | None = None,
    stop_at_goal: bool = True,
) -> tuple[Run, Mpc]:
    mpc = Mpc(robot, settings or MpcSettings())
    q = q0.copy()
    run = Run()
    sol = None
    steps = round(duration_s / PLANT_DT_S)
    for i in range(steps):
        t = i * PLANT_DT_S
        if i % REPLAN_EVERY == 0:
            sol = mpc.step(t, q, reference, obstacles)
            if sol.goal_reached and run.goal_time is None:
                run.goal_time = t
                if stop_at_goal:
                    run.times.append(t)
                    run.q.append(q.copy())
                    break
        assert sol is not None
        u = sol.policy.input(t, q)
        q = q + PLANT_DT_S * mpc.rates(q, u)
        run.times.append(t + PLANT_DT_S)
        run.q.append(q.copy())
    return run, mpc


def ee_errors(robot: RobotModel, q: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    T = robot.fk(q)
    return (
        float(np.linalg.norm(T[:3, 3] - T_ref[:3, 3])),
        float(np.linalg.norm(log3(T_ref[:3, :3].T @ T[:3, :3]))),
    )


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_robot("dingo_gen3lite")


def test_reaches_ee_target_1p5_m_away_and_detects_termination(robot: RobotModel) -> None:
    q0 = home_configuration(robot)
    T0 = robot.fk(q0)
    T = T0.copy()
    T[:3, 3] += [1.2, 0.9, 0.05]  # 1.5 m away in the plane
    T[:3, :3] = exp3([0.0, 0.0, 0.6]) @ T0[:3, :3]
    assert np.linalg.norm(T[:3, 3] - T0[:3, 3]) >= 1.5
    run, _ = closed_loop(robot, q0, Reference(ee_target=T), duration_s=8.0)
    assert run.goal_time is not None, "termination state never detected"
    pe, oe = ee_errors(robot, run.q[-1], T)
    assert pe <= 0.01
    assert oe <= 0.02


def test_joint_limits_never_exceeded(robot: RobotModel) -> None:
    # A roll of the tool by 3.2 rad with the base held: joint 6 alone would pass its 2.6 rad
    # limit; the barrier keeps every joint inside.
    q0 = home_configuration(robot)
    q0[8] = 2.0
    T0 = robot.fk(q0)
    T = T0.copy()
    T[:3, :3] = T0[:3, :3] @ exp3([0.0, 0.0, 1.2])
    weights = TrackingWeights(base_position=2000.0, base_yaw=2000.0)
    ref = Reference(ee_target=T, base_target=q0[:3], weights=weights)
    run, _ = closed_loop(robot, q0, ref, duration_s=5.0, stop_at_goal=False)
    Q = run.Q
    lim = robot.limits
    over = np.maximum(Q[:, 3:] - lim.upper[3:], lim.lower[3:] - Q[:, 3:])
    assert float(np.max(over)) <= 1e-3
    # The test is only meaningful if the arm was driven into the barrier's active zone.
    assert float(np.max(Q[:, 8])) > lim.upper[8] - 0.15


def _worst_clearance(robot: RobotModel, run: Run, obs: SphereObstacles) -> float:
    """Smallest distance [m] from the obstacle's centre to the robot's surface over the run."""
    worst = np.inf
    for t, q in zip(run.times[::5], run.q[::5], strict=True):
        c, r = robot_spheres(robot, q)
        d = np.linalg.norm(c - obs.at([t])[0, 0], axis=1) - r
        worst = min(worst, float(np.min(d)))
    return worst


def test_moving_obstacle_crossing_the_path_keeps_clearance(robot: RobotModel) -> None:
    q0 = home_configuration(robot)
    T0 = robot.fk(q0)
    T = T0.copy()
    T[:3, 3] += [2.0, 0.0, 0.0]
    radius = 0.25
    # A sphere (a peer's link) crossing the straight path at x = 1 m, going +y to -y at 0.5 m/s:
    # it reaches the path as the robot does.
    times = np.array([0.0, 6.0])
    centres = np.array([[[1.0, 0.4, 0.3]], [[1.0, -2.6, 0.3]]])
    obs = SphereObstacles(times, centres, np.array([radius]))
    ref = Reference(ee_target=T)
    # The agent's configuration of the MPC (iterations per cycle, posture weight).
    agent = AgentSettings(robot_id="d1")
    settings = MpcSettings(
        iterations_per_step=agent.mpc_iterations, posture_weight=agent.mpc_posture_weight
    )
    run, _ = closed_loop(
        robot, q0, ref, duration_s=7.0, obstacles=obs, settings=settings, stop_at_goal=False
    )
    assert _worst_clearance(robot, run, obs) >= radius - 0.01
    pe, _ = ee_errors(robot, run.q[-1], T)
    assert pe <= 0.01, "the robot should get past the obstacle to its target"
    # Control: without the obstacle term the same run drives into the sphere.
    blind, _ = closed_loop(
        robot,
        q0,
        ref,
        duration_s=3.0,
        obstacles=obs,
        settings=MpcSettings(use_obstacles=False),
        stop_at_goal=False,
    )
    assert _worst_clearance(robot, blind, obs) < radius - 0.05


def test_self_collision_margin_holds_when_target_folds_arm_into_base(robot: RobotModel) -> None:
    settings = MpcSettings()
    q0 = home_configuration(robot)
    # Target: the tool inside the chassis, just above the floor, right under the arm mount.
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0.25, 0.0, 0.03]
    weights = TrackingWeights(base_position=2000.0, base_yaw=2000.0)
    ref = Reference(ee_target=T, base_target=q0[:3], weights=weights)
    run, mpc = closed_loop(robot, q0, ref, duration_s=5.0, settings=settings, stop_at_goal=False)
    kin = HorizonKinematics(robot)
    term = mpc.model.self_collision
    ctx_min = np.inf
    from agents.mpc.costs import NodeContext

    Q = run.Q[::5]
    data = kin.compute(Q, jacobians=False)
    ctx = NodeContext(
        times=np.zeros(len(Q)),
        x=Q,
        u=np.zeros((len(Q), mpc.nu)),
        kin=data,
        ee_p_ref=None,
        ee_rot_ref=None,
        base_ref=None,
        obstacle_c=np.zeros((len(Q), 0, 3)),
        obstacle_r=np.zeros(0),
    )
    ctx_min = float(np.min(term.clearance(ctx)))
    # clearance() is distance - radii - margin: >= 0 means the margin holds (1 mm slack for
    # the relaxed barrier).
    assert ctx_min >= -1e-3
    # The tool was pulled as low as the base lets it, not left where it started.
    z_final = robot.fk(run.q[-1])[2, 3]
    assert z_final < robot.fk(q0)[2, 3] - 0.2


def test_differential_base_reaches_a_target_that_needs_a_turn() -> None:
    robot = load_robot("dingo_gen3lite_diff")
    q0 = home_configuration(robot)
    T0 = robot.fk(q0)
    T = T0.copy()
    # 1.5 m to the left: a differential base cannot drive sideways, it has to turn.
    T[:3, 3] += [0.0, 1.5, 0.0]
    T[:3, :3] = exp3([0.0, 0.0, np.pi / 2]) @ T0[:3, :3]
    run, _ = closed_loop(robot, q0, Reference(ee_target=T), duration_s=10.0)
    assert run.goal_time is not None
    pe, oe = ee_errors(robot, run.q[-1], T)
    assert pe <= 0.01
    assert oe <= 0.02
    assert abs(run.q[-1][2]) > 0.5, "the base should have turned"


def test_sensors_only_robot_tracks_a_base_pose() -> None:
    robot = load_robot("dingo_sensors")
    q0 = np.zeros(3)
    ref = Reference(base_target=(1.5, -0.5, 1.0))
    run, _ = closed_loop(robot, q0, ref, duration_s=6.0)
    assert run.goal_time is not None
    q = run.q[-1]
    assert np.hypot(q[0] - 1.5, q[1] + 0.5) <= 0.01
    assert abs(q[2] - 1.0) <= 0.02
