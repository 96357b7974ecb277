"""``comanip sim``: run the MuJoCo world over Zenoh, or take a snapshot of a running one.

comanip sim --world thesis|FILE.yaml [--rate 1.0|5.0|auto|max] [--viewer]
comanip sim snapshot --out frame.png [--camera overview] [-e tcp/127.0.0.1:7447]
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

from common.errors import ComanipError, InvalidInputError
from common.zenoh_config import ZenohSettings, add_zenoh_args, settings_from_args

log = logging.getLogger(__name__)
DEFAULT_WORLD = "thesis"


# The simulated fleet shares one machine's cores, where each robot would have its own computer:
# the simulator, four agents and the coordinator need about this many cores at real time (the
# MPCs run at 50 Hz, states at 100 Hz, four lidars and their detections at 10 Hz, all of it on
# the sim clock). With fewer, ``--rate auto`` slows the sim clock in proportion, so every process
# keeps the time it would have on the robot: at real time on a 2-core machine the MPC rates fell
# to 3 Hz and the robots' states arrived late enough to hold the task again and again (in Docker
# compose a carry was still in its approach after 260 s). The processes' CPU summed to about
# 190 % of the two cores at 0.67 (cores / 3), and the agents still went 100 ms and more without a
# state 90-98 times a minute (20 holds a carry); at 0.5 that fell to 50-72 and the carry held
# twice. Four cores' worth leaves the scheduler that headroom.
FLEET_CORES = 4.0


def auto_rate(cores: int | None = None) -> float:
    """The real-time factor ``--rate auto`` runs at: 1.0 with FLEET_CORES cores or more, else
    cores / FLEET_CORES (0.5 on two). ``cores``: this process's usable cores by default."""
    if cores is None:
        cores = (
            len(os.sched_getaffinity(0))
            if hasattr(os, "sched_getaffinity")
            else (os.cpu_count() or 1)
        )
    return round(min(1.0, cores / FLEET_CORES), 2)


def parse_rate(text: str) -> float | None:
    """``max`` -> None (as fast as possible), ``auto`` -> :func:`auto_rate`, else a real-time
    factor in [0.01, 1000]."""
    word = text.strip().lower()
    if word == "max":
        return None
    if word == "auto":
        return auto_rate()
    try:
        rate = float(text)
    except ValueError:
        raise InvalidInputError(
            f"--rate {text!r} is not valid: give a number such as 1.0, 'auto' or 'max'"
        ) from None
    if not (0.01 <= rate <= 1000.0):
        raise InvalidInputError(f"--rate {text!r} is not valid: use 0.01-1000, 'auto' or 'max'")
    return rate


def main(
    world_path: str,
    settings: ZenohSettings,
    rate: float | None = 1.0,
    viewer: bool = False,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    sensors: str = "world",
    ros2: list[str] | None = None,
    fleet_file: str | None = None,
) -> int:
    """Run the simulator until SIGINT/SIGTERM (or ``stop``, or ``duration_s`` of sim time).
    ``sensors``: ``world`` (the world file's noise, datasheet figures by default) or ``ideal``
    (exact sensors). ``ros2``: the robots (all for ``[]``) to publish as ROS 2 drivers too, on
    the topics of ``fleet_file`` (the packaged fleet by default); None: none."""
    from sim.node import run_node
    from sim.world import SimWorld
    from sim.world_config import load_world

    config = load_world(world_path)
    attach = None
    if ros2 is not None:
        from agents.cli import DEFAULT_FLEET_FILE
        from sim.ros2_view import SimRos2View, view_topics

        models = {rc.id: rc.model_name for rc in config.robots}
        topics = view_topics(fleet_file or str(DEFAULT_FLEET_FILE), models, ros2)

        def attach(node: Any) -> SimRos2View:
            return SimRos2View(node, topics)

    world = SimWorld(config.with_ideal_sensors() if sensors == "ideal" else config)
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    log.warning(
        "sim: world %s, robots %s, rate %s",
        world.config.name,
        world.robot_ids,
        "max" if rate is None else rate,
    )
    stats = run_node(
        world, settings.to_config(), settings.keys, rate, stop, duration_s, viewer, attach
    )
    log.warning(
        "sim: stopped at t = %.2f s after %.1f s wall (rtf %.2f; %.3f s of wall time behind the "
        "pace dropped, not caught up: %.3f s of sim time)",
        world.time,
        stats.wall_s,
        stats.rtf,
        stats.paced_drops_s,
        stats.sim_dropped_s,
    )
    return 0


def snapshot(
    out: str,
    settings: ZenohSettings,
    camera: str = "overview",
    width: int = 640,
    height: int = 480,
    timeout_s: float = 10.0,
) -> int:
    """Ask a running simulator for a rendered frame and write it to ``out`` (PNG)."""
    import zenoh

    from common.messages import MessageError, SnapshotReply, SnapshotRequest, decode, encode

    req = SnapshotRequest(width=width, height=height, camera=camera)
    keys = settings.keys
    deadline = time.monotonic() + timeout_s
    with zenoh.open(settings.to_config()) as session:
        while True:  # the simulator may still be connecting: retry until the deadline
            left = deadline - time.monotonic()
            if left <= 0:
                raise ComanipError(
                    f"no simulator answered on {keys.sim_snapshot} within {timeout_s} s; is "
                    "`comanip sim` running and reachable with these zenoh flags?"
                )
            for reply in session.get(
                keys.sim_snapshot, payload=encode(req), timeout=min(left, 5.0)
            ):
                if reply.ok is None:
                    continue
                try:
                    msg = decode(SnapshotReply, reply.ok.payload.to_bytes())
                except MessageError as exc:
                    raise ComanipError(
                        f"the simulator's snapshot reply is not valid: {exc}"
                    ) from None
                if not msg.ok:
                    raise ComanipError(f"the simulator could not render: {msg.reason}")
                Path(out).write_bytes(msg.png)
                print(f"wrote {out} ({len(msg.png)} bytes, sim time {msg.stamp:.2f} s)")
                return 0
            time.sleep(0.2)  # pacing between retries, not synchronisation


def _cmd_run(args: argparse.Namespace) -> int:
    return main(
        args.world,
        settings_from_args(args),
        parse_rate(args.rate),
        args.viewer,
        args.duration,
        sensors=args.sensors,
        ros2=(args.ros2_robot or []) if args.ros2 or args.ros2_robot else None,
        fleet_file=args.fleet_file,
    )


def _cmd_snapshot(args: argparse.Namespace) -> int:
    return snapshot(
        args.out, settings_from_args(args), args.camera, args.width, args.height, args.timeout
    )


def register(sub: Any) -> None:
    p = sub.add_parser("sim", help="run the MuJoCo world over Zenoh (or take a snapshot)")
    p.add_argument(
        "--world",
        default=DEFAULT_WORLD,
        help="world YAML, or the name of a world the package ships (thesis, grasp)",
    )
    p.add_argument(
        "--rate",
        default="1.0",
        help="real-time factor (1.0, 5.0, ...), 'auto' (slowed on a machine of fewer than 4 cores: "
        "cores / 4) or 'max'",
    )
    p.add_argument("--viewer", action="store_true", help="open the MuJoCo viewer (needs a display)")
    p.add_argument("--duration", type=float, default=None, help="stop after this much sim time [s]")
    p.add_argument(
        "--sensors",
        choices=("world", "ideal"),
        default="world",
        help="'world': the world's sensor noise (datasheet figures unless it says otherwise); "
        "'ideal': exact sensors",
    )
    p.add_argument(
        "--ros2",
        action="store_true",
        help="also publish every robot as ROS 2 drivers over rmw_zenoh (joint_states, odom out; "
        "cmd_vel, arm and gripper commands in), for `comanip agent --driver ros2`",
    )
    p.add_argument(
        "--ros2-robot",
        action="append",
        default=None,
        metavar="ID",
        help="publish only this robot as ROS 2 drivers (repeatable; implies --ros2)",
    )
    p.add_argument(
        "--fleet",
        dest="fleet_file",
        default=None,
        metavar="FILE",
        help="the fleet file whose ros2 settings name the robots' topics (default: the packaged "
        "fleet's)",
    )
    add_zenoh_args(p)
    p.set_defaults(func=_cmd_run)
    ssub = p.add_subparsers(dest="sim_command", metavar="ACTION")
    s = ssub.add_parser("snapshot", help="render the running simulator's scene to a PNG")
    s.add_argument("--out", required=True, help="PNG file to write")
    s.add_argument("--camera", default="overview", help="overview, top or <robot id>/camera")
    s.add_argument("--width", type=int, default=640)
    s.add_argument("--height", type=int, default=480)
    s.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the simulator")
    add_zenoh_args(s)
    s.set_defaults(func=_cmd_snapshot)
