"""The site map of a simulated world (``comanip map export``): its arena walls and static
obstacles rasterised into a :class:`common.site_map.SiteMap`, what a survey of the site would
give. Free boxes and robots move, so they are not on it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import yaml

from agents.cli import DEFAULT_FLEET_FILE
from agents.settings import FleetRobot, load_fleet
from common.errors import InvalidInputError
from common.site_map import Cell, SiteMap, save_site_map
from sim.world_config import ObstacleShape, WorldConfig

DEFAULT_RESOLUTION_M = 0.02
MARGIN_CELLS = 3  # unknown cells round the outside of the walls


def _inside_box(
    x: np.ndarray, y: np.ndarray, centre: tuple[float, float], half: tuple[float, float], yaw: float
) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = x - centre[0], y - centre[1]
    u, v = c * dx + s * dy, -s * dx + c * dy
    return (np.abs(u) <= half[0]) & (np.abs(v) <= half[1])


def world_site_map(config: WorldConfig, resolution_m: float = DEFAULT_RESOLUTION_M) -> SiteMap:
    """The world's static geometry as an occupancy grid: walls and obstacles occupied, the
    arena's inside free, the outside of the walls unknown (a lidar never sees it)."""
    if not (0.005 <= resolution_m <= 0.2):
        raise InvalidInputError(f"map resolution {resolution_m} m is not valid; use [0.005, 0.2]")
    hx, hy = config.arena.size_m[0] / 2, config.arena.size_m[1] / 2
    t = config.arena.wall_thickness_m if config.arena.walls else 0.0
    ext_x, ext_y = hx + t + MARGIN_CELLS * resolution_m, hy + t + MARGIN_CELLS * resolution_m
    for ob in config.obstacles:
        r = math.hypot(ob.size[0], ob.size[1]) / 2
        ext_x = max(ext_x, abs(ob.pose.x) + r + MARGIN_CELLS * resolution_m)
        ext_y = max(ext_y, abs(ob.pose.y) + r + MARGIN_CELLS * resolution_m)
    nx, ny = math.ceil(2 * ext_x / resolution_m), math.ceil(2 * ext_y / resolution_m)
    origin = (-nx * resolution_m / 2, -ny * resolution_m / 2, 0.0)
    xs = origin[0] + (np.arange(nx) + 0.5) * resolution_m
    ys = origin[1] + (np.arange(ny) + 0.5) * resolution_m
    X, Y = np.meshgrid(xs, ys)  # rows: y, columns: x
    inside = (np.abs(X) < hx) & (np.abs(Y) < hy)
    cells = np.where(inside if config.arena.walls else True, Cell.FREE, Cell.UNKNOWN).astype(
        np.int8
    )
    if config.arena.walls:
        walls = (np.abs(X) < hx + t) & (np.abs(Y) < hy + t) & ~inside
        cells[walls] = Cell.OCCUPIED
    for ob in config.obstacles:
        if ob.shape == ObstacleShape.CYLINDER:
            occ = np.hypot(X - ob.pose.x, Y - ob.pose.y) <= ob.size[0] / 2
        else:
            occ = _inside_box(
                X, Y, (ob.pose.x, ob.pose.y), (ob.size[0] / 2, ob.size[1] / 2), ob.pose.yaw
            )
        cells[occ] = Cell.OCCUPIED
    return SiteMap(cells, resolution_m, origin, source=f"world {config.name!r}")


def agent_world_args(config: WorldConfig, out_dir: Path) -> list[str]:
    """``comanip agent`` flags for a fleet in ``config``'s world: ``--map`` with the world's site
    map (written to ``out_dir/map.yaml``) where it has walls or fixed objects to localize on,
    else ``--map none`` (the agents keep odometry: an open floor offers nothing to match); and
    ``--fleet`` with a fleet file (``out_dir/fleet.yaml``) of the world's robots when they are
    not the packaged fleet file's (other robots, or a model such as a differential base): a
    robot the packaged file has keeps its mount and settings, another one gets its model's
    defaults."""
    if not config.arena.walls and not config.obstacles:
        args = ["--map", "none"]
    else:
        args = ["--map", str(save_site_map(world_site_map(config), out_dir / "map.yaml"))]
    fleet = load_fleet(DEFAULT_FLEET_FILE)
    robots = {
        r.id: (
            fleet.robots[r.id].model_copy(update={"model": r.model_name})
            if r.id in fleet.robots
            else FleetRobot(model=r.model_name)
        )
        for r in config.robots
    }
    if robots != fleet.robots:
        path = out_dir / "fleet.yaml"
        path.parent.mkdir(parents=True, exist_ok=True)
        data = fleet.model_copy(update={"robots": robots}).model_dump(
            mode="json", exclude_none=True
        )
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        args += ["--fleet", str(path)]
    return args
