"""Perception fusion: several robots' ObjectDetections of a box -> one estimate with a quality.

    >>> from coordinator.fusion import fuse_detections
    >>> box = fuse_detections(detections, now=12.0)        # doctest: +SKIP
    >>> box.position, box.yaw, box.size, box.quality, box.robot_ids

Steps:
  1. Drop detections older than ``max_age_s``, below ``min_quality`` or with fewer than
     ``min_points`` points (each with a reason in ``rejected``).
  1b. A face view (one side of the box seen, its width under ``face_view_max_m``) locates the
     face, not the centroid behind it, and measures one side only: while any detection sees
     more than a face, face views are dropped (reason "face view").
  2. Canonicalise: length >= width (swapping l and w turns the yaw by pi/2); the yaw is then
     defined modulo pi (a box's symmetry), or modulo pi/2 when l and w agree within
     ``square_tolerance_m``, since then the two axes cannot be told apart.
  3. A robust reference: the median position and the circular median of the yaw (modulo the
     symmetry period).
  4. Outlier rejection: a detection whose normalised squared distance to the reference, over x,
     y, z and yaw with its own variances plus ``reference_sigma``, exceeds ``outlier_chi2``, or
     whose size differs by more than ``size_tolerance_m``, is rejected. If every detection is an
     outlier, the best-quality one is kept and ``consistent`` is False.
  5. Inverse-covariance weighting of the inliers, per axis; the yaw of each inlier is unwrapped
     to the reference first. Sizes are averaged weighted by quality x points.

Quality = inlier fraction x (1 - prod(1 - q_i)) x 1 / (1 + sigma_xy / ``sigma_xy_ref_m``), in
[0, 1]: the chance that at least one inlier is right, discounted for disagreement and for
positional uncertainty.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.errors import ComanipError, InvalidInputError
from common.messages import ObjectDetection
from common.se3 import planar_pose

Array = NDArray[np.float64]


class NoDetectionError(ComanipError):
    """No usable detection of an object. The message lists why each one was dropped."""


@dataclass(frozen=True)
class FusionConfig:
    max_age_s: float = 1.0
    min_quality: float = 0.05
    min_points: int = 10
    square_tolerance_m: float = 0.02
    #: A detection whose length and width differ by less than this [m] has no long axis of
    #: its own (see :func:`fuse_detections`).
    ambiguous_axes_m: float = 0.05
    #: A detection narrower than this [m] saw one face of the box (see step 1b).
    face_view_max_m: float = 0.05
    size_tolerance_m: float = 0.10
    outlier_chi2: float = 16.0  # about 3 sigma over 4 degrees of freedom
    reference_sigma: tuple[float, float, float, float] = (0.02, 0.02, 0.02, 0.05)  # m, m, m, rad
    sigma_xy_ref_m: float = 0.02
    min_variance: float = 1e-8

    def __post_init__(self) -> None:
        if not (self.max_age_s > 0 and self.outlier_chi2 > 0 and self.sigma_xy_ref_m > 0):
            raise InvalidInputError(
                f"fusion config {self} is not valid: max_age_s, outlier_chi2 "
                "and sigma_xy_ref_m must be > 0"
            )


@dataclass(frozen=True)
class FusedObject:
    """The fused box: centroid ``position`` (3,) [m], ``yaw`` [rad] of the long axis, in
    [-yaw_period_rad / 2, yaw_period_rad / 2), ``size`` (3,) l >= w, h [m], ``covariance`` (4,) variances of x, y, z,
    yaw, ``quality`` in [0, 1], the inliers' robot ids, and (robot id, reason) for each drop."""

    object_id: str
    position: Array
    yaw: float
    size: Array
    covariance: Array
    quality: float
    yaw_period_rad: float
    robot_ids: tuple[str, ...]
    rejected: tuple[tuple[str, str], ...]
    stamp: float
    consistent: bool

    def pose(self) -> Array:
        """(4, 4) world pose of the centroid."""
        x, y, z = (float(v) for v in self.position)
        return planar_pose(x, y, self.yaw, z)

    def age_s(self, now: float) -> float:
        return now - self.stamp


def _canonical(d: ObjectDetection) -> tuple[Array, float, Array]:
    size = np.asarray(d.size, dtype=float).copy()
    yaw = float(d.yaw)
    if size[1] > size[0]:
        size[[0, 1]] = size[[1, 0]]
        yaw += math.pi / 2
    return size, yaw, np.maximum(np.asarray(d.covariance, dtype=float), 0.0)


def _wrap_to(angle: float, ref: float, period: float) -> float:
    """``angle`` plus a multiple of ``period``, as close as possible to ``ref``."""
    return ref + (angle - ref + period / 2) % period - period / 2


def _circular_median(angles: Sequence[float], period: float) -> float:
    """The angle among ``angles`` that minimises the summed distance modulo ``period``."""
    best, best_cost = angles[0], math.inf
    for a in angles:
        cost = sum(abs(_wrap_to(b, a, period) - a) for b in angles)
        if cost < best_cost:
            best, best_cost = a, cost
    return best


def fuse_detections(
    detections: Sequence[ObjectDetection],
    now: float,
    config: FusionConfig | None = None,
    object_id: str | None = None,
) -> FusedObject:
    """Fuse the detections of one object (``object_id``, default: that of the first one)."""
    cfg = config or FusionConfig()
    if not detections:
        raise NoDetectionError("no detections to fuse")
    oid = object_id or detections[0].object_id
    rejected: list[tuple[str, str]] = []
    usable = []
    for d in detections:
        if d.object_id != oid:
            continue
        if d.stamp < now - cfg.max_age_s:
            rejected.append((d.robot_id, f"stale: {now - d.stamp:.2f} s old > {cfg.max_age_s} s"))
        elif d.quality < cfg.min_quality:
            rejected.append((d.robot_id, f"quality {d.quality:.2f} < {cfg.min_quality}"))
        elif d.n_points < cfg.min_points:
            rejected.append((d.robot_id, f"{d.n_points} points < {cfg.min_points}"))
        else:
            usable.append(d)
    if not usable:
        raise NoDetectionError(
            f"no usable detection of {oid!r}: "
            f"{'; '.join(f'{r}: {w}' for r, w in rejected) or 'none for it'}"
        )
    # Face views (the thesis world: d1 and d2 face the box's ends and see one 0.35 m face each,
    # centred 0.25 m off the centroid, turned 90 degrees from the box's long axis; with two full
    # views from d3 and d4 they made the yaw's median ambiguous and d3 an "outlier").
    widths = [min(float(d.size[0]), float(d.size[1])) for d in usable]
    if max(widths) >= cfg.face_view_max_m:
        for d, w in zip(usable, widths, strict=True):
            if w < cfg.face_view_max_m:
                rejected.append(
                    (
                        d.robot_id,
                        f"face view: {w:.3f} m wide < {cfg.face_view_max_m} m, "
                        "while others see more of the box",
                    )
                )
        usable = [d for d, w in zip(usable, widths, strict=True) if w >= cfg.face_view_max_m]
    canon = [_canonical(d) for d in usable]
    sizes = np.array([c[0] for c in canon])
    raw_yaws = [c[1] for c in canon]
    # A detection whose two sides came out (nearly) equal cannot tell its long axis from its
    # short one: the long axis comes from the others, and it takes whichever of its two axes
    # lies nearer (a 0.34 x 0.30 box seen as 0.31 x 0.31 turned by 90 degrees would be an
    # "outlier" that halves the fused quality, below the coordinator's threshold).
    ambiguous = np.abs(sizes[:, 0] - sizes[:, 1]) < cfg.ambiguous_axes_m
    decided = ~ambiguous if np.any(~ambiguous) else np.ones(len(usable), dtype=bool)
    med_size = np.median(sizes[decided], axis=0)
    period = math.pi / 2 if abs(med_size[0] - med_size[1]) < cfg.square_tolerance_m else math.pi
    ref_yaw = _circular_median([raw_yaws[i] for i in np.flatnonzero(decided)], period)
    for j in np.flatnonzero(~decided):
        turned = raw_yaws[j] + math.pi / 2
        if abs(_wrap_to(turned, ref_yaw, period) - ref_yaw) < abs(
            _wrap_to(raw_yaws[j], ref_yaw, period) - ref_yaw
        ):
            raw_yaws[j] = turned
            sizes[j, [0, 1]] = sizes[j, [1, 0]]
    pos = np.array([d.position for d in usable], dtype=float)
    ref_pos = np.median(pos, axis=0)
    ref_var = np.square(np.asarray(cfg.reference_sigma, dtype=float))

    yaws = np.array([_wrap_to(y, ref_yaw, period) for y in raw_yaws])
    var = np.maximum(np.array([c[2] for c in canon]), cfg.min_variance)
    resid = np.column_stack([pos - ref_pos, yaws - ref_yaw])
    chi2 = np.sum(resid**2 / (var + ref_var), axis=1)
    size_err = np.max(np.abs(sizes - med_size), axis=1)
    inlier = (chi2 <= cfg.outlier_chi2) & (size_err <= cfg.size_tolerance_m)
    consistent = bool(inlier.any())
    if not consistent:
        inlier[int(np.argmax([d.quality for d in usable]))] = True
    for i, d in enumerate(usable):
        if not inlier[i]:
            why = (
                f"outlier: chi2 {chi2[i]:.1f} > {cfg.outlier_chi2}"
                if chi2[i] > cfg.outlier_chi2
                else f"size off by {size_err[i]:.3f} m > {cfg.size_tolerance_m} m"
            )
            rejected.append((d.robot_id, why))

    w = 1.0 / var[inlier]  # (n, 4)
    values = np.column_stack([pos[inlier], yaws[inlier]])
    fused = np.sum(w * values, axis=0) / np.sum(w, axis=0)
    fused_var = 1.0 / np.sum(w, axis=0)
    size_w = np.array([d.quality * max(d.n_points, 1) for d in usable])[inlier]
    size = np.sum(size_w[:, None] * sizes[inlier], axis=0) / np.sum(size_w)
    yaw = _wrap_to(float(fused[3]), 0.0, period)  # canonical: [-period / 2, period / 2)
    qualities = np.array([d.quality for d in usable])[inlier]
    sigma_xy = math.sqrt(float(fused_var[0] + fused_var[1]))
    quality = (float(inlier.sum()) / len(usable)) * (1.0 - float(np.prod(1.0 - qualities)))
    quality *= 1.0 / (1.0 + sigma_xy / cfg.sigma_xy_ref_m)
    return FusedObject(
        object_id=oid,
        position=fused[:3].copy(),
        yaw=yaw,
        size=size,
        covariance=fused_var,
        quality=min(1.0, max(0.0, quality)),
        yaw_period_rad=period,
        robot_ids=tuple(d.robot_id for d, ok in zip(usable, inlier, strict=True) if ok),
        rejected=tuple(rejected),
        stamp=max(d.stamp for d, ok in zip(usable, inlier, strict=True) if ok),
        consistent=consistent,
    )


def fuse_by_object(
    detections: Sequence[ObjectDetection], now: float, config: FusionConfig | None = None
) -> dict[str, FusedObject]:
    """:func:`fuse_detections` for every object id with a usable detection."""
    out = {}
    for oid in sorted({d.object_id for d in detections}):
        try:
            out[oid] = fuse_detections(detections, now, config, oid)
        except NoDetectionError:
            continue
    return out
