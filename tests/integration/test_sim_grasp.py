"""The contact grasps are physically viable: two Gen3 Lites squeeze the thesis box on opposite
faces, or pinch two diagonally opposite vertical edges, and one Gen3 Lite pinches an object
narrow enough for its fingers; each lifts it 10 cm and holds it, by friction and squeeze only
(no weld, no attach).

The joint targets are scripted: arm-only inverse kinematics (damped least squares on the
Pinocchio model) for tool poses on the box's end faces, interpolated with a minimum-jerk profile
and sent as position commands every 10 ms, as a driver client would. No MPC.
"""

from __future__ import annotations

import numpy as np
import pytest

from common.description import GRIPPER_PADS_MEET_RAD
from common.messages import Command, GripperCommand
from common.robot import RobotModel, load_robot
from common.se3 import pose_error
from coordinator.grasps import (
    ONE_ROBOT_MAX_MASS_KG,
    PAD_CENTRE_REACH_M,
    PAD_HALF_DEPTH_M,
    PAD_INNER_HALF_GAP_M,
    PINCH_MAX_SIDE_M,
    PINCH_PAIR_MAX_MASS_KG,
    object_pose,
    plan_grasps,
)
from coordinator.phases import PhaseConfig
from sim.world import SimWorld
from sim.world_config import BoxConfig, LidarConfig, Pose2D, RobotConfig, WorldConfig

pytestmark = pytest.mark.integration

BOX = (0.5, 0.35, 0.25)
BASE_X = 0.85  # base_link 0.85 m from the box centre: the bumper clears the box by 0.255 m
PAD_REACH_M = 0.0355  # the pads' outer faces lie this far along the tool z axis (fingers at 0)
SQUEEZE_M = 0.0015  # tool targets this far inside the face: the servo stiffness gives the squeeze
LIFT_M = 0.10
# A collision-free arm posture near the grasp (found by sampling the IK, checked in MuJoCo).
READY_ARM_RAD = (0.447, -1.974, 1.622, -1.081, 1.978, 1.779)
EFFORT_NM = np.array([10.0, 14.0, 10.0, 7.0, 7.0, 7.0])


def arm_ik(robot: RobotModel, q: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Arm joints (base fixed) that put the tool frame at ``target``."""
    q = q.copy()
    lo, hi = robot.limits.lower[3:], robot.limits.upper[3:]
    for _ in range(300):
        e = pose_error(robot.fk(q), target)
        if np.linalg.norm(e) < 1e-9:
            break
        J = robot.jacobian(q)[:, 3:]
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), e)
        dq *= min(1.0, 0.1 / max(float(np.max(np.abs(dq))), 1e-12))
        q[3:] = np.clip(q[3:] + dq, lo * 0.98, hi * 0.98)
    assert np.linalg.norm(pose_error(robot.fk(q), target)) < 1e-6
    return q[3:].copy()


def move_arms(
    world: SimWorld,
    robot: RobotModel,
    q_arm: dict[str, np.ndarray],
    targets: dict[str, np.ndarray],
    seconds: float,
    gripper: GripperCommand,
) -> list[np.ndarray]:
    """Each robot's tool to its target on a minimum-jerk profile of joint position commands
    every 10 ms (``q_arm``: the arms' targets so far, updated); the arm efforts read on the way."""
    start = dict(q_arm)
    for rid, T in targets.items():
        q = world.q(rid)
        q[3:] = q_arm[rid]
        q_arm[rid] = arm_ik(robot, q, T)
    efforts = []
    n = round(seconds / 0.01)
    for i in range(n):
        s = (i + 1) / n
        s = 10 * s**3 - 15 * s**4 + 6 * s**5
        for rid in targets:
            world.set_command(
                rid,
                Command(
                    robot_id=rid,
                    base_twist=np.zeros(3),
                    arm_mode="position",
                    arm=start[rid] + s * (q_arm[rid] - start[rid]),
                    gripper=gripper,
                ),
            )
        world.step_for(0.01)
        efforts.extend(world.joint_state(rid).arm_effort for rid in targets)
    return efforts


def tool_target(side: int, into_face_m: float, z: float) -> np.ndarray:
    """Tool pose whose pads touch the box's end face on ``side`` (-1: face at x = -0.25, pushed
    towards +x), ``into_face_m`` past the face, at height ``z``. Tool z points into the face,
    tool x along the face (the two pads side by side), tool y up."""
    T = np.eye(4)
    z_axis = np.array([-side, 0.0, 0.0])
    x_axis = np.array([0.0, -side, 0.0])
    T[:3, :3] = np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis])
    T[:3, 3] = [side * (BOX[0] / 2 + PAD_REACH_M - into_face_m), 0.0, z]
    return T


def test_two_arms_squeeze_lift_and_hold_the_thesis_box() -> None:
    config = WorldConfig(
        name="grasp",
        robots=[
            RobotConfig(
                id="d1",
                start=Pose2D(x=-BASE_X),
                arm_start_rad=READY_ARM_RAD,
                lidar=LidarConfig(enabled=False),
            ),
            RobotConfig(
                id="d2",
                start=Pose2D(x=BASE_X, yaw=np.pi),
                arm_start_rad=READY_ARM_RAD,
                lidar=LidarConfig(enabled=False),
            ),
        ],
        boxes=[BoxConfig(name="box", size=BOX, mass_kg=1.2)],
    )
    # The physics of the grasp alone, scripted from the encoders: exact ones (the agents, which
    # filter noisy ones, carry the box in tests/e2e).
    world = SimWorld(config.with_ideal_sensors())
    robot = load_robot()
    sides = {"d1": -1, "d2": 1}
    q_arm = {rid: np.array(READY_ARM_RAD) for rid in sides}
    efforts: list[np.ndarray] = []

    def move(into_face_m: float, z: float, seconds: float) -> None:
        targets = {rid: tool_target(side, into_face_m, z) for rid, side in sides.items()}
        grip = GripperCommand(mode="position", value=0.0)
        efforts.extend(move_arms(world, robot, q_arm, targets, seconds, grip))

    z0 = BOX[2] / 2
    move(-0.04, z0, 1.5)  # pre-grasp: pads 4 cm off the faces
    move(0.0, z0, 1.0)  # touch
    move(SQUEEZE_M, z0, 1.0)  # squeeze
    squeeze_n = [world.contact_force("box/box", f"{rid}/") for rid in sides]
    assert min(squeeze_n) > 5.0
    move(SQUEEZE_M, z0 + LIFT_M, 2.5)  # lift 10 cm

    def box_in_tool(rid: str) -> np.ndarray:
        return np.linalg.solve(world.tool_pose(rid), np.r_[world.box_pose("box")[:3], 1.0])[:3]

    lifted = world.box_pose("box")[2] - z0
    start_rel = {rid: box_in_tool(rid) for rid in sides}
    slip = 0.0
    lowest = lifted
    for _ in range(50):  # hold 5 s
        move(SQUEEZE_M, z0 + LIFT_M, 0.1)
        slip = max(slip, *(np.linalg.norm(box_in_tool(r) - start_rel[r]) for r in sides))
        lowest = min(lowest, world.box_pose("box")[2] - z0)
    print(
        f"squeeze {np.round(squeeze_n, 1)} N, lifted {lifted * 100:.1f} cm, "
        f"slip over 5 s {slip * 1000:.2f} mm, lowest {lowest * 100:.1f} cm"
    )
    assert lifted > 0.095  # the arms sag a few mm under the load
    assert lowest > 0.095
    assert slip < 0.01
    assert world.contact_force("box/box", "floor") == 0.0
    assert np.all(np.abs(np.array(efforts)) <= EFFORT_NM + 1e-6)
    # Only the pads touch the box: friction and squeeze, nothing else holds it.
    m, d = world.model, world.data
    touching = {
        m.geom(int(c.geom2 if m.geom(int(c.geom1)).name == "box/box" else c.geom1)).name
        for c in d.contact[: d.ncon]
        if "box/box" in (m.geom(int(c.geom1)).name, m.geom(int(c.geom2)).name)
    }
    assert touching == {"d1/right_pad", "d1/left_pad", "d2/right_pad", "d2/left_pad"}
    assert m.neq == 6  # the gripper mimic joints only: no weld


def _touching(world: SimWorld, geom: str) -> set[str]:
    m, d = world.model, world.data
    return {
        m.geom(int(c.geom2 if m.geom(int(c.geom1)).name == geom else c.geom1)).name
        for c in d.contact[: d.ncon]
        if geom in (m.geom(int(c.geom1)).name, m.geom(int(c.geom2)).name)
    }


def _lone_arm() -> SimWorld:
    config = WorldConfig(
        name="gripper", robots=[RobotConfig(id="d1", lidar=LidarConfig(enabled=False))]
    )
    return SimWorld(config.with_ideal_sensors())


def _hold(world: SimWorld, grip: GripperCommand, seconds: float) -> None:
    for _ in range(round(seconds / 0.01)):
        world.set_command(
            "d1",
            Command(robot_id="d1", base_twist=np.zeros(3), arm_mode="hold", gripper=grip),
        )
        world.step_for(0.01)


def test_the_pads_are_where_the_two_finger_grasp_plans_them() -> None:
    """Wide open, the pads lie where coordinator.grasps assumes they do; closed on nothing,
    they meet where the coordinator tells an empty pinch from a held edge."""
    world = _lone_arm()
    _hold(world, GripperCommand(mode="position", value=PhaseConfig().gripper_open_rad), 1.5)
    m, d = world.model, world.data
    T_inv = np.linalg.inv(world.tool_pose("d1"))
    for side in ("right", "left"):
        g = m.geom(f"d1/{side}_pad").id
        centre = (T_inv @ np.r_[d.geom_xpos[g], 1.0])[:3]
        half = m.geom_size[g]  # box half sizes: along the edge, closing, approach
        assert centre[2] == pytest.approx(PAD_CENTRE_REACH_M, abs=1e-3)
        assert abs(centre[0]) - half[1] == pytest.approx(PAD_INNER_HALF_GAP_M, abs=1.5e-3)
        assert half[2] == pytest.approx(PAD_HALF_DEPTH_M, abs=1e-6)
    _hold(world, GripperCommand(mode="force", value=1.0), 2.0)
    closed = world.joint_state("d1").gripper_position_rad
    assert closed == pytest.approx(GRIPPER_PADS_MEET_RAD, abs=0.01)
    assert closed > PhaseConfig().gripper_closed_rad
    assert _touching(world, "d1/right_pad") == {"d1/left_pad"}


@pytest.mark.parametrize(
    "seen_off",
    [(0.0, 0.0, 0.0), (0.006, -0.006, 0.0), (-0.008, 0.0, 0.0), (0.005, 0.005, 0.03)],
    ids=["exact", "across-the-edge", "along-the-length", "turned"],
)
def test_two_arms_pinch_diagonal_edges_lift_and_hold_the_thesis_box(
    seen_off: tuple[float, float, float],
) -> None:
    """The coordinator's two-finger grasps of the thesis box, planned for a box seen a few
    millimetres (and degrees) from where it is: the open fingers straddle each edge, close on
    it with 1 N m, and hold the box 10 cm up for 10 s."""
    dx, dy, dyaw = seen_off
    cand = plan_grasps(BOX, "two-finger")[0]
    grasps = cand.in_world(object_pose((dx, dy, BOX[2] / 2), dyaw))
    robots = []
    for i, g in enumerate(grasps):
        a = g.T_world_grasp[:3, 2]
        base = g.contact_world[:2] - np.array([dx, dy]) - 0.8 * a[:2]
        robots.append(
            RobotConfig(
                id=f"d{i + 1}",
                start=Pose2D(x=base[0], y=base[1], yaw=float(np.arctan2(a[1], a[0]))),
                arm_start_rad=READY_ARM_RAD,
                lidar=LidarConfig(enabled=False),
            )
        )
    config = WorldConfig(
        name="pinch",
        robots=robots,
        # As heavy as the coordinator lets two pinches carry.
        boxes=[BoxConfig(name="box", size=BOX, mass_kg=PINCH_PAIR_MAX_MASS_KG)],
    )
    world = SimWorld(config.with_ideal_sensors())
    robot = load_robot()
    ids = [r.id for r in robots]
    q_arm = {rid: np.array(READY_ARM_RAD) for rid in ids}
    open_rad = PhaseConfig().gripper_open_rad
    grip = GripperCommand(mode="position", value=open_rad)

    def move(targets: list[np.ndarray], seconds: float) -> None:
        move_arms(world, robot, q_arm, dict(zip(ids, targets, strict=True)), seconds, grip)

    def raised(T: np.ndarray) -> np.ndarray:
        T = T.copy()
        T[2, 3] += LIFT_M
        return T

    z0 = BOX[2] / 2
    move([g.T_world_pregrasp for g in grasps], 2.0)
    move([g.T_world_grasp for g in grasps], 1.5)
    # Open around the edges, the pads have not pushed the box.
    assert np.linalg.norm(world.box_pose("box")[:2]) < 0.005
    grip = GripperCommand(mode="force", value=PhaseConfig().grip_force)
    move([g.T_world_grasp for g in grasps], 1.5)
    closed = [world.joint_state(r).gripper_position_rad for r in ids]
    assert all(open_rad < c < PhaseConfig().gripper_closed_rad for c in closed), closed
    move([raised(g.T_world_grasp) for g in grasps], 2.5)
    lifted = world.box_pose("box")[2] - z0
    lowest, pinch_n = lifted, []
    for _ in range(50):  # hold 10 s
        move([raised(g.T_world_grasp) for g in grasps], 0.2)
        lowest = min(lowest, world.box_pose("box")[2] - z0)
        pinch_n.append([world.contact_force("box/box", f"{r}/") for r in ids])
    print(
        f"closed {np.round(closed, 3)} rad, lifted {lifted * 100:.1f} cm, lowest "
        f"{lowest * 100:.1f} cm, pinch {np.round(np.min(pinch_n, axis=0), 1)} N"
    )
    assert lifted > 0.085 and lowest > 0.085
    assert world.contact_force("box/box", "floor") == 0.0
    assert np.min(pinch_n) > 5.0
    # The four pads alone hold it: two on each of two diagonally opposite edges.
    assert _touching(world, "box/box") == {
        "d1/right_pad",
        "d1/left_pad",
        "d2/right_pad",
        "d2/left_pad",
    }
    assert world.model.neq == 6


@pytest.mark.parametrize(
    ("size", "mass_kg", "seen_off"),
    [
        ((0.08, 0.02, 0.18), 0.3, (0.0, 0.0, 0.0)),
        ((0.08, 0.02, 0.18), 0.3, (0.01, -0.008, 0.05)),
        ((0.13, PINCH_MAX_SIDE_M, 0.2), ONE_ROBOT_MAX_MASS_KG, (0.0, 0.01, -0.03)),
    ],
    ids=["exact", "seen-off", "largest-heaviest"],
)
def test_one_arm_pinches_a_small_object_lifts_and_holds_it(
    size: tuple[float, float, float], mass_kg: float, seen_off: tuple[float, float, float]
) -> None:
    """The coordinator's one-robot pinch of an object narrow enough for the open fingers,
    planned for it seen a few millimetres (and degrees) from where it is: the fingers close
    across it with 1 N m and hold it 10 cm up for 10 s, its centre of mass between the pads."""
    dx, dy, dyaw = seen_off
    (cand, *_rest) = plan_grasps(size, "pinch")
    (g,) = cand.in_world(object_pose((dx, dy, size[2] / 2), dyaw))
    a = g.T_world_grasp[:3, 2]
    base = g.contact_world[:2] - 0.6 * a[:2]
    config = WorldConfig(
        name="one-pinch",
        robots=[
            RobotConfig(
                id="d1",
                start=Pose2D(x=base[0], y=base[1], yaw=float(np.arctan2(a[1], a[0]))),
                arm_start_rad=READY_ARM_RAD,
                lidar=LidarConfig(enabled=False),
            )
        ],
        boxes=[BoxConfig(name="box", size=size, mass_kg=mass_kg)],
    )
    world = SimWorld(config.with_ideal_sensors())
    robot = load_robot()
    q_arm = {"d1": np.array(READY_ARM_RAD)}
    grip = GripperCommand(mode="position", value=PhaseConfig().gripper_open_rad)

    def move(T: np.ndarray, seconds: float) -> None:
        move_arms(world, robot, q_arm, {"d1": T}, seconds, grip)

    raised = g.T_world_grasp.copy()
    raised[2, 3] += LIFT_M
    move(g.T_world_pregrasp, 2.0)
    move(g.T_world_grasp, 1.5)
    # The open fingers straddle it without pushing it.
    assert np.linalg.norm(world.box_pose("box")[:2]) < 0.004
    assert _touching(world, "box/box") == {"floor"}
    grip = GripperCommand(mode="force", value=PhaseConfig().grip_force)
    move(g.T_world_grasp, 1.5)
    closed = world.joint_state("d1").gripper_position_rad
    assert PhaseConfig().gripper_open_rad < closed < PhaseConfig().gripper_closed_rad
    move(raised, 2.5)
    z0 = size[2] / 2
    lifted = world.box_pose("box")[2] - z0
    lowest, pinch_n = lifted, []
    for _ in range(50):  # hold 10 s
        move(raised, 0.2)
        lowest = min(lowest, world.box_pose("box")[2] - z0)
        pinch_n.append(world.contact_force("box/box", "d1/"))
    print(f"closed {closed:.3f} rad, lifted {lifted * 100:.1f} cm, lowest {lowest * 100:.1f} cm")
    assert lifted > 0.09 and lowest > 0.09
    assert min(pinch_n) > 5.0
    assert _touching(world, "box/box") == {"d1/right_pad", "d1/left_pad"}
