"""The other robots as one agent knows them (pure): whether each is alive, its last RobotState
and its last Plan, and what they mean to this robot: moving obstacles for the MPC, footprints
for the safety filter, points for perception to leave out.

The node updates a :class:`PeerTable` from its Zenoh callbacks under its lock and takes a
:meth:`PeerTable.snapshot` (immutable :class:`Peer` records) to compute with outside it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.control import PeerObstacle
from agents.mpc import robot_spheres
from agents.safety import Neighbour
from common.messages import Plan, RobotState, Variant
from common.robot import RobotModel, load_robot

Array = NDArray[np.float64]

# A peer's last state is moved on by its own rates for at most this long [s] (its age): a
# state is at most a few of its periods old, and a longer guess at a silent peer is worse than
# where it was last seen.
PEER_EXTRAPOLATE_S = 0.2
PEER_MODELS = {Variant.ARM: "dingo_gen3lite", Variant.SENSORS: "dingo_sensors"}


@dataclass(frozen=True)
class Peer:
    robot_id: str
    alive: bool = True
    state: RobotState | None = None
    plan: Plan | None = None


class PeerTable:
    """Every peer heard of, by id (a robot's own messages are not its peers')."""

    def __init__(self, own_id: str) -> None:
        self.own_id = own_id
        self._peers: dict[str, Peer] = {}

    def _get(self, robot_id: str) -> Peer:
        return self._peers.get(robot_id) or Peer(robot_id)

    def _put(self, peer: Peer) -> None:
        if peer.robot_id != self.own_id:
            self._peers[peer.robot_id] = peer

    def on_alive(self, robot_id: str, alive: bool) -> None:
        """A liveliness token came or went; a peer that left has no plan in force."""
        p = self._get(robot_id)
        self._put(dataclasses.replace(p, alive=alive, plan=p.plan if alive else None))

    def on_plan(self, plan: Plan) -> bool:
        """Take a peer's Plan; True when it is for another goal than its last one."""
        p = self._get(plan.robot_id)
        self._put(dataclasses.replace(p, plan=plan))
        new_goal = p.plan is None or p.plan.goal_id != plan.goal_id
        return plan.robot_id != self.own_id and new_goal

    def on_state(self, state: RobotState) -> None:
        self._put(dataclasses.replace(self._get(state.robot_id), state=state))

    def snapshot(self) -> list[Peer]:
        return list(self._peers.values())


class PeerModels:
    """Peers' robot models by variant, loaded once. Pinocchio data belong to a model: each
    thread that computes peers' kinematics keeps its own cache."""

    def __init__(self) -> None:
        self._models: dict[Variant, RobotModel] = {}

    def spheres(self, state: RobotState) -> tuple[Array, Array] | None:
        """The collision spheres (centres (S, 3), radii (S,)) of a peer at its last state, or
        None if the state does not fit its model."""
        model = self._models.get(state.variant)
        if model is None:
            model = self._models[state.variant] = load_robot(PEER_MODELS[state.variant])
        if state.q.shape != (model.nq,):
            return None
        return robot_spheres(model, state.q)


def peer_obstacles(
    peers: list[Peer], now: float, models: PeerModels, stale_plan_age_s: float, margin_m: float
) -> list[PeerObstacle]:
    """The live peers as obstacles at time ``now`` [s]: a fresh Plan's spheres over its
    horizon, or else the spheres at the last state, grown by ``margin_m`` [m] and static."""
    out: list[PeerObstacle] = []
    for p in peers:
        if not p.alive:
            continue
        plan, state = p.plan, p.state
        if plan is not None and now - plan.stamp <= stale_plan_age_s and plan.times.size > 0:
            out.append(
                PeerObstacle(
                    p.robot_id, plan.plan_id, plan.times, plan.sphere_centres, plan.sphere_radii
                )
            )
        elif state is not None and (spheres := models.spheres(state)) is not None:
            c, r = spheres
            out.append(PeerObstacle(p.robot_id, -1, np.array([now]), c[None], r + margin_m))
    return out


def neighbours(peers: list[Peer], now: float) -> list[Neighbour]:
    """Every peer's footprint where its last state puts it at ``now`` [s] (moved on by its
    rates for at most PEER_EXTRAPOLATE_S), for the safety filter: a peer that went silent is
    still physically there."""
    out = []
    for p in peers:
        ps = p.state
        if ps is None or ps.q.shape[0] < 3 or ps.dq.shape[0] < 3:
            continue
        ahead = float(np.clip(now - ps.stamp, 0.0, PEER_EXTRAPOLATE_S))
        pose = ps.q[:3] + ps.dq[:3] * ahead
        out.append(Neighbour((float(pose[0]), float(pose[1]), float(pose[2]))))
    return out


def perception_exclusions(
    peers: list[Peer], models: PeerModels
) -> tuple[list[tuple[float, float, float]], tuple[Array, Array] | None]:
    """What of a sweep is a live peer, not a box: the base poses (x, y, yaw) of their
    footprints, and the collision spheres of their arms (which reach beyond the footprint and
    hold the box when carrying), stacked, or None."""
    states = [p.state for p in peers if p.alive and p.state is not None]
    poses = [(float(s.q[0]), float(s.q[1]), float(s.q[2])) for s in states]
    centres, radii = [], []
    for s in states:
        if s.variant != Variant.ARM or (spheres := models.spheres(s)) is None:
            continue
        centres.append(spheres[0])
        radii.append(spheres[1])
    return poses, (np.concatenate(centres), np.concatenate(radii)) if centres else None
