"""Success rate of the cooperative carry over random scenarios, beside ground-truth perception.

Runs ``comanip demo --site S --seed N --json`` for N = seed0 .. seed0 + n - 1 (random box size,
mass, pose, goal and start poses; on a cluttered site, robots anywhere free and obstacles between
the box and its goal), each a full set of processes, and reports the success rate, the
median sim duration and the failure reasons. The named peer is the same scenarios run with the
simulator's ground truth instead of perception (``--oracle``), on the first ``--peer-n`` seeds:
the gap between the two is what perception costs.

The demos run with the world's sensor noise (datasheet figures) and every agent localizing on
the site map; ``ideal_*`` are the same figures with exact sensors (``--ideal-sensors``) on the
first ``--ideal-n`` seeds, so the cost of real sensing shows beside them.

A demo that runs past ``--timeout-s`` is stopped and counts as a failure, at the limit in
``median_wall_s`` (``timed_out`` says how many); ``failed_seeds`` lists each failed seed with its
reason. The seeds, the limit and the options are in the output.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import secrets
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from bench.campaign import DemoJob, node_throughput, run_campaign
from comanip.scenario import BASE_CHOICES, SITES

# One demo's wall-time limit [s] (on a site, whose tasks may take twice the sim time).
DEMO_TIMEOUT_S = 400.0
SITE_DEMO_TIMEOUT_S = 720.0


# `--seed0 random` draws the first seed from here (far from the development seeds 1000-1019).
RANDOM_SEED0_RANGE = (100_000, 2**31 - 10_000)


def parse_seed0(text: str) -> int | None:
    """``--seed0``: a non-negative integer, or ``random`` (None: draw one when the bench runs)."""
    if text.strip().lower() == "random":
        return None
    value = int(text) if text.strip().isdigit() else -1
    if value < 0:
        raise argparse.ArgumentTypeError(
            f"seed0 {text!r} is not valid: give a non-negative integer or 'random'"
        )
    return value


def draw_seed0() -> int:
    """A first seed from the operating system's entropy: a range nobody has tuned for."""
    lo, hi = RANDOM_SEED0_RANGE
    return lo + secrets.randbelow(hi - lo)


def result_name(args: argparse.Namespace) -> str:
    """The result file's name: ``scenarios``, with ``_<site>`` on a site, ``_<base>`` for
    carriers that are not omnidirectional and ``_two_finger`` for pinches
    (``scenarios_lab_differential``)."""
    parts = ["scenarios"]
    if args.site != "thesis":
        parts.append(args.site)
    if getattr(args, "base", "omni") != "omni":
        parts.append(args.base)
    if getattr(args, "strategy", "flat") != "flat":
        parts.append(args.strategy.replace("-", "_"))
    return "_".join(parts)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=int, default=20, help="number of random scenarios")
    p.add_argument(
        "--seed0",
        type=parse_seed0,
        default=1000,
        help="first seed; the demos run seeds seed0 .. seed0 + n - 1 (default 1000); 'random' "
        "draws a fresh range (printed at the start and in the output)",
    )
    p.add_argument(
        "--timeout-s",
        type=float,
        default=None,
        help=f"one demo's wall-time limit [s]; a demo past it fails (default {DEMO_TIMEOUT_S:.0f}, "
        f"on a site {SITE_DEMO_TIMEOUT_S:.0f})",
    )
    p.add_argument(
        "--peer-n", type=int, default=5, help="scenarios also run with --oracle (0: none)"
    )
    p.add_argument(
        "--ideal-n", type=int, default=5, help="scenarios also run with --ideal-sensors (0: none)"
    )
    p.add_argument(
        "--ideal-sensors",
        action="store_true",
        help="run the main scenarios with exact sensors too (no noise anywhere)",
    )
    p.add_argument("--strategy", choices=("flat", "two-finger"), default="flat")
    p.add_argument(
        "--base",
        choices=BASE_CHOICES,
        default="omni",
        help="the carriers' bases: omni, differential, or mixed (d1 omni, d2 differential)",
    )
    p.add_argument(
        "--site",
        choices=SITES,
        default="thesis",
        help="the world the scenarios are drawn on (default thesis, the open arena); lab and "
        "warehouse start the robots anywhere free with obstacles between the box and its goal",
    )
    p.add_argument("--rate", default="auto", help="the demos' --rate (default auto)")
    p.add_argument(
        "--ray",
        metavar="auto|ADDRESS",
        default=None,
        help="run each demo as a Ray task on the cluster's nodes: 'auto' joins this machine's "
        "cluster or starts a local one, else a cluster address (ray://head:10001); without "
        "it the demos run here one after another",
    )
    p.add_argument(
        "--cpus-per-scenario",
        type=float,
        default=2.0,
        help="with --ray: the CPUs each demo's fleet is given by Ray's scheduler (default 2)",
    )
    p.add_argument(
        "--runs-dir",
        default="runs",
        help="where the demos' report folders go (with --ray: on the node that ran each, "
        "under campaign-<time>/<seed>)",
    )


def _demo(job: DemoJob, runs_dir: Path | None = None) -> dict[str, Any]:
    """One demo's JSON result, with its ``seed``; ``timed_out`` and ``wall_s`` (the limit) when
    it ran out of time, the bench's own wall time when the demo did not say."""
    t0 = time.monotonic()
    out = _run_demo(job, runs_dir)
    out.setdefault("wall_s", round(time.monotonic() - t0, 1))
    return {"seed": job.seed, **out}


def _run_demo(job: DemoJob, runs_dir: Path | None = None) -> dict[str, Any]:
    timeout_s = job.timeout_s
    cmd = [
        sys.executable,
        "-m",
        "comanip",
        "demo",
        "--site",
        job.site,
        "--seed",
        str(job.seed),
        "--strategy",
        job.strategy,
        "--base",
        job.base,
        "--rate",
        job.rate,
        "--json",
    ]
    if job.oracle:
        cmd.append("--oracle")
    if job.ideal:
        cmd.append("--ideal-sensors")
    if runs_dir is not None:
        cmd += ["--runs-dir", str(runs_dir)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except BaseException as exc:
        # Stopped (Ctrl-C, SIGTERM) or out of time: the demo stops its own processes on SIGINT.
        # One that does not within 30 s is killed with them: its simulator, agents and
        # coordinator (each in a process group of its own) would otherwise run on for good.
        proc.send_signal(signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            kill_tree(proc.pid)
            out, err = proc.communicate()
        if not isinstance(exc, subprocess.TimeoutExpired):
            raise
        return {
            "success": False,
            "timed_out": True,
            "wall_s": timeout_s,
            "failure_reason": f"demo did not finish within {timeout_s:.0f} s",
        }
    lines = [ln for ln in out.strip().splitlines() if ln.startswith("{")]
    if not lines:
        return {
            "success": False,
            "failure_reason": f"demo printed no result (exit {proc.returncode}): {err[-300:]}",
        }
    return json.loads(lines[-1])


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (children, their children, ...), from /proc."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", encoding="ascii") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue  # gone meanwhile
        children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def kill_tree(pid: int) -> None:
    """SIGKILL ``pid`` and every process below it."""
    for p in [*descendants(pid), pid]:
        with contextlib.suppress(ProcessLookupError):
            os.kill(p, signal.SIGKILL)


def summarize(results: list[dict[str, Any]], timeout_s: float = DEMO_TIMEOUT_S) -> dict[str, Any]:
    """The figures of a list of demo results (pure). A demo that timed out counts at the limit
    ``timeout_s`` in ``median_wall_s`` (its own ``wall_s`` if it has one, else the limit), never
    as 0; ``timed_out`` counts them; ``failed_seeds`` is every failure, in order, as
    ``{"seed", "reason"}``. A task the coordinator refused before anything moved (a box its
    grasp cannot hold) is no failure: ``success_rate`` counts the tasks tried,
    ``success_rate_drawn`` every scenario drawn, and ``refused_seeds`` says why each was not."""
    refused = [r for r in results if r.get("refused")]
    tried = [r for r in results if not r.get("refused")]
    ok = [r for r in tried if r.get("success")]
    durations = [r["sim_duration_s"] for r in ok if r.get("sim_duration_s") is not None]
    failed = [r for r in tried if not r.get("success")]
    reasons = Counter(str(r.get("failure_reason", ""))[:80] for r in failed)
    walls = [
        max(float(r.get("wall_s") or 0.0), timeout_s) if r.get("timed_out") else r.get("wall_s")
        for r in results
    ]
    known = [float(w) for w in walls if w is not None]
    loc = [
        float(r["localization_error_m_max"])
        for r in results
        if r.get("localization_error_m_max") is not None
    ]
    stretch = [
        float(r["max_grasp_stretch_m"]) for r in ok if r.get("max_grasp_stretch_m") is not None
    ]
    seen_stretch = [
        float(r["max_grasp_stretch_estimated_m"])
        for r in ok
        if r.get("max_grasp_stretch_estimated_m") is not None
    ]
    errors = [float(r["box_final_error_m"]) for r in ok if r.get("box_final_error_m") is not None]
    static = [
        float(r["min_static_clearance_m"])
        for r in ok
        if r.get("min_static_clearance_m") is not None
    ]
    plans = [float(r["plan_ms"]) for r in results if r.get("plan_ms") is not None]
    paths = [float(r["path_length_m"]) for r in ok if r.get("path_length_m") is not None]
    return {
        "success_rate": round(len(ok) / len(tried), 3) if tried else 0.0,
        "success_rate_drawn": round(len(ok) / len(results), 3) if results else 0.0,
        "refused": len(refused),
        "median_sim_duration_s": round(float(np.median(durations)), 2) if durations else None,
        "median_wall_s": round(float(np.median(known)), 1) if known else None,
        "max_wall_s": round(max(known), 1) if known else None,
        "timed_out": sum(1 for r in results if r.get("timed_out")),
        "localization_error_m_max": round(max(loc), 4) if loc else None,
        "localization_error_m_median": round(float(np.median(loc)), 4) if loc else None,
        "max_grasp_stretch_m": round(max(stretch), 4) if stretch else None,
        "max_grasp_stretch_estimated_m": round(max(seen_stretch), 4) if seen_stretch else None,
        "box_final_error_m_median": round(float(np.median(errors)), 4) if errors else None,
        "box_final_error_m_max": round(max(errors), 4) if errors else None,
        "regrasps": sum(int(r.get("regrasps") or 0) for r in results),
        # Static obstacles (the cluttered sites): the closest any success came to one, how
        # many runs touched one (each a failure), the carries' planned path and planning time.
        "min_static_clearance_m": round(min(static), 4) if static else None,
        "static_contact_runs": sum(1 for r in results if r.get("static_contacts")),
        "path_length_m_median": round(float(np.median(paths)), 2) if paths else None,
        "plan_ms_p95": round(float(np.percentile(plans, 95)), 1) if plans else None,
        "failures": dict(reasons),
        "failed_seeds": [
            {"seed": r.get("seed"), "reason": str(r.get("failure_reason", ""))[:200]}
            for r in failed
        ],
        "refused_seeds": [
            {"seed": r.get("seed"), "reason": str(r.get("failure_reason", ""))[:200]}
            for r in refused
        ],
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    drawn = args.seed0 is None
    seed0 = draw_seed0() if drawn else args.seed0
    seeds = list(range(seed0, seed0 + args.n))
    if drawn:
        print(f"seeds {seeds[0]}..{seeds[-1]}, drawn at random", file=sys.stderr, flush=True)
    limit = args.timeout_s
    if limit is None:
        limit = DEMO_TIMEOUT_S if args.site == "thesis" else SITE_DEMO_TIMEOUT_S
    ideal = bool(args.ideal_sensors)
    campaign = str(Path(args.runs_dir) / time.strftime("campaign-%Y%m%d-%H%M%S"))

    def job(seed: int, oracle: bool, exact: bool) -> DemoJob:
        return DemoJob(
            seed, args.strategy, args.rate, oracle, limit, exact, campaign, args.site, args.base
        )

    jobs = [job(s, False, ideal) for s in seeds]
    if args.ideal_n > 0 and not ideal:
        jobs += [job(s, False, True) for s in seeds[: args.ideal_n]]
    if args.peer_n > 0:
        jobs += [job(s, True, False) for s in seeds[: args.peer_n]]
    ray_nodes = None
    if args.ray is not None:
        t0 = time.monotonic()
        results = run_campaign(jobs, args.ray, args.cpus_per_scenario)
        ray_nodes = {
            "address": args.ray,
            "cpus_per_scenario": args.cpus_per_scenario,
            "campaign_wall_s": round(time.monotonic() - t0, 1),
            "nodes": node_throughput(results),
        }
    else:
        here = Path(args.runs_dir)
        results = [_demo(j, here) for j in jobs]
    ours = results[: len(seeds)]
    out: dict[str, Any] = {
        "n": len(ours),
        "site": args.site,
        "seeds": seeds,
        "seed0_drawn": drawn,
        "strategy": args.strategy,
        "base": args.base,
        "rate": args.rate,
        "sensors": "ideal" if ideal else "noisy (datasheet figures), localizing on the site map",
        "demo_timeout_s": limit,
        **summarize(ours, limit),
    }
    rest = results[len(seeds) :]
    if args.ideal_n > 0 and not ideal:
        k = min(args.ideal_n, len(seeds))
        exact, rest = rest[:k], rest[k:]
        es = summarize(exact, limit)
        out["ideal_n"] = len(exact)
        out.update({f"ideal_{k}": v for k, v in es.items() if k != "failures"})
        out["success_rate_same_seeds_as_ideal"] = summarize(ours[: args.ideal_n], limit)[
            "success_rate"
        ]
    if args.peer_n > 0:
        peer = rest
        ps = summarize(peer, limit)
        out["oracle_n"] = len(peer)
        out["oracle_success_rate"] = ps["success_rate"]
        out["oracle_median_sim_duration_s"] = ps["median_sim_duration_s"]
        out["oracle_timed_out"] = ps["timed_out"]
        out["oracle_failed_seeds"] = ps["failed_seeds"]
        out["success_rate_same_seeds"] = summarize(ours[: args.peer_n], limit)["success_rate"]
    if ray_nodes is not None:
        out["ray"] = ray_nodes
    return out
