"""Two carries at once by a fleet of four arm robots, as real processes: a simulator with two
boxes, four agents and a coordinator on a loopback router (multicast off). Both tasks are
submitted together, assigned in one joint round to two disjoint teams, and carried to their
goals side by side, each team keeping clear of the other (ground truth)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import yaml

from common.footprint import footprint_gap_m
from common.messages import TaskEvent, TaskReply, TaskRequest, TaskSpec, Truth
from lab.loopback import Fleet
from sim.world_config import WORLDS_DIR
from tests.until import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROBOTS = ("d1", "d2", "d3", "d4")
# An 8 x 6 m arena, a box in each half, two arm robots by each, looking at it along a diagonal
# (each lidar sees two of its faces: there are no sensor robots to).
STARTS = {
    "d1": (-3.0, -1.2, 0.71),
    "d2": (-0.2, 1.2, -2.43),
    "d3": (0.2, -1.2, 0.71),
    "d4": (3.0, 1.2, -2.43),
}
BOXES = {"box1": (-1.6, 0.0, 0.0), "box2": (1.6, 0.0, 0.0)}
GOALS = {"box1": (-1.6, 1.4, 0.0), "box2": (1.6, -1.4, 0.0)}
# Two carries at once on two cores: the sim clock at a third of real time keeps every agent's
# MPC at its rate (four arm agents take about 1.8 cores at real time).
RATE = "0.35"


def _world(tmp: Path) -> Path:
    base = yaml.safe_load((WORLDS_DIR / "thesis.yaml").read_text())
    base["name"] = "two-teams"
    base["arena"]["size_m"] = [8.0, 6.0]
    base["robots"] = [
        {"id": r, "variant": "arm", "start": dict(zip(("x", "y", "yaw"), STARTS[r], strict=True))}
        for r in ROBOTS
    ]
    (box,) = base["boxes"]
    base["boxes"] = [
        {**box, "name": n, "pose": dict(zip(("x", "y", "yaw"), p, strict=True))}
        for n, p in BOXES.items()
    ]
    wf = tmp / "world.yaml"
    wf.write_text(yaml.safe_dump(base, sort_keys=False))
    return wf


@pytest.mark.timeout(1200)
def test_two_teams_carry_two_boxes_at_once(tmp_path: Path) -> None:
    observe = ("task/*/events", "sim/truth")
    with Fleet(tmp_path, observe=observe) as f:
        f.start_sim(_world(tmp_path), rate=RATE)
        for rid in ROBOTS:
            f.start_agent(rid)
        assert f._map_args is not None and "--fleet" in f._map_args  # four arms: not packaged
        f.start("coordinator", "coordinator", "--db", str(tmp_path / "tasks.db"), *f._map_args)
        f.wait_alive(
            {f.keys.robot_alive(r) for r in ROBOTS} | {f.keys.sim_alive, f.keys.coordinator_alive},
            120,
        )
        fleet_replies: list[TaskReply] = []

        def sees_the_fleet() -> bool:
            reply = f.query(f.keys.coordinator_tasks, TaskRequest(op="fleet"), TaskReply)
            assert isinstance(reply, TaskReply)
            fleet_replies.append(reply)
            up = [e for e in reply.fleet if e.alive and e.variant == "arm" and e.mode != "fault"]
            return len(up) == len(ROBOTS)

        wait_until(sees_the_fleet, 90, "the coordinator to see four arm robots", poll_s=0.2)
        tids = {}
        for obj, goal in GOALS.items():
            # Perception names the boxes as it finds them: each task names its box by where it is.
            spec = TaskSpec(object_at=BOXES[obj][:2], goal=np.array(goal), mass_kg=1.2)
            reply = f.query(
                f.keys.coordinator_tasks, TaskRequest(op="submit", task=spec), TaskReply
            )
            assert isinstance(reply, TaskReply) and reply.ok, reply
            tids[obj] = reply.tasks[0].task_id

        def ended(tid: str) -> TaskEvent | None:
            with f.cond:
                evs = [m for _, m in f.samples.get(f.keys.task_events(tid), [])]
            return next(
                (m for m in evs if isinstance(m, TaskEvent) and m.kind in ("done", "failed")),
                None,
            )

        def events(tid: str) -> list[TaskEvent]:
            with f.cond:
                return [
                    m
                    for _, m in f.samples.get(f.keys.task_events(tid), [])
                    if isinstance(m, TaskEvent)
                ]

        # 60 s of sim time each at most, side by side, at the slowed clock (plus start-up).
        wait_until(
            lambda: all(ended(t) for t in tids.values()),
            900,
            "both carries to end",
            poll_s=1.0,
            show=lambda: {
                o: [(e.kind, e.detail[:80]) for e in events(t)][-3:] for o, t in tids.items()
            },
        )
        for obj, tid in tids.items():
            end = ended(tid)
            assert end is not None and end.kind == "done", (obj, end)
        assigned = {
            obj: next(e for e in events(t) if e.kind == "assigned") for obj, t in tids.items()
        }
        # One joint round: both teams assigned at the same tick, disjoint, each the near pair.
        assert assigned["box1"].stamp == pytest.approx(assigned["box2"].stamp, abs=0.05)
        teams = {}
        for obj, tid in tids.items():
            info = f.query(f.keys.coordinator_tasks, TaskRequest(op="show", task_id=tid), TaskReply)
            assert isinstance(info, TaskReply)
            teams[obj] = set(info.tasks[0].robots)
        assert teams == {"box1": {"d1", "d2"}, "box2": {"d3", "d4"}}, teams
        with f.cond:
            truths = [m for _, m in f.samples.get(f.keys.sim_truth, []) if isinstance(m, Truth)]
        assert truths
        final = {o.object_id: o.pose for o in truths[-1].objects}
        for obj, goal in GOALS.items():
            err = float(np.hypot(final[obj][0] - goal[0], final[obj][1] - goal[1]))
            assert err < 0.1, (obj, err)
        # Across teams, the robots kept clear of each other all along (footprints, truth).
        gap = min(
            footprint_gap_m(t.robots[a], t.robots[b])
            for t in truths
            for a, b in itertools.product(("d1", "d2"), ("d3", "d4"))
            if a in t.robots and b in t.robots
        )
        assert gap > 0.1, gap
