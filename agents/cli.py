"""``comanip agent --robot d1 [--fleet FILE.yaml]``: run one robot's agent."""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path
from typing import Any

from common.zenoh_config import add_zenoh_args, settings_from_args

#: The thesis fleet (d1..d4), shipped with the package: the fleet file when none is given.
DEFAULT_FLEET_FILE = Path(__file__).resolve().parent / "fleet.yaml"


def _run(args: argparse.Namespace) -> int:
    from agents.node import main
    from agents.settings import load_fleet
    from comanip.model_cli import parse_floats

    fleet = load_fleet(args.fleet_file)
    overrides: dict[str, Any] = {}
    if args.base_speed_scale is not None:
        overrides["base_speed_scale"] = args.base_speed_scale
    if args.mpc_rate_hz is not None:
        overrides["mpc_rate_hz"] = args.mpc_rate_hz
    if args.initial_pose is not None:
        overrides["initial_pose"] = tuple(parse_floats(args.initial_pose, 3, "--initial-pose"))
    if args.site_map is not None:
        overrides["site_map"] = (
            None if args.site_map == "none" else str(Path(args.site_map).resolve())
        )
    settings = fleet.settings_for(args.robot, **overrides)
    if args.fleet_name is None:
        args.fleet_name = fleet.fleet
    zs = settings_from_args(args)
    from agents.driver import SimDriver
    from agents.node import DriverFactory

    factory: DriverFactory = SimDriver
    if args.driver == "ros2":
        from agents.ros2_driver import ros2_driver_factory

        factory = ros2_driver_factory(settings)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    stats = Path(args.stats_out) if args.stats_out else None
    return main(settings, zs, stop, stats, factory)


def register(sub: Any) -> None:
    p = sub.add_parser("agent", help="run one robot's agent (driver, MPC, bids, watchdog)")
    p.add_argument("--robot", required=True, help="robot id in the fleet file, e.g. d1")
    p.add_argument(
        "--fleet",
        dest="fleet_file",
        default=str(DEFAULT_FLEET_FILE),
        metavar="FILE",
        help="fleet YAML (robots, models, mounts, agent settings)",
    )
    p.add_argument(
        "--driver",
        choices=("sim", "ros2"),
        default="sim",
        help="'sim': the simulator's robot interface (default); 'ros2': the robot's ROS 2 "
        "drivers over rmw_zenoh, on the fleet file's ros2 topics (docs/ros2.md)",
    )
    p.add_argument(
        "--base-speed-scale",
        type=float,
        default=None,
        help="scale the base speed limits (0, 1] (a fault flag for tests)",
    )
    p.add_argument("--mpc-rate-hz", type=float, default=None)
    p.add_argument(
        "--map",
        dest="site_map",
        default=None,
        metavar="FILE",
        help="the site map (map_server YAML) to localize on, instead of the fleet file's; "
        "'none': use the driver's odometry as the pose",
    )
    p.add_argument(
        "--initial-pose",
        default=None,
        metavar="X,Y,YAW",
        help="where the robot starts on the site map [m, m, rad] (default: its first odometry)",
    )
    p.add_argument(
        "--stats-out",
        default=None,
        metavar="FILE",
        help="write what the MPC cost (solves, their time, the driver time) to FILE at stop",
    )
    add_zenoh_args(p)
    p.set_defaults(func=_run)
