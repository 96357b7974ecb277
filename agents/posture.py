"""How a stance holds a load (pure): the figures a grasp's bid and the agent's MPC use to choose
where the base stands for a grasp.

A whole-body IK has three degrees of freedom to spare for a 6-D grasp pose: where the base
stands. The choice matters once the arm holds something. With the Gen3 Lite on the Dingo, a low
grasp reached from far behind leaves the shoulder holding a stretched-out arm: its own weight,
the squeeze and a share of the box come to more than its 14 N m. From nearer, the wrist comes
down over the chassis' front edge.

* :class:`LoadedEffort`: the arm joints' torques, gravity (Pinocchio) plus a load at the tool,
  against their effort limits;
* :class:`BaseClearance`: every arm sphere's clearance from the base's boxes, the MPC's
  self-collision geometry (:class:`agents.mpc.kinematics.HorizonKinematics`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from agents.mpc.constraints import _box_distance
from agents.mpc.kinematics import HorizonKinematics
from common.robot import RobotModel

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LoadedEffort:
    """Arm joint torques [N m] holding the arm up against gravity and a load at the tool: the
    reaction of a squeeze of ``press_n`` along the tool's approach and a weight of ``weight_n``
    hanging from the tool [N]."""

    press_n: float = 0.0
    weight_n: float = 0.0

    def torques(self, robot: RobotModel, q: Array) -> Array:
        T = robot.fk(q)
        J = robot.jacobian(q)
        f = -self.press_n * T[:3, 2] - np.array([0.0, 0.0, self.weight_n])
        return np.asarray((robot.gravity_torques(q) - J[:3].T @ f)[3:])

    def ratio(self, robot: RobotModel, q: Array) -> float:
        """The largest |torque| / effort limit over the arm joints."""
        effort = np.array([j.effort for j in robot.description.actuated_joints[3:]])
        return float(np.max(np.abs(self.torques(robot, q)) / effort))


@dataclass(frozen=True)
class BaseClearance:
    """Clearances of the arm's spheres (upper arm onwards) from the base's boxes (chassis,
    wheels, stand-off column, lidar), without the MPC's margin."""

    kinematics: HorizonKinematics
    _arm: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_arm", np.flatnonzero(self.kinematics.spheres.n_joints >= 2))

    def distances(self, q: Array) -> Array:
        """(arm spheres, boxes) clearances [m] (negative: overlapping)."""
        kin = self.kinematics
        P = kin.compute(q[None], jacobians=False).sphere_p_base[0, self._arm]  # (A, 3)
        boxes = kin.base_boxes
        d = _box_distance(P[:, 0], P[:, 1], P[:, 2], boxes.centre, boxes.half)  # (boxes, A)
        return np.asarray(d.T - kin.spheres.radius_m[self._arm][:, None])


__all__ = ["BaseClearance", "LoadedEffort"]
