"""``comanip map``: site maps in the ROS map_server / nav2 format.

comanip map export --world thesis --out DIR   # DIR/map.yaml + DIR/map.pgm of a sim world
comanip map check DIR/map.yaml                # load it as an agent would, and summarise
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from common.site_map import Cell, load_site_map, save_site_map


def _export(args: argparse.Namespace) -> int:
    from sim.site_map import world_site_map
    from sim.world_config import load_world

    m = world_site_map(load_world(args.world), args.resolution)
    path = save_site_map(m, Path(args.out) / "map.yaml")
    print(json.dumps({"map": str(path), **_summary(m)}) if args.json else f"wrote {path}")
    return 0


def _summary(m: Any) -> dict[str, Any]:
    rows, cols = m.shape
    return {
        "resolution_m": m.resolution_m,
        "origin": list(m.origin),
        "size_m": [round(cols * m.resolution_m, 3), round(rows * m.resolution_m, 3)],
        "occupied_cells": int((m.cells == Cell.OCCUPIED).sum()),
        "free_cells": int((m.cells == Cell.FREE).sum()),
        "edge_points": len(m.edge_points()),
    }


def _check(args: argparse.Namespace) -> int:
    m = load_site_map(args.map)
    s = _summary(m)
    if args.json:
        print(json.dumps({"map": args.map, **s}))
    else:
        print(
            f"{args.map}: {s['size_m'][0]} x {s['size_m'][1]} m at {m.resolution_m} m/pixel, "
            f"origin {s['origin']}, {s['occupied_cells']} occupied cells, "
            f"{s['edge_points']} wall edges"
        )
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("map", help="site maps (ROS map_server format): export, check")
    msub = p.add_subparsers(dest="map_command", metavar="ACTION")
    msub.required = True
    e = msub.add_parser("export", help="write the map of a simulated world")
    e.add_argument("--world", default="thesis", help="world name or YAML file")
    e.add_argument("--out", required=True, metavar="DIR", help="directory for map.yaml + map.pgm")
    e.add_argument("--resolution", type=float, default=0.02, help="metres per pixel")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=_export)
    c = msub.add_parser("check", help="load a map as an agent would and summarise it")
    c.add_argument("map", metavar="MAP_YAML")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=_check)
