"""Two agents, real processes under their own MPCs, squeeze the thesis box between their pads
by force (each presses with ``ee_force_n`` along its tool axis), lift it and hold it: friction
and squeeze only, in the simulator's physics."""

from __future__ import annotations

import time

import numpy as np
import pytest

from common.messages import Goal, GoalReply, RobotState, Truth
from common.robot import load_robot
from common.se3 import planar_pose, pose_to_xyzquat
from coordinator.grasps import plan_grasps
from lab.loopback import Fleet
from sim.world_config import BoxConfig, Pose2D, RobotConfig, WorldConfig
from tests.until import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SIZE = (0.5, 0.35, 0.25)
# The thesis box, 1.2 kg: more than one Gen3 Lite's 0.5 kg payload.
BOX = BoxConfig(name="box1", size=SIZE, mass_kg=1.2)
FORCE_N = 25.0
LIFT_M = 0.10


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("squeeze")
    world = WorldConfig(
        name="squeeze",
        robots=[
            RobotConfig(id="d1", start=Pose2D(x=-0.95)),
            RobotConfig(id="d2", start=Pose2D(x=0.95, yaw=np.pi)),
        ],
        boxes=[BOX],
    )
    wf = tmp / "world.yaml"
    wf.write_text(world.to_yaml())
    with Fleet(tmp, fleet="squeeze") as f:
        # Half real time: at 1.0 the simulator, two agents and this process's router overrun the
        # two cores of the machine this runs on, and the agents go without states (the demo's
        # `--rate auto` is 0.5 here for the same reason).
        f.start_sim(wf, rate="0.5")
        for rid in ("d1", "d2"):
            f.start_agent(rid)
        f.wait_alive({f.keys.robot_alive("d1"), f.keys.robot_alive("d2"), f.keys.sim_alive}, 90)
        for rid in ("d1", "d2"):
            f.wait_for(f.keys.robot_state(rid), lambda m: m.mode == "idle", 30)
        yield f


def _state(f: Fleet, rid: str) -> RobotState:
    m = f.latest(f.keys.robot_state(rid))
    assert isinstance(m, RobotState)
    return m


def _box(f: Fleet) -> np.ndarray:
    return _box_pose(f)[:3]


def _box_pose(f: Fleet) -> np.ndarray:
    """The box's true pose (x, y, z [m], quaternion w, x, y, z) at or after the last sim time seen. Sim time, not
    this process's clock: on a loaded machine the observer's decoding can lag by seconds."""
    c = f.latest(f.keys.sim_clock)
    t0 = c.stamp if c is not None else 0.0
    t = f.wait_for(f.keys.sim_truth, lambda m: m.stamp >= t0, 15)[1]
    assert isinstance(t, Truth)
    return np.asarray(t.objects[0].pose, dtype=float)


def _logs(f: Fleet) -> str:
    """The agents' and the simulator's last log lines, for a failure to say what they did."""
    out = []
    for name in ("agent-d1", "agent-d2", "sim"):
        path = f.tmp / f"{name}.log"
        lines = path.read_text(errors="replace").splitlines()[-25:] if path.exists() else []
        out.append(f"--- {name}:\n" + "\n".join(lines))
    return "\n".join(out)


def _box_z(f: Fleet) -> float:
    return float(_box(f)[2])


def _send(f: Fleet, rid: str, goal: Goal) -> None:
    reply = f.query(f.keys.robot_goal(rid), goal, GoalReply)
    assert isinstance(reply, GoalReply) and reply.accepted, reply


def _wait_near(f: Fleet, targets: dict[str, np.ndarray], tol_m: float, timeout_s: float) -> None:
    robot = load_robot()
    for rid, T in targets.items():
        f.wait_for(
            f.keys.robot_state(rid),
            lambda m, T=T: float(np.linalg.norm(robot.fk(m.q)[:3, 3] - T[:3, 3])) < tol_m,
            timeout_s,
        )


def test_two_agents_squeeze_lift_and_hold_the_box_by_force(fleet):
    f = fleet
    p7 = _box_pose(f)
    z0 = float(p7[2])
    T_obj = planar_pose(float(p7[0]), float(p7[1]), 2.0 * float(np.arctan2(p7[6], p7[3])), z0)
    x_faces = next(c for c in plan_grasps(SIZE, "flat") if c.name == "x faces")
    # d1 stands at -x, so it takes the -x face (approach +x).
    grasp = {
        "d1": next(g for g in x_faces.grasps if g.approach_obj[0] > 0),
        "d2": next(g for g in x_faces.grasps if g.approach_obj[0] < 0),
    }
    pre = {r: T_obj @ g.T_obj_pregrasp for r, g in grasp.items()}
    contact = {r: T_obj @ g.T_obj_grasp for r, g in grasp.items()}
    now = _state(f, "d1").stamp
    for r in grasp:
        _send(
            f,
            r,
            Goal(
                stamp=now,
                goal_id=f"pre-{r}",
                kind="ee",
                ee_pose=pose_to_xyzquat(pre[r]),
                tolerance_m=0.01,
                tolerance_rad=0.05,
            ),
        )
    _wait_near(f, pre, 0.015, 60)
    now = _state(f, "d1").stamp
    for r in grasp:
        _send(
            f,
            r,
            Goal(
                stamp=now,
                goal_id=f"press-{r}",
                kind="ee",
                ee_pose=pose_to_xyzquat(contact[r]),
                tolerance_m=0.01,
                tolerance_rad=0.05,
                ee_force_n=FORCE_N,
            ),
        )
    _wait_near(f, contact, 0.012, 30)
    f.wait_for(f.keys.sim_clock, lambda m: m.stamp > now + 3.0, 60)
    assert _box_z(f) == pytest.approx(z0, abs=0.005)  # squeezed, still on the floor
    # Lift 10 cm over 6 s, both ees moving straight up, pressing all the way.
    t0 = _state(f, "d1").stamp + 0.3
    times = t0 + np.linspace(0.0, 6.0, 31)
    s = np.linspace(0.0, 1.0, 31)
    s = 10 * s**3 - 15 * s**4 + 6 * s**5
    for r in grasp:
        poses = []
        for sk in s:
            T = contact[r].copy()
            T[2, 3] += LIFT_M * sk
            poses.append(pose_to_xyzquat(T))
        _send(
            f,
            r,
            Goal(
                stamp=t0 - 0.3,
                goal_id=f"lift-{r}",
                kind="trajectory",
                traj_times=times,
                traj_poses=np.array(poses),
                tolerance_m=0.02,
                tolerance_rad=0.1,
                ee_force_n=FORCE_N,
            ),
        )
    f.wait_for(f.keys.sim_clock, lambda m: m.stamp > times[-1] + 1.0, 90)
    lifted = _box_z(f) - z0
    zs = []
    end = times[-1] + 4.0

    def held_until_end() -> bool:
        """The box's height at the next sim clock tick, and whether the hold is over."""
        _, c = f.wait_for(f.keys.sim_clock, lambda m: True, 15, after=time.monotonic())
        zs.append(_box_z(f) - z0)
        return c.stamp > end

    # 4 s of sim time at half real time; every poll waits for the next tick.
    wait_until(held_until_end, 60, f"the sim clock past {end:.1f} s", poll_s=0.0)
    print(
        f"lifted {lifted * 100:.1f} cm, then over 4 s held between {min(zs) * 100:.1f} and {max(zs) * 100:.1f} cm"
    )
    assert lifted > 0.08, _logs(f)
    assert min(zs) > 0.08, _logs(f)
    for r in grasp:
        assert _state(f, r).mode != "fault"
