"""The driver's compliant direction (``Command.arm_compliance``) in real MuJoCo physics: along
it the servos follow the joints and add no force, whatever targets the command carries."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import InvalidInputError
from common.messages import Command
from sim.world import ARM_COMPLIANCE_RANGE_RAD, SimWorld
from sim.world_config import LidarConfig, RobotConfig, WorldConfig

JOINT = 2  # the elbow: index into the six arm joints


def _world() -> SimWorld:
    world = SimWorld(WorldConfig(robots=[RobotConfig(id="d1", lidar=LidarConfig(enabled=False))]))
    world.step_for(0.3)
    return world


def _hold_with_offset(world: SimWorld, offset_rad: float, compliance: np.ndarray | None) -> float:
    """Command targets ``offset_rad`` off the elbow for 1 s; how far the elbow moved [rad]."""
    q0 = world.q("d1")[3:].copy()
    target = q0.copy()
    target[JOINT] += offset_rad
    extra = {} if compliance is None else {"arm_compliance": compliance}
    for _ in range(100):
        world.set_command(
            "d1",
            Command(
                robot_id="d1", base_twist=np.zeros(3), arm_mode="position", arm=target, **extra
            ),
        )
        world.step_for(0.01)
    return float(world.q("d1")[3 + JOINT] - q0[JOINT])


def test_targets_off_the_joints_along_the_compliant_direction_exert_no_force() -> None:
    c = np.zeros(6)
    c[JOINT] = 1.0
    stiff = _hold_with_offset(_world(), 0.05, None)
    compliant = _hold_with_offset(_world(), 0.05, c)
    assert stiff == pytest.approx(0.05, abs=0.01)  # the servo takes the elbow to its target
    assert abs(compliant) < 0.005  # along c the target follows the elbow: no pull


def test_motion_across_the_compliant_direction_is_still_tracked() -> None:
    world = _world()
    c = np.zeros(6)
    c[JOINT] = 1.0
    q0 = world.q("d1")[3:].copy()
    target = q0.copy()
    target[0] += 0.1  # the base joint, orthogonal to c
    for _ in range(150):
        world.set_command(
            "d1",
            Command(
                robot_id="d1",
                base_twist=np.zeros(3),
                arm_mode="position",
                arm=target,
                arm_compliance=c,
            ),
        )
        world.step_for(0.01)
    assert world.q("d1")[3] - q0[0] == pytest.approx(0.1, abs=0.01)


def test_a_compliant_direction_needs_position_targets() -> None:
    with pytest.raises(ValueError, match="arm_compliance needs arm_mode 'position'"):
        Command(robot_id="d1", base_twist=np.zeros(3), arm=np.zeros(6), arm_compliance=np.ones(6))
    with pytest.raises(ValueError, match="arm_compliance"):
        Command(
            robot_id="d1",
            base_twist=np.zeros(3),
            arm_mode="position",
            arm=np.zeros(6),
            arm_compliance=np.ones(3),
        )


def test_a_robot_without_an_arm_rejects_a_compliant_direction() -> None:
    world = SimWorld(
        WorldConfig(
            robots=[RobotConfig(id="d3", variant="sensors", lidar=LidarConfig(enabled=False))]
        )
    )
    # (model_copy does not validate: a command as a careless driver client might build it)
    cmd = Command(robot_id="d3", base_twist=np.zeros(3)).model_copy(
        update={"arm_compliance": np.ones(6)}
    )
    with pytest.raises(InvalidInputError, match="arm_compliance = \\[\\]"):
        world.set_command("d3", cmd)


def test_a_hold_stays_compliant_and_compliance_ends_a_range_off_the_targets() -> None:
    c = np.zeros(6)
    c[JOINT] = 1.0
    world = _world()
    # A press: targets level with the joints, compliant along the elbow; then a hold.
    q0 = world.q("d1")[3:].copy()
    world.set_command(
        "d1",
        Command(
            robot_id="d1", base_twist=np.zeros(3), arm_mode="position", arm=q0, arm_compliance=c
        ),
    )
    world.step_for(0.01)
    world.set_command("d1", Command(robot_id="d1", base_twist=np.zeros(3), arm_mode="hold"))
    world.step_for(0.01)
    # Pushed along c within the range, the held elbow gives way; far beyond it, it pulls back.
    elbow = int(world.model.joint(f"d1/joint_{JOINT + 1}").qposadr[0])
    world.data.qpos[elbow] += 0.03
    world.step_for(0.3)
    assert world.q("d1")[3 + JOINT] - q0[JOINT] == pytest.approx(0.03, abs=0.01)
    world.data.qpos[elbow] += 0.3
    world.step_for(2.0)
    assert world.q("d1")[3 + JOINT] - q0[JOINT] == pytest.approx(ARM_COMPLIANCE_RANGE_RAD, abs=0.03)
