"""``comanip bench faults``: the fault matrix and its JSON summary.

Every fault of :data:`lab.faults.FAULTS` at every phase group, each in a fresh
:class:`lab.faults.FaultLab` (``--one-lab``: all in one), the fleet across network namespaces
(:mod:`lab.faults` says what each fault does and what is measured), then the malformed input
from the fuzz tests' payload generators and unauthorized actions against the real processes of
the TLS setup of ``comanip security init`` (:mod:`bench.fault_input`). Writes ``faults.json``
to the work directory and returns the summary.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from lab.faults import FAULTS, PHASE_GROUPS, FaultLab, FaultResult, inject

log = logging.getLogger("comanip.bench.faults")


def run_matrix(
    workdir: Path,
    faults: Sequence[str],
    groups: Sequence[str],
    robots: Sequence[str],
    oracle: bool,
    robot: str = "d1",
    netem: str = "auto",
    fresh_lab_per_fault: bool = True,
    phase_timeout_s: float = 240.0,
    on_result: Callable[[FaultResult], None] | None = None,
    until_end_s: float = 240.0,
) -> tuple[list[FaultResult], dict[str, int]]:
    """Every fault at every phase group, each judged by whether its task then completes
    (``until_end_s`` after healing at most). Returns the results and the lab-wide counts
    (``tasks_lost``, ``process_crashes``)."""
    results: list[FaultResult] = []
    counts = {"tasks_lost": 0, "process_crashes": 0, "tasks_submitted": 0, "unclean_exits": 0}
    plan = [(g, f) for g in groups for f in faults]
    chunks = [[p] for p in plan] if fresh_lab_per_fault else [plan]
    for n, chunk in enumerate(chunks):
        with FaultLab(workdir / f"lab{n:02d}", robots=robots, oracle=oracle, netem=netem) as lab:
            for group, fault in chunk:
                res = inject(lab, fault, group, robot, phase_timeout_s, until_end_s=until_end_s)
                results.append(res)
                if on_result:
                    on_result(res)
            counts["tasks_lost"] += lab.tasks_lost()
            counts["tasks_submitted"] += len(lab.submitted)
            lab.check_crashes()
            counts["process_crashes"] += len(lab.crashes)
        counts["unclean_exits"] += len(lab.unclean)
        if lab.unclean:
            log.warning("unclean exits: %s", lab.unclean)
    return results, counts


def summarize(
    results: Sequence[FaultResult], counts: dict[str, int], input_counts: dict[str, Any]
) -> dict[str, Any]:
    injected = [r for r in results if r.injected]
    stops = [r.stop_latency_s for r in injected if r.stop_latency_s is not None]
    detects = [r.detect_latency_s for r in injected if r.detect_latency_s is not None]
    dogs = [r.watchdog_s for r in injected if r.watchdog_s is not None]
    return {
        "faults_injected": len(injected),
        "faults_not_reached": len(results) - len(injected),
        "faults_not_reached_which": [
            f"{r.fault} at {r.phase_wanted}" for r in results if not r.injected
        ],
        "unrecovered": sum(1 for r in injected if not r.recovered),
        # The former criterion (the task resumed, was re-planned or ended after healing) beside
        # today's (it completed): how many resumed and still did not complete.
        "unresumed": sum(1 for r in injected if not r.resumed),
        "resumed_not_completed": sum(1 for r in injected if r.resumed and not r.recovered),
        "tasks_done_box_at_goal": sum(1 for r in injected if r.end == "done" and r.recovered),
        "tasks_lost": counts["tasks_lost"],
        "process_crashes": counts["process_crashes"],
        "unclean_exits": counts["unclean_exits"],
        "tasks_submitted": counts["tasks_submitted"],
        "max_stop_latency_s": max(stops) if stops else None,
        "max_detect_latency_s": max(detects) if detects else None,
        "max_watchdog_latency_s": max(dogs) if dogs else None,
        **input_counts,
        "results": [asdict(r) for r in results],
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--faults", default=",".join(FAULTS), help=f"comma-separated, of {', '.join(FAULTS)}"
    )
    p.add_argument(
        "--phases", default="approach,carry", help=f"comma-separated, of {', '.join(PHASE_GROUPS)}"
    )
    p.add_argument(
        "--robot", default="d1", help="the robot that is partitioned, killed or impaired"
    )
    p.add_argument(
        "--oracle",
        action="store_true",
        help="ground-truth perception, agents d1 and d2 only (lighter)",
    )
    p.add_argument(
        "--netem",
        choices=("auto", "netem", "nfqueue"),
        default="auto",
        help="link impairment backend",
    )
    p.add_argument(
        "--phase-timeout", type=float, default=240.0, help="wait this long for the phase [s]"
    )
    p.add_argument(
        "--one-lab",
        action="store_true",
        help="inject every fault into one fleet, one after another",
    )
    p.add_argument(
        "--until-end",
        type=float,
        default=240.0,
        help="after healing, wait this long for the task to end [s]: recovery is its completion",
    )
    p.add_argument(
        "--malformed", type=int, default=1000, help="malformed payloads to send (0: skip)"
    )
    p.add_argument("--workdir", default=None, help="logs and stores (default: runs/faults-<time>)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    faults = [f for f in args.faults.split(",") if f]
    groups = [g for g in args.phases.split(",") if g]
    for f in faults:
        if f not in FAULTS:
            raise SystemExit(f"fault {f!r} is not valid: use {', '.join(FAULTS)}")
    for g in groups:
        if g not in PHASE_GROUPS:
            raise SystemExit(f"phase {g!r} is not valid: use {', '.join(PHASE_GROUPS)}")
    workdir = Path(args.workdir or f"runs/faults-{time.strftime('%Y%m%d-%H%M%S')}").resolve()
    robots = ("d1", "d2") if args.oracle else ("d1", "d2", "d3", "d4")
    os.environ.setdefault("MUJOCO_GL", "osmesa")

    def progress(r: FaultResult) -> None:
        print(
            f"# {r.phase_wanted:<8} {r.fault:<20} injected={r.injected} at={r.phase_at_injection} stop={r.stop_latency_s} "
            f"detect={r.detect_latency_s} rejoin={r.rejoin_s} -> {r.outcome} end={r.end!r} "
            f"box_err={r.box_error_m} recovered={r.recovered} {'; '.join(r.notes)}",
            file=sys.stderr,
            flush=True,
        )

    results, counts = run_matrix(
        workdir,
        faults,
        groups,
        robots,
        args.oracle,
        args.robot,
        args.netem,
        fresh_lab_per_fault=not args.one_lab,
        phase_timeout_s=args.phase_timeout,
        on_result=progress,
        until_end_s=args.until_end,
    )
    from bench.fault_input import input_hardening

    input_counts = input_hardening(workdir / "input", args.malformed)
    out = summarize(results, counts, input_counts)
    out["conditions"] = {
        "robots": list(robots),
        "perception": "ground truth" if args.oracle else "fused (lidar)",
        "robot_at_fault": args.robot,
        "phases": groups,
        "fresh_lab_per_fault": not args.one_lab,
        "netem_backend": args.netem,
        "recovery": (
            "the task ends done with the box at its goal by the simulator's ground truth "
            "(coordinator place tolerances), within --until-end "
            f"{args.until_end:.0f} s of healing; for netem also failed with a reason while every "
            "robot stands still. A resumed task that does not end is unrecovered."
        ),
    }
    out["workdir"] = str(workdir)
    (workdir / "faults.json").write_text(json.dumps(out, indent=2, default=str))
    return out
