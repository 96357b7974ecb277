"""The site map: an occupancy grid in the ROS map_server / nav2 format (``map.yaml`` + an 8-bit
PGM image), the map a real fleet already has of its site (from SLAM or a floor plan).

The YAML names the ``image`` (a path relative to the YAML), its ``resolution`` [m/pixel], the
``origin`` [x, y, yaw] of the image's lower-left pixel in the site frame, ``negate``,
``occupied_thresh`` and ``free_thresh`` and, optionally, ``mode`` (``trinary``, the default, or
``scale``/``raw``, read as trinary). A pixel's occupancy is ``p = (255 - v) / 255`` (``v / 255``
with ``negate``): occupied above ``occupied_thresh``, free below ``free_thresh``, else unknown.
Row 0 of the image is the top of the map (largest y).

:func:`load_site_map` refuses a malformed file with the field (or the image) and what is valid;
:func:`save_site_map` writes what ``map_saver`` writes (0 occupied, 254 free, 205 unknown).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt

from common.errors import ComanipError

MAP_MODES = ("trinary", "scale", "raw")
# map_saver's pixel values.
PGM_OCCUPIED, PGM_FREE, PGM_UNKNOWN = 0, 254, 205
MAX_MAP_PIXELS = 16_000_000  # 4000 x 4000: 200 m square at 5 cm


class SiteMapError(ComanipError):
    """A site map file is malformed or does not match its YAML."""


class Cell(IntEnum):
    FREE = 0
    OCCUPIED = 100
    UNKNOWN = -1


@dataclass(frozen=True)
class SiteMap:
    """An occupancy grid. ``cells[i, j]`` is row ``i`` from the bottom (y grows with ``i``) and
    column ``j`` (x grows with ``j``), in :class:`Cell` values; ``origin`` is the site pose of
    cell (0, 0)'s lower-left corner."""

    cells: NDArray[np.int8]
    resolution_m: float
    origin: tuple[float, float, float]
    source: str = "<memory>"

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.cells.shape[0]), int(self.cells.shape[1])

    def to_site(self, ij: NDArray[np.float64]) -> NDArray[np.float64]:
        """Grid coordinates (row, column; fractional, cell centres at +0.5) to site x, y [m]."""
        ox, oy, oyaw = self.origin
        lx, ly = ij[:, 1] * self.resolution_m, ij[:, 0] * self.resolution_m
        c, s = math.cos(oyaw), math.sin(oyaw)
        return np.column_stack((ox + c * lx - s * ly, oy + s * lx + c * ly))

    def edge_points(self) -> NDArray[np.float64]:
        """Site x, y [m] of the midpoint of every edge between an occupied and a free cell: the
        surfaces a lidar sees, to the resolution's precision rather than its half (a cell centre
        lies half a cell inside the wall)."""
        occ = self.cells == Cell.OCCUPIED
        free = self.cells == Cell.FREE
        out = []
        # (drow, dcol) to the free neighbour; the edge midpoint is the occupied cell's centre
        # moved half a cell that way.
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nb = np.zeros_like(free)
            src = free[
                max(di, 0) : free.shape[0] + min(di, 0), max(dj, 0) : free.shape[1] + min(dj, 0)
            ]
            nb[
                max(-di, 0) : free.shape[0] + min(-di, 0), max(-dj, 0) : free.shape[1] + min(-dj, 0)
            ] = src
            i, j = np.nonzero(occ & nb)
            out.append(np.column_stack((i + 0.5 + 0.5 * di, j + 0.5 + 0.5 * dj)))
        ij = np.concatenate(out) if out else np.zeros((0, 2))
        return self.to_site(ij.astype(np.float64))

    def occupied_fraction(self) -> float:
        return float(np.mean(self.cells == Cell.OCCUPIED))

    @cached_property
    def _distance_field(self) -> NDArray[np.float64]:
        """Per cell, the distance [m] from its centre to the nearest occupied cell's centre
        (0 on occupied cells; infinite everywhere on a map without any)."""
        occupied = self.cells == Cell.OCCUPIED
        if not occupied.any():
            return np.full(occupied.shape, np.inf)
        return np.asarray(distance_transform_edt(~occupied), dtype=np.float64) * self.resolution_m

    @property
    def distance_field_m(self) -> NDArray[np.float64]:
        """Per cell (``cells``' indexing), the distance [m] from its centre to the nearest
        occupied cell's centre (0 on occupied cells, infinite on a map without any); computed
        once."""
        return self._distance_field

    @cached_property
    def signed_distance_m(self) -> NDArray[np.float64]:
        """Per cell (``cells``' indexing), the signed distance [m] from its centre to the edge
        of the occupied cells: positive in free and unknown cells, negative in occupied ones.
        Each side is the distance between cell centres less half a cell, so the field passes
        through zero on the edges between occupied and free cells (the surfaces) and is
        continuous across them, which the MPC's barrier needs for its gradient. Infinite on a
        map without occupied cells; computed once."""
        occupied = self.cells == Cell.OCCUPIED
        if not occupied.any():
            return np.full(occupied.shape, np.inf)
        half = 0.5 * self.resolution_m
        outside = distance_transform_edt(~occupied) * self.resolution_m - half
        if occupied.all():
            return np.full(occupied.shape, -np.inf)
        inside = distance_transform_edt(occupied) * self.resolution_m - half
        return np.asarray(np.where(occupied, -inside, outside), dtype=np.float64)

    def line_of_sight(
        self, a: NDArray[np.floating], b: NDArray[np.floating], stop_short_m: float = 0.0
    ) -> bool:
        """Whether the segment from site point ``a`` to within ``stop_short_m`` of ``b`` crosses
        no occupied cell (sampled at half the resolution)."""
        a, b = np.asarray(a, float)[:2], np.asarray(b, float)[:2]
        d = float(np.linalg.norm(b - a))
        n = max(2, math.ceil(d / (0.5 * self.resolution_m)))
        t = np.linspace(0.0, max(0.0, 1.0 - stop_short_m / max(d, 1e-9)), n)
        return bool(np.all(self.distance_to_occupied(a[None] + t[:, None] * (b - a)[None]) > 0.0))

    def distance_to_occupied(self, xy: NDArray[np.floating]) -> NDArray[np.float64]:
        """Distance [m] from each site point ``xy`` (N, 2) to the nearest occupied cell, to the
        cell: the distance from the centre of the cell the point lies in (infinite outside the
        map, where nothing is known to stand)."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        ox, oy, oyaw = self.origin
        c, s = math.cos(oyaw), math.sin(oyaw)
        dx, dy = p[:, 0] - ox, p[:, 1] - oy
        col = np.floor((c * dx + s * dy) / self.resolution_m).astype(np.int64)
        row = np.floor((-s * dx + c * dy) / self.resolution_m).astype(np.int64)
        rows, cols = self.shape
        inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
        out = np.full(len(p), np.inf)
        out[inside] = self._distance_field[row[inside], col[inside]]
        return out


def _field(doc: dict[str, Any], name: str, source: str, valid: str) -> Any:
    if name not in doc:
        raise SiteMapError(f"site map {source}: field {name!r} is missing; {valid}")
    return doc[name]


def _number(
    doc: dict[str, Any], name: str, source: str, valid: str, default: float | None = None
) -> float:
    v = doc.get(name, default) if default is not None else _field(doc, name, source, valid)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise SiteMapError(f"site map {source}: {name} {v!r} is not valid; {valid}")
    return float(v)


def _read_pgm(path: Path) -> NDArray[np.uint8]:
    """An 8-bit grey image (PGM, or any format Pillow reads as greyscale)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            if im.mode not in ("L", "1", "P", "LA", "RGB", "RGBA", "I", "I;16"):
                raise SiteMapError(
                    f"site map image {path}: mode {im.mode!r} is not valid; use an 8-bit grey PGM"
                )
            if im.width * im.height > MAX_MAP_PIXELS:
                raise SiteMapError(
                    f"site map image {path}: {im.width} x {im.height} pixels is too large "
                    f"(at most {MAX_MAP_PIXELS})"
                )
            return np.asarray(im.convert("L"), dtype=np.uint8)
    except FileNotFoundError:
        raise SiteMapError(f"site map image {path} does not exist") from None
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise SiteMapError(f"site map image {path} is not a readable PGM image: {exc}") from None


def load_site_map(yaml_path: str | Path) -> SiteMap:
    """Read a map_server YAML and its image, refusing anything malformed with the field and
    what is valid."""
    path = Path(yaml_path)
    source = str(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SiteMapError(f"site map {source} does not exist") from None
    except OSError as exc:
        raise SiteMapError(f"site map {source} cannot be read: {exc}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise SiteMapError(f"site map {source} is not valid YAML{where}: {exc}") from None
    if not isinstance(doc, dict):
        raise SiteMapError(
            f"site map {source} is a {type(doc).__name__}; it must be a mapping with image, "
            "resolution, origin, negate, occupied_thresh, free_thresh"
        )
    known = {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"}
    extra = sorted(set(doc) - known)
    if extra:
        raise SiteMapError(
            f"site map {source}: unknown field(s) {extra}; valid are {sorted(known)}"
        )
    image = _field(doc, "image", source, "give the image file's path relative to the YAML")
    if not isinstance(image, str) or not image:
        raise SiteMapError(f"site map {source}: image {image!r} is not valid; give a file name")
    res = _number(doc, "resolution", source, "use metres per pixel in (0, 1]")
    if not (0.0 < res <= 1.0):
        raise SiteMapError(f"site map {source}: resolution {res} is not valid; use (0, 1] m/pixel")
    origin = _field(doc, "origin", source, "use [x, y, yaw] of the lower-left pixel [m, m, rad]")
    if (
        not isinstance(origin, list)
        or len(origin) != 3
        or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in origin
        )
    ):
        raise SiteMapError(
            f"site map {source}: origin {origin!r} is not valid; use [x, y, yaw] of the "
            "lower-left pixel [m, m, rad]"
        )
    negate = doc.get("negate", 0)
    if negate not in (0, 1) or isinstance(negate, float):
        raise SiteMapError(f"site map {source}: negate {negate!r} is not valid; use 0 or 1")
    occ_t = _number(doc, "occupied_thresh", source, "use a probability in (0, 1]", 0.65)
    free_t = _number(doc, "free_thresh", source, "use a probability in [0, 1)", 0.25)
    if not (0.0 <= free_t < occ_t <= 1.0):
        raise SiteMapError(
            f"site map {source}: free_thresh {free_t} and occupied_thresh {occ_t} are not "
            "valid; use 0 <= free_thresh < occupied_thresh <= 1"
        )
    mode = doc.get("mode", "trinary")
    if mode not in MAP_MODES:
        raise SiteMapError(f"site map {source}: mode {mode!r} is not valid; use one of {MAP_MODES}")
    pixels = _read_pgm(path.parent / image)
    if pixels.ndim != 2 or min(pixels.shape) < 2:
        raise SiteMapError(
            f"site map image {path.parent / image}: shape {pixels.shape} is not valid; "
            "it must be at least 2 x 2 pixels"
        )
    v = pixels.astype(np.float64)
    p = v / 255.0 if negate else (255.0 - v) / 255.0
    cells = np.full(pixels.shape, Cell.UNKNOWN, dtype=np.int8)
    cells[p > occ_t] = Cell.OCCUPIED
    cells[p < free_t] = Cell.FREE
    ox, oy, oyaw = (float(x) for x in origin)
    return SiteMap(np.ascontiguousarray(cells[::-1]), res, (ox, oy, oyaw), source)


def save_site_map(site_map: SiteMap, yaml_path: str | Path) -> Path:
    """Write ``yaml_path`` and the PGM beside it (same stem), as map_saver does."""
    from PIL import Image

    path = Path(yaml_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image = path.with_suffix(".pgm")
    pixels = np.full(site_map.shape, PGM_UNKNOWN, dtype=np.uint8)
    pixels[site_map.cells == Cell.OCCUPIED] = PGM_OCCUPIED
    pixels[site_map.cells == Cell.FREE] = PGM_FREE
    Image.fromarray(np.ascontiguousarray(pixels[::-1]), mode="L").save(image, format="PPM")
    doc = {
        "image": image.name,
        "mode": "trinary",
        "resolution": site_map.resolution_m,
        "origin": [float(v) for v in site_map.origin],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,  # map_saver's: its unknown grey (205) reads as unknown
    }
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path
