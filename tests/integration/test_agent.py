"""The agent as a real process beside a real simulator process, over Zenoh on loopback with
multicast off. Stopped with SIGINT."""

from __future__ import annotations

import math
import time

import msgpack
import numpy as np
import pytest
import zenoh

from common.messages import (
    SCHEMA_VERSION,
    BidReply,
    BidRequest,
    Goal,
    GoalReply,
    Plan,
    RobotState,
    Truth,
    encode,
)
from common.robot import load_robot
from common.se3 import pose_from_xyzquat, pose_to_xyzquat
from lab.loopback import Fleet
from sim.world_config import BoxConfig, BoxPose, Pose2D, RobotConfig, WorldConfig
from tests.until import poll_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

BOX = BoxConfig(
    name="box1", size=(0.5, 0.35, 0.25), mass_kg=1.2, pose=BoxPose(x=1.6, y=-1.6, yaw=1.0)
)


def world() -> WorldConfig:
    return WorldConfig(
        name="agents",
        robots=[
            RobotConfig(id="d1", variant="arm", start=Pose2D(x=-1.5, y=-0.8, yaw=0.0)),
            RobotConfig(id="d2", variant="arm", start=Pose2D(x=-1.5, y=0.8, yaw=0.0)),
            RobotConfig(id="d3", variant="sensors", start=Pose2D(x=0.2, y=-2.2, yaw=0.0)),
        ],
        boxes=[BOX],
    )


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("agents")
    wf = tmp / "world.yaml"
    wf.write_text(world().to_yaml())
    # This process is also the router: it decodes only what the tests read (every joint state
    # and lidar sweep, decoded under the GIL the routing callbacks need, delayed what it routes).
    with Fleet(
        tmp, observe=("robot/*/state", "robot/*/plan", "robot/*/detections", "sim/truth")
    ) as f:
        f.world_file = wf
        f.start_sim(wf)
        for rid in ("d1", "d2", "d3"):
            f.start_agent(rid)
        f.wait_alive(
            {f.keys.robot_alive(r) for r in ("d1", "d2", "d3")} | {f.keys.sim_alive}, timeout_s=90
        )
        # Every agent has a driver state.
        for rid in ("d1", "d2", "d3"):
            f.wait_for(f.keys.robot_state(rid), lambda m: m.mode != "fault", 30)
        yield f


def state(f: Fleet, rid: str) -> RobotState:
    m = f.latest(f.keys.robot_state(rid))
    assert isinstance(m, RobotState)
    return m


def send_goal(f: Fleet, rid: str, goal: Goal) -> GoalReply:
    reply = f.query(f.keys.robot_goal(rid), goal, GoalReply)
    assert isinstance(reply, GoalReply)
    return reply


def test_ee_goal_1_5_m_away_reached_within_1_cm(fleet):
    robot = load_robot()
    st = state(fleet, "d1")
    T0 = robot.fk(st.q)
    T = T0.copy()
    T[:3, 3] += [1.2, -0.8, -0.15]  # 1.45 m away
    assert np.linalg.norm(T[:3, 3] - T0[:3, 3]) > 1.4
    reply = send_goal(
        fleet, "d1", Goal(goal_id="reach1", kind="ee", ee_pose=pose_to_xyzquat(T), stamp=st.stamp)
    )
    assert reply.accepted, reply.reason
    _, done = fleet.wait_for(
        fleet.keys.robot_state("d1"), lambda m: m.goal_id == "reach1" and m.goal_reached, 60
    )
    err = np.linalg.norm(robot.fk(done.q)[:3, 3] - T[:3, 3])
    assert err <= 0.01
    # The plan of the cycle that detected it says so too (it may follow the state by a cycle).
    _, plan = fleet.wait_for(
        fleet.keys.robot_plan("d1"), lambda m: m.goal_id == "reach1" and m.goal_reached, 5
    )
    assert isinstance(plan, Plan) and plan.progress > 0.95


def test_goal_rejections_have_reasons(fleet):
    st = state(fleet, "d1")
    far = pose_to_xyzquat(pose_from_xyzquat([0.0, 0.0, 2.8, 1, 0, 0, 0]))
    r = send_goal(fleet, "d1", Goal(goal_id="high", kind="ee", ee_pose=far, stamp=st.stamp))
    assert not r.accepted and "unreachable" in r.reason
    r = send_goal(fleet, "d3", Goal(goal_id="noarm", kind="ee", ee_pose=far, stamp=st.stamp))
    assert not r.accepted and "no arm" in r.reason
    bad = Goal(goal_id="grip", kind="gripper", stamp=st.stamp)
    assert not send_goal(fleet, "d1", bad).accepted
    raw = msgpack.packb(
        {"type": "goal", "schema": SCHEMA_VERSION, "goal_id": "x", "kind": "teleport"}
    )
    reply = fleet.query(fleet.keys.robot_goal("d1"), raw, GoalReply)
    assert isinstance(reply, GoalReply) and not reply.accepted and "malformed" in reply.reason


def test_bid_reports_feasibility_and_eta(fleet):
    robot = load_robot()
    st = state(fleet, "d2")
    near = robot.fk(st.q)
    near[:3, 3] += [0.6, 0.0, -0.1]
    far = near.copy()
    far[:3, 3] += [1.5, 0.0, 0.0]
    high = pose_from_xyzquat([0.0, 0.0, 2.9, 1, 0, 0, 0])
    req = BidRequest(
        request_id="b1",
        poses=np.stack([pose_to_xyzquat(T) for T in (near, far, high)]),
        object_position=np.array([5.0, 5.0, 0.1]),
        object_size=np.array([0.3, 0.3, 0.2]),
    )
    reply = fleet.query(fleet.keys.robot_bid("d2"), req, BidReply, timeout_s=30)
    assert isinstance(reply, BidReply)
    assert reply.feasible.tolist() == [True, True, False]
    assert 0 < reply.eta_s[0] < reply.eta_s[1]
    assert "unreachable" in reply.reasons[2]


def footprint_gap(a, b) -> float:
    from comanip.report import footprint_distance

    return footprint_distance(tuple(a[:3]), tuple(b[:3]))


def test_crossing_base_goals_keep_clearance_and_plans_react(fleet):
    s1, s2 = state(fleet, "d1"), state(fleet, "d2")
    # Crossing paths: each heads for a point beyond the other's start, through the middle.
    g1 = np.array([0.6, 0.9, 0.0])
    g2 = np.array([0.6, -0.9, 0.0])
    t0 = time.monotonic()
    # d2 sets off a moment after d1, so that they meet mid-crossing rather than at its centre.
    for rid, g, s in (("d1", g1, s1), ("d2", g2, s2)):
        assert send_goal(
            fleet, rid, Goal(goal_id=f"cross-{rid}", kind="base", base_pose=g, stamp=s.stamp)
        ).accepted
        fleet.wait_for(
            fleet.keys.robot_state(rid),
            lambda m, g=f"cross-{rid}": m.goal_id == g and not m.goal_reached,
            10,
        )
        if rid == "d1":
            fleet.wait_for(
                fleet.keys.robot_state("d1"),
                lambda m: float(np.linalg.norm(m.q[:2] - s1.q[:2])) > 0.3,
                20,
            )
            s2 = state(fleet, "d2")
    gaps = []

    def crossed() -> bool:
        a, b = state(fleet, "d1"), state(fleet, "d2")
        gaps.append(footprint_gap(a.q, b.q))
        return a.goal_reached and b.goal_reached

    # The gap is sampled at up to 50 Hz on the way (poll_s), the states arrive at 100 Hz.
    poll_until(crossed, 90, poll_s=0.02)
    t_done = time.monotonic()
    for rid, g in (("d1", g1), ("d2", g2)):
        st = state(fleet, rid)
        assert st.goal_reached, (
            f"{rid} not at its goal {g.tolist()}: base {np.round(st.q[:3], 4).tolist()}, "
            f"|dq| {float(np.linalg.norm(st.dq)):.4f}, dq {np.round(st.dq, 3).tolist()}, mode {st.mode}"
        )
    assert min(gaps) >= 0.10, f"closest footprint gap {min(gaps):.3f} m"
    # d2's plans during the crossing took d1's plans as obstacles (-1: d1's last state, as when
    # d1's plan was stale); from a second in, once d1 has planned for its goal.
    with fleet.cond:
        used = [
            m.peer_plans.get("d1", -2)
            for t, m in fleet.samples[fleet.keys.robot_plan("d2")]
            if t0 + 1.0 < t < t_done
        ]
    assert used and sum(u >= 0 for u in used) >= 0.8 * len(used), (
        f"d1's plan ids in d2's plans: {used[:20]}"
    )


def test_peer_plan_change_is_seen_within_two_cycles(fleet):
    """A's new plan is in one of the first two plans B begins after A published it. A
    measurement during which A itself went into fault (no driver state for 0.2 s on this loaded
    machine: its MPC publishes nothing then, and B rightly drops A's plans as stale) says
    nothing about B: it is taken again, up to 3 times."""
    for attempt in range(3):
        s1 = state(fleet, "d1")
        t_send = time.monotonic()
        goal = np.array([s1.q[0] + (-0.8 if attempt % 2 == 0 else 0.8), s1.q[1], 0.0])
        gid = f"switch{attempt}"
        assert send_goal(
            fleet, "d1", Goal(goal_id=gid, kind="base", base_pose=goal, stamp=s1.stamp)
        ).accepted
        t_a, plan_a = fleet.wait_for(
            fleet.keys.robot_plan("d1"), lambda m, g=gid: m.goal_id == g, 5, after=t_send
        )
        # When A published it, on the one sim clock: the stamp of A's first state after it (A's
        # states and plans leave on one session, in order; a plan is stamped with the state its
        # cycle began from, which on a loaded machine can be tens of ms older). B's plans are
        # then taken by what they began from, not by when they reach this observer (its receive
        # order across publishers is not theirs): of B's first two plans begun at or after A's
        # publication, one must list A's plan (the first can be under way when it arrives).
        d1_states = fleet.keys.robot_state("d1")

        def d1_state_after(t_a: float = t_a, d1_states: str = d1_states) -> bool:
            with fleet.cond:
                return any(t > t_a for t, _ in fleet.samples[d1_states])

        poll_until(d1_state_after, 2)
        with fleet.cond:
            after = [m.stamp for t, m in fleet.samples[d1_states] if t > t_a]
        assert after, "d1 published no state within 2 s of its plan"
        s_pub = max(plan_a.stamp, after[0])
        seen: list[Plan] = []

        def four_seen(s_pub: float = s_pub) -> bool:
            nonlocal seen
            with fleet.cond:
                seen = sorted(
                    (m for _, m in fleet.samples[fleet.keys.robot_plan("d2")] if m.stamp >= s_pub),
                    key=lambda m: m.plan_id,
                )
            return len(seen) >= 4

        poll_until(four_seen, 5)
        ok = any(m.peer_plans.get("d1", -1) >= plan_a.plan_id for m in seen[:2])
        # For a failure: A's plan id, its publication after its stamp [ms of sim time]; each of
        # B's plans as (begun after A's publication [ms], B's plan id, the plan of A it lists).
        told = (
            attempt,
            plan_a.plan_id,
            round((s_pub - plan_a.stamp) * 1e3, 1),
            [
                (round((m.stamp - s_pub) * 1e3, 1), m.plan_id, m.peer_plans.get("d1", -1))
                for m in seen
            ],
        )
        with fleet.cond:
            a_faulted = any(
                t > t_send - 0.3 and isinstance(m, RobotState) and m.mode == "fault"
                for t, m in fleet.samples[fleet.keys.robot_state("d1")]
            )
        if ok or not a_faulted:
            break
    assert ok, told


def test_a_plan_query_gets_the_latest_plan(fleet):
    """``robot/<id>/plan`` answers a get with the plan the agent published last (what a view
    asks for instead of taking in every replan); one get on ``robot/*/plan`` reaches every
    agent."""
    t_ask = time.monotonic()
    with fleet.cond:
        before = max(m.plan_id for _, m in fleet.samples[fleet.keys.robot_plan("d1")])
    plan = fleet.query(fleet.keys.robot_plan("d1"), b"", Plan)
    assert isinstance(plan, Plan) and plan.robot_id == "d1"
    assert plan.plan_id >= before  # not an old one
    # The published plan with that id is the one answered.
    _, published = fleet.wait_for(
        fleet.keys.robot_plan("d1"), lambda m: m.plan_id == plan.plan_id, 5, after=t_ask - 5
    )
    assert np.array_equal(published.base, plan.base) and published.stamp == plan.stamp
    replies = list(
        fleet.session.get(fleet.keys.all_robots("plan"), target=zenoh.QueryTarget.ALL, timeout=10.0)
    )
    got = {str(r.ok.key_expr) for r in replies if r.ok is not None}
    assert got == {fleet.keys.robot_plan(r) for r in ("d1", "d2", "d3")}


def test_box_detection_matches_truth(fleet):
    truth = fleet.wait_for(fleet.keys.sim_truth, lambda m: True, 10)[1]
    assert isinstance(truth, Truth)
    box = next(o for o in truth.objects if o.object_id == "box1")
    T = pose_from_xyzquat(box.pose)
    yaw_true = math.atan2(T[1, 0], T[0, 0])
    # Views through a VLP-16's 3 cm of range noise (the world's): the far sides are unseen and
    # the near ones scatter, so a view is a few centimetres off, and a few degrees. One view in
    # twenty or so is off by more than 5 cm in a side (the fit's own statistics on synthetic
    # sweeps); the median of five consecutive ones is what the detection is judged by.
    dets, after = [], 0.0
    for _ in range(5):
        after, det = fleet.wait_for(
            fleet.keys.robot_detections("d3"), lambda m: m.n_points > 50, 20, after=after
        )
        after += 1e-6
        dets.append(det)
    position = np.median([d.position[:2] for d in dets], axis=0)
    assert np.linalg.norm(position - T[:2, 3]) <= 0.06, [d.position.tolist() for d in dets]
    dyaw = [(d.yaw - yaw_true + math.pi / 2) % math.pi - math.pi / 2 for d in dets]
    assert abs(float(np.median(dyaw))) <= math.radians(5), dyaw
    size = np.median([d.size for d in dets], axis=0)
    np.testing.assert_allclose(
        size, BOX.size, atol=0.05, err_msg=str([d.size.tolist() for d in dets])
    )


def test_garbage_is_counted_and_the_agent_keeps_running(fleet):
    before = state(fleet, "d2").rejected
    rng = np.random.default_rng(0)
    keys = [
        fleet.keys.sim_joint_state("d2"),
        fleet.keys.sim_scan("d2"),
        fleet.keys.robot_plan("d9"),
        fleet.keys.robot_state("d9"),
    ]
    nan_plan = encode(
        Plan(
            robot_id="d9",
            plan_id=1,
            times=np.zeros(1),
            base=np.zeros((1, 3)),
            ee=np.zeros((0, 7)),
            sphere_centres=np.zeros((1, 1, 3)),
            sphere_radii=np.ones(1),
        )
    )
    nan_plan = nan_plan.replace(np.ones(1).tobytes(), np.array([np.nan]).tobytes())
    payloads = [
        rng.bytes(64),
        b"",
        msgpack.packb({"type": "plan", "schema": SCHEMA_VERSION}),
        nan_plan,
        b"\x92" * 2_000_000,
    ]
    sent = 0
    for k in keys:
        for p in payloads:
            fleet.put(k, p)
            sent += 1
    for p in payloads:
        for q in (fleet.keys.robot_goal("d2"), fleet.keys.robot_bid("d2")):
            fleet.query(q, p, GoalReply, timeout_s=5) if q.endswith("goal") else list(
                fleet.session.get(q, payload=p, timeout=2)
            )
            sent += 1
    t = time.monotonic()
    _, st = fleet.wait_for(
        fleet.keys.robot_state("d2"), lambda m: m.rejected >= before + sent - 2, 10, after=t
    )
    assert st.mode != "fault"
    assert fleet.procs["agent-d2"].alive()


def test_killing_the_sim_faults_every_agent_fast_and_restart_recovers(fleet):
    sim = fleet.procs["sim"]
    t_kill = time.monotonic()
    sim.kill()
    latencies = {}
    for rid in ("d1", "d2", "d3"):
        t, m = fleet.wait_for(
            fleet.keys.robot_state(rid), lambda m: m.mode == "fault", 5, after=t_kill
        )
        latencies[rid] = t - t_kill
        assert "driver" in m.fault_reason
    assert max(latencies.values()) <= 0.25, latencies
    t_restart = time.monotonic()
    fleet.start_sim(fleet.world_file)
    for rid in ("d1", "d2", "d3"):
        fleet.wait_for(
            fleet.keys.robot_state(rid), lambda m: m.mode != "fault", 60, after=t_restart
        )
