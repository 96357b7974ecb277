"""The fleet as Foxglove sees it: comanip's messages turned into Foxglove's own schemas
(``FrameTransforms``, ``SceneUpdate``, ``Log``) and plain series for its Plot panel.

A pure core: messages in, Foxglove message objects and dicts out, no transport. ``comanip view``
and ``comanip record`` feed it from Zenoh and log what it builds to a WebSocket server or an
MCAP file (``comanip/view.py``).

Frames: ``site`` is the root; ``<id>/base_link`` is a robot's base where its localization puts it,
``<id>/base_link_true`` where the simulator has it (only when a simulator publishes its truth),
``<id>/tool`` its tool frame under its base.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    Grid,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector2,
    Vector3,
)

from common.description import GEN3_LITE_JOINTS
from common.footprint import FOOTPRINT_M
from common.messages import (
    EventKind,
    ObjectDetection,
    Plan,
    RobotMode,
    RobotState,
    TaskEvent,
    TaskStatus,
    Truth,
)
from common.robot import RobotModel
from common.se3 import pose_from_xyzquat
from common.site_map import Cell, SiteMap

SITE_FRAME = "site"
# The arm's links from its base to its last joint (the joint table's), drawn with the tool as one
# line through their origins.
ARM_CHAIN = (GEN3_LITE_JOINTS[0][1], *(child for _, _, child, *_ in GEN3_LITE_JOINTS))
BASE_HEIGHT_M = 0.18  # the drawn chassis' height (Dingo-O body, robots.md)
# How long a finished task's entity is deleted in every scene [s]: a client that saw it sees it go.
DELETE_FOR_S = 5.0
# Arm joints that moved less than this since the arm was last drawn keep that drawing [rad]: a
# millimetre at the tool of a 0.6 m arm.
ARM_DRAW_TOL_RAD = 1e-3
# The site map's occupied cells are drawn this tall [m] (a map has no heights).
OBSTACLE_HEIGHT_M = 0.4
# Each plan is drawn with at most this many points: Foxglove draws a line of 100 as well as 1000.
PLAN_POINTS = 50

MODE_COLOURS: dict[str, tuple[float, float, float]] = {
    RobotMode.IDLE: (0.55, 0.55, 0.6),
    RobotMode.MOVING: (0.2, 0.5, 0.9),
    RobotMode.HOLDING: (0.95, 0.6, 0.1),
    RobotMode.FAULT: (0.9, 0.1, 0.1),
}
EVENT_LEVELS: dict[str, LogLevel] = {
    EventKind.FAILED: LogLevel.Error,
    EventKind.HELD: LogLevel.Warning,
    EventKind.CANCELLED: LogLevel.Warning,
}


def stamp(t: float) -> Timestamp:
    """A Foxglove timestamp of ``t`` seconds (sim or wall time, as the messages carry)."""
    t = max(0.0, float(t))
    sec = math.floor(t)
    return Timestamp(sec, min(999_999_999, round((t - sec) * 1e9)))


def _colour(rgb: tuple[float, float, float], a: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def _parts(T: np.ndarray) -> tuple[Vector3, Quaternion]:
    """The translation and rotation of a (4, 4) transform, as Foxglove has them."""
    q = pin.Quaternion(np.ascontiguousarray(T[:3, :3]))
    p = T[:3, 3]
    return (
        Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
        Quaternion(x=q.x, y=q.y, z=q.z, w=q.w),
    )


def _transform(
    t: float, parent: str, child: str, parts: tuple[Vector3, Quaternion]
) -> FrameTransform:
    translation, rotation = parts
    return FrameTransform(
        timestamp=stamp(t),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=translation,
        rotation=rotation,
    )


def _planar_transform(
    t: float, parent: str, child: str, x: float, y: float, yaw: float
) -> FrameTransform:
    """A base's transform, its rotation about z straight from the yaw."""
    h = 0.5 * float(yaw)
    return FrameTransform(
        timestamp=stamp(t),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=float(x), y=float(y), z=0.0),
        rotation=Quaternion(x=0.0, y=0.0, z=math.sin(h), w=math.cos(h)),
    )


def _planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> Pose:
    """A pose at (x, y, z) turned by ``yaw`` about z."""
    h = 0.5 * float(yaw)
    return Pose(
        position=Vector3(x=float(x), y=float(y), z=float(z)),
        orientation=Quaternion(x=0.0, y=0.0, z=math.sin(h), w=math.cos(h)),
    )


def occupied_rectangles(occupied: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Rectangles ``(row0, row1, col0, col1)`` (ends exclusive) that cover the True cells of
    ``occupied`` exactly, without overlap: each row's runs, a run grown upward while the next
    row has the same run."""
    out: list[tuple[int, int, int, int]] = []
    open_: dict[tuple[int, int], int] = {}  # (col0, col1) -> first row of the rectangle
    rows = occupied.shape[0]
    for i in range(rows + 1):
        runs: set[tuple[int, int]] = set()
        if i < rows:
            row = np.concatenate(([False], occupied[i], [False])).astype(np.int8)
            edges = np.flatnonzero(np.diff(row))
            runs = {(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)}
        for run in [r for r in open_ if r not in runs]:
            out.append((open_.pop(run), i, *run))
        for run in runs:
            open_.setdefault(run, i)
    return sorted(out)


def base_frame(robot_id: str, true: bool = False) -> str:
    return f"{robot_id}/base_link" + ("_true" if true else "")


def tool_frame(robot_id: str) -> str:
    return f"{robot_id}/tool"


@dataclass
class TaskView:
    """What the view knows of one task, from its events."""

    task_id: str
    status: TaskStatus = TaskStatus.PENDING
    phase: str = ""
    detail: str = ""
    robots: list[str] = field(default_factory=list)
    goal: tuple[float, float, float] | None = None  # x, y, yaw of the object at the end
    grasps: dict[str, tuple[float, float]] = field(default_factory=dict)  # robot -> contact x, y
    object_position: tuple[float, float, float] | None = None
    inter_grasp_m: float | None = None
    stamp: float = 0.0


class FleetScene:
    """The latest of every robot's state and plan, every detection, the simulator's truth and
    each task's events, and the Foxglove messages that show them."""

    def __init__(self, models: dict[str, RobotModel], site_map: SiteMap | None = None) -> None:
        """``models``: each robot's kinematic model by id (a robot of no known model is drawn
        as a base without an arm); ``site_map``: the site's occupancy map, the walls and fixed
        objects the robots localize on."""
        self.models = models
        self.site_map = site_map
        self._obstacles: list[CubePrimitive] | None = None  # built on first use
        self.states: dict[str, RobotState] = {}
        self.plans: dict[str, Plan] = {}
        self.detections: dict[tuple[str, str], ObjectDetection] = {}
        self.truth: Truth | None = None
        self.tasks: dict[str, TaskView] = {}
        # Robot id -> the tool's pose in its base frame, the arm's drawn points, and the arm
        # joints they were computed from.
        self._tool: dict[str, tuple[Vector3, Quaternion]] = {}
        self._arm_points: dict[str, list[Point3]] = {}
        self._arm_q: dict[str, np.ndarray] = {}
        self._drawn: dict[str, tuple[str, str]] = {}  # robot id -> mode, fault of its entity
        # Each entity built once, when what it shows arrives (the scene repeats the rest).
        self._entities: dict[str, SceneEntity] = {}

    # --- input --------------------------------------------------------------------------
    def on_state(self, msg: RobotState) -> None:
        rid = msg.robot_id
        self.states[rid] = msg
        model = self.models.get(rid)
        moved = False
        if model is None or not model.has_arm or msg.q.shape != (model.nq,):
            moved = self._tool.pop(rid, None) is not None
            self._arm_points.pop(rid, None)
            self._arm_q.pop(rid, None)
        else:
            last = self._arm_q.get(rid)
            if last is None or float(np.max(np.abs(msg.q[3:] - last))) >= ARM_DRAW_TOL_RAD:
                # Poses in the base frame: the arm as the joints have it, wherever the base is.
                q = msg.q.copy()
                q[:3] = 0.0
                frames = [f for f in ARM_CHAIN if f in model.frames]
                poses = model.frame_poses(q, [*frames, model.ee_frame])
                self._tool[rid] = _parts(poses[-1])
                self._arm_points[rid] = [
                    Point3(x=x, y=y, z=z) for x, y, z in (T[:3, 3].tolist() for T in poses)
                ]
                self._arm_q[rid] = msg.q[3:].copy()
                moved = True
        # Both entities follow the base frame on /tf: the body changes only with the mode, the
        # arm only when it moves.
        drawn = (str(msg.mode), msg.fault_reason)
        if self._drawn.get(rid) != drawn:
            self._entities[f"robot/{rid}"] = self._robot(stamp(msg.stamp), rid, msg)
            self._drawn[rid] = drawn
        if moved:
            points = self._arm_points.get(rid)
            if points:
                self._entities[f"arm/{rid}"] = self._arm(stamp(msg.stamp), rid, points)
            else:
                self._entities.pop(f"arm/{rid}", None)

    def on_plan(self, msg: Plan) -> None:
        self.plans[msg.robot_id] = msg
        if msg.times.size:
            self._entities[f"plan/{msg.robot_id}"] = self._plan(stamp(msg.stamp), msg)

    def on_detection(self, msg: ObjectDetection) -> None:
        self.detections[(msg.robot_id, msg.object_id)] = msg
        entity = self._detection(stamp(msg.stamp), msg)
        self._entities[f"detection/{msg.robot_id}/{msg.object_id}"] = entity

    def on_truth(self, msg: Truth) -> None:
        self.truth = msg
        for object_id, entity in self._truth(stamp(msg.stamp), msg):
            self._entities[f"truth/{object_id}"] = entity

    def on_event(self, msg: TaskEvent) -> Log | None:
        """Update the task's view; returns the event as a Log line (none for progress)."""
        task = self.tasks.setdefault(msg.task_id, TaskView(msg.task_id))
        task.stamp = msg.stamp
        if msg.phase:
            task.phase = msg.phase
        if msg.kind == EventKind.PROGRESS:
            d = msg.data
            if {"object_x", "object_y", "object_z"} <= d.keys():
                task.object_position = (d["object_x"], d["object_y"], d["object_z"])
            if "inter_grasp_m" in d:
                task.inter_grasp_m = d["inter_grasp_m"]
            self._update_task(task)
            return None
        d = msg.data
        if msg.kind == EventKind.SUBMITTED and {"goal_x", "goal_y", "goal_yaw"} <= d.keys():
            task.goal = (d["goal_x"], d["goal_y"], d["goal_yaw"])
        if msg.kind == EventKind.ASSIGNED:
            task.grasps = {
                k.removesuffix("_grasp_x"): (v, d.get(k.removesuffix("_x") + "_y", 0.0))
                for k, v in d.items()
                if k.endswith("_grasp_x")
            }
            task.robots = sorted(task.grasps)
        task.status = _STATUS_AFTER.get(msg.kind, task.status)
        task.detail = msg.detail
        self._update_task(task)
        return Log(
            timestamp=stamp(msg.stamp),
            level=EVENT_LEVELS.get(msg.kind, LogLevel.Info),
            message=f"{msg.kind} {msg.phase} {msg.detail}".strip(),
            name=msg.task_id,
        )

    def _update_task(self, task: TaskView) -> None:
        entity = self._task(stamp(task.stamp), task)
        key = f"task/{task.task_id}"
        if entity is None:
            self._entities.pop(key, None)
        else:
            self._entities[key] = entity

    # --- output -------------------------------------------------------------------------
    def transforms(self, t: float) -> FrameTransforms:
        out = []
        for rid, st in sorted(self.states.items()):
            x, y, yaw = st.q[:3]
            out.append(_planar_transform(t, SITE_FRAME, base_frame(rid), x, y, yaw))
            tool = self._tool.get(rid)
            if tool is not None:
                out.append(_transform(t, base_frame(rid), tool_frame(rid), tool))
        if self.truth is not None:
            for rid, (x, y, yaw) in sorted(self.truth.robots.items()):
                out.append(_planar_transform(t, SITE_FRAME, base_frame(rid, true=True), x, y, yaw))
        return FrameTransforms(transforms=out)

    def scene(self, t: float) -> SceneUpdate:
        """Every entity, each as of the message it shows: a client that joins, or a recording
        opened at any point, has the whole scene in one update."""
        # A finished task's entity is deleted for a few seconds after, then forgotten.
        deleted = [
            k
            for k, task in self.tasks.items()
            if task.status.terminal and t - task.stamp <= DELETE_FOR_S
        ]
        return SceneUpdate(
            entities=[e for _, e in sorted(self._entities.items())],
            deletions=[
                SceneEntityDeletion(
                    timestamp=stamp(t),
                    type=SceneEntityDeletionType.MatchingId,
                    id=f"task/{k}",
                )
                for k in sorted(deleted)
            ],
        )

    def map_obstacles(self, t: float) -> SceneUpdate | None:
        """The site map's occupied cells as blocks (``/map/obstacles``): walls, shelves and
        pillars in the 3D scene, merged into rectangles. A map has no heights: each is drawn
        ``OBSTACLE_HEIGHT_M`` tall."""
        m = self.site_map
        if m is None:
            return None
        if self._obstacles is None:
            _, _, yaw = m.origin
            cubes = []
            for i0, i1, j0, j1 in occupied_rectangles(m.cells == Cell.OCCUPIED):
                ((cx, cy),) = m.to_site(np.array([[(i0 + i1) / 2, (j0 + j1) / 2]]))
                cubes.append(
                    CubePrimitive(
                        pose=_planar_pose(cx, cy, yaw, z=OBSTACLE_HEIGHT_M / 2),
                        size=Vector3(
                            x=(j1 - j0) * m.resolution_m,
                            y=(i1 - i0) * m.resolution_m,
                            z=OBSTACLE_HEIGHT_M,
                        ),
                        color=_colour((0.35, 0.35, 0.4), 0.7),
                    )
                )
            self._obstacles = cubes
        entity = SceneEntity(
            timestamp=stamp(t), frame_id=SITE_FRAME, id="map/obstacles", cubes=self._obstacles
        )
        return SceneUpdate(entities=[entity])

    def map_grid(self, t: float) -> Grid | None:
        """The site map as a Foxglove grid (``/map``): nav2's occupancy values (0 free, 100
        occupied, -1 unknown) as int8 cells, rows along the map's y from its origin."""
        m = self.site_map
        if m is None:
            return None
        _rows, cols = m.shape
        ox, oy, oyaw = m.origin
        return Grid(
            timestamp=stamp(t),
            frame_id=SITE_FRAME,
            pose=_planar_pose(ox, oy, oyaw),
            column_count=cols,
            cell_size=Vector2(x=m.resolution_m, y=m.resolution_m),
            row_stride=cols,
            cell_stride=1,
            fields=[
                PackedElementField(
                    name="occupancy", offset=0, type=PackedElementFieldNumericType.Int8
                )
            ],
            data=np.ascontiguousarray(m.cells, dtype=np.int8).tobytes(),
        )

    def robot_series(self, rid: str) -> dict[str, Any]:
        """One robot's numbers for a Plot panel (``/robots/<id>/state``)."""
        st = self.states[rid]
        cov = st.pose_covariance
        out: dict[str, Any] = {
            "stamp": st.stamp,
            "mode": str(st.mode),
            "fault_reason": st.fault_reason,
            "goal_id": st.goal_id,
            "goal_reached": st.goal_reached,
            "x": float(st.q[0]),
            "y": float(st.q[1]),
            "yaw": float(st.q[2]),
            "press_force_n": st.ee_force_n,
            "mpc_rate_hz": st.mpc_rate_hz,
            "gripper_position_rad": st.gripper_position_rad,
            # The 1-sigma position uncertainty of the localization [m] (0 when not localized).
            "position_sigma_m": float(math.sqrt(max(0.0, cov[0] + cov[4])))
            if cov.size == 9
            else 0.0,
        }
        # The grip's inter-grasp stretch of the running task this robot carries in [m].
        stretch = [
            t.inter_grasp_m
            for t in self.tasks.values()
            if rid in t.robots and not t.status.terminal and t.inter_grasp_m is not None
        ]
        if stretch:
            out["inter_grasp_m"] = stretch[-1]
        if st.ee_load_n.size == 3:
            out["measured_push_n"] = float(math.hypot(st.ee_load_n[0], st.ee_load_n[1]))
            out["measured_lift_n"] = float(st.ee_load_n[2])
        if self.truth is not None and rid in self.truth.robots:
            x, y, _yaw = self.truth.robots[rid]
            out["localization_error_m"] = float(math.hypot(st.q[0] - x, st.q[1] - y))
        return out

    def truth_series(self) -> dict[str, Any]:
        """The simulator's ground truth (``/truth``): each object's pose and the normal force
        each robot's contact puts on it [N], and each robot's true base pose."""
        truth = self.truth
        if truth is None:
            return {}
        objects = []
        for obj in truth.objects:
            T = pose_from_xyzquat(obj.pose)
            objects.append(
                {
                    "object_id": obj.object_id,
                    "x": float(T[0, 3]),
                    "y": float(T[1, 3]),
                    "z": float(T[2, 3]),
                    "yaw": float(math.atan2(T[1, 0], T[0, 0])),
                    "contact_forces_n": {r: float(v) for r, v in obj.contact_forces_n.items()},
                }
            )
        robots = {r: [float(v) for v in pose] for r, pose in truth.robots.items()}
        return {"stamp": truth.stamp, "objects": objects, "robots": robots}

    def task_table(self) -> dict[str, Any]:
        """Every task the view has seen (``/tasks``), for a table panel."""
        return {
            "tasks": [
                {
                    "task_id": t.task_id,
                    "status": str(t.status),
                    "phase": t.phase,
                    "robots": ",".join(t.robots),
                    "detail": t.detail,
                    "inter_grasp_m": t.inter_grasp_m,
                    "stamp": t.stamp,
                }
                for t in sorted(self.tasks.values(), key=lambda v: v.task_id)
            ]
        }

    # --- entities -----------------------------------------------------------------------
    def _robot(self, ts: Timestamp, rid: str, st: RobotState) -> SceneEntity:
        rgb = MODE_COLOURS.get(st.mode, MODE_COLOURS[RobotMode.IDLE])
        text = f"{rid} {st.mode}" + (f": {st.fault_reason}" if st.fault_reason else "")
        return SceneEntity(
            timestamp=ts,
            frame_id=base_frame(rid),
            id=f"robot/{rid}",
            # Drawn where its frame is now: the entity is built once per mode, /tf runs on.
            frame_locked=True,
            cubes=[
                CubePrimitive(
                    pose=_planar_pose(0.0, 0.0, 0.0, z=BASE_HEIGHT_M / 2),
                    size=Vector3(x=FOOTPRINT_M[0], y=FOOTPRINT_M[1], z=BASE_HEIGHT_M),
                    color=_colour(rgb, 0.8),
                )
            ],
            texts=[
                TextPrimitive(
                    pose=_planar_pose(0.0, 0.0, 0.0, z=0.9),
                    billboard=True,
                    font_size=14.0,
                    scale_invariant=True,
                    color=_colour((1.0, 1.0, 1.0)),
                    text=text,
                )
            ],
        )

    def _arm(self, ts: Timestamp, rid: str, points: list[Point3]) -> SceneEntity:
        """The arm as one line through its links' origins, base to tool, in the base frame."""
        return SceneEntity(
            timestamp=ts,
            frame_id=base_frame(rid),
            id=f"arm/{rid}",
            frame_locked=True,
            lines=[
                LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip,
                    thickness=0.05,
                    points=points,
                    color=_colour((0.15, 0.15, 0.15)),
                )
            ],
        )

    def _plan(self, ts: Timestamp, plan: Plan) -> SceneEntity:
        idx = np.unique(np.linspace(0, len(plan.times) - 1, PLAN_POINTS).round().astype(int))
        base = [Point3(x=x, y=y, z=0.02) for x, y in plan.base[idx, :2].tolist()]
        lines = [LinePrimitive(thickness=0.02, points=base, color=_colour((0.2, 0.5, 0.9), 0.9))]
        if plan.ee.shape[0] == len(plan.times):
            tool = [Point3(x=x, y=y, z=z) for x, y, z in plan.ee[idx, :3].tolist()]
            lines.append(
                LinePrimitive(thickness=0.015, points=tool, color=_colour((0.9, 0.4, 0.9), 0.9))
            )
        return SceneEntity(
            timestamp=ts, frame_id=SITE_FRAME, id=f"plan/{plan.robot_id}", lines=lines
        )

    def _detection(self, ts: Timestamp, d: ObjectDetection) -> SceneEntity:
        pose = _planar_pose(d.position[0], d.position[1], d.yaw, z=d.position[2])
        sigma = np.sqrt(np.maximum(d.covariance[:3], 0.0))
        # The box as this robot's lidar fits it, and its 2-sigma position ellipsoid.
        return SceneEntity(
            timestamp=ts,
            frame_id=SITE_FRAME,
            id=f"detection/{d.robot_id}/{d.object_id}",
            cubes=[
                CubePrimitive(
                    pose=pose,
                    size=Vector3(x=float(d.size[0]), y=float(d.size[1]), z=float(d.size[2])),
                    color=_colour((0.3, 0.7, 1.0), 0.15 + 0.35 * d.quality),
                )
            ],
            spheres=[
                SpherePrimitive(
                    pose=pose,
                    size=Vector3(
                        x=float(4 * sigma[0]), y=float(4 * sigma[1]), z=float(4 * sigma[2])
                    ),
                    color=_colour((1.0, 1.0, 0.2), 0.5),
                )
            ],
        )

    def _truth(self, ts: Timestamp, truth: Truth) -> list[tuple[str, SceneEntity]]:
        out = []
        for obj in truth.objects:
            x, y, z, qw, qx, qy, qz = (float(v) for v in obj.pose)
            pose = Pose(
                position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)
            )
            out.append(
                (
                    obj.object_id,
                    SceneEntity(
                        timestamp=ts,
                        frame_id=SITE_FRAME,
                        id=f"truth/{obj.object_id}",
                        cubes=[
                            CubePrimitive(
                                pose=pose,
                                size=Vector3(
                                    x=float(obj.size[0]), y=float(obj.size[1]), z=float(obj.size[2])
                                ),
                                color=_colour((0.2, 0.85, 0.3), 0.35),
                            )
                        ],
                    ),
                )
            )
        return out

    def _task(self, ts: Timestamp, task: TaskView) -> SceneEntity | None:
        """An open task's goal (an arrow along the object's final yaw), its grasp points and
        the coordinator's estimate of where the object is."""
        if task.status not in (TaskStatus.PENDING, TaskStatus.ACTIVE, TaskStatus.HELD):
            return None
        z = task.object_position[2] if task.object_position is not None else 0.15
        arrows, spheres = [], []
        if task.goal is not None:
            gx, gy, gyaw = task.goal
            arrows.append(
                ArrowPrimitive(
                    pose=_planar_pose(gx, gy, gyaw, z=0.02),
                    shaft_length=0.3,
                    shaft_diameter=0.03,
                    head_length=0.1,
                    head_diameter=0.08,
                    color=_colour((0.2, 0.85, 0.3), 0.9),
                )
            )
        for gx, gy in task.grasps.values():
            spheres.append(
                SpherePrimitive(
                    pose=_planar_pose(gx, gy, 0.0, z=z),
                    size=Vector3(x=0.05, y=0.05, z=0.05),
                    color=_colour((0.9, 0.2, 0.9), 0.9),
                )
            )
        if task.object_position is not None:
            spheres.append(
                SpherePrimitive(
                    pose=_planar_pose(*task.object_position[:2], 0.0, z=z),
                    size=Vector3(x=0.06, y=0.06, z=0.06),
                    color=_colour((1.0, 0.3, 0.1), 0.9),
                )
            )
        return SceneEntity(
            timestamp=ts,
            frame_id=SITE_FRAME,
            id=f"task/{task.task_id}",
            arrows=arrows,
            spheres=spheres,
        )


_STATUS_AFTER: dict[EventKind, TaskStatus] = {
    EventKind.SUBMITTED: TaskStatus.PENDING,
    EventKind.ASSIGNED: TaskStatus.ACTIVE,
    EventKind.PHASE: TaskStatus.ACTIVE,
    EventKind.RESUMED: TaskStatus.ACTIVE,
    EventKind.HELD: TaskStatus.HELD,
    EventKind.DONE: TaskStatus.DONE,
    EventKind.FAILED: TaskStatus.FAILED,
    EventKind.CANCELLED: TaskStatus.CANCELLED,
}
