"""The receding-horizon loop: ``Mpc.step(t, q, reference, obstacles) -> MpcSolution``.

    >>> mpc = Mpc(robot, MpcSettings(horizon_s=2.0, nodes=40))
    >>> sol = mpc.step(t, q, Reference(ee_target=T), obstacles)
    >>> u = sol.policy.input(t_now, q_now)     # between updates: u_ff(t) + K(t) (q - q_nom(t))

Each step is warm-started from the last solution shifted to the new start time (zero-order hold
of its inputs). In the real-time iteration mode (``iterations_per_step = 1``) a step runs one SLQ
iteration; a cold start (the first step, or after :meth:`Mpc.reset`) iterates to convergence.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.goals import Tolerance
from agents.mpc.obstacles import SphereObstacles, StaticField
from agents.mpc.problem import HorizonProblem, OcpModel
from agents.mpc.reference import Reference, angle_between
from agents.mpc.settings import MpcSettings
from agents.mpc.solver import SlqSolver
from common.errors import InvalidInputError
from common.robot import RobotModel
from common.se3 import wrap_angle

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Policy:
    """Affine policy over the horizon: ``u = u_ff(t) + K(t) (q - q_nom(t))``, zero-order hold per
    node, clipped to the input limits. Past the horizon it holds the last node. The yaw
    deviation is wrapped: an estimate that crosses pi is 2 pi from a nominal that did not."""

    times: Array  # (N + 1,) node times [s]
    u_ff: Array  # (N, nu)
    K: Array  # (N, nu, nx)
    q_nom: Array  # (N + 1, nx)
    u_max: Array  # (nu,)

    def node(self, t: float) -> int:
        dt = self.times[1] - self.times[0]
        return int(min(max(math.floor((t - self.times[0]) / dt + 1e-9), 0), self.u_ff.shape[0] - 1))

    def input(self, t: float, q: ArrayLike) -> Array:
        """The input [m/s, rad/s] to apply at time ``t`` [s] in configuration ``q``."""
        k = self.node(t)
        dq = np.asarray(q, dtype=float) - self.q_nom[k]
        dq[2] = wrap_angle(float(dq[2]))
        u = self.u_ff[k] + self.K[k] @ dq
        return np.clip(u, -self.u_max, self.u_max)


@dataclass(frozen=True)
class MpcSolution:
    """Result of one MPC step.

    Attributes:
        u0: the input to apply now (base twist, arm joint rates), clipped to the limits.
        policy: feedforward plus feedback gains over the horizon.
        times, states, inputs: the predicted trajectory (N + 1,), (N + 1, nq), (N, nu).
        cost: the cost of the predicted trajectory (for a warm real-time iteration without line
            search, the quadratic model's prediction of it).
        converged: the expected decrease of another iteration is below the tolerance.
        goal_reached: the termination state (thesis 1.3.3.3): the reference is met within
            tolerance and the commanded task velocity (end-effector twist, or base rates for a
            base-only reference) is near zero.
        iterations: SLQ iterations of this step.
        ee_position_error_m, ee_orientation_error_rad: the current end-effector error (NaN
            without an end-effector reference); base_position_error_m likewise for the base.
        solve_ms: wall time of the step [ms].
    """

    u0: Array
    policy: Policy
    times: Array
    states: Array
    inputs: Array
    cost: float
    converged: bool
    goal_reached: bool
    iterations: int
    ee_position_error_m: float
    ee_orientation_error_rad: float
    base_position_error_m: float
    solve_ms: float


class Mpc:
    """Whole-body SLQ-MPC of one robot. Not thread-safe: one instance per control loop."""

    def __init__(
        self,
        robot: RobotModel,
        settings: MpcSettings | None = None,
        static_field: StaticField | None = None,
    ) -> None:
        self.robot = robot
        self.settings = settings or MpcSettings()
        self.model = OcpModel(robot, self.settings, static_field)
        self.solver = SlqSolver(self.settings)
        self._last: MpcSolution | None = None

    @property
    def nu(self) -> int:
        return self.model.nu

    @property
    def input_names(self) -> list[str]:
        return self.model.dynamics.input_names

    def rates(self, q: ArrayLike, u: ArrayLike) -> Array:
        """Joint rates q_dot of the kinematic model for input u (for a plant or simulator)."""
        return self.model.dynamics.rates(q, self.model.dynamics.check_u(u))

    def reset(self) -> None:
        """Forget the warm start: the next step is a cold start."""
        self._last = None
        self.solver.regularization = self.settings.regularization_init

    def _warm_start(self, t: float) -> Array | None:
        last = self._last
        if last is None:
            return None
        N, dt = self.model.N, self.model.dt
        shift = (t - last.times[0]) / dt
        if not (-1e-9 <= shift <= N):
            return None
        idx = np.minimum(np.floor(shift + np.arange(N) + 1e-9).astype(int), N - 1)
        return last.inputs[idx].copy()

    def step(
        self,
        t: float,
        q: ArrayLike,
        reference: Reference,
        obstacles: SphereObstacles | None = None,
    ) -> MpcSolution:
        """Solve the horizon from state ``q`` at time ``t`` [s] and return the solution."""
        start = time.perf_counter()
        if not math.isfinite(t):
            raise InvalidInputError(f"time t = {t} is not valid: give a finite time [s]")
        problem = self.model.bind(t, q, reference, obstacles)
        U0 = self._warm_start(t)
        line_search = True
        if U0 is None:
            U0 = np.zeros((self.model.N, self.model.nu))
            iterations = self.settings.cold_iterations
        else:
            iterations = self.settings.iterations_per_step
            line_search = self.settings.rti_line_search
        res = self.solver.solve(problem, U0, iterations, line_search=line_search)
        u_max = self.model.dynamics.u_max
        policy = Policy(problem.times, res.U, res.K, res.X, u_max)
        u0 = np.clip(res.U[0], -u_max, u_max)
        pe, oe, be = self._errors(problem, reference)
        goal = self._goal_reached(pe, oe, be, self._task_speed(problem, u0, reference))
        sol = MpcSolution(
            u0=u0,
            policy=policy,
            times=problem.times,
            states=res.X,
            inputs=res.U,
            cost=res.cost,
            converged=res.converged,
            goal_reached=goal,
            iterations=res.iterations,
            ee_position_error_m=pe,
            ee_orientation_error_rad=oe,
            base_position_error_m=be,
            solve_ms=(time.perf_counter() - start) * 1e3,
        )
        self._last = sol
        return sol

    def _errors(self, problem: HorizonProblem, reference: Reference) -> tuple[float, float, float]:
        """End-effector position and orientation error and base position error at the start
        (NaN where there is no such reference); with a base-only reference the orientation
        error is the yaw error."""
        q = problem.x0
        pe = oe = be = math.nan
        if problem.ee_p_ref is not None and problem.ee_rot_ref is not None:
            p, R = self._ee_now(problem)
            pe = float(np.linalg.norm(p - problem.ee_p_ref[0]))
            oe = angle_between(R, problem.ee_rot_ref[0])
        if reference.base_target is not None:
            b = np.asarray(reference.base_target, dtype=float)
            be = float(np.hypot(q[0] - b[0], q[1] - b[1]))
            yaw_err = abs(math.remainder(float(q[2] - b[2]), 2 * math.pi))
            oe = yaw_err if not reference.has_ee else oe
        return pe, oe, be

    def _ee_now(self, problem: HorizonProblem) -> tuple[Array, Array]:
        """End-effector pose at x0, from the kinematics the solver computed (node 0 is x0)."""
        kin = problem.last_kinematics
        if kin is not None:
            return kin.ee_p[0], kin.ee_rot[0]
        T = self.robot.fk(problem.x0)
        return T[:3, 3], T[:3, :3]

    def _task_speed(self, problem: HorizonProblem, u0: Array, reference: Reference) -> float:
        """Largest component of the commanded task velocity [m/s, rad/s]: the end-effector
        twist ``J(q) q_dot`` with an end-effector reference, else the base rates. Motion in the
        null space of the task (posture settling) does not count."""
        q = problem.x0
        rates = self.model.dynamics.rates(q, u0)
        if reference.has_ee:
            kin = problem.last_kinematics
            J = (
                kin.ee_jac[0]
                if kin is not None and kin.ee_jac is not None
                else self.robot.jacobian(q)
            )
            return float(np.max(np.abs(J @ rates)))
        return float(np.max(np.abs(rates[:3])))

    def _goal_reached(self, pe: float, oe: float, be: float, speed: float) -> bool:
        """The agent's goal-reached rule (:meth:`agents.goals.Tolerance.met`) on the errors at
        the start (the end-effector's, else the base's; none: at rest is enough) and the task
        speed."""
        s = self.settings
        tolerance = Tolerance(
            s.goal_position_tol_m, s.goal_orientation_tol_rad, s.goal_velocity_tol
        )
        if not math.isnan(pe):
            return tolerance.met(pe, oe, speed)
        if not math.isnan(be):
            return tolerance.met(be, oe, speed)
        return tolerance.met(0.0, 0.0, speed)
