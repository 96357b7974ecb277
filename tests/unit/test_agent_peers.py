"""The peers an agent knows of (pure): liveliness, states and plans in; obstacles, footprints
and perception exclusions out."""

from __future__ import annotations

import numpy as np
import pytest

from agents.peers import (
    PEER_EXTRAPOLATE_S,
    PeerModels,
    PeerTable,
    neighbours,
    peer_obstacles,
    perception_exclusions,
)
from common.messages import Plan, RobotState
from common.robot import home_configuration, load_robot

ARM = load_robot()


def robot_state(rid: str, t: float, x: float = 0.0, vx: float = 0.0, variant: str = "arm"):
    nq = ARM.nq if variant == "arm" else 3
    q = home_configuration(ARM) if variant == "arm" else np.zeros(3)
    q = q.copy()
    q[0] = x
    dq = np.zeros(nq)
    dq[0] = vx
    return RobotState(
        robot_id=rid,
        variant=variant,
        mode="moving",
        q=q,
        dq=dq,
        base_twist=np.zeros(3),
        stamp=t,
    )


def plan(rid: str, t: float, goal_id: str = "g", plan_id: int = 1) -> Plan:
    return Plan(
        robot_id=rid,
        plan_id=plan_id,
        goal_id=goal_id,
        times=np.array([t, t + 1.0]),
        base=np.zeros((2, 3)),
        ee=np.zeros((0, 7)),
        sphere_centres=np.zeros((2, 1, 3)),
        sphere_radii=np.array([0.2]),
        stamp=t,
    )


def test_a_plan_for_a_new_goal_is_a_change_and_a_repeat_is_not() -> None:
    table = PeerTable("d1")
    assert table.on_plan(plan("d2", 1.0, "a"))
    assert not table.on_plan(plan("d2", 1.1, "a", plan_id=2))
    assert table.on_plan(plan("d2", 1.2, "b", plan_id=3))
    assert not table.on_plan(plan("d1", 1.2, "c"))  # its own
    assert [p.robot_id for p in table.snapshot()] == ["d2"]


def test_a_peer_that_leaves_has_no_plan_and_is_no_obstacle() -> None:
    table = PeerTable("d1")
    table.on_state(robot_state("d2", 1.0))
    table.on_plan(plan("d2", 1.0))
    models = PeerModels()
    (obs,) = peer_obstacles(table.snapshot(), 1.1, models, 0.5, 0.15)
    assert obs.robot_id == "d2" and obs.plan_id == 1 and obs.centres.shape == (2, 1, 3)
    table.on_alive("d2", False)
    (gone,) = table.snapshot()
    assert not gone.alive and gone.plan is None and gone.state is not None
    assert peer_obstacles(table.snapshot(), 1.1, models, 0.5, 0.15) == []
    # A silent peer is still where it was for the safety filter.
    assert len(neighbours(table.snapshot(), 1.1)) == 1
    table.on_alive("d2", True)
    assert table.snapshot()[0].alive


def test_a_stale_plan_gives_way_to_the_last_state_grown_by_the_margin() -> None:
    table = PeerTable("d1")
    table.on_state(robot_state("d2", 1.0, x=2.0))
    table.on_plan(plan("d2", 1.0))
    models = PeerModels()
    (obs,) = peer_obstacles(table.snapshot(), 2.0, models, 0.5, 0.15)
    centres, radii = models.spheres(robot_state("d2", 1.0, x=2.0)) or (None, None)
    assert obs.plan_id == -1 and obs.times.tolist() == [2.0]
    assert np.allclose(obs.centres[0], centres)
    assert np.allclose(obs.radii, radii + 0.15)


def test_neighbours_are_moved_on_by_their_rates_for_a_bounded_time() -> None:
    table = PeerTable("d1")
    table.on_state(robot_state("d2", 1.0, x=1.0, vx=0.5))
    (n,) = neighbours(table.snapshot(), 1.1)
    assert n.pose[0] == pytest.approx(1.05)
    (far,) = neighbours(table.snapshot(), 5.0)
    assert far.pose[0] == pytest.approx(1.0 + 0.5 * PEER_EXTRAPOLATE_S)


def test_perception_leaves_out_live_peers_footprints_and_arms() -> None:
    table = PeerTable("d1")
    table.on_state(robot_state("d2", 1.0, x=1.0))
    table.on_state(robot_state("d3", 1.0, x=3.0, variant="sensors"))
    table.on_state(robot_state("d4", 1.0, x=5.0))
    table.on_alive("d4", False)
    poses, spheres = perception_exclusions(table.snapshot(), PeerModels())
    assert sorted(p[0] for p in poses) == [1.0, 3.0]
    assert spheres is not None
    centres, radii = spheres
    n_arm = len(PeerModels().spheres(robot_state("d2", 1.0))[1])  # type: ignore[index]
    assert centres.shape == (n_arm, 3) and radii.shape == (n_arm,)
