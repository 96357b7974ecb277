"""Perception fusion: accuracy, yaw symmetry, l/w swaps, outliers, staleness, quality."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.messages import ObjectDetection
from coordinator.fusion import (
    FusionConfig,
    NoDetectionError,
    Viewing,
    fuse_by_object,
    fuse_detections,
)

TRUTH_POS = np.array([2.0, -1.0, 0.15])
TRUTH_SIZE = np.array([0.6, 0.4, 0.3])


def det(
    robot: str,
    pos,
    yaw: float,
    size=TRUTH_SIZE,
    sigma=(0.02, 0.02, 0.01, 0.03),  # type: ignore[no-untyped-def]
    stamp: float = 10.0,
    quality: float = 0.8,
    n_points: int = 200,
    obj: str = "box1",
) -> ObjectDetection:
    return ObjectDetection(
        stamp=stamp,
        robot_id=robot,
        object_id=obj,
        position=np.asarray(pos, float),
        yaw=yaw,
        size=np.asarray(size, float),
        covariance=np.square(np.asarray(sigma, float)),
        quality=quality,
        n_points=n_points,
    )


def _yaw_err(a: float, b: float, period: float = math.pi) -> float:
    return abs((a - b + period / 2) % period - period / 2)


def test_fusion_is_more_accurate_than_any_single_robot() -> None:
    rng = np.random.default_rng(3)
    sig = np.array([0.03, 0.03, 0.01, 0.05])
    fused_err, single_err, yaw_err = [], [], []
    for _ in range(200):
        yaw = float(rng.uniform(-math.pi, math.pi))
        dets = []
        for r in range(4):
            noise = rng.normal(0, sig)
            # Each robot reports the yaw in its own branch: +k pi, or with l and w swapped.
            k = int(rng.integers(0, 2))
            swap = bool(rng.integers(0, 2))
            size = TRUTH_SIZE[[1, 0, 2]] if swap else TRUTH_SIZE
            dets.append(
                det(
                    f"d{r}",
                    TRUTH_POS + noise[:3],
                    yaw + noise[3] + k * math.pi + swap * math.pi / 2,
                    size=size + rng.normal(0, 0.005, 3),
                    sigma=sig,
                )
            )
        box = fuse_detections(dets, now=10.2)
        assert box.consistent and len(box.robot_ids) >= 3
        fused_err.append(np.linalg.norm(box.position[:2] - TRUTH_POS[:2]))
        single_err.append(np.linalg.norm(dets[0].position[:2] - TRUTH_POS[:2]))
        yaw_err.append(_yaw_err(box.yaw, yaw))
        np.testing.assert_allclose(box.size, TRUTH_SIZE, atol=0.02)
        assert -math.pi / 2 <= box.yaw < math.pi / 2
    # Four equal sensors: the fused RMS error is about half of one sensor's.
    rms = lambda e: math.sqrt(float(np.mean(np.square(e))))  # noqa: E731
    assert rms(fused_err) < 0.65 * rms(single_err)
    assert rms(yaw_err) < 0.04
    assert box.covariance[0] == pytest.approx(0.03**2 / len(box.robot_ids), rel=1e-6)


def test_yaw_is_fused_modulo_pi_across_the_wrap() -> None:
    dets = [det("d1", TRUTH_POS, math.pi - 0.02), det("d2", TRUTH_POS, -math.pi + 0.02)]
    box = fuse_detections(dets, now=10.0)
    assert box.yaw_period_rad == pytest.approx(math.pi)
    assert _yaw_err(box.yaw, 0.0) < 1e-9 and box.consistent


def test_square_boxes_fuse_yaw_modulo_half_pi() -> None:
    sq = (0.4, 0.4, 0.3)
    dets = [
        det("d1", TRUTH_POS, 0.3, size=sq),
        det("d2", TRUTH_POS, 0.3 + math.pi / 2 + 0.02, size=sq),
    ]
    box = fuse_detections(dets, now=10.0)
    assert box.yaw_period_rad == pytest.approx(math.pi / 2)
    assert box.yaw == pytest.approx(0.31, abs=1e-6) and box.consistent


def test_a_view_that_cannot_tell_the_long_axis_takes_it_from_the_others() -> None:
    # A 0.34 x 0.30 box: one robot sees both sides, another sees them as 0.31 x 0.31 and puts
    # its "long" axis on the short one (its yaw 90 degrees off).
    size = (0.34, 0.30, 0.38)
    sig = (0.04, 0.04, 0.05, 0.2)
    good = det("d3", TRUTH_POS, 1.547, size=(0.36, 0.30, 0.4), sigma=sig, quality=1.0)
    square = det(
        "d4",
        TRUTH_POS + np.array([0.01, 0.02, 0.0]),
        1.547 + math.pi / 2,
        size=(0.31, 0.31, 0.37),
        sigma=sig,
        quality=1.0,
    )
    box = fuse_detections([good, square], now=10.0)
    assert box.robot_ids == ("d3", "d4") and box.consistent
    assert box.yaw_period_rad == pytest.approx(math.pi)
    assert _yaw_err(box.yaw, 1.547) < 0.05
    assert box.size[0] > box.size[1]
    # Both count: the quality is that of two agreeing views, not of one of two.
    alone = fuse_detections([good], now=10.0)
    assert box.quality > alone.quality
    assert np.all(np.abs(box.size[:2] - np.array(size[:2])) < 0.03)


def test_outliers_stale_and_weak_detections_are_rejected_with_reasons() -> None:
    dets = [
        det("d1", TRUTH_POS, 0.1),
        det("d2", TRUTH_POS + np.array([0.01, 0, 0]), 0.1),
        det("d3", TRUTH_POS + np.array([0.0, 0.01, 0]), 0.12),
        det("d4", TRUTH_POS + np.array([1.0, 0.0, 0.0]), 0.1),  # 1 m off
        det("d5", TRUTH_POS, 0.1, size=(1.2, 0.4, 0.3)),  # wrong size
        det("d6", TRUTH_POS, 0.1, stamp=5.0),  # stale
        det("d7", TRUTH_POS, 0.1, n_points=3),  # too few points
        det("d8", TRUTH_POS, 0.1, quality=0.01),
    ]
    box = fuse_detections(dets, now=10.2)
    assert set(box.robot_ids) == {"d1", "d2", "d3"}
    reasons = dict(box.rejected)
    assert "outlier" in reasons["d4"] and "size" in reasons["d5"] and "stale" in reasons["d6"]
    assert "points" in reasons["d7"] and "quality" in reasons["d8"]
    assert np.linalg.norm(box.position - TRUTH_POS) < 0.01
    assert box.stamp == 10.0 and box.age_s(10.2) == pytest.approx(0.2)


def test_quality_grows_with_agreeing_robots_and_drops_with_disagreement() -> None:
    one = fuse_detections([det("d1", TRUTH_POS, 0.1)], now=10.0)
    three = fuse_detections([det(f"d{i}", TRUTH_POS, 0.1) for i in range(3)], now=10.0)
    assert 0.0 < one.quality < three.quality <= 1.0
    split = fuse_detections(
        [
            det("d1", TRUTH_POS, 0.1, quality=0.9),
            det("d2", TRUTH_POS + np.array([2.0, 0, 0]), 0.1, quality=0.5),
        ],
        now=10.0,
    )
    assert not split.consistent and split.robot_ids == ("d1",) and split.quality < one.quality


def test_no_usable_detection_raises_and_objects_are_kept_apart() -> None:
    with pytest.raises(NoDetectionError, match="stale"):
        fuse_detections(
            [det("d1", TRUTH_POS, 0.0, stamp=1.0)], now=10.0, config=FusionConfig(max_age_s=1.0)
        )
    with pytest.raises(NoDetectionError):
        fuse_detections([], now=0.0)
    both = fuse_by_object(
        [
            det("d1", TRUTH_POS, 0.0),
            det("d1", [5, 5, 0.15], 0.0, obj="box2"),
            det("d2", [0, 0, 0.1], 0.0, obj="box3", stamp=0.0),
        ],
        now=10.0,
    )
    assert set(both) == {"box1", "box2"}
    np.testing.assert_allclose(both["box2"].pose()[:3, 3], [5, 5, 0.15])


def test_a_detection_on_a_robots_footprint_is_that_robot():
    """An agent's first sweeps, before it knows a peer, fit the peer's body as a box ("box1"
    would be robot d4, and the carry would go for it); the coordinator knows where every robot
    stands and drops such fits."""
    from coordinator.objects import on_robot

    d4 = np.array([-0.165, 1.552, -1.243])
    assert on_robot(np.array([-0.307, 1.415]), [d4])
    # A box beside a robot: its centre is half its width or more off the footprint.
    beside = (
        d4[:2]
        + 0.26 * np.array([math.cos(d4[2] + math.pi / 2), math.sin(d4[2] + math.pi / 2)]) * 1.6
    )
    assert not on_robot(beside, [d4])
    assert not on_robot(np.array([0.6, -0.7]), [d4, np.array([0.6, -1.3, math.pi / 2])])
    assert on_robot(
        np.array([0.6, -0.95]), [np.array([0.6, -1.3, math.pi / 2])]
    )  # along its long side
    assert not on_robot(np.array([0.0, 0.0]), [])


def test_face_views_give_way_to_views_of_the_whole_box() -> None:
    # The thesis world: a 0.5 x 0.35 box at yaw 0; d1 and d2 face its ends and each sees one
    # 0.35 m face (a line 0.25 m off the centroid, its long side across the box's), while d3 and
    # d4 see two faces each from the diagonals. Measured detections of that scene:
    sig_face = (0.22, 0.22, 0.03, 0.1)
    sig_full = (0.03, 0.03, 0.03, 0.12)
    face_1 = det(
        "d1",
        (-0.25, -0.012, 0.122),
        -math.pi / 2,
        size=(0.356, 0.001, 0.244),
        sigma=sig_face,
        quality=0.25,
        n_points=48,
    )
    face_2 = det(
        "d2",
        (0.25, 0.012, 0.122),
        math.pi / 2,
        size=(0.356, 0.001, 0.244),
        sigma=sig_face,
        quality=0.25,
        n_points=48,
    )
    full_3 = det(
        "d3",
        (-0.014, 0.005, 0.141),
        0.0,
        size=(0.471, 0.36, 0.283),
        sigma=sig_full,
        quality=1.0,
        n_points=53,
    )
    full_4 = det(
        "d4",
        (0.014, -0.005, 0.141),
        0.0,
        size=(0.471, 0.36, 0.283),
        sigma=sig_full,
        quality=1.0,
        n_points=53,
    )
    box = fuse_detections([face_1, face_2, full_3, full_4], now=10.0)
    assert box.robot_ids == ("d3", "d4") and box.consistent
    assert {r for r, why in box.rejected if why.startswith("face view")} == {"d1", "d2"}
    assert np.linalg.norm(box.position[:2]) < 0.01 and _yaw_err(box.yaw, 0.0) < 0.01
    assert box.quality >= 0.2  # the coordinator's threshold: it was 0.08 with the faces in
    # Face views alone are still all there is to go on.
    only = fuse_detections([face_1, face_2], now=10.0)
    assert set(only.robot_ids) <= {"d1", "d2"} and not any(
        why.startswith("face view") for _, why in only.rejected
    )


@pytest.mark.parametrize("ratio", [1.0, 1.02, 1.04, 1.06, 1.08, 1.1, 1.12, 1.15, 1.2])
def test_boxes_with_near_equal_sides_fuse_every_view_whatever_axis_it_called_long(
    ratio: float,
) -> None:
    """Every side ratio from 1.0 to 1.2: each view measures both sides with 2 cm of noise and
    calls the longer one the length, so a view of a near-square box comes turned by 90 degrees
    as often as not. Every view is an inlier, the fused yaw is right modulo the box's
    symmetry, and the sides come out right (turned together with the yaw)."""
    rng = np.random.default_rng(int(ratio * 1000))
    W = 0.32
    L = W * ratio
    sig = np.array([0.02, 0.02, 0.01, 0.04])
    for _ in range(40):
        yaw = float(rng.uniform(-math.pi, math.pi))
        dets = []
        for r in range(4):
            noise = rng.normal(0, sig)
            sides = np.array([L, W]) + rng.normal(0, 0.02, 2)
            y = yaw + noise[3] + int(rng.integers(0, 2)) * math.pi
            if sides[1] > sides[0]:  # this view saw the width as the longer side
                sides, y = sides[::-1], y + math.pi / 2
            dets.append(
                det(f"d{r}", TRUTH_POS + noise[:3], y, size=(*sides, 0.3), sigma=sig, quality=1.0)
            )
        box = fuse_detections(dets, now=10.0)
        assert box.consistent and len(box.robot_ids) == 4, box.rejected
        if box.yaw_period_rad < math.pi:
            assert _yaw_err(box.yaw, yaw, math.pi / 2) < 0.06
        else:
            # Read along its true axes or turned, the fused box is the same box.
            turned = _yaw_err(box.yaw, yaw + math.pi / 2) < _yaw_err(box.yaw, yaw)
            sides = box.size[[1, 0]] if turned else box.size[:2]
            assert _yaw_err(box.yaw, yaw + (math.pi / 2 if turned else 0.0)) < 0.06
            assert np.all(np.abs(sides - [L, W]) < 0.04)
        assert np.linalg.norm(box.position[:2] - TRUTH_POS[:2]) < 0.04


def _face_view(
    robot: str, centre, yaw: float, size, side: str, at
) -> tuple[ObjectDetection, np.ndarray]:
    """The single face on ``side`` (+u, -u, +v, -v) of a box at ``centre`` (x, y) with ``yaw``
    and ``size``, as a lidar fit of it comes (its centre, its direction, its length; no
    depth), and the robot's viewpoint ``at`` (x, y) in the box's frame, outside that face."""
    L, W, H = size
    u = np.array([math.cos(yaw), math.sin(yaw)])
    v = np.array([-u[1], u[0]])
    c = np.asarray(centre, float)
    offset, along, length = {
        "+u": (L / 2 * u, yaw + math.pi / 2, W),
        "-u": (-L / 2 * u, yaw + math.pi / 2, W),
        "+v": (W / 2 * v, yaw, L),
        "-v": (-W / 2 * v, yaw, L),
    }[side]
    face = c + offset
    d = det(
        robot,
        (face[0], face[1], H / 2),
        along,
        size=(length, 0.006, H),
        sigma=(0.22, 0.22, 0.03, 0.1),
        quality=0.25,
        n_points=50,
    )
    return d, c + at[0] * u + at[1] * v


@pytest.mark.parametrize("yaw", [-2.4, 0.0, 0.7])
@pytest.mark.parametrize("size", [(0.33, 0.31, 0.3), (0.6, 0.4, 0.3), (0.7, 0.25, 0.2)])
@pytest.mark.parametrize(
    "faces",
    [("+u", "-v"), ("+v", "-v"), ("+u", "-u", "+v"), ("-u", "+v")],
    ids=["adjacent", "opposite", "three", "adjacent2"],
)
def test_single_face_views_from_different_sides_compose_the_box(yaw, size, faces) -> None:
    # Each robot sees one face, squarely: fused alone they name no box (each face a line, the
    # centroid behind it unknown). Where each robot looked from places each face on its side.
    at = {"+u": (2.0, 0.1), "-u": (-1.8, -0.2), "+v": (0.3, 2.1), "-v": (-0.1, -1.9)}
    views = [
        _face_view(f"d{k + 1}", (1.0, -0.5), yaw, size, side, at[side])
        for k, side in enumerate(faces)
    ]
    dets = [d for d, _ in views]
    viewing = Viewing({d.robot_id: p for d, p in views})
    box = fuse_detections(dets, now=10.0, viewing=viewing)
    assert np.linalg.norm(box.position[:2] - (1.0, -0.5)) < 0.01
    np.testing.assert_allclose(box.size[:2], sorted(size[:2], reverse=True), atol=0.01)
    period = math.pi / 2 if abs(size[0] - size[1]) < 0.03 else math.pi
    assert _yaw_err(box.yaw, yaw, period) < 0.02
    assert box.quality >= 0.2  # the coordinator's threshold for a new object
    blind = fuse_detections(dets, now=10.0)  # without the viewpoints: a face, not the box
    assert blind.quality < 0.2


def test_one_face_seen_twice_composes_nothing() -> None:
    size = (0.6, 0.4, 0.3)
    a, pa = _face_view("d1", (0.0, 0.0), 0.3, size, "+u", (2.0, 0.3))
    b, pb = _face_view("d2", (0.0, 0.0), 0.3, size, "+u", (1.7, -0.4))
    box = fuse_detections([a, b], now=10.0, viewing=Viewing({"d1": pa, "d2": pb}))
    assert box.quality < 0.2


def test_a_side_is_taken_from_the_views_that_saw_it_whole() -> None:
    # A 0.45 x 0.32 box at the origin. d1 sees its -x face at a grazing 76 degrees (3 columns
    # on it, 10 cm apart) and fits the width 8 cm short; d2 sees the +x face squarely and
    # fits it within 5 mm; d3's view of the +x face is cut by a pillar's shadow.
    views = {
        "d1": (
            det("d1", (0.0, 0.0, 0.15), 0.0, size=(0.44, 0.24, 0.3), n_points=140, quality=1.0),
            (-0.57, -1.37),
        ),
        "d2": (
            det("d2", (0.0, 0.0, 0.15), 0.0, size=(0.43, 0.315, 0.3), n_points=40, quality=0.8),
            (2.2, 0.1),
        ),
        "d3": (
            det("d3", (0.0, 0.0, 0.15), 0.0, size=(0.40, 0.17, 0.3), n_points=45, quality=1.0),
            (2.0, 0.9),
        ),
    }
    dets = [d for d, _ in views.values()]

    def sight(a: np.ndarray, b: np.ndarray) -> bool:
        return not (a[1] > 0.5 and b[1] > 0.0)  # d3's line to the +x face's far corner

    viewing = Viewing({r: np.array(p) for r, (_, p) in views.items()}, sight)
    seen = fuse_detections(dets, now=10.0, viewing=viewing)
    averaged = fuse_detections(dets, now=10.0)
    assert abs(seen.size[1] - 0.32) < 0.02, seen.size
    assert abs(averaged.size[1] - 0.32) > 0.05, averaged.size  # what the views' average gave
    # Every side lower-bounded only: the longest of the parts seen.
    assert seen.size[0] >= 0.43


@pytest.mark.parametrize("yaw", [-1.0, 0.0, 2.0])
def test_a_thin_part_seen_from_both_sides_is_thin(yaw) -> None:
    # A part 11 cm long and 1.5 cm thick: each side's view is a face; from opposite sides the
    # two faces' planes are its thickness apart, and that is what the gripper has to span.
    size = (0.11, 0.015, 0.18)
    views = [
        _face_view("d1", (2.0, 1.0), yaw, size, "+v", (0.2, 1.2)),
        _face_view("d2", (2.0, 1.0), yaw, size, "-v", (-0.1, -1.1)),
    ]
    viewing = Viewing({d.robot_id: p for d, p in views})
    part = fuse_detections([d for d, _ in views], now=10.0, viewing=viewing)
    assert part.quality >= 0.2
    assert np.linalg.norm(part.position[:2] - (2.0, 1.0)) < 0.01
    np.testing.assert_allclose(part.size[:2], size[:2], atol=0.005)
    assert _yaw_err(part.yaw, yaw) < 0.02
    # One side seen only: a face, whatever lies behind it.
    alone = fuse_detections([views[0][0]], now=10.0, viewing=Viewing({"d1": views[0][1]}))
    assert alone.quality < 0.2
