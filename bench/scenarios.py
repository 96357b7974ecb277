"""Success rate of the cooperative carry over random scenarios, beside ground-truth perception.

Runs ``comanip demo --seed N --json`` for N = seed0 .. seed0 + n - 1 (random box size, mass,
pose, goal and start poses), each a full set of processes, and reports the success rate, the
median sim duration and the failure reasons. The named peer is the same scenarios run with the
simulator's ground truth instead of perception (``--oracle``), on the first ``--peer-n`` seeds:
the gap between the two is what perception costs.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
from collections import Counter
from typing import Any

import numpy as np

# One demo's wall-time limit [s].
DEMO_TIMEOUT_S = 400.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=int, default=20, help="number of random scenarios")
    p.add_argument("--seed0", type=int, default=1000)
    p.add_argument(
        "--peer-n", type=int, default=5, help="scenarios also run with --oracle (0: none)"
    )
    p.add_argument("--strategy", choices=("flat", "two-finger"), default="flat")
    p.add_argument("--rate", default="auto", help="the demos' --rate (default auto)")


def _demo(seed: int, strategy: str, rate: str, oracle: bool) -> dict[str, Any]:
    cmd = [
        sys.executable,
        "-m",
        "comanip",
        "demo",
        "--seed",
        str(seed),
        "--strategy",
        strategy,
        "--rate",
        rate,
        "--json",
    ]
    if oracle:
        cmd.append("--oracle")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=DEMO_TIMEOUT_S)
    except BaseException as exc:
        # Stopped (Ctrl-C, SIGTERM) or out of time: the demo stops its own processes on SIGINT;
        # a SIGKILL would leave its simulator, agents and coordinator running.
        proc.send_signal(signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        if not isinstance(exc, subprocess.TimeoutExpired):
            raise
        return {
            "success": False,
            "failure_reason": f"demo did not finish within {DEMO_TIMEOUT_S:.0f} s",
        }
    lines = [ln for ln in out.strip().splitlines() if ln.startswith("{")]
    if not lines:
        return {
            "success": False,
            "failure_reason": f"demo printed no result (exit {proc.returncode}): {err[-300:]}",
        }
    return json.loads(lines[-1])


def _summary(results: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in results if r.get("success")]
    durations = [r["sim_duration_s"] for r in ok if r.get("sim_duration_s") is not None]
    reasons = Counter(
        str(r.get("failure_reason", ""))[:80] for r in results if not r.get("success")
    )
    return {
        "success_rate": round(len(ok) / len(results), 3) if results else 0.0,
        "median_sim_duration_s": round(float(np.median(durations)), 2) if durations else None,
        "median_wall_s": round(float(np.median([r.get("wall_s", 0.0) for r in results])), 1)
        if results
        else None,
        "failures": dict(reasons),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    seeds = list(range(args.seed0, args.seed0 + args.n))
    ours = [_demo(s, args.strategy, args.rate, oracle=False) for s in seeds]
    out = {"n": len(ours), **_summary(ours)}
    if args.peer_n > 0:
        peer = [_demo(s, args.strategy, args.rate, oracle=True) for s in seeds[: args.peer_n]]
        ps = _summary(peer)
        out["oracle_success_rate"] = ps["success_rate"]
        out["oracle_median_sim_duration_s"] = ps["median_sim_duration_s"]
        ours_first = _summary(ours[: args.peer_n])
        out["success_rate_same_seeds"] = ours_first["success_rate"]
    return out
