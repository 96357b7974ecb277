"""The whole-body optimal control problem: one model per node, named weighted terms.

:class:`OcpModel` (built once per robot and settings, does not change) holds the dynamics, the
horizon kinematics and the named terms (``costs.add(name, term, weight)`` in Crocoddyl's words).
:meth:`OcpModel.bind` fixes one MPC step's start time, initial state, reference and obstacles and
returns a :class:`HorizonProblem`, which holds what belongs to that step alone: the references
sampled at the node times, the terms that apply (no tracking term without its target, no
clearance term without obstacles) and their per-node weights, with the tracking weights of the
reference. Binding leaves the model as it was, so one model serves any number of problems. The
problem's methods evaluate the cost of a trajectory and its linear-quadratic approximation with
the kinematics computed once per node and shared by every term. Node k (k = 0..N-1) has the
running cost ``dt * L(x_k, u_k)``; node N the terminal cost. State constraints act on nodes 1..N
(the initial state is fixed).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.mpc.constraints import (
    ObstacleClearance,
    RelaxedBarrier,
    SelfCollision,
    StaticClearance,
    input_limits,
    is_zero,
    joint_limits,
    wheel_speed_limits,
)
from agents.mpc.costs import (
    BasePoseTracking,
    CostTerm,
    EeTracking,
    InputRegularization,
    NodeContext,
    PostureRegularization,
    yaw_reference_near,
)
from agents.mpc.dynamics import KinematicDynamics
from agents.mpc.kinematics import HorizonKinematics, KinematicsData
from agents.mpc.obstacles import SphereObstacles, StaticField
from agents.mpc.reference import Reference
from agents.mpc.settings import MpcSettings
from common.errors import InvalidInputError
from common.robot import RobotModel, home_configuration

Array = NDArray[np.float64]
NodeSet = Literal["all", "after_first"]


@dataclass(frozen=True)
class CostItem:
    """A named term of the model with its running weight (times dt per node), terminal weight
    and the nodes it acts on."""

    name: str
    term: CostTerm
    weight: float
    terminal_weight: float = 0.0
    nodes: NodeSet = "all"


@dataclass
class CostStack:
    """Named, weighted terms, evaluated in insertion order."""

    items: dict[str, CostItem] = field(default_factory=dict)

    def add(
        self,
        name: str,
        term: CostTerm,
        weight: float,
        terminal_weight: float = 0.0,
        nodes: NodeSet = "all",
    ) -> CostItem:
        if name in self.items:
            raise InvalidInputError(f"a term named {name!r} exists; names are {list(self.items)}")
        item = CostItem(name, term, float(weight), float(terminal_weight), nodes)
        self.items[name] = item
        return item

    def __getitem__(self, name: str) -> CostItem:
        try:
            return self.items[name]
        except KeyError:
            raise InvalidInputError(f"no term {name!r}; terms are {list(self.items)}") from None


@dataclass(frozen=True)
class BoundCost:
    """A term of one bound problem with its per-node weights: (N + 1,) for a state term, (N,)
    for an input term."""

    name: str
    term: CostTerm
    node_weights: Array


class LqApproximation(NamedTuple):
    """Dynamics Jacobians and the quadratic cost model along a trajectory (node-weighted)."""

    A: Array  # (N, nx, nx)
    B: Array  # (N, nx, nu)
    lx: Array  # (N + 1, nx)
    lxx: Array  # (N + 1, nx, nx)
    lu: Array  # (N, nu)
    luu: Array  # (N, nu, nu)
    cost: float


class OcpModel:
    """The OCP of one robot: dynamics, horizon kinematics and the named terms; with a
    ``static_field`` (the site map's), the clearance from the site's static obstacles too."""

    def __init__(
        self, robot: RobotModel, settings: MpcSettings, static_field: StaticField | None = None
    ) -> None:
        self.robot = robot
        self.static_field = static_field
        self.settings = settings
        self.N = settings.nodes
        self.dt = settings.dt_s
        self.dynamics = KinematicDynamics(robot)
        self.kinematics = HorizonKinematics(robot)
        self.nx, self.nu = self.dynamics.nx, self.dynamics.nu
        s = settings
        nb = self.dynamics.nb
        r = np.full(self.nu, s.input_weight_arm)
        r[: nb - 1] = s.input_weight_base_linear
        r[nb - 1] = s.input_weight_base_yaw
        # Node weights: dt on the running nodes, 1 on the terminal node; state constraints act
        # from node 1 on (x0 is fixed).
        N, dt = self.N, self.dt
        self._running = np.full(N + 1, dt)
        self._running[N] = 0.0
        self._terminal = np.zeros(N + 1)
        self._terminal[N] = 1.0
        self._after_first = np.full(N + 1, dt)
        self._after_first[0] = 0.0
        self._input = np.full(N, dt)
        for a in (self._running, self._terminal, self._after_first, self._input):
            a.setflags(write=False)
        self.costs = CostStack()
        # The tracking terms' residual weights and terminal weight come with each reference
        # (bind); the model's entries name them and hold their place in the evaluation order.
        self._ee_tracking = self.costs.add("ee_tracking", EeTracking(), 1.0, 1.0)
        self._base_tracking = self.costs.add("base_tracking", BasePoseTracking(), 1.0, 1.0)
        self._obstacles: CostItem | None = None
        self.costs.add("input", InputRegularization(r), 1.0)
        if robot.has_arm and s.posture_weight > 0.0:
            w = np.zeros(self.nx)
            w[3:] = s.posture_weight
            self.costs.add("posture", PostureRegularization(home_configuration(robot), w), 1.0)
        lim_b = RelaxedBarrier(
            s.limit_barrier.mu, s.limit_barrier.delta, s.limit_barrier.activation
        )
        col_b = RelaxedBarrier(
            s.collision_barrier.mu, s.collision_barrier.delta, s.collision_barrier.activation
        )
        lim = robot.limits
        if s.use_joint_limits and np.any(np.isfinite(lim.lower)):
            self.costs.add(
                "joint_limits",
                joint_limits(lim.lower, lim.upper, s.joint_limit_margin_rad, lim_b),
                1.0,
                nodes="after_first",
            )
        if s.use_input_limits:
            self.costs.add("input_limits", input_limits(self.dynamics.u_max, lim_b), 1.0)
            wheel_b = RelaxedBarrier(
                s.wheel_barrier.mu, s.wheel_barrier.delta, s.wheel_barrier.activation
            )
            self.costs.add(
                "wheel_speed_limits",
                wheel_speed_limits(robot.base, self.dynamics.n_arm, wheel_b),
                1.0,
            )
        if s.use_self_collision and robot.has_arm:
            sb = s.self_collision_barrier
            self.self_collision = SelfCollision(
                self.kinematics,
                s.self_collision_margin_m,
                RelaxedBarrier(sb.mu, sb.delta, sb.activation),
            )
            self.costs.add("self_collision", self.self_collision, 1.0, nodes="after_first")
        if s.use_obstacles:
            self._obstacles = self.costs.add(
                "obstacles",
                ObstacleClearance(self.kinematics, s.obstacle_margin_m, col_b),
                1.0,
                nodes="after_first",
            )
        self.static_clearance: StaticClearance | None = None
        if s.use_static_obstacles and static_field is not None:
            self.static_clearance = StaticClearance(
                self.kinematics, static_field, s.obstacle_margin_m, col_b
            )
            self.costs.add("static_obstacles", self.static_clearance, 1.0, nodes="after_first")

    def node_times(self, t0: float) -> Array:
        return np.asarray(t0 + self.dt * np.arange(self.N + 1), dtype=np.float64)

    def bind(
        self,
        t0: float,
        x0: ArrayLike,
        reference: Reference,
        obstacles: SphereObstacles | None = None,
    ) -> HorizonProblem:
        """The problem of one MPC step starting at ``t0`` [s] from ``x0``."""
        x = self.robot.check_q(x0)
        if reference.has_ee and not self.robot.has_arm:
            raise InvalidInputError(
                f"{self.robot.name} has no arm: give a base_target reference, not an ee_target"
            )
        times = self.node_times(float(t0))
        ee = reference.ee_at(times)
        base_ref = reference.base_at(times)
        if base_ref is not None:
            base_ref[:, 2] = yaw_reference_near(base_ref[:, 2], float(x[2]))
        obs = obstacles if obstacles is not None else SphereObstacles.empty()
        return HorizonProblem(
            model=self,
            times=times,
            x0=x,
            ee_p_ref=None if ee is None else ee[0],
            ee_rot_ref=None if ee is None else ee[1],
            base_ref=base_ref,
            obstacle_c=obs.at(times),
            obstacle_r=obs.radii,
            costs=self._bound_costs(reference, obs),
        )

    def _bound_costs(
        self, reference: Reference, obstacles: SphereObstacles
    ) -> tuple[BoundCost, ...]:
        """The terms of one problem in the model's order: a tracking term only with its target
        (weighted as the reference asks), the obstacle term only with obstacles."""
        w = reference.weights
        bound: list[BoundCost] = []
        for item in self.costs.items.values():
            term, terminal_weight = item.term, item.terminal_weight
            if item is self._ee_tracking:
                if not reference.has_ee:
                    continue
                term = EeTracking(w.ee_position, w.ee_orientation)
                terminal_weight = w.terminal_factor
            elif item is self._base_tracking:
                if reference.base_target is None:
                    continue
                term = BasePoseTracking(w.base_position, w.base_yaw)
                terminal_weight = w.terminal_factor
            elif item is self._obstacles and obstacles.count == 0:
                continue
            bound.append(BoundCost(item.name, term, self.node_weights(item, terminal_weight)))
        return tuple(bound)

    def node_weights(self, item: CostItem, terminal_weight: float | None = None) -> Array:
        """Per-node weights of a term: weight x dt on running nodes (state constraints from node
        1 on), the terminal weight (the item's unless given) on the last node."""
        tw = item.terminal_weight if terminal_weight is None else terminal_weight
        if item.term.variable == "input":
            w = item.weight * self._input
        elif item.nodes == "after_first":
            w = item.weight * self._after_first
        else:
            w = item.weight * self._running + tw * self._terminal
        return np.asarray(w, dtype=np.float64)


@dataclass
class HorizonProblem:
    """One MPC step's problem: the model bound to start time, initial state, references and
    obstacles sampled at the node times, and the terms that apply with their node weights."""

    model: OcpModel
    times: Array
    x0: Array
    ee_p_ref: Array | None
    ee_rot_ref: Array | None
    base_ref: Array | None
    obstacle_c: Array
    obstacle_r: Array
    costs: tuple[BoundCost, ...]

    def __post_init__(self) -> None:
        # The kinematics of the last linearisation (its node 0 is x0), for callers to reuse.
        self.last_kinematics: KinematicsData | None = None

    @property
    def N(self) -> int:
        return self.model.N

    def cost_term(self, name: str) -> BoundCost:
        """The bound term named ``name``."""
        for c in self.costs:
            if c.name == name:
                return c
        raise InvalidInputError(
            f"no term {name!r} in this problem; its terms are {[c.name for c in self.costs]}"
        )

    def context(self, X: Array, U: Array, jacobians: bool) -> NodeContext:
        kin = self.model.kinematics.compute(X, jacobians=jacobians)
        return NodeContext(
            times=self.times,
            x=X,
            u=U,
            kin=kin,
            ee_p_ref=self.ee_p_ref,
            ee_rot_ref=self.ee_rot_ref,
            base_ref=self.base_ref,
            obstacle_c=self.obstacle_c,
            obstacle_r=self.obstacle_r,
        )

    def rollout(self, U: Array) -> Array:
        """States (N + 1, nx) from x0 under inputs U (N, nu), without feedback."""
        return self.model.dynamics.rollout(self.x0, U, self.model.dt)

    def cost(self, X: Array, U: Array) -> float:
        ctx = self.context(X, U, jacobians=False)
        return self.cost_of(ctx)

    def cost_of(self, ctx: NodeContext) -> float:
        total = 0.0
        for c in self.costs:
            total += float(c.node_weights @ c.term.value(ctx))
        return total

    def term_costs(self, X: Array, U: Array) -> dict[str, float]:
        """The weighted cost of each term of the problem."""
        ctx = self.context(X, U, jacobians=False)
        return {c.name: float(c.node_weights @ c.term.value(ctx)) for c in self.costs}

    def approximate(self, X: Array, U: Array) -> LqApproximation:
        """Dynamics Jacobians and the Gauss-Newton quadratic cost model around (X, U)."""
        m = self.model
        ctx = self.context(X, U, jacobians=True)
        self.last_kinematics = ctx.kin
        A, B = m.dynamics.linearize(X[:-1], U, m.dt)
        lx = np.zeros((self.N + 1, m.nx))
        lxx = np.zeros((self.N + 1, m.nx, m.nx))
        lu = np.zeros((self.N, m.nu))
        luu = np.zeros((self.N, m.nu, m.nu))
        total = 0.0
        for c in self.costs:
            q = c.term.quadratic(ctx)
            if is_zero(q):
                continue
            w = c.node_weights
            total += float(w @ q.value)
            if c.term.variable == "input":
                lu += w[:, None] * q.gradient
                luu += w[:, None, None] * q.hessian
            else:
                lx += w[:, None] * q.gradient
                lxx += w[:, None, None] * q.hessian
        return LqApproximation(A, B, lx, lxx, lu, luu, total)
