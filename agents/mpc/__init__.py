"""Whole-body SLQ-MPC of a mobile manipulator (thesis 2.2.3, 3.3.9). Pure: no transport here.

>>> from agents.mpc import Mpc, MpcSettings, Reference, SphereObstacles
>>> mpc = Mpc(robot, MpcSettings(horizon_s=2.0, nodes=40))
>>> sol = mpc.step(t, q, Reference(ee_target=T), SphereObstacles.empty())
"""

from agents.mpc.kinematics import HorizonKinematics, horizon_kinematics, robot_spheres
from agents.mpc.mpc import Mpc, MpcSolution, Policy
from agents.mpc.obstacles import SphereObstacles, StaticField
from agents.mpc.reference import Reference, SampledPoses, TrackingWeights
from agents.mpc.settings import BarrierSettings, MpcSettings

__all__ = [
    "BarrierSettings",
    "HorizonKinematics",
    "Mpc",
    "MpcSettings",
    "MpcSolution",
    "Policy",
    "Reference",
    "SampledPoses",
    "SphereObstacles",
    "StaticField",
    "TrackingWeights",
    "horizon_kinematics",
    "robot_spheres",
]
