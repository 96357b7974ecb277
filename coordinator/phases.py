"""The phase machine of a cooperative carry, pure: observations in, goals and transitions out.

    approach -> pre_grasp -> grasp (squeeze) -> lift -> carry -> place -> release -> retreat -> done
    any active phase -> held (a robot lost or in fault) -> resumed (reassigned) or failed
    any active phase -> failed (timeout, grasp lost), with a reason

    >>> res = start_task(plan, now=0.0)                     # doctest: +SKIP
    >>> send(res.goals)                                      # one Goal per robot
    >>> res = step(plan, res.state, observations, config)    # every tick (e.g. 20 Hz)
    >>> send(res.goals); publish(res.transitions)

Each phase has a measured success criterion (:func:`evaluate`, a function of the
:class:`Observations`), a timeout (:class:`PhaseConfig`) and a failure reason.

| phase | goal sent on entry | success |
|---|---|---|
| approach | ee -> staging (``staging_offset_m`` short of the pre-grasp), ``arrive_at`` = the schedule | every ee within the coarse tolerance of its staging pose |
| pre_grasp | ee -> pre-grasp, fine, every robot on one timed profile (``staging_motion_s``) | every ee within the fine tolerance (all aligned together) |
| grasp | ee -> grasp (flat: -> the face, pressing on it with ``squeeze_force_n``); two-finger: the open fingers reach round the edge pressing lightly (``pinch_reach_n``), then the arm holds and the gripper closes in force mode; pinch (one robot): the open fingers reach round the object, position only, then the same | flat: every ee laterally aligned on its face, pressing with at least ``squeeze_min_force_n``, at or past its face (a pair on opposite faces: together, the box between them within ``grasp_shift_tolerance_m`` of where it was seen); two-finger: at the edge (or stopped, pressing, on one of its faces), then finger effort >= 0.9 ``grip_force`` with the fingers not closed on themselves (``gripper_closed_rad``); pinch: the same, within the fine tolerance of its grasp |
| lift | trajectory ``T_obj(tau) T_grasp`` (two-finger: each arm pressing ``pinch_hold_n`` along its approach) | ``tau`` at the end of the lift and the box height confirmed (perception, else contact) |
| carry | trajectory | ``tau`` at the end of the move and the box at the goal (x, y, yaw) |
| place | trajectory | ``tau`` at the end and the box height at the place height |
| release | two-finger, pinch: gripper opens; flat: ee backs off ``release_backoff_m`` | gripper open / ee backed off |
| retreat | ee -> pre-grasp of the placed box | every ee within the coarse tolerance (pinch: the fine one, the fingers out) |

While the box is held (lift, carry, place) the nominal time ``tau`` advances by the time-scaling
law of :func:`coordinator.carry.advance_tau`, so the slowest robot holds the box back, and each
step sends a fresh trajectory window. A grasp that stretches by more than ``max_stretch_m``, or a
two-finger grip whose effort drops, fails the task ("grasp lost"). A box the pads do not bear
once it should be off the floor ("box not held": the robots' measured lift loads; a one-robot
pinch's fingers closed on themselves) is grasped
again from the pre-grasp while it is where it was grasped (at most ``max_regrasps`` times),
else the task fails.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from common.description import GRIPPER_FINGER_RANGE_RAD, GRIPPER_PADS_MEET_RAD
from common.errors import InvalidInputError
from common.messages import PRESS_SLACK_M, Goal, GoalKind, GripperCommand, RobotMode
from common.se3 import check_se3, log3, planar_pose, pose_to_xyzquat, wrap_angle
from coordinator.carry import (
    CarryLimits,
    CarryTrajectory,
    TimeScaling,
    advance_tau,
    ee_reference_window,
    grasp_distances,
    grasp_stretch_m,
    object_from_grasps,
    plan_carry,
)
from coordinator.grasps import GraspPose, Strategy, closes_gripper

Array = NDArray[np.float64]


class Phase(enum.StrEnum):
    PENDING = "pending"
    APPROACH = "approach"
    PRE_GRASP = "pre_grasp"
    GRASP = "grasp"
    LIFT = "lift"
    CARRY = "carry"
    PLACE = "place"
    RELEASE = "release"
    RETREAT = "retreat"
    DONE = "done"
    FAILED = "failed"
    HELD = "held"


SEQUENCE: tuple[Phase, ...] = (
    Phase.APPROACH,
    Phase.PRE_GRASP,
    Phase.GRASP,
    Phase.LIFT,
    Phase.CARRY,
    Phase.PLACE,
    Phase.RELEASE,
    Phase.RETREAT,
)
TERMINAL = frozenset({Phase.DONE, Phase.FAILED})
#: Phases in which the robots hold the box.
HOLDING = frozenset({Phase.GRASP, Phase.LIFT, Phase.CARRY, Phase.PLACE})
#: Phases that move the held box along the carry trajectory.
CARRYING = frozenset({Phase.LIFT, Phase.CARRY, Phase.PLACE})
#: Where a task resumes after a coordinator restart or a resolved hold: alignment needs a fresh
#: synchronized approach; once the box is held, its phase is re-planned from where the box is.
RESUME_PHASE: dict[Phase, Phase] = {
    Phase.PENDING: Phase.PENDING,
    Phase.APPROACH: Phase.APPROACH,
    Phase.PRE_GRASP: Phase.APPROACH,
    Phase.GRASP: Phase.GRASP,
    Phase.LIFT: Phase.LIFT,
    Phase.CARRY: Phase.CARRY,
    Phase.PLACE: Phase.PLACE,
    Phase.RELEASE: Phase.RELEASE,
    Phase.RETREAT: Phase.RETREAT,
    Phase.HELD: Phase.HELD,
    Phase.DONE: Phase.DONE,
    Phase.FAILED: Phase.FAILED,
}


def parse_phase(name: str) -> Phase:
    try:
        return Phase(name)
    except ValueError:
        raise InvalidInputError(
            f"phase {name!r} is not known; phases are {[p.value for p in Phase]}"
        ) from None


def resume_phase(phase: Phase | str) -> Phase:
    """The last safe phase to resume a task from, given the phase it was in."""
    return RESUME_PHASE[parse_phase(str(phase))]


def _default_timeouts() -> dict[Phase, float]:
    return {
        Phase.APPROACH: 120.0,
        Phase.PRE_GRASP: 20.0,
        Phase.GRASP: 20.0,
        Phase.LIFT: 30.0,
        Phase.CARRY: 240.0,
        Phase.PLACE: 30.0,
        Phase.RELEASE: 15.0,
        Phase.RETREAT: 30.0,
    }


@dataclass(frozen=True)
class PhaseConfig:
    """Tolerances [m, rad], efforts [N m], timeouts [s]. The approach's timeout counts from the
    scheduled arrival, the others' from phase entry."""

    timeouts_s: Mapping[Phase, float] = field(default_factory=_default_timeouts)
    coarse_tolerance_m: float = 0.05
    coarse_tolerance_rad: float = 0.15
    fine_tolerance_m: float = 0.01
    fine_tolerance_rad: float = 0.05
    contact_tolerance_rad: float = 0.25
    contact_tolerance_m: float = 0.05
    squeeze_effort_min: float = 0.3
    #: The force each end effector is asked to press on its face with in a flat grasp [N]...
    squeeze_force_n: float = 20.0
    #: ... and the least it must report (an agent presses with what its joints can add to
    #: holding the arm up; a Gen3 Lite reaching a face centre 0.13 m above the floor has about
    #: 9 N left on its shoulder): two pads of friction 1.5 (rubber on cardboard; the
    #: simulator's pads) with 8 N hold 2.4 kg, more than the heaviest box the demo draws.
    squeeze_min_force_n: float = 8.0
    #: A flat grasp by a pair on opposite faces is judged by the pair: the box between them may
    #: sit this far along the approach from where perception put it (one pad meets its face
    #: early and pushes the box to the other) [m] ...
    grasp_shift_tolerance_m: float = 0.05
    #: ... and the pads may have closed in this much further than the squeeze, or stopped this
    #: much short of the faces, for the box's width as perceived (lidar fits are good to about
    #: 2 cm a side) [m].
    grasp_width_tolerance_m: float = 0.04
    #: Pads still short of the faces together once every press has settled, pressing, stand
    #: on a box wider than it was seen (a lidar fit of a side seen obliquely comes out short):
    #: up to this much together [m] (each agent engages at most 5 cm short of its face).
    grasp_wider_max_m: float = 0.10
    #: From the pre-grasp to the faces in a flat grasp [s] (the pre-grasp offset, 0.05 m).
    grasp_motion_s: float = 2.0
    #: ... and after it, the time within which every press has settled (the agents ramp over
    #: 0.5 s from contact) [s].
    squeeze_settle_s: float = 1.5
    #: The approach ends this far short of each pre-grasp, along the approach [m], where every
    #: robot waits for the last one; the pre-grasp phase then brings them all the rest of the
    #: way on one timed profile of ``staging_motion_s`` [s] from the same start, so they arrive
    #: together however late one came (a robot re-timed to wait had crept within tolerance of
    #: its pre-grasp seconds before a slowed partner).
    staging_offset_m: float = 0.04
    staging_motion_s: float = 1.5
    #: Within this of its staging pose [m] a robot has arrived there (tighter than the coarse
    #: tolerance: a robot still 5 cm out is still moving its base, and that slow part of the
    #: motion would fall into the synchronized stretch).
    staging_tolerance_m: float = 0.015
    #: During the approach a perceived box this far from the one the goals were made for [m,
    #: rad] moves the goals (re-sent): the staging criterion and the goals stay on one box. In
    #: the pre-grasp the box is not moved any more: the arms at its faces pull the lidars'
    #: views off it (by a few centimetres after every robot has reached its pre-grasp, which
    #: the criterion would then measure against and the goals never follow).
    approach_correction_m: float = 0.01
    approach_correction_rad: float = 0.02
    #: ... unless it is turned by more than this from the box the task was planned for [rad]:
    #: nobody touches the box before the grasp, and a lidar fit that takes a robot beside it
    #: for part of the box turns by up to a quarter turn. Aligned to the previous correction
    #: instead, one such fit would turn every later one, and the goals, by half a turn.
    approach_max_turn_rad: float = 0.35
    grip_force: float = 1.0
    #: A two-finger grasp's open fingers reach round the edge pressing this lightly along the
    #: approach [N]: pads that meet a face (the edge nearer, or to one side of, where it was
    #: seen) stop on it rather than push the box with the arm's stiffness (30-120 N), and the
    #: closing fingers push the gripper back to where both pads bear on the corner's faces.
    pinch_reach_n: float = 3.0
    #: ... with the force ruling along the approach this far either side of the grasp [m]: an
    #: edge nearer than seen stops the pads on a face without the arm's stiffness shoving the
    #: box (40-80 N when it ruled 1 cm short), and past one farther than seen the light press
    #: takes them on until the corner's faces wedge between the open pads (their inner faces
    #: touch them 8.6 mm deeper than the grasp). Perception's edges are good to about 2 cm.
    pinch_reach_slack_m: float = 0.03
    #: What a pinching arm presses along its approach from the lift on [N], force, not
    #: position, ruling along it. Squeezed, the corner's faces push the pads back out along the
    #: approach (a 90 degree wedge: about the squeeze itself); pressed less, friction alone
    #: holds them and the pads creep off the edge. Position-stiff instead, two arms whose
    #: localizations disagree by a centimetre fight over the rigid box.
    pinch_hold_n: float = 10.0
    #: A flat press's reach along the tool axis while the team holds the box (lift, carry,
    #: place) [m]: the squeeze, not the arm's position stiffness, rules that far either side of
    #: the reference. The bases do not hold their formation to a centimetre where the MPC's
    #: static barrier pushes one or the team turns: with 1 cm, bases 4-10 cm closer than
    #: planned raised the squeeze from 20 N to 47-78 N and the pads wedged the box out.
    held_press_slack_m: float = 0.03
    #: A gripper this far closed has nothing between its fingers: the pads meet just beyond.
    gripper_closed_rad: float = GRIPPER_PADS_MEET_RAD - 0.03
    #: Wide open around an edge: the pads' inner faces 0.0226 m off the tool axis
    #: (coordinator.grasps.PAD_INNER_HALF_GAP_M).
    gripper_open_rad: float = GRIPPER_FINGER_RANGE_RAD[0]
    gripper_open_tolerance_rad: float = 0.05
    release_backoff_m: float = 0.04
    height_tolerance_m: float = 0.02
    #: Placing, the box is down when an end effector stands this far above its lowering
    #: reference [m], none is more than ``touchdown_below_m`` below its own, and none descends
    #: (by ``touchdown_still_m``) for ``touchdown_s`` [s]: the floor stopped the box. Pads that
    #: slipped up the box's faces in the carry hold it higher than the grasp says, and the
    #: reference goes on below where the box can go; one robot's pads may have slipped and the
    #: other's not (5 cm and 1 cm: the time scaling then holds the reference for the lagging
    #: robot, and a place that waited for both would wait for its timeout). The agents' progress
    #: holds the reference at most ``TimeScaling.max_lead_s`` ahead of them, which near the end
    #: of the lowering is under 2 cm of height: at 0.025 m a box whose pads slipped 3.4 cm is
    #: never seen down (both ees stay 1.5-2 cm above references that go no lower).
    touchdown_m: float = 0.01
    touchdown_below_m: float = 0.01
    touchdown_s: float = 2.0
    touchdown_still_m: float = 0.005
    goal_tolerance_m: float = 0.05
    goal_tolerance_rad: float = 0.1
    max_stretch_m: float = 0.03
    stretch_sigmas: float = 3.0
    #: Held up (the lift's rise done, and the carry), the team's pads bear the box's weight:
    #: the robots' measured lift loads (from their joint efforts) summing to less than this [N]
    #: for ``unheld_s`` [s] say the box is not in the pads (it stayed on the floor or slipped
    #: out), and the task fails ("box not held") instead of carrying nothing. 3 N is about four
    #: sigma of two robots' load noise; a box under 0.3 kg is not told from none (0: off).
    held_load_min_n: float = 3.0
    unheld_s: float = 1.0
    #: A robot whose pads press on the box far harder than asked (its measured push above
    #: ``overpress_ratio`` times its goal's force and ``overpress_margin_n`` [N] over it) has the
    #: box between its pads, and its efforts' vertical reading is not the box's weight then
    #: (the arm fights a jolt of the formation and sags with it: 57 N where 20 N were asked read
    #: -22 N): the check waits for the press to settle.
    overpress_ratio: float = 1.5
    overpress_margin_n: float = 10.0
    #: A flat grasp's stretch beyond its limit is a lost grasp only when a pad's measured push
    #: has fallen under this share of its goal's force (a pad off its face presses nothing);
    #: with every pad pressing, the stretch is in the robots' localization.
    pressing_min_ratio: float = 0.5
    #: A box not held before it has gone anywhere (the box's nominal way so far within
    #: ``regrasp_travel_m`` [m] of where it was grasped: the robots still stand at it) is
    #: grasped again from the pre-grasp, at most ``max_regrasps`` times; else the task fails.
    max_regrasps: int = 2
    regrasp_travel_m: float = 0.05
    max_observation_age_s: float = 0.5
    #: While the box is lifted, carried or placed, a robot unheard for this long holds the task:
    #: its partner must not go on moving the box alone, and a stretch measured against its last,
    #: stale pose is no evidence of a lost grasp.
    held_box_observation_age_s: float = 0.3
    window_horizon_s: float = 2.0
    window_dt_s: float = 0.1
    #: A robot's planned transit to its staging pose (round the site's obstacles) is timed at
    #: this peak speed [m/s] and yaw rate [rad/s] of its base (the carry's quintic time
    #: scaling along the path), its samples ``transit_dt_s`` [s] apart. The MPC tracks the
    #: path node by node (a base path reference), a few centimetres off it at this speed.
    transit_speed_m_s: float = 0.4
    transit_yaw_rate_rad_s: float = 0.5
    transit_dt_s: float = 0.1
    carry_limits: CarryLimits = field(default_factory=CarryLimits)
    time_scaling: TimeScaling = field(default_factory=TimeScaling)

    def timeout_s(self, phase: Phase) -> float:
        return float(self.timeouts_s.get(phase, math.inf))


@dataclass(frozen=True)
class CarryPlan:
    """What a task is: ``robots[g]`` takes ``grasps[g]`` (object frame) of a box seen at
        ``T_world_obj`` (4, 4), to carry to ``goal_xy_yaw`` (x, y [m], yaw [rad]); placed at the
        centroid height it started at. ``carry_z_m``: the centroid's height in transit (default:
        start + ``CarryLimits.lift_height_m``). ``carry_path``: the box's planned path (K, 3) of
        x, y, yaw round the site's obstacles (:mod:`coordinator.planning`), which the carry
        follows; None: the straight line. ``transit_paths``: robot id -> its base's planned path (K, 3)
    from where it stood to its staging pose, for the robots whose straight approach is not clear
    (the others go straight, as without a map)."""

    task_id: str
    strategy: Strategy
    robots: tuple[str, ...]
    grasps: tuple[GraspPose, ...]
    T_world_obj: Array
    goal_xy_yaw: Array
    carry_z_m: float | None = None
    carry_path: Array | None = None
    transit_paths: Mapping[str, Array] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.robots) != len(self.grasps) or len(set(self.robots)) != len(self.robots):
            raise InvalidInputError(
                f"task {self.task_id!r}: robots {list(self.robots)} must be "
                f"distinct, one per grasp ({len(self.grasps)} grasps)"
            )
        check_se3(self.T_world_obj, "object pose")

    @property
    def start_z_m(self) -> float:
        return float(self.T_world_obj[2, 3])

    def grasp_of(self, robot_id: str) -> GraspPose:
        return self.grasps[self.robots.index(robot_id)]

    def with_robot(self, lost: str, spare: str) -> CarryPlan:
        """The same plan with ``spare`` taking ``lost``'s grasp."""
        if lost not in self.robots:
            raise InvalidInputError(
                f"robot {lost!r} is not in task {self.task_id!r} ({list(self.robots)})"
            )
        # The lost robot's transit goes with it: the spare has no stance of its own planned.
        paths = {r: p for r, p in self.transit_paths.items() if r != lost}
        return replace(
            self,
            robots=tuple(spare if r == lost else r for r in self.robots),
            transit_paths=paths,
        )


@dataclass(frozen=True)
class RobotObservation:
    """What the coordinator knows of one robot: its ee pose (4, 4) in the world, gripper, mode
    (RobotState's), and the reference time it has reached in the carry [s] (None: unknown)."""

    robot_id: str
    stamp: float
    ee_pose: Array
    gripper_position_rad: float = 0.0
    gripper_effort: float = 0.0
    mode: RobotMode | str = RobotMode.MOVING
    fault_reason: str = ""
    reached_tau: float | None = None
    ee_force_n: float = 0.0
    # 1 sigma of the ee's site position from the robot's localization (its pose covariance
    # carried out to the tool); 0 for an exact pose.
    position_sigma_m: float = 0.0
    # The upward force the tool exerts [N] (the weight it bears), measured from the joint
    # efforts; None: not measured.
    lift_load_n: float | None = None
    # The horizontal force the tool exerts [N] (a press's squeeze), measured likewise.
    push_load_n: float | None = None


def stretch_limit_m(cfg: PhaseConfig, robots: list[RobotObservation]) -> float:
    """How far the inter-grasp distance may drift before the grasp counts as lost: the
    configured limit plus ``stretch_sigmas`` of the robots' relative localization uncertainty
    (two estimates that disagree by centimetres move the distance computed from them, not the
    pads on the box)."""
    rel = math.sqrt(sum(r.position_sigma_m**2 for r in robots))
    return cfg.max_stretch_m + cfg.stretch_sigmas * rel


@dataclass(frozen=True)
class Observations:
    """Everything one step looks at. ``object_pose``: the fused box (4, 4) as of
    ``object_stamp``, or None; its yaw is only known modulo ``object_yaw_period_rad`` (pi for a
    box, pi / 2 for a square one: ``FusedObject.yaw_period_rad``) and is aligned to the task's
    frame. ``lost``: robots whose liveliness token went away. ``heard_s``: the newest sim time
    the observer has heard from anyone (the clock, any robot's state), if it knows: a robot is
    silent when it lags that, not the observer's own clock (an observer starved of the CPU
    hears everyone late, and its clock runs on)."""

    now: float
    robots: Mapping[str, RobotObservation]
    object_pose: Array | None = None
    object_stamp: float = -math.inf
    object_yaw_period_rad: float = math.pi
    lost: frozenset[str] = frozenset()
    heard_s: float | None = None


@dataclass(frozen=True)
class PhaseState:
    """The dynamic state of a task. ``T_world_obj``: the box pose the grasps refer to (tracked
    from perception until the box is held); ``arrive_at``: the synchronized arrival [s];
    ``carry``/``tau``/``last_step_at``: the carry trajectory and its nominal time [s];
    ``held_from``: the phase a hold interrupted; ``gripper_closing``: the grasp's second stage."""

    phase: Phase
    entered_at: float
    T_world_obj: Array
    arrive_at: float = 0.0
    reason: str = ""
    carry: CarryTrajectory | None = None
    tau: float = 0.0
    last_step_at: float = 0.0
    held_from: Phase | None = None
    gripper_closing: bool = False
    goal_seq: int = 0
    grip_distances: Mapping[str, float] | None = None
    #: The squeeze every robot holds the box with from the lift on [N] (0: ``squeeze_force_n``).
    squeeze_n: float = 0.0
    #: Placing: since when the end effectors have stood still with one of them above its
    #: lowering reference and none below its own (the box rests on the floor; see
    #: ``PhaseConfig.touchdown_m``), or None; and their heights then.
    touchdown_since: float | None = None
    touchdown_z: Mapping[str, float] | None = None
    #: The arrival the approach was first scheduled for [s]: its timeout counts from there, so
    #: a robot that stays a second late at every re-time cannot put the timeout off for ever.
    first_arrive_at: float | None = None
    #: From the lift on: how far along its approach each robot's pads hold the box from its
    #: planned grasp [m] (negative: short of the face, on a box wider than it was seen).
    grasp_shift_m: Mapping[str, float] | None = None
    #: Held up: since when the team's measured lift load has been under
    #: ``PhaseConfig.held_load_min_n``, or None.
    unheld_since: float | None = None
    #: How many times the box, not held, has been grasped again.
    regrasps: int = 0


def held_grasp(plan: CarryPlan, state: PhaseState | None, rid: str) -> Array:
    """``rid``'s tool in the box's frame (4, 4) where its pads hold the box: the planned grasp,
    moved along its approach by ``state.grasp_shift_m`` once the box is held."""
    g = plan.grasp_of(rid)
    shift = (state.grasp_shift_m or {}).get(rid, 0.0) if state is not None else 0.0
    if shift == 0.0:
        return g.T_obj_grasp
    T = g.T_obj_grasp.copy()
    T[:3, 3] += shift * g.approach_obj
    return T


@dataclass(frozen=True)
class Transition:
    task_id: str
    from_phase: Phase
    to_phase: Phase
    stamp: float
    reason: str

    def as_dict(self) -> dict[str, object]:
        return {
            "task_id": self.task_id,
            "from": self.from_phase.value,
            "to": self.to_phase.value,
            "stamp": self.stamp,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class Criterion:
    """Whether a phase's criterion is met, and a human-readable ``detail`` of why (for events
    and logs; no branch reads it). ``close_grippers``: a two-finger grasp has every end
    effector at its edge, and the grippers close next."""

    met: bool
    detail: str
    close_grippers: bool = False


@dataclass(frozen=True)
class StepResult:
    """The new state, the goals to send now (robot id -> Goal; empty: nothing new), the
    transitions taken, the criterion as evaluated, and metrics to log (``stretch_m``, ``tau``,
    ``rate``)."""

    state: PhaseState
    goals: dict[str, Goal]
    transitions: tuple[Transition, ...]
    criterion: Criterion
    metrics: dict[str, float] = field(default_factory=dict)


# --- poses and errors ----------------------------------------------------------------------


def _pose_error(T: Array, T_ref: Array) -> tuple[float, float]:
    return (
        float(np.linalg.norm(T[:3, 3] - T_ref[:3, 3])),
        float(np.linalg.norm(log3(T_ref[:3, :3].T @ T[:3, :3]))),
    )


def _within(
    errs: Mapping[str, tuple[float, float]], tol_m: float, tol_rad: float, what: str
) -> Criterion:
    bad = {r: e for r, e in errs.items() if e[0] > tol_m or e[1] > tol_rad}
    worst = max(errs.values(), key=lambda e: e[0], default=(0.0, 0.0))
    if bad:
        r, e = next(iter(bad.items()))
        return Criterion(
            False,
            f"{r} is {e[0]:.3f} m / {e[1]:.3f} rad from its {what} "
            f"(tolerance {tol_m} m / {tol_rad} rad)",
        )
    return Criterion(
        True, f"every ee within {tol_m} m / {tol_rad} rad of its {what} (worst {worst[0]:.3f} m)"
    )


#: The end-effector targets of a plan's grasps (:func:`_targets`).
Target = Literal["pregrasp", "staging", "grasp", "contact", "release"]


def _targets(
    plan: CarryPlan,
    T_world_obj: Array,
    which: Target,
    cfg: PhaseConfig,
    state: PhaseState | None = None,
) -> dict[str, Array]:
    """Each robot's ``which`` tool pose for the box at ``T_world_obj``; the contact and the
    release where the pads hold the box (:func:`held_grasp`, with ``state``)."""
    out = {}
    for rid, g in zip(plan.robots, plan.grasps, strict=True):
        if which == "pregrasp":
            T = g.T_obj_pregrasp
        elif which == "staging":
            T = g.T_obj_pregrasp.copy()
            T[:3, 3] -= cfg.staging_offset_m * g.approach_obj
        elif which == "grasp":
            # Flat: the pads on the face; the squeeze is a force (the goals' ee_force_n).
            T = g.T_obj_grasp
        elif which == "contact":
            T = held_grasp(plan, state, rid)
        else:  # release
            T = held_grasp(plan, state, rid).copy()
            T[:3, 3] -= cfg.release_backoff_m * g.approach_obj
        out[rid] = T_world_obj @ T
    return out


def align_yaw(T: Array, T_ref: Array, period_rad: float = math.pi) -> Array:
    """``T`` turned about its own z by the multiple of ``period_rad`` (the box's symmetry) that
    brings its yaw closest to ``T_ref``'s: a perceived box keeps the grasps' frame."""
    yaw = math.atan2(T[1, 0], T[0, 0])
    yaw_ref = math.atan2(T_ref[1, 0], T_ref[0, 0])
    k = round(wrap_angle(yaw_ref - yaw) / period_rad)
    if k == 0:
        return np.asarray(T, dtype=float)
    return np.asarray(T, dtype=float) @ planar_pose(0.0, 0.0, k * period_rad)


def _object_estimate(
    plan: CarryPlan,
    obs: Observations,
    cfg: PhaseConfig,
    reference: Array,
    in_hand: bool = False,
    state: PhaseState | None = None,
) -> tuple[Array, str]:
    """Box pose from fresh perception (yaw aligned to ``reference``), else from the end
    effectors (contact), else ``reference`` when some robot is not observed.

    ``in_hand``: the robots hold the box, so contact comes first. Their arms and bases then
    hide much of it from the lidars, and a fit of what is left can be off by centimetres or
    turned; the end effectors put it exactly where the grasps are."""
    observed = all(r in obs.robots for r in plan.robots)
    if in_hand and observed:
        return _from_contact(plan, obs, state), "contact"
    if obs.object_pose is not None and obs.now - obs.object_stamp <= cfg.max_observation_age_s:
        T = np.asarray(obs.object_pose, dtype=float)
        return align_yaw(T, reference, obs.object_yaw_period_rad), "perception"
    if not observed:
        return reference, "plan"
    return _from_contact(plan, obs), "contact"


def _from_contact(plan: CarryPlan, obs: Observations, state: PhaseState | None = None) -> Array:
    ee = {r: obs.robots[r].ee_pose for r in plan.robots}
    grasps = {r: held_grasp(plan, state, r) for r in plan.robots}
    return object_from_grasps(ee, grasps)


def placed_pose(plan: CarryPlan) -> Array:
    """(4, 4) pose of the box placed at the goal."""
    x, y, yaw = (float(v) for v in plan.goal_xy_yaw)
    return planar_pose(x, y, yaw, plan.start_z_m)


# --- criteria ------------------------------------------------------------------------------


def evaluate(plan: CarryPlan, state: PhaseState, obs: Observations, cfg: PhaseConfig) -> Criterion:
    """The success criterion of ``state.phase`` on ``obs`` (every robot of the plan observed)."""
    ph = state.phase
    ee = {r: np.asarray(obs.robots[r].ee_pose, dtype=float) for r in plan.robots}
    if ph in (Phase.APPROACH, Phase.RETREAT, Phase.PRE_GRASP):
        tgt = _targets(
            plan, state.T_world_obj, "staging" if ph == Phase.APPROACH else "pregrasp", cfg
        )
        errs = {r: _pose_error(ee[r], tgt[r]) for r in plan.robots}
        if ph == Phase.PRE_GRASP:
            return _within(errs, cfg.fine_tolerance_m, cfg.fine_tolerance_rad, "pre-grasp")
        if ph == Phase.APPROACH:
            return _within(errs, cfg.staging_tolerance_m, cfg.coarse_tolerance_rad, "staging pose")
        if plan.strategy == "pinch":
            # Backed out all the way: the open fingers straddled the object a moment ago.
            return _within(errs, cfg.fine_tolerance_m, cfg.coarse_tolerance_rad, "pre-grasp")
        return _within(errs, cfg.coarse_tolerance_m, cfg.coarse_tolerance_rad, "pre-grasp")
    if ph == Phase.GRASP:
        return _grasp_criterion(plan, state, obs, ee, cfg)
    if ph in (Phase.LIFT, Phase.CARRY, Phase.PLACE):
        return _carry_criterion(plan, state, obs, cfg)
    if ph == Phase.RELEASE:
        if closes_gripper(plan.strategy):
            limit = cfg.gripper_open_rad + cfg.gripper_open_tolerance_rad
            closed = [r for r in plan.robots if obs.robots[r].gripper_position_rad > limit]
            if closed:
                pos = obs.robots[closed[0]].gripper_position_rad
                return Criterion(
                    False, f"{closed[0]} gripper at {pos:.2f} rad, not open (<= {limit:.2f})"
                )
            return Criterion(True, "every gripper open")
        tgt = _targets(plan, state.T_world_obj, "release", cfg, state)
        errs = {r: _pose_error(ee[r], tgt[r]) for r in plan.robots}
        return _within(errs, cfg.coarse_tolerance_m, cfg.coarse_tolerance_rad, "release pose")
    return Criterion(ph == Phase.DONE, f"phase {ph.value} has no criterion")


def _opposite_pair(plan: CarryPlan) -> bool:
    """Two flat grasps on opposite faces (approaches opposite)."""
    if plan.strategy != "flat" or len(plan.robots) != 2:
        return False
    a, b = (plan.grasp_of(r).approach_obj for r in plan.robots)
    return float(np.dot(a, b)) < -0.99


def _grasp_criterion(
    plan: CarryPlan, state: PhaseState, obs: Observations, ee: Mapping[str, Array], cfg: PhaseConfig
) -> Criterion:
    contact = _targets(plan, state.T_world_obj, "contact", cfg)
    pair = _opposite_pair(plan)
    alongs: dict[str, float] = {}
    wider = 0.0  # how much wider than seen the pads found the box [m]
    for rid in plan.robots:
        g = plan.grasp_of(rid)
        a = state.T_world_obj[:3, :3] @ g.approach_obj
        d = ee[rid][:3, 3] - contact[rid][:3, 3]
        along = float(d @ a)
        lateral = float(np.linalg.norm(d - along * a))
        rot = _pose_error(ee[rid], contact[rid])[1]
        # Pressing on a face, the contact torque tilts the wrist a little; the face, not the
        # wrist, keeps the pads flat on it.
        # The same for where on the face the pads sit: a few centimetres off its centre hold
        # just as well (friction keeps them from sliding there once they press).
        # A pinch closes on the edge wherever the pads straddle it: a wrist turned a few degrees by
        # a pad resting on a face holds as well, but pads beside the edge close on one face.
        flat = plan.strategy == "flat"
        tol_rad = cfg.contact_tolerance_rad
        tol_m = cfg.contact_tolerance_m if flat else cfg.fine_tolerance_m
        if lateral > tol_m or rot > tol_rad:
            return Criterion(
                False,
                f"{rid} is {lateral:.3f} m / {rot:.3f} rad off its grasp "
                f"(tolerance {tol_m} m / {tol_rad} rad)",
            )
        alongs[rid] = along
        if pair:
            continue  # judged below, by the pair
        # Open pads that reached for the edge and stopped, pressing, on a face are at it: the
        # edge is nearer than seen, and closing brings the other pad onto its face.
        on_face = plan.strategy == "two-finger" and obs.robots[rid].ee_force_n > 0.0
        if along < -cfg.fine_tolerance_m and not on_face:
            return Criterion(
                False,
                f"{rid} is {-along:.3f} m short of its "
                f"{'face' if plan.strategy == 'flat' else 'edge'}",
            )
        if plan.strategy == "flat" and along > g.squeeze_depth_m + cfg.fine_tolerance_m:
            return Criterion(
                False, f"{rid} is {along:.3f} m past its face: the box moved or gave way"
            )
    if pair:
        # The box is rigid: what the pads have closed in beyond the faces together is the
        # squeeze (and the perception's error of the width); half their difference is how far
        # the box sits from where perception put it.
        ra, rb = plan.robots
        closed = alongs[ra] + alongs[rb]
        shift = (alongs[ra] - alongs[rb]) / 2
        depth = plan.grasp_of(ra).squeeze_depth_m + plan.grasp_of(rb).squeeze_depth_m
        # The pads' positions come from two localized estimates: their disagreement along the
        # grasp line adds to perception's error of the width.
        width_tol = cfg.grasp_width_tolerance_m + cfg.stretch_sigmas * math.sqrt(
            obs.robots[ra].position_sigma_m ** 2 + obs.robots[rb].position_sigma_m ** 2
        )
        if closed < -width_tol:
            # Pads that stop short of the faces seen press on a box wider than it was seen:
            # once every press has settled, a pad pressing on nothing would have moved on.
            settled = obs.now - state.entered_at >= cfg.grasp_motion_s + cfg.squeeze_settle_s
            if not settled or -closed > cfg.grasp_wider_max_m:
                return Criterion(
                    False,
                    f"{ra} and {rb} are {-closed:.3f} m short of their faces together "
                    f"(tolerance {width_tol:.3f} m"
                    + (f", {cfg.grasp_wider_max_m} m once settled)" if settled else ")"),
                )
            wider = -closed
        if closed > depth + width_tol:
            return Criterion(
                False,
                f"{ra} and {rb} closed in {closed:.3f} m past their faces: the box gave way "
                f"or a pad slipped off it",
            )
        if abs(shift) > cfg.grasp_shift_tolerance_m:
            return Criterion(
                False,
                f"the box between {ra} and {rb} is {abs(shift):.3f} m from where it was seen "
                f"(tolerance {cfg.grasp_shift_tolerance_m} m): it was pushed",
            )
    if plan.strategy == "flat":
        # An agent ramps its press up over half a second once its pads touch: the squeeze is
        # confirmed at the force asked, or, for an arm whose joints allow less, at what it
        # presses with once the ramp is long over. (The lift takes the weakest one as the
        # squeeze every robot holds the box with: taken mid-ramp it was too weak to hold.)
        settled = obs.now - state.entered_at >= cfg.grasp_motion_s + cfg.squeeze_settle_s
        for rid in plan.robots:
            pressing = obs.robots[rid].ee_force_n
            if pressing < cfg.squeeze_min_force_n or (
                pressing < 0.95 * cfg.squeeze_force_n and not settled
            ):
                return Criterion(
                    False,
                    f"{rid} presses with {pressing:.1f} N of at least "
                    f"{cfg.squeeze_min_force_n:.0f} N: squeeze not confirmed",
                )
        forces = ", ".join(f"{r} {obs.robots[r].ee_force_n:.1f} N" for r in plan.robots)
        found = f"; the box is {wider:.3f} m wider than seen" if wider > 0.0 else ""
        return Criterion(True, f"every ee pressing on its face ({forces}){found}")
    if not state.gripper_closing:
        return Criterion(False, "every ee at its edge; closing the grippers", close_grippers=True)
    for rid in plan.robots:
        o = obs.robots[rid]
        if o.gripper_position_rad >= cfg.gripper_closed_rad:
            return Criterion(
                False,
                f"{rid} gripper closed to {o.gripper_position_rad:.2f} rad "
                f">= {cfg.gripper_closed_rad:.2f}: nothing between the fingers",
            )
        # The gripper's effort builds as its target closes past the pads: lifting before it has
        # built up would take the box's weight with part of the squeeze.
        need = max(cfg.squeeze_effort_min, 0.9 * cfg.grip_force)
        if o.gripper_effort < need:
            return Criterion(
                False,
                f"{rid} finger effort {o.gripper_effort:.2f} N m < "
                f"{need:.2f}: squeeze not confirmed",
            )
    return Criterion(True, "every gripper squeezing its edge")


def _segment_end(traj: CarryTrajectory, phase: Phase) -> float:
    d = traj.durations_s
    return {Phase.LIFT: d[0], Phase.CARRY: d[0] + d[1]}.get(phase, traj.duration_s)


def carry_segment_end(traj: CarryTrajectory) -> float:
    """The nominal time [s] at which the carry's move ends (the place starts)."""
    return _segment_end(traj, Phase.CARRY)


def reroute(
    plan: CarryPlan,
    state: PhaseState,
    obs: Observations,
    now: float,
    reason: str,
    config: PhaseConfig | None = None,
) -> StepResult:
    """The carry taken up along ``plan.carry_path`` (planned again round something in the
    way) from where the box is now: a new trajectory from the box in hand, still carrying."""
    cfg = config or PhaseConfig()
    if state.phase != Phase.CARRY:
        return StepResult(state, {}, (), Criterion(False, f"no reroute in {state.phase.value}"))
    return _enter(plan, replace(state, carry=None), Phase.CARRY, now, reason, obs, cfg)


def hold_in_place(
    plan: CarryPlan, state: PhaseState, obs: Observations, config: PhaseConfig | None = None
) -> StepResult:
    """The carry stopped where it is, the box held: every robot's reference stays at the
    trajectory's present pose (its time does not advance). A robot lost or in fault holds the
    task, and a grasp that stretches or loosens, or a box the pads no longer bear, fails it, as
    on the move."""
    cfg = config or PhaseConfig()
    now = obs.now
    if state.phase != Phase.CARRY or state.carry is None:
        return StepResult(state, {}, (), Criterion(False, f"no hold in {state.phase.value}"))
    stopped = check_robots(plan, state, obs, cfg)
    if stopped is None and all(r in obs.robots for r in plan.robots):
        stopped = check_grasp(plan, state, obs, cfg)
        if stopped is None:
            state, stopped = _check_held(plan, state, obs, cfg, {})
    if stopped is not None:
        return stopped
    new = replace(state, last_step_at=now, goal_seq=state.goal_seq + 1)
    goals = _trajectory_goals(plan, new, now, 0.0, cfg)
    return StepResult(new, goals, (), Criterion(False, "held where it is: the path is blocked"))


def _carry_criterion(
    plan: CarryPlan, state: PhaseState, obs: Observations, cfg: PhaseConfig
) -> Criterion:
    traj = state.carry
    if traj is None:
        return Criterion(False, "no carry trajectory")
    end = _segment_end(traj, state.phase)
    if state.phase == Phase.PLACE and state.touchdown_since is not None:
        held_up = obs.now - state.touchdown_since
        if held_up >= cfg.touchdown_s:
            return Criterion(
                True,
                f"box down: an end effector {cfg.touchdown_m} m or more above its lowering "
                f"reference, none below its own, all still for {held_up:.1f} s (the floor "
                "stopped it: the pads hold it higher than the grasp says)",
            )
    if state.tau < end - 1e-9:
        return Criterion(False, f"tau {state.tau:.2f} s of {end:.2f} s")
    target = traj.pose(end)
    # Held between the robots, the box is where their end effectors hold it: the lidars see
    # what the robots leave of it, and a fit of that jumps by decimetres between sweeps.
    T, source = _object_estimate(plan, obs, cfg, target, in_hand=True)
    if state.phase == Phase.CARRY:
        dxy = float(np.linalg.norm(T[:2, 3] - target[:2, 3]))
        dyaw = abs(
            wrap_angle(math.atan2(T[1, 0], T[0, 0]) - math.atan2(target[1, 0], target[0, 0]))
        )
        ok = dxy <= cfg.goal_tolerance_m and dyaw <= cfg.goal_tolerance_rad
        return Criterion(
            ok,
            f"box {dxy:.3f} m / {dyaw:.3f} rad from the goal ({source}; "
            f"tolerance {cfg.goal_tolerance_m} m / {cfg.goal_tolerance_rad} rad)",
        )
    dz = float(T[2, 3] - target[2, 3])
    ok = abs(dz) <= cfg.height_tolerance_m
    what = "lift" if state.phase == Phase.LIFT else "place"
    return Criterion(
        ok,
        f"box height {T[2, 3]:.3f} m, {what} height {target[2, 3]:.3f} m "
        f"({source}; tolerance {cfg.height_tolerance_m} m)",
    )


# --- goals ---------------------------------------------------------------------------------


def _goal_id(plan: CarryPlan, state: PhaseState, rid: str) -> str:
    return f"{plan.task_id}-{state.phase.value}-{state.goal_seq}-{rid}"[:64]


def _ee_goals(
    plan: CarryPlan,
    state: PhaseState,
    targets: Mapping[str, Array],
    tol_m: float,
    tol_rad: float,
    arrive_at: float = 0.0,
    gripper: GripperCommand | None = None,
    force_n: float = 0.0,
    slack_m: float = PRESS_SLACK_M,
) -> dict[str, Goal]:
    return {
        r: Goal(
            stamp=max(0.0, state.entered_at),
            goal_id=_goal_id(plan, state, r),
            kind=GoalKind.EE,
            ee_pose=pose_to_xyzquat(targets[r]),
            arrive_at=arrive_at,
            tolerance_m=tol_m,
            tolerance_rad=tol_rad,
            gripper=gripper,
            ee_force_n=force_n,
            press_slack_m=slack_m,
        )
        for r in plan.robots
    }


def _hold_goals(
    plan: CarryPlan,
    state: PhaseState,
    robots: tuple[str, ...],
    gripper: GripperCommand | None = None,
) -> dict[str, Goal]:
    return {
        r: Goal(
            stamp=max(0.0, state.entered_at),
            goal_id=_goal_id(plan, state, r),
            kind=GoalKind.HOLD,
            gripper=gripper,
        )
        for r in robots
    }


def _trajectory_goals(
    plan: CarryPlan, state: PhaseState, now: float, rate: float, cfg: PhaseConfig
) -> dict[str, Goal]:
    assert state.carry is not None
    grasps = {r: held_grasp(plan, state, r) for r in plan.robots}
    times, poses = ee_reference_window(
        state.carry,
        grasps,
        state.tau,
        now,
        rate,
        cfg.window_horizon_s,
        cfg.window_dt_s,
        tau_max=_segment_end(state.carry, state.phase),
    )
    return {
        r: Goal(
            stamp=max(0.0, now),
            goal_id=_goal_id(plan, state, r),
            kind=GoalKind.TRAJECTORY,
            traj_times=times,
            traj_poses=poses[r],
            tolerance_m=cfg.coarse_tolerance_m,
            tolerance_rad=cfg.coarse_tolerance_rad,
            ee_force_n=_squeeze_force(plan, cfg, state),
            press_slack_m=cfg.held_press_slack_m if plan.strategy == "flat" else PRESS_SLACK_M,
        )
        for r in plan.robots
    }


def _squeeze_force(plan: CarryPlan, cfg: PhaseConfig, state: PhaseState | None = None) -> float:
    """What each end effector presses on the box with [N]: the squeeze asked in the grasp, and
    from the lift on the one every robot settled at (``PhaseState.squeeze_n``); a pinch's press
    against the corner's wedge (``pinch_hold_n``); nothing across an object pinched alone."""
    if plan.strategy == "pinch":
        return 0.0
    if plan.strategy != "flat":
        return cfg.pinch_hold_n
    return state.squeeze_n if state is not None and state.squeeze_n > 0.0 else cfg.squeeze_force_n


def entry_goals(plan: CarryPlan, state: PhaseState, cfg: PhaseConfig) -> dict[str, Goal]:
    """The goals to send when ``state.phase`` starts (or to re-send, e.g. after a restart)."""
    ph = state.phase
    if ph == Phase.APPROACH:
        return _ee_goals(
            plan,
            state,
            _targets(plan, state.T_world_obj, "staging", cfg),
            cfg.coarse_tolerance_m,
            cfg.coarse_tolerance_rad,
            state.arrive_at,
        )
    if ph == Phase.PRE_GRASP:
        # Every robot from its staging pose to its pre-grasp on one profile: together. Open
        # grippers: a regrasp comes here from a closed pinch.
        return _ee_goals(
            plan,
            state,
            _targets(plan, state.T_world_obj, "pregrasp", cfg),
            cfg.fine_tolerance_m,
            cfg.fine_tolerance_rad,
            state.entered_at + cfg.staging_motion_s,
            gripper=GripperCommand(mode="position", value=cfg.gripper_open_rad)
            if closes_gripper(plan.strategy)
            else None,
        )
    if ph == Phase.GRASP:
        if closes_gripper(plan.strategy) and state.gripper_closing:
            # The arm holds where the pads reached, stiff: reaching on as they close, the
            # corner's faces would squeeze the pads out towards its edge.
            grip = GripperCommand(mode="force", value=cfg.grip_force)
            return _hold_goals(plan, state, plan.robots, grip)
        # Flat: the pads reach their faces together, on one timed profile, and press from then
        # on: a robot at its face early would push the box alone (away from its partner, or
        # off its pads).
        if plan.strategy == "flat":
            arrive, force_n, slack_m = (
                state.entered_at + cfg.grasp_motion_s,
                _squeeze_force(plan, cfg),
                PRESS_SLACK_M,
            )
        elif plan.strategy == "two-finger":
            arrive, force_n, slack_m = 0.0, cfg.pinch_reach_n, cfg.pinch_reach_slack_m
        else:
            # Across the object the open fingers straddle it: nothing to reach round, and a
            # light object pressed along the approach would slide away.
            arrive, force_n, slack_m = 0.0, 0.0, PRESS_SLACK_M
        return _ee_goals(
            plan,
            state,
            _targets(plan, state.T_world_obj, "grasp", cfg),
            cfg.fine_tolerance_m,
            cfg.fine_tolerance_rad,
            arrive,
            force_n=force_n,
            slack_m=slack_m,
        )
    if ph in (Phase.LIFT, Phase.CARRY, Phase.PLACE):
        return _trajectory_goals(plan, state, state.entered_at, 1.0, cfg)
    if ph == Phase.RELEASE:
        if closes_gripper(plan.strategy):
            cmd = GripperCommand(mode="position", value=cfg.gripper_open_rad)
            return {
                r: Goal(
                    stamp=max(0.0, state.entered_at),
                    goal_id=_goal_id(plan, state, r),
                    kind=GoalKind.GRIPPER,
                    gripper=cmd,
                )
                for r in plan.robots
            }
        return _ee_goals(
            plan,
            state,
            _targets(plan, state.T_world_obj, "release", cfg, state),
            cfg.coarse_tolerance_m,
            cfg.coarse_tolerance_rad,
        )
    if ph == Phase.RETREAT:
        return _ee_goals(
            plan,
            state,
            _targets(plan, state.T_world_obj, "pregrasp", cfg),
            cfg.coarse_tolerance_m,
            cfg.coarse_tolerance_rad,
        )
    if ph in (Phase.HELD, Phase.FAILED):
        return _hold_goals(plan, state, plan.robots)
    return {}


# --- transitions ---------------------------------------------------------------------------


def _enter(
    plan: CarryPlan,
    state: PhaseState,
    phase: Phase,
    now: float,
    reason: str,
    obs: Observations | None,
    cfg: PhaseConfig,
) -> StepResult:
    new = replace(
        state,
        phase=phase,
        entered_at=now,
        reason=reason,
        last_step_at=now,
        goal_seq=state.goal_seq + 1,
        gripper_closing=False,
        grip_distances=state.grip_distances if phase in CARRYING or phase == Phase.HELD else None,
        first_arrive_at=state.arrive_at if phase == Phase.APPROACH else state.first_arrive_at,
    )
    if (
        phase == Phase.LIFT
        and state.phase == Phase.GRASP
        and obs is not None
        and all(r in obs.robots for r in plan.robots)
    ):
        # The grasp as it closed is the stretch baseline: the pads settle wherever the box's
        # real faces are, a few millimetres from nominal.
        new = replace(
            new, grip_distances=grasp_distances({r: obs.robots[r].ee_pose for r in plan.robots})
        )
        if plan.strategy == "flat":
            # Pads pressing with unequal forces push the box towards the weaker one, and it
            # gives way: from the lift on, every robot presses with what the weakest one
            # reported (each arm adds to holding itself up only what its joints have left).
            weakest = min(obs.robots[r].ee_force_n for r in plan.robots)
            new = replace(
                new, squeeze_n=float(np.clip(weakest, cfg.squeeze_min_force_n, cfg.squeeze_force_n))
            )
    # A new carry trajectory when the lift starts from the grasp, or when there is none (a
    # restart); a hold that interrupted the carry resumes along the same one, where it was.
    if (phase == Phase.LIFT and state.phase != Phase.HELD) or (
        phase in CARRYING and state.carry is None
    ):
        T = (
            _object_estimate(plan, obs, cfg, state.T_world_obj, in_hand=True, state=new)[0]
            if obs is not None
            else state.T_world_obj
        )
        if (
            phase == Phase.LIFT
            and state.phase == Phase.GRASP
            and obs is not None
            and all(r in obs.robots for r in plan.robots)
        ):
            # The references from here on put the pads where they hold the box: on a box
            # wider than seen they stop short of the planned faces (open fingers, of an edge
            # nearer than seen), and a reference inside
            # the box would read as a lag that the carry's pace waits for. (T is the contact
            # estimate here: every robot observed, no shift yet.)
            shifts = {}
            for r in plan.robots:
                g = plan.grasp_of(r)
                planned = T @ g.T_obj_grasp
                a = T[:3, :3] @ g.approach_obj
                ee_r = np.asarray(obs.robots[r].ee_pose, float)
                shifts[r] = float((ee_r[:3, 3] - planned[:3, 3]) @ a)
            new = replace(new, grasp_shift_m=shifts)
        carry_z = (
            plan.carry_z_m
            if plan.carry_z_m is not None
            else plan.start_z_m + cfg.carry_limits.lift_height_m
        )
        traj = plan_carry(
            T,
            plan.goal_xy_yaw,
            cfg.carry_limits,
            place_z_m=plan.start_z_m,
            carry_z_m=carry_z,
            path_xy_yaw=plan.carry_path,
        )
        new = replace(new, carry=traj, tau=0.0, T_world_obj=T)
    if phase == Phase.RELEASE and state.carry is not None:
        x, y, z, yaw = state.carry.xyz_yaw(state.carry.duration_s)
        if (
            state.touchdown_since is not None
            and obs is not None
            and all(r in obs.robots for r in plan.robots)
        ):
            # Put down early (the floor stopped it): the box is where the pads hold it.
            new = replace(new, T_world_obj=_from_contact(plan, obs))
        else:
            new = replace(new, T_world_obj=planar_pose(float(x), float(y), float(yaw), float(z)))
    if phase == Phase.HELD:
        new = replace(new, held_from=state.phase)
    tr = Transition(plan.task_id, state.phase, phase, now, reason)
    return StepResult(new, entry_goals(plan, new, cfg), (tr,), Criterion(False, reason))


def start_task(
    plan: CarryPlan, now: float, arrive_at: float, config: PhaseConfig | None = None
) -> StepResult:
    """Enter the approach, with ``arrive_at`` from the synchronized schedule."""
    cfg = config or PhaseConfig()
    pending = PhaseState(Phase.PENDING, now, np.asarray(plan.T_world_obj, dtype=float), arrive_at)
    return _enter(plan, pending, Phase.APPROACH, now, f"assigned {list(plan.robots)}", None, cfg)


def restore(
    plan: CarryPlan,
    phase: Phase | str,
    now: float,
    arrive_at: float,
    obs: Observations | None = None,
    config: PhaseConfig | None = None,
) -> StepResult:
    """Restart a task from the store: enter :func:`resume_phase` of its last recorded phase,
    re-planned from ``obs`` (the box where it is now)."""
    cfg = config or PhaseConfig()
    target = resume_phase(phase)
    T = np.asarray(plan.T_world_obj, dtype=float)
    if target in (Phase.RELEASE, Phase.RETREAT):
        T = placed_pose(plan)
    elif obs is not None and target in HOLDING:
        T = _object_estimate(plan, obs, cfg, T, in_hand=target in CARRYING)[0]
    base = PhaseState(Phase.PENDING, now, np.asarray(T, dtype=float), arrive_at)
    if target in (Phase.PENDING, Phase.DONE, Phase.FAILED):
        return StepResult(
            replace(base, phase=target), {}, (), Criterion(False, "nothing to resume")
        )
    return _enter(
        plan, base, target, now, f"resumed from {parse_phase(str(phase)).value}", obs, cfg
    )


def retime(
    plan: CarryPlan,
    state: PhaseState,
    arrive_at: float,
    now: float,
    config: PhaseConfig | None = None,
) -> StepResult:
    """A re-timed schedule: new approach goals with the new ``arrive_at`` (no-op past approach)."""
    cfg = config or PhaseConfig()
    if state.phase != Phase.APPROACH:
        return StepResult(state, {}, (), Criterion(False, f"no re-time in {state.phase.value}"))
    new = replace(state, arrive_at=arrive_at, goal_seq=state.goal_seq + 1)
    return StepResult(new, entry_goals(plan, new, cfg), (), Criterion(False, "re-timed"))


def hold(
    plan: CarryPlan, state: PhaseState, now: float, reason: str, config: PhaseConfig | None = None
) -> StepResult:
    cfg = config or PhaseConfig()
    if state.phase in TERMINAL or state.phase == Phase.HELD:
        return StepResult(state, {}, (), Criterion(False, state.reason))
    return _enter(plan, state, Phase.HELD, now, reason, None, cfg)


def fail(
    plan: CarryPlan, state: PhaseState, now: float, reason: str, config: PhaseConfig | None = None
) -> StepResult:
    cfg = config or PhaseConfig()
    if state.phase in TERMINAL:
        return StepResult(state, {}, (), Criterion(False, state.reason))
    return _enter(plan, state, Phase.FAILED, now, reason, None, cfg)


def resume_hold(
    plan: CarryPlan,
    state: PhaseState,
    now: float,
    arrive_at: float,
    reason: str,
    config: PhaseConfig | None = None,
) -> StepResult:
    """Leave a hold with ``plan`` (e.g. :meth:`CarryPlan.with_robot` for a spare). A hold that
    interrupted the box being held cannot take a new robot mid-grasp: it goes back through the
    approach only if nothing is held, else it resumes its phase with the same robots."""
    cfg = config or PhaseConfig()
    if state.phase != Phase.HELD or state.held_from is None:
        raise InvalidInputError(f"task {plan.task_id!r} is in {state.phase.value}, not held")
    target = resume_phase(state.held_from)
    if target in HOLDING or target in (Phase.RELEASE, Phase.RETREAT):
        pass  # same robots; the box was held: resume that phase
    else:
        target = Phase.APPROACH
    new = replace(state, arrive_at=arrive_at)
    return _enter(plan, new, target, now, reason, None, cfg)


def check_robots(
    plan: CarryPlan, state: PhaseState, obs: Observations, config: PhaseConfig | None = None
) -> StepResult | None:
    """The task held if one of its robots is lost, in fault, or unobserved for longer than
    ``max_observation_age_s`` (``held_box_observation_age_s`` with the box off the floor; a
    step that waits for it before that); None if all are well."""
    cfg = config or PhaseConfig()
    now = obs.now
    heard = now if obs.heard_s is None else min(now, obs.heard_s)
    for rid in plan.robots:
        o = obs.robots.get(rid)
        if rid in obs.lost:
            return _enter(plan, state, Phase.HELD, now, f"robot {rid} lost", obs, cfg)
        if o is not None and o.mode == RobotMode.FAULT:
            return _enter(
                plan,
                state,
                Phase.HELD,
                now,
                f"robot {rid} in fault: {o.fault_reason or 'no reason given'}",
                obs,
                cfg,
            )
        limit = (
            min(cfg.held_box_observation_age_s, cfg.max_observation_age_s)
            if state.phase in (Phase.LIFT, Phase.CARRY, Phase.PLACE)
            else cfg.max_observation_age_s
        )
        if o is None or heard - o.stamp > limit:
            age = "never seen" if o is None else f"{heard - o.stamp:.2f} s behind the newest news"
            if now - state.entered_at > limit:
                return _enter(plan, state, Phase.HELD, now, f"robot {rid} silent ({age})", obs, cfg)
            return StepResult(state, {}, (), Criterion(False, f"waiting for {rid} ({age})"))
    return None


def ee_poses(plan: CarryPlan, obs: Observations) -> dict[str, Array]:
    return {r: obs.robots[r].ee_pose for r in plan.robots}


def check_grasp(
    plan: CarryPlan,
    state: PhaseState,
    obs: Observations,
    cfg: PhaseConfig,
    metrics: dict[str, float] | None = None,
) -> StepResult | None:
    """The held box's grasp checked (every robot observed): the task failed when it stretched
    by more than its limit or a two-finger grip's effort dropped, else None (``stretch_m`` in
    ``metrics``)."""
    now = obs.now
    ee = ee_poses(plan, obs)
    grasp_map = {r: held_grasp(plan, state, r) for r in plan.robots}
    # Resumed without a baseline (a coordinator restart): the grasp as it is now.
    base = state.grip_distances if state.grip_distances is not None else grasp_distances(ee)
    stretch = grasp_stretch_m(ee, grasp_map, base)
    if metrics is not None:
        metrics["stretch_m"] = stretch
    limit = stretch_limit_m(cfg, [obs.robots[r] for r in plan.robots])
    if stretch > limit and not _pads_press(plan, obs, cfg):
        return _enter(
            plan,
            state,
            Phase.FAILED,
            now,
            f"grasp lost: inter-grasp distance off by {stretch:.3f} m > {limit:.3f} m "
            f"({cfg.max_stretch_m} m and {cfg.stretch_sigmas:g} sigma of localization)",
            obs,
            cfg,
        )
    if closes_gripper(plan.strategy):
        weak = [r for r in plan.robots if obs.robots[r].gripper_effort < cfg.squeeze_effort_min / 2]
        if weak:
            return _enter(
                plan,
                state,
                Phase.FAILED,
                now,
                f"grasp lost: {weak[0]} finger effort {obs.robots[weak[0]].gripper_effort:.2f} N m",
                obs,
                cfg,
            )
    return None


def _pads_press(plan: CarryPlan, obs: Observations, cfg: PhaseConfig) -> bool:
    """Whether every flat pad still presses on its face (measured push at least
    ``pressing_min_ratio`` of its goal's force): then the box is rigid between them and their
    distance has not stretched, whatever the robots' localization says (a scan match's jump of
    a few centimetres moves one robot's estimate, not its pads). False for a pinch, or
    without a measurement."""
    if plan.strategy != "flat":
        return False
    for r in plan.robots:
        o = obs.robots[r]
        if o.push_load_n is None or o.ee_force_n <= 0.0:
            return False
        if o.push_load_n < cfg.pressing_min_ratio * o.ee_force_n:
            return False
    return True


def _overpressed(o: RobotObservation, cfg: PhaseConfig) -> bool:
    """Whether ``o``'s pads press far harder than its goal asks (``overpress_ratio``)."""
    asked = o.ee_force_n
    return (
        o.push_load_n is not None
        and asked > 0.0
        and o.push_load_n > max(cfg.overpress_ratio * asked, asked + cfg.overpress_margin_n)
    )


def _check_held(
    plan: CarryPlan,
    state: PhaseState,
    obs: Observations,
    cfg: PhaseConfig,
    metrics: dict[str, float],
) -> tuple[PhaseState, StepResult | None]:
    """Whether the team bears the box's weight once it should be off the floor (the lift's rise
    done, and the carry): ``state`` with ``unheld_since`` updated, and, when the team has borne
    less than ``held_load_min_n`` for ``unheld_s``, the task back at the pre-grasp to grasp the
    box again (``max_regrasps``, while it is where it was grasped) or failed."""
    loads = [obs.robots[r].lift_load_n for r in plan.robots]
    up = state.phase == Phase.CARRY or (
        state.phase == Phase.LIFT
        and state.carry is not None
        and state.tau >= _segment_end(state.carry, Phase.LIFT) - 1e-9
    )
    held = state if state.unheld_since is None else replace(state, unheld_since=None)
    if cfg.held_load_min_n <= 0.0 or not up or any(x is None for x in loads):
        return held, None
    if any(_overpressed(obs.robots[r], cfg) for r in plan.robots):
        return held, None
    borne = float(sum(x for x in loads if x is not None))
    metrics["borne_n"] = borne
    empty: list[str] = []
    if plan.strategy == "pinch":
        # One light object's weight is within the load's noise: the fingers tell instead,
        # closed on themselves with nothing between them.
        empty = [
            r for r in plan.robots if obs.robots[r].gripper_position_rad >= cfg.gripper_closed_rad
        ]
        if not empty:
            return held, None
    elif borne >= cfg.held_load_min_n:
        return held, None
    since = state.unheld_since if state.unheld_since is not None else obs.now
    state = replace(state, unheld_since=since)
    if obs.now - since < cfg.unheld_s:
        return state, None
    each = ", ".join(f"{r} {x:.1f} N" for r, x in zip(plan.robots, loads, strict=True))
    why = (
        f"box not held: {empty[0]}'s fingers closed to "
        f"{obs.robots[empty[0]].gripper_position_rad:.2f} rad on nothing for "
        f"{obs.now - since:.1f} s"
        if plan.strategy == "pinch"
        else f"box not held: the pads bear {borne:.1f} N of it ({each}) for "
        f"{obs.now - since:.1f} s, under the {cfg.held_load_min_n:g} N a box in them weighs "
        "at least"
    )
    traj = state.carry
    assert traj is not None
    start = traj.pose(0.0)
    travel = float(np.linalg.norm(traj.pose(state.tau)[:2, 3] - start[:2, 3]))
    if state.regrasps < cfg.max_regrasps and travel <= cfg.regrasp_travel_m:
        # Where the pads closed on it (the contact estimate the lift started from): a box
        # that did not rise with them is still there, and the lidars' view of it with the arms
        # at its faces is off by centimetres. The pre-grasp takes the pads off it and back.
        again = replace(
            state,
            T_world_obj=start,
            carry=None,
            tau=0.0,
            grasp_shift_m=None,
            squeeze_n=0.0,
            unheld_since=None,
            touchdown_since=None,
            touchdown_z=None,
            regrasps=state.regrasps + 1,
        )
        n = again.regrasps
        return again, _enter(
            plan,
            again,
            Phase.PRE_GRASP,
            obs.now,
            f"{why}; grasping it again ({n} of {cfg.max_regrasps})",
            obs,
            cfg,
        )
    if state.regrasps:
        why += f" (after {state.regrasps} regrasps)"
    elif travel > cfg.regrasp_travel_m:
        why += f" ({travel:.2f} m on its way: not where it was grasped)"
    return state, _enter(plan, state, Phase.FAILED, obs.now, why, obs, cfg)


def step(
    plan: CarryPlan, state: PhaseState, obs: Observations, config: PhaseConfig | None = None
) -> StepResult:
    """One tick: check robots, evaluate the phase's criterion, advance or time out."""
    cfg = config or PhaseConfig()
    now = obs.now
    if state.phase in TERMINAL or state.phase in (Phase.HELD, Phase.PENDING):
        return StepResult(state, {}, (), Criterion(state.phase == Phase.DONE, state.reason))
    waiting = check_robots(plan, state, obs, cfg)
    if waiting is not None:
        return waiting
    goals: dict[str, Goal] = {}
    metrics: dict[str, float] = {}
    if state.phase in (Phase.LIFT, Phase.CARRY, Phase.PLACE) and state.carry is not None:
        carry = state.carry
        lost = check_grasp(plan, state, obs, cfg, metrics)
        if lost is not None:
            return lost
        state, dropped = _check_held(plan, state, obs, cfg, metrics)
        if dropped is not None:
            return dropped
        ee = ee_poses(plan, obs)
        if state.grip_distances is None:
            state = replace(state, grip_distances=grasp_distances(ee))
        refs = {r: carry.pose(state.tau) @ held_grasp(plan, state, r) for r in plan.robots}
        errors = {
            r: float(np.linalg.norm(np.asarray(ee[r])[:3, 3] - refs[r][:3, 3])) for r in plan.robots
        }
        reached: dict[str, float] = {}
        for r in plan.robots:
            rt = obs.robots[r].reached_tau
            if rt is not None:
                reached[r] = rt
        tau, rate = advance_tau(
            state.tau,
            max(0.0, now - state.last_step_at),
            carry,
            errors,
            reached or None,
            cfg.time_scaling,
        )
        # The reference waits at the end of its phase's segment until the phase's criterion
        # is met (the box confirmed at its lift height before the carry goes anywhere).
        tau = min(tau, _segment_end(carry, state.phase))
        if state.phase == Phase.PLACE:
            z = {r: float(np.asarray(ee[r])[2, 3]) for r in plan.robots}
            above_each = [z[r] - float(refs[r][2, 3]) for r in plan.robots]
            above, lowest = max(above_each), min(above_each)
            since, z0 = state.touchdown_since, state.touchdown_z
            if above < cfg.touchdown_m or lowest < -cfg.touchdown_below_m:
                since, z0 = None, None
            elif (
                since is None
                or z0 is None
                or any(z0[r] - z[r] > cfg.touchdown_still_m for r in plan.robots)
            ):
                since, z0 = now, z  # above the reference, and (again) standing still from now
            state = replace(state, touchdown_since=since, touchdown_z=z0)
            metrics["touchdown_above_m"] = above
            metrics["touchdown_lowest_m"] = lowest
        state = replace(state, tau=tau, last_step_at=now, goal_seq=state.goal_seq + 1)
        metrics.update(tau=tau, rate=rate)
        goals = _trajectory_goals(plan, state, now, rate, cfg)
    elif (
        state.phase == Phase.APPROACH
        and obs.object_pose is not None
        and now - obs.object_stamp <= cfg.max_observation_age_s
    ):
        seen = align_yaw(
            np.asarray(obs.object_pose, dtype=float), plan.T_world_obj, obs.object_yaw_period_rad
        )
        dp, dr = _pose_error(seen, state.T_world_obj)
        turned = _pose_error(seen, plan.T_world_obj)[1]
        if turned <= cfg.approach_max_turn_rad and (
            dp > cfg.approach_correction_m or dr > cfg.approach_correction_rad
        ):
            state = replace(state, T_world_obj=seen, goal_seq=state.goal_seq + 1)
            goals = entry_goals(plan, state, cfg)
    crit = evaluate(plan, state, obs, cfg)
    if (
        state.phase == Phase.GRASP
        and closes_gripper(plan.strategy)
        and not state.gripper_closing
        and crit.close_grippers
    ):
        state = replace(state, gripper_closing=True, goal_seq=state.goal_seq + 1)
        return StepResult(state, entry_goals(plan, state, cfg), (), crit, metrics)
    if crit.met:
        nxt = (
            SEQUENCE[SEQUENCE.index(state.phase) + 1]
            if state.phase != Phase.RETREAT
            else Phase.DONE
        )
        res = _enter(plan, state, nxt, now, crit.detail, obs, cfg)
        return replace(res, criterion=crit, metrics=metrics)
    start = (
        max(
            state.entered_at,
            state.arrive_at if state.first_arrive_at is None else state.first_arrive_at,
        )
        if state.phase == Phase.APPROACH
        else state.entered_at
    )
    timeout = cfg.timeout_s(state.phase)
    if now - start > timeout:
        return _enter(
            plan,
            state,
            Phase.FAILED,
            now,
            f"timeout in {state.phase.value} after "
            f"{now - state.entered_at:.1f} s (limit {timeout:.0f} s): {crit.detail}",
            obs,
            cfg,
        )
    return StepResult(state, goals, (), crit, metrics)
