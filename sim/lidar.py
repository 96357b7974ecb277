"""A VLP-16-like spinning lidar cast with ``mj_multiRay``.

The ray pattern is fixed in the sensor frame: ``beams`` elevations evenly over the vertical field
of view, ``columns`` azimuths over 360 degrees. A scan returns the hit points in the sensor
frame [m] as float32 ``(N, 3)``. Returns from the robot's own body are removed (the self-filter a
real driver applies); rays that find nothing within range give no point.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from sim.world_config import LidarConfig


def ray_directions(config: LidarConfig) -> NDArray[np.float64]:
    """Unit ray directions in the sensor frame, ``(beams * columns, 3)``, beam-major."""
    lo, hi = np.deg2rad(config.vertical_fov_deg)
    elevation = np.linspace(lo, hi, config.beams) if config.beams > 1 else np.array([(lo + hi) / 2])
    azimuth = np.linspace(0.0, 2 * np.pi, config.columns, endpoint=False)
    E, A = np.meshgrid(elevation, azimuth, indexing="ij")
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)


class Lidar:
    """One lidar on one robot: the sensor site, the body to leave out of the rays (the sensor's
    own housing) and the geoms of its robot (filtered from the returns)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        config: LidarConfig,
        site_id: int,
        own_geoms: NDArray[np.bool_],
        rng: np.random.Generator,
        range_noise_m: float = 0.0,
    ) -> None:
        self.model = model
        self.config = config
        self.site_id = site_id
        self.body_id = int(model.site_bodyid[site_id])
        self.own_geoms = own_geoms
        self.dirs = ray_directions(config)
        self.n_rays = self.dirs.shape[0]
        self._geomid = np.zeros(self.n_rays, dtype=np.int32)
        self._dist = np.zeros(self.n_rays, dtype=np.float64)
        self.rng = rng
        self.range_noise_m = range_noise_m

    def cast(self, data: mujoco.MjData) -> NDArray[np.float32]:
        """Cast every ray at the current state; hit points in the sensor frame, ``(N, 3)``."""
        R = data.site_xmat[self.site_id].reshape(3, 3)
        origin = data.site_xpos[self.site_id].copy()
        vec = np.ascontiguousarray((self.dirs @ R.T).ravel())
        mujoco.mj_multiRay(self.model, data, origin, vec, None, True, self.body_id,
                           self._geomid, self._dist, None, self.n_rays,
                           self.config.max_range_m)  # fmt: skip
        dist = self._dist
        ok = (self._geomid >= 0) & (dist >= self.config.min_range_m) & (dist <= self.config.max_range_m)
        ok[ok] = ~self.own_geoms[self._geomid[ok]]
        d = dist[ok]
        if self.range_noise_m > 0:
            d = d + self.rng.normal(0.0, self.range_noise_m, size=d.shape)
        return (self.dirs[ok] * d[:, None]).astype(np.float32)
