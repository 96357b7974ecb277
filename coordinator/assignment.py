"""Exact robot-to-grasp assignment that minimises the makespan (the latest arrival).

The objective is lexicographic: first the makespan ``max ETA``, then, among the assignments with
that makespan, the total ``sum ETA``. Infeasible bids (``inf``, NaN or negative ETA) are never
used. Nothing here is greedy.

    >>> import numpy as np
    >>> from coordinator.assignment import GraspTask, assign_makespan
    >>> eta = np.array([[4.0, 9.0], [5.0, 5.0], [np.inf, 3.0]])   # 3 robots x 2 grasps
    >>> a = assign_makespan(["d1", "d2", "d3"], GraspTask("box1", (eta,)))
    >>> a.teams[0].robots, a.makespan_s, a.total_s
    (('d1', 'd3'), 4.0, 7.0)

Method. For one matrix of slots (rows) against robots (columns):
  1. bottleneck: a binary search over the sorted distinct ETAs for the smallest threshold T at
     which a matching saturating every slot uses only edges <= T (Kuhn's augmenting paths);
  2. tie-break: the Hungarian algorithm (shortest augmenting paths with potentials, O(S^2 R)) on
     the edges <= T, which minimises the total among all makespan-optimal assignments.

With several tasks (boxes), every task's grasps become slots of one bipartite graph, so robots
are partitioned into teams with one global optimum. When a task has several candidate grasp
sets, a branch and bound over the choice of one candidate per task finds the exact optimum
(see :func:`assign_makespan`); the search is capped by ``max_nodes``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import ComanipError, InvalidInputError
from common.messages import BidReply

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
#: Bipartite solves a candidate search may take (each about 5 ms at 32 robots x 32 slots).
MAX_SEARCH_NODES = 2000
#: Two objective values closer than this [s] are a tie.
TIE_TOLERANCE_S = 1e-9


class InfeasibleAssignmentError(ComanipError):
    """No assignment covers every grasp with a feasible bid. The message says what is missing."""


@dataclass(frozen=True)
class GraspTask:
    """One box to grasp. ``candidate_eta_s[c]`` is the (R, k_c) ETA [s] of each robot (rows, in
    the order of ``robot_ids``) to each grasp of candidate ``c``; inf, NaN or < 0 is infeasible."""

    task_id: str
    candidate_eta_s: tuple[Array, ...]


@dataclass(frozen=True)
class TeamAssignment:
    """The team of one task: ``robots[g]`` takes grasp ``g`` of candidate ``candidate``."""

    task_id: str
    candidate: int
    robots: tuple[str, ...]
    eta_s: tuple[float, ...]


@dataclass(frozen=True)
class Assignment:
    teams: tuple[TeamAssignment, ...]
    makespan_s: float
    total_s: float

    def team(self, task_id: str) -> TeamAssignment:
        for t in self.teams:
            if t.task_id == task_id:
                return t
        raise InvalidInputError(
            f"task {task_id!r} is not in this assignment; it has {[t.task_id for t in self.teams]}"
        )


# --- single matrix -------------------------------------------------------------------------


def _feasible_mask(cost: Array) -> NDArray[np.bool_]:
    return np.isfinite(cost) & (cost >= 0)


def min_cost_assignment(cost: ArrayLike) -> IntArray:
    """Hungarian algorithm: for an (n, m) finite cost with n <= m, the column of each row in an
    assignment of distinct columns with the smallest sum."""
    C = np.asarray(cost, dtype=float)
    n, m = C.shape
    if n > m:
        raise InvalidInputError(f"cost has shape {C.shape}; it needs rows <= columns")
    if not np.all(np.isfinite(C)):
        raise InvalidInputError("cost contains inf or NaN; mask infeasible entries first")
    u = np.zeros(n + 1)
    v = np.zeros(m + 1)
    p = np.zeros(m + 1, dtype=np.int64)  # p[j]: row (1-based) on column j, 0 = free
    way = np.zeros(m + 1, dtype=np.int64)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = np.full(m + 1, np.inf)
        used = np.zeros(m + 1, dtype=bool)
        while True:
            used[j0] = True
            i0 = int(p[j0])
            free = ~used[1:]
            cur = C[i0 - 1] - u[i0] - v[1:]
            better = free & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            masked = np.where(free, minv[1:], np.inf)
            j1 = int(np.argmin(masked)) + 1
            delta = float(masked[j1 - 1])
            u[p[used]] += delta
            v[used] -= delta
            minv[1:][free] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:
            j1 = int(way[j0])
            p[j0] = p[j1]
            j0 = j1
    cols = np.full(n, -1, dtype=np.int64)
    for j in range(1, m + 1):
        if p[j]:
            cols[p[j] - 1] = j - 1
    return cols


def _saturating_matching(adj: NDArray[np.bool_], init: IntArray | None = None) -> IntArray | None:
    """Kuhn's algorithm: a matching that covers every row of ``adj`` (n, m), or None. ``init``: a
    matching to start from (its edges that ``adj`` no longer has are dropped)."""
    n, m = adj.shape
    rows, cols = np.nonzero(adj)
    split = np.searchsorted(rows, np.arange(1, n))
    nbrs = [c.tolist() for c in np.split(cols, split)]
    match_col = [-1] * m  # row on each column
    match_row = [-1] * n
    if init is not None:
        for i, j in enumerate(init.tolist()):
            if j >= 0 and adj[i, j] and match_col[j] < 0:
                match_col[j], match_row[i] = i, j
    for i in range(n):  # greedy start
        if match_row[i] >= 0:
            continue
        for j in nbrs[i]:
            if match_col[j] < 0:
                match_col[j], match_row[i] = i, j
                break

    def augment(i: int, seen: list[bool]) -> bool:
        for j in nbrs[i]:
            if not seen[j]:
                seen[j] = True
                if match_col[j] < 0 or augment(match_col[j], seen):
                    match_col[j], match_row[i] = i, j
                    return True
        return False

    for i in range(n):
        if match_row[i] < 0 and not augment(i, [False] * m):
            return None
    return np.array(match_row, dtype=np.int64)


def min_makespan_assignment(eta: ArrayLike) -> tuple[IntArray, float, float] | None:
    """For an (S, R) matrix of slots (rows) against robots (columns), the robot of each slot that
    minimises the largest ETA, then the sum; with that makespan and total. None if no assignment
    covers every slot with feasible entries."""
    E = np.asarray(eta, dtype=float)
    S, R = E.shape
    if S == 0:
        return np.zeros(0, dtype=np.int64), 0.0, 0.0
    if S > R:
        return None
    ok = _feasible_mask(E)
    if not np.all(ok.any(axis=1)):
        return None
    values = np.unique(E[ok])
    lower = float(np.max(np.min(np.where(ok, E, np.inf), axis=1)))
    lo = int(np.searchsorted(values, lower))
    matching = _saturating_matching(ok)
    if matching is None:
        return None
    hi = int(np.searchsorted(values, float(np.max(E[np.arange(S), matching]))))
    while lo < hi:  # smallest index whose threshold admits a saturating matching
        mid = (lo + hi) // 2
        found = _saturating_matching(ok & (values[mid] >= E), matching)
        if found is not None:
            hi, matching = mid, found
        else:
            lo = mid + 1
    threshold = float(values[lo])
    allowed = ok & (threshold >= E)
    finite = np.where(allowed, E, 0.0)
    big = (float(np.sum(finite)) + 1.0) * (S + 1)
    cols = min_cost_assignment(np.where(allowed, E, big))
    picked = E[np.arange(S), cols]
    return cols, float(np.max(picked)), float(np.sum(picked))


# --- tasks ---------------------------------------------------------------------------------


def _check_tasks(robot_ids: Sequence[str], tasks: Sequence[GraspTask]) -> list[list[Array]]:
    if len(set(robot_ids)) != len(robot_ids):
        raise InvalidInputError(f"robot ids {list(robot_ids)} repeat; give each robot once")
    seen: set[str] = set()
    out = []
    for t in tasks:
        if t.task_id in seen:
            raise InvalidInputError(f"task id {t.task_id!r} repeats; give each task once")
        seen.add(t.task_id)
        if not t.candidate_eta_s:
            raise InvalidInputError(f"task {t.task_id!r} has no grasp candidates")
        mats = []
        for c, eta in enumerate(t.candidate_eta_s):
            E = np.asarray(eta, dtype=float)
            if E.ndim != 2 or E.shape[0] != len(robot_ids) or E.shape[1] < 1:
                raise InvalidInputError(
                    f"task {t.task_id!r} candidate {c} ETA has shape {E.shape}; expected "
                    f"({len(robot_ids)}, k >= 1): one row per robot, one column per grasp"
                )
            mats.append(np.where(_feasible_mask(E), E, np.inf))
        out.append(mats)
    return out


def _better(a: tuple[float, float], b: tuple[float, float] | None) -> bool:
    if b is None:
        return True
    if a[0] < b[0] - TIE_TOLERANCE_S:
        return True
    return abs(a[0] - b[0]) <= TIE_TOLERANCE_S and a[1] < b[1] - TIE_TOLERANCE_S


def _build(
    robot_ids: Sequence[str],
    tasks: Sequence[GraspTask],
    combo: Sequence[int],
    mats: list[list[Array]],
    cols: Sequence[int],
) -> Assignment:
    teams = []
    k = 0
    for t, c, ms in zip(tasks, combo, mats, strict=True):
        E = ms[c]
        idx = [int(cols[k + g]) for g in range(E.shape[1])]
        teams.append(
            TeamAssignment(
                t.task_id,
                c,
                tuple(robot_ids[r] for r in idx),
                tuple(float(E[r, g]) for g, r in enumerate(idx)),
            )
        )
        k += E.shape[1]
    etas = [e for tm in teams for e in tm.eta_s]
    return Assignment(tuple(teams), max(etas, default=0.0), float(sum(etas)))


def _why_infeasible(
    robot_ids: Sequence[str], tasks: Sequence[GraspTask], mats: list[list[Array]]
) -> str:
    need = sum(min(E.shape[1] for E in ms) for ms in mats)
    if need > len(robot_ids):
        return (
            f"the tasks need at least {need} robots and only {len(robot_ids)} are "
            f"available ({list(robot_ids)})"
        )
    for t, ms in zip(tasks, mats, strict=True):
        if all(np.any(~np.isfinite(E).any(axis=0)) for E in ms):
            return f"task {t.task_id!r}: every candidate has a grasp that no robot can reach"
    return "no combination of candidates has enough distinct robots with feasible bids"


def _relaxed(ms: list[Array]) -> Array:
    """A lower-bound block for a task whose candidate is not chosen yet: grasp g of any
    candidate costs at least the smallest ETA of grasp g over the candidates."""
    k = min(E.shape[1] for E in ms)
    return np.asarray(np.minimum.reduce([E[:, :k] for E in ms]), dtype=float)


def _candidates_used(
    mats: list[list[Array]], relaxed: list[Array], combo: Sequence[int | None], cols: IntArray
) -> list[int]:
    """A guess from a relaxed solution: each open task takes the candidate whose ETAs for the
    robots matched to its relaxed slots sum smallest (inf where infeasible)."""
    out = []
    k = 0
    for t, c in enumerate(combo):
        width = (relaxed[t] if c is None else mats[t][c]).shape[1]
        if c is not None:
            out.append(c)
        else:
            robots = [int(cols[k + g]) for g in range(width)]
            sums = [sum(float(E[r, g]) for g, r in enumerate(robots)) for E in mats[t]]
            out.append(int(np.argmin(sums)))
        k += width
    return out


def assign_makespan(
    robot_ids: Sequence[str],
    tasks: GraspTask | Sequence[GraspTask],
    *,
    max_nodes: int = MAX_SEARCH_NODES,
) -> Assignment:
    """The exact assignment of robots to the grasps of every task (one candidate per task) with the
    smallest makespan, ties broken by the smallest total ETA.

    Tasks with one candidate need one bipartite solve. With several candidates, a depth-first
    branch and bound chooses them: a node fixes the candidates of some tasks and bounds the rest
    with :func:`_relaxed` blocks, whose optimum is a lexicographic lower bound of every
    completion; a node whose bound is not better than the best complete assignment is pruned.

    Raises :class:`InfeasibleAssignmentError` when no assignment exists, and
    :class:`InvalidInputError` when the search would visit more than ``max_nodes`` nodes (the
    answer would then not be proven optimal)."""
    task_list = [tasks] if isinstance(tasks, GraspTask) else list(tasks)
    mats = _check_tasks(robot_ids, task_list)
    branch = [t for t, ms in enumerate(mats) if len(ms) > 1]
    relaxed = [_relaxed(ms) for ms in mats]
    best: tuple[float, float] | None = None
    best_found: tuple[list[int], list[int]] | None = None
    nodes = 0

    def solve(combo: list[int | None]) -> tuple[IntArray, float, float] | None:
        nonlocal nodes
        nodes += 1
        if nodes > max_nodes:
            raise InvalidInputError(
                f"the candidate search needs more than max_nodes = {max_nodes} nodes "
                f"({len(branch)} tasks with several candidates); pass fewer candidates per task "
                "or raise the limit"
            )
        blocks = [relaxed[t] if c is None else mats[t][c] for t, c in enumerate(combo)]
        E = np.hstack(blocks).T if blocks else np.zeros((0, len(robot_ids)))  # slots x robots
        return min_makespan_assignment(E)

    def search(depth: int, combo: list[int | None]) -> None:
        nonlocal best, best_found
        solved = solve(combo)
        if solved is None:
            return
        cols, makespan, total = solved
        if not _better((makespan, total), best):
            return  # no completion of this node beats the best one
        if depth == len(branch):
            best = (makespan, total)
            best_found = ([c or 0 for c in combo], cols.tolist())
            return
        t = branch[depth]
        # Most promising candidate first: the one whose slowest grasp has the fastest robot.
        order = sorted(range(len(mats[t])), key=lambda c: float(np.max(np.min(mats[t][c], axis=0))))
        for c in order:
            search(depth + 1, [c if i == t else x for i, x in enumerate(combo)])

    root: list[int | None] = [None if t in branch else 0 for t in range(len(mats))]
    if branch:
        # An incumbent first: each task takes the candidate that its relaxed slots came from.
        rooted = solve(root)
        if rooted is not None:
            guess = _candidates_used(mats, relaxed, root, rooted[0])
            solved = solve(list(guess))
            if solved is not None:
                best = (solved[1], solved[2])
                best_found = (guess, solved[0].tolist())
    search(0, root)
    if best_found is None:
        raise InfeasibleAssignmentError(
            f"no feasible assignment: {_why_infeasible(robot_ids, task_list, mats)}"
        )
    combo, cols = best_found
    return _build(robot_ids, task_list, combo, mats, cols)


def assign_brute_force(
    robot_ids: Sequence[str], tasks: GraspTask | Sequence[GraspTask]
) -> Assignment:
    """Reference solver: every candidate combination and every injective slot-to-robot map.
    Exponential; for tests and the benchmark's peer on small instances only."""
    task_list = [tasks] if isinstance(tasks, GraspTask) else list(tasks)
    mats = _check_tasks(robot_ids, task_list)
    best: tuple[float, float] | None = None
    best_assignment: Assignment | None = None
    for combo in itertools.product(*(range(len(ms)) for ms in mats)):
        E = np.hstack([mats[t][c] for t, c in enumerate(combo)]).T
        S = E.shape[0]
        for perm in itertools.permutations(range(len(robot_ids)), S):
            picked = E[np.arange(S), perm]
            if not np.all(np.isfinite(picked)):
                continue
            value = (float(np.max(picked)), float(np.sum(picked)))
            if _better(value, best):
                best = value
                best_assignment = _build(robot_ids, task_list, combo, mats, perm)
    if best_assignment is None:
        raise InfeasibleAssignmentError(
            f"no feasible assignment: {_why_infeasible(robot_ids, task_list, mats)}"
        )
    return best_assignment


# --- from bids -----------------------------------------------------------------------------


def eta_from_bids(robot_ids: Sequence[str], replies: Mapping[str, BidReply], n_poses: int) -> Array:
    """(R, C) ETA matrix [s] from the bid replies (keyed by robot id); a missing reply, an
    infeasible pose or a reply of the wrong length gives inf."""
    E = np.full((len(robot_ids), n_poses), np.inf)
    for r, rid in enumerate(robot_ids):
        rep = replies.get(rid)
        if rep is None:
            continue
        feasible = np.asarray(rep.feasible, dtype=bool)
        eta = np.asarray(rep.eta_s, dtype=float)
        if feasible.shape != (n_poses,) or eta.shape != (n_poses,):
            continue
        ok = feasible & (eta >= 0) & np.isfinite(eta)
        E[r, ok] = eta[ok]
    return E


def grasp_task_from_eta(
    task_id: str, eta: ArrayLike, index: Sequence[tuple[int, int]]
) -> GraspTask:
    """Split an (R, C) ETA matrix whose columns are the (candidate, grasp) pairs of ``index`` (as
    :func:`coordinator.grasps.bid_poses` returns) into a :class:`GraspTask`."""
    E = np.asarray(eta, dtype=float)
    if E.ndim != 2 or E.shape[1] != len(index):
        raise InvalidInputError(
            f"ETA has shape {E.shape}; expected (R, {len(index)}), one "
            "column per (candidate, grasp)"
        )
    n_cand = 1 + max((c for c, _g in index), default=-1)
    blocks: list[Array] = []
    for c in range(n_cand):
        cols = sorted((g, k) for k, (ci, g) in enumerate(index) if ci == c)
        blocks.append(E[:, [k for _g, k in cols]])
    return GraspTask(task_id, tuple(blocks))


#: What two robots whose ways to their stances cross lose passing each other [s]: one gives
#: way at least while the other drives its footprint's length past (0.7 m at 0.4 m/s), and the
#: way back; their ETAs, each robot's own, do not know it.
CROSSING_PENALTY_S = 3.5


def _segments_cross(a0: ArrayLike, a1: ArrayLike, b0: ArrayLike, b1: ArrayLike) -> bool:
    """Whether the plane segments a0-a1 and b0-b1 properly intersect."""
    p, r = np.asarray(a0, float)[:2], np.asarray(a1, float)[:2] - np.asarray(a0, float)[:2]
    q, s = np.asarray(b0, float)[:2], np.asarray(b1, float)[:2] - np.asarray(b0, float)[:2]
    den = float(r[0] * s[1] - r[1] * s[0])
    if abs(den) < 1e-12:
        return False  # parallel: they pass side by side, not across
    d = q - p
    t = float(d[0] * s[1] - d[1] * s[0]) / den
    u = float(d[0] * r[1] - d[1] * r[0]) / den
    return 0.0 < t < 1.0 and 0.0 < u < 1.0


def uncrossed(
    team: TeamAssignment,
    eta_s: Mapping[tuple[str, int], float],
    starts: Mapping[str, ArrayLike],
    stances: Mapping[tuple[str, int], ArrayLike],
    penalty_s: float = CROSSING_PENALTY_S,
) -> TeamAssignment:
    """A two-robot team with its robots swapped between the two grasps when their ways there
    (straight, from ``starts[rid]`` to ``stances[(rid, grasp)]``, x y) cross and the swap's
    makespan (``eta_s[(rid, grasp)]``; inf: infeasible), with ``penalty_s`` for each way that
    crosses, is shorter; else ``team`` as it is."""
    if len(team.robots) != 2:
        return team
    a, b = team.robots

    def cost(ra: str, rb: str) -> tuple[float, bool]:
        e = max(eta_s.get((ra, 0), math.inf), eta_s.get((rb, 1), math.inf))
        cross = _segments_cross(starts[ra], stances[(ra, 0)], starts[rb], stances[(rb, 1)])
        return e + (penalty_s if cross else 0.0), cross

    kept, crossing = cost(a, b)
    if not crossing or not all(k in stances for k in ((b, 0), (a, 1))):
        return team
    swapped, _ = cost(b, a)
    if not swapped < kept:
        return team
    return replace(team, robots=(b, a), eta_s=(eta_s[(b, 0)], eta_s[(a, 1)]))
