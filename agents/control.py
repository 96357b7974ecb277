"""The agent's controller: an :class:`ActiveGoal` and peers' plans in, a :class:`ControlPlan` out,
by one step of the whole-body MPC (:mod:`agents.mpc`). Pure: no transport.

Peers' published plans become time-indexed sphere obstacles (each peer sphere grown by the
clearance to keep); a stale peer is a static set at its last state with a safety margin (the
node decides which). Between MPC updates the node applies the MPC's affine policy at the driver
rate through :meth:`ControlPlan.input_at`.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from agents.driver import DriverCommand
from agents.goals import MIN_JERK_PEAK_RATIO, ActiveGoal, path_remaining_m
from agents.mpc import (
    Mpc,
    MpcSettings,
    Policy,
    Reference,
    SampledPoses,
    SphereObstacles,
    StaticField,
    TrackingWeights,
)
from agents.settings import AgentSettings
from common.messages import MAX_EE_FORCE_N, GoalKind, GripperCommand
from common.mjcf import ARM_KP
from common.robot import RobotModel

log = logging.getLogger("comanip.agent")
Array = NDArray[np.float64]

# Speeds for the time-to-go estimate [m/s]: the rest of an untimed move past the horizon, and
# catching up with a timed reference that runs ahead.
NOMINAL_SPEED_M_S = 0.25
CATCH_UP_SPEED_M_S = 0.3
SOFT_BASE_WEIGHTS = TrackingWeights(base_position=2.0, base_yaw=0.5)
HELD_BASE_WEIGHTS = TrackingWeights(base_position=10.0, base_yaw=2.0)
# A differential base's transit is steered to be drivable (common.steering): it keeps to it as
# firmly as a held box's base does. On the soft weights the tool's pull swung it round in arcs
# (it cannot step sideways), 0.4 m off its way and into the box it was reaching for.
STEERED_BASE_WEIGHTS = HELD_BASE_WEIGHTS
PROGRESS_WINDOW_S = 1.5
# A press engages once the pads are this close to the face's reference, along and across the
# tool axis [m], and ramps its force up over this time [s], so a robot neither pushes with its
# pads still off target (friction would then hold them there) nor kicks the box.
CONTACT_ENGAGE_M = 0.012
# ... and this close across it [m]: once pressing, friction holds the pads where they are.
CONTACT_ENGAGE_LATERAL_M = 0.015
CONTACT_RAMP_S = 0.5
# A face nearer than its reference stops the pads short of it (a box estimate a few centimetres
# off, or a box the partner's press has pushed towards this robot before its own engaged):
# pads aligned across the tool axis, within this of the reference along it [m], standing still
# (slower than CONTACT_STILL_M_S along the axis) for CONTACT_STILL_S after the goal's profile
# has ended are on the face, and press.
CONTACT_REACH_M = 0.08
# ... and pads that push on something along the tool axis with this much more [N] than when
# the press's goal began (measured from the joints' efforts, whose bias with the arm's posture
# reached 75 N in free air: above their noise, below any squeeze) are on the face, wherever
# its reference is: the velocity command would otherwise drive them on into it, with tens of N.
CONTACT_FORCE_N = 5.0
CONTACT_STILL_M_S = 0.01
CONTACT_STILL_S = 0.3
GRAVITY_M_S2 = 9.81
# robot_spheres() lists the base footprint's three spheres first.
BASE_SPHERES = 3


def box_spheres(row: Array, max_radius_m: float = 0.15) -> tuple[Array, Array]:
    """Spheres inside a yaw-rotated box (x, y, z, yaw, length, width, height) whose union
    touches every face: radius r = min(width, height) / 2 (at most ``max_radius_m``), centres
    on a grid r apart, r in from the faces. The corners and edges are rounded off by r."""
    x, y, z, yaw, L, W, H = (float(v) for v in row)
    r = max(min(W, H, 2 * max_radius_m) / 2, 0.02)
    axes = []
    for half in (L / 2, W / 2, H / 2):
        span = max(half - r, 0.0)
        n = max(1, math.ceil(2 * span / r) + 1) if span > 1e-9 else 1
        axes.append(np.linspace(-span, span, n))
    gx, gy, gz = np.meshgrid(*axes, indexing="ij")
    local = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    c, s = math.cos(yaw), math.sin(yaw)
    world = np.stack(
        [
            x + c * local[:, 0] - s * local[:, 1],
            y + s * local[:, 0] + c * local[:, 1],
            z + local[:, 2],
        ],
        axis=1,
    )
    return world, np.full(len(world), r)


def press_headroom(tau: Array, gravity: Array, limit: Array) -> float:
    """The largest s >= 0 with ``|gravity + s tau| <= limit`` at every joint: how many times a
    press ``tau`` the joints can add to holding the arm up (0 when gravity alone is past a
    limit in the press's direction; inf when no joint limits it)."""
    s = math.inf
    for t, g, lim in zip(tau, gravity, limit, strict=True):
        if t > 1e-12:
            s = min(s, (lim - g) / t)
        elif t < -1e-12:
            s = min(s, (-lim - g) / t)
    return max(0.0, s)


def press_scale(tau: Array, gravity: Array, limit: Array) -> float:
    """The largest s in [0, 1] with ``|gravity + s tau| <= limit`` at every joint: how much of
    a press ``tau`` the joints can add to holding the arm up."""
    return min(1.0, press_headroom(tau, gravity, limit))


def held_torques(robot: RobotModel, q: Array, Jl: Array) -> Array:
    """What the arm's joints hold at ``q`` besides a press: the arm's own weight and the load
    it is rated for hanging from the tool (the share of the box it will lift; pressed to the
    limit before the lift, the shoulder would have nothing left for the box's weight and the
    pads would slide up its faces). ``Jl``: the tool's linear Jacobian over the arm (3, n)."""
    payload_n = robot.payload_kg * GRAVITY_M_S2
    return robot.gravity_torques(q)[3:] + Jl.T @ np.array([0.0, 0.0, payload_n])


def press_capacity_n(robot: RobotModel, q: Array, effort_fraction: float) -> float:
    """The largest push [N] along the tool's z the arm can add at ``q`` to holding itself and
    its rated load up, within ``effort_fraction`` of each joint's effort limit."""
    T = robot.fk(q)
    Jl = robot.jacobian(q)[:3, 3:]
    limit = effort_fraction * np.array([j.effort for j in robot.description.actuated_joints[3:]])
    return press_headroom(Jl.T @ T[:3, 2], held_torques(robot, q, Jl), limit)


@dataclass(frozen=True)
class PeerObstacle:
    robot_id: str
    plan_id: int
    times: Array  # (K,)
    centres: Array  # (K, S, 3)
    radii: Array  # (S,)


@dataclass(frozen=True)
class ControlPlan:
    ok: bool
    times: Array  # (N + 1,)
    states: Array  # (N + 1, nq)
    policy: Policy | None
    eta_s: float
    iterations: int
    solve_ms: float
    base_scale: Array  # (nu,) input scale applied on top of the policy (a degraded base)

    def input_at(self, t: float, q: Array) -> Array:
        assert self.policy is not None
        return self.policy.input(t, q) * self.base_scale


class Drive(Enum):
    """How the control loop drives the robot."""

    HOLD = "hold"  # base still, arm servos on their targets (a squeeze on a held box included)
    TRACK = "track"  # the plan's policy
    PRESS = "press"  # the plan's policy, with the hybrid force control of a pressing goal


@dataclass(frozen=True)
class DriveDecision:
    """What the command to the driver is, as decided by the supervisor."""

    drive: Drive
    gripper: GripperCommand | None
    goal: ActiveGoal | None = None  # the goal tracked (TRACK, PRESS)
    plan: ControlPlan | None = None  # the plan tracked (TRACK, PRESS)
    end_contact: bool = False  # no longer asked to press: the next press engages afresh
    dt_s: float = 0.0  # since the last pressing command (PRESS) [s]


class Controller:
    def __init__(
        self,
        robot: RobotModel,
        settings: AgentSettings,
        arm_stiffness: Array | None = None,
        static_field: StaticField | None = None,
    ) -> None:
        """``arm_stiffness``: the arm servos' position gains [N m/rad] (the hybrid force control
        keeps them out of the pressing direction); the description's servos by default.
        ``static_field``: the site map's, for the MPC to keep clear of its obstacles."""
        self.robot = robot
        self.settings = settings
        self.mpc = Mpc(
            robot,
            MpcSettings(
                horizon_s=settings.horizon_s,
                nodes=settings.horizon_nodes,
                iterations_per_step=settings.mpc_iterations,
                goal_position_tol_m=settings.goal_tolerance_m,
                goal_orientation_tol_rad=settings.goal_tolerance_rad,
                posture_weight=settings.mpc_posture_weight,
                use_static_obstacles=settings.mpc_static_obstacles,
            ),
            static_field,
        )
        nb = robot.base.twist_dim
        scale = np.ones(self.mpc.nu)
        scale[:nb] = settings.base_speed_scale
        self.base_scale = scale
        self._contact_target: Array | None = None
        self._engaged_at: float | None = None
        self._still_since: float | None = None
        self._last_along: tuple[float, float] | None = None  # (t, along) of the last command
        self._push_baseline: float | None = None  # measured push when the press's goal began
        self.press_force_n = 0.0
        self._scaled_logged = False
        self.arm_effort_nm = np.array([j.effort for j in robot.description.actuated_joints[3:]])
        self.arm_stiffness = np.asarray(
            ARM_KP if arm_stiffness is None else arm_stiffness, dtype=float
        )
        self._progress: dict[int, deque[tuple[float, float]]] = {}
        # The tool reference of the goal's own samples, built (and its poses checked) once per
        # goal rather than every cycle: (times, poses, reference).
        self._ee_reference: tuple[Array, Array, SampledPoses] | None = None

    def reset(self) -> None:
        self.mpc.reset()

    def command(
        self, decision: DriveDecision, t: float, q: Array, tool_force_n: Array | None = None
    ) -> DriverCommand:
        """The driver command for ``decision`` at time ``t`` [s] in configuration ``q``, with
        the force the tool exerts as measured (world axes [N]; None: not measured)."""
        if decision.end_contact:
            self.end_contact()
        nb = self.robot.base.twist_dim
        goal, plan, gripper = decision.goal, decision.plan, decision.gripper
        if decision.drive is Drive.HOLD or goal is None or plan is None:
            return DriverCommand(np.zeros(nb), np.zeros(0), gripper, hold_arm=True)
        u = plan.input_at(t, q)
        if decision.drive is Drive.PRESS:
            return self.contact_command(q, u, goal, t, gripper, decision.dt_s, tool_force_n)
        return DriverCommand(u[:nb], u[nb:] if self.robot.has_arm else np.zeros(0), gripper)

    def _press_along_tool_z(self, goal: ActiveGoal, t: float, q: Array) -> float:
        """Hybrid force / position: along the tool z axis the force rules, so the reference
        moves to where the end effector is and the MPC does not pull the pads back off the face
        they press on, nor drive them (and the base behind them) on into it. Past the reference
        as far as the goal's ``press_slack_m`` (beyond it a lost contact is caught); short of it
        as far as a press engages (``CONTACT_REACH_M``: a face nearer than seen, a box longer
        than perceived). The other directions track as usual. The offset [m] along each
        sample's tool z."""
        ref = goal.ee_at(t)
        assert ref is not None
        z = ref[:3, 2]
        slack = goal.goal.press_slack_m
        short = max(slack, CONTACT_REACH_M)
        return float(np.clip((self.robot.fk(q)[:3, 3] - ref[:3, 3]) @ z, -short, slack))

    def contact_command(
        self,
        q: Array,
        u: Array,
        goal: ActiveGoal,
        t: float,
        gripper: GripperCommand | None,
        dt: float,
        tool_force_n: Array | None = None,
    ) -> DriverCommand:
        """The command for a goal that presses (``ee_force_n``): a plain velocity command until
        the pads are in front of the face and within ``CONTACT_ENGAGE_M`` of it, or push on it
        with ``CONTACT_FORCE_N`` along the tool axis (``tool_force_n``, measured), then
        :meth:`press` with the force ramped up over ``CONTACT_RAMP_S`` (latched for the goal)."""
        nb = self.robot.base.twist_dim
        if self._engaged_at is None:
            # An ee goal on a timed profile presses once the pads are at its end, the face,
            # not at the profile's moving point on the way there.
            ref = goal.final_ee if goal.kind == GoalKind.EE else goal.ee_at(t)
            if ref is not None:
                e = self.robot.fk(q)[:3, 3] - ref[:3, 3]
                z = ref[:3, 2]
                along = float(e @ z)
                lateral = float(np.linalg.norm(e - along * z))
                blocked = self._blocked(t, along, lateral, goal)
                push = None if tool_force_n is None else float(np.asarray(tool_force_n) @ z)
                if self._push_baseline is None:
                    self._push_baseline = push
                pushing = (
                    push is not None
                    and self._push_baseline is not None
                    and along >= -CONTACT_REACH_M
                    and push - self._push_baseline >= CONTACT_FORCE_N
                )
                if pushing or (
                    lateral <= CONTACT_ENGAGE_LATERAL_M and (along >= -CONTACT_ENGAGE_M or blocked)
                ):
                    self._engaged_at = t
                    share = np.abs(self.robot.gravity_torques(q)[3:]) / self.arm_effort_nm
                    reach = float(np.hypot(*(ref[:2, 3] - q[:2])))
                    log.info(
                        "pressing with %.1f N at %.2f s%s (%.3f m along, %.3f m across the face's "
                        "reference; base %.3f m from it; the arm's weight takes %.0f %% of joint "
                        "%d's effort)",
                        goal.goal.ee_force_n,
                        t,
                        ", the pads pushing on the face" if pushing else "",
                        along,
                        lateral,
                        reach,
                        100 * float(np.max(share)),
                        int(np.argmax(share)) + 1,
                    )
        if self._engaged_at is None:
            return DriverCommand(u[:nb], u[nb:], gripper)
        ramp = float(np.clip((t - self._engaged_at) / CONTACT_RAMP_S, 0.0, 1.0))
        T = self.robot.fk(q)
        force = self._centred(goal, t, T, ramp * goal.goal.ee_force_n)
        return self.press(q, u, force, gripper, dt, T)

    def _centred(self, goal: ActiveGoal, t: float, T_tool: Array, force_n: float) -> float:
        """The press [N] with the centring spring about the pads' reference along the tool
        axis (``contact_centring_n_per_m``): more the farther short of it they are."""
        ref = goal.ee_at(t)
        if ref is None or force_n <= 0.0:
            return min(force_n, MAX_EE_FORCE_N)
        short = float((ref[:3, 3] - T_tool[:3, 3]) @ ref[:3, 2])
        k = self.settings.contact_centring_n_per_m
        hi = min(1.5 * force_n, MAX_EE_FORCE_N)
        return float(min(force_n + k * max(short, 0.0), hi))

    def _blocked(self, t: float, along: float, lateral: float, goal: ActiveGoal) -> bool:
        """Whether the pads stand still short of the face's reference, at its end (see
        CONTACT_REACH_M)."""
        last, self._last_along = self._last_along, (t, along)
        speed = (
            abs(along - last[1]) / (t - last[0]) if last is not None and t > last[0] else math.inf
        )
        if (
            lateral > CONTACT_ENGAGE_LATERAL_M
            or along < -CONTACT_REACH_M
            or t < goal.end_time
            or speed > CONTACT_STILL_M_S
        ):
            self._still_since = None
            return False
        if self._still_since is None:
            self._still_since = t
        return t - self._still_since >= CONTACT_STILL_S

    @property
    def pressing(self) -> bool:
        return self._engaged_at is not None

    def press(
        self,
        q: Array,
        u: Array,
        force_n: float,
        gripper: GripperCommand | None,
        dt: float,
        T_tool: Array | None = None,
    ) -> DriverCommand:
        """Hybrid force / position control of the arm: press the end effector along its tool z
        axis with ``force_n`` and follow the MPC's input ``u`` in every other direction.

        The arm takes joint position targets that integrate the MPC's joint rates (stiff
        tracking, as a velocity servo would), except along the force axis: there the targets
        stay level with the joints, and the feed-forward torques J' F push. So a face that
        stops the pads neither winds the servos up nor takes the squeeze away, and a base that
        moves under the arm is followed. ``dt``: the time since the last command [s];
        ``T_tool``: the tool pose at ``q``, if the caller has it."""
        robot, s = self.robot, self.settings
        nb = robot.base.twist_dim
        qa = q[3:]
        T = robot.fk(q) if T_tool is None else T_tool
        J = robot.jacobian(q)
        Jl = J[:3, 3:]
        z = T[:3, 2]
        tau = Jl.T @ (force_n * z)
        held = held_torques(robot, q, Jl)
        scale = press_scale(tau, held, s.contact_effort_fraction * self.arm_effort_nm)
        if scale < 1.0:
            tau = tau * scale  # the same direction, within every joint's limit
            if not self._scaled_logged:
                self._scaled_logged = True
                log.warning(
                    "press of %.1f N, the arm's weight and its payload exceed the joints' effort share: "
                    "pressing with %.1f N",
                    force_n,
                    force_n * scale,
                )
        self.press_force_n = force_n * scale
        prev = self._contact_target if self._contact_target is not None else qa
        dq = prev - qa + u[nb:] * max(dt, 0.0)
        # The servos turn a target offset dq into torques K dq, and those into a wrench at the
        # end effector. Its force along z is v . K dq with v = J^-1 (z, 0), the joint motion
        # that translates the tool along z alone. Taking K v out of dq leaves that force to
        # the feed-forward press alone (stiff servos would otherwise add or take tens of
        # newtons for a milliradian).
        try:
            v = np.linalg.solve(J[:, 3:], np.r_[z, 0.0, 0.0, 0.0])
        except np.linalg.LinAlgError:
            v = Jl.T @ z
        kv = self.arm_stiffness * v
        kk = float(kv @ kv)
        if kk > 1e-12:
            dq -= kv * (float(kv @ dq) / kk)
        # Scaled, not clipped joint by joint: clipping would turn dq off the plane it was
        # projected into, and its component along the force would pull the pads off the face
        # (or push them in) through the servos' stiffness, against the press.
        lead = float(np.max(np.abs(dq)))
        if lead > s.contact_max_lead_rad:
            dq *= s.contact_max_lead_rad / lead
        lo = robot.limits.lower[3:] + 1e-3
        hi = robot.limits.upper[3:] - 1e-3
        target = np.clip(qa + dq, lo, hi)
        self._contact_target = target
        # The driver re-levels the targets with the joints along kv at its own rate: the
        # joints read here are a command's latency old, and stiff servos turn a millimetre of
        # that along the press into tens of newtons.
        return DriverCommand(
            u[:nb],
            u[nb:],
            gripper,
            arm_position=target,
            arm_torque=tau,
            arm_compliance=kv if kk > 1e-12 else None,
        )

    def end_contact(self) -> None:
        """Forget the contact (the next press engages afresh, from the joints)."""
        self._contact_target = None
        self._engaged_at = None
        self._still_since = None
        self._last_along = None
        self._push_baseline = None
        self.press_force_n = 0.0

    def reference(self, goal: ActiveGoal, t: float, q: Array | None = None) -> Reference:
        ee = None
        if goal.ee_times is not None and goal.ee_poses is not None:
            poses = goal.ee_poses
            off = 0.0
            if goal.goal.ee_force_n > 0.0 and q is not None and self.pressing:
                off = self._press_along_tool_z(goal, t, q)
            if len(goal.ee_times) == 1:
                ee = poses[0].copy()
                ee[:3, 3] += off * ee[:3, 2]
            else:
                cached = self._ee_reference
                if cached is None or cached[0] is not goal.ee_times or cached[1] is not poses:
                    cached = (goal.ee_times, poses, SampledPoses(goal.ee_times, poses))
                    self._ee_reference = cached
                ee = cached[2].translated(off * poses[:, :3, 2]) if off else cached[2]
        base = None
        if goal.base_times is not None and goal.base_poses is not None:
            # The MPC's base target is one pose. A timed base goal leads it along its profile;
            # a base that follows a carried box takes its pose a little ahead.
            lead = 0.2 if goal.kind == GoalKind.TRAJECTORY else 0.5 * self.settings.horizon_s
            base = goal.base_at(t + lead)
            if goal.ee_in_base is not None:
                # A transit round obstacles: the base follows the path node by node, not one
                # pose ahead (which cuts its corners by the chord of the lead).
                path = (goal.base_times, goal.base_poses)
                differential = self.robot.base.kind == "differential"
                return Reference(
                    ee_target=ee,
                    base_target=goal.base_at(t),
                    weights=STEERED_BASE_WEIGHTS if differential else SOFT_BASE_WEIGHTS,
                    base_path=path,
                )
        if ee is not None and base is not None:
            # With an end-effector target, the base target is a preference that keeps the base
            # clear of what the arm works on, not a constraint on the arm. Holding something
            # (a trajectory that presses), the base keeps its place under the held object
            # more firmly: a base that drifts back stretches the arm, and the shoulder that
            # holds the stretched arm up has less left for the squeeze.
            held = goal.goal.ee_force_n > 0.0
            return Reference(
                ee_target=ee,
                base_target=base,
                weights=HELD_BASE_WEIGHTS if held else SOFT_BASE_WEIGHTS,
            )
        return Reference(ee_target=ee, base_target=base)

    def obstacles(
        self,
        peers: list[PeerObstacle],
        boxes: Array | None = None,
        partners: frozenset[str] = frozenset(),
    ) -> SphereObstacles:
        # Right of way breaks the symmetry of two robots avoiding each other head-on: a robot
        # keeps the extra ``peer_yield_m`` from every peer with a smaller id than its own.
        # The bases, which move fastest and carry the most momentum, are kept the extra
        # ``peer_base_clearance_m`` apart (the first BASE_SPHERES of a robot's spheres).
        # A partner on the same object (``partners``): its arm reaches the box from the other
        # side, as near as the box makes it; only its base is kept clear of, without yielding.
        own = self.settings.robot_id
        sets = []
        for p in peers:
            if not p.radii.size:
                continue
            centres, radii = p.centres, p.radii
            partner = p.robot_id in partners
            if partner:
                n = min(BASE_SPHERES, radii.size)
                centres, radii = centres[:, :n], radii[:n]
            extra = np.full(radii.size, self.settings.peer_obstacle_clearance_m)
            extra[: min(BASE_SPHERES, radii.size)] += self.settings.peer_base_clearance_m
            if p.robot_id < own and not partner:
                extra += self.settings.peer_yield_m
            sets.append(SphereObstacles(p.times, centres, radii + extra))
        if boxes is not None:
            for row in boxes:
                c, r = box_spheres(row)
                sets.append(SphereObstacles.static(c, r))
        return SphereObstacles.combine(sets)

    def plan(self, t: float, q: Array, goal: ActiveGoal, peers: list[PeerObstacle]) -> ControlPlan:
        boxes = goal.goal.avoid_boxes if goal.goal.avoid_boxes.shape[0] else None
        sol = self.mpc.step(
            t,
            q,
            self.reference(goal, t, q),
            self.obstacles(peers, boxes, frozenset(goal.goal.partners)),
        )
        ok = bool(np.all(np.isfinite(sol.inputs)) and np.all(np.isfinite(sol.states)))
        return ControlPlan(
            ok=ok,
            times=sol.times,
            states=sol.states,
            policy=sol.policy,
            eta_s=self.eta(goal, sol.times, sol.states, t),
            iterations=sol.iterations,
            solve_ms=sol.solve_ms,
            base_scale=self.base_scale,
        )

    def eta(self, goal: ActiveGoal, times: Array, states: Array, t: float) -> float:
        """Time to reach the goal [s].

        A timed goal (``arrive_at``, or a trajectory) ends at its end time if the robot keeps up
        with its reference; a lag behind the reference now adds the time to catch up at the
        catch-up speed. An untimed goal: the first predicted node within tolerance, or past the
        horizon the rest of the way at the nominal speed."""
        to_end = goal.end_time - t
        if to_end > 0.0:
            ref = self._reference_error(goal, states[0], t)
            # A few centimetres of lag behind a moving reference is tracking, not slipping.
            lag = max(0.0, ref - max(3 * goal.tolerance_m, 0.05))
            if lag <= 0.0:
                return to_end
            # Lagging: the rest of the way at the speed the robot has actually been closing
            # in on its target (a degraded robot does not know it is slow; its progress does),
            # on the min-jerk profile a re-timed goal will give it, whose peak is that speed: a
            # schedule re-timed to the mean speed asks for more than the robot has at the
            # profile's middle, and slips again, re-time after re-time.
            remaining = self._remaining(goal, states[0])
            speed = self._progress_speed(goal, remaining, t)
            return max(
                to_end + lag / CATCH_UP_SPEED_M_S,
                MIN_JERK_PEAK_RATIO * remaining / max(speed, 0.02),
            )
        errs = np.array([self._error(goal, q) for q in states])
        inside = np.flatnonzero(errs <= goal.tolerance_m)
        if inside.size:
            return float(times[inside[0]] - t)
        return float(times[-1] - t) + float(errs[-1]) / NOMINAL_SPEED_M_S

    def _progress_speed(self, goal: ActiveGoal, remaining: float, t: float) -> float:
        """How fast the distance to the goal has shrunk over the last second or so [m/s]."""
        h = self._progress.setdefault(id(goal), deque(maxlen=200))
        h.append((t, remaining))
        while len(h) > 2 and t - h[0][0] > PROGRESS_WINDOW_S:
            h.popleft()
        if len(self._progress) > 8:
            for k in list(self._progress)[:-4]:
                del self._progress[k]
        t0, r0 = h[0]
        return (r0 - remaining) / (t - t0) if t - t0 > 0.3 else CATCH_UP_SPEED_M_S

    def _reference_error(self, goal: ActiveGoal, q: Array, t: float) -> float:
        ee = goal.ee_at(t)
        if ee is not None:
            return float(np.linalg.norm(self.robot.fk(q)[:3, 3] - ee[:3, 3]))
        b = goal.base_at(t)
        if b is not None:
            return float(math.hypot(q[0] - b[0], q[1] - b[1]))
        return 0.0

    def _remaining(self, goal: ActiveGoal, q: Array) -> float:
        """How far the robot still has to go [m]: along its base's path when the goal has one
        (a transit round the site's obstacles), else straight to the goal."""
        if goal.base_poses is not None and len(goal.base_poses) >= 2:
            return path_remaining_m(goal.base_poses, q[:2])
        return self._error(goal, q)

    def _error(self, goal: ActiveGoal, q: Array) -> float:
        if goal.final_ee is not None:
            return float(np.linalg.norm(self.robot.fk(q)[:3, 3] - goal.final_ee[:3, 3]))
        if goal.final_base is not None:
            b = goal.final_base
            return float(math.hypot(q[0] - b[0], q[1] - b[1]))
        return 0.0
