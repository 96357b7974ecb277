"""Demo scenarios: the box, the goal and the robots' start poses, given or drawn from a seed.

Ranges that every scenario stays in (a 6 x 6 m arena): box length 0.30-0.70 m, width
0.25-0.50 m, height 0.15-0.40 m; mass 0.6-2.0 kg (always over one arm's 0.5 kg payload); any box
yaw; goals at least 1 m from the start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from common.errors import InvalidInputError
from common.messages import GraspStrategy
from sim.world_config import BoxConfig, BoxPose, Pose2D, RobotConfig, WorldConfig, load_world

ARENA_M = 6.0
BOX_LENGTH_M = (0.30, 0.70)
BOX_WIDTH_M = (0.25, 0.50)
BOX_HEIGHT_M = (0.15, 0.40)
BOX_MASS_KG = (0.6, 2.0)
MIN_GOAL_DISTANCE_M = 1.0
# Box centres stay this far inside the walls, so two robots fit round the box at either end.
BOX_MARGIN_M = 1.3
ROBOT_MARGIN_M = 0.45
OBJECT_ID = "box1"
SITES = ("thesis", "lab", "warehouse")
# The carriers' bases: both omnidirectional (Dingo-O), both differential (Dingo-D), or one of each
# (d1 omni, d2 differential).
BaseChoice = Literal["omni", "differential", "mixed"]
BASE_CHOICES: tuple[str, ...] = get_args(BaseChoice)
# A site's box and goal stay this far inside its walls [m].
SITE_MARGIN_M = 0.5
# Each site's own task (site_scenario): the box where its world file puts it, carried to here,
# through the lab's partition opening / down the warehouse's cross-aisle.
SITE_GOALS: dict[str, tuple[float, float, float]] = {
    "lab": (2.0, -0.4, 0.0),
    "warehouse": (0.5, 2.2, 1.5708),
}


@dataclass(frozen=True)
class Scenario:
    box_size: tuple[float, float, float] = (0.5, 0.35, 0.25)
    box_mass_kg: float = 1.2
    box_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y, yaw
    goal: tuple[float, float, float] = (1.2, 0.6, 0.5)
    strategy: GraspStrategy = "flat"
    seed: int = 0
    starts: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    # The world: "thesis" (the open 6 x 6 m arena) or a site's world file (sim/worlds), whose
    # walls and obstacles stay and whose robots start at ``starts`` (its own starts if empty).
    site: str = "thesis"
    base: BaseChoice = "omni"

    def check(self) -> Scenario:
        L, W, H = self.box_size
        for name, v, (lo, hi) in (
            ("length", L, BOX_LENGTH_M),
            ("width", W, BOX_WIDTH_M),
            ("height", H, BOX_HEIGHT_M),
        ):
            if not lo - 1e-9 <= v <= hi + 1e-9:
                raise InvalidInputError(f"box {name} {v} m is not valid: use {lo}-{hi} m")
        if W > L:
            raise InvalidInputError(f"box width {W} m is longer than its length {L} m: give L >= W")
        lo, hi = BOX_MASS_KG
        if not lo <= self.box_mass_kg <= hi:
            raise InvalidInputError(
                f"box mass {self.box_mass_kg} kg is not valid: use {lo}-{hi} kg"
            )
        if self.site not in SITES:
            raise InvalidInputError(f"site {self.site!r} is not valid: use one of {SITES}")
        if self.site == "thesis":
            lim = ARENA_M / 2 - BOX_MARGIN_M
            for what, (x, y, _yaw) in (("box pose", self.box_pose), ("goal", self.goal)):
                if abs(x) > lim or abs(y) > lim:
                    raise InvalidInputError(
                        f"{what} ({x}, {y}) is not valid: keep |x|, |y| <= {lim:.1f} m in the 6 x 6 m arena"
                    )
        else:
            arena = load_world(self.site).arena.size_m
            hx, hy = arena[0] / 2 - SITE_MARGIN_M, arena[1] / 2 - SITE_MARGIN_M
            for what, (x, y, _yaw) in (("box pose", self.box_pose), ("goal", self.goal)):
                if abs(x) > hx or abs(y) > hy:
                    raise InvalidInputError(
                        f"{what} ({x}, {y}) is not valid: keep |x| <= {hx:.1f} m and |y| <= "
                        f"{hy:.1f} m on the {arena[0]:g} x {arena[1]:g} m site {self.site!r}"
                    )
        d = math.hypot(self.goal[0] - self.box_pose[0], self.goal[1] - self.box_pose[1])
        if d < MIN_GOAL_DISTANCE_M:
            raise InvalidInputError(
                f"goal is {d:.2f} m from the box; it must be at least {MIN_GOAL_DISTANCE_M} m away"
            )
        if self.base not in BASE_CHOICES:
            raise InvalidInputError(f"base {self.base!r} is not valid: use one of {BASE_CHOICES}")
        if self.strategy not in ("flat", "two-finger"):
            raise InvalidInputError(
                f"strategy {self.strategy!r} is not valid: use flat or two-finger"
            )
        return self


def _standoff(
    box: tuple[float, float, float], size: tuple[float, float, float], angle: float, dist: float
) -> tuple[float, float, float]:
    """A start pose ``dist`` from the box centre in world direction ``angle``, facing the box."""
    x = box[0] + dist * math.cos(angle)
    y = box[1] + dist * math.sin(angle)
    return (x, y, math.atan2(box[1] - y, box[0] - x))


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def default_starts(
    box_pose: tuple[float, float, float],
    goal: tuple[float, float, float],
    size: tuple[float, float, float],
    rng: np.random.Generator | None = None,
) -> dict[str, tuple[float, float, float]]:
    """Start poses: d1 and d2 about 1.6-1.9 m from the box on either side of its long axis (where
    the flat grasp's faces are); d3 and d4, sensors only, watching the box from 1.8-2.4 m at the
    places farthest from the other robots and from the carry path to the goal."""
    jitter = (lambda s: float(rng.uniform(-s, s))) if rng is not None else (lambda s: 0.0)
    yaw = box_pose[2]
    lim = ARENA_M / 2 - ROBOT_MARGIN_M
    starts = {
        "d1": _standoff(box_pose, size, yaw + math.pi / 2 + jitter(0.4), 1.75 + jitter(0.15)),
        "d2": _standoff(box_pose, size, yaw - math.pi / 2 + jitter(0.4), 1.75 + jitter(0.15)),
    }
    box_xy, goal_xy = np.array(box_pose[:2]), np.array(goal[:2])
    # The sensors-only robots look at the box along its diagonals, where the lidar sees two
    # faces (an L): that gives the box's pose and both horizontal sides in one sweep.
    for rid in ("d3", "d4"):
        best: tuple[float, tuple[float, float, float]] | None = None
        for k in range(4):
            for offset in (0.0, -0.15, 0.15):
                for dist in (1.8, 2.1, 2.4):
                    cand = _standoff(
                        box_pose, size, yaw + math.pi / 4 + k * math.pi / 2 + offset, dist
                    )
                    p = np.array(cand[:2])
                    if np.max(np.abs(p)) > lim:
                        continue
                    clearance = min(
                        min(float(np.linalg.norm(p - np.array(o[:2]))) for o in starts.values())
                        - 0.9,
                        _segment_distance(p, box_xy, goal_xy) - 1.2,
                    ) - 0.1 * abs(offset)
                    if best is None or clearance > best[0]:
                        best = (clearance, cand)
        assert best is not None
        starts[rid] = best[1]
    return {
        k: (float(np.clip(x, -lim, lim)), float(np.clip(y, -lim, lim)), th)
        for k, (x, y, th) in starts.items()
    }


def draw_box_size(rng: np.random.Generator) -> tuple[float, float, float]:
    """A box's length, width (never above its length) and height [m], in the ranges."""
    L = float(rng.uniform(*BOX_LENGTH_M))
    W = float(rng.uniform(BOX_WIDTH_M[0], min(BOX_WIDTH_M[1], L)))
    H = float(rng.uniform(*BOX_HEIGHT_M))
    return L, W, H


def random_scenario(seed: int, strategy: GraspStrategy = "flat") -> Scenario:
    rng = np.random.default_rng(seed)
    L, W, H = draw_box_size(rng)
    lim = ARENA_M / 2 - BOX_MARGIN_M
    box = (
        float(rng.uniform(-lim, lim) * 0.5),
        float(rng.uniform(-lim, lim) * 0.5),
        float(rng.uniform(-math.pi, math.pi)),
    )
    for _ in range(1000):
        goal = (
            float(rng.uniform(-lim, lim)),
            float(rng.uniform(-lim, lim)),
            float(rng.uniform(-math.pi, math.pi)),
        )
        d = math.hypot(goal[0] - box[0], goal[1] - box[1])
        if MIN_GOAL_DISTANCE_M <= d <= 2.5:
            break
    size = (round(L, 3), round(W, 3), round(H, 3))
    return Scenario(
        box_size=size,
        box_mass_kg=round(float(rng.uniform(*BOX_MASS_KG)), 3),
        box_pose=box,
        goal=goal,
        strategy=strategy,
        seed=seed,
        starts=default_starts(box, goal, size, rng),
    ).check()


def site_scenario(site: str, strategy: GraspStrategy = "flat") -> Scenario:
    """A site's own task: its world file's box, robots where the file starts them, and the
    site's goal (``SITE_GOALS``), across its obstacles."""
    if site == "thesis":
        return Scenario(strategy=strategy).check()
    cfg = load_world(site)
    box = next(b for b in cfg.boxes if b.name == OBJECT_ID)
    L, W, H = box.size
    return Scenario(
        box_size=(L, W, H),
        box_mass_kg=box.mass_kg,
        box_pose=(box.pose.x, box.pose.y, box.pose.yaw),
        goal=SITE_GOALS[site],
        strategy=strategy,
        starts={r.id: (r.start.x, r.start.y, r.start.yaw) for r in cfg.robots},
        site=site,
    ).check()


def carrier_base(choice: BaseChoice, index: int) -> Literal["omni", "differential"]:
    """The base kind of the ``index``-th arm robot (0 for d1) under a scenario's base choice."""
    if choice == "mixed":
        return "omni" if index % 2 == 0 else "differential"
    return choice


def _with_bases(robots: list[RobotConfig], choice: BaseChoice) -> list[RobotConfig]:
    arms = [r.id for r in robots if r.variant == "arm"]
    return [
        r.model_copy(update={"base": carrier_base(choice, arms.index(r.id))})
        if r.variant == "arm"
        else r
        for r in robots
    ]


def world_for(s: Scenario) -> WorldConfig:
    if s.site != "thesis":
        return _site_world_for(s)
    starts = s.starts or default_starts(s.box_pose, s.goal, s.box_size)
    robots = [
        RobotConfig(
            id=rid,
            variant="arm" if rid in ("d1", "d2") else "sensors",
            start=Pose2D(x=x, y=y, yaw=yaw),
        )
        for rid, (x, y, yaw) in sorted(starts.items())
    ]
    return WorldConfig(
        name=f"demo-{s.seed}",
        robots=_with_bases(robots, s.base),
        boxes=[_box_config(s)],
        seed=s.seed,
    )


def _box_config(s: Scenario) -> BoxConfig:
    return BoxConfig(
        name=OBJECT_ID,
        size=s.box_size,
        mass_kg=s.box_mass_kg,
        pose=BoxPose(x=s.box_pose[0], y=s.box_pose[1], yaw=s.box_pose[2]),
        friction=0.6,
    )


def _site_world_for(s: Scenario) -> WorldConfig:
    """The site's world with the scenario's box and the robots at its starts."""
    cfg = load_world(s.site)
    robots = [
        r.model_copy(update={"start": Pose2D(x=p[0], y=p[1], yaw=p[2])})
        if (p := s.starts.get(r.id)) is not None
        else r
        for r in cfg.robots
    ]
    return cfg.model_copy(
        update={
            "name": f"{s.site}-{s.seed}",
            "robots": _with_bases(robots, s.base),
            "boxes": [_box_config(s)],
            "seed": s.seed,
        }
    )
