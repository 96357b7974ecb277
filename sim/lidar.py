"""A VLP-16-like spinning lidar cast with ``mj_multiRay``.

The ray pattern is fixed in the sensor frame: ``beams`` elevations evenly over the vertical field
of view, ``columns`` azimuths over 360 degrees. A scan returns the hit points in the sensor
frame [m] as float32 ``(N, 3)``. Returns from the robot's own body are removed (the self-filter a
real driver applies), though its body still occludes what lies behind it; rays that find nothing
within range give no point.

Speed: ``mj_multiRay`` costs about 0.5 us per ray in a four-robot world and more for rays that
pass near geoms. So the floor and the arena walls (geom group :data:`STATIC_GROUP`), which are planes, are
intersected analytically for every ray, and ``mj_multiRay`` casts only the rays that can meet some
other geom: those inside the angular window of a geom's bounding box (:meth:`Lidar.candidate_mask`).
The result is the same as casting every ray against the whole model.

The parts of the robot that are rigid with the sensor (chassis, wheels, stand-off, arm base)
occlude the same rays at the same distances in every pose, so those distances are found once
(:meth:`Lidar.self_occlusion`, with ``mju_rayGeom``) and the windows of those geoms are not
cast again: a self-occluded ray is cast only when some other geom comes near enough to stand
in front of the robot's own body.
"""

from __future__ import annotations

import mujoco
import numba
import numpy as np
from numpy.typing import NDArray

from sim.world_config import LidarConfig

# Geom group of the floor and the arena walls: planes, intersected analytically.
STATIC_GROUP = 3


def ray_grid(config: LidarConfig) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Elevations and azimuths [rad] of the ray grid."""
    lo, hi = np.deg2rad(config.vertical_fov_deg)
    one = np.array([(lo + hi) / 2])
    elevation = np.linspace(lo, hi, config.beams) if config.beams > 1 else one
    azimuth = np.linspace(0.0, 2 * np.pi, config.columns, endpoint=False)
    return elevation, azimuth


def ray_directions(config: LidarConfig) -> NDArray[np.float64]:
    """Unit ray directions in the sensor frame, ``(beams * columns, 3)``, beam-major."""
    elevation, azimuth = ray_grid(config)
    E, A = np.meshgrid(elevation, azimuth, indexing="ij")
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1)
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


@numba.njit(cache=True)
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
    half = (half_x, half_y)
    for i in range(vec.shape[0]):
        dz = vec[i, 2]
        t = -origin[2] / dz if dz < -1e-12 else np.inf
        if walls:
            for axis in range(2):
                d = vec[i, axis]
                if d == 0.0:
                    continue
                for sign in (1.0, -1.0):
                    tw = (sign * half[axis] - origin[axis]) / d
                    if tw > 0 and origin[2] + tw * dz <= height and tw < t:
                        t = tw
        out[i] = t


@numba.njit(cache=True)
def _paint_windows(
    xpos: NDArray[np.float64],
    xmat: NDArray[np.float64],
    aabb: NDArray[np.float64],
    rbound: NDArray[np.float64],
    origin: NDArray[np.float64],
    R: NDArray[np.float64],
    elevation: NDArray[np.float64],
    n_cols: int,
    max_range: float,
    self_reach: float,
    occluded: NDArray[np.bool_],
    mask: NDArray[np.bool_],
) -> None:
    """Mark in ``mask`` (beams * columns,) the rays inside each geom's angular window (see
    :meth:`Lidar.candidate_mask`); a geom that cannot come nearer than ``self_reach`` skips the
    ``occluded`` rays."""
    nb = elevation.shape[0]
    col_step = 2 * np.pi / n_cols
    margin_el = 0.05
    if nb > 1:
        margin_el = 0.0
        for i in range(nb - 1):
            margin_el = max(margin_el, elevation[i + 1] - elevation[i])
    rel = np.empty((8, 3))
    for g in range(xpos.shape[0]):
        # Corners of the geom's bounding box in the sensor frame: R' (world - origin).
        for k in range(8):
            sx = 1.0 if k & 4 else -1.0
            sy = 1.0 if k & 2 else -1.0
            sz = 1.0 if k & 1 else -1.0
            lx = aabb[g, 0] + aabb[g, 3] * sx
            ly = aabb[g, 1] + aabb[g, 4] * sy
            lz = aabb[g, 2] + aabb[g, 5] * sz
            w0 = xpos[g, 0] + xmat[g, 0] * lx + xmat[g, 1] * ly + xmat[g, 2] * lz - origin[0]
            w1 = xpos[g, 1] + xmat[g, 3] * lx + xmat[g, 4] * ly + xmat[g, 5] * lz - origin[1]
            w2 = xpos[g, 2] + xmat[g, 6] * lx + xmat[g, 7] * ly + xmat[g, 8] * lz - origin[2]
            for j in range(3):
                rel[k, j] = w0 * R[0, j] + w1 * R[1, j] + w2 * R[2, j]
        c0 = xpos[g, 0] - origin[0]
        c1 = xpos[g, 1] - origin[1]
        c2 = xpos[g, 2] - origin[2]
        cx = c0 * R[0, 0] + c1 * R[1, 0] + c2 * R[2, 0]
        cy = c0 * R[0, 1] + c1 * R[1, 1] + c2 * R[2, 1]
        az_c = np.arctan2(cy, cx)
        d_lo, d_hi = np.inf, -np.inf
        e_lo, e_hi = np.inf, -np.inf
        nearest = np.inf
        for k in range(8):
            az = np.arctan2(rel[k, 1], rel[k, 0])
            delta = (az - az_c + np.pi) % (2 * np.pi) - np.pi
            d_lo = min(d_lo, delta)
            d_hi = max(d_hi, delta)
            horiz = np.sqrt(rel[k, 0] ** 2 + rel[k, 1] ** 2)
            el = np.arctan2(rel[k, 2], horiz)
            e_lo = min(e_lo, el)
            e_hi = max(e_hi, el)
            nearest = min(nearest, np.sqrt(horiz**2 + rel[k, 2] ** 2))
        if nearest > max_range:
            continue
        # The azimuth range of a box is that of its corners (the sensor is outside it, else
        # the box is "wide" below): only the columns inside it. Elevation keeps a beam of
        # margin (an edge can rise above its corners).
        az_lo = az_c + d_lo - 1e-9
        az_hi = az_c + d_hi + 1e-9
        el_lo = e_lo - margin_el
        el_hi = e_hi + margin_el
        if d_hi - d_lo > 0.75 * np.pi:
            # A box round the sensor's vertical: every azimuth, every elevation on its side.
            az_lo, az_hi = -np.pi, np.pi
            if el_lo <= 0:
                el_lo = -np.pi / 2
            if el_hi >= 0:
                el_hi = np.pi / 2
        b_lo = np.searchsorted(elevation, el_lo, side="left")
        b_hi = np.searchsorted(elevation, el_hi, side="right")
        if b_hi <= b_lo:
            continue
        c_lo = int(np.ceil(az_lo / col_step))
        c_hi = int(np.floor(az_hi / col_step)) + 1  # exclusive
        if c_hi - c_lo >= n_cols:
            c_lo, c_hi = 0, n_cols
        dist = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2) - rbound[g]
        front = dist < self_reach
        for b in range(b_lo, b_hi):
            for c in range(c_lo, c_hi):
                i = b * n_cols + c % n_cols
                if front or not occluded[i]:
                    mask[i] = True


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
        # Geoms that mj_multiRay must see: not static planes, not the sensor's own housing.
        geom_ok = (model.geom_group != STATIC_GROUP) & (model.geom_bodyid != self.body_id)
        # Geoms rigid with the sensor (same weld body): their occlusion is fixed in its frame.
        weld = model.body_weldid[model.geom_bodyid]
        rigid = geom_ok & (weld == model.body_weldid[self.body_id])
        self._rigid_geoms = np.flatnonzero(rigid)
        self._cast_geoms = np.flatnonzero(geom_ok & ~rigid)
        self._self_dist: NDArray[np.float64] | None = None  # per ray, inf: not occluded
        self._self_reach = 0.0  # the farthest self-occluded distance [m]
        self._occluded = np.zeros(self.n_rays, dtype=bool)  # rays with a finite _self_dist
        self._geomgroup = np.ones(6, dtype=np.uint8)
        self._geomgroup[STATIC_GROUP] = 0

    def candidate_mask(
        self,
        data: mujoco.MjData,
        origin: NDArray[np.float64],
        R: NDArray[np.float64],
        geoms: NDArray[np.int64] | None = None,
    ) -> NDArray[np.bool_]:
        """(beams, columns) mask of the rays that can meet one of ``geoms`` (default: every geom
        that is cast): for each geom, the angular window of its bounding box's corners as seen
        from the sensor, one ray spacing wider. Geoms that cannot reach in front of the robot's
        own body only mark the rays it does not occlude."""
        g = self._cast_geoms if geoms is None else geoms
        nb, n = self.elevation.size, self.azimuth.size
        mask = np.zeros(nb * n, dtype=bool)
        occluded = self._occluded if geoms is None else np.zeros(nb * n, dtype=bool)
        _paint_windows(
            data.geom_xpos[g],
            data.geom_xmat[g],
            self.model.geom_aabb[g],
            self.model.geom_rbound[g],
            np.ascontiguousarray(origin, dtype=np.float64),
            np.ascontiguousarray(R, dtype=np.float64),
            self.elevation,
            n,
            float(self.config.max_range_m),
            self._self_reach,
            occluded,
            mask,
        )
        return mask.reshape(nb, n)

    def self_occlusion(self, data: mujoco.MjData) -> NDArray[np.float64]:
        """Distance [m] along each ray to the nearest geom rigid with the sensor (inf: none),
        computed on the first call: it is the same in every pose."""
        if self._self_dist is not None:
            return self._self_dist
        out = np.full(self.n_rays, np.inf)
        R = data.site_xmat[self.site_id].reshape(3, 3).copy()
        origin = data.site_xpos[self.site_id].copy()
        vec = self.dirs @ R.T
        m = self.model
        rgba_ok = m.geom_rgba[:, 3] > 0  # mj_ray skips fully transparent geoms
        for g in self._rigid_geoms:
            if not rgba_ok[g]:
                continue
            rays = np.flatnonzero(
                self.candidate_mask(data, origin, R, np.array([g], dtype=np.int64)).ravel()
            )
            pos = data.geom_xpos[g].copy()
            mat = data.geom_xmat[g].copy()
            size = m.geom_size[g].copy()
            kind = int(m.geom_type[g])
            for i in rays:
                t = mujoco.mju_rayGeom(pos, mat, size, origin, vec[i], kind)
                if 0.0 <= t < out[i]:
                    out[i] = t
        self._self_dist = out
        self._occluded = np.isfinite(out)
        finite = out[self._occluded]
        self._self_reach = float(finite.max()) if finite.size else 0.0
        return out

    def cast(self, data: mujoco.MjData) -> NDArray[np.float32]:
        """Cast every ray at the current state; hit points in the sensor frame, ``(N, 3)``."""
        R = data.site_xmat[self.site_id].reshape(3, 3).copy()
        origin = data.site_xpos[self.site_id].copy()
        selfd = self.self_occlusion(data)
        n = self.n_rays
        vec = np.empty((n, 3))
        dist = np.empty(n)
        own = np.empty(n, dtype=bool)
        st = self.static
        walls = st.half_x is not None and st.half_y is not None
        _prepare_rays(self.dirs, R, origin, walls, float(st.half_x or 0.0),
                      float(st.half_y or 0.0), float(st.height), selfd, vec, dist, own)  # fmt: skip
        cand = np.flatnonzero(self.candidate_mask(data, origin, R).ravel())
        geomid = np.zeros(cand.size, dtype=np.int32)
        dyn = np.zeros(cand.size, dtype=np.float64)
        if cand.size:
            mujoco.mj_multiRay(
                self.model,
                data,
                origin,
                vec[cand].ravel(),
                self._geomgroup,
                True,
                self.body_id,
                geomid,
                dyn,
                None,
                int(cand.size),
                self.config.max_range_m,
            )
        keep = np.empty(n, dtype=np.int64)
        keep_dist = np.empty(n)
        k = _merge_hits(cand, geomid, dyn, self.own_geoms, dist, own,
                        float(self.config.min_range_m), float(self.config.max_range_m), keep,
                        keep_dist)  # fmt: skip
        d = keep_dist[:k]
        if self.range_noise_m > 0:
            d = d + self.rng.normal(0.0, self.range_noise_m, size=d.shape)
        return (self.dirs[keep[:k]] * d[:, None]).astype(np.float32)

@numba.njit(cache=True)
def _prepare_rays(
    dirs: NDArray[np.float64],
    R: NDArray[np.float64],
    origin: NDArray[np.float64],
    walls: bool,
    half_x: float,
    half_y: float,
    height: float,
    self_dist: NDArray[np.float64],
    vec: NDArray[np.float64],
    dist: NDArray[np.float64],
    own: NDArray[np.bool_],
) -> None:
    """World directions ``vec`` (N, 3) of the sensor-frame ``dirs``, the distance to the static
    planes and, where the robot's own rigid body is nearer (``self_dist``), that distance with
    ``own`` set."""
    n = dirs.shape[0]
    for i in range(n):
        for r in range(3):
            vec[i, r] = R[r, 0] * dirs[i, 0] + R[r, 1] * dirs[i, 1] + R[r, 2] * dirs[i, 2]
    _static_distances(origin, vec, walls, half_x, half_y, height, dist)
    for i in range(n):
        if self_dist[i] < dist[i]:
            dist[i] = self_dist[i]
            own[i] = True
        else:
            own[i] = False


@numba.njit(cache=True)
def _merge_hits(
    cand: NDArray[np.int64],
    geomid: NDArray[np.int32],
    dyn: NDArray[np.float64],
    own_geoms: NDArray[np.bool_],
    dist: NDArray[np.float64],
    own: NDArray[np.bool_],
    min_range: float,
    max_range: float,
    keep: NDArray[np.int64],
    keep_dist: NDArray[np.float64],
) -> int:
    """Merge the cast rays' hits into ``dist``/``own`` (anything nearer than the static planes
    or the robot's own body replaces them; a geom level with the own body wins the tie, as in a
    cast against every geom), then list the rays that return a point (in range, not the robot's
    own body) in ``keep``/``keep_dist``; returns how many."""
    for j in range(cand.shape[0]):
        g = geomid[j]
        if g < 0:
            continue
        i = cand[j]
        if dyn[j] < dist[i] or (own[i] and dyn[j] <= dist[i]):
            dist[i] = dyn[j]
            own[i] = own_geoms[g]
    n = 0
    for i in range(dist.shape[0]):
        d = dist[i]
        if d >= min_range and d <= max_range and not own[i]:
            keep[n] = i
            keep_dist[n] = d
            n += 1
    return n

_compiled = False


def compile_kernels() -> None:
    """Compile the lidar's kernels (or load them from numba's cache) once per process, before
    the simulator's loop runs."""
    global _compiled
    if _compiled:
        return
    _compiled = True
    out = np.empty(1)
    _static_distances(np.zeros(3), np.ones((1, 3)), True, 1.0, 1.0, 1.0, out)
    _prepare_rays(np.ones((1, 3)), np.eye(3), np.zeros(3), True, 1.0, 1.0, 1.0,
                  np.full(1, np.inf), np.empty((1, 3)), np.empty(1), np.empty(1, dtype=bool))
    _merge_hits(np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int32), np.ones(1),
                np.zeros(1, dtype=bool), np.ones(1), np.zeros(1, dtype=bool), 0.1, 10.0,
                np.empty(1, dtype=np.int64), np.empty(1))
    _paint_windows(np.zeros((1, 3)), np.eye(3).reshape(1, 9), np.ones((1, 6)), np.ones(1),
                   np.zeros(3), np.eye(3), np.zeros(2), 4, 10.0, 0.0, np.zeros(8, dtype=bool),
                   np.zeros(8, dtype=bool))  # fmt: skip
