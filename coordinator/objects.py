"""Object tracking: the robots' detections grouped, fused and named (``box1``, ``box2``, ...),
with the rules that keep a robot's body or a wall's corner from taking a box's name. Pure: no
transport, time only from the arguments.

A box at rest is filtered over time (:class:`StaticFilter`, filterpy's Kalman filter on x, y,
z and yaw, a random walk of ``STATIC_WALK`` per second): each sweep's fused views are noisy by
a centimetre or two under lidar and localization noise, and the goals made from the box would
follow every sweep. A box the fleet carries moves: its estimate is the latest fused one."""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from filterpy.kalman import KalmanFilter

from common.description import on_footprints
from common.messages import ObjectDetection, Truth
from common.se3 import planar_pose, pose_from_xyzquat
from coordinator.fusion import (
    FusedObject,
    FusionConfig,
    NoDetectionError,
    Viewing,
    fuse_detections,
)

log = logging.getLogger("comanip.coordinator")
# A detection narrower than this is a single face's view (fusion's own threshold).
FACE_VIEW_MAX_M = FusionConfig().face_view_max_m

# A detection centred within this of a robot's footprint is that robot, not a box [m].
ROBOT_MARGIN_M = 0.05


class ObjectEstimate(NamedTuple):
    """A box as the coordinator knows it: pose (4, 4), size (3,) [m], quality in [0, 1], and
    the stamp of what it comes from [s]."""

    T_world_obj: np.ndarray
    size: np.ndarray
    quality: float
    stamp: float


# How far a box at rest may wander per sqrt(second) in the filter (x, y, z [m], yaw [rad]):
# the drift of the observers' localization, which moves where they all see it.
STATIC_WALK = (0.003, 0.003, 0.003, 0.005)
# Floors of a measurement's standard deviation (x, y, z [m], yaw [rad]): the views of one sweep
# share their observers' pose errors, which fusion's inverse-variance weighting takes as
# independent.
MEASUREMENT_FLOOR = (0.005, 0.005, 0.005, 0.01)
# A fused estimate this far from the filter (chi-square over x, y, yaw) is not the box at rest;
# this many such in a row say the box moved (pushed, or set down elsewhere): start over there.
GATE_CHI2 = 16.0
MOVED_AFTER = 3
# ... counting only views at least this fraction as good as the best the filter has had.
WEAK_VIEW_FRACTION = 0.25


# A box whose sides differ by less than this [m] has no long axis a view can tell (range noise
# moves each side by a couple of centimetres): its yaw is known modulo 90 degrees.
SQUARE_SIDES_M = 0.06


class StaticFilter:
    """A box at rest: (x, y, z, yaw) estimated from successive fused estimates. The sizes are
    kept along the filter's own axes; a view of a near-square box whose long axis came out
    turned by 90 degrees is that box seen with its sides swapped, not a turned box."""

    def __init__(self, fused: FusedObject) -> None:
        self.kf = KalmanFilter(dim_x=4, dim_z=4)
        self.kf.H = np.eye(4)
        self._reset(fused)

    def _measurement(self, fused: FusedObject) -> tuple[np.ndarray, np.ndarray]:
        z = np.array([*np.asarray(fused.position, dtype=float), float(fused.yaw)])
        var = np.maximum(np.asarray(fused.covariance, dtype=float), np.square(MEASUREMENT_FLOOR))
        return z, np.diag(var)

    def _reset(self, fused: FusedObject) -> None:
        z, R = self._measurement(fused)
        self.kf.x = z.copy()
        self.kf.P = R.copy()
        self.size = np.asarray(fused.size, dtype=float).copy()
        self.updates = 1
        self.outliers = 0
        self.stamp = fused.stamp
        self.last = fused
        self.quality = float(fused.quality)

    @property
    def square(self) -> bool:
        return abs(float(self.size[0] - self.size[1])) < SQUARE_SIDES_M

    def _aligned(self, fused: FusedObject, z: np.ndarray) -> np.ndarray:
        """The measurement's yaw brought next to the filter's (modulo the box's symmetry) and
        its sizes along the filter's axes."""
        size = np.asarray(fused.size, dtype=float).copy()
        x_yaw = float(self.kf.x[3])
        d = (z[3] - x_yaw + math.pi / 2) % math.pi - math.pi / 2
        if self.square and abs(d) > math.pi / 4:
            d -= math.copysign(math.pi / 2, d)
            size[[0, 1]] = size[[1, 0]]
        z[3] = x_yaw + d
        return size

    def update(self, fused: FusedObject) -> None:
        """Fold in a fused estimate newer than the last one (the same views fused again on the
        next tick are not a new measurement)."""
        if fused.stamp <= self.stamp:
            return
        dt = fused.stamp - self.stamp
        self.kf.predict(Q=np.diag(np.square(STATIC_WALK)) * dt)
        z, R = self._measurement(fused)
        size = self._aligned(fused, z)
        S = self.kf.P + R
        r = z - self.kf.x
        idx = [0, 1, 3]
        chi2 = float(r[idx] @ np.linalg.solve(S[np.ix_(idx, idx)], r[idx]))
        if chi2 > GATE_CHI2:
            # Views far weaker than what placed the box (a single face, where both sides were
            # seen) do not move it: the next view as good as those does, if it moved.
            if fused.quality >= WEAK_VIEW_FRACTION * self.quality:
                self.outliers += 1
                if self.outliers >= MOVED_AFTER:
                    self._reset(fused)
            return
        self.outliers = 0
        self.kf.update(z, R=R)
        self.updates += 1
        w = max(1.0 / self.updates, 0.05)
        self.size = (1.0 - w) * self.size + w * size
        self.stamp = fused.stamp
        self.last = fused
        # A box at rest stays as well known as it ever was while the views agree with it: a
        # robot that drove off leaves one side in sight, which says it has not moved.
        self.quality = max(self.quality, float(fused.quality))

    def estimate(self) -> FusedObject:
        """The filtered box in the filter's own frame, its yaw modulo pi: the grasps of a task
        are faces of that frame, and a near-square box turned by 90 degrees as its averaged
        sides cross would send each robot to another face. A box that is not near-square has
        its long side first, as fusion gives it."""
        x = np.asarray(self.kf.x, dtype=float).reshape(4)
        yaw, size = float(x[3]), self.size.copy()
        if not self.square and size[1] > size[0]:
            size[[0, 1]] = size[[1, 0]]
            yaw += math.pi / 2
        return replace(
            self.last,
            quality=self.quality,
            position=x[:3].copy(),
            yaw=(yaw + math.pi / 2) % math.pi - math.pi / 2,
            size=size,
            covariance=np.diag(self.kf.P).copy(),
            yaw_period_rad=math.pi / 2 if self.square else math.pi,
            stamp=self.stamp,
        )


@dataclass
class TrackedObject:
    object_id: str
    fused: FusedObject
    first_seen: float
    filter: StaticFilter | None = None


def on_robot(xy: np.ndarray, bases: list[np.ndarray], margin_m: float = ROBOT_MARGIN_M) -> bool:
    """Whether the point ``xy`` lies on a robot's footprint (grown by ``margin_m``), the robots
    standing at ``bases`` (x, y, yaw). A box's centre is at least half its width off every base
    it stands beside."""
    return bool(on_footprints(np.asarray(xy, dtype=float)[None, :2], bases, margin_m)[0])


def estimate_from_truth(truth: Truth | None, object_id: str) -> ObjectEstimate | None:
    """The simulator's ground truth of ``object_id`` as an estimate (``--oracle``): upright,
    its length along its x axis. None if the truth has no such object."""
    if truth is None:
        return None
    for o in truth.objects:
        if o.object_id == object_id:
            T = pose_from_xyzquat(o.pose)
            yaw = math.atan2(T[1, 0], T[0, 0])
            T = planar_pose(float(T[0, 3]), float(T[1, 3]), yaw, float(T[2, 3]))
            size = np.asarray(o.size, float)
            if size[1] > size[0]:
                size = size[[1, 0, 2]]
                T = planar_pose(float(T[0, 3]), float(T[1, 3]), yaw + math.pi / 2, float(T[2, 3]))
            return ObjectEstimate(T, size, 1.0, truth.stamp)
    return None


class ObjectTracker:
    """Named objects from the fleet's detections.

    ``association_radius_m``: detections and objects nearer than this are one object [m];
    ``min_quality``: the fused quality a new object needs; ``fleet_wait_s``: how long new
    objects wait for the fleet's robots to say where they stand [s, wall]; ``max_length_m``:
    nothing longer is an object (no box two Gen3 Lites carry, but a wall's corner seen as an L).
    """

    def __init__(
        self,
        *,
        association_radius_m: float,
        min_quality: float,
        fleet_wait_s: float,
        max_length_m: float,
    ) -> None:
        self.association_radius_m = association_radius_m
        self.min_quality = min_quality
        self.fleet_wait_s = fleet_wait_s
        self.max_length_m = max_length_m
        self.objects: dict[str, TrackedObject] = {}
        self.unplaced_since: float | None = None  # [s, wall]
        self._held_at: dict[str, np.ndarray] = {}

    def update(
        self,
        detections: Sequence[ObjectDetection],
        bases: list[np.ndarray],
        in_use: Collection[str],
        unplaced: Sequence[str],
        now: float,
        wall_s: float,
        moving: Collection[str] = (),
        viewing: Viewing | None = None,
        held_at: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        """Fold in the fresh ``detections``. ``bases``: where the known robots stand (x, y,
        yaw); ``in_use``: objects that tasks carry (kept even on a robot's footprint);
        ``unplaced``: robots of the fleet whose states have not come yet; ``now``: the fusion
        time [s]; ``wall_s``: wall time for the fleet wait [s]; ``moving``: objects held by
        robots, which are not at rest; ``viewing``: where each robot's lidar looked from, and
        what the site map hides (see :func:`coordinator.fusion.fuse_detections`); ``held_at``:
        where the tasks have their objects now (x, y) [m], which views are taken against (a
        fit of a box its robots hide drifts, and a carried box's last fit lags it)."""
        self._held_at = dict(held_at or {})
        # A robot that its observer did not know of yet (an agent's first sweeps, before the
        # peer's state came) is no box: its body fits as one, and the first such fit would take
        # a box's name. The fleet's robots all report where they stand.
        dets = [d for d in detections if not on_robot(d.position[:2], bases)]
        # Nor an object taken before a robot's state came (a coordinator up before the robots
        # would name their bodies boxes).
        for name in [
            n
            for n, o in self.objects.items()
            if n not in in_use and on_robot(o.fused.position[:2], bases)
        ]:
            log.info(
                "object %s at %s is a robot's body: dropped",
                name,
                np.round(self.objects[name].fused.position, 3).tolist(),
            )
            del self.objects[name]
        # New objects wait until every robot of the fleet has said where it stands (for at most
        # ``fleet_wait_s`` from the first detection: a robot that never comes does not hold
        # perception up for good).
        if not unplaced:
            self.unplaced_since = None
        elif dets and self.unplaced_since is None:
            self.unplaced_since = wall_s
            log.info(
                "robots %s have not sent their states yet: no new object for up to %.0f s",
                list(unplaced),
                self.fleet_wait_s,
            )
        may_add = self.unplaced_since is None or wall_s - self.unplaced_since >= self.fleet_wait_s
        for g in self._groups(dets):
            try:
                fused = fuse_detections(g, now, object_id=g[0].object_id, viewing=viewing)
            except NoDetectionError:
                continue
            self._track(fused, now, may_add, moving, in_use)

    def _groups(self, dets: Sequence[ObjectDetection]) -> list[list[ObjectDetection]]:
        """Detections near each other, the most confident first, one per robot in a group."""
        groups: list[list[ObjectDetection]] = []
        for d in sorted(dets, key=lambda d: -d.quality):
            for g in groups:
                if np.linalg.norm(g[0].position[:2] - d.position[:2]) < self._radius(g[0], d):
                    if all(x.robot_id != d.robot_id for x in g):
                        g.append(d)
                    break
            else:
                groups.append([d])
        return groups

    def _radius(self, a: ObjectDetection, b: ObjectDetection) -> float:
        """How near two detections are one object [m]: ``association_radius_m``, and for two
        views of single faces, which lie half the box's other side off its centre (opposite
        faces a whole side apart), half the shorter face more."""
        face = FACE_VIEW_MAX_M
        if min(a.size[:2]) < face and min(b.size[:2]) < face:
            return self.association_radius_m + 0.5 * min(
                float(max(a.size[:2])), float(max(b.size[:2]))
            )
        return self.association_radius_m

    def _track(
        self,
        fused: FusedObject,
        now: float,
        may_add: bool,
        moving: Collection[str] = (),
        in_use: Collection[str] = (),
    ) -> None:
        match = None
        for name, obj in self.objects.items():
            if np.linalg.norm(self._where(name, obj) - fused.position[:2]) < (
                self.association_radius_m
            ):
                match = name
                break
        # Objects carried by robots move: track by nearest position. A new object needs a
        # confident estimate (a wall fragment or a single face seen once is not one).
        if match is not None:
            obj = self.objects[match]
            if match in moving:  # the filter starts again where the box comes to rest
                self.objects[match] = TrackedObject(match, fused, obj.first_seen)
                return
            if obj.filter is None:
                obj.filter = StaticFilter(fused)
            else:
                obj.filter.update(fused)
            obj.fused = obj.filter.estimate()
            return
        if (
            fused.quality < self.min_quality
            or not may_add
            or float(fused.size[0]) > self.max_length_m
        ):
            return
        for name in in_use:
            # A box a task holds or is about to grasp is half hidden by its robots: what is
            # left of it in view fits as a smaller box centred on part of it, no new object.
            held = self.objects.get(name)
            if held is not None and np.linalg.norm(self._where(name, held) - fused.position[:2]) < (
                self.association_radius_m + 0.5 * float(max(held.fused.size[:2]))
            ):
                return
        name = next(f"box{k}" for k in itertools.count(1) if f"box{k}" not in self.objects)
        self.objects[name] = TrackedObject(name, fused, now, StaticFilter(fused))
        log.info(
            "new object %s at %s size %s",
            name,
            np.round(fused.position, 3).tolist(),
            np.round(fused.size, 3).tolist(),
        )

    def _where(self, name: str, obj: TrackedObject) -> np.ndarray:
        """Where object ``name`` is now (x, y): where its task has it, else its fit."""
        held = self._held_at.get(name)
        return np.asarray(held, float)[:2] if held is not None else obj.fused.position[:2]

    def estimate(self, object_id: str) -> ObjectEstimate | None:
        obj = self.objects.get(object_id)
        if obj is None:
            return None
        f = obj.fused
        return ObjectEstimate(f.pose(), np.asarray(f.size, float), float(f.quality), float(f.stamp))

    def summary(self, object_id: str, now: float, robots_up: Sequence[str]) -> str:
        """Why an object is not (yet) perceived well enough: its fused estimate's quality, age,
        the robots behind it and the detections fusion dropped, and the robots that see it."""
        obj = self.objects.get(object_id)
        if obj is None:
            return f"objects: {sorted(self.objects)}"
        f = obj.fused
        dropped = "; ".join(f"{r}: {why}" for r, why in f.rejected) or "none"
        return (
            f"fused quality {f.quality:.2f} of at least {self.min_quality}, "
            f"{f.age_s(now):.1f} s old, from {', '.join(f.robot_ids) or 'no robot'}; "
            f"dropped: {dropped}; robots up: {list(robots_up)}"
        )
