"""Pressing on a face: the agent's hybrid force / position command (pure, real Pinocchio model)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.control import (
    CONTACT_FORCE_N,
    CONTACT_REACH_M,
    CONTACT_STILL_S,
    Controller,
    press_scale,
)
from agents.goals import GoalRejectedError, check_goal
from agents.settings import AgentSettings
from common.messages import Goal
from common.robot import home_configuration, load_robot
from common.se3 import pose_to_xyzquat

ROBOT = load_robot()
SETTINGS = AgentSettings(robot_id="d1")


@pytest.fixture(scope="module")
def controller() -> Controller:
    return Controller(ROBOT, SETTINGS)


def _press_goal(q: np.ndarray, force_n: float, offset_m: float = 0.0, slack_m: float = 0.01):
    """An ee goal at the current tool pose moved ``offset_m`` along the tool z axis."""
    T = ROBOT.fk(q)
    T[:3, 3] += offset_m * T[:3, 2]
    goal = Goal(
        stamp=0.0,
        goal_id="g",
        kind="ee",
        ee_pose=pose_to_xyzquat(T),
        ee_force_n=force_n,
        press_slack_m=slack_m,
    )
    return check_goal(goal, ROBOT, q, 0.0, ik_check=False), T


def _timed_goal(q: np.ndarray, offset_m: float, arrive_at: float = 2.0):
    """A pressing ee goal ``offset_m`` ahead along the tool z axis, on a timed profile that
    ends at ``arrive_at`` [s]."""
    T = ROBOT.fk(q)
    T[:3, 3] += offset_m * T[:3, 2]
    goal = Goal(
        stamp=0.0,
        goal_id="g",
        kind="ee",
        ee_pose=pose_to_xyzquat(T),
        ee_force_n=10.0,
        arrive_at=arrive_at,
    )
    return check_goal(goal, ROBOT, q, 0.0, ik_check=False)


def test_the_push_is_j_transpose_f_along_the_tool_axis(controller: Controller) -> None:
    q = home_configuration(ROBOT)
    u = np.zeros(ROBOT.nv)
    cmd = controller.press(q, u, 5.0, None, 0.01)
    J = ROBOT.jacobian(q)
    expected = J[:3, 3:].T @ (5.0 * ROBOT.fk(q)[:3, 2])
    assert cmd.arm_torque is not None and cmd.arm_position is not None
    np.testing.assert_allclose(cmd.arm_torque, expected, atol=1e-9)
    # With no motion asked for, the joints are told to stay where they are.
    np.testing.assert_allclose(cmd.arm_position, q[3:], atol=1e-12)


def test_a_push_beyond_the_effort_limits_is_scaled_down_not_bent(controller: Controller) -> None:
    q = home_configuration(ROBOT)
    cmd = controller.press(q, np.zeros(ROBOT.nv), 150.0, None, 0.01)
    assert cmd.arm_torque is not None
    limit = SETTINGS.contact_effort_fraction * np.array([10.0, 14.0, 10.0, 7.0, 7.0, 7.0])
    # Beside the arm's weight and its rated payload hanging from the tool, up to the limit.
    Jl = ROBOT.jacobian(q)[:3, 3:]
    held = ROBOT.gravity_torques(q)[3:] + Jl.T @ np.array([0.0, 0.0, ROBOT.payload_kg * 9.81])
    assert np.all(np.abs(held + cmd.arm_torque) <= limit + 1e-9)
    assert np.max(np.abs(held + cmd.arm_torque) / limit) == pytest.approx(1.0)
    full = ROBOT.jacobian(q)[:3, 3:].T @ (150.0 * ROBOT.fk(q)[:3, 2])
    cos = full @ cmd.arm_torque / np.linalg.norm(full) / np.linalg.norm(cmd.arm_torque)
    assert cos == pytest.approx(1.0)


def test_motion_is_integrated_except_along_the_force_axis(controller: Controller) -> None:
    q = home_configuration(ROBOT)
    u = np.zeros(ROBOT.nv)
    u[:3] = [0.1, 0.0, 0.0]
    u[3:] = [0.2, -0.1, 0.05, 0.0, 0.3, 0.0]
    controller.end_contact()
    J = ROBOT.jacobian(q)[:, 3:]
    z = ROBOT.fk(q)[:3, 2]
    # The servos' stiffness K turns a target offset d into the end-effector wrench
    # J^-T K d; its force along z is v . K d, v the joint motion translating the tool along z.
    Kv = controller.arm_stiffness * np.linalg.solve(J, np.r_[z, 0.0, 0.0, 0.0])
    targets = []
    for _ in range(3):  # the joints do not move: something holds the arm
        cmd = controller.press(q, u, 5.0, None, 0.01)
        np.testing.assert_allclose(cmd.base_twist, u[:3])
        targets.append(cmd.arm_position - q[3:])
    free = u[3:] * 0.01
    free_rest = free - Kv * (Kv @ free) / (Kv @ Kv)
    for k, d in enumerate(targets, start=1):
        # The targets lead the joints as the MPC's rates integrate...
        np.testing.assert_allclose(d, k * free_rest, atol=1e-12)
        # ... but the servos never push along the force axis, where only J' F pushes.
        assert abs(float(Kv @ d)) < 1e-9 * float(np.linalg.norm(Kv))
    # Bounded: a blocked motion does not wind the targets up.
    for _ in range(500):
        cmd = controller.press(q, u, 5.0, None, 0.01)
    assert np.max(np.abs(cmd.arm_position - q[3:])) <= SETTINGS.contact_max_lead_rad + 1e-12
    controller.end_contact()
    cmd = controller.press(q, np.zeros(ROBOT.nv), 5.0, None, 0.01)
    np.testing.assert_allclose(cmd.arm_position, q[3:], atol=1e-12)


@pytest.mark.parametrize(
    ("pressed_in", "slack_m"),
    [
        (0.004, 0.01),
        (-0.01, 0.01),
        (0.2, 0.01),
        (-0.03, 0.01),
        (-0.03, 0.04),
        (0.025, 0.04),
        (-0.12, 0.01),
    ],
)
def test_the_reference_follows_the_pads_along_the_tool_axis_only(
    controller, pressed_in, slack_m
) -> None:
    q = home_configuration(ROBOT)
    # The reference lies ``pressed_in`` behind where the tool is, along the tool z axis, and
    # 2 cm to the side: the MPC keeps the sideways error and gives up the one along z, past the
    # reference as far as the goal's slack, short of it as far as a press engages (a face
    # nearer than seen: pulled on, the pads drove the base into the box with 80 N).
    T_now = ROBOT.fk(q)
    active, T_ref = _press_goal(q, 10.0, -pressed_in, slack_m)
    controller.end_contact()
    controller.contact_command(q, np.zeros(ROBOT.nv), _press_goal(q, 10.0)[0], 0.0, None, 0.01)
    assert controller.pressing
    side = T_now[:3, 0] * 0.02
    assert active.ee_poses is not None
    active.ee_poses[:, :3, 3] += side
    ref = controller.reference(active, 0.0, q).ee_target
    assert isinstance(ref, np.ndarray)
    shift = ref[:3, 3] - (T_ref[:3, 3] + side)
    along = float(np.clip(pressed_in, -max(slack_m, CONTACT_REACH_M), slack_m))
    np.testing.assert_allclose(shift, along * T_now[:3, 2], atol=1e-9)
    # Without a force, the reference is the goal's.
    plain, _ = _press_goal(q, 0.0, -pressed_in)
    np.testing.assert_allclose(controller.reference(plain, 0.0, q).ee_target, plain.ee_poses[0])


@pytest.mark.parametrize("past_m", [-0.01, -0.004, 0.0, 0.006, 0.02, 0.08])
def test_pads_short_of_their_reference_press_more(controller: Controller, past_m: float) -> None:
    """Two robots squeezing a box each press their goal's force, more by the centring spring
    the farther short of their reference their pads are: a box drifted towards one of them is
    pushed back between the references (equal pushes alone would hold it anywhere). Never less
    than the goal's force, at most one and a half times it."""
    q = home_configuration(ROBOT)
    controller.end_contact()
    goal, _ = _press_goal(q, 10.0, -past_m, slack_m=0.1)  # the pads ``past_m`` past it
    controller.contact_command(q, np.zeros(ROBOT.nv), goal, 0.0, None, 0.01)
    assert controller.pressing
    controller.contact_command(q, np.zeros(ROBOT.nv), goal, 2.0, None, 0.01)
    k = SETTINGS.contact_centring_n_per_m
    assert controller.press_force_n == pytest.approx(min(10.0 + k * max(-past_m, 0.0), 15.0))


def test_a_push_needs_an_end_effector_goal() -> None:
    q = home_configuration(ROBOT)
    with pytest.raises(GoalRejectedError, match="ee_force_n"):
        check_goal(Goal(stamp=0.0, goal_id="g", kind="hold", ee_force_n=5.0), ROBOT, q, 0.0)
    with pytest.raises(ValueError):
        Goal(stamp=0.0, goal_id="g", kind="ee", ee_force_n=500.0)


def test_a_press_engages_only_in_front_of_the_face_and_ramps_up(controller: Controller) -> None:
    q = home_configuration(ROBOT)
    u = np.zeros(ROBOT.nv)
    controller.end_contact()
    far, _ = _press_goal(q, 10.0, 0.05)  # the face 5 cm ahead: move there first
    cmd = controller.contact_command(q, u, far, 0.0, None, 0.01)
    assert not controller.pressing and cmd.arm_torque is None and cmd.arm_position is None
    near, _ = _press_goal(q, 10.0, 0.005)
    half = controller.contact_command(q, u, near, 1.0, None, 0.01)
    assert controller.pressing
    later = controller.contact_command(q, u, near, 1.25, None, 0.01)
    full = controller.contact_command(q, u, near, 3.0, None, 0.01)
    assert (
        half.arm_torque is not None and later.arm_torque is not None and full.arm_torque is not None
    )
    assert np.linalg.norm(half.arm_torque) == pytest.approx(0.0, abs=1e-12)
    # Half the force half-way up the ramp, with the centring spring's push for pads 5 mm short
    # of the face's reference on top.
    short_n = 0.005 * SETTINGS.contact_centring_n_per_m
    np.testing.assert_allclose(
        later.arm_torque,
        (5.0 + short_n) / (10.0 + short_n) * full.arm_torque,
        rtol=1e-6,
        atol=1e-9,
    )
    # Latched: once pressing, a target that moves on (the lift) keeps the press.
    assert controller.contact_command(q, u, far, 3.1, None, 0.01).arm_torque is not None
    controller.end_contact()
    assert not controller.pressing


def test_a_timed_press_engages_at_the_end_of_its_profile_not_on_the_way(
    controller: Controller,
) -> None:
    # The grasp's goals bring both pads to their faces on one timed profile: the profile's
    # point at t is where the pads are, but the face is at its end.
    q = home_configuration(ROBOT)
    u = np.zeros(ROBOT.nv)
    far = _timed_goal(q, 0.05)
    assert far.ee_times is not None and len(far.ee_times) > 1
    controller.end_contact()
    # On the way: the profile's point is within a millimetre of the pads, the face 5 cm on.
    on_the_way = far.ee_at(0.05)
    assert on_the_way is not None and np.linalg.norm(on_the_way[:3, 3] - ROBOT.fk(q)[:3, 3]) < 1e-3
    controller.contact_command(q, u, far, 0.05, None, 0.01)
    assert not controller.pressing
    near = _timed_goal(q, 0.005)
    assert near.ee_times is not None and len(near.ee_times) > 1
    controller.contact_command(q, u, near, 0.05, None, 0.01)
    assert controller.pressing
    controller.end_contact()


def test_pads_stopped_short_by_a_nearer_face_press_once_the_profile_has_ended(
    controller: Controller,
) -> None:
    # The face is nearer than the box estimate put it: the pads stop on it short of their
    # reference (13 mm short, beyond the 12 mm at which a press engages).
    q = home_configuration(ROBOT)
    u = np.zeros(ROBOT.nv)

    def still(goal, t0: float, t1: float) -> bool:
        for t in np.arange(t0, t1, 0.01):
            controller.contact_command(q, u, goal, float(t), None, 0.01)
        return controller.pressing

    controller.end_contact()
    short = _timed_goal(q, 0.02)
    assert not still(short, 1.5, 1.99), "before the profile's end the pads are still on their way"
    assert not still(short, 2.0, 2.0 + CONTACT_STILL_S - 0.02)
    assert still(short, 2.0 + CONTACT_STILL_S - 0.02, 2.0 + CONTACT_STILL_S + 0.03)
    controller.end_contact()
    # Standing still farther off than a face could be mistaken for: no press.
    assert not still(_timed_goal(q, CONTACT_REACH_M + 0.01), 2.0, 3.0)
    controller.end_contact()


def test_pads_pushing_on_a_nearer_face_press_at_once(controller: Controller) -> None:
    # A box wider than seen: its face is 2 cm before the reference, on the profile's way there.
    # The pads that push on it press then, not after the profile has ended with tens of N. A
    # push is what the measurement rises by from when the goal began: its bias with the arm's
    # posture (here 70 N along the axis in free air) is not one.
    q = home_configuration(ROBOT)
    u = np.zeros(ROBOT.nv)
    z = ROBOT.fk(q)[:3, 2]
    across = np.cross(z, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    bias = 70.0 * z + 3.0 * across
    goal = _timed_goal(q, 0.02)
    for force, presses in (
        (None, False),
        (np.zeros(3), False),  # the bias alone
        (0.8 * CONTACT_FORCE_N * z, False),  # the efforts' noise
        (3.0 * CONTACT_FORCE_N * across, False),  # rubbing along the face is not on it
        (-3.0 * CONTACT_FORCE_N * z, False),  # pulled back
        (1.2 * CONTACT_FORCE_N * z, True),
    ):
        controller.end_contact()
        controller.contact_command(q, u, goal, 0.9, None, 0.01, bias)
        assert not controller.pressing
        measured = None if force is None else bias + force
        controller.contact_command(q, u, goal, 1.0, None, 0.01, measured)
        assert controller.pressing == presses, force
    controller.end_contact()
    # Pushing on something farther off than a face could be is not a press on it.
    far = _timed_goal(q, CONTACT_REACH_M + 0.01)
    controller.contact_command(q, u, far, 0.9, None, 0.01, bias)
    controller.contact_command(q, u, far, 1.0, None, 0.01, bias + 3.0 * CONTACT_FORCE_N * z)
    assert not controller.pressing
    controller.end_contact()


def test_the_press_fits_in_what_the_arm_weight_leaves_of_each_joint() -> None:
    limit = np.array([8.0, 11.2, 8.0])
    # Joint 2 holds 9.2 N m of arm: 2 N m are left for the press's 4 N m there, half of it.
    assert press_scale(
        np.array([1.0, 4.0, -2.0]), np.array([0.0, 9.2, 1.0]), limit
    ) == pytest.approx(0.5)
    # A press against gravity gains room up to the opposite limit.
    assert press_scale(np.array([0.0, -4.0, 0.0]), np.array([0.0, 9.2, 0.0]), limit) == 1.0
    # Gravity alone past a limit in the press's direction: no press at all, never a negative one.
    assert press_scale(np.array([0.0, 1.0, 0.0]), np.array([0.0, 12.0, 0.0]), limit) == 0.0


def test_an_arm_stretched_to_a_low_face_reports_the_force_it_can_press_with(
    controller: Controller,
) -> None:
    from common.ik import solve_ik

    # A face 0.13 m above the floor, 0.75 m in front of the base: the shoulder holds the
    # stretched arm's weight and has no room for a 20 N press.
    q0 = home_configuration(ROBOT)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    T[:3, 3] = [0.75, 0.0, 0.13]
    q = solve_ik(ROBOT, T, q0, "extended_jacobian").q
    q[:3] = q0[:3]
    controller.end_contact()
    cmd = controller.press(q, np.zeros(ROBOT.nv), 20.0, None, 0.01)
    assert 0.0 <= controller.press_force_n < 20.0
    total = ROBOT.gravity_torques(q)[3:] + cmd.arm_torque
    assert np.all(
        np.abs(total) <= SETTINGS.contact_effort_fraction * controller.arm_effort_nm + 1e-9
    )


def test_a_partner_on_the_same_box_is_kept_clear_of_by_its_base_only(
    controller: Controller,
) -> None:
    # A narrow box puts two grippers 0.3 m apart: kept as far apart as two passing robots, the
    # second never reached its face (it stopped 4 cm short, yielding to the first).
    from agents.control import BASE_SPHERES, PeerObstacle
    from agents.mpc.kinematics import robot_spheres

    q = home_configuration(ROBOT)
    c, r = robot_spheres(ROBOT, q)
    peer = PeerObstacle("a0", 1, np.array([0.0]), c[None], r)  # a smaller id: yielded to
    assert peer.robot_id < SETTINGS.robot_id
    other = controller.obstacles([peer])
    partner = controller.obstacles([peer], partners=frozenset({"a0"}))
    assert other.count == r.size and partner.count == BASE_SPHERES
    # The base spheres without the yield, with the base clearance.
    s = SETTINGS
    np.testing.assert_allclose(
        partner.radii, r[:BASE_SPHERES] + s.peer_obstacle_clearance_m + s.peer_base_clearance_m
    )
    assert np.all(other.radii[:BASE_SPHERES] > partner.radii)
