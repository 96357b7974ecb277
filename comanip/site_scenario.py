"""Scenarios on a cluttered site (``lab``, ``warehouse``): the box, its goal and the robots'
starts drawn at random free poses of the site's world, with obstacles between the box and its
goal, and the carriers starting wherever they were left rather than beside the box.

Every draw is checked against the site map (the survey of the world's walls and fixed objects,
the map the agents and the coordinator load) with the coordinator's own planner, so that a
scenario is one the system should be able to do:

* the box and the goal: the team (the box with a carrier at each face of one opposite pair,
  ``STANCE_M`` out) keeps ``TEAM_ROOM_M`` from every obstacle at both, the goal is
  ``MIN_SITE_GOAL_M`` to ``MAX_SITE_GOAL_M`` away in a straight line, and the team's carry is planned and is not the straight motion
  (something stands between them);
* the carriers (d1, d2): free poses anywhere on the site, ``ROBOT_ROOM_M`` from everything and
  ``MIN_START_FROM_BOX_M`` from the box, with a planned transit to their stance round the box
  and the sensor robots (as the coordinator plans it);
* the sensor robots (d3, d4), which hold their place: poses from which the lidar sees the box
  (the line to it crosses no occupied cell) within ``SENSOR_RANGE_M``, out of the team's way
  along its planned carry (``SENSOR_ROOM_M``).

A draw that finds no place for one of them starts again from the box, with the same random
numbers going on, so a seed still gives one scenario.
"""

from __future__ import annotations

import math
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from comanip.scenario import BOX_MASS_KG, Scenario, draw_box_size
from common.errors import InvalidInputError
from common.footprint import FOOTPRINT_HALF_M, footprint_gap_m
from common.messages import GraspStrategy
from common.se3 import wrap_angle
from common.site_map import SiteMap
from coordinator.blockage import Blocker, with_blockers
from sim.site_map import world_site_map
from sim.world_config import WorldConfig, load_world

if TYPE_CHECKING:
    from coordinator.planning import Rect

#: Base centre to the box face it grips [m] (the bids' stances are within a few cm of it).
STANCE_M = 0.55
TEAM_ROOM_M = 0.25
MIN_SITE_GOAL_M = 1.5
MAX_SITE_GOAL_M = 4.5
ROBOT_ROOM_M = 0.3
MIN_START_FROM_BOX_M = 1.5
SENSOR_RANGE_M = (1.5, 2.4)
SENSOR_ROOM_M = 0.4
MAX_DRAWS = 2000
MAX_ATTEMPTS = 20


@cache
def site_world(site: str) -> tuple[WorldConfig, SiteMap]:
    """The site's world file and its site map."""
    cfg = load_world(site)
    return cfg, world_site_map(cfg)


def team_bases(
    box: tuple[float, float, float], size: tuple[float, float, float], axis: int
) -> dict[str, tuple[float, float, float]]:
    """The two carriers at the box's faces across its ``axis`` (0: the x faces, 1: the y
    faces), ``STANCE_M`` out, each facing the box."""
    x, y, yaw = box
    a = yaw + (0.0 if axis == 0 else math.pi / 2)
    r = size[axis] / 2 + STANCE_M
    c, s = math.cos(a), math.sin(a)
    return {
        "d1": (x - r * c, y - r * s, wrap_angle(a)),
        "d2": (x + r * c, y + r * s, wrap_angle(a + math.pi)),
    }


def _bounds(cfg: WorldConfig, inset_m: float) -> tuple[float, float]:
    return cfg.arena.size_m[0] / 2 - inset_m, cfg.arena.size_m[1] / 2 - inset_m


class _NoDrawError(Exception):
    """One draw found no place for something: the next draw starts again from the box."""


def random_site_scenario(site: str, seed: int, strategy: GraspStrategy = "flat") -> Scenario:
    """A scenario on ``site`` drawn from ``seed`` (the same seed, the same scenario)."""
    if site == "thesis":
        raise InvalidInputError("site 'thesis' draws its scenarios with random_scenario")
    rng = np.random.default_rng(seed)
    for _ in range(MAX_ATTEMPTS):
        try:
            return _draw(site, seed, strategy, rng)
        except _NoDrawError:
            continue
    raise InvalidInputError(
        f"site {site!r}: no scenario found for seed {seed} in {MAX_ATTEMPTS} draws"
    )


def _draw(site: str, seed: int, strategy: GraspStrategy, rng: np.random.Generator) -> Scenario:
    from coordinator import planning

    cfg, site_map = site_world(site)
    planning.prepare(site_map)
    L, W, H = draw_box_size(rng)
    size = (round(L, 3), round(W, 3), round(H, 3))
    hx, hy = _bounds(cfg, 0.4)
    settings = planning.PlanningSettings()

    def pose() -> tuple[float, float, float]:
        return (
            float(rng.uniform(-hx, hx)),
            float(rng.uniform(-hy, hy)),
            float(rng.uniform(-math.pi, math.pi)),
        )

    def team_clear(box: tuple[float, float, float], axis: int) -> bool:
        fp = planning.team_footprint(box, size, team_bases(box, size, axis))
        return planning.FootprintChecker(site_map, fp, settings.sample_spacing_m).clear(
            box, TEAM_ROOM_M
        )

    for _ in range(MAX_DRAWS):
        box = pose()
        axes = [a for a in (1, 0) if team_clear(box, a)]
        if not axes:
            continue
        goal = pose()
        if not MIN_SITE_GOAL_M <= math.hypot(goal[0] - box[0], goal[1] - box[1]) <= MAX_SITE_GOAL_M:
            continue
        axis = axes[0]
        if not team_clear(goal, axis):
            continue
        res = planning.plan_team_carry(
            site_map, box, goal, size, team_bases(box, size, axis), settings
        )
        if isinstance(res, planning.SE2Path) and not res.straight:
            break
    else:
        raise _NoDrawError
    stances = team_bases(box, size, axis)
    robot = planning.FootprintChecker(
        site_map, planning.robot_footprint(), settings.sample_spacing_m
    )
    starts: dict[str, tuple[float, float, float]] = {}
    box_xy = np.array(box[:2])
    path = res.poses[:: max(1, len(res.poses) // 40)]
    team = planning.team_footprint(box, size, stances).rects
    # The sensor robots first: they hold their place, so the carriers' transits go round them
    # (and round the box), as the coordinator plans them.
    for rid in ("d3", "d4"):
        for _ in range(MAX_DRAWS):
            p = pose()
            d = math.hypot(p[0] - box[0], p[1] - box[1])
            if not SENSOR_RANGE_M[0] <= d <= SENSOR_RANGE_M[1] or not robot.clear(p, ROBOT_ROOM_M):
                continue
            if any(footprint_gap_m(p, q) < 2 * ROBOT_ROOM_M for q in starts.values()):
                continue
            # Facing the box, with the line from the lidar to the box's near face clear.
            p = (p[0], p[1], math.atan2(box[1] - p[1], box[0] - p[0]))
            if not site_map.line_of_sight(np.array(p[:2]), box_xy, 0.5 * size[1]):
                continue
            if _gap_to_team(p, path, team) < SENSOR_ROOM_M:
                continue
            starts[rid] = p
            break
        else:
            raise _NoDrawError
    blocked = with_blockers(
        site_map,
        [Blocker("box", box, (size[0] / 2, size[1] / 2))]
        + [Blocker(r, q, FOOTPRINT_HALF_M) for r, q in starts.items()],
    )
    for rid in ("d1", "d2"):
        for _ in range(MAX_DRAWS):
            p = pose()
            if not robot.clear(p, ROBOT_ROOM_M):
                continue
            if math.hypot(p[0] - box[0], p[1] - box[1]) < MIN_START_FROM_BOX_M:
                continue
            if any(footprint_gap_m(p, q) < 2 * ROBOT_ROOM_M for q in starts.values()):
                continue
            if isinstance(
                planning.plan_transit(blocked, p, stances[rid], settings), planning.SE2Path
            ):
                starts[rid] = p
                break
        else:
            raise _NoDrawError
    return Scenario(
        box_size=size,
        box_mass_kg=round(float(rng.uniform(*BOX_MASS_KG)), 3),
        box_pose=box,
        goal=goal,
        strategy=strategy,
        seed=seed,
        starts=starts,
        site=site,
    ).check()


def _gap_to_team(p: tuple[float, float, float], path: np.ndarray, rects: tuple[Rect, ...]) -> float:
    """The smallest gap [m] between a robot's footprint at ``p`` and the team's rectangles
    (in the box frame) at every pose of the carry's ``path``."""
    best = math.inf
    for x, y, yaw in path:
        c, s = math.cos(yaw), math.sin(yaw)
        for r in rects:
            u, v, a = r.pose
            centre = (x + c * u - s * v, y + s * u + c * v, yaw + a)
            best = min(best, footprint_gap_m(p, centre, FOOTPRINT_HALF_M, r.half_m))
    return best
