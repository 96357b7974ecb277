"""The agent's press law in the simulator's physics, with no network and no timing: two arms
whose motion comes from a plain resolved-rate loop (standing in for the MPC) press on the
thesis box's end faces through :meth:`agents.control.Controller.press` (hybrid force /
position: J' F along the tool axis, position targets in every other direction), lift it 10 cm
and hold it. Friction and squeeze only: no weld, no attach."""

from __future__ import annotations

import numpy as np
import pytest

from agents.control import Controller
from agents.settings import AgentSettings
from common.messages import Command, GripperCommand
from common.robot import load_robot
from common.se3 import log3, planar_pose
from coordinator.grasps import plan_grasps
from sim.world import SimWorld
from sim.world_config import BoxConfig, LidarConfig, Pose2D, RobotConfig, WorldConfig

pytestmark = pytest.mark.integration

SIZE = (0.5, 0.35, 0.25)
MASS_KG = 1.2
FORCE_N = 20.0  # the coordinator's squeeze
LIFT_M = 0.10
DT = 0.01
OPEN = GripperCommand(mode="position", value=0.0)


def _rate(robot, q: np.ndarray, T_ref: np.ndarray, gain: float = 3.0) -> np.ndarray:
    """Arm joint rates that close the tool's pose error (base still): damped least squares."""
    T = robot.fk(q)
    e = np.r_[T_ref[:3, 3] - T[:3, 3], log3(T_ref[:3, :3] @ T[:3, :3].T)]
    Ja = robot.jacobian(q)[:, 3:]
    ua = Ja.T @ np.linalg.solve(Ja @ Ja.T + 1e-4 * np.eye(6), gain * e)
    return np.r_[0.0, 0.0, 0.0, np.clip(ua, -0.5, 0.5)]


def test_two_arms_press_lift_and_hold_the_box_with_the_agents_press_law() -> None:
    robot = load_robot()
    world = SimWorld(
        WorldConfig(
            name="press",
            robots=[
                RobotConfig(id="d1", start=Pose2D(x=-0.78), lidar=LidarConfig(enabled=False)),
                RobotConfig(
                    id="d2", start=Pose2D(x=0.78, yaw=np.pi), lidar=LidarConfig(enabled=False)
                ),
            ],
            boxes=[BoxConfig(name="box", size=SIZE, mass_kg=MASS_KG)],
        )
    )
    world.step_for(0.5)
    x, y, z0 = world.box_pose("box")[:3]
    T_obj = planar_pose(float(x), float(y), 0.0, float(z0))
    faces = next(c for c in plan_grasps(SIZE, "flat") if c.name == "x faces").grasps
    grasp = {
        "d1": next(g for g in faces if g.approach_obj[0] > 0),
        "d2": next(g for g in faces if g.approach_obj[0] < 0),
    }
    ctl = {r: Controller(robot, AgentSettings(robot_id=r)) for r in grasp}
    pre = {r: T_obj @ g.T_obj_pregrasp for r, g in grasp.items()}
    contact = {r: T_obj @ g.T_obj_grasp for r, g in grasp.items()}

    def lifted_ref(r: str, t: float) -> np.ndarray:
        T = contact[r].copy()
        s = min(t / 4.0, 1.0)
        T[2, 3] += LIFT_M * (10 * s**3 - 15 * s**4 + 6 * s**5)
        return T

    def run(ref, seconds: float, force: float) -> None:
        for i in range(round(seconds / DT)):
            for r in grasp:
                q = world.q(r)
                u = _rate(robot, q, ref(r, i * DT))
                if force:
                    c = ctl[r].press(q, u, force, OPEN, DT)
                    cmd = Command(
                        robot_id=r,
                        base_twist=np.zeros(3),
                        arm_mode="position",
                        arm=c.arm_position,
                        arm_torque=c.arm_torque,
                        gripper=OPEN,
                    )
                else:
                    cmd = Command(robot_id=r, base_twist=np.zeros(3), arm=u[3:], gripper=OPEN)
                world.set_command(r, cmd)
            world.step_for(DT)

    run(lambda r, t: pre[r], 6.0, 0.0)
    run(lambda r, t: contact[r], 3.0, 0.0)
    assert world.box_pose("box")[2] == pytest.approx(z0, abs=1e-3)
    run(lambda r, t: contact[r], 1.0, FORCE_N)
    squeeze = [world.contact_force("box/box", f"{r}/") for r in grasp]
    reported = [ctl[r].press_force_n for r in grasp]
    # The ground truth publishes the same squeeze, per robot (for reports and diagnostics).
    truth = world.truth().objects[0].contact_forces_n
    assert sorted(truth) == sorted(grasp) and [truth[r] for r in grasp] == pytest.approx(squeeze)
    run(lifted_ref, 5.0, FORCE_N)
    lifted = world.box_pose("box")[2] - z0
    held = [world.contact_force("box/box", f"{r}/") for r in grasp]

    def box_in_tool(r: str) -> np.ndarray:
        return np.linalg.solve(world.tool_pose(r), np.r_[world.box_pose("box")[:3], 1.0])[:3]

    start = {r: box_in_tool(r) for r in grasp}
    slip = 0.0
    for _ in range(30):  # hold 3 s
        run(lambda r, t: lifted_ref(r, 10.0), 0.1, FORCE_N)
        slip = max(slip, *(float(np.linalg.norm(box_in_tool(r) - start[r])) for r in grasp))
    print(
        f"squeeze {np.round(squeeze, 1)} N (reported {np.round(reported, 1)} N), lifted {lifted * 100:.1f} cm with {np.round(held, 1)} N, "
        f"slip over 3 s {slip * 1000:.2f} mm"
    )
    # The bases stand 0.5 m behind the grasp: beside the arm's weight and its rated payload the
    # joints have the effort for most of the press, and the pads press with the force the
    # agent reports.
    assert min(reported) >= 0.75 * FORCE_N
    assert squeeze == pytest.approx(reported, rel=0.15)
    # Lifting, the pads still press hard enough to hold the box by friction (pads 1.5) with a
    # margin of two.
    assert min(held) > 2.0 * (MASS_KG * 9.81 / 2) / 1.5
    assert lifted > 0.09
    assert slip < 0.01
    assert world.contact_force("box/box", "floor") == 0.0
