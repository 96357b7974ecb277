"""A :class:`~agents.driver.Driver` whose states are estimates: the robot's own driver
underneath reports raw encoders and odometry, and this one gives

* the base pose ``q[:3]`` (and ``dq[:3]`` turned with it) in the site frame, as
  :class:`~agents.localization.Localizer` estimates it from that odometry and the lidar sweeps
  matched to the site map, with its covariance;
* the arm joints ``q[3:]``, ``dq[3:]`` through :class:`~agents.joint_filter.JointFilter`.

Everything above (supervisor, MPC, control, perception, bids, reports) sees the estimates,
never the odometry frame or a raw encoder. Each driver state is filtered once (the threads
that ask for it share the result); scan matching runs on a thread of its own, each new sweep
once, so a state costs no registration.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time

import numpy as np

from agents.driver import Driver, DriverCommand, DriverState, ScanReading, newer_scan
from agents.joint_filter import JointFilter
from agents.localization import Localizer, Match, Pose

log = logging.getLogger(__name__)

SCAN_WAIT_S = 0.2  # the longest a stop waits for the loop


class EstimatingDriver(Driver):
    """``inner``'s states, estimated. ``localizer`` (None: the base pose stays odometry) and
    ``joints`` (None: raw encoders) are the estimators; ``T_base_lidar`` (4 x 4) places a
    sweep's points in the base frame."""

    def __init__(
        self,
        inner: Driver,
        localizer: Localizer | None,
        joints: JointFilter | None,
        T_base_lidar: np.ndarray,
    ) -> None:
        self.inner = inner
        self.localizer = localizer
        self.joints = joints
        self._R = np.asarray(T_base_lidar[:3, :3], dtype=np.float64)
        self._t = np.asarray(T_base_lidar[:3, 3], dtype=np.float64)
        self._lock = threading.Lock()
        self._last_in: DriverState | None = None
        self._last_out: DriverState | None = None
        self._stop = threading.Event()
        self._matched_stamp = -math.inf
        self.match_cpu_s: list[float] = []  # per matched sweep
        self._thread: threading.Thread | None = None
        # Odometry from every reading (a sweep is placed by the reading nearest its time), where
        # the driver offers them; else from the readings the loops ask for.
        if localizer is not None:
            inner.on_every_state(self._on_reading)
        if localizer is not None:
            self._thread = threading.Thread(
                target=self._scan_loop, name="localization", daemon=True
            )
            self._thread.start()

    @property
    def fault(self) -> str:
        if self.localizer is None:
            return ""
        with self._lock:
            return self.localizer.fault

    def _on_reading(self, st: DriverState) -> None:
        assert self.localizer is not None
        with self._lock:
            self.localizer.on_odometry(st.stamp, (float(st.q[0]), float(st.q[1]), float(st.q[2])))

    def _estimate(self, st: DriverState | None) -> DriverState | None:
        if st is None:
            return None
        with self._lock:
            if st is self._last_in and self._last_out is not None:
                return self._last_out
            out = self._estimate_new(st)
            self._last_in, self._last_out = st, out
            return out

    def _estimate_new(self, st: DriverState) -> DriverState:
        q, dq = st.q.copy(), st.dq.copy()
        cov = None
        if self.localizer is not None:
            odom: Pose = (float(st.q[0]), float(st.q[1]), float(st.q[2]))
            self.localizer.on_odometry(st.stamp, odom)
            x, y, yaw = self.localizer.estimate(odom)
            cov = self.localizer.covariance()
            q[0], q[1], q[2] = x, y, yaw
            dth = yaw - odom[2]
            if dth:
                c, s = math.cos(dth), math.sin(dth)
                dq[0], dq[1] = c * st.dq[0] - s * st.dq[1], s * st.dq[0] + c * st.dq[1]
        if self.joints is not None and q.shape[0] > 3:
            q[3:], dq[3:] = self.joints.update(st.stamp, st.q[3:], st.dq[3:])
        return dataclasses.replace(st, q=q, dq=dq, pose_covariance=cov)

    def _scan_loop(self) -> None:
        while not self._stop.is_set():
            # Woken by each new sweep (10 a second), not polling for one.
            scan = self.inner.wait_scan(self._matched_stamp, SCAN_WAIT_S)
            if scan is None or not newer_scan(scan, self._matched_stamp):
                continue
            self._matched_stamp = scan.stamp
            try:
                self._match(scan)
            except Exception:  # localization must never take the agent down
                log.exception("scan matching failed")

    def _match(self, scan: ScanReading) -> Match | None:
        assert self.localizer is not None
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
        return self._estimate(self.inner.latest())

    def wait_state(self, newer_than: float, timeout_s: float) -> DriverState | None:
        return self._estimate(self.inner.wait_state(newer_than, timeout_s))

    def send(self, command: DriverCommand, stamp: float) -> None:
        # Base twists are in the base frame: the same in either frame.
        self.inner.send(command, stamp)

    def stop(self, stamp: float) -> None:
        self.inner.stop(stamp)

    def latest_scan(self) -> ScanReading | None:
        return self.inner.latest_scan()

    def wait_scan(self, newer_than: float, timeout_s: float) -> ScanReading | None:
        return self.inner.wait_scan(newer_than, timeout_s)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.inner.close()
