"""Object tracking: the robots' detections grouped, fused and named (``box1``, ``box2``, ...),
with the rules that keep a robot's body or a wall's corner from taking a box's name. Pure: no
transport, time only from the arguments."""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from common.description import on_footprints
from common.messages import ObjectDetection, Truth
from common.se3 import planar_pose, pose_from_xyzquat
from coordinator.fusion import FusedObject, NoDetectionError, fuse_detections

log = logging.getLogger("comanip.coordinator")

# A detection centred within this of a robot's footprint is that robot, not a box [m].
ROBOT_MARGIN_M = 0.05


class ObjectEstimate(NamedTuple):
    """A box as the coordinator knows it: pose (4, 4), size (3,) [m], quality in [0, 1], and
    the stamp of what it comes from [s]."""

    T_world_obj: np.ndarray
    size: np.ndarray
    quality: float
    stamp: float


@dataclass
class TrackedObject:
    object_id: str
    fused: FusedObject
    first_seen: float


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

    def update(
        self,
        detections: Sequence[ObjectDetection],
        bases: list[np.ndarray],
        in_use: Collection[str],
        unplaced: Sequence[str],
        now: float,
        wall_s: float,
    ) -> None:
        """Fold in the fresh ``detections``. ``bases``: where the known robots stand (x, y,
        yaw); ``in_use``: objects that tasks carry (kept even on a robot's footprint);
        ``unplaced``: robots of the fleet whose states have not come yet; ``now``: the fusion
        time [s]; ``wall_s``: wall time for the fleet wait [s]."""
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
                fused = fuse_detections(g, now, object_id=g[0].object_id)
            except NoDetectionError:
                continue
            self._track(fused, now, may_add)

    def _groups(self, dets: Sequence[ObjectDetection]) -> list[list[ObjectDetection]]:
        """Detections near each other, the most confident first, one per robot in a group."""
        groups: list[list[ObjectDetection]] = []
        for d in sorted(dets, key=lambda d: -d.quality):
            for g in groups:
                if np.linalg.norm(g[0].position[:2] - d.position[:2]) < self.association_radius_m:
                    if all(x.robot_id != d.robot_id for x in g):
                        g.append(d)
                    break
            else:
                groups.append([d])
        return groups

    def _track(self, fused: FusedObject, now: float, may_add: bool) -> None:
        match = None
        for name, obj in self.objects.items():
            if np.linalg.norm(obj.fused.position[:2] - fused.position[:2]) < (
                self.association_radius_m
            ):
                match = name
                break
        # Objects carried by robots move: track by nearest position. A new object needs a
        # confident estimate (a wall fragment or a single face seen once is not one).
        if match is not None:
            self.objects[match] = TrackedObject(match, fused, self.objects[match].first_seen)
            return
        if (
            fused.quality < self.min_quality
            or not may_add
            or float(fused.size[0]) > self.max_length_m
        ):
            return
        name = next(f"box{k}" for k in itertools.count(1) if f"box{k}" not in self.objects)
        self.objects[name] = TrackedObject(name, fused, now)
        log.info(
            "new object %s at %s size %s",
            name,
            np.round(fused.position, 3).tolist(),
            np.round(fused.size, 3).tolist(),
        )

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
