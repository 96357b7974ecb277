"""The ROS 2 side of a robot in the fleet file (``agent: ros2:``, fleet-wide or per robot): the
topics its ROS 2 drivers use, how its base, arm and gripper are commanded, its domain and
namespace. A typed model, validated when the fleet file is loaded; ``agents.ros2_driver_core``
resolves it into the robot's topics.
"""

from __future__ import annotations

from enum import StrEnum

from pydantic import BaseModel, ConfigDict, Field, field_validator

MAX_DOMAIN_ID = 232  # ROS 2's domain ids are 0..232
ROBOT_PLACEHOLDER = "{robot}"


class BaseInterface(StrEnum):
    """What the base's velocity command is."""

    TWIST = "twist"  # geometry_msgs/msg/Twist (the Dingo's cmd_vel)
    TWIST_STAMPED = "twist_stamped"  # geometry_msgs/msg/TwistStamped


class ArmInterface(StrEnum):
    """How the arm is commanded (a ros2_control controller of ros2_kortex)."""

    VELOCITY = "velocity"  # forward_command_controller on velocities: Float64MultiArray [rad/s]
    POSITION = "position"  # forward_command_controller on positions: Float64MultiArray [rad]
    TRAJECTORY = "trajectory"  # joint_trajectory_controller: one JointTrajectory point


class GripperInterface(StrEnum):
    """How the gripper is commanded."""

    POSITION = "position"  # a forward position controller on the driven finger: [rad]
    NONE = "none"  # no gripper command topic


class ScanInterface(StrEnum):
    """What the lidar publishes (the agent localizes and perceives with it)."""

    POINT_CLOUD2 = "point_cloud2"  # sensor_msgs/msg/PointCloud2 with float32 x, y, z
    LASER_SCAN = "laser_scan"  # sensor_msgs/msg/LaserScan (a planar lidar)
    NONE = "none"  # no lidar topic: no localization on a site map, no perception


class Ros2DriverSettings(BaseModel):
    """The ROS 2 side of one robot (``agent: ros2:`` in the fleet file, fleet-wide or per
    robot). Topic names relative to ``namespace`` unless they start with ``/``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    domain_id: int = Field(default=0, ge=0, le=MAX_DOMAIN_ID)
    # The robot's ROS namespace; "{robot}" is its id; "" or "/" for none (a domain per robot).
    namespace: str = "/{robot}"
    joint_states: str = "joint_states"
    odom: str = "odom"
    cmd_vel: str = "cmd_vel"
    base_interface: BaseInterface = BaseInterface.TWIST
    arm_command: str = "joint_velocity_controller/commands"
    arm_interface: ArmInterface = ArmInterface.VELOCITY
    gripper_command: str = "gripper_controller/commands"
    gripper_interface: GripperInterface = GripperInterface.POSITION
    scan: str = "scan"
    scan_interface: ScanInterface = ScanInterface.POINT_CLOUD2
    # The arm's joint names in the JointState (None: the model's, joint_1..joint_6), and the
    # gripper's driven finger (None: the model's, right_finger_bottom_joint).
    arm_joints: tuple[str, ...] | None = None
    gripper_joint: str | None = None
    # A velocity command as a position target (POSITION, TRAJECTORY): the measured joints plus
    # this much of the velocity [s]; the trajectory point's time_from_start.
    position_lead_s: float = Field(default=0.1, gt=0.0, le=1.0)
    # How long the driver waits at start for the robot's topics in the ROS graph [s].
    startup_timeout_s: float = Field(default=10.0, gt=0.0, le=300.0)
    # The agent's ROS node, in the robot's namespace.
    node_name: str = "comanip_agent"

    @field_validator("node_name")
    @classmethod
    def _node_name(cls, v: str) -> str:
        if not (v and (v[0].isalpha() or v[0] == "_") and all(c.isalnum() or c == "_" for c in v)):
            raise ValueError(
                f"node_name {v!r} is not valid: give letters, digits and '_', not starting "
                "with a digit"
            )
        return v
