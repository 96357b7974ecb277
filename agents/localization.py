"""Localization against the site map: wheel odometry fused with lidar scan matching by an
extended Kalman filter over the base pose (x, y, yaw) in the site frame.

* **Scan matching** (:class:`MapMatcher`): a sweep's points at the heights of walls and fixed
  objects, projected onto the floor, registered to the map's occupied-free edges by small_gicp's
  point-to-point ICP from the predicted pose. Its covariance comes from the registration's
  Gauss-Newton Hessian scaled by the residual variance, so a sweep that sees one wall gives a
  long thin ellipse, not a false certainty along the wall.
* **Fusion** (:class:`Localizer`, filterpy's ``ExtendedKalmanFilter``): a predict step per
  matched sweep with the odometry increment since the last one (its noise grows with the path
  and the turn driven, as wheel slip does), then an update with the match, gated by its
  Mahalanobis distance. Between sweeps the estimate is the posterior carried on by odometry (the
  map -> odom correction of ROS localizers), so a 100 Hz control loop needs no filter step.
* **Health**: the estimate's covariance above its limits, or sweeps that stop matching the map
  (too few inliers, a large residual: a wrong map, a wrong frame, a robot that was moved), make
  :attr:`Localizer.fault` say why; the agent then faults instead of moving on a bad pose.

Pure: no transport, no clock; stamps come in with the data.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

import numpy as np
import small_gicp
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray

from common.se3 import wrap_angle
from common.site_map import SiteMap

Array = NDArray[np.float64]
Pose = tuple[float, float, float]

RESTART_JUMP_S = 1.0  # a driver clock that goes back more than this restarted
CHI2_3DOF_999 = 16.27  # a match whose innovation is less likely than 1 in 1000 is an outlier


def compose(a: Pose, b: Pose) -> Pose:
    """``a`` then ``b`` in ``a``'s frame (SE(2))."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2]))


def between(a: Pose, b: Pose) -> Pose:
    """``b`` in ``a``'s frame: ``compose(a, between(a, b)) == b``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[2] - a[2]))


@dataclass(frozen=True)
class LocalizationSettings:
    """``odom_*_frac``: odometry's error per metre driven and per radian turned (1 sigma), as the
    site's robots show it; ``odom_corr_length_m``: the path over which its slip stays
    correlated (the predict noise grows linearly with the path below it)."""

    odom_linear_frac: float = 0.03
    odom_yaw_frac: float = 0.03
    odom_corr_length_m: float = 1.0
    initial_sigma_m: float = 0.05
    initial_sigma_rad: float = 0.03
    # Points used for matching: heights [m] above the floor (walls and fixed objects, not the
    # floor), farther than self_radius_m from the base centre (not the robot's own arm or the
    # box it holds), nearer than max_range_m.
    min_height_m: float = 0.08
    max_height_m: float = 2.5
    self_radius_m: float = 0.75
    max_range_m: float = 15.0
    downsample_m: float = 0.04
    max_correspondence_m: float = 0.25
    max_iterations: int = 60
    # Point-to-point ICP slides slowly along walls: it stops when a step is below these.
    epsilon_m: float = 1e-4
    epsilon_rad: float = 5e-5
    min_inliers: int = 40
    min_inlier_fraction: float = 0.35
    max_rmse_m: float = 0.06
    # A match's covariance never below this (the map's own resolution and the model's limits).
    min_sigma_m: float = 0.008
    min_sigma_rad: float = 0.002
    # Matches the gate rejects this many times in a row while agreeing with each other (and
    # good by every other measure) move the estimate to them: the filter, not the map, was
    # wrong (a base pushed, or slipping beyond its model).
    relocalize_after: int = 5
    relocalize_agree_m: float = 0.03
    relocalize_agree_rad: float = 0.03
    # Added to the covariance the agent reports (bench localization: errors of 5 mm median,
    # 11 mm p95 against ground truth, yaw 4 mrad p95).
    report_sigma_m: float = 0.006
    report_sigma_rad: float = 0.003
    # The estimate is lost past these (1 sigma) or after this many sweeps in a row that fail.
    max_sigma_m: float = 0.10
    max_sigma_rad: float = 0.06
    max_failed_matches: int = 20


class MatchFailure(Enum):
    TOO_FEW_POINTS = "too few points at wall height"
    NO_CONVERGENCE = "registration did not converge"
    TOO_FEW_INLIERS = "too few points on the map"
    LARGE_RESIDUAL = "residual too large"
    OUTLIER = "inconsistent with odometry"


@dataclass(frozen=True)
class Match:
    """A sweep registered to the map: the base pose, its covariance (3 x 3, x y yaw), and the
    registration's figures."""

    pose: Pose
    covariance: Array
    inliers: int
    points: int
    rmse_m: float
    failure: MatchFailure | None = None

    @property
    def ok(self) -> bool:
        return self.failure is None

    @property
    def inlier_fraction(self) -> float:
        return self.inliers / self.points if self.points else 0.0


def _se2_matrix(p: Pose) -> Array:
    c, s = math.cos(p[2]), math.sin(p[2])
    T = np.eye(4)
    T[:2, :2] = ((c, -s), (s, c))
    T[0, 3], T[1, 3] = p[0], p[1]
    return T


class MapMatcher:
    """Registers floor-projected sweeps to a site map's edges (small_gicp point-to-point ICP)."""

    def __init__(self, site_map: SiteMap, settings: LocalizationSettings) -> None:
        self.s = settings
        edges = site_map.edge_points()
        if len(edges) < settings.min_inliers:
            raise ValueError(
                f"site map {site_map.source} has {len(edges)} wall edges; localization needs at "
                f"least {settings.min_inliers} (a map with walls or fixed objects)"
            )
        self._target = small_gicp.PointCloud(np.column_stack((edges, np.zeros(len(edges)))))
        self._tree = small_gicp.KdTree(self._target)

    def select(self, points_base: NDArray[np.floating]) -> Array:
        """The sweep's points (base frame, (N, 3)) that can match the map, as (M, 2) x, y."""
        p = np.asarray(points_base, dtype=np.float64)
        z = p[:, 2]
        r2 = p[:, 0] ** 2 + p[:, 1] ** 2
        keep = (
            (z > self.s.min_height_m)
            & (z < self.s.max_height_m)
            & (r2 > self.s.self_radius_m**2)
            & (r2 < self.s.max_range_m**2)
        )
        xy = p[keep, :2]
        if len(xy) == 0:
            return np.zeros((0, 2))
        flat = small_gicp.voxelgrid_sampling(
            np.column_stack((xy, np.zeros(len(xy)))), self.s.downsample_m
        )
        return np.asarray(flat.points())[:, :2].copy()

    def match(self, xy_base: Array, guess: Pose) -> Match:
        """Register ``xy_base`` (from :meth:`select`) to the map, starting at ``guess``."""
        n = len(xy_base)
        eye = np.eye(3)
        if n < self.s.min_inliers:
            return Match(guess, eye, 0, n, math.inf, MatchFailure.TOO_FEW_POINTS)
        source = small_gicp.PointCloud(np.column_stack((xy_base, np.zeros(n))))
        r = small_gicp.align(
            self._target,
            source,
            self._tree,
            init_T_target_source=_se2_matrix(guess),
            registration_type="ICP",
            max_correspondence_distance=self.s.max_correspondence_m,
            max_iterations=self.s.max_iterations,
            rotation_epsilon=self.s.epsilon_rad,
            translation_epsilon=self.s.epsilon_m,
        )
        T = np.asarray(r.T_target_source)
        pose = (float(T[0, 3]), float(T[1, 3]), math.atan2(T[1, 0], T[0, 0]))
        inliers = int(r.num_inliers)
        # small_gicp's error is half the sum of squared distances over the inliers.
        rmse = math.sqrt(2.0 * float(r.error) / inliers) if inliers else math.inf
        cov = self._covariance(np.asarray(r.H), rmse, inliers)
        failure = None
        if not r.converged:
            failure = MatchFailure.NO_CONVERGENCE
        elif inliers < self.s.min_inliers or inliers < self.s.min_inlier_fraction * n:
            failure = MatchFailure.TOO_FEW_INLIERS
        elif rmse > self.s.max_rmse_m:
            failure = MatchFailure.LARGE_RESIDUAL
        return Match(pose, cov, inliers, n, rmse, failure)

    def _covariance(self, H6: Array, rmse: float, inliers: int) -> Array:
        """x, y, yaw covariance: the inverse Hessian (order rx ry rz tx ty tz) of the inliers'
        squared distances, times the residual variance per coordinate. A degenerate direction
        (a corridor's axis) stays uncertain."""
        idx = [3, 4, 2]
        H = H6[np.ix_(idx, idx)]
        var = max(rmse, self.s.min_sigma_m) ** 2 / 2.0 if math.isfinite(rmse) else 1.0
        try:
            cov = np.linalg.inv(H + 1e-9 * np.eye(3)) * var
        except np.linalg.LinAlgError:
            cov = np.eye(3)
        cov = 0.5 * (cov + cov.T)
        floor = np.diag([self.s.min_sigma_m**2, self.s.min_sigma_m**2, self.s.min_sigma_rad**2])
        return cov + floor if inliers else np.eye(3)


@dataclass(frozen=True)
class OdometrySample:
    stamp: float
    pose: Pose
    path_m: float  # odometer: distance driven so far
    turn_rad: float  # yaw turned so far (absolute)


class _PoseEkf(ExtendedKalmanFilter):
    """filterpy's EKF with the SE(2) motion model as its state propagation."""

    def __init__(self) -> None:
        super().__init__(dim_x=3, dim_z=3)
        self.delta: Pose = (0.0, 0.0, 0.0)

    def predict_x(self, u: object = 0) -> None:
        x: Array = np.asarray(self.__dict__["x"], dtype=np.float64).ravel()
        nx = compose((float(x[0]), float(x[1]), float(x[2])), self.delta)
        self.x = np.array(nx, dtype=np.float64).reshape(3, 1)


def _residual(a: Array, b: Array) -> Array:
    d = np.array(a - b, dtype=np.float64)
    d[2] = wrap_angle(float(d.ravel()[2]))
    return d


class Localizer:
    """The base pose in the site frame from odometry and map matches."""

    HISTORY = 200  # odometry samples kept to find the one a sweep was taken at (2 s at 100 Hz)

    def __init__(
        self, matcher: MapMatcher, settings: LocalizationSettings, initial_pose: Pose | None = None
    ) -> None:
        """``initial_pose``: where the robot starts in the site frame; None: where its first
        odometry reading says (a driver whose odometry starts at the robot's site pose, as the
        simulator's does)."""
        self.matcher = matcher
        self.s = settings
        self.initial_pose = initial_pose
        self._ekf = _PoseEkf()
        self._ref: OdometrySample | None = None  # odometry at the posterior
        self._history: deque[OdometrySample] = deque(maxlen=self.HISTORY)
        self._path_m = self._turn_rad = 0.0
        self.failed_in_row = 0
        self.matches = self.rejected = self.relocalized = 0
        self._outliers: deque[tuple[OdometrySample, Pose]] = deque(maxlen=16)
        self.last_match: Match | None = None
        self.fault = ""

    @property
    def initialized(self) -> bool:
        return self._ref is not None

    def on_odometry(self, stamp: float, odom: Pose) -> None:
        """Every driver state's odometry pose. The first one starts the estimate at the initial
        pose (or there), with the initial uncertainty the settings give."""
        if self._history and stamp < self._history[-1].stamp - RESTART_JUMP_S:
            self.restart()  # the driver's clock went back: a restarted driver or simulator
        if self._history:
            last = self._history[-1]
            if stamp <= last.stamp:
                return
            d = between(last.pose, odom)
            self._path_m += math.hypot(d[0], d[1])
            self._turn_rad += abs(d[2])
        sample = OdometrySample(stamp, odom, self._path_m, self._turn_rad)
        self._history.append(sample)
        if self._ref is None:
            self._ref = sample
            start = self.initial_pose if self.initial_pose is not None else odom
            self._ekf.x = np.array(start, dtype=np.float64).reshape(3, 1)
            self._ekf.P = np.diag(
                [self.s.initial_sigma_m**2] * 2 + [self.s.initial_sigma_rad**2]
            ).astype(np.float64)

    def restart(self) -> None:
        """Forget the estimate: the next odometry reading starts it afresh (at the initial pose,
        or there), as at start."""
        self._ekf = _PoseEkf()
        self._ref = None
        self._history.clear()
        self._outliers.clear()
        self._path_m = self._turn_rad = 0.0
        self.failed_in_row = 0
        self.fault = ""

    def _odometry_at(self, stamp: float) -> OdometrySample | None:
        """Odometry at ``stamp``, interpolated between the readings either side of it (a base
        at 0.5 m/s moves 5 mm between two 100 Hz readings); None outside the history."""
        h = self._history
        if not h or stamp < h[0].stamp - 0.02 or stamp > h[-1].stamp + 0.05:
            return None
        after = next((o for o in h if o.stamp >= stamp), None)
        if after is None:
            return h[-1]
        before = next((o for o in reversed(h) if o.stamp <= stamp), None)
        if before is None or after.stamp - before.stamp <= 1e-9:
            return after
        if after.stamp - before.stamp > 0.2:
            return min((before, after), key=lambda o: abs(o.stamp - stamp))
        a = (stamp - before.stamp) / (after.stamp - before.stamp)
        d = between(before.pose, after.pose)
        pose = compose(before.pose, (a * d[0], a * d[1], a * d[2]))
        return OdometrySample(
            stamp,
            pose,
            before.path_m + a * (after.path_m - before.path_m),
            before.turn_rad + a * (after.turn_rad - before.turn_rad),
        )

    def _carry(self, ref: OdometrySample, x: Array, to: OdometrySample) -> Pose:
        return compose((float(x[0]), float(x[1]), float(x[2])), between(ref.pose, to.pose))

    def _drift_variance(self, frm: OdometrySample, to: OdometrySample) -> tuple[float, float]:
        path = max(0.0, to.path_m - frm.path_m)
        turn = max(0.0, to.turn_rad - frm.turn_rad)
        # Slip is correlated over a path: the error grows with the path itself below the
        # correlation length and as a random walk beyond it.
        lin = self.s.odom_linear_frac**2 * path * min(path, self.s.odom_corr_length_m)
        yaw = self.s.odom_yaw_frac**2 * turn * min(turn, 1.0)
        return lin + 1e-8, yaw + 1e-10

    def estimate(self, odom: Pose) -> Pose:
        """The site pose for the odometry pose ``odom`` (the latest posterior carried on)."""
        if self._ref is None:
            return odom
        return compose(
            (float(self._ekf.x[0, 0]), float(self._ekf.x[1, 0]), float(self._ekf.x[2, 0])),
            between(self._ref.pose, odom),
        )

    def covariance(self) -> Array:
        """The estimate's covariance (x, y, yaw) now: the posterior's plus the drift since,
        plus the floor of errors the filter cannot see (the matches' errors are correlated
        from sweep to sweep, the same walls seen from nearly the same place, so the posterior
        alone shrinks below the error measured against ground truth)."""
        P = np.array(self._ekf.P, dtype=np.float64)
        if self._ref is not None and self._history:
            lin, yaw = self._drift_variance(self._ref, self._history[-1])
            P = P + np.diag([lin, lin, yaw])
        return P + np.diag([self.s.report_sigma_m**2] * 2 + [self.s.report_sigma_rad**2])

    def on_scan(self, stamp: float, points_base: NDArray[np.floating]) -> Match | None:
        """A sweep (points in the base frame) taken at ``stamp``: predict to it, match it, update.
        Returns the match (None when there is no odometry near the sweep's time)."""
        guess = self.predict_to(stamp)
        if guess is None:
            return None
        m = self.matcher.match(self.matcher.select(points_base), guess)
        self.correct(m)
        return m

    def predict_to(self, stamp: float) -> Pose | None:
        """The EKF's predict step to the odometry sample nearest ``stamp`` (a sweep's time): the
        pose to start its registration from, or None without odometry near that time."""
        at = self._odometry_at(stamp)
        if at is None or self._ref is None:
            return None
        ref = self._ref
        delta = between(ref.pose, at.pose)
        th = float(self._ekf.x[2, 0])
        c, s = math.cos(th), math.sin(th)
        F = np.eye(3)
        F[0, 2] = -s * delta[0] - c * delta[1]
        F[1, 2] = c * delta[0] - s * delta[1]
        lin, yaw = self._drift_variance(ref, at)
        self._ekf.F, self._ekf.Q, self._ekf.delta = F, np.diag([lin, lin, yaw]), delta
        self._ekf.predict()
        self._ref = at
        return (float(self._ekf.x[0, 0]), float(self._ekf.x[1, 0]), float(self._ekf.x[2, 0]))

    def correct(self, m: Match) -> Match:
        """The EKF's update with a match made from :meth:`predict_to`'s pose, gated by its
        Mahalanobis distance (an inconsistent one is an :attr:`MatchFailure.OUTLIER`)."""
        if m.ok:
            z = np.array(m.pose, dtype=np.float64).reshape(3, 1)
            y = _residual(z, self._ekf.x)
            S = self._ekf.P + m.covariance
            d2 = float((y.T @ np.linalg.solve(S, y)).item())
            if d2 > CHI2_3DOF_999:
                m = dataclasses.replace(m, failure=MatchFailure.OUTLIER)
                if self._relocalize(m):
                    m = dataclasses.replace(m, failure=None)
            else:
                self._outliers.clear()
                self._ekf.update(
                    z, lambda _x: np.eye(3), lambda x: x, R=m.covariance, residual=_residual
                )
                self._ekf.x[2, 0] = wrap_angle(float(self._ekf.x[2, 0]))
        self.last_match = m
        self._judge(m)
        return m

    def _relocalize(self, m: Match) -> bool:
        """Whether a run of gate-rejected matches that agree with each other (carried to now by
        odometry) has grown long enough to restart the filter at the latest one."""
        assert self._ref is not None
        self._outliers.append((self._ref, m.pose))
        runs = list(self._outliers)[-self.s.relocalize_after :]
        if len(runs) < self.s.relocalize_after:
            return False
        last_ref, last = runs[-1]
        for ref, pose in runs[:-1]:
            carried = compose(pose, between(ref.pose, last_ref.pose))
            if (
                math.hypot(carried[0] - last[0], carried[1] - last[1]) > self.s.relocalize_agree_m
                or abs(wrap_angle(carried[2] - last[2])) > self.s.relocalize_agree_rad
            ):
                return False
        self._ekf.x = np.array(last, dtype=np.float64).reshape(3, 1)
        self._ekf.P = m.covariance + np.diag(
            [self.s.relocalize_agree_m**2] * 2 + [self.s.relocalize_agree_rad**2]
        )
        self._outliers.clear()
        self.relocalized += 1
        return True

    def _judge(self, m: Match) -> None:
        if m.ok:
            self.matches += 1
            self.failed_in_row = 0
        else:
            self.rejected += 1
            self.failed_in_row += 1
        P = self.covariance()
        sigma_m = math.sqrt(max(P[0, 0], P[1, 1]))
        sigma_rad = math.sqrt(P[2, 2])
        if self.failed_in_row >= self.s.max_failed_matches:
            assert m.failure is not None
            self.fault = (
                f"localization lost: {self.failed_in_row} sweeps in a row do not match the site "
                f"map ({m.failure.value}: {m.inliers} of {m.points} points on the map, "
                f"rmse {m.rmse_m:.3f} m)"
            )
        elif sigma_m > self.s.max_sigma_m or sigma_rad > self.s.max_sigma_rad:
            self.fault = (
                f"localization lost: pose uncertainty {sigma_m:.3f} m / {sigma_rad:.3f} rad "
                f"above {self.s.max_sigma_m} m / {self.s.max_sigma_rad} rad"
            )
        else:
            self.fault = ""
