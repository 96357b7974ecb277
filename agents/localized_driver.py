"""A :class:`~agents.driver.Driver` whose states carry the localized base pose: the robot's own
driver underneath reports odometry, and this one replaces ``q[:3]`` (and turns ``dq[:3]``) with
the site pose that :class:`~agents.localization.Localizer` estimates from that odometry and the
lidar sweeps matched to the site map. Everything above (supervisor, MPC, perception, bids,
reports) sees the estimate and never the odometry frame.

Scan matching runs on a thread of its own, each new sweep once; the driver states' pose comes
from the latest posterior carried on by odometry, so a state costs no registration.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time

import numpy as np

from agents.driver import Driver, DriverCommand, DriverState, ScanReading
from agents.localization import Localizer, Match, Pose

log = logging.getLogger(__name__)

SCAN_POLL_S = 0.02


class LocalizedDriver(Driver):
    """``inner``'s states in the site frame. ``T_base_lidar`` (4 x 4) places the sweep's points
    in the base frame."""

    def __init__(self, inner: Driver, localizer: Localizer, T_base_lidar: np.ndarray) -> None:
        self.inner = inner
        self.localizer = localizer
        self._R = np.asarray(T_base_lidar[:3, :3], dtype=np.float64)
        self._t = np.asarray(T_base_lidar[:3, 3], dtype=np.float64)
        self._lock = threading.Lock()
        self._fed = -math.inf
        self._stop = threading.Event()
        self._matched_stamp = -math.inf
        self.match_cpu_s: list[float] = []  # per matched sweep, for the bench
        self._thread = threading.Thread(target=self._scan_loop, name="localization", daemon=True)
        self._thread.start()

    @property
    def fault(self) -> str:
        with self._lock:
            return self.localizer.fault

    def _localize(self, st: DriverState | None) -> DriverState | None:
        if st is None:
            return None
        odom: Pose = (float(st.q[0]), float(st.q[1]), float(st.q[2]))
        with self._lock:
            if st.stamp > self._fed or st.stamp < self._fed - 1.0:
                self.localizer.on_odometry(st.stamp, odom)
                self._fed = st.stamp
            x, y, yaw = self.localizer.estimate(odom)
            cov = self.localizer.covariance()
        q = st.q.copy()
        q[0], q[1], q[2] = x, y, yaw
        dq = st.dq.copy()
        dth = yaw - odom[2]
        if dth:
            c, s = math.cos(dth), math.sin(dth)
            dq[0], dq[1] = c * st.dq[0] - s * st.dq[1], s * st.dq[0] + c * st.dq[1]
        return dataclasses.replace(st, q=q, dq=dq, pose_covariance=cov)

    def _scan_loop(self) -> None:
        while not self._stop.wait(SCAN_POLL_S):
            scan = self.inner.latest_scan()
            if scan is None or scan.stamp <= self._matched_stamp:
                continue
            self._matched_stamp = scan.stamp
            try:
                self._match(scan)
            except Exception:  # localization must never take the agent down
                log.exception("scan matching failed")

    def _match(self, scan: ScanReading) -> Match | None:
        c0 = time.thread_time()
        pts = np.asarray(scan.points, dtype=np.float64) @ self._R.T + self._t
        with self._lock:
            guess = self.localizer.predict_to(scan.stamp)
        if guess is None:
            return None
        m = self.localizer.matcher.match(self.localizer.matcher.select(pts), guess)
        with self._lock:
            self.localizer.correct(m)
        self.match_cpu_s.append(time.thread_time() - c0)
        del self.match_cpu_s[:-1000]
        return m

    # --- Driver ----------------------------------------------------------------------------
    def latest(self) -> DriverState | None:
        return self._localize(self.inner.latest())

    def wait_state(self, newer_than: float, timeout_s: float) -> DriverState | None:
        return self._localize(self.inner.wait_state(newer_than, timeout_s))

    def send(self, command: DriverCommand, stamp: float) -> None:
        # Base twists are in the base frame: the same in either frame.
        self.inner.send(command, stamp)

    def stop(self, stamp: float) -> None:
        self.inner.stop(stamp)

    def latest_scan(self) -> ScanReading | None:
        return self.inner.latest_scan()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.inner.close()
