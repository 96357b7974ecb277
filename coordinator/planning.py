"""Global planning in SE(2) with OMPL (pure: no transport): a single robot's transit and a team
carrying a box, as one rigid body, around the static obstacles of the site map.

A *footprint* is a set of rectangles fixed to a body frame. A robot's is its base
(:data:`common.footprint.FOOTPRINT_HALF_M`); a carrying team's is the box, each carrier's base
at its stance round the box and the arm's corridor from each base to the box
(:func:`team_footprint`), so a long team turns to pass a narrow passage. A pose ``(x, y, yaw)``
[m, m, rad] is that frame's in the site.

Collision checking reads the site map's distance field
(:meth:`common.site_map.SiteMap.distance_to_occupied`) at points on a grid over each rectangle.
A pose is valid when every point's distance exceeds the margin plus a slack that makes the test
conservative: the grid's covering radius (no point of a rectangle lies farther than it from a
sample) and the field's own error (it measures between cell centres). Cells of unknown
occupancy count as free, as they do for the MPC's barrier; a site's walls close it. OMPL asks
for a whole motion at once (a ``MotionValidator`` whose ``checkMotion`` is one compiled call):
the end first, then from the start on, each step as long as the clearance to spare allows (so
nothing is passed in between) and ``check_step_m`` where less is to spare.

The planner is OMPL's BIT* (batch informed trees, asymptotically optimal for the path's
length) on ``SE2StateSpace``, followed by OMPL's path simplification. Each batch adds
``samples_per_batch`` samples, drawn from the ellipse of states that could still shorten the
best path once there is one, so the search leaves a homotopy class that cannot win, such as
the long way round a row of shelves. A query answers once it has a path and its ``batches``
are done: counted, not timed, so the same query gives the same path on any machine;
``time_budget_s`` bounds the search, and a query cut short by it depends on the machine's
speed. The yaw's weight in the state distance is the footprint's radius, so the length
bounds how far any point of the body moves: the path is the shortest in that sense (turning a
long team costs its sweep). Each query seeds OMPL's random number generator (``seed``) before
it builds its planner.

A goal the team cannot reach is answered at once when the map proves it: the body's origin
must keep the radius of the disc its footprint always contains from every obstacle, so a goal
in another connected part of the free space of that radius (behind a closed wall) has no path,
whatever the planner samples. Otherwise the planner searches until ``time_budget_s``.
"""

from __future__ import annotations

import enum
import functools
import gc
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import ComanipError, InvalidInputError
from common.footprint import FOOTPRINT_HALF_M
from common.se3 import wrap_angle
from common.site_map import SiteMap

Array = NDArray[np.float64]

#: Width [m] of the corridor kept clear from each carrier's base centre to the box's centre:
#: the Gen3 Lite's links (about 9 cm across) and the gripper holding the box.
ARM_CORRIDOR_M = 0.20
PLANNER_NAME = "BIT* + PathSimplifier"


class PlanFailureReason(enum.StrEnum):
    """Why a query has no path."""

    OUTSIDE_MAP = "outside_map"
    START_IN_COLLISION = "start_in_collision"
    GOAL_IN_COLLISION = "goal_in_collision"
    NO_PATH = "no_path"


class UnreachableGoalError(ComanipError):
    """A goal the footprint cannot reach on the site map (the failure in :attr:`failure`)."""

    def __init__(self, failure: PlanningFailure, what: str) -> None:
        super().__init__(f"{what}: {failure.detail}")
        self.failure = failure


@dataclass(frozen=True)
class PlanningSettings:
    """One query's settings: the clearance kept from static obstacles ``margin_m`` [m]; the
    planner's work ``batches`` (BIT*'s batches of ``samples_per_batch`` samples: after them it
    answers with its best path, once it has one) and ``time_budget_s`` [s], the most a query
    searches and simplifies whatever it has by then; the ``seed`` of OMPL's random numbers;
    the spacing of the footprint's check points ``sample_spacing_m`` [m], the motion check's
    ``check_step_m`` [m] (the most any point of the body moves between two checked poses
    where the clearance has less than that to spare) and the spacing of the returned path's
    poses ``path_step_m`` [m] (of the body's farthest point). :data:`TRANSIT_SETTINGS` are a
    single robot's."""

    margin_m: float = 0.05
    #: The clearance kept where there is room for it [m] (no more than the start and the goal
    #: have): out of the reach of the MPC's static barrier, which pushes a base off a path
    #: nearer than that; a path through narrower gaps keeps ``margin_m``.
    room_m: float = 0.0
    #: A planned path's corners rounded over about this much of the body's travel [m]: a
    #: follower's velocity turns over that distance, not all at once at a vertex (a team's
    #: bases would jolt the box in their pads).
    corner_m: float = 0.4
    batches: int = 12
    samples_per_batch: int = 100
    time_budget_s: float = 0.3
    seed: int = 1
    sample_spacing_m: float = 0.05
    check_step_m: float = 0.02
    path_step_m: float = 0.05

    def __post_init__(self) -> None:
        for name in ("margin_m", "room_m", "corner_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 2.0):
                raise InvalidInputError(f"{name} = {v} is not valid: use [0, 2] m")
        if not (0 < self.time_budget_s <= 1.0):
            raise InvalidInputError(
                f"time_budget_s = {self.time_budget_s} is not valid: use (0, 1] s (planning "
                "answers within 1 s)"
            )
        for name, hi in (("batches", 10_000_000), ("samples_per_batch", 100_000)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not (1 <= v <= hi):
                raise InvalidInputError(f"{name} = {v!r} is not valid: use an integer in 1-{hi}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 1:
            raise InvalidInputError(f"seed = {self.seed!r} is not valid: use an integer >= 1")
        for name in ("sample_spacing_m", "check_step_m", "path_step_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.001 <= v <= 0.5):
                raise InvalidInputError(f"{name} = {v} is not valid: use [0.001, 0.5] m")


# --- footprints ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Rect:
    """A rectangle of half extents ``half_m`` (along, across) centred at ``pose`` (x, y, yaw)
    in a body frame [m, m, rad]."""

    pose: tuple[float, float, float]
    half_m: tuple[float, float]

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in self.pose) or not all(
            math.isfinite(h) and h > 0 for h in self.half_m
        ):
            raise InvalidInputError(
                f"rectangle at {self.pose} with half extents {self.half_m} is not valid: give "
                "a finite pose and half extents > 0 [m]"
            )

    def corners(self) -> Array:
        x, y, yaw = self.pose
        hl, hw = self.half_m
        c, s = math.cos(yaw), math.sin(yaw)
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        return local @ np.array([[c, s], [-s, c]]) + (x, y)

    def grid(self, spacing_m: float) -> Array:
        """Points (N, 2) in the body frame on a grid over the rectangle, edges included, no
        two neighbours farther apart than ``spacing_m`` along either side."""
        hl, hw = self.half_m
        u = np.linspace(-hl, hl, max(2, math.ceil(2 * hl / spacing_m) + 1))
        v = np.linspace(-hw, hw, max(2, math.ceil(2 * hw / spacing_m) + 1))
        U, V = np.meshgrid(u, v)
        x, y, yaw = self.pose
        c, s = math.cos(yaw), math.sin(yaw)
        return np.column_stack(
            (x + c * U.ravel() - s * V.ravel(), y + s * U.ravel() + c * V.ravel())
        )


@dataclass(frozen=True)
class Footprint:
    """Rectangles fixed to one body frame: what must keep clear of the static obstacles."""

    rects: tuple[Rect, ...]

    def __post_init__(self) -> None:
        if not self.rects:
            raise InvalidInputError("a footprint needs at least one rectangle")

    @property
    def radius_m(self) -> float:
        """The farthest any point of the footprint lies from the body's origin [m]."""
        return float(max(np.linalg.norm(r.corners(), axis=1).max() for r in self.rects))

    @property
    def inner_radius_m(self) -> float:
        """The radius [m] of a disc round the body's origin inside the footprint, whatever its
        pose (0 when no rectangle covers the origin)."""
        best = 0.0
        for r in self.rects:
            x, y, yaw = r.pose
            c, s = math.cos(yaw), math.sin(yaw)
            u, v = c * x + s * y, -s * x + c * y  # the origin's offset in the rectangle's axes
            du, dv = r.half_m[0] - abs(u), r.half_m[1] - abs(v)
            best = max(best, min(du, dv))
        return best

    def points(self, spacing_m: float) -> Array:
        return np.concatenate([r.grid(spacing_m) for r in self.rects])


def robot_footprint(half_m: tuple[float, float] = FOOTPRINT_HALF_M) -> Footprint:
    """A robot's base, in the base frame."""
    return Footprint((Rect((0.0, 0.0, 0.0), half_m),))


def _pose3(p: ArrayLike, what: str) -> tuple[float, float, float]:
    a = np.asarray(p, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InvalidInputError(
            f"{what} {np.asarray(p).tolist()} is not valid: give x, y [m], yaw [rad]"
        )
    return float(a[0]), float(a[1]), float(a[2])


def team_footprint(
    box_pose: ArrayLike,
    box_size_m: ArrayLike,
    base_poses: Mapping[str, ArrayLike],
    base_half_m: tuple[float, float] = FOOTPRINT_HALF_M,
    arm_corridor_m: float = ARM_CORRIDOR_M,
) -> Footprint:
    """A carrying team as one rigid body in the box's frame: the box of ``box_size_m``
    (length, width[, height]) at ``box_pose`` (x, y, yaw) in the site, each carrier's base at
    its site pose ``base_poses[rid]`` (x, y, yaw; its stance at the grasp) and, from each base
    centre to the box's centre, the arm's corridor ``arm_corridor_m`` wide."""
    bx, by, byaw = _pose3(box_pose, "box pose")
    size = np.asarray(box_size_m, dtype=float).reshape(-1)
    if size.shape[0] not in (2, 3) or not np.all(np.isfinite(size[:2]) & (size[:2] > 0)):
        raise InvalidInputError(
            f"box size {np.asarray(box_size_m).tolist()} is not valid: give length, width > 0 [m]"
        )
    if not base_poses:
        raise InvalidInputError("a team footprint needs the carriers' base poses; none given")
    rects = [Rect((0.0, 0.0, 0.0), (float(size[0]) / 2, float(size[1]) / 2))]
    c, s = math.cos(byaw), math.sin(byaw)
    for rid in sorted(base_poses):
        x, y, yaw = _pose3(base_poses[rid], f"base pose of {rid}")
        dx, dy = x - bx, y - by
        u, v = c * dx + s * dy, -s * dx + c * dy  # the base in the box's frame
        rects.append(Rect((u, v, yaw - byaw), base_half_m))
        reach = math.hypot(u, v)
        if reach > 1e-6:
            rects.append(Rect((u / 2, v / 2, math.atan2(v, u)), (reach / 2, arm_corridor_m / 2)))
    return Footprint(tuple(rects))


# --- collision checking ----------------------------------------------------------------------

#: Side [m] of the tiles the motion check groups a footprint's check points in: a tile far
#: enough from every obstacle is passed on its centre's distance alone.
TILE_M = 0.25


def _tiled(
    footprint: Footprint, spacing_m: float, tile_m: float
) -> tuple[Array, Array, NDArray[np.int64]]:
    """The footprint's check points (N, 2) in the body frame [m], tile by tile; each tile's
    centre and the farthest of its points from it (T, 3) [m]; where each tile's points start
    (T + 1). The tiles split each rectangle into parts no longer than ``tile_m`` a side."""
    groups: list[Array] = []
    for r in footprint.rects:
        pts = r.grid(spacing_m)
        x, y, yaw = r.pose
        c, s = math.cos(yaw), math.sin(yaw)
        u = c * (pts[:, 0] - x) + s * (pts[:, 1] - y)  # along the rectangle
        v = -s * (pts[:, 0] - x) + c * (pts[:, 1] - y)  # across it
        hl, hw = r.half_m
        nu, nv = max(1, math.ceil(2 * hl / tile_m)), max(1, math.ceil(2 * hw / tile_m))
        iu = np.minimum((u + hl) / (2 * hl) * nu, nu - 1).astype(int)
        iv = np.minimum((v + hw) / (2 * hw) * nv, nv - 1).astype(int)
        for key in np.unique(iu * nv + iv):
            groups.append(pts[iu * nv + iv == key])
    tiles = np.empty((len(groups), 3))
    for k, g in enumerate(groups):
        centre = (g.min(axis=0) + g.max(axis=0)) / 2
        tiles[k] = (*centre, np.max(np.hypot(*(g - centre).T)))
    starts = np.concatenate(([0], np.cumsum([len(g) for g in groups]))).astype(np.int64)
    return np.concatenate(groups), tiles, starts


class FootprintChecker:
    """A footprint's clearance from the site map's static obstacles at a pose, and along a
    motion."""

    def __init__(self, site_map: SiteMap, footprint: Footprint, spacing_m: float) -> None:
        from coordinator import planning_kernels

        self._kernels = planning_kernels
        self.site_map = site_map
        self.footprint = footprint
        res = site_map.resolution_m
        pts, tiles, starts = _tiled(footprint, spacing_m, TILE_M)
        self._radius_m = float(np.max(np.hypot(pts[:, 0], pts[:, 1])))
        # No point of a rectangle lies farther than half a grid step's diagonal from a sample;
        # the field measures from the sample's cell centre to an occupied cell's centre, each
        # up to half a cell's diagonal from the points they stand for.
        self.slack_m = spacing_m / math.sqrt(2) + res * math.sqrt(2)
        self._field = site_map.distance_field_m
        self._shape = site_map.shape
        ox, oy, oyaw = site_map.origin
        # The compiled checks' first arguments: the body's points and tiles in cells, the
        # field, the grid's frame.
        self._body = (
            pts / res,
            np.column_stack((tiles[:, :2] / res, tiles[:, 2])),
            starts,
            self._field,
            np.array([ox, oy, oyaw, res]),
        )

    def pose_test(self, required_m: float) -> Callable[[float, float, float], bool]:
        """``test(x, y, yaw)``: whether :meth:`clearance_m` at that pose exceeds
        ``required_m``, decided in one compiled call
        (:func:`coordinator.planning_kernels.pose_clear`) with exact shortcuts."""
        above = required_m + self.slack_m
        return functools.partial(self._kernels.pose_clear, *self._body, above, self._radius_m)

    def motion_test(
        self, required_m: float, step_m: float
    ) -> Callable[[float, float, float, float, float, float], bool]:
        """``test(x0, y0, yaw0, x1, y1, yaw1)``: whether the motion between the two poses (x,
        y linear, the yaw the short way round, as OMPL's SE(2) interpolates) keeps
        :meth:`clearance_m` above ``required_m`` at both ends and at every pose it checks in
        between, in one compiled call (:func:`coordinator.planning_kernels.motion_clear`).
        From a pose with ``free`` [m] of clearance to spare it moves on by ``free`` of the
        body's farthest point's travel, so the clearance holds all along; where less than
        ``step_m`` [m] is to spare it moves on by ``step_m``, and between two checked poses the
        clearance may dip by at most half of that."""
        above = required_m + self.slack_m
        return functools.partial(
            self._kernels.motion_clear, *self._body, above, self._radius_m, step_m
        )

    def clear(self, pose: Sequence[float], required_m: float) -> bool:
        """Whether :meth:`clearance_m` at ``pose`` exceeds ``required_m`` (:meth:`pose_test`)."""
        return bool(self.pose_test(required_m)(float(pose[0]), float(pose[1]), float(pose[2])))

    def motion_clear(
        self, a: Sequence[float], b: Sequence[float], required_m: float, step_m: float
    ) -> bool:
        """Whether the motion from pose ``a`` to pose ``b`` keeps :meth:`clearance_m` above
        ``required_m`` (:meth:`motion_test`)."""
        test = self.motion_test(required_m, step_m)
        return bool(test(*(float(v) for v in (*a[:3], *b[:3]))))

    def clearance_m(self, pose: Sequence[float]) -> float:
        """The footprint's clearance [m] at ``pose`` (x, y, yaw), to the conservative side (a
        negative value: it may touch an obstacle); infinite where no obstacle is known."""
        pts, _, _, field, frame = self._body
        c, s, tu, tv = self._kernels._placed(frame, float(pose[0]), float(pose[1]), float(pose[2]))
        return float(self._kernels.min_field(pts, field, c, s, tu, tv)) - self.slack_m

    def _origin_region(self, min_distance_m: float) -> tuple[NDArray[np.int32], int]:
        """Labels of the connected parts of the cells farther than ``min_distance_m`` from
        every obstacle (0: not such a cell), and their count."""
        from scipy import ndimage

        # 8-connected: a path may pass between two cells that touch at a corner.
        labels, n = ndimage.label(self._field > min_distance_m, structure=np.ones((3, 3)))
        return np.asarray(labels, dtype=np.int32), int(n)

    def cell_of(self, x: float, y: float) -> tuple[int, int] | None:
        ox, oy, oyaw = self.site_map.origin
        res = self.site_map.resolution_m
        co, so = math.cos(oyaw), math.sin(oyaw)
        col = math.floor((co * (x - ox) + so * (y - oy)) / res)
        row = math.floor((-so * (x - ox) + co * (y - oy)) / res)
        rows, cols = self._shape
        return (row, col) if 0 <= row < rows and 0 <= col < cols else None

    def disconnected(self, start: Sequence[float], goal: Sequence[float], margin_m: float) -> bool:
        """Whether the map proves ``goal`` out of reach from ``start``: their origins lie in
        different connected parts of the free space that the footprint's inner disc needs."""
        need = self.footprint.inner_radius_m + margin_m - self.site_map.resolution_m * math.sqrt(2)
        if need <= 0:
            return False
        a, b = self.cell_of(start[0], start[1]), self.cell_of(goal[0], goal[1])
        if a is None or b is None:
            return False
        labels, _ = self._origin_region(need)
        la, lb = int(labels[a]), int(labels[b])
        return la != 0 and lb != 0 and la != lb


# --- results ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SE2Path:
    """A planned path: poses (K, 3) of the body frame (x, y [m], yaw [rad], the yaw unwrapped
    from the start's), from the start to the goal exactly; its length in the plane
    ``length_m`` [m], the clearance it keeps ``margin_m`` [m] and the planning time
    ``plan_ms`` [ms]."""

    poses: Array
    length_m: float
    margin_m: float
    plan_ms: float
    planner: str = PLANNER_NAME
    # The straight motion from start to goal (x, y linear, the yaw the short way round) is
    # clear: no planner ran, and a follower may keep its own straight-line motion.
    straight: bool = False


@dataclass(frozen=True)
class PlanningFailure:
    """A query without a path: the ``reason`` and a sentence with the values behind it."""

    reason: PlanFailureReason
    detail: str
    plan_ms: float = 0.0


PlanResult = SE2Path | PlanningFailure


class _Query:
    """One query's checks as OMPL calls them, each one compiled call: a state's
    (:meth:`valid`), a motion's (the ``checkMotion`` of :func:`_motion_validator_class`), and
    the planner's termination condition (:meth:`stop`); with their counts."""

    def __init__(
        self,
        checker: FootprintChecker,
        required_m: float,
        step_m: float,
        batches: int,
        deadline_s: float,
        give_up: float = math.inf,
    ) -> None:
        self.pose_test = checker.pose_test(required_m)
        self.motion_test = checker.motion_test(required_m, step_m)
        self.batches = batches
        self.give_up = give_up
        self.deadline_s = deadline_s
        self.planner: Any = None  # OMPL's planner, once built
        self.poses = 0
        self.motions = 0
        self.count = 0

    def valid(self, st: Any) -> bool:  # an ompl.base.SE2StateType
        self.poses += 1
        return self.pose_test(st.getX(), st.getY(), st.getYaw())

    def stop(self) -> bool:
        """OMPL's termination condition, asked once per planner iteration: true once the
        planner has started its batch after ``batches`` (asked every 16 calls) with a path, or
        after ``give_up`` without one, and at ``deadline_s`` (``time.perf_counter``, read every
        64 calls) whatever it has. Counting the planner's work, not timing it, makes its answer
        the same on any machine."""
        self.count += 1
        if self.count & 63 == 0 and time.perf_counter() >= self.deadline_s:
            return True
        if self.count & 15 or self.planner.numBatches() <= self.batches:
            return False
        return math.isfinite(self.planner.bestCost().value()) or (
            self.planner.numBatches() > self.give_up
        )


@functools.cache
def _motion_validator_class() -> type:
    """An ``ompl.base.MotionValidator`` whose ``checkMotion`` is one call of
    :meth:`FootprintChecker.motion_test` (defined on first use: OMPL is imported only by a
    coordinator that plans)."""
    import ompl.base as ob

    class QueryMotionValidator(ob.MotionValidator):
        def __init__(self, si: object, query: _Query) -> None:
            super().__init__(si)
            self.query = query
            self.test = query.motion_test

        def checkMotion(self, a: Any, b: Any) -> bool:  # OMPL's name
            self.query.motions += 1
            return self.test(a.getX(), a.getY(), a.getYaw(), b.getX(), b.getY(), b.getYaw())

    return QueryMotionValidator


def _map_bounds(site_map: SiteMap) -> tuple[float, float, float, float]:
    rows, cols = site_map.shape
    corners = site_map.to_site(np.array([[0.0, 0.0], [0.0, cols], [rows, 0.0], [rows, cols]]))
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _fmt(p: Sequence[float]) -> str:
    return f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"


#: How much closer to the obstacles than its planned clearance a path's rounded corners may
#: come [m] (a corner cut short, as the planner's shortcuts leave them tangent to it).
ROUNDING_ALLOWANCE_M = 0.02
#: A path with room to spare is taken over the margin's when it is at most this much longer
#: (in the planner's metric, its turns counted).
ROOM_DETOUR = 0.10


def plan_se2(
    site_map: SiteMap,
    footprint: Footprint,
    start: ArrayLike,
    goal: ArrayLike,
    settings: PlanningSettings | None = None,
    what: str = "the footprint",
) -> PlanResult:
    """A collision-free path of ``footprint`` on ``site_map`` from ``start`` to ``goal``
    (x, y [m], yaw [rad]), or the failure and why. The clearance kept is ``room_m`` where
    there is room for it, else ``margin_m``, or the start's own where the start is closer
    than that (a robot parked by a wall leaves); the path's corners rounded (``corner_m``)."""
    cfg = settings or PlanningSettings()
    s0, g0 = _pose3(start, "start pose"), _pose3(goal, "goal pose")
    t0 = time.perf_counter()

    def ms() -> float:
        return (time.perf_counter() - t0) * 1e3

    x_lo, y_lo, x_hi, y_hi = _map_bounds(site_map)
    for name, p in (("start", s0), ("goal", g0)):
        if not (x_lo <= p[0] <= x_hi and y_lo <= p[1] <= y_hi):
            return PlanningFailure(
                PlanFailureReason.OUTSIDE_MAP,
                f"the {name} {_fmt(p)} is outside the site map {site_map.source} "
                f"(x in [{x_lo:.2f}, {x_hi:.2f}], y in [{y_lo:.2f}, {y_hi:.2f}] m)",
                ms(),
            )
    checker = FootprintChecker(site_map, footprint, cfg.sample_spacing_m)
    c_start = checker.clearance_m(s0)
    if c_start <= -checker.slack_m:
        return PlanningFailure(
            PlanFailureReason.START_IN_COLLISION,
            f"{what} at the start {_fmt(s0)} overlaps an obstacle of {site_map.source}",
            ms(),
        )
    required = min(cfg.margin_m, c_start - 1e-6)
    c_goal = checker.clearance_m(g0)
    if c_goal <= required:
        why = (
            "overlaps an obstacle"
            if c_goal <= -checker.slack_m
            else f"comes closer to an obstacle than the {max(required, 0.0):.2f} m clearance "
            f"needed (it keeps {max(c_goal, 0.0):.2f} m for certain)"
        )
        return PlanningFailure(
            PlanFailureReason.GOAL_IN_COLLISION,
            f"{what} at the goal {_fmt(g0)} {why} on {site_map.source}",
            ms(),
        )
    if checker.disconnected(s0, g0, max(required, 0.0)):
        return PlanningFailure(
            PlanFailureReason.NO_PATH,
            f"no path for {what} from {_fmt(s0)} to {_fmt(g0)} on {site_map.source}: the goal "
            "lies in a part of the site closed off from the start (no gap wide enough)",
            ms(),
        )
    radius = max(footprint.radius_m, 1e-3)
    # One time budget for the query, both searches in it, from when the checks are loaded.
    checker.motion_clear(s0, s0, required, cfg.check_step_m)
    deadline = time.perf_counter() + cfg.time_budget_s
    tight, why = _search(site_map, checker, s0, g0, required, required, cfg, radius, deadline)
    if tight is None:
        return PlanningFailure(
            PlanFailureReason.NO_PATH,
            f"no path for {what} from {_fmt(s0)} to {_fmt(g0)} on {site_map.source} found "
            f"within {cfg.time_budget_s:.2f} s ({why})",
            ms(),
        )
    # Room to spare where the start, the goal and the gaps between have it, on a path about as
    # short: a second search, only for a path that comes nearer than that.
    roomy = min(cfg.room_m, c_start - 1e-6, c_goal - 1e-6)
    if roomy > tight.margin_m + ROUNDING_ALLOWANCE_M and not checker.disconnected(s0, g0, roomy):
        # A search for room to spare that has no path within its batches gives up: its
        # batches grow ever dearer where the room is scarce (one of 1.3 s in the warehouse).
        spare, _ = _search(
            site_map, checker, s0, g0, roomy, required, cfg, radius, deadline, cfg.batches
        )
        if (
            spare is not None
            and _travel_m(spare.poses, radius)
            <= (1.0 + ROOM_DETOUR) * _travel_m(tight.poses, radius) + 1e-6
        ):
            tight = spare
    return replace(tight, plan_ms=ms())


def _travel_m(poses: Array, radius: float) -> float:
    """The length of ``poses`` (K, 3) in the planner's metric: the yaw weighed by the body's
    ``radius`` [m] (a path that spins its body round is not short for being short in x, y)."""
    d = np.diff(poses, axis=0)
    return float(np.sum(np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + (radius * d[:, 2]) ** 2)))


def _search(
    site_map: SiteMap,
    checker: FootprintChecker,
    s0: tuple[float, float, float],
    g0: tuple[float, float, float],
    level: float,
    required: float,
    cfg: PlanningSettings,
    radius: float,
    deadline_s: float,
    give_up: float = math.inf,
) -> tuple[SE2Path | None, str]:
    """A path keeping ``level`` [m] (its rounded corners ``ROUNDING_ALLOWANCE_M`` less, never
    less than ``required``): the straight motion if it keeps it, else BIT*'s; None and what
    OMPL said without one."""
    line = _straight(s0, g0, cfg.check_step_m, radius)
    if all(checker.clear(p, level) for p in line):
        # The shortest path is clear: nothing to plan round.
        length = float(math.hypot(g0[0] - s0[0], g0[1] - s0[1]))
        return SE2Path(line, length, max(level, 0.0), 0.0, straight=True), ""
    best, why = _bitstar(site_map, checker, s0, g0, level, cfg, radius, deadline_s, give_up)
    if best is None:
        return None, why
    poses = _round_corners(best, checker, max(required, level - ROUNDING_ALLOWANCE_M), cfg, radius)
    poses[:, 2] = np.unwrap(poses[:, 2])
    poses[:, 2] += s0[2] - poses[0, 2]
    length = float(np.sum(np.hypot(*np.diff(poses[:, :2], axis=0).T)))
    kept = min(level, min(checker.clearance_m(p) for p in poses))
    return SE2Path(poses, length, max(kept, required, 0.0), 0.0), why


def _bitstar(
    site_map: SiteMap,
    checker: FootprintChecker,
    s0: tuple[float, float, float],
    g0: tuple[float, float, float],
    required: float,
    cfg: PlanningSettings,
    radius: float,
    deadline_s: float,
    give_up: float,
) -> tuple[Array | None, str]:
    """BIT*'s simplified path (K, 3) keeping ``required`` [m], or None, and what OMPL said
    (it gives up past ``give_up`` batches without a path)."""
    import ompl.base as ob
    import ompl.geometric as og
    import ompl.util as ou

    x_lo, y_lo, x_hi, y_hi = _map_bounds(site_map)
    space = ob.SE2StateSpace()
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, x_lo)
    bounds.setLow(1, y_lo)
    bounds.setHigh(0, x_hi)
    bounds.setHigh(1, y_hi)
    space.setBounds(bounds)
    space.setSubspaceWeight(1, radius)  # yaw [rad] times radius: the farthest point's motion
    query = _Query(checker, required, cfg.check_step_m, cfg.batches, math.inf, give_up)
    # Seeding before anything of the query draws a number makes the query reproducible. OMPL
    # reports the reseed of a started generator as an error; here it is what is wanted.
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    collecting = gc.isenabled()
    try:
        ou.RNG.setSeed(cfg.seed)
        ss = og.SimpleSetup(space)
        ss.setStateValidityChecker(query.valid)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(cfg.check_step_m / space.getMaximumExtent())
        validator = _motion_validator_class()(si, query)
        si.setMotionValidator(validator)
        a, b = space.allocState(), space.allocState()
        a.setXY(s0[0], s0[1])
        a.setYaw(wrap_angle(s0[2]))  # SO(2)'s bounds are [-pi, pi)
        b.setXY(g0[0], g0[1])
        b.setYaw(wrap_angle(g0[2]))
        ss.setStartAndGoalStates(a, b)
        query.planner = og.BITstar(si)
        query.planner.setSamplesPerBatch(cfg.samples_per_batch)
        ss.setPlanner(query.planner)
        # The callbacks leave no cycles: the collector's passes over the process's heap, set
        # off by the wrappers they allocate, would cost more than the checks.
        gc.disable()
        query.deadline_s = deadline_s
        status = ss.solve(ob.PlannerTerminationCondition(query.stop))
        status_text = status.asString()
        best: Array | None = None
        if bool(status) and ss.haveExactSolutionPath():
            # Shortcutting and smoothing end by themselves well within the budget left.
            ss.simplifySolution(max(query.deadline_s - time.perf_counter(), 0.01))
            path = ss.getSolutionPath()
            path.interpolate(max(2, math.ceil(path.length() / cfg.path_step_m) + 1))
            best = np.array([(st.getX(), st.getY(), st.getYaw()) for st in path.getStates()])
    finally:
        query.planner = None  # OMPL's objects hold the validator, which holds the query
        if collecting:
            gc.enable()
        ou.setLogLevel(level)
    why = (
        f"OMPL at {required:.2f} m: {status_text.lower()}; {query.poses} poses and "
        f"{query.motions} motions checked"
    )
    return best, why


def _round_corners(
    poses: Array, checker: FootprintChecker, required: float, cfg: PlanningSettings, radius: float
) -> Array:
    """``poses`` (K, 3) with their corners rounded: resampled every ``path_step_m`` of the
    farthest body point's travel and smoothed by a Gaussian of about a quarter of
    ``corner_m``, the ends reflected through themselves so that they stay where they are;
    narrower where the rounded path would come closer than ``required`` [m] to an obstacle,
    and as planned where even a tenth of it would."""
    from scipy.ndimage import gaussian_filter1d

    p = poses.copy()
    p[:, 2] = np.unwrap(p[:, 2])
    step = np.diff(p, axis=0)
    travel = np.concatenate(
        [[0.0], np.cumsum(np.hypot(step[:, 0], step[:, 1]) + radius * np.abs(step[:, 2]))]
    )
    if cfg.corner_m <= 0.0 or travel[-1] <= 2 * cfg.path_step_m:
        return p
    n = max(3, math.ceil(travel[-1] / cfg.path_step_m) + 1)
    u = np.linspace(0.0, travel[-1], n)
    even = np.column_stack([np.interp(u, travel, p[:, i]) for i in range(3)])
    test = checker.motion_test(required, cfg.check_step_m)
    corner = cfg.corner_m
    while corner >= cfg.corner_m / 10:
        sigma = corner / 4 / (u[1] - u[0])
        pad = min(n - 1, math.ceil(4 * sigma))
        ext = np.vstack(
            [2 * even[0] - even[pad:0:-1], even, 2 * even[-1] - even[-2 : -pad - 2 : -1]]
        )
        smooth = gaussian_filter1d(ext, sigma, axis=0, mode="nearest")[pad : pad + n]
        smooth[0], smooth[-1] = even[0], even[-1]
        if all(test(*(float(v) for v in (*smooth[k], *smooth[k + 1]))) for k in range(n - 1)):
            return smooth
        corner /= 2
    return p


def _straight(
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    step_m: float,
    radius_m: float,
) -> Array:
    """Poses (K, 3) of the straight motion from ``start`` to ``goal``: x, y linear, the yaw
    the short way round, no body point moving more than ``step_m`` between two of them."""
    dyaw = wrap_angle(goal[2] - start[2])
    reach = max(math.hypot(goal[0] - start[0], goal[1] - start[1]), abs(dyaw) * radius_m)
    s = np.linspace(0.0, 1.0, max(2, math.ceil(reach / step_m) + 1))
    return np.column_stack(
        (
            start[0] + s * (goal[0] - start[0]),
            start[1] + s * (goal[1] - start[1]),
            start[2] + s * dyaw,
        )
    )


def remaining_path(
    path: ArrayLike | None, here: ArrayLike, goal: ArrayLike, step_m: float = 0.05
) -> Array:
    """The rest (K, 3) of a body's way to ``goal`` from ``here`` (x, y [m], yaw [rad]): ``path``
    from its pose nearest to ``here`` on, or without one the straight motion (poses about
    ``step_m`` apart)."""
    h = np.asarray(here, dtype=float).reshape(-1)[:3]
    if path is None:
        g = np.asarray(goal, dtype=float).reshape(-1)[:3]
        return _straight(
            (h[0], h[1], h[2]), (g[0], g[1], g[2]), step_m, math.hypot(*FOOTPRINT_HALF_M)
        )
    p = np.asarray(path, dtype=float)
    k = int(np.argmin(np.hypot(p[:, 0] - h[0], p[:, 1] - h[1])))
    return p[k:]


def prepare(site_map: SiteMap) -> None:
    """Do once what the first query would otherwise spend its budget on: the map's distance
    field, the checker's compilation (numba, cached on disk) and OMPL's import."""
    import ompl.geometric  # noqa: F401

    cfg = PlanningSettings()
    checker = FootprintChecker(site_map, robot_footprint(), cfg.sample_spacing_m)
    pose = (0.0, 0.0, 0.0)
    checker.clearance_m(pose)
    checker.clear(pose, cfg.margin_m)
    checker.motion_clear(pose, (0.1, 0.0, 0.1), cfg.margin_m, cfg.check_step_m)


# --- the two queries -------------------------------------------------------------------------


#: A single robot's transit: a small body, whose path BIT* has settled after a few batches
#: (on the warehouse's random transits, 4 batches come within 0.1 % of 12). Its corners are
#: not rounded: it carries nothing, and its last piece is the straight way into the stance its
#: bid chose, which the agent blends the arm's reach into (rounded, the base came in turning and
#: an arm carried ahead of it pressed down on the box twice in ten lab scenarios).
TRANSIT_SETTINGS = PlanningSettings(batches=4, corner_m=0.0)


def plan_transit(
    site_map: SiteMap,
    start: ArrayLike,
    goal: ArrayLike,
    settings: PlanningSettings | None = None,
    half_m: tuple[float, float] = FOOTPRINT_HALF_M,
) -> PlanResult:
    """A single robot's transit in SE(2) from ``start`` to its staging pose ``goal`` (x, y
    [m], yaw [rad]) for its base footprint of half extents ``half_m`` [m], with
    :data:`TRANSIT_SETTINGS` unless ``settings`` are given."""
    cfg = settings or TRANSIT_SETTINGS
    return plan_se2(site_map, robot_footprint(half_m), start, goal, cfg, "the robot")


def plan_team_carry(
    site_map: SiteMap,
    box_start: ArrayLike,
    box_goal: ArrayLike,
    box_size_m: ArrayLike,
    base_poses: Mapping[str, ArrayLike],
    settings: PlanningSettings | None = None,
) -> PlanResult:
    """The box's path in SE(2) from its lift pose ``box_start`` to its place pose ``box_goal``
    (x, y [m], yaw [rad]) for the team carrying it: the box of ``box_size_m`` with each
    carrier at its stance ``base_poses`` (site poses at the lift) held fixed to the box."""
    fp = team_footprint(box_start, box_size_m, base_poses)
    team = ", ".join(sorted(base_poses))
    return plan_se2(site_map, fp, box_start, box_goal, settings, f"the team ({team}) with the box")


def require_team_path(
    site_map: SiteMap,
    box_start: ArrayLike,
    box_goal: ArrayLike,
    box_size_m: ArrayLike,
    base_poses: Mapping[str, ArrayLike],
    settings: PlanningSettings | None = None,
) -> SE2Path:
    """:func:`plan_team_carry`, raising :class:`UnreachableGoalError` without a path."""
    res = plan_team_carry(site_map, box_start, box_goal, box_size_m, base_poses, settings)
    if isinstance(res, PlanningFailure):
        goal = [round(float(v), 3) for v in np.asarray(box_goal, float).reshape(-1)]
        raise UnreachableGoalError(res, f"goal {goal} cannot be reached ({res.reason})")
    return res
