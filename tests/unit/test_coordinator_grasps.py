"""Grasp planning (thesis 2.3.1): pairs through the centroid, opposite faces, tool convention."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.errors import InvalidInputError
from common.se3 import check_se3, pose_from_xyzquat
from coordinator.grasps import (
    FLAT_CONTACT_OFFSET_M,
    FLAT_PREGRASP_OFFSET_M,
    GRASP_TOP_MARGIN_M,
    ONE_ROBOT_MAX_MASS_KG,
    PAD_CENTRE_REACH_M,
    PAD_INNER_HALF_GAP_M,
    PINCH_MAX_DEPTH_M,
    PINCH_MAX_SIDE_M,
    PINCH_PAIR_MAX_MASS_KG,
    PREGRASP_OFFSET_M,
    bid_poses,
    default_grasp_height,
    hold_capacity_kg,
    line_centroid_distance,
    object_pose,
    pinch_fits,
    plan_grasps,
)

SIZES = [(0.6, 0.4, 0.3), (0.4, 0.4, 0.2), (0.3, 0.8, 0.35), (1.0, 0.25, 0.15)]


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("strategy", ["flat", "two-finger"])
def test_every_pair_passes_through_the_centroid(
    size: tuple[float, float, float], strategy: str
) -> None:
    cands = plan_grasps(size, strategy)
    assert len(cands) == 2
    for c in cands:
        a, b = (g.contact_obj for g in c.grasps)
        assert line_centroid_distance(a, b, (0.0, 0.0, a[2])) < 1e-12
        assert c.centroid_offset_m < 1e-12
        np.testing.assert_allclose(a[:2], -b[:2], atol=1e-12)  # point-symmetric about the centroid


@pytest.mark.parametrize("size", SIZES)
def test_flat_grasps_are_centres_of_opposite_faces_with_normal_approach(
    size: tuple[float, float, float],
) -> None:
    l, w, h = size
    half = np.array([l / 2, w / 2, h / 2])
    faces = set()
    for c in plan_grasps(size, "flat"):
        (g1, g2) = c.grasps
        axis = int(np.argmax(np.abs(g1.contact_obj[:2])))
        faces.add(axis)
        for g in (g1, g2):
            # On the face, centred along it (the other horizontal coordinate 0), at the default
            # grasp height (mid-height, or raised on a low box).
            assert abs(abs(g.contact_obj[axis]) - half[axis]) < 1e-12
            assert abs(g.contact_obj[1 - axis]) < 1e-12
            assert g.contact_obj[2] == pytest.approx(default_grasp_height(h) - h / 2, abs=1e-12)
            normal_out = np.sign(g.contact_obj[axis]) * np.eye(3)[axis]
            np.testing.assert_allclose(g.approach_obj, -normal_out, atol=1e-12)  # into the face
            # The pads (tool z offset) touch the face; the pre-grasp backs off along -approach.
            tool = g.T_obj_grasp[:3, 3]
            np.testing.assert_allclose(
                tool + FLAT_CONTACT_OFFSET_M * g.approach_obj, g.contact_obj, atol=1e-12
            )
            back = g.T_obj_grasp[:3, 3] - g.T_obj_pregrasp[:3, 3]
            np.testing.assert_allclose(back, FLAT_PREGRASP_OFFSET_M * g.approach_obj, atol=1e-12)
            assert g.squeeze_depth_m > 0
        np.testing.assert_allclose(g1.approach_obj, -g2.approach_obj, atol=1e-12)  # opposite faces
    assert faces == {0, 1}
    spans = [c.contact_distance_m() for c in plan_grasps(size, "flat")]
    assert spans[0] >= spans[1]


@pytest.mark.parametrize("size", SIZES)
def test_two_finger_pinches_diagonal_vertical_edges(size: tuple[float, float, float]) -> None:
    l, w, _h = size
    corners = []
    for c in plan_grasps(size, "two-finger"):
        for g in c.grasps:
            p = g.contact_obj
            assert abs(abs(p[0]) - l / 2) < 1e-12 and abs(abs(p[1]) - w / 2) < 1e-12
            corners.append((np.sign(p[0]), np.sign(p[1])))
            # Bisector approach, horizontal, pointing inwards; fingers close across the edge.
            np.testing.assert_allclose(
                g.approach_obj, -np.array([*np.sign(p[:2]), 0.0]) / math.sqrt(2)
            )
            closing = g.T_obj_grasp[:3, 0]
            assert abs(closing @ g.approach_obj) < 1e-12 and abs(closing[2]) < 1e-12
        (a, b) = (g.contact_obj for g in c.grasps)
        assert np.all(np.sign(a[:2]) == -np.sign(b[:2]))  # diagonally opposite
    assert len(set(corners)) == 4


def test_two_finger_centroid_approach_points_at_the_vertical_axis() -> None:
    for c in plan_grasps((0.8, 0.3, 0.3), "two-finger", corner_approach="centroid"):
        for g in c.grasps:
            to_axis = -g.contact_obj * np.array([1, 1, 0])
            np.testing.assert_allclose(
                g.approach_obj, to_axis / np.linalg.norm(to_axis), atol=1e-12
            )


def test_centroid_tolerance_filters_pairs_off_the_centroid() -> None:
    assert line_centroid_distance((1, 0, 0), (0, 1, 0)) == pytest.approx(math.sqrt(0.5))
    # Negative tolerances are refused; a generous one still only admits the two diagonals
    # (adjacent corners of a 0.6 x 0.4 box pass 0.2 m or 0.3 m from the centroid).
    with pytest.raises(InvalidInputError, match="centroid_tolerance_m"):
        plan_grasps((0.6, 0.4, 0.3), "two-finger", centroid_tolerance_m=-1.0)
    assert len(plan_grasps((0.6, 0.4, 0.3), "two-finger", centroid_tolerance_m=0.19)) == 2
    assert len(plan_grasps((0.6, 0.4, 0.3), "two-finger", centroid_tolerance_m=0.25)) == 4


@pytest.mark.parametrize(
    ("h", "expected"),
    [
        (0.40, 0.30),  # three quarters up: 0.1 m above the centre of mass
        (0.318, 0.2385),  # a box that turns 16° in the pads held at mid-height
        (0.185, 0.75 * 0.185),  # three quarters up, which is above GRASP_MIN_HEIGHT_M
        (0.15, 0.15 - GRASP_TOP_MARGIN_M),  # GRASP_MIN_HEIGHT_M would be within the top margin
        (0.06, 0.03),  # too low to raise: mid-height
    ],
)
def test_boxes_are_grasped_above_their_centre_of_mass_and_under_the_top(
    h: float, expected: float
) -> None:
    assert default_grasp_height(h) == pytest.approx(expected)
    for strategy in ("flat", "two-finger"):
        for c in plan_grasps((0.5, 0.35, h), strategy):
            for g in c.grasps:
                assert g.contact_obj[2] + h / 2 == pytest.approx(expected)


def test_pre_grasp_offset_depends_on_the_strategy() -> None:
    """Flat pads stop nearer their face than fingers open around an edge; either can be set."""
    for strategy, offset in (("flat", FLAT_PREGRASP_OFFSET_M), ("two-finger", PREGRASP_OFFSET_M)):
        for given in (None, 0.07):
            for c in plan_grasps((0.5, 0.35, 0.3), strategy, pregrasp_offset_m=given):
                for g in c.grasps:
                    back = float(np.linalg.norm(g.T_obj_grasp[:3, 3] - g.T_obj_pregrasp[:3, 3]))
                    assert back == pytest.approx(offset if given is None else given)
    with pytest.raises(InvalidInputError, match="pregrasp_offset_m"):
        plan_grasps((0.5, 0.35, 0.3), "flat", pregrasp_offset_m=-0.01)


@pytest.mark.parametrize("strategy", ["flat", "two-finger"])
def test_tool_frames_are_rigid_with_z_approach_and_y_up(strategy: str) -> None:
    for c in plan_grasps((0.5, 0.35, 0.25), strategy, height_m=0.08):
        for g in c.grasps:
            for T in (g.T_obj_grasp, g.T_obj_pregrasp, g.T_obj_squeeze):
                check_se3(T)
            np.testing.assert_allclose(g.T_obj_grasp[:3, 2], g.approach_obj, atol=1e-12)
            np.testing.assert_allclose(g.T_obj_grasp[:3, 1], [0, 0, 1], atol=1e-12)
            assert g.contact_obj[2] == pytest.approx(0.08 - 0.125)


def test_fingers_close_along_tool_x_on_the_robot_model() -> None:
    """The documented convention, checked on the kinematic model: the fingers sit on tool x."""
    from common.robot import load_robot

    robot = load_robot()
    q = robot.neutral()
    q[3:] = [0.3, 0.5, 1.0, 0.2, 0.4, 0.7]
    T_tool_inv = np.linalg.inv(robot.fk(q))
    left = (T_tool_inv @ robot.fk(q, "left_finger_prox_link"))[:3, 3]
    right = (T_tool_inv @ robot.fk(q, "right_finger_prox_link"))[:3, 3]
    np.testing.assert_allclose(left - right, [0.061, 0.0, 0.0], atol=1e-6)


def test_world_transform_keeps_the_pair_through_the_world_centroid() -> None:
    T = object_pose((2.0, -1.0, 0.15), yaw=0.7)
    for strategy in ("flat", "two-finger"):
        for c in plan_grasps((0.6, 0.4, 0.3), strategy):
            w = c.in_world(T)
            a, b = w[0].contact_world, w[1].contact_world
            # Through the centroid seen from above, at the grasp height (above the centre of mass).
            at_height = T[:3, 3] + T[:3, 2] * (default_grasp_height(0.3) - 0.15)
            assert line_centroid_distance(a, b, at_height) < 1e-9
            np.testing.assert_allclose(w[0].T_world_grasp, T @ c.grasps[0].T_obj_grasp)
            poses, index = bid_poses([c], T)
            assert poses.shape == (2, 7) and index == [(0, 0), (0, 1)]
            np.testing.assert_allclose(
                pose_from_xyzquat(poses[1]), w[1].T_world_pregrasp, atol=1e-9
            )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"size_lwh": (0.5, -0.1, 0.3)}, "box size"),
        ({"size_lwh": (0.5, 0.3)}, "box size"),
        ({"size_lwh": (0.5, 0.3, 0.3), "strategy": "suction"}, "flat"),
        ({"size_lwh": (0.5, 0.3, 0.3), "height_m": 0.4}, "grasp height"),
    ],
)
def test_invalid_inputs_name_the_value(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(InvalidInputError, match=match):
        plan_grasps(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("height", [0.15, 0.40])
def test_grasps_of_low_and_tall_boxes_are_reachable_by_whole_body_ik(height: float) -> None:
    from common.ik import solve_ik
    from common.robot import load_robot

    robot = load_robot()
    T_obj = object_pose((0.0, 0.0, height / 2), 0.3)
    for strategy in ("flat", "two-finger"):
        cand = plan_grasps((0.6, 0.4, height), strategy)[0]
        for g in cand.in_world(T_obj):
            for T in (g.T_world_pregrasp, g.T_world_grasp):
                a = T[:3, 2]
                q0 = robot.neutral()
                q0[:3] = [*(T[:2, 3] - 0.7 * a[:2]), math.atan2(a[1], a[0])]
                q0[3:] = [0.0, 0.5, 1.5, 0.0, 1.0, 0.0]
                res = solve_ik(robot, T, q0)
                assert res.converged, (strategy, g.name, res.position_error_m)


def test_a_flat_pair_holds_what_friction_on_two_pressed_faces_bears() -> None:
    # Two faces, each pressed with 8 N, pads of friction 1.5: 24 N of friction, 2.45 kg.
    assert hold_capacity_kg("flat", 8.0) == pytest.approx(2 * 1.5 * 8.0 / 9.81)
    assert hold_capacity_kg("flat", 4.0) == pytest.approx(hold_capacity_kg("flat", 8.0) / 2)
    assert hold_capacity_kg("two-finger", 8.0) == PINCH_PAIR_MAX_MASS_KG
    with pytest.raises(InvalidInputError, match="'suction' is not valid: use one of"):
        hold_capacity_kg("suction", 8.0)


@pytest.mark.parametrize("side", np.linspace(0.01, PINCH_MAX_SIDE_M, 5))
@pytest.mark.parametrize("depth", np.linspace(0.03, PINCH_MAX_DEPTH_M, 4))
@pytest.mark.parametrize("yaw", [0.0, 1.1, -2.6])
def test_one_robot_pinches_across_a_narrow_side_with_the_pads_over_the_centre(
    side: float, depth: float, yaw: float
) -> None:
    """Every object narrow and short enough: one grasp per candidate, approaching horizontally
    along the side it does not close across, the pads' centres over the object's centre (its
    centre of mass under the pinch), the open pads clear of the closing side."""
    l, w = max(side, depth), min(side, depth)
    size = (l, w, 0.18)
    assert pinch_fits(size)
    T_world = object_pose((1.0, -2.0, 0.09), yaw)
    cands = plan_grasps(size, "pinch")
    assert cands and all(c.n_robots == 1 and c.strategy == "pinch" for c in cands)
    for c in cands:
        (g,) = c.grasps
        (wg,) = c.in_world(T_world)
        a = g.approach_obj
        assert a[2] == 0.0 and float(np.linalg.norm(a)) == pytest.approx(1.0)
        closing = g.T_obj_grasp[:3, 0]
        closed_side = l if abs(closing[0]) > 0.5 else w
        along_side = w if abs(closing[0]) > 0.5 else l
        assert closed_side <= PINCH_MAX_SIDE_M < 2 * PAD_INNER_HALF_GAP_M
        assert along_side <= PINCH_MAX_DEPTH_M
        pads = g.T_obj_grasp[:3, 3] + PAD_CENTRE_REACH_M * a
        np.testing.assert_allclose(pads[:2], [0.0, 0.0], atol=1e-12)
        np.testing.assert_allclose(g.T_obj_grasp[:3, 1], [0, 0, 1], atol=1e-12)
        # The pre-grasp backs off along the approach, the fingertips clear of the near end.
        tips = g.T_obj_pregrasp[:3, 3] + (PAD_CENTRE_REACH_M + 0.006) * a
        assert float(tips @ a) < -along_side / 2
        np.testing.assert_allclose(wg.T_world_grasp, T_world @ g.T_obj_grasp, atol=1e-12)


@pytest.mark.parametrize(
    "size",
    [
        (0.3, 0.2, 0.25),
        (0.08, PINCH_MAX_SIDE_M + 0.002, 0.2),
        (PINCH_MAX_DEPTH_M + 0.01, 0.03, 0.2),
    ],
    ids=["box", "too-wide", "too-deep"],
)
def test_no_pinch_for_an_object_the_fingers_do_not_close_round(
    size: tuple[float, float, float],
) -> None:
    assert not pinch_fits(size)
    assert plan_grasps(size, "pinch") == []


def test_a_square_small_object_is_pinched_from_four_ends() -> None:
    assert len(plan_grasps((0.02, 0.02, 0.15), "pinch")) == 4
    assert len(plan_grasps((0.08, 0.02, 0.15), "pinch")) == 2


def test_one_robot_holds_its_arm_s_payload() -> None:
    assert hold_capacity_kg("pinch", 8.0) == ONE_ROBOT_MAX_MASS_KG < 0.5
