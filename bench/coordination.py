"""Coordination: exact makespan assignment against brute force and a greedy peer, same run.

    comanip bench coordination --json

Keys (one JSON object):
  * ``assignment_optimal``: the exact assignment matches brute force (makespan and total) on every
    random small instance (``assignment_instances`` of them, single and multi-box);
  * ``assignment_ms_small`` / ``brute_force_ms_small``: median time per small instance [ms], and
    ``brute_force_over_assignment_time``, their ratio;
  * ``assignment_ms_3_boxes_8_robots`` against ``brute_force_ms_3_boxes_8_robots``;
  * ``assignment_ms_8_boxes_2_candidates_16_robots``: the branch and bound over the candidate
    choice, against solving all 256 combinations (``enumeration_ms_...``);
  * ``assignment_ms_32_robots``: median time [ms] for 16 boxes (2 grasps each) and 32 robots
    (target <= 100), ``greedy_ms_32_robots`` for the greedy peer (each step takes the smallest
    remaining ETA), and ``greedy_over_optimal_makespan`` (>= 1: how much later greedy finishes);
    ``optimality_gap_32_robots``: the largest relative excess of its makespan over an exact
    bottleneck solver written apart (0 = optimal on every repeat), ``lower_bound_gap_32_robots``
    over a simple lower bound;
  * live (:func:`live_section`): ``arrival_spread_s`` by the simulator's ground truth and
    ``resync_ms_p50`` at the network (targets 0.5 s and 50 ms), beside the coordinator's own
    ``arrival_spread_coordinator_s`` and ``resync_compute_ms_p50``, with the conditions.

More keys come from more sections: append a callable ``(args) -> dict`` to :data:`SECTIONS`
(the live ``resync_ms_p50`` and ``arrival_spread_s`` need the running system: see
:func:`live_section`).
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from coordinator.assignment import (
    Assignment,
    GraspTask,
    InfeasibleAssignmentError,
    assign_brute_force,
    assign_makespan,
    min_makespan_assignment,
)
from coordinator.supervisor import SCHEDULE

ASSIGNMENT_TARGET_MS = 100.0
ARRIVAL_SPREAD_TARGET_S = 0.5
RESYNC_TARGET_MS = 50.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--instances", type=int, default=200, help="small random instances (default 200)"
    )
    parser.add_argument(
        "--repeats", type=int, default=20, help="timed repeats at scale (default 20)"
    )
    parser.add_argument("--boxes", type=int, default=16, help="boxes at scale (default 16)")
    parser.add_argument("--robots", type=int, default=32, help="robots at scale (default 32)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    # 0.15: at half speed the slowed robot still makes the schedule (its margin absorbs it), no
    # re-time happens and resync_ms_p50 has nothing to measure.
    parser.add_argument(
        "--slow-scale",
        type=float,
        default=0.15,
        help="the slowed robot's base speed scale in the live scenario (default 0.15)",
    )
    parser.add_argument(
        "--no-live",
        dest="live",
        action="store_false",
        help="skip the live slowed-robot scenario (resync_ms_p50, arrival_spread_s)",
    )


# --- instances -----------------------------------------------------------------------------


def small_instance(rng: np.random.Generator, i: int) -> tuple[list[str], list[GraspTask]]:
    """1-3 boxes, 1-2 candidates of 2-3 grasps, 2-6 robots, 20 % infeasible bids, integer ETAs
    (ties) on every other instance."""
    n_tasks = 1 if i % 3 == 0 else int(rng.integers(2, 4))
    n_robots = int(rng.integers(2, 7))
    tasks = []
    for t in range(n_tasks):
        cands = []
        for _c in range(int(rng.integers(1, 3))):
            k = 2 if n_tasks > 1 or i % 5 else int(rng.integers(2, 4))
            if i % 2:
                E = rng.integers(1, 6, size=(n_robots, k)).astype(float)
            else:
                E = rng.uniform(1.0, 30.0, size=(n_robots, k))
            E[rng.random(E.shape) < 0.2] = np.inf
            cands.append(E)
        tasks.append(GraspTask(f"box{t}", tuple(cands)))
    return [f"d{r}" for r in range(n_robots)], tasks


def fleet_instance(
    rng: np.random.Generator, n_boxes: int, n_robots: int
) -> tuple[list[str], list[GraspTask]]:
    """Robots and boxes scattered over 30 x 30 m; ETA = distance to the grasp / 0.8 m/s + a
    turn-and-reach cost; 5 % of bids infeasible."""
    robots = rng.uniform(0, 30, size=(n_robots, 2))
    tasks = []
    for b in range(n_boxes):
        centre = rng.uniform(0, 30, size=2)
        yaw = rng.uniform(-np.pi, np.pi)
        axis = np.array([np.cos(yaw), np.sin(yaw)]) * 0.5
        grasps = np.stack([centre + axis, centre - axis])  # (2, 2)
        d = np.linalg.norm(robots[:, None, :] - grasps[None, :, :], axis=2)
        E = d / 0.8 + rng.uniform(2.0, 6.0, size=d.shape)
        E[rng.random(E.shape) < 0.05] = np.inf
        tasks.append(GraspTask(f"box{b}", (E,)))
    return [f"r{i}" for i in range(n_robots)], tasks


def greedy_assignment(robot_ids: Sequence[str], tasks: Sequence[GraspTask]) -> tuple[float, float]:
    """The peer: repeatedly take the smallest remaining ETA over free robots and open grasps (first
    candidate of each task). Returns (makespan, total); inf when it gets stuck."""
    E = np.hstack([t.candidate_eta_s[0] for t in tasks]).astype(float)  # robots x slots
    E = np.where(np.isfinite(E) & (E >= 0), E, np.inf)
    picked: list[float] = []
    for _ in range(E.shape[1]):
        r, s = np.unravel_index(int(np.argmin(E)), E.shape)
        if not np.isfinite(E[r, s]):
            return np.inf, np.inf
        picked.append(float(E[r, s]))
        E[r, :] = np.inf
        E[:, s] = np.inf
    return max(picked), float(sum(picked))


# --- an independent exact check at scale ---------------------------------------------------


def _kuhn_matches_all(allowed: np.ndarray) -> bool:
    """Whether every slot (row) of the boolean (S, R) matrix gets a robot (column) of its own:
    Kuhn's augmenting paths, written apart from :mod:`coordinator.assignment`."""
    S, R = allowed.shape
    owner = [-1] * R  # robot -> slot
    adj = [np.flatnonzero(allowed[s]).tolist() for s in range(S)]

    def augment(s: int, seen: list[bool]) -> bool:
        for r in adj[s]:
            if not seen[r]:
                seen[r] = True
                if owner[r] < 0 or augment(owner[r], seen):
                    owner[r] = s
                    return True
        return False

    return all(augment(s, [False] * R) for s in range(S))


def exact_bottleneck_s(robot_ids: Sequence[str], tasks: Sequence[GraspTask]) -> float:
    """The least makespan [s] over injective robot -> slot maps (each task's first candidate):
    the smallest ETA threshold under which every slot can get a robot of its own (a search
    over the sorted ETAs, each tried by :func:`_kuhn_matches_all`). inf when none exists."""
    del robot_ids
    E = np.hstack([t.candidate_eta_s[0] for t in tasks]).astype(float).T  # slots x robots
    ok = np.isfinite(E) & (E >= 0)
    values = np.unique(E[ok])
    if values.size == 0 or not _kuhn_matches_all(ok):
        return float(np.inf)
    lo, hi = 0, values.size - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if _kuhn_matches_all(ok & (values[mid] >= E)):
            hi = mid
        else:
            lo = mid + 1
    return float(values[lo])


def makespan_lower_bound_s(tasks: Sequence[GraspTask]) -> float:
    """A bound no assignment beats [s]: every slot needs its nearest robot at the least, and the
    S slots need S distinct robots, so the S-th smallest of the robots' best ETAs."""
    E = np.hstack([t.candidate_eta_s[0] for t in tasks]).astype(float).T  # slots x robots
    E = np.where(np.isfinite(E) & (E >= 0), E, np.inf)
    per_slot = float(np.max(np.min(E, axis=1)))
    per_robot = np.sort(np.min(E, axis=0))
    return max(per_slot, float(per_robot[E.shape[0] - 1]))


def _timed(fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    """``fn(*args)`` and its wall time [ms]."""
    t0 = time.perf_counter()
    out = fn(*args)
    return out, (time.perf_counter() - t0) * 1000.0


def _solve(
    fn: Callable[[Sequence[str], Sequence[GraspTask]], Assignment],
    robots: Sequence[str],
    tasks: Sequence[GraspTask],
) -> Assignment | None:
    try:
        return fn(robots, tasks)
    except InfeasibleAssignmentError:
        return None


# --- sections ------------------------------------------------------------------------------


def optimality_section(args: argparse.Namespace) -> dict[str, Any]:
    rng = np.random.default_rng(args.seed)
    optimal = True
    exact_ms, brute_ms = [], []
    mismatches = 0
    for i in range(args.instances):
        robots, tasks = small_instance(rng, i)
        exact, t_exact = _timed(_solve, assign_makespan, robots, tasks)
        brute, t_brute = _timed(_solve, assign_brute_force, robots, tasks)
        exact_ms.append(t_exact)
        brute_ms.append(t_brute)
        same = (exact is None) == (brute is None)
        if same and exact is not None and brute is not None:
            same = (
                abs(exact.makespan_s - brute.makespan_s) <= 1e-9
                and abs(exact.total_s - brute.total_s) <= 1e-9
            )
        if not same:
            optimal = False
            mismatches += 1
    a, b = statistics.median(exact_ms), statistics.median(brute_ms)
    return {
        "assignment_optimal": optimal,
        "assignment_instances": args.instances,
        "assignment_mismatches": mismatches,
        "assignment_ms_small": round(a, 4),
        "brute_force_ms_small": round(b, 4),
        "brute_force_over_assignment_time": round(b / a, 3) if a > 0 else None,
    }


def scale_section(args: argparse.Namespace) -> dict[str, Any]:
    rng = np.random.default_rng(args.seed + 1)
    exact_ms, greedy_ms, ratios, gaps, bound_gaps = [], [], [], [], []
    for _ in range(args.repeats):
        robots, tasks = fleet_instance(rng, args.boxes, args.robots)
        exact, t_exact = _timed(_solve, assign_makespan, robots, tasks)
        greedy, t_greedy = _timed(greedy_assignment, robots, tasks)
        exact_ms.append(t_exact)
        greedy_ms.append(t_greedy)
        if exact is not None and np.isfinite(greedy[0]):
            ratios.append(greedy[0] / exact.makespan_s)
        if exact is not None:
            best = exact_bottleneck_s(robots, tasks)
            gaps.append(exact.makespan_s / best - 1.0)
            bound_gaps.append(exact.makespan_s / makespan_lower_bound_s(tasks) - 1.0)
    key = f"{args.boxes}_boxes_{args.robots}_robots"
    med = statistics.median(exact_ms)
    out: dict[str, Any] = {
        f"assignment_ms_{args.robots}_robots": round(med, 3),
        f"greedy_ms_{args.robots}_robots": round(statistics.median(greedy_ms), 3),
        "greedy_over_optimal_makespan": round(statistics.median(ratios), 4) if ratios else None,
        # Against an exact solver written apart (threshold search over augmenting-path
        # matchings): the largest relative excess of assign_makespan's makespan, 0 = optimal on
        # every repeat; and the excess over a simple lower bound (how tight that bound is).
        f"optimality_gap_{args.robots}_robots": round(max(gaps), 6) if gaps else None,
        f"lower_bound_gap_{args.robots}_robots": round(max(bound_gaps), 4) if bound_gaps else None,
        f"optimality_checked_{args.robots}_robots": len(gaps),
        "assignment_scale": key,
        "assignment_target_ms": ASSIGNMENT_TARGET_MS,
    }
    if args.robots == 32:
        out["assignment_meets_target"] = med <= ASSIGNMENT_TARGET_MS
    return out


def medium_section(args: argparse.Namespace) -> dict[str, Any]:
    """3 boxes (6 grasps) and 8 robots: 20160 injective maps, where brute force starts to hurt."""
    rng = np.random.default_rng(args.seed + 2)
    exact_ms, brute_ms, optimal = [], [], True
    for _ in range(3):
        robots, tasks = fleet_instance(rng, 3, 8)
        exact, t_exact = _timed(_solve, assign_makespan, robots, tasks)
        brute, t_brute = _timed(_solve, assign_brute_force, robots, tasks)
        exact_ms.append(t_exact)
        brute_ms.append(t_brute)
        if (exact is None) != (brute is None) or (
            exact is not None
            and brute is not None
            and abs(exact.makespan_s - brute.makespan_s) > 1e-9
        ):
            optimal = False
    a, b = statistics.median(exact_ms), statistics.median(brute_ms)
    return {
        "assignment_ms_3_boxes_8_robots": round(a, 3),
        "brute_force_ms_3_boxes_8_robots": round(b, 3),
        "brute_force_over_assignment_time_3_boxes_8_robots": round(b / a, 1) if a > 0 else None,
        "assignment_optimal": optimal,
    }


def candidate_search_section(args: argparse.Namespace) -> dict[str, Any]:
    """8 boxes with 2 candidate grasp pairs each (256 combinations) and 16 robots: the branch and
    bound over candidates, against solving every combination."""
    rng = np.random.default_rng(args.seed + 3)
    exact_ms, enum_ms, optimal = [], [], True
    for _ in range(3):
        robots, tasks = fleet_instance(rng, 8, 16)
        two = [
            GraspTask(
                t.task_id, (E := t.candidate_eta_s[0], E[:, ::-1] + rng.uniform(-1.5, 1.5, E.shape))
            )
            for t in tasks
        ]
        exact, t_exact = _timed(_solve, assign_makespan, robots, two)
        best, t_enum = _timed(_enumerate_candidates, two)
        exact_ms.append(t_exact)
        enum_ms.append(t_enum)
        if (exact is None) != (best is None):
            optimal = False
        elif exact is not None and best is not None:
            optimal = optimal and abs(exact.makespan_s - best[0]) <= 1e-9
            optimal = optimal and abs(exact.total_s - best[1]) <= 1e-6
    a, b = statistics.median(exact_ms), statistics.median(enum_ms)
    return {
        "assignment_ms_8_boxes_2_candidates_16_robots": round(a, 2),
        "enumeration_ms_8_boxes_2_candidates_16_robots": round(b, 2),
        "enumeration_over_assignment_time_8_boxes": round(b / a, 2) if a > 0 else None,
        "assignment_optimal": optimal,
    }


def _enumerate_candidates(tasks: Sequence[GraspTask]) -> tuple[float, float] | None:
    """The peer for the candidate choice: solve every combination of one candidate per task."""
    best: tuple[float, float] | None = None
    for combo in itertools.product(*(range(len(t.candidate_eta_s)) for t in tasks)):
        E = np.hstack([t.candidate_eta_s[c] for t, c in zip(tasks, combo, strict=True)]).T
        solved = min_makespan_assignment(np.where(np.isfinite(E), E, np.inf))
        if solved is not None and (best is None or (solved[1], solved[2]) < best):
            best = (solved[1], solved[2])
    return best


#: Each section adds keys to the result; the live sections are added by the coordinator node.
SECTIONS: list[Callable[[argparse.Namespace], dict[str, Any]]] = [
    optimality_section,
    medium_section,
    candidate_search_section,
    scale_section,
]


#: A tool has arrived at its pre-grasp once it is this close to it by the simulator's truth [m].
ARRIVAL_TOLERANCE_M = 0.015
#: How long to keep watching the truth after the coordinator's "arrived" event for a robot that
#: has not yet arrived by it [s].
ARRIVAL_GRACE_S = 15.0


def _interp_base(truth: Sequence[tuple[float, np.ndarray]], t: float) -> np.ndarray:
    """The true base pose (x, y, yaw) at sim time ``t``, between the Truth samples around it."""
    ts = np.array([s for s, _ in truth])
    poses = np.array([p for _, p in truth])
    yaw = np.unwrap(poses[:, 2])
    return np.array(
        [np.interp(t, ts, poses[:, 0]), np.interp(t, ts, poses[:, 1]), np.interp(t, ts, yaw)]
    )


def true_arrivals(
    models: dict[str, Any],
    targets: dict[str, np.ndarray],
    truth: dict[str, list[tuple[float, np.ndarray]]],
    joints: dict[str, list[tuple[float, np.ndarray]]],
    tol_m: float = ARRIVAL_TOLERANCE_M,
) -> dict[str, float]:
    """Per robot, the first sim time [s] at which its tool (the model's FK of the true base pose,
    interpolated from the simulator's Truth, with the arm joints of its JointState) comes within
    ``tol_m`` of its pre-grasp position ``targets[rid]`` (3,). Robots that never do are left out."""
    out: dict[str, float] = {}
    for rid, target in targets.items():
        tr = truth.get(rid, [])
        if len(tr) < 2:
            continue
        for t, q in joints.get(rid, []):
            if t < tr[0][0] or t > tr[-1][0]:
                continue
            qt = np.asarray(q, dtype=float).copy()
            qt[:3] = _interp_base(tr, t)
            p = models[rid].fk(qt)[:3, 3]
            if float(np.linalg.norm(p - target)) <= tol_m:
                out[rid] = t
                break
    return out


def network_resync_ms(
    replans: Sequence[tuple[float, dict[str, Any]]],
    plans: Sequence[tuple[float, str, Any]],
    goals: Sequence[tuple[float, str, Any]],
    robots: Sequence[str],
    slip_threshold_s: float,
) -> tuple[list[float], list[float]]:
    """For each re-time that a Plan caused (``replans``: receive time and event data with
    ``arrive_at`` and ``shift_s``), the times [ms] to the partners' re-timed goals arriving
    (``goals``: receive time, robot, Goal; re-timed: its ``arrive_at`` is the event's; the last
    partner's counts) from

    * the first Plan of one of the task's ``robots`` (``plans``: receive time, robot, Plan)
      since the previous re-time that predicts it later than the old arrival by more than
      ``slip_threshold_s`` (the first that says it slips, whether or not the coordinator's
      intake of plans took it); that robot is the slipping one, the others its partners;
    * that robot's last Plan before the first re-timed goal (at or after the one that caused
      it: a bound from below).

    All times at one observer."""
    first_slip, last_plan = [], []
    since = -np.inf
    for _t_ev, data in replans:
        arrive, shift = data.get("arrive_at"), data.get("shift_s")
        if arrive is None or shift is None:
            continue
        matched = [(t, r) for t, r, g in goals if abs(float(g.arrive_at) - float(arrive)) < 1e-9]
        if not matched:
            continue
        first = min(t for t, _ in matched)
        old = float(arrive) - float(shift)
        slipping = [
            (tp, r)
            for tp, r, m in plans
            if since < tp <= first
            and r in robots
            and not m.goal_reached
            and m.stamp + m.eta_s - old > slip_threshold_s
        ]
        since = max(t for t, _ in matched)
        if not slipping:
            continue
        t_slip, slow = slipping[0]
        partners = [r for r in robots if r != slow]
        if not partners or not {r for _, r in matched} >= set(partners):
            continue
        last_partner = max(min(t for t, r in matched if r == p) for p in partners)
        first_slip.append((last_partner - t_slip) * 1e3)
        before = [tp for tp, r, _ in plans if r == slow and tp <= first]
        if before:
            last_plan.append((last_partner - before[-1]) * 1e3)
    return first_slip, last_plan


def live_section(args: argparse.Namespace) -> dict[str, Any]:
    """The slowed-robot scenario on the live system (simulator at real time, four agents and the
    coordinator as processes on a loopback router): d1's base runs at ``--slow-scale`` of its
    speed, the coordinator re-times the approach from d1's Plans, and d1 and d2 should still
    reach their pre-grasps together.

    Measured at the network and from the simulator's ground truth, by an observer in the router
    process that records d1's Plans, the task's events, the simulator's Truth (10 Hz) and joint
    states (100 Hz) of d1 and d2, and the goals (a queryable on every robot's goal key: a Zenoh
    query reaches every matching queryable; this one never replies, the agents' do):

    * ``arrival_spread_s``: the gap [s, sim time] between the two tools first coming within
      ``arrival_tolerance_m`` of the pre-grasp the coordinator last sent each (its pre_grasp
      goal), by the model's FK of the true base pose and the arm joints; ``arrival_spread_coordinator_s``
      is the coordinator's own figure (its "arrived" event: a robot it has not noted is given
      the event's time, so 0.0 can be an artefact);
    * ``resync_ms_p50``: from the first Plan of a task robot (the slowed d1, or a partner
      whose path changed) that predicts it late past the slip threshold (``resync_slip_threshold_s``, the coordinator's) reaching the observer, to the
      partners' re-timed goals (those with the re-time's ``arrive_at``) reaching it, the
      median over re-times: the coordinator's 10 Hz intake of plans included;
      ``resync_last_plan_ms_p50`` from that robot's last Plan before the first re-timed goal (a
      bound from below; ``plan_period_ms_p50`` is how often d1 publishes); ``resync_compute_ms_p50``
      is the coordinator timing itself, from receiving that Plan to sending the goals."""
    if not args.live:
        return {}
    import tempfile
    import threading
    from pathlib import Path

    from comanip.scenario import Scenario, world_for
    from common.messages import (
        Goal,
        JointState,
        Plan,
        TaskEvent,
        TaskOp,
        TaskReply,
        TaskRequest,
        TaskSpec,
        Truth,
        decode,
    )
    from common.robot import load_robot
    from lab.loopback import Fleet

    scenario = Scenario()
    robots = ("d1", "d2", "d3", "d4")
    world = world_for(scenario)
    tmp = Path(tempfile.mkdtemp(prefix="comanip-bench-coord-"))
    wf = tmp / "world.yaml"
    wf.write_text(world.to_yaml())
    conditions = {
        "live_slowed_robot": "d1",
        "live_slow_scale": args.slow_scale,
        "live_sim_rate": 1.0,
        "arrival_tolerance_m": ARRIVAL_TOLERANCE_M,
    }
    observe = ("robot/*/plan", "task/*/events", "sim/truth", "sim/robot/*/joint_state")
    goals: list[tuple[float, str, Goal]] = []
    goals_lock = threading.Lock()
    with Fleet(tmp, fleet="benchcoord", observe=observe) as f:
        f.max_samples = 10**7  # the whole run: the first arrival can be minutes before the last

        def on_goal(query: Any) -> None:  # records, never replies
            t = time.monotonic()
            try:
                g = decode(Goal, query.payload.to_bytes())
            except Exception:
                return
            with goals_lock:
                goals.append((t, f.keys.robot_id_of(str(query.key_expr)), g))

        goal_obs = f.session.declare_queryable(f.keys.all_robots("goal"), on_goal)
        f.start_sim(wf)
        for rid in robots:
            f.start_agent(
                rid, *(["--base-speed-scale", str(args.slow_scale)] if rid == "d1" else [])
            )
        f.start("coordinator", "coordinator", "--db", str(tmp / "tasks.db"))
        f.wait_alive(
            {f.keys.robot_alive(r) for r in robots} | {f.keys.coordinator_alive, f.keys.sim_alive},
            120,
        )
        deadline = time.monotonic() + 60
        while True:
            reply = f.query(f.keys.coordinator_tasks, TaskRequest(op=TaskOp.FLEET), TaskReply)
            if isinstance(reply, TaskReply) and sum(
                1 for e in reply.fleet if e.alive and e.variant
            ) == len(robots):
                break
            if time.monotonic() > deadline:
                return {
                    **conditions,
                    "arrival_spread_s": None,
                    "resync_ms_p50": None,
                    "live_error": "fleet not seen",
                }
            time.sleep(0.2)
        spec = TaskSpec(object_id="box1", goal=np.array(scenario.goal))
        reply = f.query(
            f.keys.coordinator_tasks, TaskRequest(op=TaskOp.SUBMIT, task=spec), TaskReply
        )
        assert isinstance(reply, TaskReply) and reply.ok, reply
        tid = reply.tasks[0].task_id
        key = f.keys.task_events(tid)
        try:
            _, ev = f.wait_for(
                key, lambda m: isinstance(m, TaskEvent) and m.kind in ("failed", "arrived"), 200
            )
        except AssertionError as exc:
            return {
                **conditions,
                "arrival_spread_s": None,
                "resync_ms_p50": None,
                "live_error": str(exc)[:200],
            }

        def pre_grasps() -> dict[str, np.ndarray]:
            with goals_lock:
                return {
                    r: np.asarray(g.ee_pose[:3], dtype=float)
                    for _, r, g in goals
                    if "-pre_grasp-" in g.goal_id and g.ee_pose.size == 7
                }

        def recorded() -> tuple[dict[str, Any], dict[str, Any]]:
            with f.cond:
                tr = [m for _, m in f.samples[f.keys.sim_truth] if isinstance(m, Truth)]
                js = {
                    r: [
                        (m.stamp, m.q)
                        for _, m in f.samples[f.keys.sim_joint_state(r)]
                        if isinstance(m, JointState)
                    ]
                    for r in ("d1", "d2")
                }
            truth = {
                r: [(m.stamp, np.asarray(m.robots[r], dtype=float)) for m in tr if r in m.robots]
                for r in ("d1", "d2")
            }
            return truth, js

        models = {
            r.id: load_robot("dingo_gen3lite", mount=r.mount)
            for r in world.robots
            if r.id in ("d1", "d2")
        }
        arrivals: dict[str, float] = {}
        watch_until = time.monotonic() + (
            ARRIVAL_GRACE_S if isinstance(ev, TaskEvent) and ev.kind == "arrived" else 0.0
        )
        while True:
            targets = pre_grasps()
            truth, js = recorded()
            arrivals = true_arrivals(models, targets, truth, js)
            if (targets and set(arrivals) >= set(targets)) or time.monotonic() >= watch_until:
                break
            time.sleep(1.0)
        goal_obs.undeclare()
        with f.cond:
            evs = list(f.samples[key])
            plans = [
                (t, r, m)
                for r in ("d1", "d2")
                for t, m in f.samples[f.keys.robot_plan(r)]
                if isinstance(m, Plan)
            ]
            plans.sort(key=lambda p: p[0])
            d1_plans = [t for t, r, _ in plans if r == "d1"]
        with goals_lock:
            seen_goals = list(goals)
    replans = [
        (t, m.data)
        for t, m in evs
        if isinstance(m, TaskEvent) and m.kind == "replan" and "resync_ms" in m.data
    ]
    slip_s = SCHEDULE.slip_threshold_s  # the coordinator's own threshold
    task_robots = sorted({r for _, r, g in seen_goals if g.goal_id.startswith(tid)})
    resync, resync_last = network_resync_ms(replans, plans, seen_goals, task_robots, slip_s)
    targets = pre_grasps()
    spread = (
        max(arrivals.values()) - min(arrivals.values())
        if len(arrivals) >= 2 and set(arrivals) >= set(targets)
        else None
    )
    coord = ev.data.get("arrival_spread_s") if isinstance(ev, TaskEvent) else None
    periods = np.diff(d1_plans) * 1e3 if len(d1_plans) > 1 else np.zeros(0)
    return {
        **conditions,
        "arrival_spread_s": round(float(spread), 3) if spread is not None else None,
        "arrival_robots": sorted(targets),
        "arrival_missing": sorted(set(targets) - set(arrivals)),
        # Sim times [s]: each robot's true arrival, and the arrival the schedule set.
        **{f"arrival_{r}_s": round(t, 3) for r, t in sorted(arrivals.items())},
        "arrival_scheduled_s": round(float(ev.data["arrive_at"]), 3)
        if isinstance(ev, TaskEvent) and "arrive_at" in ev.data
        else None,
        "arrival_spread_coordinator_s": round(float(coord), 3) if coord is not None else None,
        "resync_ms_p50": round(statistics.median(resync), 3) if resync else None,
        "resync_last_plan_ms_p50": round(statistics.median(resync_last), 3)
        if resync_last
        else None,
        "resync_slip_threshold_s": slip_s,
        "resync_robots": task_robots,
        "resync_measured": len(resync),
        "resync_compute_ms_p50": round(
            statistics.median(float(d["resync_ms"]) for _, d in replans), 3
        )
        if replans
        else None,
        "plan_period_ms_p50": round(float(np.median(periods)), 2) if periods.size else None,
        "replans": len(replans),
        "live_outcome": ev.kind if isinstance(ev, TaskEvent) else None,
        "arrival_target_s": ARRIVAL_SPREAD_TARGET_S,
        "resync_target_ms": RESYNC_TARGET_MS,
    }


SECTIONS.append(live_section)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Every section's keys in one dict. ``assignment_optimal`` is true only if every section
    that checks against brute force agreed."""
    result: dict[str, Any] = {}
    for section in SECTIONS:
        part = section(args)
        if "assignment_optimal" in part and "assignment_optimal" in result:
            part["assignment_optimal"] = bool(
                part["assignment_optimal"] and result["assignment_optimal"]
            )
        result.update(part)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench.coordination", description=__doc__)
    add_arguments(parser)
    print(run(parser.parse_args(argv)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
