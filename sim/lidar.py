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
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from sim.world_config import LidarConfig

# Geom group of the floor and the arena walls: planes, intersected analytically.
STATIC_GROUP = 3
_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)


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
        with np.errstate(divide="ignore", invalid="ignore"):
            dz = vec[:, 2]
            t = np.where(dz < -1e-12, -origin[2] / dz, np.inf)
            if self.half_x is not None and self.half_y is not None:
                for axis, half in ((0, self.half_x), (1, self.half_y)):
                    d = vec[:, axis]
                    for sign in (1.0, -1.0):
                        tw = (sign * half - origin[axis]) / d
                        ok = (tw > 0) & (origin[2] + tw * dz <= self.height)
                        t = np.where(ok & (tw < t), tw, t)
        return t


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
        self._cast_geoms = np.flatnonzero(geom_ok)
        self._rbound = model.geom_rbound[self._cast_geoms].copy()
        self._geomgroup = np.ones(6, dtype=np.uint8)
        self._geomgroup[STATIC_GROUP] = 0
        self._col_step = 2 * np.pi / config.columns

    def candidate_mask(
        self, data: mujoco.MjData, origin: NDArray[np.float64], R: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """(beams, columns) mask of the rays that can meet a geom: for each geom, the angular
        window of its bounding box's corners as seen from the sensor, one ray spacing wider."""
        g = self._cast_geoms
        xpos = data.geom_xpos[g]
        xmat = data.geom_xmat[g].reshape(-1, 3, 3)
        aabb = self.model.geom_aabb[g]
        local = aabb[:, None, :3] + aabb[:, None, 3:] * _CORNERS[None]  # (G, 8, 3) geom frame
        world = xpos[:, None, :] + np.einsum("gij,gkj->gki", xmat, local)
        rel = (world - origin) @ R  # sensor frame, (G, 8, 3)
        centre = (xpos - origin) @ R
        az_c = np.arctan2(centre[:, 1], centre[:, 0])
        az = np.arctan2(rel[..., 1], rel[..., 0])
        delta = (az - az_c[:, None] + np.pi) % (2 * np.pi) - np.pi
        horiz = np.linalg.norm(rel[..., :2], axis=-1)
        el = np.arctan2(rel[..., 2], horiz)
        margin_az = self._col_step
        margin_el = float(np.max(np.diff(self.elevation))) if self.elevation.size > 1 else 0.05
        az_lo = az_c + delta.min(axis=1) - margin_az
        az_hi = az_c + delta.max(axis=1) + margin_az
        el_lo = el.min(axis=1) - margin_el
        el_hi = el.max(axis=1) + margin_el
        # A box round the sensor's vertical (its corners spread over more than a half turn):
        # every azimuth, and every elevation on its side.
        wide = (delta.max(axis=1) - delta.min(axis=1)) > 0.75 * np.pi
        az_lo[wide], az_hi[wide] = -np.pi, np.pi
        el_lo[wide] = np.where(el_lo[wide] > 0, el_lo[wide], -np.pi / 2)
        el_hi[wide] = np.where(el_hi[wide] < 0, el_hi[wide], np.pi / 2)
        near = np.min(np.linalg.norm(rel, axis=-1), axis=1) <= self.config.max_range_m
        nb, n = self.elevation.size, self.azimuth.size
        b_lo = np.searchsorted(self.elevation, el_lo, side="left")
        b_hi = np.searchsorted(self.elevation, el_hi, side="right")
        c_lo = np.floor(az_lo / self._col_step).astype(np.int64)
        c_hi = np.ceil(az_hi / self._col_step).astype(np.int64) + 1  # exclusive
        keep = near & (b_hi > b_lo)
        b_lo, b_hi, c_lo, c_hi = b_lo[keep], b_hi[keep], c_lo[keep], c_hi[keep]
        width = c_hi - c_lo
        full = width >= n
        c_lo = np.where(full, 0, c_lo % n)
        c_hi = np.where(full, n, c_lo + width)
        # Rectangles [b_lo, b_hi) x [c_lo, c_hi) on a grid unrolled twice in azimuth (for the
        # wrap), painted with a 2-D difference array.
        diff = np.zeros((nb + 1, 2 * n + 1), dtype=np.int32)
        np.add.at(diff, (b_lo, c_lo), 1)
        np.add.at(diff, (b_lo, c_hi), -1)
        np.add.at(diff, (b_hi, c_lo), -1)
        np.add.at(diff, (b_hi, c_hi), 1)
        painted = np.cumsum(np.cumsum(diff, axis=0), axis=1)[:nb, : 2 * n] > 0
        return painted[:, :n] | painted[:, n:]

    def cast(self, data: mujoco.MjData) -> NDArray[np.float32]:
        """Cast every ray at the current state; hit points in the sensor frame, ``(N, 3)``."""
        R = data.site_xmat[self.site_id].reshape(3, 3).copy()
        origin = data.site_xpos[self.site_id].copy()
        vec = self.dirs @ R.T
        dist = self.static.intersect(origin, vec)
        cand = np.flatnonzero(self.candidate_mask(data, origin, R).ravel())
        own = np.zeros(self.n_rays, dtype=bool)
        if cand.size:
            geomid = np.zeros(cand.size, dtype=np.int32)
            dyn = np.zeros(cand.size, dtype=np.float64)
            mujoco.mj_multiRay(
                self.model,
                data,
                origin,
                np.ascontiguousarray(vec[cand].ravel()),
                self._geomgroup,
                True,
                self.body_id,
                geomid,
                dyn,
                None,
                int(cand.size),
                self.config.max_range_m,
            )
            hit = (geomid >= 0) & (dyn < dist[cand])
            dist[cand[hit]] = dyn[hit]
            own[cand[hit]] = self.own_geoms[geomid[hit]]
        ok = (dist >= self.config.min_range_m) & (dist <= self.config.max_range_m) & ~own
        d = dist[ok]
        if self.range_noise_m > 0:
            d = d + self.rng.normal(0.0, self.range_noise_m, size=d.shape)
        return (self.dirs[ok] * d[:, None]).astype(np.float32)
