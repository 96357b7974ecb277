"""Object tracking: robots' bodies are never boxes, even before their states."""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import ObjectDetection, RobotState
from coordinator.objects import ObjectTracker
from coordinator.settings import CoordinatorSettings

ROBOTS = {
    "d1": (-1.6, -0.4, 0.0),
    "d2": (1.6, 0.4, np.pi),
    "d3": (-1.5, -1.5, 0.785),
    "d4": (1.5, 1.5, -2.356),
}
BOX = (0.0, 0.0, 0.141)


def _state(rid: str, stamp: float) -> RobotState:
    x, y, yaw = ROBOTS[rid]
    variant = "arm" if rid in ("d1", "d2") else "sensors"
    n = 9 if variant == "arm" else 3
    q = np.zeros(n)
    q[:3] = (x, y, yaw)
    return RobotState(
        stamp=stamp,
        robot_id=rid,
        variant=variant,
        mode="idle",
        q=q,
        dq=np.zeros(n),
        base_twist=np.zeros(3),
    )


def _det(rid: str, xyz, size, stamp: float, quality: float = 1.0) -> ObjectDetection:
    return ObjectDetection(
        stamp=stamp,
        robot_id=rid,
        object_id="box",
        position=np.asarray(xyz, float),
        yaw=0.0,
        size=np.asarray(size, float),
        covariance=np.full(4, 1e-3),
        quality=quality,
        n_points=50,
    )


def _tracker(fleet_wait_s: float) -> ObjectTracker:
    s = CoordinatorSettings(fleet_robots=tuple(ROBOTS), fleet_wait_s=fleet_wait_s)
    return ObjectTracker(
        association_radius_m=s.association_radius_m,
        min_quality=s.perception_min_quality,
        fleet_wait_s=s.fleet_wait_s,
        max_length_m=s.object_max_length_m,
    )


def _update(
    c: ObjectTracker, t: float, placed: set[str], dets: dict[str, list[ObjectDetection]]
) -> None:
    """What the supervisor feeds the tracker: every robot alive, ``placed``: robots whose
    states the coordinator has; ``dets``: each robot's detections of its latest sweep."""
    bases = [_state(r, t).q[:3] for r in ROBOTS if r in placed]
    unplaced = [r for r in ROBOTS if r not in placed]
    fresh = [d for ds in dets.values() for d in ds]
    c.update(fresh, bases, set(), unplaced, now=t, wall_s=t)


def _sweep(c: ObjectTracker, t: float, placed: set[str]) -> dict[str, list[ObjectDetection]]:
    """d3 sees the box and d4's body, d4 sees the box and d3's body."""
    dets = {
        "d3": [
            _det("d3", BOX, (0.47, 0.36, 0.28), t),
            _det("d3", (1.5, 1.5, 0.09), (0.67, 0.47, 0.18), t),
        ],
        "d4": [
            _det("d4", BOX, (0.47, 0.36, 0.28), t),
            _det("d4", (-1.5, -1.5, 0.09), (0.67, 0.47, 0.18), t),
        ],
    }
    _update(c, t, placed, dets)
    return dets


def test_no_object_is_named_before_every_robot_has_said_where_it_stands() -> None:
    c = _tracker(fleet_wait_s=60.0)
    _sweep(c, 1.0, placed={"d1", "d2"})  # d3's and d4's states not in yet
    assert c.objects == {}
    _sweep(c, 1.1, placed=set(ROBOTS))
    assert sorted(c.objects) == ["box1"]
    assert np.linalg.norm(c.objects["box1"].fused.position[:2]) < 0.01


def test_an_object_that_turns_out_to_be_a_robot_is_dropped_and_its_name_freed() -> None:
    c = _tracker(fleet_wait_s=0.0)  # no wait: a coordinator up before the robots' states
    _sweep(c, 1.0, placed={"d1", "d2"})
    assert len(c.objects) == 3  # the box and both sensors robots' bodies
    dets = _sweep(c, 1.1, placed=set(ROBOTS))
    assert len(c.objects) == 1
    (obj,) = c.objects.values()
    assert np.linalg.norm(obj.fused.position[:2]) < 0.01
    # A new object takes the lowest free name.
    dets["d3"].append(_det("d3", (0.0, 1.5, 0.1), (0.4, 0.3, 0.2), 1.2))
    dets["d4"].append(_det("d4", (0.0, 1.5, 0.1), (0.4, 0.3, 0.2), 1.2))
    _update(c, 1.2, set(ROBOTS), dets)
    assert len(c.objects) == 2 and len(set(c.objects)) == 2
    assert all(n.startswith("box") for n in c.objects)


def test_a_wall_corner_seen_as_an_l_is_no_object() -> None:
    # A lidar sees the arena's corner as a 1.02 x 0.14 x 0.47 m "box", which must not take the
    # name box1 before the box itself.
    c = _tracker(fleet_wait_s=0.0)
    dets = {
        "d3": [
            _det("d3", (2.49, -2.93, 0.32), (1.02, 0.14, 0.47), 1.0),
            _det("d3", BOX, (0.47, 0.36, 0.28), 1.0),
        ]
    }
    _update(c, 1.0, set(ROBOTS), dets)
    assert sorted(c.objects) == ["box1"]
    assert np.linalg.norm(c.objects["box1"].fused.position[:2]) < 0.01


def _noisy_views(rng, stamp: float, centre, yaw: float, sigma_m: float, sigma_yaw: float):
    """One sweep's detections by two robots, each off the truth by its own noise (variances
    as the agents report them)."""
    out = []
    for rid in ("d3", "d4"):
        xyz = np.asarray(centre, float) + np.r_[rng.normal(0.0, sigma_m, 2), 0.0]
        d = _det(rid, xyz, (0.5, 0.35, 0.25), stamp)
        out.append(
            d.model_copy(
                update={
                    "yaw": yaw + float(rng.normal(0.0, sigma_yaw)),
                    "covariance": np.array([sigma_m**2, sigma_m**2, 1e-4, sigma_yaw**2]),
                }
            )
        )
    return out


def test_a_box_at_rest_is_filtered_over_sweeps_and_followed_when_pushed() -> None:
    """Views noisy by 1.5 cm / 0.03 rad a sweep: the filtered box settles to a few millimetres
    and moves by less than the goals' 1 cm re-send threshold from sweep to sweep; a box pushed
    20 cm away is followed within a few sweeps, not left behind as the old estimate."""
    rng = np.random.default_rng(7)
    tr = _tracker(0.0)
    bases = [np.array(v) for v in ROBOTS.values()]
    truth = np.array(BOX)
    steps, errs = [], []
    prev = None
    for k in range(40):
        t = 1.0 + 0.1 * k
        for _ in range(3):  # the coordinator ticks faster than sweeps come: same views again
            tr.update(_noisy_views(rng, t, truth, 0.1, 0.015, 0.03), bases, set(), [], t, t)
        est = tr.estimate("box1")
        assert est is not None
        xy = est.T_world_obj[:2, 3]
        if k >= 20:
            errs.append(float(np.linalg.norm(xy - truth[:2])))
            steps.append(float(np.linalg.norm(xy - prev)))
        prev = xy.copy()
    assert max(errs) < 0.008, errs
    assert max(steps) < 0.005, steps
    yaw = float(np.arctan2(est.T_world_obj[1, 0], est.T_world_obj[0, 0]))
    assert abs(yaw - 0.1) < 0.02
    pushed = truth + np.array([-0.2, 0.0, 0.0])
    for k in range(6):
        t = 5.0 + 0.1 * k
        tr.update(_noisy_views(rng, t, pushed, 0.1, 0.015, 0.03), bases, set(), [], t, t)
    est = tr.estimate("box1")
    assert est is not None and sorted(tr.objects) == ["box1"]
    assert np.linalg.norm(est.T_world_obj[:2, 3] - pushed[:2]) < 0.03


def test_a_held_box_follows_the_latest_views() -> None:
    rng = np.random.default_rng(8)
    tr = _tracker(0.0)
    bases = [np.array(v) for v in ROBOTS.values()]
    for k in range(10):
        t = 1.0 + 0.1 * k
        tr.update(_noisy_views(rng, t, BOX, 0.0, 0.01, 0.02), bases, set(), [], t, t)
    for k in range(5):  # carried at 0.3 m/s
        t = 2.0 + 0.1 * k
        centre = np.array(BOX) + np.array([0.03 * (k + 1), 0.0, 0.1])
        views = _noisy_views(rng, t, centre, 0.0, 0.0, 0.0)
        tr.update(views, bases, {"box1"}, [], t, t, moving={"box1"})
        est = tr.estimate("box1")
        assert est is not None
        assert np.allclose(est.T_world_obj[:3, 3], centre, atol=1e-9)


def test_a_near_square_box_keeps_its_frame_when_views_swap_its_sides() -> None:
    """A 0.333 x 0.327 m box: each view's long axis is whichever side noise made longer, so
    views come turned by 90 degrees with their sides swapped. The tracked box keeps one frame
    (the faces a task's grasps refer to), within a few hundredths of a radian modulo pi."""
    rng = np.random.default_rng(11)
    tr = _tracker(0.0)
    bases = [np.array(v) for v in ROBOTS.values()]
    true_yaw = 1.2
    yaws = []
    for k in range(40):
        t = 1.0 + 0.1 * k
        views = []
        for d in _noisy_views(rng, t, BOX, true_yaw, 0.01, 0.03):
            if rng.random() < 0.5:  # this view saw the other side as the longer one
                d = d.model_copy(update={"yaw": d.yaw + np.pi / 2})
            views.append(d.model_copy(update={"size": np.array([0.333, 0.327, 0.22])}))
        tr.update(views, bases, set(), [], t, t)
        est = tr.estimate("box1")
        assert est is not None and sorted(tr.objects) == ["box1"]
        yaws.append(float(np.arctan2(est.T_world_obj[1, 0], est.T_world_obj[0, 0])))
    settled = np.array(yaws[10:])
    steps = np.abs((np.diff(settled) + np.pi / 2) % np.pi - np.pi / 2)
    assert steps.max() < 0.03, np.round(settled, 3)
    err = (settled - true_yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
    assert np.abs(err).max() < 0.03


def test_part_of_a_box_a_task_holds_is_no_new_object() -> None:
    # The robots at the box hide most of it: what a lidar still sees fits as a box a fifth of
    # its size, 0.45 m from its centre along its length. Free, that is another object; while a
    # task holds the box, it is part of it.
    size = (0.7, 0.4, 0.3)
    for held, expect in ((set(), {"box1", "box2"}), ({"box1"}, {"box1"})):
        tr = _tracker(0.0)
        bases = [np.array(v) for v in ROBOTS.values()]
        tr.update([_det("d3", BOX, size, 1.0)], bases, held, [], 1.0, 1.0)
        part = (BOX[0] + 0.45, BOX[1] + 0.05, BOX[2])
        tr.update([_det("d4", part, (0.18, 0.15, 0.3), 1.2)], bases, held, [], 1.2, 1.2)
        assert set(tr.objects) == expect, (held, set(tr.objects))


def test_views_of_a_carried_box_are_taken_where_its_robots_hold_it() -> None:
    # The carried box's last fit lags it (its robots hide most of it): a view 0.55 m on from
    # the last fit is of that box where the robots hold it; without knowing where they hold
    # it, the box stays behind (and the view is no new object, a task holding the box).
    tr = _tracker(0.0)
    bases = [np.array(v) for v in ROBOTS.values()]
    tr.update([_det("d3", BOX, (0.6, 0.4, 0.3), 1.0)], bases, set(), [], 1.0, 1.0)
    held = np.array([BOX[0] + 0.5, BOX[1]])
    view = _det("d4", (held[0] + 0.05, held[1], 0.24), (0.6, 0.4, 0.3), 2.0)
    for held_at, x in ((None, BOX[0]), ({"box1": held}, held[0] + 0.05)):
        tr2 = _tracker(0.0)
        tr2.objects = dict(tr.objects)
        tr2.update([view], bases, {"box1"}, [], 2.0, 2.0, moving={"box1"}, held_at=held_at)
        assert set(tr2.objects) == {"box1"}
        est = tr2.estimate("box1")
        assert est is not None and abs(est.T_world_obj[0, 3] - x) < 0.01, held_at


def test_views_of_a_box_a_task_has_are_taken_where_the_task_has_it() -> None:
    # The fit of a box its robots hide has drifted 0.9 m (its filter restarted on a fit of what
    # was left in view); a clear view where the task has the box is of that box, no new object.
    tr = _tracker(0.0)
    bases = [np.array(v) for v in ROBOTS.values()]
    drifted = (BOX[0] + 0.9, BOX[1], BOX[2])
    tr.update([_det("d3", drifted, (0.6, 0.4, 0.3), 1.0)], bases, set(), [], 1.0, 1.0)
    view = _det("d4", BOX, (0.6, 0.4, 0.3), 2.0)
    for held_at, expect in ((None, {"box1", "box2"}), ({"box1": np.array(BOX[:2])}, {"box1"})):
        tr2 = _tracker(0.0)
        tr2.objects = dict(tr.objects)
        tr2.update([view], bases, {"box1"}, [], 2.0, 2.0, held_at=held_at)
        assert set(tr2.objects) == expect, held_at


def test_a_box_at_rest_stays_known_when_fewer_robots_see_it() -> None:
    """Seen well by d3 and d4, then by d3 alone and only its one face (d4 drove off): the box has
    not moved, and is as well known as it was; pushed away and seen as well as before, it is
    where the new views say."""
    tr = _tracker(0.0)
    bases = [np.array(v) for v in ROBOTS.values()]
    for k in range(5):
        t = 1.0 + 0.1 * k
        dets = [_det(r, BOX, (0.47, 0.36, 0.28), t) for r in ("d3", "d4")]
        tr.update(dets, bases, set(), [], t, t)
    good = tr.estimate("box1")
    assert good is not None and good.quality >= 0.2
    for k in range(20):
        t = 2.0 + 0.1 * k
        # A face view places its face, not the centre behind it (fusion's sigma of 0.2 m).
        face = _det("d3", (0.0, -0.18, 0.141), (0.47, 0.0, 0.28), t, quality=0.1)
        face = face.model_copy(update={"covariance": np.array([0.22**2, 0.22**2, 0.03**2, 0.1**2])})
        tr.update([face], bases, set(), [], t, t)
    est = tr.estimate("box1")
    assert est is not None and est.quality == pytest.approx(good.quality)
    assert np.linalg.norm(est.T_world_obj[:2, 3] - np.array(BOX[:2])) < 0.05
    # Nor do a single face's views that disagree with it move it (a face's direction a few
    # degrees wide of the truth, seen at a few columns): views as good as those that placed it
    # would.
    for k in range(10):
        t = 4.0 + 0.1 * k
        face = _det("d3", (0.0, -0.18, 0.141), (0.47, 0.0, 0.28), t, quality=0.05)
        face = face.model_copy(
            update={"yaw": 0.6, "covariance": np.array([0.22**2, 0.22**2, 0.03**2, 0.01**2])}
        )
        tr.update([face], bases, set(), [], t, t)
    est = tr.estimate("box1")
    assert est is not None and est.quality == pytest.approx(good.quality)
    moved = np.array([0.3, 0.0, 0.141])
    for k in range(10):
        t = 5.0 + 0.1 * k
        dets = [_det(r, moved, (0.47, 0.36, 0.28), t) for r in ("d3", "d4")]
        tr.update(dets, bases, set(), [], t, t)
    est = tr.estimate("box1")
    assert est is not None and np.linalg.norm(est.T_world_obj[:2, 3] - moved[:2]) < 0.01
