"""Box detection from a lidar point cloud (pure: numpy, and numba for the inner loops).

Pipeline: points in the world frame -> drop the floor and everything above a height band ->
drop points inside known robot footprints (self and peers, from their states) -> Euclidean
clustering on a 2-D grid -> for each cluster, fit a box: yaw from an L-shape fit (the variance
criterion over every orientation), the sides at the faces' medians, height from the top
points.

A lidar sees at most two faces of a box. Seen along a diagonal, the two faces (an L) give the
pose and both horizontal sides; seen face-on, one face gives its length and the height but not
the depth: such a detection is reported with low quality and a large position variance, and the
coordinator's fusion of several robots' views decides. Extents and height are corrected for
the lidar's sampling (see :func:`fit_box`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.perception_kernels import (
    grid_components,
    l_shape_variance,
    monotone_chain,
    rectangles_at,
)
from common.description import on_footprints
from common.messages import FACE_VIEW_QUALITY, ObjectDetection

Array = NDArray[np.float64]

LIFTED_BOTTOM_M = 0.05
MAX_DETECTIONS = 4  # box detections reported per sweep, most points first


@dataclass(frozen=True)
class BoxFit:
    position: Array  # (3,) centre [m], world
    yaw: float  # [rad], of the long side, in (-pi/2, pi/2]
    size: Array  # (3,) length >= width, height [m]
    covariance: Array  # (4,) variances of x, y, z, yaw
    quality: float  # 0..1
    n_points: int


@dataclass(frozen=True)
class PerceptionSettings:
    floor_z_m: float = 0.02
    max_z_m: float = 1.0
    # Lidar columns are 1 deg apart: 5 cm between returns at 3 m. Cells of 10 cm keep a face in
    # one cluster out to about 5 m (and a wall in one cluster, too long to be a box).
    cluster_cell_m: float = 0.10
    max_range_m: float = 5.0
    min_points: int = 12
    max_extent_m: float = 1.0
    min_extent_m: float = 0.08
    max_height_m: float = 0.6
    min_height_m: float = 0.08
    footprint_margin_m: float = 0.10
    sphere_margin_m: float = 0.06
    # VLP-16: 16 beams over 30 deg.
    vertical_step_deg: float = 2.0
    # A return this near a mapped wall is the wall [m]: three sigmas of range noise, and the
    # localization's error, from a map cell's centre.
    static_margin_m: float = 0.12


def points_to_world(points_sensor: Array, T_world_sensor: Array) -> Array:
    p = np.asarray(points_sensor, dtype=float)
    return p @ T_world_sensor[:3, :3].T + T_world_sensor[:3, 3]


def remove_footprints(
    points: Array,
    robots_xyyaw: list[tuple[float, float, float]],
    half_lw: tuple[float, float],
    margin: float,
) -> Array:
    """Drop points inside the (inflated) rectangular footprint of each robot."""
    return points[~on_footprints(points, robots_xyyaw, margin, half_lw)]


def remove_spheres(points: Array, centres: Array, radii: Array, margin: float) -> Array:
    """Drop points inside any of the spheres (grown by ``margin``): a peer's arm and body."""
    if len(points) == 0 or len(radii) == 0:
        return points
    # |p - c|^2 = |p|^2 - 2 p.c + |c|^2: one matrix product for all point-sphere pairs.
    c = np.asarray(centres, dtype=float)
    d2 = np.sum(points * points, axis=1)[:, None] - 2.0 * (points @ c.T) + np.sum(c * c, axis=1)
    inside = np.any(d2 <= (np.asarray(radii) + margin) ** 2, axis=1)
    return points[~inside]


def cluster_grid(points_xy: Array, cell: float) -> list[NDArray[np.int64]]:
    """Connected components of occupied grid cells (8-neighbourhood); returns point indices,
    components in the order of their first cell (row-major), points in index order (a flood
    fill over the dense grid of the points' bounding box, compiled:
    :func:`agents.perception_kernels.grid_components`)."""
    if len(points_xy) == 0:
        return []
    order, bounds = grid_components(np.ascontiguousarray(points_xy, dtype=np.float64), float(cell))
    return [order[bounds[i] : bounds[i + 1]] for i in range(len(bounds) - 1)]


def convex_hull(points: Array) -> Array:
    """Andrew's monotone chain; (H, 2) counter-clockwise (compiled:
    :func:`agents.perception_kernels.monotone_chain`)."""
    pts = np.unique(np.asarray(points, dtype=np.float64), axis=0)  # sorted by x, then y
    if len(pts) < 3:
        return pts
    return monotone_chain(np.ascontiguousarray(pts))


def _rectangles_at(points_xy: Array, angles: Array) -> tuple[Array, Array, Array, Array]:
    """Enclosing rectangles at each of ``angles`` (A,): centres (A, 2), extents (A, 2), areas
    (A,) and the mean distance of the points to the nearest side (A,), all angles at once
    (compiled: :func:`agents.perception_kernels.rectangles_at`)."""
    return rectangles_at(
        np.ascontiguousarray(points_xy, dtype=np.float64),
        np.ascontiguousarray(angles, dtype=np.float64),
    )


def _rectangle_at(points_xy: Array, angle: float) -> tuple[Array, Array, float, float]:
    """Enclosing rectangle at ``angle``: (centre, extents, area, mean distance of the points
    to the nearest side)."""
    centre, ext, area, d = _rectangles_at(points_xy, np.array([angle], dtype=float))
    return centre[0], ext[0], float(area[0]), float(d[0])


def min_area_rectangle(points_xy: Array) -> tuple[Array, float, Array]:
    """(centre (2,), yaw of the first side, extents (2,)) of the enclosing rectangle whose
    orientation best fits the points as a box's visible faces (an L, or one face).

    The orientation minimises the L-shape variance criterion
    (:func:`agents.perception_kernels.l_shape_variance`) over a 1 deg grid of [0, 90) deg,
    refined to 0.1 deg. The minimum-area rectangle of the hull, the usual choice, follows the
    hull's extreme points, which range noise of a few centimetres turns by tens of degrees on a
    box seen at 2 m; the variance of the points about their faces does not shift with it."""
    pts = np.ascontiguousarray(points_xy, dtype=np.float64)
    if len(pts) < 3:
        return pts.mean(axis=0), 0.0, np.ptp(pts, axis=0)
    if len(pts) > 2000:
        pts = np.ascontiguousarray(pts[:: len(pts) // 2000 + 1])
    coarse = np.radians(np.arange(0.0, 90.0, 1.0))
    a0 = float(coarse[int(np.argmin(l_shape_variance(pts, coarse)))])
    fine = a0 + np.radians(np.arange(-1.0, 1.01, 0.1))
    a_best = float(fine[int(np.argmin(l_shape_variance(pts, fine)))])
    centre, ext, _, _ = _rectangle_at(pts, a_best)
    return centre, a_best, ext


def _face_gap(
    local: Array, axis: int, side_lo: float, side_hi: float, tol: float
) -> tuple[float, int]:
    """Median spacing along ``axis`` of the points on the sides perpendicular to the other
    axis (a visible face), and how many points lie on them."""
    other = 1 - axis
    on_face = (np.abs(local[:, other] - side_lo) < tol) | (np.abs(local[:, other] - side_hi) < tol)
    # Each lidar column hits a face at several beam heights: one position per column.
    coords = np.unique(np.round(local[on_face, axis], 3))
    if coords.size < 3:
        return 0.0, int(coords.size)
    return float(np.median(np.diff(coords))), int(coords.size)


# Range noise spreads a face's points across it: the enclosing rectangle's side lies at their
# extreme, a couple of sigmas out. A side with a face on it moves to the median of the points
# within this band of it [m] (a VLP-16's 3 cm sigma, three times over).
FACE_BAND_M = 0.09
FACE_MIN_POINTS = 5
FACE_SPAN = 0.6  # of the side's length, for the points near a side to be a face on it


def _faces_at_their_median(
    centre: Array, ext: Array, local: Array, cs: tuple[float, float]
) -> tuple[Array, Array, Array]:
    """The rectangle with each side that carries a visible face moved inward to that face's
    median (exact points change nothing); the points in the new rectangle's frame. A cluster
    whose points all lie within the noise band of one line is a single face seen: no
    thickness across it, as an exact sweep would give."""
    lo, hi = (-ext / 2).copy(), (ext / 2).copy()
    for axis in (0, 1):
        coord = local[:, axis]
        m = float(np.median(coord))
        if float(np.percentile(np.abs(coord - m), 95)) < FACE_BAND_M:
            lo[axis] = hi[axis] = m
            return _recentred(centre, lo, hi, local, cs)
    for axis in (0, 1):
        coord = local[:, axis]
        for side, bound in ((lo, lo[axis]), (hi, hi[axis])):
            m = bound
            for _ in range(3):  # the band re-centred on the face's median
                sel = np.abs(coord - m) < FACE_BAND_M
                # A face spans its side; the end of the face perpendicular to it (all that
                # bounds an unseen side) does not.
                spans = sel.sum() >= FACE_MIN_POINTS and float(
                    np.ptp(local[sel, 1 - axis])
                ) >= FACE_SPAN * float(ext[1 - axis])
                if not spans:
                    break
                m = float(np.median(coord[sel]))
            else:
                if lo[axis] <= m <= hi[axis]:
                    side[axis] = m
    if np.any(hi - lo < 0.01):
        return centre, ext, local
    return _recentred(centre, lo, hi, local, cs)


def _recentred(
    centre: Array, lo: Array, hi: Array, local: Array, cs: tuple[float, float]
) -> tuple[Array, Array, Array]:
    mid = (lo + hi) / 2
    c0, s0 = cs
    new_centre = centre + mid[0] * np.array([c0, s0]) + mid[1] * np.array([-s0, c0])
    return new_centre, hi - lo, local - mid


def _face_along_rays(xy: Array, sensor_xy: Array) -> tuple[Array, float, float, float] | None:
    """A single face's line fitted with its noise where it is: along the rays. Over a face a
    few degrees wide the rays are nearly parallel, so a return's offset across the line of
    sight is its column's (exact) and only its distance along it is noisy; regressing the one
    on the other is unbiased, where an enclosing rectangle or a principal axis of the points
    turns a short face towards the line of sight (3 cm of range noise on an 11 cm face).
    Returns (centre (2,), yaw of the face, its length, sigma of the yaw) or None."""
    rel = xy - sensor_xy
    view = rel.mean(axis=0)
    dist = float(np.linalg.norm(view))
    if dist < 1e-6 or len(xy) < 3:
        return None
    v = view / dist
    w = np.array([-v[1], v[0]])
    a, b = rel @ w, rel @ v
    a0 = float(a.mean())
    sxx = float(np.sum((a - a0) ** 2))
    if sxx < 1e-8:
        return None
    beta = float(np.sum((a - a0) * (b - b.mean())) / sxx)
    alpha = float(b.mean())
    resid = b - (alpha + beta * (a - a0))
    s2 = float(np.sum(resid**2)) / max(len(xy) - 2, 1)
    sigma_beta = math.sqrt(s2 / sxx)
    d = w + beta * v
    norm = float(np.linalg.norm(d))
    d /= norm
    a_mid = 0.5 * (float(a.min()) + float(a.max()))
    centre = sensor_xy + a_mid * w + (alpha + beta * (a_mid - a0)) * v
    length = float(np.ptp(a)) * norm
    return centre, math.atan2(float(d[1]), float(d[0])), length, sigma_beta / (1.0 + beta**2)


# The highest beam's returns lie this much farther than the next beam down's when they are on
# the top face behind the side face, not on the side face [m]: range noise's 3 cm at a few
# points each, twice over.
TOP_FACE_DEPTH_M = 0.06


def _top_face_seen(
    cluster: Array, sensor_xyz: tuple[float, float, float], top: float, step_deg: float
) -> bool:
    """Whether the highest returns are on the box's top face: a lidar above the top looks down
    on it, and its highest beam there lands behind the face the beam below lands on. Then the
    highest return is the top itself; on a side face the top is somewhere up to the next beam
    up, which passed over."""
    if sensor_xyz[2] <= top:
        return False
    rho = np.linalg.norm(cluster[:, :2] - np.asarray(sensor_xyz[:2]), axis=1)
    elev = np.degrees(np.arctan2(cluster[:, 2] - sensor_xyz[2], np.maximum(rho, 1e-6)))
    top_sel = cluster[:, 2] >= top - 0.01
    e_top = float(np.median(elev[top_sel]))
    below = (elev < e_top - 0.5 * step_deg) & (elev > e_top - 1.5 * step_deg)
    if not below.any():
        return False
    return float(np.median(rho[top_sel]) - np.median(rho[below])) > TOP_FACE_DEPTH_M


def _floor_seen_below(
    cluster: Array, sensor_xyz: tuple[float, float, float], step_deg: float
) -> bool:
    """Whether the beam below the lowest one on the cluster would have met its face above the
    floor (``LIFTED_BOTTOM_M``): then it passed under the box, which does not reach the floor."""
    low = cluster[cluster[:, 2] <= float(np.min(cluster[:, 2])) + 0.01]
    rho = float(np.median(np.linalg.norm(low[:, :2] - np.asarray(sensor_xyz[:2]), axis=1)))
    phi = math.atan2(float(np.min(cluster[:, 2])) - sensor_xyz[2], max(rho, 1e-6))
    below = sensor_xyz[2] + rho * math.tan(phi - math.radians(step_deg))
    return below > LIFTED_BOTTOM_M


def fit_box(
    cluster: Array,
    sensor_xyz: tuple[float, float, float] | None = None,
    vertical_step_deg: float = 2.0,
) -> BoxFit:
    """Fit a yaw-only box to a cluster of world points (N, 3) seen by a lidar at ``sensor_xyz``.

    The lidar samples a face at its column spacing, so the far end of a face is missed by half a
    spacing on average: each extent gets half the face's median point spacing back (a whole
    one when only that face is visible). The top is between the highest beam that hit and the
    next beam up, which passed over: the estimate is halfway, ``vertical_step_deg`` being the
    beam spacing."""
    xy = cluster[:, :2]
    centre, yaw, ext = min_area_rectangle(xy)
    c0, s0 = math.cos(yaw), math.sin(yaw)
    local = (xy - centre) @ np.array([[c0, -s0], [s0, c0]])
    centre, ext, local = _faces_at_their_median(centre, ext, local, (c0, s0))
    half = ext / 2
    gaps = []
    for axis in (0, 1):
        gap, n_face = _face_gap(local, axis, -half[1 - axis], half[1 - axis], tol=0.02)
        gaps.append((gap, n_face))
    single = min(ext) < 0.05
    face_sigma_yaw: float | None = None
    if single and sensor_xyz is not None:
        face = _face_along_rays(xy, np.asarray(sensor_xyz[:2], dtype=float))
        if face is not None:
            centre, yaw, length, face_sigma_yaw = face
            c0, s0 = math.cos(yaw), math.sin(yaw)
            local = (xy - centre) @ np.array([[c0, -s0], [s0, c0]])
            ext = np.array([length, 0.0])
    ext = ext.copy()
    axes = (np.array([c0, s0]), np.array([-s0, c0]))
    for axis in (0, 1):
        gap, n_face = gaps[axis]
        if n_face < 3 or (axis == 1 and face_sigma_yaw is not None):
            continue  # a single face has no thickness seen: nothing across it to grow
        grow = gap * (1.0 if single else 0.5)
        ext[axis] += grow
        if sensor_xyz is not None and not single:
            # The corner nearest the sensor is seen; the far end grows, so the centre moves
            # away from the sensor by half the growth.
            toward = float(np.dot(np.asarray(sensor_xyz[:2]) - centre, axes[axis]))
            centre = centre - math.copysign(grow / 2, toward) * axes[axis]
    # Long side first, yaw of the long side wrapped to (-pi/2, pi/2].
    if ext[1] > ext[0]:
        ext = ext[::-1]
        yaw += math.pi / 2
    yaw = (yaw + math.pi / 2) % math.pi - math.pi / 2
    top = float(np.max(cluster[:, 2]))
    if sensor_xyz is not None and not _top_face_seen(cluster, sensor_xyz, top, vertical_step_deg):
        top_pts = cluster[cluster[:, 2] >= top - 0.01]
        rho = float(np.median(np.linalg.norm(top_pts[:, :2] - np.asarray(sensor_xyz[:2]), axis=1)))
        phi = math.atan2(top - sensor_xyz[2], rho)
        next_beam = sensor_xyz[2] + rho * math.tan(phi + math.radians(vertical_step_deg))
        top = 0.5 * (top + next_beam)
    # A lifted box shows its bottom edge above the floor; one on the floor does not (the
    # floor filter cuts its lowest returns). From afar the lowest beam on a box standing on the
    # floor is itself well above it: only when the beam below would have met the box's face
    # above the floor, and passed under it instead, is the box seen to be lifted.
    bottom = float(np.min(cluster[:, 2]))
    if bottom <= LIFTED_BOTTOM_M or (
        sensor_xyz is not None and not _floor_seen_below(cluster, sensor_xyz, vertical_step_deg)
    ):
        bottom = 0.0
    height = max(top - bottom, 0.01)
    length, width = float(ext[0]), float(ext[1])
    max_gap = max((g for g, n in gaps if n >= 3), default=0.05)
    quality = min(1.0, len(cluster) / 40.0) * (FACE_VIEW_QUALITY if single else 1.0)
    sigma_xy = 0.005 + 0.5 * max_gap + (0.2 if single else 0.0)
    sigma_yaw = math.atan2(0.005 + max_gap, max(length, 0.05))
    if face_sigma_yaw is not None:
        sigma_yaw = max(sigma_yaw, face_sigma_yaw)
    return BoxFit(
        position=np.array([centre[0], centre[1], bottom + height / 2]),
        yaw=float(yaw),
        size=np.array([length, width, height]),
        covariance=np.array([sigma_xy**2, sigma_xy**2, (0.01 + 0.5 * max_gap) ** 2, sigma_yaw**2]),
        quality=float(quality),
        n_points=len(cluster),
    )


def detect_boxes(
    points_world: Array,
    exclude_robots: list[tuple[float, float, float]],
    robot_half_lw: tuple[float, float] = (0.345, 0.26),
    settings: PerceptionSettings | None = None,
    sensor_xyz: tuple[float, float, float] | None = None,
    exclude_spheres: tuple[Array, Array] | None = None,
    static_distance: Callable[[Array], Array] | None = None,
) -> list[BoxFit]:
    """Box candidates in a world-frame cloud, most points first. ``exclude_spheres``
    (centres (S, 3), radii (S,)): robots' collision spheres whose points are not boxes;
    ``static_distance``: the distance [m] of site points (N, 2) from what the site map has
    standing (walls, fixed furniture), whose returns within ``static_margin_m`` are not boxes."""
    s = settings or PerceptionSettings()
    p = np.asarray(points_world, dtype=float)
    p = p[(p[:, 2] > s.floor_z_m) & (p[:, 2] < s.max_z_m)]
    if static_distance is not None and len(p):
        p = p[static_distance(p[:, :2]) > s.static_margin_m]
    if sensor_xyz is not None:
        p = p[np.linalg.norm(p[:, :2] - np.asarray(sensor_xyz[:2]), axis=1) <= s.max_range_m]
    p = remove_footprints(p, exclude_robots, robot_half_lw, s.footprint_margin_m)
    if exclude_spheres is not None:
        p = remove_spheres(p, exclude_spheres[0], exclude_spheres[1], s.sphere_margin_m)
    fits = []
    for idx in cluster_grid(p[:, :2], s.cluster_cell_m):
        if len(idx) < s.min_points:
            continue
        cl = p[idx]
        span = np.ptp(cl[:, :2], axis=0)
        if np.max(span) > s.max_extent_m or np.max(span) < s.min_extent_m:
            continue
        top = float(np.max(cl[:, 2]))
        if not s.min_height_m <= top <= s.max_height_m:
            continue
        fits.append(fit_box(cl, sensor_xyz, s.vertical_step_deg))
    fits.sort(key=lambda f: -f.n_points)
    return fits


def sweep_detections(
    robot_id: str,
    stamp: float,
    points_sensor: Array,
    T_world_sensor: Array,
    robot_poses: list[tuple[float, float, float]],
    exclude_spheres: tuple[Array, Array] | None = None,
    pose_covariance: Array | None = None,
    static_distance: Callable[[Array], Array] | None = None,
) -> list[ObjectDetection]:
    """The boxes in one lidar sweep taken at ``stamp`` [s] from the sensor pose
    ``T_world_sensor``, as this robot's ObjectDetections. ``robot_poses``: the bases (x, y, yaw)
    of every robot, this one's included, whose footprints are not boxes; ``exclude_spheres``:
    the collision spheres of the robots' arms; ``pose_covariance`` (3, 3): the uncertainty of
    this robot's own base pose (x, y, yaw), which every detection inherits
    (:func:`with_pose_uncertainty`); ``static_distance``: see :func:`detect_boxes`."""
    if len(points_sensor) == 0:
        return []
    T = T_world_sensor
    fits = detect_boxes(
        points_to_world(points_sensor, T),
        robot_poses,
        sensor_xyz=(float(T[0, 3]), float(T[1, 3]), float(T[2, 3])),
        exclude_spheres=exclude_spheres,
        static_distance=static_distance,
    )
    return [
        ObjectDetection(
            robot_id=robot_id,
            object_id="box",
            position=fit.position,
            yaw=fit.yaw,
            size=fit.size,
            covariance=with_pose_uncertainty(
                fit.covariance, fit.position, robot_poses[0], pose_covariance
            ),
            quality=fit.quality,
            n_points=fit.n_points,
            stamp=stamp,
        )
        for fit in fits[:MAX_DETECTIONS]
    ]


def with_pose_uncertainty(
    covariance: Array,
    position: Array,
    base: tuple[float, float, float],
    pose_covariance: Array | None,
) -> Array:
    """A detection's variances (x, y, z, yaw) with the observing base's pose uncertainty added,
    to first order: a box seen at ``r`` from the base moves by ``r`` times a yaw error across
    the line of sight, and with the base's translation error."""
    if pose_covariance is None:
        return covariance
    P = np.asarray(pose_covariance, dtype=np.float64).reshape(3, 3)
    dx, dy = float(position[0]) - base[0], float(position[1]) - base[1]
    J = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx]])  # d(box xy) / d(base x, y, yaw)
    S = J @ P @ J.T
    out = np.array(covariance, dtype=np.float64)
    out[0] += S[0, 0]
    out[1] += S[1, 1]
    out[3] += P[2, 2]
    return out
