"""Global planning time and path quality on a site map (issue 20's planning targets).

On ``--site``'s map (warehouse by default: rows of shelves, aisles of about 1.6 m) it draws
``--n`` random queries of each kind, every start and goal a free pose (the footprint keeps the
planner's margin there):

* team carries: a box of random size (length 0.30-0.70 m, width 0.25-0.50 m) with its two
  carriers at its x faces, their bases ``STANCE_M`` from the faces and facing the box (the
  thesis demo's stance), from a random pose to another one at any yaw; ``coordinator.planning``
  plans the team as one rigid body: ``carry_plan_ms_p50``/``_p95``/``_p99`` over the queries
  the planner ran for (``carry_straight_fraction`` were clear in a straight line and needed no
  planner; ``carry_plan_ms_p95_all`` counts them too);
* single robots: ``transit_plan_ms_p50``/``_p95`` of a base from a random pose to another.

Both with the settings the coordinator plans with (``coordinator.supervisor.planning_settings``:
its margin, its room to spare where there is, a transit's fewer batches).

The named peer is the same planner at its best: on the first ``--ref-n`` planned carries, the
shortest of ``REF_SEEDS`` runs (other seeds) with no batch limit, each searching for the whole
1 s the settings allow (BIT* is asymptotically optimal: it shortens its path for as long as it
runs). ``path_length_ratio``
(median, p95, max) is the deployed planner's path length over that one's. Failures (no path
within the budget) are counted apart, with their reasons. Planning is single-threaded, in this
process: the figures are thread CPU time beside the wall time.
"""

from __future__ import annotations

import argparse
import math
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from comanip.site_scenario import team_bases as site_team_bases
from common.site_map import SiteMap, load_site_map
from coordinator.planning import (
    FootprintChecker,
    PlanningFailure,
    SE2Path,
    plan_team_carry,
    plan_transit,
    prepare,
    robot_footprint,
    team_footprint,
)
from coordinator.settings import CoordinatorSettings
from coordinator.supervisor import planning_settings

SITES = ("warehouse", "lab", "thesis")
REF_SEEDS = 5
REF_BATCHES = 10_000_000  # more than 1 s holds: the clock ends each reference run
TARGETS = {"carry_plan_ms_p95": 200.0, "transit_plan_ms_p95": 50.0, "path_length_ratio_p95": 1.15}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--site", choices=SITES, default="warehouse", help="the site map (warehouse)")
    p.add_argument("--n", type=int, default=60, help="queries of each kind (60)")
    p.add_argument("--ref-n", type=int, default=10, help="planned carries given a long run (10)")
    p.add_argument("--seed", type=int, default=0, help="the queries' random draw (0)")


def site_map_of(site: str) -> SiteMap:
    root = Path(__file__).resolve().parents[1] / "agents" / "sites" / site / "map.yaml"
    return load_site_map(root)


def team_bases(
    box: tuple[float, float, float], length_m: float
) -> dict[str, tuple[float, float, float]]:
    """The two carriers at the box's x faces, ``STANCE_M`` out, facing it."""
    return site_team_bases(box, (length_m, 0.0, 0.0), 0)


def _free_pose(
    rng: np.random.Generator, checker: FootprintChecker, bounds: np.ndarray, margin: float
) -> tuple[float, float, float]:
    for _ in range(10_000):
        p = (
            float(rng.uniform(bounds[0], bounds[2])),
            float(rng.uniform(bounds[1], bounds[3])),
            float(rng.uniform(-math.pi, math.pi)),
        )
        if checker.clear(p, margin):
            return p
    raise RuntimeError("no free pose found on the site map: is it all occupied?")


def _bounds(site_map: SiteMap) -> np.ndarray:
    rows, cols = site_map.shape
    c = site_map.to_site(np.array([[0.0, 0.0], [0.0, cols], [rows, 0.0], [rows, cols]]))
    return np.array([*c.min(axis=0), *c.max(axis=0)])


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 2) if values else None


def run(args: argparse.Namespace) -> dict[str, Any]:
    if args.n < 1 or args.ref_n < 0:
        raise ValueError(
            f"--n {args.n} / --ref-n {args.ref_n} are not valid: give n >= 1, ref-n >= 0"
        )
    site_map = site_map_of(args.site)
    prepare(site_map)
    # What the coordinator plans with (a carry's room to spare, a transit's batches).
    cfg, transit_cfg = planning_settings(CoordinatorSettings())
    rng = np.random.default_rng(args.seed)
    bounds = _bounds(site_map)
    carries: list[dict[str, Any]] = []
    failures: Counter[str] = Counter()
    for _ in range(args.n):
        size = (float(rng.uniform(0.30, 0.70)), float(rng.uniform(0.25, 0.50)), 0.3)
        shape = team_footprint((0.0, 0.0, 0.0), size, team_bases((0.0, 0.0, 0.0), size[0]))
        checker = FootprintChecker(site_map, shape, cfg.sample_spacing_m)
        start = _free_pose(rng, checker, bounds, cfg.margin_m)
        goal = _free_pose(rng, checker, bounds, cfg.margin_m)
        bases = team_bases(start, size[0])
        w0, c0 = time.perf_counter(), time.thread_time()
        res = plan_team_carry(site_map, start, goal, size, bases, cfg)
        wall_ms, cpu_ms = (time.perf_counter() - w0) * 1e3, (time.thread_time() - c0) * 1e3
        if isinstance(res, PlanningFailure):
            failures[res.reason.value] += 1
            continue
        carries.append(
            {"start": start, "goal": goal, "size": size, "bases": bases, "path": res,
             "wall_ms": wall_ms, "cpu_ms": cpu_ms}
        )  # fmt: skip
    planned = [c for c in carries if not c["path"].straight]
    ratios = []
    for c in planned[: args.ref_n]:
        best = math.inf
        for k in range(REF_SEEDS):
            long = replace(cfg, batches=REF_BATCHES, time_budget_s=1.0, seed=1000 + k)
            ref = plan_team_carry(site_map, c["start"], c["goal"], c["size"], c["bases"], long)
            if isinstance(ref, SE2Path):
                best = min(best, ref.length_m)
        if math.isfinite(best) and best > 0:
            ratios.append(c["path"].length_m / best)
    transits: list[float] = []
    transit_failures: Counter[str] = Counter()
    base_checker = FootprintChecker(site_map, robot_footprint(), cfg.sample_spacing_m)
    for _ in range(args.n):
        start = _free_pose(rng, base_checker, bounds, cfg.margin_m)
        goal = _free_pose(rng, base_checker, bounds, cfg.margin_m)
        w0 = time.perf_counter()
        tr = plan_transit(site_map, start, goal, transit_cfg)
        if isinstance(tr, PlanningFailure):
            transit_failures[tr.reason.value] += 1
        else:
            transits.append((time.perf_counter() - w0) * 1e3)
    walls = [c["wall_ms"] for c in planned]
    out: dict[str, Any] = {
        "site": args.site,
        "n": args.n,
        "seed": args.seed,
        "planner": f"OMPL BIT* + path simplification, {cfg.batches} batches of "
        f"{cfg.samples_per_batch} samples for a carry, {transit_cfg.batches} for a transit "
        f"(at most {cfg.time_budget_s} s), margin {cfg.margin_m} m, room {cfg.room_m} m where "
        f"there is, corners rounded over {cfg.corner_m} m",
        "carry_planned": len(planned),
        "carry_straight_fraction": round((len(carries) - len(planned)) / args.n, 3),
        "carry_failed": dict(failures),
        "carry_plan_ms_p50": _pct(walls, 50),
        "carry_plan_ms_p95": _pct(walls, 95),
        "carry_plan_ms_p99": _pct(walls, 99),
        "carry_plan_cpu_ms_p95": _pct([c["cpu_ms"] for c in planned], 95),
        "carry_plan_ms_p95_all": _pct([c["wall_ms"] for c in carries], 95),
        "carry_path_length_m_median": _pct([c["path"].length_m for c in planned], 50),
        # The planned carries keeping more than the margin (room to spare) and what they keep.
        "carry_roomy_fraction": round(
            sum(c["path"].margin_m > cfg.margin_m + 1e-3 for c in planned) / max(1, len(planned)), 3
        ),
        "carry_clearance_m_median": _pct([c["path"].margin_m for c in planned], 50),
        "transit_planned": len(transits),
        "transit_failed": dict(transit_failures),
        "transit_plan_ms_p50": _pct(transits, 50),
        "transit_plan_ms_p95": _pct(transits, 95),
        "ref_n": len(ratios),
        "path_length_ratio_median": _pct(ratios, 50),
        "path_length_ratio_p95": _pct(ratios, 95),
        "path_length_ratio_max": round(max(ratios), 3) if ratios else None,
        "targets": TARGETS,
    }
    out["within_target"] = {k: (out[k] is not None and out[k] <= v) for k, v in TARGETS.items()}
    return out
