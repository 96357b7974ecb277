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
     to the reference first. Sizes are averaged weighted by quality x points; with ``viewing``
     (where each robot looked from, and what the site map hides), per side: a view measures a
     side when it sees a face along it with both of that face's corners in sight, to within
     its column spacing on the face (range x column angle / cos of the face's obliquity), and
     those measurements are averaged by that precision; a view that saw the side only in part
     (a corner behind an obstacle or round the box) bounds it from below.

With ``viewing``, views that each saw one face only (no robot sees more) are composed: each
face's plane, on the side of the box its robot looked from, and its centre and length along it
are one box's sides, solved by least squares when the faces seen fix all four of its centre and
extents (two faces from different sides; :func:`_box_from_faces`).

Quality = inlier fraction x (1 - prod(1 - q_i)) x 1 / (1 + sigma_xy / ``sigma_xy_ref_m``), in
[0, 1]: the chance that at least one inlier is right, discounted for disagreement and for
positional uncertainty.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from common.errors import ComanipError, InvalidInputError
from common.messages import FACE_VIEW_QUALITY, ObjectDetection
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
    #: A lidar's column spacing [rad] (1 degree): what a face's sampling is at its range.
    lidar_column_rad: float = math.radians(1.0)
    #: What a side's measurement is good to beyond its sampling (range noise, the fit) [m].
    side_noise_m: float = 0.01
    #: How well a face view places its face's plane [m] (its centre and length along it are
    #: as good as its sampling, see ``lidar_column_rad``).
    face_plane_sigma_m: float = 0.02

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


@dataclass(frozen=True)
class Viewing:
    """Where each robot's lidar looked from (robot id -> site (x, y) [m]) and, on a site with a
    map, whether the line from a lidar to a site point is clear of the static obstacles."""

    points: Mapping[str, Array] = field(default_factory=dict)
    line_of_sight: Callable[[Array, Array], bool] | None = None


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
    viewing: Viewing | None = None,
) -> FusedObject:
    """Fuse the detections of one object (``object_id``, default: that of the first one), seen
    from ``viewing`` when known."""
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
    if max(widths) < cfg.face_view_max_m and viewing is not None:
        composed = _box_from_faces(usable, viewing, cfg, oid, tuple(rejected))
        if composed is not None:
            return composed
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
    if viewing is not None:
        seen_from = [
            viewing.points.get(d.robot_id) for d, ok in zip(usable, inlier, strict=True) if ok
        ]
        size[:2] = _sides_as_seen(
            sizes[inlier, :2], size_w, seen_from, fused[:2], float(fused[3]), size[:2], viewing, cfg
        )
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


def _sides_as_seen(
    sides: Array,
    weights: Array,
    seen_from: Sequence[Array | None],
    centre: Array,
    yaw: float,
    first: Array,
    viewing: Viewing,
    cfg: FusionConfig,
) -> Array:
    """The box's two horizontal sides (2,) from the views' ``sides`` (n, 2), in the frame of the
    box at ``centre`` with ``yaw`` (its sides about ``first``): per side, the views that saw a
    face along it whole, weighted by how finely they sampled it, or else the longest of those
    that saw it in part (none can have seen more of it than there is). A view without a
    viewpoint counts as whole, at its weight among such views."""
    u = np.array([math.cos(yaw), math.sin(yaw)])
    axes = (u, np.array([-u[1], u[0]]))
    half = np.asarray(first, float) / 2
    out = np.asarray(first, float).copy()
    for k in (0, 1):
        along, across = axes[k], axes[1 - k]
        vals, ws, bounds = [], [], []
        for i, at in enumerate(seen_from):
            if at is None:
                vals.append(sides[i, k])
                ws.append(weights[i] / max(float(np.max(weights)), 1e-12) / cfg.size_sigma_m**2)
                continue
            rel = np.asarray(at, float)[:2] - centre
            off = float(rel @ across)
            if abs(off) <= half[1 - k]:
                bounds.append(sides[i, k])  # level with the faces along it: seen end-on
                continue
            face = centre + math.copysign(half[1 - k], off) * across
            corners = (face + half[k] * along, face - half[k] * along)
            to_face = np.asarray(at, float)[:2] - face
            rng = float(np.linalg.norm(to_face))
            cos_view = abs(float(to_face @ across)) / max(rng, 1e-9)
            hidden = viewing.line_of_sight is not None and not all(
                viewing.line_of_sight(np.asarray(at, float)[:2], c) for c in corners
            )
            if hidden:
                bounds.append(sides[i, k])
                continue
            sigma = 0.5 * rng * cfg.lidar_column_rad / max(cos_view, 0.05) + cfg.side_noise_m
            vals.append(sides[i, k])
            ws.append(1.0 / sigma**2)
        if vals:
            out[k] = float(np.dot(ws, vals) / np.sum(ws))
        if bounds:
            out[k] = max(out[k], float(np.max(bounds))) if vals else float(np.max(bounds))
    return out


def _box_from_faces(
    faces: Sequence[ObjectDetection],
    viewing: Viewing,
    cfg: FusionConfig,
    oid: str,
    rejected: tuple[tuple[str, str], ...],
) -> FusedObject | None:
    """One box from views that each saw a single face (``faces``, each a face's centre, its
    direction as yaw and its length), or None when those faces do not fix it.

    Each face lies on the side of the box its robot looked from: its plane is the box's side
    there (``face_plane_sigma_m``), its centre and length along it the side's, to within its
    sampling (range x column angle / cos of its obliquity, and ``side_noise_m``); a face with
    an end out of its robot's sight (behind an obstacle) places its plane only. With the box's
    axes from the faces' directions (modulo 90 degrees), the centre (cu, cv) and half extents
    (hu, hv) are the weighted least-squares solution; it must be determined (faces seen from
    two different sides) and its extents those of a box."""
    views = [
        (d, np.asarray(viewing.points[d.robot_id], float)[:2])
        for d in faces
        if viewing.points.get(d.robot_id) is not None
    ]
    if len({d.robot_id for d, _ in views}) < 2:
        return None
    # The axes: the faces' directions averaged modulo 90 degrees.
    yaws = np.array([float(d.yaw) for d, _ in views])
    theta = math.atan2(float(np.mean(np.sin(4 * yaws))), float(np.mean(np.cos(4 * yaws)))) / 4
    u = np.array([math.cos(theta), math.sin(theta)])
    v = np.array([-u[1], u[0]])
    rows: list[list[float]] = []
    rhs: list[float] = []
    sig_along: list[float] = []
    normals, ends = [], []
    for d, at in views:
        p = np.asarray(d.position, float)[:2]
        face_dir = np.array([math.cos(float(d.yaw)), math.sin(float(d.yaw))])
        n = np.array([-face_dir[1], face_dir[0]])
        if float((at - p) @ n) < 0:
            n = -n  # the face's outward normal points at the robot that saw it
        normals.append(n)
        on_u = abs(float(n @ u)) >= abs(float(n @ v))
        sign = math.copysign(1.0, float(n @ (u if on_u else v)))
        length = float(max(d.size[0], d.size[1]))
        ends.append((p + 0.5 * length * face_dir, p - 0.5 * length * face_dir))
        rng = float(np.linalg.norm(at - p))
        cos_view = abs(float((at - p) @ n)) / max(rng, 1e-9)
        sig_along.append(0.5 * rng * cfg.lidar_column_rad / max(cos_view, 0.05) + cfg.side_noise_m)
        pu, pv = float(p @ u), float(p @ v)
        # Unknowns (cu, cv, hu, hv).
        if on_u:
            rows += [[1, 0, sign, 0], [0, 1, 0, 0], [0, 0, 0, 2]]
            rhs += [pu, pv, length]
        else:
            rows += [[0, 1, 0, sign], [1, 0, 0, 0], [0, 0, 2, 0]]
            rhs += [pv, pu, length]
    # Faces from two different sides: one face seen from two robots fixes nothing behind it.
    if max(float(np.arccos(np.clip(a @ b, -1, 1))) for a in normals for b in normals) < math.pi / 4:
        return None
    A, b = np.array(rows, float), np.array(rhs, float)

    def solve(cut: Sequence[bool]) -> tuple[Array, Array] | None:
        w = []
        for sa, c in zip(sig_along, cut, strict=True):
            along = 1.0 if c else sa  # an end out of sight: the face's extent tells nothing
            w += [cfg.face_plane_sigma_m**-2, along**-2, along**-2]
        W = np.array(w)
        N = A.T @ (W[:, None] * A)
        if np.linalg.matrix_rank(N, tol=1e-6 * float(np.max(np.abs(N)))) < 4:
            return None
        return np.linalg.solve(N, A.T @ (W * b)), W

    cut = [False] * len(views)
    if viewing.line_of_sight is not None:
        cut = [
            not all(viewing.line_of_sight(at, e) for e in face_ends)
            for (_, at), face_ends in zip(views, ends, strict=True)
        ]
    solved = solve(cut)
    if solved is None:
        return None
    x, W = solved
    N = A.T @ (W[:, None] * A)
    cov = np.linalg.inv(N)
    cu, cv, hu, hv = (float(t) for t in x)
    if min(hu, hv) <= 0.0:
        # Opposite faces crossed over: not one object. Close together they are a thin part's
        # two sides (a side can only be short when opposite faces fix it: an extent along a
        # face is that face's length).
        return None
    resid = (A @ x - b) * np.sqrt(W)
    if float(np.mean(resid**2)) > cfg.outlier_chi2 / 4:
        return None  # the faces do not make one box
    size = np.array([2 * hu, 2 * hv, float(np.mean([d.size[2] for d, _ in views]))])
    yaw = theta
    if size[1] > size[0]:
        size[[0, 1]] = size[[1, 0]]
        yaw += math.pi / 2
    period = math.pi / 2 if abs(size[0] - size[1]) < cfg.square_tolerance_m else math.pi
    centre = cu * u + cv * v
    # The centre's variance in site axes: (cu, cv) rotated back.
    R = np.column_stack([u, v])
    cxy = R @ cov[:2, :2] @ R.T
    z = float(np.mean([d.position[2] for d, _ in views]))
    yaw_var = cfg.face_plane_sigma_m**2 / max(float(min(size[:2])), 0.05) ** 2
    # Together the faces place the box as a view of more than a face would: each counts at
    # the quality it would have had, its single face's factor taken off.
    qualities = np.minimum(1.0, np.array([d.quality for d, _ in views]) / FACE_VIEW_QUALITY)
    sigma_xy = math.sqrt(float(cxy[0, 0] + cxy[1, 1]))
    quality = (1.0 - float(np.prod(1.0 - qualities))) / (1.0 + sigma_xy / cfg.sigma_xy_ref_m)
    return FusedObject(
        object_id=oid,
        position=np.array([centre[0], centre[1], z]),
        yaw=_wrap_to(yaw, 0.0, period),
        size=size,
        covariance=np.array([cxy[0, 0], cxy[1, 1], 0.01**2, yaw_var]),
        quality=min(1.0, max(0.0, quality)),
        yaw_period_rad=period,
        robot_ids=tuple(d.robot_id for d, _ in views),
        rejected=rejected,
        stamp=max(d.stamp for d, _ in views),
        consistent=True,
    )
