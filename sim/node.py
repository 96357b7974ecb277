"""The simulator's Zenoh node: a thin transport shell round :class:`~sim.world.SimWorld`.

Keys (``common.keys.Keys``; rates are of sim time):

* ``comanip/<fleet>/sim/robot/<id>/joint_state``: :class:`JointState`, ``joint_state_rate_hz``
  (100 Hz);
* ``comanip/<fleet>/sim/robot/<id>/scan``: :class:`Scan`, each lidar sweep (10 Hz);
* ``comanip/<fleet>/sim/robot/<id>/cmd``: :class:`Command`, subscribed (one wildcard subscriber);
* ``comanip/<fleet>/sim/clock``: :class:`Clock`, ``clock_rate_hz`` (100 Hz), ``rate`` the
  achieved real-time factor, ``dropped_s`` the sim time the paced loop has dropped so far;
* ``comanip/<fleet>/sim/truth``: :class:`Truth`, ``truth_rate_hz`` (10 Hz), for reports and
  explicit ``--oracle`` use only;
* ``comanip/<fleet>/sim/snapshot``: queryable, :class:`SnapshotRequest` -> :class:`SnapshotReply`
  (a PNG, or ``ok=False`` with the reason);
* ``comanip/<fleet>/sim/alive``: liveliness token.

A command that fails to decode, names another robot than its key, or does not fit the robot is
counted in :attr:`SimNode.rejects`, logged and dropped; the loop keeps running. Rendering and
stepping happen on the loop's thread only.
"""

from __future__ import annotations

import logging
import queue
import struct
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from common.errors import ComanipError, InvalidInputError
from common.keys import Keys
from common.messages import (
    Clock,
    Command,
    JointState,
    RejectCounter,
    Scan,
    SnapshotReply,
    SnapshotRequest,
    encode,
)
from sim.world import RenderUnavailableError, SimWorld

log = logging.getLogger(__name__)


# A paced simulator that fell behind its schedule (the machine starved it) runs at most this
# far behind [s of wall time]: the rest it drops instead of running faster than its rate to make
# up for it. The robots' drivers and control loops keep the rate, not a burst of sim time they
# cannot follow, in which every arm runs on its last command (in a contact log of a lift both
# carriers' pads left the box's faces at once, for 10-20 ms, several times a second).
PACING_MAX_LAG_S = 0.02


def pace(
    sim_elapsed_s: float, wall_elapsed_s: float, rate: float, max_lag_s: float = PACING_MAX_LAG_S
) -> tuple[float, float]:
    """How long to wait before the next step [s], and how much of the wall clock's lead to drop
    from the schedule [s], for a simulator paced at ``rate`` that has run ``sim_elapsed_s`` of
    sim time in ``wall_elapsed_s`` since its schedule began."""
    ahead = sim_elapsed_s / rate - wall_elapsed_s
    if ahead >= 0.0:
        return ahead, 0.0
    return 0.0, max(0.0, -ahead - max_lag_s)


def encode_png(rgb: np.ndarray) -> bytes:
    """A PNG file of an (H, W, 3) uint8 image (no imaging library needed)."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[i].tobytes() for i in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )


@dataclass
class NodeStats:
    """What the loop has done (for tests, the benchmark and the log)."""

    steps: int = 0
    joint_states: int = 0
    scans: int = 0
    clocks: int = 0
    commands: int = 0
    snapshots: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    #: Wall time the paced loop fell behind its schedule and dropped (``pace``) [s].
    paced_drops_s: float = 0.0
    #: The sim time that cost: ``paced_drops_s`` x rate, what the sim clock ran short of wall
    #: time x rate [s] (``Clock.dropped_s``).
    sim_dropped_s: float = 0.0

    @property
    def rtf(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0


class SimNode:
    """Publishes a world's sensors and applies the commands that arrive.

    Args:
        world: the world to run.
        session: an open ``zenoh.Session``.
        keys: the fleet's key builder.
        rate: real-time factor (1.0 = real time), or None for as fast as possible.
    """

    def __init__(self, world: SimWorld, session: Any, keys: Keys, rate: float | None = 1.0) -> None:
        if rate is not None and not (0.01 <= rate <= 1000.0):
            raise InvalidInputError(f"rate {rate} is not valid: use 0.01-1000 or 'max'")
        self.world = world
        self.session = session
        self.keys = keys
        self.rate = rate
        self.rejects = RejectCounter(log)
        self.stats = NodeStats()
        self._inbox: dict[str, Command] = {}
        self._lock = threading.Lock()
        self._snapshots: queue.Queue[tuple[Any, SnapshotRequest]] = queue.Queue()
        self._achieved_rate = 0.0
        cfg = world.config
        ids = world.robot_ids
        # Best effort, as sensor data are, but on separate priorities: a lidar sweep is hundreds
        # of kilobytes and must never queue the 100 Hz joint states (the agents' watchdogs)
        # or the clock behind it.
        urgent = {"priority": zenoh.Priority.REAL_TIME, "express": True}
        self._pub_js = {
            r: session.declare_publisher(keys.sim_joint_state(r), **urgent) for r in ids
        }
        self._pub_scan = {
            r: session.declare_publisher(keys.sim_scan(r), priority=zenoh.Priority.DATA_LOW)
            for r in ids
        }
        self._pub_clock = session.declare_publisher(keys.sim_clock, **urgent)
        self._pub_truth = session.declare_publisher(keys.sim_truth)
        self._sub = session.declare_subscriber(f"{keys.root}/sim/robot/*/cmd", self._on_cmd)
        self._queryable = session.declare_queryable(keys.sim_snapshot, self._on_snapshot)
        self._token = session.liveliness().declare_token(keys.sim_alive)
        dt = world.timestep_s
        self._every_js = max(1, round(1.0 / (cfg.joint_state_rate_hz * dt)))
        self._every_clock = max(1, round(1.0 / (cfg.clock_rate_hz * dt)))
        self._every_truth = max(1, round(1.0 / (cfg.truth_rate_hz * dt)))
        self._scan_seen = {r: world.scan_seq(r) for r in ids}
        # Called on the loop's thread with each joint state and sweep published (sim/ros2_view.py).
        self.sensor_listeners: list[Callable[[JointState | Scan], None]] = []

    # --- network callbacks (zenoh threads) ----------------------------------------------
    def _on_cmd(self, sample: Any) -> None:
        key = str(sample.key_expr)
        try:
            robot_id = self.keys.robot_id_of(key)
        except ComanipError as exc:
            self.rejects.reject(key, "bad_key", str(exc))
            return
        if robot_id not in self.world.robot_ids:
            self.rejects.reject(
                key, "unknown_robot", f"no robot {robot_id!r}; robots are {self.world.robot_ids}"
            )
            return
        cmd = self.rejects.decode(Command, key, sample.payload.to_bytes())
        if cmd is not None:
            self.submit(key, robot_id, cmd)

    def submit(self, key: str, robot_id: str, cmd: Command) -> None:
        """A command for ``robot_id`` that arrived on ``key``, applied at the next tick if it
        fits the robot (else counted, logged and dropped)."""
        try:
            self.world.check_command(robot_id, cmd)
        except ComanipError as exc:
            self.rejects.reject(key, "does_not_fit", str(exc))
            return
        with self._lock:
            self._inbox[robot_id] = cmd

    def _on_snapshot(self, query: Any) -> None:
        payload = query.payload
        req: SnapshotRequest | None
        if payload is None:
            req = SnapshotRequest()
        else:
            req = self.rejects.decode(SnapshotRequest, self.keys.sim_snapshot, payload.to_bytes())
        if req is None:
            reply = SnapshotReply(ok=False, reason="invalid snapshot request")
            query.reply(self.keys.sim_snapshot, encode(reply))
            query.drop()
            return
        self._snapshots.put((query, req))

    # --- the loop -----------------------------------------------------------------------
    def run(
        self, stop: threading.Event, duration_s: float | None = None, viewer: Any = None
    ) -> NodeStats:
        """Step and publish until ``stop`` is set (or ``duration_s`` of sim time has passed)."""
        w = self.world
        k = w.control_every
        t_wall0 = t_start = time.perf_counter()
        t_sim0 = w.time
        window = (t_wall0, t_sim0)
        next_view = t_wall0
        while not stop.is_set():
            if duration_s is not None and w.time - t_sim0 >= duration_s - 1e-9:
                break
            with self._lock:
                inbox, self._inbox = self._inbox, {}
            for rid, cmd in inbox.items():
                w.set_command(rid, cmd)
                self.stats.commands += 1
            w.step(k)
            self.stats.steps += k
            self._publish(self.stats.steps)
            self._serve_snapshots()
            now = time.perf_counter()
            if now - window[0] >= 1.0:
                self._achieved_rate = (w.time - window[1]) / (now - window[0])
                window = (now, w.time)
            if viewer is not None and now >= next_view:
                if not viewer.is_running():
                    break
                viewer.sync()
                next_view = now + 1 / 30
            if self.rate is not None:
                wait, drop = pace(w.time - t_sim0, now - t_wall0, self.rate)
                t_wall0 += drop
                self.stats.paced_drops_s += drop
                self.stats.sim_dropped_s += drop * self.rate
                if wait > 0:
                    stop.wait(wait)
        self.stats.wall_s = time.perf_counter() - t_start
        self.stats.sim_s = w.time - t_sim0
        return self.stats

    def _publish(self, steps: int) -> None:
        w = self.world
        if steps % self._every_js < w.control_every:
            for rid, pub in self._pub_js.items():
                js = w.joint_state(rid)
                pub.put(encode(js))
                self.stats.joint_states += 1
                for listener in self.sensor_listeners:
                    listener(js)
        for rid, pub in self._pub_scan.items():
            seq = w.scan_seq(rid)
            if seq != self._scan_seen[rid]:
                self._scan_seen[rid] = seq
                scan = w.scan(rid)
                pub.put(encode(scan))
                self.stats.scans += 1
                for listener in self.sensor_listeners:
                    listener(scan)
        if steps % self._every_clock < w.control_every:
            clock = Clock(
                stamp=w.time, rate=self._achieved_rate, dropped_s=self.stats.sim_dropped_s
            )
            self._pub_clock.put(encode(clock))
            self.stats.clocks += 1
        if steps % self._every_truth < w.control_every:
            self._pub_truth.put(encode(w.truth()))

    def _serve_snapshots(self) -> None:
        while True:
            try:
                query, req = self._snapshots.get_nowait()
            except queue.Empty:
                return
            try:
                rgb = self.world.render(req.width, req.height, req.camera)
                reply = SnapshotReply(stamp=self.world.time, ok=True, png=encode_png(rgb))
            except (RenderUnavailableError, ComanipError) as exc:
                reply = SnapshotReply(stamp=self.world.time, ok=False, reason=str(exc)[:500])
            query.reply(self.keys.sim_snapshot, encode(reply))
            query.drop()
            self.stats.snapshots += 1

    def close(self) -> None:
        for obj in (self._sub, self._queryable, self._token):
            obj.undeclare()
        self.world.close_renderer()


def run_node(
    world: SimWorld,
    conf: Any,
    keys: Keys,
    rate: float | None,
    stop: threading.Event,
    duration_s: float | None = None,
    viewer: bool = False,
    attach: Callable[[SimNode], Any] | None = None,
) -> NodeStats:
    """Open a session with ``conf`` and run the node until ``stop`` (the CLI's and tests' entry).
    ``attach(node)``: something more to run on the node (the ROS 2 view), closed at the end."""
    import zenoh

    with zenoh.open(conf) as session:
        node = SimNode(world, session, keys, rate)
        attached = attach(node) if attach is not None else None
        try:
            if viewer:
                view = _open_viewer(world)
                with view:
                    return node.run(stop, duration_s, view)
            return node.run(stop, duration_s)
        finally:
            if attached is not None:
                attached.close()
            node.close()


def _open_viewer(world: SimWorld) -> Any:
    import os
    import sys

    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        # MuJoCo's viewer ends the process if GLFW cannot start, so check first.
        raise ComanipError(
            "--viewer needs a display: DISPLAY (or WAYLAND_DISPLAY) is not set; run without "
            "--viewer and use `comanip sim snapshot --out frame.png` for images"
        )
    try:
        import mujoco.viewer

        view = mujoco.viewer.launch_passive(world.model, world.data)
        view.opt.geomgroup[:] = 1  # the floor and walls are in group 3
        return view
    except Exception as exc:  # no display, no GLFW
        raise ComanipError(
            f"--viewer needs a display (DISPLAY) and GLFW: {type(exc).__name__}: {exc}"
        ) from None
