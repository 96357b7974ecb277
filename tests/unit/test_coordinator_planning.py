"""The global planner (OMPL) over small synthetic occupancy grids and the lab's site map: a team
that turns to pass a 1.2 m gap, a goal behind a closed wall and one inside an obstacle refused
with their reasons, a robot's transit round a pillar, reproducible paths, bad input named."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from common.errors import InvalidInputError
from common.footprint import FOOTPRINT_HALF_M
from common.site_map import Cell, SiteMap, load_site_map
from coordinator.blockage import Blocker, with_blockers
from coordinator.planning import (
    ROUNDING_ALLOWANCE_M,
    TRANSIT_SETTINGS,
    FootprintChecker,
    PlanFailureReason,
    PlanningFailure,
    PlanningSettings,
    SE2Path,
    UnreachableGoalError,
    plan_team_carry,
    plan_transit,
    require_team_path,
    robot_footprint,
    team_footprint,
)

RES = 0.05
LAB = Path(__file__).resolve().parents[2] / "agents" / "sites" / "lab" / "map.yaml"
BOX = (0.6, 0.4)


def _room(size_m: tuple[float, float] = (8.0, 5.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A walled room centred on the origin: its free cells, and the cell centres' x, y."""
    nx, ny = round(size_m[0] / RES), round(size_m[1] / RES)
    cells = np.full((ny, nx), Cell.FREE, dtype=np.int8)
    cells[:2, :] = cells[-2:, :] = cells[:, :2] = cells[:, -2:] = Cell.OCCUPIED
    xs = -size_m[0] / 2 + (np.arange(nx) + 0.5) * RES
    ys = -size_m[1] / 2 + (np.arange(ny) + 0.5) * RES
    X, Y = np.meshgrid(xs, ys)
    return cells, X, Y


def _map(cells: np.ndarray, size_m: tuple[float, float] = (8.0, 5.0)) -> SiteMap:
    return SiteMap(cells, RES, (-size_m[0] / 2, -size_m[1] / 2, 0.0), source="synthetic")


def _partition(gap_m: float | None) -> SiteMap:
    """A room split by a wall across x = 0, 0.2 m thick, with one opening ``gap_m`` wide
    round y = 0 (None: closed)."""
    cells, X, Y = _room()
    wall = np.abs(X) < 0.1
    if gap_m is not None:
        wall &= np.abs(Y) > gap_m / 2
    cells[wall] = Cell.OCCUPIED
    return _map(cells)


def _team(box: tuple[float, float, float]) -> dict[str, tuple[float, float, float]]:
    """Two carriers at the box's short ends, 0.85 m from its centre, facing it."""
    x, y, yaw = box
    c, s = math.cos(yaw), math.sin(yaw)
    return {
        "d1": (x - 0.85 * c, y - 0.85 * s, yaw),
        "d2": (x + 0.85 * c, y + 0.85 * s, yaw + math.pi),
    }


def _every_pose_clear(site_map: SiteMap, footprint, path: SE2Path, margin_m: float) -> None:
    checker = FootprintChecker(site_map, footprint, PlanningSettings().sample_spacing_m)
    worst = min(checker.clearance_m(p) for p in path.poses)
    assert worst > margin_m - 1e-9, worst


def test_a_long_team_turns_to_pass_a_narrow_gap() -> None:
    site = _partition(1.2)
    start = (-2.2, 0.0, math.pi / 2)  # the team lies across the passage: 2.2 m long, 0.52 wide
    goal = (2.2, 0.0, math.pi / 2)
    bases = _team(start)
    res = plan_team_carry(site, start, goal, BOX, bases)
    assert isinstance(res, SE2Path), res
    np.testing.assert_allclose(res.poses[0], start, atol=1e-9)
    np.testing.assert_allclose(res.poses[-1, :2], goal[:2], atol=1e-9)
    assert math.isclose(math.sin(res.poses[-1, 2] - goal[2]), 0.0, abs_tol=1e-9)
    # In the opening the team has turned from across the passage towards along it (x): the
    # wall is thin, so it may pass at a slant, up to about 40 degrees off the passage's axis.
    in_gap = res.poses[np.abs(res.poses[:, 0]) < 0.1]
    assert len(in_gap) and np.all(np.abs(np.sin(in_gap[:, 2])) < 0.7), in_gap
    _every_pose_clear(site, team_footprint(start, BOX, bases), res, 0.05)
    assert res.margin_m == 0.05 and res.length_m >= 4.4


def test_the_same_query_gives_the_same_path() -> None:
    site = _partition(1.2)
    start, goal = (-2.2, 0.0, math.pi / 2), (2.2, 0.5, 0.0)
    a = plan_team_carry(site, start, goal, BOX, _team(start))
    b = plan_team_carry(site, start, goal, BOX, _team(start))
    assert isinstance(a, SE2Path) and isinstance(b, SE2Path)
    np.testing.assert_array_equal(a.poses, b.poses)
    c = plan_team_carry(site, start, goal, BOX, _team(start), PlanningSettings(seed=2))
    assert isinstance(c, SE2Path)


def test_a_goal_facing_west_at_yaw_pi_is_reached() -> None:
    # OMPL's SO(2) takes [-pi, pi): pi itself, and a yaw a turn away, are wrapped into it.
    site = _partition(1.2)
    for yaw in (math.pi, 3 * math.pi):
        res = plan_transit(site, (-2.2, 0.0, 0.0), (2.2, 0.0, yaw))
        assert isinstance(res, SE2Path), res
        assert math.cos(res.poses[-1, 2]) == pytest.approx(-1.0)
        assert res.poses[0, 2] == 0.0


def test_a_goal_behind_a_closed_wall_is_refused() -> None:
    site = _partition(None)
    start, goal = (-2.2, 0.0, 0.0), (2.2, 0.0, 0.0)
    res = plan_team_carry(site, start, goal, BOX, _team(start))
    assert isinstance(res, PlanningFailure)
    assert res.reason == PlanFailureReason.NO_PATH
    assert "closed off" in res.detail and "(2.20, 0.00, 0.00)" in res.detail
    # A gap narrower than the team is as closed to it; a single robot still fits through it.
    narrow = _partition(0.45)
    res = plan_team_carry(narrow, start, goal, BOX, _team(start))
    assert isinstance(res, PlanningFailure) and res.reason == PlanFailureReason.NO_PATH
    assert isinstance(plan_transit(_partition(1.0), start, goal), SE2Path)


def test_a_goal_inside_an_obstacle_is_refused() -> None:
    cells, X, Y = _room()
    cells[np.hypot(X - 2.0, Y) < 0.4] = Cell.OCCUPIED  # a column where the box should go
    site = _map(cells)
    start = (-2.0, 0.0, 0.0)
    res = plan_team_carry(site, start, (2.0, 0.0, 0.0), BOX, _team(start))
    assert isinstance(res, PlanningFailure)
    assert res.reason == PlanFailureReason.GOAL_IN_COLLISION
    assert "overlaps an obstacle" in res.detail and "the team (d1, d2) with the box" in res.detail
    # Beside the column, close but clear of it by less than the margin: refused, with figures.
    res = plan_team_carry(site, start, (2.0, 0.72, 0.0), BOX, _team(start))
    assert isinstance(res, PlanningFailure)
    assert res.reason == PlanFailureReason.GOAL_IN_COLLISION
    assert "clearance needed" in res.detail
    with pytest.raises(UnreachableGoalError, match=r"goal \[2.0, 0.0, 0.0\] cannot be reached"):
        require_team_path(site, start, (2.0, 0.0, 0.0), BOX, _team(start))


def test_a_robot_goes_round_a_pillar() -> None:
    cells, X, Y = _room((6.0, 4.0))
    cells[np.hypot(X, Y) < 0.3] = Cell.OCCUPIED
    site = _map(cells, (6.0, 4.0))
    start, goal = (-2.0, 0.0, 0.0), (2.0, 0.0, 0.0)
    fp = robot_footprint()
    checker = FootprintChecker(site, fp, PlanningSettings().sample_spacing_m)
    assert checker.clearance_m((0.0, 0.0, 0.0)) < 0  # the straight line runs into it
    res = plan_transit(site, start, goal)
    assert isinstance(res, SE2Path), res
    assert np.max(np.abs(res.poses[:, 1])) > 0.3 + FOOTPRINT_HALF_M[1]  # it went round
    _every_pose_clear(site, fp, res, 0.05)
    # Samples about path_step_m apart at the body's farthest point.
    step = np.hypot(*np.diff(res.poses[:, :2], axis=0).T) + fp.radius_m * np.abs(
        np.diff(res.poses[:, 2])
    )
    assert np.all(step <= 1.1 * PlanningSettings().path_step_m)


def test_a_start_by_a_wall_keeps_its_own_clearance_and_one_in_a_wall_is_refused() -> None:
    cells, _, _ = _room((6.0, 4.0))
    site = _map(cells, (6.0, 4.0))
    # 4 cm from the south wall's inner face (y = -1.9): under the margin, not touching.
    tight = (-2.0, -1.9 + FOOTPRINT_HALF_M[1] + 0.12, 0.0)
    res = plan_transit(site, tight, (2.0, 0.0, 0.0))
    assert isinstance(res, SE2Path), res
    assert 0.0 <= res.margin_m < 0.05
    res = plan_transit(site, (-2.0, -1.95, 0.0), (2.0, 0.0, 0.0))
    assert isinstance(res, PlanningFailure)
    assert res.reason == PlanFailureReason.START_IN_COLLISION
    res = plan_transit(site, (-2.0, 0.0, 0.0), (9.0, 0.0, 0.0))
    assert isinstance(res, PlanningFailure) and res.reason == PlanFailureReason.OUTSIDE_MAP
    assert "x in [-3.00, 3.00]" in res.detail


def test_the_lab_team_carries_the_box_through_the_partitions_opening() -> None:
    lab = load_site_map(LAB)
    start = (-1.2, 0.3, math.pi / 2)  # box1, its carriers north and south of it
    bases = _team(start)
    res = plan_team_carry(lab, start, (2.0, 0.0, 0.0), (0.5, 0.35), bases)
    assert isinstance(res, SE2Path), res
    # The partition stands at x = 0.5; its one opening is |y| < 0.6.
    crossing = res.poses[np.abs(res.poses[:, 0] - 0.5) < 0.05]
    assert len(crossing) and np.all(np.abs(crossing[:, 1]) < 0.6)
    _every_pose_clear(lab, team_footprint(start, (0.5, 0.35), bases), res, 0.05)
    # The box set down on the partition's north half: refused.
    res = plan_team_carry(lab, start, (0.5, 1.8, 0.0), (0.5, 0.35), bases)
    assert isinstance(res, PlanningFailure) and res.reason == PlanFailureReason.GOAL_IN_COLLISION
    # A robot's transit from the fleet's start west of the partition to the east.
    assert isinstance(plan_transit(lab, (-3.0, -1.0, 0.0), (2.0, -1.0, 0.0)), SE2Path)


def test_a_path_keeps_room_from_the_obstacles_where_there_is_room_and_less_where_not() -> None:
    lab = load_site_map(LAB)
    start = (-1.2, 0.3, math.pi / 2)
    bases = _team(start)
    roomy = PlanningSettings(room_m=0.14)
    fp = team_footprint(start, (0.5, 0.35), bases)
    # Through the partition's opening: the start's own 0.116 m all the way, less what a rounded
    # corner cuts; without room to keep, the margin.
    tight = require_team_path(lab, start, (2.0, 0.0, 0.0), (0.5, 0.35), bases)
    assert tight.margin_m == 0.05
    res = require_team_path(lab, start, (2.0, 0.0, 0.0), (0.5, 0.35), bases, roomy)
    assert 0.116 - ROUNDING_ALLOWANCE_M <= res.margin_m <= 0.117
    _every_pose_clear(lab, fp, res, res.margin_m)
    # A gap 0.5 m wider than the robot: 0.25 m a side, 0.11 m to spare at 0.14 m, which BIT*
    # does not find in its time; the planning margin then.
    site = _partition(2 * FOOTPRINT_HALF_M[1] + 0.5)
    res = plan_transit(site, (-2.0, 0.0, 0.0), (2.0, 1.0, 0.0), roomy)
    assert isinstance(res, SE2Path), res
    assert res.margin_m == 0.05
    _every_pose_clear(site, robot_footprint(), res, 0.05)
    # A gap with room to spare: kept.
    site = _partition(2 * FOOTPRINT_HALF_M[1] + 1.0)
    res = plan_transit(site, (-2.0, 0.0, 0.0), (2.0, 1.0, 0.0), roomy)
    assert isinstance(res, SE2Path) and 0.14 - ROUNDING_ALLOWANCE_M <= res.margin_m <= 0.14
    _every_pose_clear(site, robot_footprint(), res, res.margin_m)


def test_room_to_spare_is_not_worth_a_detour(monkeypatch: pytest.MonkeyPatch) -> None:
    # A wall with a gap the robot passes with 0.2 m a side on the straight way and a wide one
    # 1.7 m off it: the room the wide gap gives is a detour of more than ROOM_DETOUR.
    cells, X, Y = _room()
    wall = (np.abs(X) < 0.1) & (np.abs(Y) > FOOTPRINT_HALF_M[1] + 0.2) & (np.abs(Y - 1.7) > 0.6)
    cells[wall] = Cell.OCCUPIED
    site = _map(cells)
    res = plan_transit(site, (-2.0, 0.0, 0.0), (2.0, 0.0, 0.0), PlanningSettings(room_m=0.14))
    assert isinstance(res, SE2Path), res
    assert res.margin_m == 0.05 and np.max(np.abs(res.poses[:, 1])) < 0.3, res.margin_m
    # Worth any detour, the way through the wide gap.
    monkeypatch.setattr("coordinator.planning.ROOM_DETOUR", 10.0)
    res = plan_transit(site, (-2.0, 0.0, 0.0), (2.0, 0.0, 0.0), PlanningSettings(room_m=0.14))
    assert isinstance(res, SE2Path) and res.margin_m > 0.1 and np.max(res.poses[:, 1]) > 1.0


def test_room_to_spare_is_not_worth_a_spin() -> None:
    # Round a box beside the lab's partition: the search for room found a path 4 % longer in
    # the plane that turned the robot 5.6 rad on the way (one robot spun into the partition).
    site = with_blockers(
        load_site_map(LAB),
        [
            Blocker("box1", (-0.577, 1.235, -0.249), (0.226, 0.09)),
            Blocker("d3", (-0.535, -1.019, 1.592), FOOTPRINT_HALF_M),
            Blocker("d4", (1.126, -0.048, 2.474), FOOTPRINT_HALF_M),
        ],
    )
    start, goal = (-1.663, -0.063, -2.375), (-0.479, 1.980, -1.782)
    res = plan_transit(site, start, goal, replace(TRANSIT_SETTINGS, room_m=0.14))
    assert isinstance(res, SE2Path), res
    turned = float(np.sum(np.abs(np.diff(res.poses[:, 2]))))
    assert turned < 1.0, turned


def _turns(poses: np.ndarray, radius_m: float) -> np.ndarray:
    """The angle [rad] between each two successive steps of ``poses`` in (x, y, radius * yaw)."""
    d = np.diff(poses, axis=0) * np.array([1.0, 1.0, radius_m])
    d = d[np.linalg.norm(d, axis=1) > 1e-9]
    u = d / np.linalg.norm(d, axis=1)[:, None]
    return np.arccos(np.clip(np.sum(u[1:] * u[:-1], axis=1), -1.0, 1.0))


def test_a_planned_path_turns_gradually_not_at_its_vertices() -> None:
    # A team's bases would jolt the box in their pads where its path's velocity turned at once.
    lab = load_site_map(LAB)
    start = (-1.2, 0.3, 0.0)
    bases = {"d1": (-1.2, -0.45, math.pi / 2), "d2": (-1.2, 1.05, -math.pi / 2)}
    fp = team_footprint(start, (0.45, 0.36), bases)
    roomy = PlanningSettings(room_m=0.14)
    sharp = require_team_path(
        lab, start, (2.0, -0.4, 0.0), (0.45, 0.36), bases, replace(roomy, corner_m=0.0)
    )
    smooth = require_team_path(lab, start, (2.0, -0.4, 0.0), (0.45, 0.36), bases, roomy)
    # The planner's straight pieces meet at up to a right angle; rounded over 0.4 m of travel,
    # a 0.05 m step turns by a quarter of a radian at most.
    assert np.max(_turns(sharp.poses, fp.radius_m)) > 0.8
    assert np.max(_turns(smooth.poses, fp.radius_m)) < 0.3
    np.testing.assert_allclose(smooth.poses[[0, -1]], sharp.poses[[0, -1]], atol=1e-9)
    _every_pose_clear(lab, fp, smooth, smooth.margin_m)
    assert smooth.length_m <= sharp.length_m * 1.02


def test_the_team_footprint_holds_the_box_the_bases_and_the_arms() -> None:
    fp = team_footprint((1.0, 2.0, math.pi / 2), BOX, _team((1.0, 2.0, math.pi / 2)))
    assert len(fp.rects) == 5  # the box, two bases, two arm corridors
    # In the box's frame the bases stand 0.85 m along its length, whatever its site pose.
    centres = sorted(r.pose[0] for r in fp.rects)
    assert math.isclose(centres[0], -0.85, abs_tol=1e-9)
    assert math.isclose(centres[-1], 0.85, abs_tol=1e-9)
    assert math.isclose(fp.inner_radius_m, 0.2)  # the box's half width
    assert fp.radius_m > 0.85 + FOOTPRINT_HALF_M[0]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"margin_m": -0.1}, "margin_m = -0.1 is not valid"),
        ({"time_budget_s": 2.0}, r"time_budget_s = 2.0 is not valid: use \(0, 1\] s"),
        ({"seed": 0}, "seed = 0 is not valid"),
        ({"sample_spacing_m": 0.0}, "sample_spacing_m = 0.0 is not valid"),
        ({"batches": 0}, "batches = 0 is not valid: use an integer in 1-10000000"),
    ],
)
def test_bad_settings_are_refused_naming_the_value(kwargs, match) -> None:
    with pytest.raises(InvalidInputError, match=match):
        PlanningSettings(**kwargs)


def test_bad_poses_and_sizes_are_refused_naming_the_value() -> None:
    site = _partition(1.2)
    with pytest.raises(InvalidInputError, match=r"start pose \[1.0, 2.0\] is not valid"):
        plan_transit(site, (1.0, 2.0), (0.0, 0.0, 0.0))
    with pytest.raises(InvalidInputError, match=r"goal pose \[0.0, nan, 0.0\] is not valid"):
        plan_transit(site, (-2.0, 0.0, 0.0), (0.0, math.nan, 0.0))
    with pytest.raises(InvalidInputError, match=r"box size \[0.6, -0.4\] is not valid"):
        team_footprint((0, 0, 0), (0.6, -0.4), _team((0, 0, 0)))
    with pytest.raises(InvalidInputError, match="needs the carriers' base poses"):
        team_footprint((0, 0, 0), BOX, {})


def test_a_clear_straight_carry_is_taken_as_it_is_and_a_blocked_one_planned() -> None:
    start, goal = (-2.0, 0.0, 0.0), (2.0, 0.5, 0.3)
    open_room = _map(_room()[0])
    res = plan_team_carry(open_room, start, goal, (*BOX, 0.3), _team(start))
    assert isinstance(res, SE2Path) and res.straight
    np.testing.assert_allclose(res.poses[0], start)
    np.testing.assert_allclose(res.poses[-1], goal)
    assert res.length_m == pytest.approx(math.hypot(4.0, 0.5))
    # A wall across the straight line with a gap to one side: planned round it.
    cells, X, Y = _room()
    cells[(np.abs(X) < 0.1) & (Y < 0.6)] = Cell.OCCUPIED
    res = plan_team_carry(_map(cells), start, goal, (*BOX, 0.3), _team(start))
    assert isinstance(res, SE2Path) and not res.straight
    assert res.length_m > math.hypot(4.0, 0.5)


def test_the_shortcut_check_decides_as_the_clearance_does() -> None:
    site = load_site_map(LAB)
    rng = np.random.default_rng(5)
    for fp in (robot_footprint(), team_footprint((0.0, 0.0, 0.0), (*BOX, 0.3), _team((0, 0, 0)))):
        checker = FootprintChecker(site, fp, 0.05)
        for _ in range(400):
            pose = (rng.uniform(-4.5, 4.5), rng.uniform(-3.5, 3.5), rng.uniform(-math.pi, math.pi))
            for required in (0.0, 0.05, 0.4):
                assert checker.clear(pose, required) == (checker.clearance_m(pose) > required)


def _motion_poses(a, b, step_m: float, radius_m: float) -> np.ndarray:
    """Poses along OMPL's SE(2) interpolation from ``a`` to ``b`` (x, y linear, the yaw the
    short way round), no more than ``step_m`` apart in x, y or the yaw times ``radius_m``."""
    dyaw = math.remainder(b[2] - a[2], 2 * math.pi)
    reach = max(math.hypot(b[0] - a[0], b[1] - a[1]), abs(dyaw) * radius_m)
    s = np.linspace(0.0, 1.0, max(2, math.ceil(reach / step_m) + 1))
    return np.column_stack((a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), a[2] + s * dyaw))


def _random_motions(site: SiteMap, checker: FootprintChecker, n: int, reach: float, seed: int):
    """``n`` motions from a clear pose to another pose up to ``reach`` m and rad away."""
    rng = np.random.default_rng(seed)
    x_lo, y_lo = site.origin[0], site.origin[1]
    x_hi = x_lo + site.shape[1] * site.resolution_m
    y_hi = y_lo + site.shape[0] * site.resolution_m
    out = []
    while len(out) < n:
        a = (rng.uniform(x_lo, x_hi), rng.uniform(y_lo, y_hi), rng.uniform(-math.pi, math.pi))
        if not checker.clear(a, 0.05):
            continue
        d = rng.uniform(-reach, reach, 3)
        out.append((a, (a[0] + d[0], a[1] + d[1], math.remainder(a[2] + d[2], 2 * math.pi))))
    return out


@pytest.mark.parametrize("which", ["robot", "team"])
def test_the_motion_check_passes_no_motion_that_comes_closer_than_half_a_step(which) -> None:
    """Against the distance field read at points 1 cm apart on poses 2 mm of travel apart: a
    motion the check passes keeps the margin less half of ``check_step_m`` all along (it can
    touch nothing), and one that keeps the margin with a cell's diagonal to spare everywhere
    is passed."""
    site = load_site_map(LAB)
    fp = robot_footprint() if which == "robot" else team_footprint((0, 0, 0), BOX, _team((0, 0, 0)))
    cfg = PlanningSettings()
    checker = FootprintChecker(site, fp, cfg.sample_spacing_m)
    fine = FootprintChecker(site, fp, 0.01)
    cell_half_diag = site.resolution_m / math.sqrt(2)
    passed = refused = 0
    n, reach = (150, 1.5) if which == "robot" else (60, 0.8)
    for a, b in _random_motions(site, checker, n, reach, seed=7):
        ok = checker.motion_clear(a, b, cfg.margin_m, cfg.check_step_m)
        poses = _motion_poses(a, b, 0.002, fp.radius_m)
        # The field at each point's cell is at most a half cell's diagonal short of the point's
        # distance to the nearest occupied cell's centre, itself at least its true distance.
        upper = np.array([fine.clearance_m(p) + fine.slack_m for p in poses]) + cell_half_diag
        if ok:
            passed += 1
            assert upper.min() >= cfg.margin_m - cfg.check_step_m / 2 - 1e-9, (a, b, upper.min())
            assert checker.clear(a, cfg.margin_m) and checker.clear(b, cfg.margin_m)
        else:
            refused += 1
            lower = np.array([checker.clearance_m(p) for p in poses])
            assert lower.min() <= cfg.margin_m + site.resolution_m * math.sqrt(2), (a, b)
    assert passed > 20 and refused > 20, (passed, refused)


def test_the_motion_check_refuses_a_motion_through_a_wall_and_its_ends() -> None:
    site = _partition(None)
    checker = FootprintChecker(site, robot_footprint(), 0.05)
    # Both ends clear, the wall at x = 0 in between: refused however coarse the step.
    assert checker.clear((-1.0, 0.0, 0.0), 0.05) and checker.clear((1.0, 0.0, 0.0), 0.05)
    for step in (0.02, 0.5):
        assert not checker.motion_clear((-1.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.05, step)
    # Turning half a turn on the spot by the wall, its long side along it at both ends: the
    # corners swing into it on the way.
    near = (-0.1 - FOOTPRINT_HALF_M[1] - 0.18, 0.0, math.pi / 2)
    turned = (near[0], 0.0, -math.pi / 2 + 0.05)  # the short way round: through 0
    assert checker.clear(near, 0.05) and checker.clear(turned, 0.05)
    assert not checker.motion_clear(near, turned, 0.05, 0.02)
    # An end in the wall, either end.
    assert not checker.motion_clear((-1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.05, 0.02)
    assert not checker.motion_clear((0.0, 0.0, 0.0), (-1.0, 0.0, 0.0), 0.05, 0.02)
    # Along the wall, clear of it: passed; the yaw the short way round across +-pi.
    assert checker.motion_clear((-1.0, -1.5, 3.0), (-1.0, 1.5, -3.0), 0.05, 0.02)


def test_the_answer_does_not_depend_on_the_clock() -> None:
    # The planner's work is counted in batches: with its batches done well within either
    # budget (they take about 30 ms here), a longer budget changes nothing.
    site = _partition(1.2)
    start, goal = (-2.2, 0.0, math.pi / 2), (2.2, 0.5, 0.0)
    a = plan_team_carry(site, start, goal, BOX, _team(start), PlanningSettings(time_budget_s=0.6))
    b = plan_team_carry(site, start, goal, BOX, _team(start), PlanningSettings(time_budget_s=1.0))
    assert isinstance(a, SE2Path) and isinstance(b, SE2Path)
    np.testing.assert_array_equal(a.poses, b.poses)
    # More batches: a path at least as short, here the same way through the opening.
    more = PlanningSettings(batches=40, time_budget_s=1.0)
    c = plan_team_carry(site, start, goal, BOX, _team(start), more)
    assert isinstance(c, SE2Path) and c.length_m <= a.length_m * 1.02


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_path_goes_the_short_way_round_a_row_of_shelves(seed) -> None:
    # A row of shelves across most of an 8 m square room, its east end 1.4 m from the wall;
    # start and goal either side of it near that end. The way round its west end is more
    # than twice as long.
    size = (8.0, 8.0)
    cells, X, Y = _room(size)
    cells[(np.abs(Y) < 0.15) & (X > -3.0) & (X < 2.5)] = Cell.OCCUPIED
    site = _map(cells, size)
    start, goal = (2.0, -1.2, 0.0), (2.0, 1.2, 0.0)
    res = plan_transit(site, start, goal, PlanningSettings(seed=seed, batches=4))
    assert isinstance(res, SE2Path) and not res.straight, res
    assert res.length_m < 4.0 and np.all(res.poses[:, 0] > 1.5), res.length_m
    box_start, box_goal = (1.6, -1.8, 0.0), (1.6, 1.8, 0.0)
    settings = PlanningSettings(seed=seed)
    res = plan_team_carry(site, box_start, box_goal, BOX, _team(box_start), settings)
    assert isinstance(res, SE2Path) and not res.straight, res
    assert res.length_m < 6.5 and np.all(res.poses[:, 0] > 0.0), res.length_m
