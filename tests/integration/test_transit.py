"""A robot's approach follows its planned transit round the lab's partition: a simulator, two
agents and a coordinator (``--oracle``, on the lab's site map) as real processes on a loopback
router with multicast off. d1 starts south-west of the partition, its grasp lies east of it and
the straight way there runs into the partition; d2 starts east, its way is clear. The task's
approach ends with both at their staging poses, d1 through the 1.2 m opening, and the
simulator's ground truth shows no base ever overlapping a static obstacle. Only the approach is
run: the whole carry in the lab is too long for a test (the carry's goal is a step east)."""

from __future__ import annotations

import json
import math
import sqlite3
import time

import numpy as np
import pytest

from comanip.demo import resolve_rate
from comanip.report import static_clearance
from common.footprint import FOOTPRINT_HALF_M
from common.messages import TaskEvent, TaskOp, TaskReply, TaskRequest, TaskSpec, Truth
from common.site_map import load_site_map, save_site_map
from coordinator.planning import FootprintChecker, robot_footprint
from lab.loopback import Fleet
from sim.site_map import world_site_map
from sim.world_config import (
    WORLDS_DIR,
    BoxConfig,
    BoxPose,
    Pose2D,
    RobotConfig,
    WorldConfig,
    load_world,
)
from tests.until import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROBOTS = ("d1", "d2")
D1_START = Pose2D(x=-0.2, y=-2.3, yaw=0.0)
# East of the partition (x = 0.5), clear of the pillar and the bench there.
BOX = BoxConfig(
    name="box1", size=(0.5, 0.35, 0.25), mass_kg=1.2, pose=BoxPose(x=2.3, y=-0.5, yaw=0.0)
)
PARTITION_X = 0.5
OPENING_HALF_M = 0.6


def static_gap_m(world: WorldConfig, poses: np.ndarray, prefix: str = "") -> float:
    """The least gap [m] between a robot's footprint at ``poses`` (K, 3) and the world's static
    obstacles whose names start with ``prefix`` (with no prefix, the arena's walls too): 0 when
    they overlap (the report's exact shapes)."""
    if prefix:
        arena = world.arena.model_copy(update={"walls": False})
        obstacles = [ob for ob in world.obstacles if ob.name.startswith(prefix)]
        world = world.model_copy(update={"arena": arena, "obstacles": obstacles})
    series = [(float(p[0]), float(p[1]), float(p[2])) for p in poses]
    return static_clearance(world, {"robot": series}, {"robot": FOOTPRINT_HALF_M})[0]


def test_an_approach_behind_the_partition_goes_through_its_opening(tmp_path):
    t_start = time.monotonic()
    world = load_world(WORLDS_DIR / "lab.yaml").model_copy(
        update={
            "robots": [
                RobotConfig(id="d1", variant="arm", start=D1_START),
                RobotConfig(id="d2", variant="arm", start=Pose2D(x=3.3, y=0.6, yaw=math.pi)),
            ],
            "boxes": [BOX],
        }
    )
    wf = tmp_path / "world.yaml"
    wf.write_text(world.to_yaml())
    map_yaml = save_site_map(world_site_map(world), tmp_path / "coordinator-site" / "map.yaml")
    site = load_site_map(map_yaml)
    checker = FootprintChecker(site, robot_footprint(), 0.02)
    with Fleet(tmp_path, observe=("sim/truth", "task/*/events")) as f:
        f.start_sim(wf, rate=resolve_rate("auto"))
        for rid in ROBOTS:
            f.start_agent(rid)
        f.start(
            "coordinator",
            "coordinator",
            "--db",
            str(tmp_path / "tasks.db"),
            "--oracle",
            "--map",
            str(map_yaml),
        )
        f.wait_alive(
            {f.keys.robot_alive(r) for r in ROBOTS} | {f.keys.sim_alive, f.keys.coordinator_alive},
            120,
        )
        replies: list[TaskReply] = []

        def sees_the_fleet() -> bool:
            reply = f.query(f.keys.coordinator_tasks, TaskRequest(op=TaskOp.FLEET), TaskReply)
            assert isinstance(reply, TaskReply)
            replies.append(reply)
            return sum(1 for e in reply.fleet if e.alive and e.variant and e.mode != "fault") == 2

        wait_until(sees_the_fleet, 60, "the coordinator to see the fleet", poll_s=0.2)
        spec = TaskSpec(object_id="box1", goal=np.array([2.4, -0.5, 0.0]), strategy="flat")
        reply = f.query(
            f.keys.coordinator_tasks, TaskRequest(op=TaskOp.SUBMIT, task=spec), TaskReply
        )
        assert isinstance(reply, TaskReply) and reply.ok, reply
        tid = reply.tasks[0].task_id
        key = f.keys.task_events(tid)
        t_sub = time.monotonic()
        _, assigned = f.wait_for(
            key, lambda m: isinstance(m, TaskEvent) and m.kind in ("assigned", "failed"), 90
        )
        assert isinstance(assigned, TaskEvent)
        assert assigned.kind == "assigned", assigned.detail
        # d1's staging base lies east of the partition, and the straight way there is blocked:
        # its transit goes round, d2's is the straight one.
        d = assigned.data
        staging = np.array(
            [d["d1_staging_base_x"], d["d1_staging_base_y"], d["d1_staging_base_yaw"]]
        )
        start = np.array([D1_START.x, D1_START.y, D1_START.yaw])
        assert staging[0] > PARTITION_X + 0.3, staging
        line = np.linspace(start, np.array([staging[0], staging[1], start[2]]), 200)
        assert min(checker.clearance_m(p) for p in line) <= 0.0, "the straight way is clear"
        straight_m = float(np.hypot(*(staging[:2] - start[:2])))
        assert d["d1_transit_m"] > straight_m + 0.2, d
        assert d["d1_transit_straight"] == 0.0, d
        # d2's way is open: at most a swerve round the box and the pillar by its stance (its
        # transit keeps 0.12 m from them where it can), not a detour.
        d2_start = np.array([3.3, 0.6])
        d2_staging = np.array([d["d2_staging_base_x"], d["d2_staging_base_y"]])
        assert d["d2_transit_m"] < 1.3 * float(np.hypot(*(d2_staging - d2_start))) + 0.1, d
        _, staged = f.wait_for(
            key,
            lambda m: (
                isinstance(m, TaskEvent)
                and (m.kind == "failed" or (m.kind == "phase" and m.phase == "pre_grasp"))
            ),
            150,
        )
        assert isinstance(staged, TaskEvent)
        assert staged.kind == "phase", staged.detail
        assert "staging pose" in staged.detail, staged.detail
        t_staged = time.monotonic()
        with f.cond:
            truths = [m for _, m in f.samples[f.keys.sim_truth] if isinstance(m, Truth)]
        d1 = np.array([m.robots["d1"] for m in truths if "d1" in m.robots])
        d2 = np.array([m.robots["d2"] for m in truths if "d2" in m.robots])
        assert len(d1) > 50 and len(d2) > 50
        # No base ever touched the partition or any other static obstacle: the gap between its
        # footprint at its true pose and the world's obstacles (the simulator's geometry).
        gaps = {"d1": static_gap_m(world, d1), "d2": static_gap_m(world, d2)}
        assert gaps["d1"] > 0.0 and gaps["d2"] > 0.0, gaps
        # d1 crossed the partition's line through its opening, and stands by its staging base.
        east = np.flatnonzero(d1[:, 0] > PARTITION_X)
        assert east.size and d1[0, 0] < PARTITION_X
        crossing = d1[east[0]]
        assert abs(crossing[1]) < OPENING_HALF_M - 0.2, crossing
        # (The staging criterion is the end effector's; an EE goal's base target is a soft
        # preference, and the MPC settles the base within a few decimetres of it.)
        assert float(np.hypot(*(d1[-1, :2] - staging[:2]))) < 0.25, (d1[-1], staging)
        partition = static_gap_m(world, d1, "partition")
        # How far d1's base strayed from its planned path in the opening (the plan in the task
        # store).
        with sqlite3.connect(tmp_path / "tasks.db") as db:
            (data,) = db.execute("SELECT data FROM tasks WHERE task_id = ?", (tid,)).fetchone()
        path = np.asarray(json.loads(data)["transit_paths"]["d1"], float)
        stray = max(
            float(np.min(np.hypot(*(path[:, :2] - p[:2]).T)))
            for p in d1
            if abs(p[0] - PARTITION_X) < 0.5
        )
        print(
            f"d1 transit {d['d1_transit_m']:.2f} m (straight {straight_m:.2f} m), least gap to a "
            f"static obstacle d1 {gaps['d1']:.3f} m (to the partition {partition:.3f} m), "
            f"d2 {gaps['d2']:.3f} m; d1 at most {stray:.3f} m off its path in the opening; "
            f"approach "
            f"{t_staged - t_sub:.0f} s, whole test {time.monotonic() - t_start:.0f} s of wall time"
        )
