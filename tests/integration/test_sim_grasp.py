"""The contact grasp is physically viable: two Gen3 Lites squeeze the thesis box on opposite
faces, lift it 10 cm and hold it 5 s, by friction and squeeze only (no weld, no attach).

The joint targets are scripted: arm-only inverse kinematics (damped least squares on the
Pinocchio model) for tool poses on the box's end faces, interpolated with a minimum-jerk profile
and sent as position commands every 10 ms, as a driver client would. No MPC.
"""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import Command, GripperCommand
from common.robot import RobotModel, load_robot
from common.se3 import pose_error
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
        start = dict(q_arm)
        for rid, side in sides.items():
            q = world.q(rid)
            q[3:] = q_arm[rid]
            q_arm[rid] = arm_ik(robot, q, tool_target(side, into_face_m, z))
        n = round(seconds / 0.01)
        for i in range(n):
            s = (i + 1) / n
            s = 10 * s**3 - 15 * s**4 + 6 * s**5
            for rid in sides:
                world.set_command(
                    rid,
                    Command(
                        robot_id=rid,
                        base_twist=np.zeros(3),
                        arm_mode="position",
                        arm=start[rid] + s * (q_arm[rid] - start[rid]),
                        gripper=GripperCommand(mode="position", value=0.0),
                    ),
                )
            world.step_for(0.01)
            efforts.extend(world.joint_state(rid).arm_effort for rid in sides)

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
