"""Grasp planning for a box (thesis 2.3.1): candidate grasp sets in the object frame.

    >>> from coordinator.grasps import plan_grasps, object_pose
    >>> cands = plan_grasps((0.6, 0.4, 0.3), strategy="flat")   # l, w, h [m]
    >>> len(cands), len(cands[0].grasps)                          # x-face pair, y-face pair
    (2, 2)
    >>> T_world_obj = object_pose((2.0, 1.0, 0.15), yaw=0.3)
    >>> world = cands[0].in_world(T_world_obj)                   # (4, 4) tool poses in the world

Frames.
  * Object frame: origin at the box's centroid, x along the length l, y along the width w, z up
    along the height h. ``size_lwh`` are full lengths [m].
  * Tool frame (``tool_frame`` of :mod:`common.robot`): z is the approach, out of the gripper.
    The two fingers sit at y = -/+ 0.0305 m of ``end_effector_link``, whose y axis is the tool's
    x axis (tool_frame = end_effector_link * Rz(pi/2)), so the fingers close along **tool x**.
    Every grasp here has tool z horizontal, pointing into the box, and tool y = object up, so the
    fingers close horizontally, across a vertical edge or side by side on a face.

Strategies (the first two for a team of two, the last for one robot).
  * ``flat``: the centres of two opposite vertical faces; the approach is the face's inward
    normal. The finger pads press on the face: the tool frame sits ``flat_contact_offset_m``
    in front of it. Squeezing moves the tool a further ``squeeze_depth_m`` along the approach.
  * ``two-finger``: two vertical corner edges on a line through the centroid (within
    ``centroid_tolerance_m``); the gripper pinches the edge, approaching along the corner's
    bisector (or along the line to the centroid, ``corner_approach="centroid"``), with the
    pads' centres ``pinch_depth_m`` past the edge: the open fingers straddle the corner without
    touching it, and closing them presses a pad on each face. Squeezing closes the gripper.

  * ``pinch``: one robot closes its fingers across an object narrow enough to pass between
    them (``PINCH_MAX_SIDE_M``), approaching along its other horizontal side (at most
    ``PINCH_MAX_DEPTH_M``) from either end, with the pads' centres over the object's centre:
    the object hangs from a line through its centre of mass, and nothing turns it in the pads.

All grasp at ``height_m`` above the box's bottom, since the arms come from the side. By default
that is ``GRASP_HEIGHT_FRACTION`` of the box's height, above its centre of mass, and at least
``GRASP_MIN_HEIGHT_M``, but never within ``GRASP_TOP_MARGIN_M`` of its top: see
:func:`default_grasp_height`. A pre-grasp is the grasp backed off by
``pregrasp_offset_m`` against the approach (by default ``FLAT_PREGRASP_OFFSET_M`` for the pads
on a face, ``PREGRASP_OFFSET_M`` for fingers open around an edge).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import InvalidInputError
from common.mjcf import GRAVITY_M_S2, PAD_FRICTION
from common.se3 import check_se3, planar_pose, pose_to_xyzquat

Array = NDArray[np.float64]
Strategy = Literal["flat", "two-finger", "pinch"]
STRATEGIES: tuple[str, ...] = get_args(Strategy)
CornerApproach = Literal["bisector", "centroid"]

#: Fingertip pad beyond tool_frame with the fingers straight: joints at z = 0.070 of
#: end_effector_link, links 0.050 + 0.045 m, tool_frame at z = 0.130.
FLAT_CONTACT_OFFSET_M = 0.035
#: The pads' centres lie this far beyond tool_frame with the fingers open (the distal links
#: bent in by their mimic, the pad's centre 0.039 m along them), 0.0226 m off the tool axis on
#: their inner faces, with 0.006 m of pad ahead of the centre.
PAD_CENTRE_REACH_M = 0.0286
PAD_INNER_HALF_GAP_M = 0.0226
PAD_HALF_DEPTH_M = 0.006
#: A two-finger grasp puts the pads' centres this far past the edge. A 90° corner is twice as
#: wide as it is deep, so here the open pads clear its faces by 8.6 mm at their front and 14.6 mm
#: at their centre: the edge may be that far to one side of where it was seen. Deeper, they would
#: run into the faces and push the box instead of closing on it.
PINCH_DEPTH_M = 0.008
PREGRASP_OFFSET_M = 0.10
#: A flat pad needs no room to open around anything: it stops this far in front of its face
#: (perception is good to about 2 cm a side). The nearer the pre-grasp, the nearer the base can
#: stand without the wrist, backed off over the chassis, touching its own column.
FLAT_PREGRASP_OFFSET_M = 0.05
#: The lowest default grasp height [m]: a Gen3 Lite on the Dingo's column reaching a face
#: centre lower than this brings its gripper down to the chassis plate (0.069 m) when the base
#: stands near, and from farther back its shoulder has too little effort left to lift a 2 kg
#: box (a 0.185 m box grasped at 0.09 m from 0.65 m behind saturates the shoulder and the
#: lift stalls) ...
GRASP_MIN_HEIGHT_M = 0.13
#: ... and the least room left between the grasp and the box's top [m] (the pads reach about
#: 0.015 m above the grasp point; the rest is the perceived height's error).
GRASP_TOP_MARGIN_M = 0.04
#: The default grasp height as a fraction of the box's height. Held at mid-height the box hangs
#: from a line through its centre of mass, and the few millimetres the perceived centroid is off
#: across that line turn it about the line in the pads (13-16° in a carry), and a box set down
#: on one edge lands off its goal or leaves the pads' estimate of it 3.4 cm high. Most of that
#: turn is the simulator's soft-contact creep, which the noslip post-solve removes
#: (:mod:`common.mjcf`: 11° grasped this high without it, 2.3° with it). What is left is
#: gravity's: from a line a quarter of its height above the
#: centre of mass, an 8 mm offset turns a box at most atan(8 / (h / 4)), 6° for a 0.32 m box,
#: and a box hung from above its centre of mass swings back rather than over.
GRASP_HEIGHT_FRACTION = 0.75
SQUEEZE_DEPTH_M = 0.01
CENTROID_TOLERANCE_M = 0.01
UP = np.array([0.0, 0.0, 1.0])
#: The heaviest box two two-finger pinches of opposite corner edges hold [kg], measured in the
#: physics (the integration test holds it 10 s up at this mass, the pads sliding down the edges
#: by at most 1.4 cm at the rise; 1.5 kg slid 1.7 cm, 2.0 kg slid out).
#: Friction alone would hold 6 kg with the pads' 20 N: but each pad bears on a face at 45° to
#: its closing and touches it along the pad's edge, and the wedge pushes the pads out along the
#: approach, so a pinch holds a fraction of a flat press's weight.
PINCH_PAIR_MAX_MASS_KG = 1.4
#: The widest side one gripper closes across [m]: wide open, the pads' inner faces are
#: 2 x PAD_INNER_HALF_GAP_M (4.5 cm) apart, and the open fingers must pass either side of it
#: with the robot's pose known to a centimetre or so (its localization against the object's
#: pose) and its wrist turned up to the pre-grasp's tolerance: 1.25 cm to spare a side. A
#: finger tip that meets the object's end instead pushes it over.
PINCH_MAX_SIDE_M = 2 * (PAD_INNER_HALF_GAP_M - 0.0125)
#: ... and the longest side along the approach [m]: with the pads' centres over the object's
#: centre, its near end must stay 2 cm in front of the fingers' joints (0.060 m behind
#: tool_frame), which the open fingers straddle it from.
PINCH_MAX_DEPTH_M = 2 * (PAD_CENTRE_REACH_M + 0.060 - 0.02)
#: The heaviest object one robot carries alone [kg]: 80 % of a Gen3 Lite's rated 0.5 kg
#: payload (shared/reference/robots.md), for the carry's accelerations. The pinch's friction
#: would hold several kilograms (two pads at 15 N, friction 1.5): the arm, not the grip, limits.
ONE_ROBOT_MAX_MASS_KG = 0.4


@dataclass(frozen=True)
class GraspPose:
    """One end effector's grasp, in the object frame.

    ``T_obj_grasp``: tool_frame at contact (flat) or around the edge (two-finger), (4, 4).
    ``T_obj_pregrasp``: the same, backed off against the approach, (4, 4).
    ``contact_obj``: the contact point, the face centre or the point on the edge, (3,) [m].
    ``approach_obj``: unit approach (tool z) in the object frame, (3,).
    ``squeeze_depth_m``: how far the tool moves along the approach to squeeze (0: it closes the
    gripper instead).
    """

    name: str
    T_obj_grasp: Array
    T_obj_pregrasp: Array
    contact_obj: Array
    approach_obj: Array
    squeeze_depth_m: float = 0.0

    @property
    def T_obj_squeeze(self) -> Array:
        """The grasp pushed ``squeeze_depth_m`` along the approach."""
        T = self.T_obj_grasp.copy()
        T[:3, 3] += self.squeeze_depth_m * self.approach_obj
        return T


@dataclass(frozen=True)
class WorldGrasp:
    """A :class:`GraspPose` in the world frame, for a given object pose."""

    name: str
    T_world_grasp: Array
    T_world_pregrasp: Array
    T_world_squeeze: Array
    contact_world: Array


@dataclass(frozen=True)
class GraspCandidate:
    """A set of grasps (one per robot) that together hold the box.

    ``centroid_offset_m``: distance from the centroid to the line through the first two contact
    points (0 for a box's opposite faces or diagonal edges)."""

    strategy: Strategy
    name: str
    grasps: tuple[GraspPose, ...]
    centroid_offset_m: float

    @property
    def n_robots(self) -> int:
        return len(self.grasps)

    def in_world(self, T_world_obj: ArrayLike) -> list[WorldGrasp]:
        T = check_se3(T_world_obj, "object pose")
        return [
            WorldGrasp(
                g.name,
                T @ g.T_obj_grasp,
                T @ g.T_obj_pregrasp,
                T @ g.T_obj_squeeze,
                T[:3, :3] @ g.contact_obj + T[:3, 3],
            )
            for g in self.grasps
        ]

    def contact_distance_m(self) -> float:
        """Distance between the first two contact points [m] (the nominal inter-grasp span)."""
        return float(np.linalg.norm(self.grasps[0].contact_obj - self.grasps[1].contact_obj))


def object_pose(position: ArrayLike, yaw: float) -> Array:
    """(4, 4) world pose of a box's centroid from its position (3,) [m] and yaw [rad]."""
    p = np.asarray(position, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)) or not math.isfinite(yaw):
        raise InvalidInputError(
            f"object position {p.tolist()} / yaw {yaw} is not valid: give 3 "
            "finite numbers and a finite yaw"
        )
    return planar_pose(float(p[0]), float(p[1]), float(yaw), float(p[2]))


def to_world(T_world_obj: ArrayLike, T_obj: ArrayLike) -> Array:
    """Compose an object-frame pose with the object's world pose: ``T_world_obj @ T_obj``."""
    return check_se3(T_world_obj, "object pose") @ check_se3(T_obj, "object-frame pose")


def line_centroid_distance(
    p: ArrayLike, q: ArrayLike, centroid: ArrayLike = (0.0, 0.0, 0.0)
) -> float:
    """Distance [m] from ``centroid`` to the line through points ``p`` and ``q``."""
    a, b, c = (np.asarray(v, dtype=float) for v in (p, q, centroid))
    d = b - a
    n = float(np.linalg.norm(d))
    if n < 1e-12:
        return float(np.linalg.norm(c - a))
    return float(np.linalg.norm(np.cross(c - a, d)) / n)


def tool_rotation(approach: ArrayLike) -> Array:
    """Tool rotation with z = ``approach`` (horizontal), y = up, x = y cross z (finger closing)."""
    z = np.asarray(approach, dtype=float)
    z = z - UP * float(z @ UP)
    n = float(np.linalg.norm(z))
    if n < 1e-9:
        raise InvalidInputError(
            f"approach {np.asarray(approach).tolist()} is vertical; "
            "grasps here approach horizontally"
        )
    z = z / n
    x = np.cross(UP, z)
    return np.column_stack([x, UP, z])


def _pose(R: Array, p: Array) -> Array:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _grasp(
    name: str,
    contact: Array,
    approach: Array,
    tool_offset_m: float,
    pregrasp_offset_m: float,
    squeeze_depth_m: float,
) -> GraspPose:
    """Tool origin at ``contact + tool_offset_m * approach`` (negative: in front of the contact)."""
    R = tool_rotation(approach)
    a = R[:, 2]
    p = contact + tool_offset_m * a
    return GraspPose(
        name, _pose(R, p), _pose(R, p - pregrasp_offset_m * a), contact.copy(), a, squeeze_depth_m
    )


def closes_gripper(strategy: str) -> bool:
    """Whether a grasp of ``strategy`` holds by closing the fingers on the object (a pinch of
    edges or across it) rather than by the arms pressing pads on its faces."""
    return strategy in ("two-finger", "pinch")


def team_size(strategy: str) -> int:
    """How many robots a grasp of ``strategy`` takes: one for a pinch across the object, two for
    the others (opposite faces or edges)."""
    return 1 if strategy == "pinch" else 2


def check_size(size_lwh: ArrayLike) -> Array:
    s = np.asarray(size_lwh, dtype=float)
    if s.shape != (3,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise InvalidInputError(
            f"box size {np.asarray(size_lwh).tolist()} is not valid: give "
            "3 positive lengths l, w, h [m]"
        )
    return s


def default_grasp_height(h: float) -> float:
    """The grasp height [m] above the bottom of a box ``h`` tall: ``GRASP_HEIGHT_FRACTION`` of
    it, or ``GRASP_MIN_HEIGHT_M`` when that is higher, but never within ``GRASP_TOP_MARGIN_M`` of
    the top, nor below mid-height."""
    return max(
        h / 2, min(max(GRASP_HEIGHT_FRACTION * h, GRASP_MIN_HEIGHT_M), h - GRASP_TOP_MARGIN_M)
    )


def hold_capacity_kg(strategy: str, squeeze_min_n: float) -> float:
    """The heaviest box a team holds with ``strategy`` [kg]: a flat pair's two faces, each
    pressed with at least ``squeeze_min_n`` (what the lift waits for), by friction; a
    two-finger pair, what its pinches were measured to hold; one robot's pinch, its arm's
    payload."""
    if strategy == "flat":
        return 2.0 * PAD_FRICTION[0] * squeeze_min_n / GRAVITY_M_S2
    if strategy == "two-finger":
        return PINCH_PAIR_MAX_MASS_KG
    if strategy == "pinch":
        return ONE_ROBOT_MAX_MASS_KG
    raise InvalidInputError(f"grasp strategy {strategy!r} is not valid: use one of {STRATEGIES}")


def plan_grasps(
    size_lwh: ArrayLike,
    strategy: str = "flat",
    *,
    height_m: float | None = None,
    pregrasp_offset_m: float | None = None,
    flat_contact_offset_m: float = FLAT_CONTACT_OFFSET_M,
    squeeze_depth_m: float = SQUEEZE_DEPTH_M,
    pinch_depth_m: float = PINCH_DEPTH_M,
    centroid_tolerance_m: float = CENTROID_TOLERANCE_M,
    corner_approach: CornerApproach = "bisector",
) -> list[GraspCandidate]:
    """Candidate grasp pairs for a box of size (l, w, h) [m], in the object frame.

    ``flat`` gives the +x/-x face pair and the +y/-y face pair (longer span first);
    ``two-finger`` gives the two pairs of diagonally opposite vertical edges; ``pinch`` one
    robot's grasp across each side that fits between its fingers, from either end (none when
    no side fits: see :func:`pinch_fits`). ``height_m`` is the
    grasp height above the box's bottom (default: :func:`default_grasp_height`);
    ``pregrasp_offset_m`` the pre-grasp's back-off (default: ``FLAT_PREGRASP_OFFSET_M`` for
    ``flat``, ``PREGRASP_OFFSET_M`` for ``two-finger``).
    """
    s = check_size(size_lwh)
    l, w, h = (float(v) for v in s)
    if strategy not in STRATEGIES:
        raise InvalidInputError(
            f"grasp strategy {strategy!r} is not known; use one of {STRATEGIES}"
        )
    hz = default_grasp_height(h) if height_m is None else float(height_m)
    if pregrasp_offset_m is None:
        pregrasp_offset_m = FLAT_PREGRASP_OFFSET_M if strategy == "flat" else PREGRASP_OFFSET_M
    if not 0.0 < hz < h:
        raise InvalidInputError(
            f"grasp height {height_m} m is not valid: it must lie inside the "
            f"box, between 0 and its height {h} m"
        )
    for name, v in (
        ("pregrasp_offset_m", pregrasp_offset_m),
        ("centroid_tolerance_m", centroid_tolerance_m),
        ("squeeze_depth_m", squeeze_depth_m),
    ):
        if not (math.isfinite(v) and v >= 0):
            raise InvalidInputError(f"{name} = {v} is not valid: it must be finite and >= 0")
    if corner_approach not in get_args(CornerApproach):
        raise InvalidInputError(
            f"corner_approach {corner_approach!r} is not valid; use one of "
            f"{get_args(CornerApproach)}"
        )
    z = hz - h / 2  # object-frame height of the grasp
    if strategy == "flat":
        return _flat(l, w, z, pregrasp_offset_m, flat_contact_offset_m, squeeze_depth_m)
    if strategy == "pinch":
        return _pinch(l, w, z, pregrasp_offset_m)
    return _two_finger(
        l, w, z, pregrasp_offset_m, pinch_depth_m, centroid_tolerance_m, corner_approach
    )


def _flat(
    l: float, w: float, z: float, pre: float, contact_offset: float, squeeze: float
) -> list[GraspCandidate]:
    pairs = []
    for axis, half, label in ((0, l / 2, "x"), (1, w / 2, "y")):
        grasps = []
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign  # outward face normal
            contact = n * half + np.array([0.0, 0.0, z])
            tag = "+" if sign > 0 else "-"
            grasps.append(_grasp(f"{tag}{label} face", contact, -n, -contact_offset, pre, squeeze))
        pairs.append((2 * half, GraspCandidate("flat", f"{label} faces", tuple(grasps), 0.0)))
    pairs.sort(key=lambda c: -c[0])
    return [c for _span, c in pairs]


def _two_finger(
    l: float,
    w: float,
    z: float,
    pre: float,
    pinch: float,
    tol: float,
    corner_approach: CornerApproach,
) -> list[GraspCandidate]:
    corners = [(sx, sy) for sx in (1.0, -1.0) for sy in (1.0, -1.0)]
    points = {c: np.array([c[0] * l / 2, c[1] * w / 2, z]) for c in corners}
    centroid_at_height = np.array([0.0, 0.0, z])
    out = []
    for a, b in itertools.combinations(corners, 2):
        offset = line_centroid_distance(points[a], points[b], centroid_at_height)
        if offset > tol:
            continue  # adjacent corners: their line misses the centroid
        grasps = []
        for c in (a, b):
            if corner_approach == "bisector":
                approach = -np.array([c[0], c[1], 0.0]) / math.sqrt(2.0)
            else:
                approach = -points[c] * np.array([1.0, 1.0, 0.0])
            name = f"{'+' if c[0] > 0 else '-'}x{'+' if c[1] > 0 else '-'}y edge"
            grasps.append(_grasp(name, points[c], approach, pinch - PAD_CENTRE_REACH_M, pre, 0.0))
        out.append(
            GraspCandidate(
                "two-finger", f"{grasps[0].name} / {grasps[1].name}", tuple(grasps), offset
            )
        )
    return out


def pinch_fits(size_lwh: ArrayLike) -> bool:
    """Whether one gripper closes across a side of the object ``size_lwh`` (l, w, h) [m] with
    the other horizontal side short enough for the open fingers to reach its centre."""
    l, w, _h = (float(v) for v in check_size(size_lwh))
    return any(
        side <= PINCH_MAX_SIDE_M and depth <= PINCH_MAX_DEPTH_M for side, depth in ((l, w), (w, l))
    )


def _pinch(l: float, w: float, z: float, pre: float) -> list[GraspCandidate]:
    out = []
    # Closing across y (the width) approaches along x, and the other way round.
    for close_axis, side, depth in ((1, w, l), (0, l, w)):
        if side > PINCH_MAX_SIDE_M or depth > PINCH_MAX_DEPTH_M:
            continue
        along = 1 - close_axis
        for sign in (1.0, -1.0):
            approach = np.zeros(3)
            approach[along] = -sign  # from the +/- end towards the centre
            centre = np.array([0.0, 0.0, z])
            name = f"{'+' if sign > 0 else '-'}{'xy'[along]} end"
            g = _grasp(name, centre, approach, -PAD_CENTRE_REACH_M, pre, 0.0)
            out.append(GraspCandidate("pinch", f"pinch from the {name}", (g,), 0.0))
    return out


def bid_poses(
    candidates: Sequence[GraspCandidate],
    T_world_obj: ArrayLike,
    which: Literal["grasp", "pregrasp"] = "pregrasp",
) -> tuple[Array, list[tuple[int, int]]]:
    """The (C, 7) world poses (x, y, z, qw, qx, qy, qz) to put in a ``BidRequest``, and for each
    row the (candidate index, grasp index) it stands for."""
    rows: list[Array] = []
    index: list[tuple[int, int]] = []
    for ci, cand in enumerate(candidates):
        for gi, g in enumerate(cand.in_world(T_world_obj)):
            T = g.T_world_pregrasp if which == "pregrasp" else g.T_world_grasp
            rows.append(pose_to_xyzquat(T))
            index.append((ci, gi))
    return (np.array(rows) if rows else np.zeros((0, 7))), index
