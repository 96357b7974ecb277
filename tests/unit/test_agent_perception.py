"""Box fitting from synthetic lidar returns on the faces a sensor can see."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.perception import convex_hull, detect_boxes, min_area_rectangle


def visible_faces(centre, yaw, size, viewpoint, n=400, rng=None, noise=0.005):
    """Points on the vertical faces of a box whose outward normal faces the viewpoint, plus floor
    points around it."""
    rng = rng or np.random.default_rng(0)
    L, W, H = size
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s], [s, c]])
    pts = []
    for normal, half_along, along_len in (
        ((1, 0), (0, 1), W),
        ((-1, 0), (0, 1), W),
        ((0, 1), (1, 0), L),
        ((0, -1), (1, 0), L),
    ):
        nw = R @ np.array(normal, float)
        face_c = np.asarray(centre[:2]) + R @ (np.array(normal, float) * np.array([L / 2, W / 2]))
        if nw @ (np.asarray(viewpoint) - face_c) <= 0:
            continue
        t = rng.uniform(-along_len / 2, along_len / 2, n)
        z = rng.uniform(0.0, H, n)
        xy = face_c[None] + (t[:, None] * (R @ np.array(half_along, float))[None])
        pts.append(np.c_[xy, z])
    cloud = np.concatenate(pts)
    cloud += rng.normal(0, noise, cloud.shape)
    floor = np.c_[rng.uniform(-3, 3, (300, 2)), np.zeros(300)]
    return np.concatenate([cloud, floor])


def yaw_err(a, b):
    d = (a - b + math.pi / 2) % math.pi - math.pi / 2
    return abs(d)


@pytest.mark.parametrize("yaw", [0.0, 0.4, -1.0, 1.3])
def test_two_visible_faces_give_pose_and_size(yaw):
    size = (0.5, 0.35, 0.25)
    centre = np.array([1.5, 0.4])
    # A viewpoint off the diagonal sees two faces.
    view = centre + 2.0 * np.array([math.cos(yaw + 0.8), math.sin(yaw + 0.8)])
    cloud = visible_faces(centre, yaw, size, view, rng=np.random.default_rng(1))
    fits = detect_boxes(cloud, exclude_robots=[(float(view[0]), float(view[1]), 0.0)])
    assert fits
    f = fits[0]
    assert np.linalg.norm(f.position[:2] - centre) < 0.03
    assert yaw_err(f.yaw, yaw) < math.radians(3)
    np.testing.assert_allclose(f.size, size, atol=0.03)


def test_robots_are_not_boxes():
    size = (0.5, 0.35, 0.25)
    centre = np.array([0.0, 0.0])
    view = np.array([2.0, 1.5])
    cloud = visible_faces(centre, 0.2, size, view)
    # A peer robot standing at (0, 1.5): its returns are removed by its footprint.
    peer = visible_faces(
        np.array([0.0, 1.5]), 0.0, (0.69, 0.52, 0.3), view, rng=np.random.default_rng(4)
    )
    fits = detect_boxes(
        np.concatenate([cloud, peer]), exclude_robots=[(2.0, 1.5, 0.0), (0.0, 1.5, 0.0)]
    )
    assert len(fits) == 1 and np.linalg.norm(fits[0].position[:2] - centre) < 0.05


def test_min_area_rectangle_of_rotated_square_points():
    rng = np.random.default_rng(2)
    pts = rng.uniform(-1, 1, (500, 2)) * [0.4, 0.1]
    a = 0.7
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    centre, _yaw, ext = min_area_rectangle(pts @ R.T + [2.0, -1.0])
    np.testing.assert_allclose(centre, [2.0, -1.0], atol=0.01)
    assert sorted(ext) == pytest.approx(sorted([0.8, 0.2]), abs=0.02)
    assert len(convex_hull(pts)) >= 4


def test_a_detection_inherits_the_observer_s_pose_uncertainty() -> None:
    from agents.perception import with_pose_uncertainty

    cov = np.array([1e-4, 1e-4, 1e-4, 1e-3])
    box = np.array([2.0, 0.0, 0.1])  # 2 m ahead of a base at the origin
    assert with_pose_uncertainty(cov, box, (0.0, 0.0, 0.0), None) is cov
    P = np.diag([0.01**2, 0.02**2, 0.005**2])
    out = with_pose_uncertainty(cov, box, (0.0, 0.0, 0.0), P)
    # Along the line of sight the base's x error; across it the y error and 2 m of yaw error.
    assert out[0] == pytest.approx(1e-4 + 0.01**2)
    assert out[1] == pytest.approx(1e-4 + 0.02**2 + (2.0 * 0.005) ** 2)
    assert out[2] == cov[2] and out[3] == pytest.approx(1e-3 + 0.005**2)


def test_one_face_seen_through_range_noise_is_a_face_not_a_thin_box() -> None:
    from agents.perception import fit_box

    rng = np.random.default_rng(1)
    sensor = np.array([-2.0, 0.0, 0.4])
    n = 400
    face = np.c_[np.full(n, -0.25), rng.uniform(-0.175, 0.175, n), rng.uniform(0.0, 0.25, n)]
    d = face - sensor
    r = np.linalg.norm(d, axis=1, keepdims=True)
    noisy = sensor + d * (1 + rng.normal(0, 0.03, (n, 1)) / r)  # a VLP-16's 3 cm in range
    fit = fit_box(noisy, sensor_xyz=tuple(sensor))
    # The face's length, no thickness (the noise spreads it over 10 cm), and the low quality
    # and wide covariance of a single face.
    assert fit.size[0] == pytest.approx(0.35, abs=0.03) and fit.size[1] < 0.01
    assert fit.quality <= 0.25 and fit.covariance[0] > 0.1**2
    assert fit.position[0] == pytest.approx(-0.25, abs=0.02)


def lidar_sweep(centre, yaw, size, sensor, rng, sigma_m=0.03, column_deg=1.0, beams=6):
    """Returns of a spinning lidar at ``sensor`` (x, y) on the box's faces: one ray per column
    of ``column_deg``, ``beams`` beam heights each, range noise ``sigma_m`` along the ray (a
    VLP-16's datasheet figure), as :mod:`sim.lidar` gives them."""
    L, W, H = size
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s], [s, c]])
    o = np.asarray(sensor, float)
    local_o = R.T @ (o - np.asarray(centre[:2], float))
    pts = []
    for th in np.radians(np.arange(0.0, 360.0, column_deg)):
        d = R.T @ np.array([math.cos(th), math.sin(th)])
        # Slab intersection of the ray with the rectangle [-L/2, L/2] x [-W/2, W/2].
        t0, t1 = -math.inf, math.inf
        for k, half in ((0, L / 2), (1, W / 2)):
            if abs(d[k]) < 1e-12:
                if abs(local_o[k]) > half:
                    t0 = math.inf
                continue
            a, b = (-half - local_o[k]) / d[k], (half - local_o[k]) / d[k]
            t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
        if not (t0 <= t1 and t0 > 0):
            continue
        for z in np.linspace(0.03, H - 0.01, beams):
            r = t0 + rng.normal(0.0, sigma_m)
            pts.append([o[0] + r * math.cos(th), o[1] + r * math.sin(th), z])
    return np.array(pts)


def test_the_yaw_of_a_box_seen_as_an_l_holds_under_range_noise():
    """3 cm range noise at 1 deg columns, the box 1.5-2.5 m away and seen along a diagonal:
    the orientation comes from how the points lie on the faces, not from the hull's extreme
    points (the minimum-area rectangle of the hull: median 0.037 rad, a tenth of the views off by
    0.09-0.45 rad)."""
    rng = np.random.default_rng(3)
    errs = []
    for _ in range(60):
        yaw = rng.uniform(-math.pi, math.pi)
        L = rng.uniform(0.35, 0.7)
        size = (L, rng.uniform(0.25, min(0.5, L / 1.25)), 0.3)
        bearing = yaw + rng.choice([0.785, 2.356, -0.785, -2.356]) + rng.uniform(-0.4, 0.4)
        sensor = rng.uniform(1.5, 2.5) * np.array([math.cos(bearing), math.sin(bearing)])
        cloud = lidar_sweep((0.0, 0.0), yaw, size, sensor, rng)
        f = detect_boxes(cloud, exclude_robots=[(*sensor, 0.0)], sensor_xyz=(*sensor, 0.4))[0]
        errs.append(yaw_err(f.yaw, yaw))
    assert np.median(errs) < 0.03, np.round(sorted(errs), 3)
    assert np.percentile(errs, 90) < 0.07, np.round(sorted(errs), 3)


def test_a_thin_part_s_face_keeps_its_direction_under_range_noise():
    """A part a few centimetres thick shows one face of 8-13 cm at a few columns: 3 cm of range
    noise along the rays would turn an enclosing rectangle towards the line of sight (median
    0.9 rad off before). Fitted along the rays, each sweep's yaw is unbiased, and a second's
    sweeps (what fusion averages) place it to a few degrees; its length is the face's."""
    rng = np.random.default_rng(7)
    errs, mean_errs, lengths = [], [], []
    for _ in range(30):
        yaw = rng.uniform(-math.pi, math.pi)
        L = rng.uniform(0.10, 0.13)
        # Seen from 1-1.4 m, up to 50 degrees off its broad face's normal.
        bearing = yaw + math.pi / 2 * rng.choice([-1, 1]) + rng.uniform(-0.87, 0.87)
        rho = rng.uniform(1.0, 1.4)
        sensor = rho * np.array([math.cos(bearing), math.sin(bearing)])
        # The beams 2 degrees apart that hit the part's 18 cm, from a sensor robot's lidar
        # (0.15 m up) or an arm robot's (0.3 m).
        h = float(rng.choice([0.15, 0.3]))
        z = h + rho * np.tan(np.radians(np.arange(-15.0, 15.1, 2.0)))
        beams = int(np.sum((z > 0.03) & (z < 0.17)))
        yaws = []
        for _ in range(10):
            cloud = lidar_sweep((0.0, 0.0), yaw, (L, 0.02, 0.18), sensor, rng, beams=beams)
            fits = detect_boxes(cloud, exclude_robots=[(*sensor, 0.0)], sensor_xyz=(*sensor, h))
            if not fits:
                continue
            f = fits[0]
            yaws.append(f.yaw)
            errs.append(yaw_err(f.yaw, yaw))
            lengths.append(f.size[0] - L)
            assert f.size[1] < 0.02
        if len(yaws) < 3:
            continue  # too few columns on it from there: perception's reach, counted below
        mean = math.atan2(np.mean(np.sin(2 * np.array(yaws))), np.mean(np.cos(2 * np.array(yaws))))
        mean_errs.append(yaw_err(mean / 2, yaw))
    assert len(mean_errs) >= 20, len(mean_errs)
    assert np.median(errs) < 0.2, np.round(sorted(errs), 2)
    assert np.median(mean_errs) < 0.08 and np.percentile(mean_errs, 90) < 0.2, np.round(
        sorted(mean_errs), 3
    )
    assert abs(np.median(lengths)) < 0.03, np.round(sorted(lengths), 3)


def lidar_3d(centre, size, sensor, rng, sigma_m=0.03):
    """A VLP-16's returns (16 beams 2 degrees apart over +-15, 1 degree columns) from
    ``sensor`` (x, y, z) on an axis-aligned box (``centre`` x, y, z of its middle, ``size``)
    and on the floor round it."""
    c, half = np.asarray(centre, float), np.asarray(size, float) / 2
    o = np.asarray(sensor, float)
    pts = []
    for el in np.radians(np.arange(-15.0, 15.1, 2.0)):
        for az in np.radians(np.arange(0.0, 360.0, 1.0)):
            d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
            t0, t1 = 0.0, math.inf
            for k in range(3):
                if abs(d[k]) < 1e-12:
                    if abs(o[k] - c[k]) > half[k]:
                        t0 = math.inf
                    continue
                a, b = (c[k] - half[k] - o[k]) / d[k], (c[k] + half[k] - o[k]) / d[k]
                t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
            if t0 <= t1 and t0 > 0:
                t = t0
            elif d[2] < 0:
                t = -o[2] / d[2]  # the floor
            else:
                continue
            if t < 8.0:
                pts.append(o + (t + rng.normal(0.0, sigma_m)) * d)
    return np.array(pts)


@pytest.mark.parametrize("distance", [1.5, 2.5, 3.5])
def test_a_box_on_the_floor_seen_from_afar_is_on_the_floor_and_a_lifted_one_lifted(distance):
    """From 3.5 m the lowest beam on a box standing on the floor is 10 cm up (the one below hits
    the floor before the box): that is no lifted box. Held 12 cm up, the floor shows under it."""
    rng = np.random.default_rng(int(distance * 10))
    sensor = (-distance, 0.3, 0.3)  # an arm robot's lidar, 0.3 m up
    for lift in (0.0, 0.12):
        centre = (0.0, 0.0, lift + 0.125)
        cloud = lidar_3d(centre, (0.35, 0.5, 0.25), sensor, rng)
        (f,) = detect_boxes(cloud, exclude_robots=[(sensor[0], sensor[1], 0.0)], sensor_xyz=sensor)
        bottom = f.position[2] - f.size[2] / 2
        if lift == 0.0:
            assert bottom == pytest.approx(0.0, abs=1e-9), f
        elif distance <= 2.5:
            assert bottom == pytest.approx(lift, abs=0.06), f
        # The top is the side face's highest beam or the next one up, half way: within half a
        # beam's spacing there.
        spacing = distance * math.tan(math.radians(2.0))
        assert abs(f.position[2] + f.size[2] / 2 - (lift + 0.25)) <= spacing / 2 + 0.01, f
