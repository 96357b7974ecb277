"""Fleet: task partitioning at scale, against the sequential assignment, same run.

    comanip bench fleet --json

The scale run (assignment only, no physics): ``--robots`` robots (32) and ``--tasks`` tasks
(16, two grasps each) scattered over 30 x 30 m (``bench.coordination.fleet_instance``), each
task of one of ``--classes`` priorities (3), negotiating in one round. comanip's joint
assignment by priority class (``coordinator.partition.assign_jointly``) against the peer, the
**sequential** assignment: the tasks one after the other, most urgent first, each taking its
own makespan-optimal team from the robots the ones before it left (what a coordinator that
negotiates task by task gets, with the same exact solver for each task).

Keys:
  * ``assign_ms_p50`` / ``assign_ms_p95``: time per round [ms] (target p95 <= 50), beside
    ``sequential_ms_p50`` / ``sequential_ms_p95``;
  * ``top_class_makespan_ratio_median`` / ``_max``: the sequential assignment's makespan of the
    most urgent class over the joint one's (>= 1: the joint assignment is that class's optimum
    over every robot); ``makespan_ratio_median``: the same over every task served by both;
  * ``tasks_served_joint`` / ``tasks_served_sequential``: the median count of tasks given a team
    (the others wait for the next round);
  * ``priority_inversions``: rounds where a task got a team while a more urgent one that either
    assignment could serve waited (must be 0).

With ``--live`` the fleet also works in the physics (:mod:`comanip.fleet_demo`: the fleet world,
six arm robots and two sensor robots, three boxes and two parts, every process as in a real
fleet): ``plain`` (every task at once), ``kill`` (a carrier's agent killed during its team's
approach: its team is repaired from a less urgent task's robots) and ``urgent`` (a task of a
higher priority submitted mid-run, taking robots from tasks that have not grasped). Each run's
``success_rate``, ``makespan_ratio`` (makespan / the tasks' own best times alone),
``min_clearance_m`` (robots' footprints, ground truth), ``repartitions``, ``repartition_ms``
(the loss seen at the network to the new member's first goal) and ``coordinator_cpu_fraction``
(core-seconds per sim-second) go under ``live.<run>``; ``repartition_ms_p50`` over the runs
that had one. Targets: every task done in ``plain``, ``makespan_ratio`` <= 1.5,
``min_clearance_m`` >= 0.12, ``repartition_ms_p50`` <= 100. A run takes about 25 minutes on two
cores (the sim clock at a quarter of real time).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from bench.coordination import fleet_instance
from coordinator.assignment import InfeasibleAssignmentError, assign_makespan
from coordinator.partition import (
    Bids,
    ClaimStage,
    JointResult,
    TaskClaim,
    assign_jointly,
    without_robots,
)

ASSIGN_TARGET_MS = 50.0
LIVE_RUNS = ("plain", "kill", "urgent")
LIVE_KEYS = (
    "success",
    "tasks_submitted",
    "tasks_done",
    "tasks_failed",
    "makespan_s",
    "makespan_lower_bound_s",
    "makespan_ratio",
    "min_clearance_m",
    "min_clearance_pair",
    "box_final_error_m_max",
    "repartitions",
    "repartition_ms",
    "coordinator_cpu_fraction",
    "failure_reason",
    "killed",
    "wall_s",
    "sim_s",
    "sim_rate",
    "report_dir",
)


def live(args: argparse.Namespace) -> dict[str, Any]:
    """The fleet world's runs in the physics, one after the other."""
    from comanip.fleet_demo import KILL_CARRIER, URGENT_TASK, Disturbance, run_fleet

    disturbances = {"plain": Disturbance(), "kill": KILL_CARRIER, "urgent": URGENT_TASK}
    ns = argparse.Namespace(
        rate=args.rate, runs_dir=args.runs_dir, json=True, timeout=None, ideal_sensors=False
    )
    runs: dict[str, Any] = {}
    for name in args.live or LIVE_RUNS:
        res = run_fleet(ns, disturbances[name])
        runs[name] = {k: res.get(k) for k in LIVE_KEYS}
        runs[name]["tasks"] = {
            o: {k: t.get(k) for k in ("status", "reason", "final_error_m", "bound_s")}
            for o, t in res.get("tasks", {}).items()
        }
    tasks = [r["tasks_submitted"] or 0 for r in runs.values()]
    done = [r["tasks_done"] or 0 for r in runs.values()]
    reparts = [r["repartition_ms"] for r in runs.values() if r.get("repartition_ms") is not None]
    return {
        "runs": runs,
        "success_rate": round(sum(done) / sum(tasks), 3) if sum(tasks) else None,
        "repartition_ms_p50": statistics.median(reparts) if reparts else None,
        "targets": {
            "makespan_ratio": 1.5,
            "min_clearance_m": 0.12,
            "repartition_ms_p50": 100.0,
        },
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=int, default=32, help="robots (default 32)")
    parser.add_argument("--tasks", type=int, default=16, help="tasks, two grasps each (16)")
    parser.add_argument("--classes", type=int, default=3, help="priority classes (default 3)")
    parser.add_argument("--repeats", type=int, default=40, help="random rounds (default 40)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--live",
        nargs="*",
        choices=LIVE_RUNS,
        default=None,
        help="also run the fleet world in the physics: these runs (no name: all of them)",
    )
    parser.add_argument("--rate", default="auto", help="the live runs' sim clock (as demo's)")
    parser.add_argument("--runs-dir", default="runs", help="where the live runs' reports go")


def _round(
    rng: np.random.Generator, n_tasks: int, n_robots: int, n_classes: int
) -> tuple[list[str], list[Bids]]:
    ids, tasks = fleet_instance(rng, n_tasks, n_robots)
    bids = [
        Bids(
            TaskClaim(
                t.task_id, int(rng.integers(0, n_classes)), float(i), None, ClaimStage.PENDING
            ),
            t,
        )
        for i, t in enumerate(tasks)
    ]
    return ids, bids


def sequential(ids: Sequence[str], bids: Sequence[Bids]) -> dict[str, tuple[float, ...]]:
    """The peer: most urgent first, each task alone over the robots left. Task id -> ETAs."""
    taken: set[str] = set()
    out: dict[str, tuple[float, ...]] = {}
    order = sorted(bids, key=lambda b: (-b.claim.priority, b.claim.submitted_at))
    for b in order:
        try:
            a = assign_makespan(ids, without_robots(b.grasps, ids, taken))
        except InfeasibleAssignmentError:
            continue
        team = a.teams[0]
        taken.update(team.robots)
        out[b.claim.task_id] = team.eta_s
    return out


def _inversions(bids: Sequence[Bids], res: JointResult, seq: dict[str, tuple[float, ...]]) -> int:
    """Tasks served while a more urgent one that the sequential peer could serve waited."""
    n = 0
    for w in res.waiting:
        wp = next(b.claim.priority for b in bids if b.claim.task_id == w)
        if w not in seq:
            continue
        n += sum(1 for b in bids if b.claim.task_id in res.teams and b.claim.priority < wp)
    return n


def run(args: argparse.Namespace) -> dict[str, Any]:
    for name, least in (("robots", 2), ("tasks", 1), ("classes", 1), ("repeats", 1)):
        if getattr(args, name) < least:
            raise ValueError(f"--{name} {getattr(args, name)} is not valid: give at least {least}")
    rng = np.random.default_rng(args.seed)
    joint_ms: list[float] = []
    seq_ms: list[float] = []
    top_ratio: list[float] = []
    all_ratio: list[float] = []
    served_joint: list[int] = []
    served_seq: list[int] = []
    inversions = 0
    for _ in range(args.repeats):
        ids, bids = _round(rng, args.tasks, args.robots, args.classes)
        t0 = time.perf_counter()
        res = assign_jointly(ids, bids)
        joint_ms.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        seq = sequential(ids, bids)
        seq_ms.append((time.perf_counter() - t0) * 1e3)
        served_joint.append(len(res.teams))
        served_seq.append(len(seq))
        inversions += _inversions(bids, res, seq)
        top = max(b.claim.priority for b in bids)
        top_ids = [b.claim.task_id for b in bids if b.claim.priority == top]
        if all(t in res.teams and t in seq for t in top_ids):
            j = max(max(res.teams[t].eta_s) for t in top_ids)
            s = max(max(seq[t]) for t in top_ids)
            top_ratio.append(s / j)
        both = [t for t in res.teams if t in seq]
        if both:
            j = max(max(res.teams[t].eta_s) for t in both)
            s = max(max(seq[t]) for t in both)
            all_ratio.append(s / j)
    q = lambda xs, p: float(np.percentile(xs, p)) if xs else None  # noqa: E731
    p95 = q(joint_ms, 95)
    return {
        "robots": args.robots,
        "tasks": args.tasks,
        "classes": args.classes,
        "repeats": args.repeats,
        "peer": "sequential: each task alone, most urgent first, exact per task",
        "assign_ms_p50": round(q(joint_ms, 50) or 0.0, 3),
        "assign_ms_p95": round(p95 or 0.0, 3),
        "assign_target_ms": ASSIGN_TARGET_MS,
        "assign_within_target": bool(p95 is not None and p95 <= ASSIGN_TARGET_MS),
        "sequential_ms_p50": round(q(seq_ms, 50) or 0.0, 3),
        "sequential_ms_p95": round(q(seq_ms, 95) or 0.0, 3),
        "top_class_makespan_ratio_median": round(statistics.median(top_ratio), 4)
        if top_ratio
        else None,
        "top_class_makespan_ratio_max": round(max(top_ratio), 4) if top_ratio else None,
        "top_class_rounds": len(top_ratio),
        "makespan_ratio_median": round(statistics.median(all_ratio), 4) if all_ratio else None,
        "tasks_served_joint": statistics.median(served_joint),
        "tasks_served_sequential": statistics.median(served_seq),
        "priority_inversions": inversions,
        **({"live": live(args)} if args.live is not None else {}),
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="comanip bench fleet")
    add_arguments(p)
    print(run(p.parse_args(argv)))
    return 0
