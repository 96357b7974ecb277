"""A VLP-16-like spinning lidar, cast ray by ray against the world's geoms.

The ray pattern is fixed in the sensor frame: ``beams`` elevations evenly over the vertical field
of view, ``columns`` azimuths over 360 degrees. A scan returns the hit points in the sensor
frame [m] as float32 ``(N, 3)``. Returns from the robot's own body are removed (the self-filter a
real driver applies), though its body still occludes what lies behind it; rays that find nothing
within range give no point. The result is that of ``mj_ray`` cast along every ray against the
whole model (``tests/integration/test_sim_lidar.py`` checks it against that reference).

Speed (a scan is 5760 rays, four lidars at 10 Hz; ``mj_multiRay`` costs about 4 us per ray in
the thesis world, more than the physics):

* The floor and the arena walls (geom group :data:`STATIC_GROUP`), which are planes, are
  intersected analytically for every ray.
* Every other geom is intersected only with the rays inside the angular window of its bounding
  box as seen from the sensor (:func:`_window`), with MuJoCo's own ray-primitive formulas
  compiled here (:func:`_ray_geom`); a geom beyond the range is skipped. Geoms of other types
  (meshes, height fields) are cast with ``mj_multiRay`` over the rays of their windows.
* The parts of the robot that are rigid with the sensor (chassis, wheels, stand-off, arm base)
  occlude the same rays at the same distances in every pose, so those distances are found once
  (:meth:`Lidar.self_occlusion`) and the windows of other geoms skip the rays they occlude
  unless the geom can come nearer than they do.
"""

from __future__ import annotations

import math

import mujoco
import numba
import numpy as np
from numpy.typing import NDArray

from sim.world_config import LidarConfig

# Geom group of the floor and the arena walls: planes, intersected analytically.
STATIC_GROUP = 3
# mjtGeom types that _ray_geom intersects: plane, sphere, capsule, ellipsoid, cylinder, box.
COMPILED_TYPES = (0, 2, 3, 4, 5, 6)
_MINVAL = 1e-15  # mjMINVAL
# A geom whose bounding sphere covers at most this many rays is cast over the sphere's window.
_SMALL_WINDOW = 24


def ray_grid(config: LidarConfig) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Elevations and azimuths [rad] of the ray grid."""
    lo, hi = np.deg2rad(config.vertical_fov_deg)
    one = np.array([(lo + hi) / 2])
    elevation = np.linspace(lo, hi, config.beams) if config.beams > 1 else one
    azimuth = np.linspace(0.0, 2 * np.pi, config.columns, endpoint=False)
    return elevation, azimuth


def ray_tables(config: LidarConfig) -> NDArray[np.float64]:
    """``(4, max(beams, columns))``: cos and sin of the elevations, cos and sin of the azimuths
    (each row padded with zeros); ray ``(b, c)`` points along
    ``(cos_el[b] cos_az[c], cos_el[b] sin_az[c], sin_el[b])``."""
    elevation, azimuth = ray_grid(config)
    out = np.zeros((4, max(elevation.size, azimuth.size)))
    for row, values in enumerate(
        (np.cos(elevation), np.sin(elevation), np.cos(azimuth), np.sin(azimuth))
    ):
        out[row, : values.size] = values
    return out


def ray_directions(config: LidarConfig) -> NDArray[np.float64]:
    """Unit ray directions in the sensor frame, ``(beams * columns, 3)``, beam-major."""
    nb, nc = config.beams, config.columns
    ce, se, ca, sa = ray_tables(config)
    dirs = np.stack(
        [
            ce[:nb, None] * ca[:nc],
            ce[:nb, None] * sa[:nc],
            np.broadcast_to(se[:nb, None], (nb, nc)),
        ],
        axis=-1,
    )
    return dirs.reshape(-1, 3)


class StaticPlanes:
    """The floor (z = 0) and the inner faces of rectangular arena walls of a given height."""

    def __init__(self, half_x: float | None, half_y: float | None, wall_height_m: float) -> None:
        self.half_x, self.half_y, self.height = half_x, half_y, wall_height_m

    def intersect(
        self, origin: NDArray[np.float64], vec: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Distance along each world-frame unit ray to the nearest static plane (inf: none)."""
        walls = self.half_x is not None and self.half_y is not None
        out = np.empty(vec.shape[0])
        _static_distances(
            np.ascontiguousarray(origin, dtype=np.float64),
            np.ascontiguousarray(vec, dtype=np.float64),
            walls,
            float(self.half_x or 0.0),
            float(self.half_y or 0.0),
            float(self.height),
            out,
        )
        return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _static_distances(
    origin: NDArray[np.float64],
    vec: NDArray[np.float64],
    walls: bool,
    half_x: float,
    half_y: float,
    height: float,
    out: NDArray[np.float64],
) -> None:
    """:meth:`StaticPlanes.intersect`, ray by ray."""
    inside = abs(origin[0]) < half_x and abs(origin[1]) < half_y
    for i in range(vec.shape[0]):
        out[i] = _static_distance(
            origin, vec[i, 0], vec[i, 1], vec[i, 2], walls, half_x, half_y, height, inside
        )


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _static_distance(
    origin: NDArray[np.float64],
    vx: float,
    vy: float,
    vz: float,
    walls: bool,
    half_x: float,
    half_y: float,
    height: float,
    inside: bool,
) -> float:
    """Distance along the world-frame unit ray ``v`` from ``origin`` to the floor or the inner
    face of a wall (inf: none). ``inside``: the origin is inside the walls, so a ray can only meet
    the wall it heads for on each axis."""
    t = -origin[2] / vz if vz < -1e-12 else np.inf
    if not walls:
        return t
    for axis in range(2):
        d = vx if axis == 0 else vy
        half = half_x if axis == 0 else half_y
        if d == 0.0:
            continue
        for sign in (1.0, -1.0):
            if inside and (sign > 0) != (d > 0):
                continue
            tw = (sign * half - origin[axis]) / d
            if tw > 0 and origin[2] + tw * vz <= height and tw < t:
                t = tw
    return t


# --- MuJoCo's ray-primitive intersections (engine_ray.c): the ray p + x v, x >= 0, in scalars;
# -1: no hit. The same formulas in the same order, so the same distances.
@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _ray_quad(a: float, b: float, c: float) -> tuple[float, float, float]:
    """The smaller non-negative root of a x^2 + 2 b x + c = 0 (-1: none), and both roots (-1
    and -1 when there are none)."""
    det = b * b - a * c
    if det < _MINVAL:
        return -1.0, -1.0, -1.0
    det = math.sqrt(det)
    x0 = (-b - det) / a
    x1 = (-b + det) / a
    return (x0 if x0 >= 0 else x1 if x1 >= 0 else -1.0), x0, x1


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _ray_sphere(
    pos: NDArray[np.float64],
    r2: float,
    p: tuple[float, float, float],
    v: tuple[float, float, float],
) -> float:
    d0, d1, d2 = p[0] - pos[0], p[1] - pos[1], p[2] - pos[2]
    a = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    b = v[0] * d0 + v[1] * d1 + v[2] * d2
    c = d0 * d0 + d1 * d1 + d2 * d2 - r2
    return _ray_quad(a, b, c)[0]


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _to_local(
    pos: NDArray[np.float64],
    mat: NDArray[np.float64],
    p: tuple[float, float, float],
    v: tuple[float, float, float],
) -> tuple[float, float, float, float, float, float]:
    """The ray in the geom's frame: ``mat' (p - pos)`` and ``mat' v``."""
    d0, d1, d2 = p[0] - pos[0], p[1] - pos[1], p[2] - pos[2]
    return (
        mat[0] * d0 + mat[3] * d1 + mat[6] * d2,
        mat[1] * d0 + mat[4] * d1 + mat[7] * d2,
        mat[2] * d0 + mat[5] * d1 + mat[8] * d2,
        mat[0] * v[0] + mat[3] * v[1] + mat[6] * v[2],
        mat[1] * v[0] + mat[4] * v[1] + mat[7] * v[2],
        mat[2] * v[0] + mat[5] * v[1] + mat[8] * v[2],
    )


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _box_faces(
    x: float,
    lp: float,
    lv: float,
    s: float,
    pa: float,
    va: float,
    sa: float,
    pb: float,
    vb: float,
    sb: float,
) -> float:
    """``x`` updated with the box's two faces normal to one axis (``lp``, ``lv``, half size
    ``s``; the other two axes ``a`` and ``b``)."""
    if abs(lv) > _MINVAL:
        for side in (-1.0, 1.0):
            sol = (side * s - lp) / lv
            inside = sol >= 0 and abs(pa + sol * va) <= sa and abs(pb + sol * vb) <= sb
            if inside and (x < 0 or sol < x):
                x = sol
    return x


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ray_geom(
    kind: int,
    pos: NDArray[np.float64],
    mat: NDArray[np.float64],
    size: NDArray[np.float64],
    p: tuple[float, float, float],
    v: tuple[float, float, float],
) -> float:
    """``mju_rayGeom``: distance along ``v`` from ``p`` to a primitive geom of mjtGeom type
    ``kind`` at ``pos`` with rotation ``mat`` (row-major, 9) and ``size``; -1 for none."""
    if kind == 2:  # sphere
        return _ray_sphere(pos, size[0] * size[0], p, v)
    if kind == 6:  # box
        if _ray_sphere(pos, size[0] ** 2 + size[1] ** 2 + size[2] ** 2, p, v) < 0:
            return -1.0
        l0, l1, l2, v0, v1, v2 = _to_local(pos, mat, p, v)
        x = _box_faces(-1.0, l0, v0, size[0], l1, v1, size[1], l2, v2, size[2])
        x = _box_faces(x, l1, v1, size[1], l0, v0, size[0], l2, v2, size[2])
        return _box_faces(x, l2, v2, size[2], l0, v0, size[0], l1, v1, size[1])
    if kind == 5 or kind == 3:  # cylinder, capsule: flat ends (cylinder), round side, caps
        r2 = size[0] ** 2 + size[1] ** 2 if kind == 5 else (size[0] + size[1]) ** 2
        if _ray_sphere(pos, r2, p, v) < 0:
            return -1.0
        l0, l1, l2, v0, v1, v2 = _to_local(pos, mat, p, v)
        x = -1.0
        if kind == 5 and abs(v2) > _MINVAL:
            for side in (-1.0, 1.0):
                sol = (side * size[1] - l2) / v2
                if sol >= 0:
                    p0 = l0 + sol * v0
                    p1 = l1 + sol * v1
                    if p0 * p0 + p1 * p1 <= size[0] * size[0] and (x < 0 or sol < x):
                        x = sol
        a = v0 * v0 + v1 * v1
        b = v0 * l0 + v1 * l1
        c = l0 * l0 + l1 * l1 - size[0] * size[0]
        sol = _ray_quad(a, b, c)[0]
        if sol >= 0 and abs(l2 + sol * v2) <= size[1] and (x < 0 or sol < x):
            x = sol
        if kind == 3:
            a = v0 * v0 + v1 * v1 + v2 * v2
            for side in (1.0, -1.0):  # top cap, bottom cap
                dz = l2 - side * size[1]
                b = v0 * l0 + v1 * l1 + v2 * dz
                c = l0 * l0 + l1 * l1 + dz * dz - size[0] * size[0]
                _, x0, x1 = _ray_quad(a, b, c)
                for xx in (x0, x1):
                    if xx >= 0 and side * (l2 + xx * v2) >= size[1] and (x < 0 or xx < x):
                        x = xx
        return x
    if kind == 4:  # ellipsoid
        l0, l1, l2, v0, v1, v2 = _to_local(pos, mat, p, v)
        s0, s1, s2 = 1 / (size[0] * size[0]), 1 / (size[1] * size[1]), 1 / (size[2] * size[2])
        a = s0 * v0 * v0 + s1 * v1 * v1 + s2 * v2 * v2
        b = s0 * v0 * l0 + s1 * v1 * l1 + s2 * v2 * l2
        c = s0 * l0 * l0 + s1 * l1 * l1 + s2 * l2 * l2 - 1
        return _ray_quad(a, b, c)[0]
    if kind == 0:  # plane: its front face, within the rendered rectangle
        l0, l1, l2, v0, v1, v2 = _to_local(pos, mat, p, v)
        if v2 > -_MINVAL:
            return -1.0
        x = -l2 / v2
        if x < 0:
            return -1.0
        p0 = l0 + x * v0
        p1 = l1 + x * v1
        if (size[0] <= 0 or abs(p0) <= size[0]) and (size[1] <= 0 or abs(p1) <= size[1]):
            return x
    return -1.0


# --- which rays can meet which geom ----------------------------------------------------------
@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _pseudo_angle(y: float, x: float) -> float:
    """A stand-in for ``atan2(y, x)`` in (-2, 2], increasing with it (0 at the origin)."""
    n = abs(x) + abs(y)
    if n == 0:
        return 0.0
    q = y / n
    if x >= 0:
        return q
    return 2 - q if y >= 0 else -2 - q


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _elevation_margin(elevation: NDArray[np.float64]) -> float:
    """One beam spacing [rad] (0.05 for a single beam): a box's edge can rise above its corners."""
    margin = 0.05 if elevation.shape[0] == 1 else 0.0
    for i in range(elevation.shape[0] - 1):
        margin = max(margin, elevation[i + 1] - elevation[i])
    return margin


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _window(
    xpos: NDArray[np.float64],
    xmat: NDArray[np.float64],
    aabb: NDArray[np.float64],
    rbound: float,
    origin: NDArray[np.float64],
    R: NDArray[np.float64],
    elevation: NDArray[np.float64],
    n_cols: int,
    max_range: float,
    margin_el: float,
) -> tuple[int, int, int, int]:
    """The rays that can meet a geom (at ``xpos``/``xmat``, bounding box ``aabb`` in its frame,
    bounding sphere ``rbound``): beams ``[b_lo, b_hi)`` (empty when the geom is out of view or
    beyond ``max_range``) and columns ``[c_lo, c_hi)``, taken modulo ``n_cols``, seen from the
    sensor at ``origin`` with rotation ``R``. The window is the angular range of the bounding
    sphere, which is exact and cheap and does for a small geom; else its intersection with that
    of the box's corners, a beam spacing taller."""
    c0, c1, c2 = xpos[0] - origin[0], xpos[1] - origin[1], xpos[2] - origin[2]
    cx = c0 * R[0, 0] + c1 * R[1, 0] + c2 * R[2, 0]
    cy = c0 * R[0, 1] + c1 * R[1, 1] + c2 * R[2, 1]
    cz = c0 * R[0, 2] + c1 * R[1, 2] + c2 * R[2, 2]
    az_c = math.atan2(cy, cx)
    hc = math.sqrt(cx * cx + cy * cy)
    col_step = 2 * np.pi / n_cols
    # The sphere's: its azimuths are those of its horizontal disc, its elevations within its
    # cone's half angle of the centre's (for a sensor outside the disc's vertical cylinder).
    half_az = np.pi
    sb_lo, sb_hi = 0, elevation.shape[0]
    if 0 < rbound < hc:
        dist_c = math.sqrt(hc * hc + cz * cz)
        if dist_c - rbound > max_range:
            return 0, 0, 0, 0
        half_az = math.asin(rbound / hc) + 1e-9
        el_c = math.atan2(cz, hc)
        half_el = math.asin(rbound / dist_c) + 1e-9
        sb_lo = int(np.searchsorted(elevation, el_c - half_el, side="left"))
        sb_hi = int(np.searchsorted(elevation, el_c + half_el, side="right"))
        c_lo = int(np.ceil((az_c - half_az) / col_step))
        c_hi = int(np.floor((az_c + half_az) / col_step)) + 1
        if (sb_hi - sb_lo) * (c_hi - c_lo) <= _SMALL_WINDOW:
            return sb_lo, sb_hi, c_lo, c_hi
    ux, uy = (cx / hc, cy / hc) if hc > 0 else (1.0, 0.0)
    # The corners' extreme azimuths (about the centre's, in (-pi, pi]) and elevations, found with
    # monotone stand-ins for the angles; atan2 only for the four extremes.
    p_lo, p_hi, s_lo, s_hi = np.inf, -np.inf, np.inf, -np.inf
    a_lo = a_hi = (1.0, 0.0)
    e_lo_c = e_hi_c = (0.0, 1.0)
    nearest2 = np.inf
    for k in range(8):
        lx = aabb[0] + (aabb[3] if k & 4 else -aabb[3])
        ly = aabb[1] + (aabb[4] if k & 2 else -aabb[4])
        lz = aabb[2] + (aabb[5] if k & 1 else -aabb[5])
        w0 = xpos[0] + xmat[0] * lx + xmat[1] * ly + xmat[2] * lz - origin[0]
        w1 = xpos[1] + xmat[3] * lx + xmat[4] * ly + xmat[5] * lz - origin[1]
        w2 = xpos[2] + xmat[6] * lx + xmat[7] * ly + xmat[8] * lz - origin[2]
        rx = w0 * R[0, 0] + w1 * R[1, 0] + w2 * R[2, 0]
        ry = w0 * R[0, 1] + w1 * R[1, 1] + w2 * R[2, 1]
        rz = w0 * R[0, 2] + w1 * R[1, 2] + w2 * R[2, 2]
        u = rx * ux + ry * uy
        v = ry * ux - rx * uy + 0.0  # no -0.0: atan2 and the stand-in agree on the sign
        p = _pseudo_angle(v, u)
        if p < p_lo:
            p_lo, a_lo = p, (v, u)
        if p > p_hi:
            p_hi, a_hi = p, (v, u)
        h2 = rx * rx + ry * ry
        horiz = math.sqrt(h2)
        sl = rz / horiz if horiz > 0 else (np.inf if rz > 0 else -np.inf if rz < 0 else 0.0)
        if sl < s_lo:
            s_lo, e_lo_c = sl, (rz, horiz)
        if sl > s_hi:
            s_hi, e_hi_c = sl, (rz, horiz)
        nearest2 = min(nearest2, h2 + rz * rz)
    nearest = math.sqrt(nearest2)
    d_lo, d_hi = math.atan2(a_lo[0], a_lo[1]), math.atan2(a_hi[0], a_hi[1])
    e_lo, e_hi = math.atan2(e_lo_c[0], e_lo_c[1]), math.atan2(e_hi_c[0], e_hi_c[1])
    if nearest > max_range:
        return 0, 0, 0, 0
    # The azimuth range of a box is that of its corners (the sensor is outside it, else the
    # box is "wide" below): only the columns inside it, and inside the sphere's.
    az_lo = az_c + max(d_lo - 1e-9, -half_az)
    az_hi = az_c + min(d_hi + 1e-9, half_az)
    el_lo = e_lo - margin_el
    el_hi = e_hi + margin_el
    if d_hi - d_lo > 0.75 * np.pi:
        # A box round the sensor's vertical: every azimuth, every elevation on its side.
        az_lo, az_hi = az_c - half_az, az_c + half_az
        if el_lo <= 0:
            el_lo = -np.pi / 2
        if el_hi >= 0:
            el_hi = np.pi / 2
    b_lo = max(int(np.searchsorted(elevation, el_lo, side="left")), sb_lo)
    b_hi = min(int(np.searchsorted(elevation, el_hi, side="right")), sb_hi)
    c_lo = int(np.ceil(az_lo / col_step))
    c_hi = int(np.floor(az_hi / col_step)) + 1  # exclusive
    if c_hi - c_lo >= n_cols:
        c_lo, c_hi = 0, n_cols
    return b_lo, b_hi, c_lo, c_hi


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _paint_windows(
    geoms: NDArray[np.int64],
    geom_xpos: NDArray[np.float64],
    geom_xmat: NDArray[np.float64],
    geom_aabb: NDArray[np.float64],
    geom_rbound: NDArray[np.float64],
    origin: NDArray[np.float64],
    R: NDArray[np.float64],
    elevation: NDArray[np.float64],
    n_cols: int,
    max_range: float,
    mask: NDArray[np.bool_],
) -> None:
    """Mark in ``mask`` (beams * columns,) the rays inside the window of each of ``geoms``."""
    margin_el = _elevation_margin(elevation)
    for g in geoms:
        b_lo, b_hi, c_lo, c_hi = _window(
            geom_xpos[g],
            geom_xmat[g],
            geom_aabb[g],
            geom_rbound[g],
            origin,
            R,
            elevation,
            n_cols,
            max_range,
            margin_el,
        )
        for b in range(b_lo, b_hi):
            for c in range(c_lo, c_hi):
                mask[b * n_cols + c % n_cols] = True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cast_geoms(
    geoms: NDArray[np.int64],
    geom_type: NDArray[np.int32],
    geom_size: NDArray[np.float64],
    geom_aabb: NDArray[np.float64],
    geom_rbound: NDArray[np.float64],
    geom_xpos: NDArray[np.float64],
    geom_xmat: NDArray[np.float64],
    own_geoms: NDArray[np.bool_],
    origin: NDArray[np.float64],
    R: NDArray[np.float64],
    dirs: NDArray[np.float64],
    elevation: NDArray[np.float64],
    max_range: float,
    self_reach: float,
    occluded: NDArray[np.bool_],
    dist: NDArray[np.float64],
    own: NDArray[np.bool_],
) -> None:
    """The nearest hit on ``geoms`` (primitives, in increasing index order as ``mj_ray`` takes
    them) along each ray ``dirs`` (sensor frame, beam-major): ``dist`` [m] (inf: none) and
    ``own`` (the geom is in ``own_geoms``). A geom is intersected with the rays of its window
    only, and one that cannot come nearer than ``self_reach`` skips the ``occluded`` rays."""
    dist[:] = np.inf
    own[:] = False
    n_cols = dirs.shape[0] // elevation.shape[0]
    margin_el = _elevation_margin(elevation)
    p = (origin[0], origin[1], origin[2])
    for g in geoms:
        pos, mat, size, kind = geom_xpos[g], geom_xmat[g], geom_size[g], geom_type[g]
        b_lo, b_hi, c_lo, c_hi = _window(
            pos,
            mat,
            geom_aabb[g],
            geom_rbound[g],
            origin,
            R,
            elevation,
            n_cols,
            max_range,
            margin_el,
        )
        if b_hi <= b_lo:
            continue
        c0, c1, c2 = pos[0] - origin[0], pos[1] - origin[1], pos[2] - origin[2]
        front = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2) - geom_rbound[g] < self_reach
        for b in range(b_lo, b_hi):
            for c in range(c_lo, c_hi):
                i = b * n_cols + c % n_cols
                if occluded[i] and not front:
                    continue
                t = _ray_geom(kind, pos, mat, size, p, _rotate(R, dirs, i))
                if t >= 0 and t < dist[i]:
                    dist[i] = t
                    own[i] = own_geoms[g]


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _rotate(
    R: NDArray[np.float64], dirs: NDArray[np.float64], i: int
) -> tuple[float, float, float]:
    """Ray ``i`` of ``dirs`` in the world frame: ``R dirs[i]``."""
    d0, d1, d2 = dirs[i, 0], dirs[i, 1], dirs[i, 2]
    return (
        R[0, 0] * d0 + R[0, 1] * d1 + R[0, 2] * d2,
        R[1, 0] * d0 + R[1, 1] * d1 + R[1, 2] * d2,
        R[2, 0] * d0 + R[2, 1] * d1 + R[2, 2] * d2,
    )


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _resolve_rays(
    tables: NDArray[np.float64],
    n_beams: int,
    n_cols: int,
    R: NDArray[np.float64],
    origin: NDArray[np.float64],
    walls: bool,
    half_x: float,
    half_y: float,
    height: float,
    self_dist: NDArray[np.float64],
    dyn: NDArray[np.float64],
    dyn_own: NDArray[np.bool_],
    min_range: float,
    max_range: float,
    dist: NDArray[np.float64],
    ok: NDArray[np.bool_],
) -> int:
    """The nearest of the static planes, the robot's own rigid body (``self_dist``) and the cast
    geoms' hits (``dyn``, ``dyn_own``) along each ray (``tables``: :func:`ray_tables`; ``R``: the
    sensor's rotation, row-major 9), into ``dist``; a cast geom level with the own body wins the
    tie, as in a cast against every geom. ``ok``: the ray returns a point (in range, not the
    robot's own body). Returns how many do."""
    ox, oy, oz = origin[0], origin[1], origin[2]
    if not walls:
        half_x = half_y = np.inf  # no wall is ever met
    inside = abs(ox) < half_x and abs(oy) < half_y
    k = 0
    for b in range(n_beams):
        ce, se = tables[0, b], tables[1, b]
        for c in range(n_cols):  # branch-free, so that it runs in SIMD lanes
            i = b * n_cols + c
            d0, d1, d2 = ce * tables[2, c], ce * tables[3, c], se
            vx = R[0] * d0 + R[1] * d1 + R[2] * d2
            vy = R[3] * d0 + R[4] * d1 + R[5] * d2
            vz = R[6] * d0 + R[7] * d1 + R[8] * d2
            tf = -oz / vz
            t = tf if vz < -1e-12 else np.inf
            if inside:  # from inside, a ray can only meet the wall it heads for on each axis
                tw = ((half_x if vx > 0 else -half_x) - ox) / vx
                t = tw if (vx != 0.0) & (tw > 0) & (oz + tw * vz <= height) & (tw < t) else t
                tw = ((half_y if vy > 0 else -half_y) - oy) / vy
                t = tw if (vy != 0.0) & (tw > 0) & (oz + tw * vz <= height) & (tw < t) else t
            else:
                t = _static_distance(origin, vx, vy, vz, walls, half_x, half_y, height, False)
            s = self_dist[i]
            own = s < t
            t = s if own else t
            y, y_own = dyn[i], dyn_own[i]
            take = (y < t) | (own & (y <= t))
            t = y if take else t
            own = y_own if take else own
            dist[i] = t
            good = (t >= min_range) & (t <= max_range) & (not own)
            ok[i] = good
            k += good
    return k


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _points(
    tables: NDArray[np.float64],
    n_beams: int,
    n_cols: int,
    dist: NDArray[np.float64],
    ok: NDArray[np.bool_],
    k: int,
) -> NDArray[np.float32]:
    """The points of the ``k`` rays marked ``ok``, at ``dist``, in ray order: float32 ``(k, 3)``."""
    out = np.empty((k, 3), dtype=np.float32)
    j = 0
    for b in range(n_beams):
        ce, se = tables[0, b], tables[1, b]
        for c in range(n_cols):
            i = b * n_cols + c
            if ok[i]:
                t = dist[i]
                out[j, 0] = ce * tables[2, c] * t
                out[j, 1] = ce * tables[3, c] * t
                out[j, 2] = se * t
                j += 1
    return out


def _visible(model: mujoco.MjModel) -> NDArray[np.bool_]:
    """Geoms that ``mj_ray`` sees: not fully transparent (by their rgba, or their material's)."""
    matid = model.geom_matid
    alpha = np.where(matid < 0, model.geom_rgba[:, 3], model.mat_rgba[np.maximum(matid, 0), 3])
    return alpha != 0


class Lidar:
    """One lidar on one robot.

    Args:
        model: the world model.
        config: the lidar's pattern, range and rate.
        site_id: the sensor site (its frame is the scan's frame).
        own_geoms: mask over the model's geoms, True for the robot's own (filtered from returns).
        static: the analytic floor and walls (their geoms must be in :data:`STATIC_GROUP`).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        config: LidarConfig,
        site_id: int,
        own_geoms: NDArray[np.bool_],
        static: StaticPlanes,
        rng: np.random.Generator,
        range_noise_m: float = 0.0,
    ) -> None:
        compile_kernels()
        self.model = model
        self.config = config
        self.site_id = site_id
        self.body_id = int(model.site_bodyid[site_id])
        self.own_geoms = own_geoms
        self.static = static
        self.elevation, self.azimuth = ray_grid(config)
        self.dirs = ray_directions(config)
        self.n_rays = self.dirs.shape[0]
        self.rng = rng
        self.range_noise_m = range_noise_m
        # Geoms a ray can hit: visible, not static planes, not the sensor's own housing.
        geom_ok = (
            _visible(model)
            & (model.geom_group != STATIC_GROUP)
            & (model.geom_bodyid != self.body_id)
        )
        compiled = np.isin(model.geom_type, COMPILED_TYPES)
        # Primitives rigid with the sensor (same weld body): their occlusion is fixed in its frame.
        weld = model.body_weldid[model.geom_bodyid]
        rigid = geom_ok & compiled & (weld == model.body_weldid[self.body_id])
        self._rigid_geoms = np.flatnonzero(rigid)
        self._cast_geoms = np.flatnonzero(geom_ok & ~rigid & compiled)
        self._mujoco_geoms = np.flatnonzero(geom_ok & ~rigid & ~compiled)  # cast by mj_multiRay
        self._geom_type = model.geom_type.astype(np.int32)
        self._self_dist: NDArray[np.float64] | None = None  # per ray, inf: not occluded
        self._self_reach = 0.0  # the farthest self-occluded distance [m]
        self._occluded = np.zeros(self.n_rays, dtype=bool)  # rays with a finite _self_dist
        self._geomgroup = np.ones(6, dtype=np.uint8)
        self._geomgroup[STATIC_GROUP] = 0
        # Working buffers of a cast, per ray.
        n = self.n_rays
        self._dyn = np.empty(n)  # distance to the nearest cast geom [m]
        self._dyn_own = np.empty(n, dtype=bool)  # that geom is the robot's own
        self._tables = ray_tables(config)
        self._dist = np.empty(n)  # distance along each ray [m]
        self._ok = np.empty(n, dtype=bool)  # the ray returns a point

    def candidate_mask(
        self,
        data: mujoco.MjData,
        origin: NDArray[np.float64],
        R: NDArray[np.float64],
        geoms: NDArray[np.int64] | None = None,
    ) -> NDArray[np.bool_]:
        """(beams, columns) mask of the rays that can meet one of ``geoms`` (default: every geom
        that is cast): for each geom, the angular window of its bounding box's corners as seen
        from the sensor, a beam spacing taller."""
        g = np.concatenate([self._cast_geoms, self._mujoco_geoms]) if geoms is None else geoms
        nb, n = self.elevation.size, self.azimuth.size
        mask = np.zeros(nb * n, dtype=bool)
        _paint_windows(
            np.asarray(g, dtype=np.int64),
            data.geom_xpos,
            data.geom_xmat,
            self.model.geom_aabb,
            self.model.geom_rbound,
            np.ascontiguousarray(origin, dtype=np.float64),
            np.ascontiguousarray(R, dtype=np.float64),
            self.elevation,
            n,
            float(self.config.max_range_m),
            mask,
        )
        return mask.reshape(nb, n)

    def _cast(
        self,
        data: mujoco.MjData,
        geoms: NDArray[np.int64],
        origin: NDArray[np.float64],
        R: NDArray[np.float64],
        self_reach: float,
    ) -> None:
        """The nearest hits on ``geoms`` (primitives) into ``_dyn``/``_dyn_own``."""
        m = self.model
        _cast_geoms(
            geoms,
            self._geom_type,
            m.geom_size,
            m.geom_aabb,
            m.geom_rbound,
            data.geom_xpos,
            data.geom_xmat,
            self.own_geoms,
            origin,
            R,
            self.dirs,
            self.elevation,
            float(self.config.max_range_m),
            self_reach,
            self._occluded,
            self._dyn,
            self._dyn_own,
        )

    def self_occlusion(self, data: mujoco.MjData) -> NDArray[np.float64]:
        """Distance [m] along each ray to the nearest geom rigid with the sensor (inf: none),
        computed on the first call: it is the same in every pose."""
        if self._self_dist is not None:
            return self._self_dist
        R = data.site_xmat[self.site_id].reshape(3, 3)
        origin = data.site_xpos[self.site_id]
        self._occluded[:] = False
        self._cast(data, self._rigid_geoms, origin, R, np.inf)
        out = self._dyn.copy()
        self._self_dist = out
        self._occluded = np.isfinite(out)
        finite = out[self._occluded]
        self._self_reach = float(finite.max()) if finite.size else 0.0
        return out

    def cast(self, data: mujoco.MjData) -> NDArray[np.float32]:
        """Cast every ray at the current state; hit points in the sensor frame, ``(N, 3)``."""
        R = data.site_xmat[self.site_id].reshape(3, 3)
        origin = data.site_xpos[self.site_id]
        selfd = self.self_occlusion(data)
        self._cast(data, self._cast_geoms, origin, R, self._self_reach)
        if self._mujoco_geoms.size:
            self._cast_with_mujoco(data, origin, R)
        st = self.static
        walls = st.half_x is not None and st.half_y is not None
        nb, nc = self.elevation.size, self.azimuth.size
        k = _resolve_rays(
            self._tables,
            nb,
            nc,
            data.site_xmat[self.site_id],
            origin,
            walls,
            float(st.half_x or 0.0),
            float(st.half_y or 0.0),
            float(st.height),
            selfd,
            self._dyn,
            self._dyn_own,
            float(self.config.min_range_m),
            float(self.config.max_range_m),
            self._dist,
            self._ok,
        )
        if self.range_noise_m > 0:
            self._dist[self._ok] += self.rng.normal(0.0, self.range_noise_m, size=k)
        return _points(self._tables, nb, nc, self._dist, self._ok, k)

    def _cast_with_mujoco(
        self, data: mujoco.MjData, origin: NDArray[np.float64], R: NDArray[np.float64]
    ) -> None:
        """Cast the rays in the windows of the geoms that :func:`_ray_geom` does not intersect
        (meshes, height fields) with ``mj_multiRay``, against every geom, into ``_dyn``."""
        cand = np.flatnonzero(self.candidate_mask(data, origin, R, self._mujoco_geoms).ravel())
        if not cand.size:
            return
        geomid = np.empty(cand.size, dtype=np.int32)
        dist = np.empty(cand.size)
        vec = np.ascontiguousarray(self.dirs[cand] @ R.T).ravel()
        mujoco.mj_multiRay(
            self.model,
            data,
            origin,
            vec,
            self._geomgroup,
            True,
            self.body_id,
            geomid,
            dist,
            None,
            int(cand.size),
            self.config.max_range_m,
        )
        better = (geomid >= 0) & (dist < self._dyn[cand])
        self._dyn[cand[better]] = dist[better]
        self._dyn_own[cand[better]] = self.own_geoms[geomid[better]]


_compiled = False


def compile_kernels() -> None:
    """Compile the lidar's kernels (or load them from numba's cache) once per process, before
    the simulator's loop runs."""
    global _compiled
    if _compiled:
        return
    _compiled = True
    one, no = np.zeros(1, dtype=np.int64), np.zeros(8, dtype=bool)
    xpos, xmat, aabb = np.zeros((1, 3)), np.eye(3).reshape(1, 9), np.ones((1, 6))
    dirs, R, origin = np.ones((8, 3)), np.eye(3), np.zeros(3)
    _static_distances(origin, dirs, True, 1.0, 1.0, 1.0, np.empty(8))
    _paint_windows(one, xpos, xmat, aabb, np.ones(1), origin, R, np.zeros(2), 4, 10.0, no.copy())
    _cast_geoms(
        one,
        np.full(1, 6, dtype=np.int32),
        np.ones((1, 3)),
        aabb,
        np.ones(1),
        xpos,
        xmat,
        np.zeros(1, dtype=bool),
        origin,
        R,
        dirs,
        np.zeros(2),
        10.0,
        0.0,
        no,
        np.empty(8),
        no.copy(),
    )
    tables, dist, ok = np.ones((4, 4)), np.empty(8), no.copy()
    k = _resolve_rays(
        tables,
        2,
        4,
        np.eye(3).ravel(),
        origin,
        True,
        1.0,
        1.0,
        1.0,
        np.full(8, np.inf),
        np.full(8, np.inf),
        no,
        0.1,
        10.0,
        dist,
        ok,
    )
    _points(tables, 2, 4, dist, ok, k)
