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
  2. Canonicalise: length >= width (swapping l and w turns the yaw by pi/2).
  3. A robust reference: the median position, and the view whose yaw the others fit best, each
     other view read either as it came or turned by 90 degrees with its sides swapped,
     whichever fits the reference's yaw and sides better (``size_sigma_m`` weighs the sides);
     a box's yaw is modulo pi, and the fused yaw modulo pi/2 when the aligned sides agree
     within ``square_tolerance_m``.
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
    #: How well a view measures a horizontal side [m]: weighs sizes against yaw when a view is
    #: read with its axes as they came or turned (see :func:`fuse_detections`).
    size_sigma_m: float = 0.04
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


def _reading_costs(
    yaws: Sequence[float], sizes: Array, yaw_var: Array, j: int, cfg: FusionConfig
) -> tuple[Array, Array]:
    """Each view's cost against view ``j`` as the reference, read as it came (``costs[:, 0]``)
    and turned by 90 degrees with its sides swapped (``costs[:, 1]``): the squared yaw
    difference modulo pi over the views' variances plus the squared differences of the
    horizontal sides over ``size_sigma_m``; and which reading is the cheaper."""
    n = len(yaws)
    costs = np.empty((n, 2))
    for i in range(n):
        for h in (0, 1):
            y = yaws[i] + h * math.pi / 2
            dy = _wrap_to(y, yaws[j], math.pi) - yaws[j]
            side = sizes[i, [1, 0]] if h else sizes[i, :2]
            costs[i, h] = dy**2 / (yaw_var[i] + yaw_var[j] + cfg.reference_sigma[3] ** 2) + float(
                np.sum(np.square(side - sizes[j, :2]))
            ) / (cfg.size_sigma_m**2)
    return costs, np.argmin(costs, axis=1).astype(bool)


def _reference_yaw(
    yaws: Sequence[float], sizes: Array, yaw_var: Array, cfg: FusionConfig
) -> tuple[float, Array]:
    """The reference yaw: the view that the others fit best (each in its cheaper reading, the
    cost capped at the outlier threshold so that an outlier does not choose), and for every
    view whether it is read turned. Ties go to the earlier view."""
    best: tuple[float, int, Array] | None = None
    for j in range(len(yaws)):
        costs, turned = _reading_costs(yaws, sizes, yaw_var, j, cfg)
        total = float(np.sum(np.minimum(np.min(costs, axis=1), cfg.outlier_chi2)))
        if best is None or total < best[0] - 1e-12:
            best = (total, j, turned)
    assert best is not None
    return float(yaws[best[1]]), best[2]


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
    var = np.maximum(np.array([c[2] for c in canon]), cfg.min_variance)
    # Which of a view's two horizontal axes is the box's long one is a hypothesis like any
    # other: each view is read as it came and turned by 90 degrees with its sides swapped, and
    # takes the reading that fits the reference best in yaw and in size together. A box with
    # near-equal sides is then ambiguous modulo 90 degrees by its own measurements, whatever
    # one view's sides came out as; an elongated one is not, its sizes tell.
    ref_yaw, turned = _reference_yaw(raw_yaws, sizes, var[:, 3], cfg)
    for j in np.flatnonzero(turned):
        raw_yaws[j] += math.pi / 2
        sizes[j, [0, 1]] = sizes[j, [1, 0]]
    med_size = np.median(sizes, axis=0)
    period = math.pi / 2 if abs(med_size[0] - med_size[1]) < cfg.square_tolerance_m else math.pi
    pos = np.array([d.position for d in usable], dtype=float)
    ref_pos = np.median(pos, axis=0)
    ref_var = np.square(np.asarray(cfg.reference_sigma, dtype=float))

    yaws = np.array([_wrap_to(y, ref_yaw, period) for y in raw_yaws])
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
