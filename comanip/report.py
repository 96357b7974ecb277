"""The demo's report folder: ``metrics.json`` and plots (top-down paths, end-effector tracking
error, inter-grasp distance), next to the key frames the simulator rendered."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.cli import DEFAULT_FLEET_FILE
from agents.settings import load_fleet
from common.footprint import footprint_corners, nearest_points, polygon_contains
from common.robot import RobotModel, load_robot
from common.se3 import quat_to_matrix, wrap_angle
from coordinator.phases import Phase, PhaseConfig
from sim.world_config import ObstacleShape, WorldConfig

Array = NDArray[np.float64]

FOOTPRINT_HALF_M = (0.345, 0.26)


def _rect(
    x: float, y: float, yaw: float, half: tuple[float, float] = FOOTPRINT_HALF_M, n: int = 12
) -> np.ndarray:
    hl, hw = half
    s = np.linspace(-1, 1, n)
    edge = np.concatenate(
        [
            np.c_[s * hl, np.full(n, hw)],
            np.c_[s * hl, np.full(n, -hw)],
            np.c_[np.full(n, hl), s * hw],
            np.c_[np.full(n, -hl), s * hw],
        ]
    )
    c, si = math.cos(yaw), math.sin(yaw)
    return edge @ np.array([[c, si], [-si, c]]) + [x, y]


def _inside(p: np.ndarray, x: float, y: float, yaw: float, half: tuple[float, float]) -> bool:
    c, s = math.cos(yaw), math.sin(yaw)
    d = p - [x, y]
    lx, ly = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
    return bool(np.any((np.abs(lx) <= half[0]) & (np.abs(ly) <= half[1])))


def footprint_distance(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    """Distance between two robot footprints [m] (0 when they overlap), from boundary samples."""
    pa, pb = _rect(*a), _rect(*b)
    if _inside(pa, *b, FOOTPRINT_HALF_M) or _inside(pb, *a, FOOTPRINT_HALF_M):
        return 0.0
    d = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)
    return float(d.min())


def min_clearance(
    states: dict[str, list[tuple[float, list[float], str]]],
    arena_half_m: tuple[float, float] = (3.0, 3.0),
) -> float:
    """Smallest robot-robot footprint distance and robot-wall distance (walls at
    ``arena_half_m`` x, y from the centre) over the run."""
    ids = sorted(states)
    best = math.inf
    if not ids:
        return best
    t_grid = np.array([t for t, _, _ in states[ids[0]]])
    series = {
        r: (np.array([t for t, _, _ in states[r]]), np.array([q[:3] for _, q, _ in states[r]]))
        for r in ids
    }
    for t in t_grid[::2]:
        poses = {}
        for r in ids:
            ts, qs = series[r]
            if ts.size == 0:
                continue
            i = int(np.clip(np.searchsorted(ts, t), 0, ts.size - 1))
            poses[r] = tuple(qs[i])
        for i, a in enumerate(ids):
            if a not in poses:
                continue
            pts = _rect(*poses[a])
            wall = np.asarray(arena_half_m) - np.max(np.abs(pts), axis=0)
            best = min(best, float(wall.min()))
            for b in ids[i + 1 :]:
                if b in poses:
                    best = min(best, footprint_distance(poses[a], poses[b]))
    return best


def _disc_gap(poly: np.ndarray, centre: np.ndarray, radius: float) -> float:
    """Gap [m] between a convex counter-clockwise polygon and a disc (0 when they overlap)."""
    if polygon_contains(poly, centre):
        return 0.0
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(((centre - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(centre - (a + t[:, None] * ab), axis=1)
    return max(0.0, float(d.min()) - radius)


def static_clearance(
    world: WorldConfig,
    poses: dict[str, list[tuple[float, float, float]]],
    half: dict[str, tuple[float, float]],
) -> tuple[float, str]:
    """The closest any rectangle (``half[who]`` half extents at each of ``poses[who]``, x y yaw)
    comes to a static obstacle of ``world`` (its obstacles, exact boxes and cylinders, and its
    arena walls) [m], and what it was (``who`` and the obstacle)."""
    best, what = math.inf, ""
    hx, hy = world.arena.size_m[0] / 2, world.arena.size_m[1] / 2
    obstacles = [
        (
            ob.name,
            ob.shape == ObstacleShape.CYLINDER,
            footprint_corners(
                (ob.pose.x, ob.pose.y, ob.pose.yaw), (ob.size[0] / 2, ob.size[1] / 2)
            ),
            np.array([ob.pose.x, ob.pose.y]),
            ob.size[0] / 2,
        )
        for ob in world.obstacles
    ]
    for who, series in poses.items():
        for pose in series:
            poly = footprint_corners(pose, half[who])
            if world.arena.walls:
                wall = float(min(hx - np.max(np.abs(poly[:, 0])), hy - np.max(np.abs(poly[:, 1]))))
                if wall < best:
                    best, what = wall, f"{who} and the wall"
            for name, disc, corners, centre, radius in obstacles:
                gap = _disc_gap(poly, centre, radius) if disc else nearest_points(poly, corners)[0]
                if gap < best:
                    best, what = gap, f"{who} and {name}"
    return best, what


def _box_yaw(pose7: list[float]) -> float:
    R = quat_to_matrix(pose7[3:7])
    return math.atan2(R[1, 0], R[0, 0])


def regrasps(events: list[dict[str, Any]]) -> int:
    """How many times the task went back to the pre-grasp after a lift (a box not held,
    grasped again): from its phase events."""
    lifted, n = False, 0
    for e in events:
        if e.get("phase") == Phase.LIFT.value:
            lifted = True
        elif e.get("phase") == Phase.PRE_GRASP.value and lifted:
            n += 1
    return n


def compute_metrics(scenario: Any, rec: Any, result: dict[str, Any]) -> dict[str, Any]:
    events = rec.events
    t_start = next((e["t"] for e in events if e["kind"] in ("submitted", "assigned")), None)
    t_end = next((e["t"] for e in events if e["kind"] in ("done", "failed", "cancelled")), None)
    out: dict[str, Any] = {"regrasps": regrasps(events)}
    out["sim_duration_s"] = (
        round(float(t_end - t_start), 2) if t_start is not None and t_end is not None else None
    )
    if rec.box:
        final = rec.box[-1][1]
        gx, gy, gyaw = scenario.goal
        out["box_final_error_m"] = round(math.hypot(final[0] - gx, final[1] - gy), 4)
        dyaw = wrap_angle(_box_yaw(final) - gyaw)
        out["box_final_yaw_error_rad"] = round(
            abs(wrap_angle(2 * dyaw) / 2) if abs(abs(dyaw) - math.pi) < math.pi / 2 else abs(dyaw),
            4,
        )
        z = [p[2] for _, p in rec.box]
        out["box_max_lift_m"] = round(max(z) - z[0], 4)
    else:
        out["box_final_error_m"] = None
        out["box_final_yaw_error_rad"] = None
        out["box_max_lift_m"] = None
    carry = [p for p in rec.progress if "inter_grasp_m" in p]
    out["max_grasp_stretch_m"] = None
    out["max_grasp_stretch_estimated_m"] = None
    if carry:
        d = np.array([p["inter_grasp_m"] for p in carry])
        out["max_grasp_stretch_estimated_m"] = round(float(np.max(np.abs(d - d[0]))), 4)
        true = true_grasp_stretch(
            rec.states, getattr(rec, "robot_truth", {}), carry[0]["t"], carry[-1]["t"]
        )
        # Without the simulator's truth (an older record) the coordinator's view is all there is.
        out["max_grasp_stretch_m"] = (
            round(true, 4) if true is not None else out["max_grasp_stretch_estimated_m"]
        )
    from comanip.scenario import world_for

    arena = world_for(scenario).arena.size_m
    mc = min_clearance(rec.states, (arena[0] / 2, arena[1] / 2))
    out["min_clearance_m"] = round(mc, 4) if math.isfinite(mc) else None
    out.update(_static_metrics(scenario, rec))
    rates = [float(np.percentile(v[5:], 5)) for v in rec.mpc_rates.values() if len(v) > 10]
    out["mpc_rate_hz_min"] = round(min(rates), 1) if rates else None
    loc = localization_errors(rec.states, getattr(rec, "robot_truth", {}))
    out["localization_error_m_max"] = round(max(loc.values()), 4) if loc else None
    out["localization_error_m_by_robot"] = {r: round(e, 4) for r, e in sorted(loc.items())}
    return out


def _static_metrics(scenario: Any, rec: Any) -> dict[str, Any]:
    """The site's static obstacles, from ground truth: the closest approach of any robot's
    footprint or the box to one (``min_static_clearance_m``), the simulator's contacts with
    them, and the team carry's planned path (``path_length_m``, ``plan_ms``, from the
    assignment's event)."""
    from comanip.scenario import world_for

    out: dict[str, Any] = {}
    world = world_for(scenario)
    poses: dict[str, list[tuple[float, float, float]]] = {
        r: [(float(p[0]), float(p[1]), float(p[2])) for _, p in series[::2]]
        for r, series in getattr(rec, "robot_truth", {}).items()
    }
    half = {r: FOOTPRINT_HALF_M for r in poses}
    if rec.box:
        poses["box"] = [(p[0], p[1], _box_yaw(p)) for _, p in rec.box[::2]]
        half["box"] = (scenario.box_size[0] / 2, scenario.box_size[1] / 2)
    sc, what = static_clearance(world, poses, half)
    out["min_static_clearance_m"] = round(sc, 4) if math.isfinite(sc) else None
    out["min_static_clearance_between"] = what
    out["static_contacts"] = list(getattr(rec, "static_contacts", []))
    assigned: dict[str, Any] = next((e for e in rec.events if e["kind"] == "assigned"), {})
    out["path_length_m"] = assigned.get("path_length_m")
    out["plan_ms"] = assigned.get("plan_ms")
    return out


def localization_errors(
    states: dict[str, list[tuple[float, list[float], str]]],
    truth: dict[str, list[tuple[float, list[float]]]],
) -> dict[str, float]:
    """Per robot, the largest distance between the base position it reported (its estimate)
    and the simulator's ground truth at the same sim time (interpolated between truth samples,
    so that a report between two of them is not charged with the motion in between)."""
    out: dict[str, float] = {}
    for rid, samples in states.items():
        tr = truth.get(rid)
        if not tr or len(tr) < 2 or not samples:
            continue
        tt = np.array([t for t, _ in tr])
        xy = np.array([p[:2] for _, p in tr])
        worst = 0.0
        for t, q, _mode in samples:
            if not (tt[0] <= t <= tt[-1]):
                continue
            x, y = np.interp(t, tt, xy[:, 0]), np.interp(t, tt, xy[:, 1])
            worst = max(worst, math.hypot(q[0] - x, q[1] - y))
        out[rid] = worst
    return out


def _fleet_models() -> dict[str, RobotModel]:
    """The demo fleet's arm robots' models (the packaged fleet file's models and mounts)."""
    models = {
        rid: load_robot(r.model, mount=r.mount)
        for rid, r in load_fleet(DEFAULT_FLEET_FILE).robots.items()
    }
    return {rid: m for rid, m in models.items() if m.has_arm}


def _interp_rows(t: Array, ts: Array, rows: Array) -> Array:
    """Each column of ``rows`` (sampled at ``ts``) interpolated at ``t``."""
    return np.column_stack([np.interp(t, ts, rows[:, i]) for i in range(rows.shape[1])])


def true_grasp_stretch(
    states: dict[str, list[tuple[float, list[float], str]]],
    truth: dict[str, list[tuple[float, list[float]]]],
    t0: float,
    t1: float,
    models: dict[str, RobotModel] | None = None,
) -> float | None:
    """The largest change over [t0, t1] of the true distance between the carriers' tool frames
    [m]: each arm robot's tool from the simulator's pose of its base and the arm joints it
    reports (its filtered encoders). What the box feels; the coordinator's own measure
    (``inter_grasp_m``) adds both robots' localization errors to it. None without two arm
    robots that have truth over the window."""
    models = _fleet_models() if models is None else models
    tools: dict[str, tuple[Array, Array]] = {}
    for rid, model in models.items():
        tr, reps = truth.get(rid), [s for s in states.get(rid, []) if t0 <= s[0] <= t1]
        if not tr or len(tr) < 2 or not reps or len(reps[0][1]) != model.nq:
            continue
        tt = np.array([t for t, _ in tr])
        base = np.array([p[:3] for _, p in tr], dtype=float)
        base[:, 2] = np.unwrap(base[:, 2])
        ts = np.array([t for t, _, _ in reps])
        qs = np.array([q for _, q, _ in reps], dtype=float)
        qs[:, :3] = _interp_rows(ts, tt, base)
        tools[rid] = (ts, np.array([model.fk(q)[:3, 3] for q in qs]))
    if len(tools) < 2:
        return None
    ids = sorted(tools)
    ref_t = tools[ids[0]][0]
    worst = 0.0
    for a, b in itertools.combinations(ids, 2):
        d = np.linalg.norm(_interp_rows(ref_t, *tools[a]) - _interp_rows(ref_t, *tools[b]), axis=1)
        worst = max(worst, float(np.max(np.abs(d - d[0]))))
    return worst


# A carry lifts the box (the coordinator lifts it 0.10 m): a task that ends "done" with the box
# never this far off the floor pushed or dragged it there, which is no success.
MIN_LIFT_M = 0.05


def write_report(run_dir: Path, scenario: Any, rec: Any, result: dict[str, Any]) -> dict[str, Any]:
    metrics = compute_metrics(scenario, rec, result)
    lift = metrics.get("box_max_lift_m")
    if result.get("success") and (lift is None or lift < MIN_LIFT_M):
        metrics["success"] = False
        seen = "never observed" if lift is None else f"at most {lift * 100:.1f} cm above its start"
        metrics["failure_reason"] = (
            f"the task finished but the box was never lifted ({seen}, the simulator's ground truth; "
            f"a carry lifts it at least {MIN_LIFT_M * 100:.0f} cm): it was pushed or dragged"
        )
    err = metrics.get("box_final_error_m")
    tol = PhaseConfig().goal_tolerance_m
    if result.get("success") and metrics.get("success", True) and err is not None and err > tol:
        # The coordinator judges the place by what its robots sense (the end effectors holding
        # the box, perception): a box that slid down through the pads and was dragged along the
        # floor to near the goal fooled it. The ground truth has the last word.
        metrics["success"] = False
        metrics["failure_reason"] = (
            f"the task finished but the box is {err:.3f} m from its goal (the simulator's ground truth; "
            f"the place tolerance is {tol:.2f} m)"
        )
    contacts = metrics.get("static_contacts") or []
    if result.get("success") and metrics.get("success", True) and contacts:
        first = min(contacts, key=lambda c: c["first_t"])
        metrics["success"] = False
        metrics["failure_reason"] = (
            f"the task finished but {first['who']} touched {first['obstacle']} at "
            f"{first['first_t']:.1f} s ({first['ticks']} control ticks, "
            f"{first['max_depth_m'] * 1000:.0f} mm deep; the simulator's contacts): a collision "
            "with a static obstacle"
        )
    full = {**result, **metrics}
    (run_dir / "metrics.json").write_text(json.dumps(full, indent=2, sort_keys=True))
    (run_dir / "events.json").write_text(json.dumps(rec.events, indent=1))
    (run_dir / "progress.json").write_text(json.dumps(rec.progress))
    # The run's complete record (states, plans, detections, the truth with its contact forces)
    # is run.mcap, written by the demo's `comanip record`.
    try:
        render_key_frames(run_dir, rec)
    except Exception as exc:  # frames are a nicety too: no renderer never fails the run
        (run_dir / "frames_error.txt").write_text(f"{type(exc).__name__}: {exc}\n")
    try:
        _plots(run_dir, scenario, rec)
    except Exception as exc:  # plots are a nicety: a plotting problem never fails the run
        (run_dir / "plots_error.txt").write_text(f"{type(exc).__name__}: {exc}\n")
    return metrics


KEY_PHASES = ("approach", "grasp", "carry", "place", "retreat")


def _at(
    samples: list[tuple[float, list[float], str]] | list[tuple[float, list[float]]], t: float
) -> list[float] | None:
    """The last sample at or before ``t`` (else the first), by its time."""
    if not samples:
        return None
    best = samples[0]
    for s in samples:
        if s[0] > t:
            break
        best = s
    return list(best[1])


def render_key_frames(run_dir: Path, rec: Any, width: int = 480, height: int = 360) -> list[Path]:
    """Key frames of the run, replayed after it in the simulator's model of ``world.yaml`` from
    the recording (each robot's configuration and the box's true pose at the start of each key
    phase and at the end), rendered offscreen: ``frame_NN_<phase>.png``. Rendering in the live
    simulator held its loop for a tenth of a second and more (the first frame, with its GL
    context, longer) right at the phase changes, where the agents' watchdogs then fired."""
    from PIL import Image

    from comanip.scenario import OBJECT_ID
    from sim.world import SimWorld
    from sim.world_config import load_world

    marks: list[tuple[str, float]] = []
    for e in rec.events:
        if (
            e.get("kind") == "phase"
            and e.get("phase") in KEY_PHASES
            and all(e["phase"] != m for m, _ in marks)
        ):
            marks.append((str(e["phase"]), float(e["t"])))
    ends = [s[-1][0] for s in rec.states.values() if s] + ([rec.box[-1][0]] if rec.box else [])
    if ends:
        marks.append(("end", max(ends)))
    if not marks:
        return []
    world = SimWorld(load_world(run_dir / "world.yaml"))
    out: list[Path] = []
    try:
        for i, (name, t) in enumerate(marks):
            for rid, samples in rec.states.items():
                q = _at(samples, t)
                if q is not None and rid in world.robot_ids:
                    world.set_configuration(rid, np.asarray(q))
            pose = _at(rec.box, t)
            if pose is not None and OBJECT_ID in world.box_names:
                world.set_box_pose(OBJECT_ID, np.asarray(pose))
            path = run_dir / f"frame_{i:02d}_{name}.png"
            Image.fromarray(world.render(width, height)).save(path)
            out.append(path)
    finally:
        world.close_renderer()
    return out


def _plots(run_dir: Path, scenario: Any, rec: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    for rid, samples in sorted(rec.states.items()):
        q = np.array([s[1][:3] for s in samples])
        if len(q):
            ax.plot(q[:, 0], q[:, 1], label=f"{rid} base")
            ax.plot(*_rect(*q[0])[:, :2].T, ".", ms=1, color="grey")
    if rec.box:
        b = np.array([p for _, p in rec.box])
        ax.plot(b[:, 0], b[:, 1], "k--", lw=2, label="box")
    grasp_pts = [e for e in rec.events if e["kind"] == "assigned"]
    for e in grasp_pts:
        for k in [k for k in e if k.endswith("_grasp_x")]:
            rid = k[: -len("_grasp_x")]
            ax.plot(e[k], e.get(f"{rid}_grasp_y", 0.0), "r*", ms=12)
    ax.plot(scenario.goal[0], scenario.goal[1], "gx", ms=14, label="goal")
    ax.set_xlim(-3, 3)
    ax.set_ylim(-3, 3)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("top-down: base paths, box path, grasp points")
    fig.savefig(run_dir / "topdown.png", dpi=110)
    plt.close(fig)

    prog = rec.progress
    if prog:
        t = np.array([p["t"] for p in prog])
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for key in sorted({k for p in prog for k in p if k.startswith("ee_error_m_")}):
            ax.plot(t, [p.get(key, np.nan) for p in prog], label=key[len("ee_error_m_") :])
        ax.set_xlabel("sim time [s]")
        ax.set_ylabel("EE tracking error [m]")
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
        else:
            ax.set_title("no end-effector goal was tracked")
        fig.tight_layout()
        fig.savefig(run_dir / "ee_tracking_error.png", dpi=110)
        plt.close(fig)
        carry = [p for p in prog if "inter_grasp_m" in p]
        if carry:
            fig, ax = plt.subplots(figsize=(7, 3.5))
            ax.plot([p["t"] for p in carry], [p["inter_grasp_m"] for p in carry])
            ax.set_xlabel("sim time [s]")
            ax.set_ylabel("inter-grasp distance [m]")
            ax.grid(True, alpha=0.3)
            fig.tight_layout()
            fig.savefig(run_dir / "inter_grasp_distance.png", dpi=110)
            plt.close(fig)
    frames = sorted(run_dir.glob("frame_*.png"))
    if len(frames) >= 2:
        from PIL import Image

        imgs = [Image.open(f).convert("P") for f in frames]
        imgs[0].save(
            run_dir / "keyframes.gif", save_all=True, append_images=imgs[1:], duration=900, loop=0
        )
