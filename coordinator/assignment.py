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
sets, every combination of one candidate per task is solved (pruned by a makespan lower bound);
the number of combinations is capped by ``max_combinations``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import ComanipError, InvalidInputError
from common.messages import BidReply

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
MAX_COMBINATIONS = 4096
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
        raise InvalidInputError(f"task {task_id!r} is not in this assignment; it has "
                                f"{[t.task_id for t in self.teams]}")  # fmt: skip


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


def _saturating_matching(adj: NDArray[np.bool_]) -> IntArray | None:
    """Kuhn's algorithm: a matching that covers every row of ``adj`` (n, m), or None."""
    n, m = adj.shape
    nbrs = [np.flatnonzero(adj[i]).tolist() for i in range(n)]
    match_col = [-1] * m  # row on each column
    match_row = [-1] * n
    for i in range(n):  # greedy start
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
    hi = len(values) - 1
    if _saturating_matching(ok) is None:
        return None
    while lo < hi:  # smallest index whose threshold admits a saturating matching
        mid = (lo + hi) // 2
        if _saturating_matching(ok & (values[mid] >= E)) is not None:
            hi = mid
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


def _build(robot_ids: Sequence[str], tasks: Sequence[GraspTask], combo: Sequence[int],
           mats: list[list[Array]], cols: Sequence[int]) -> Assignment:  # fmt: skip
    teams = []
    k = 0
    for t, c, ms in zip(tasks, combo, mats, strict=True):
        E = ms[c]
        idx = [int(cols[k + g]) for g in range(E.shape[1])]
        teams.append(TeamAssignment(t.task_id, c, tuple(robot_ids[r] for r in idx),
                                    tuple(float(E[r, g]) for g, r in enumerate(idx))))  # fmt: skip
        k += E.shape[1]
    etas = [e for tm in teams for e in tm.eta_s]
    return Assignment(tuple(teams), max(etas, default=0.0), float(sum(etas)))


def _why_infeasible(robot_ids: Sequence[str], tasks: Sequence[GraspTask],
                    mats: list[list[Array]]) -> str:  # fmt: skip
    need = sum(min(E.shape[1] for E in ms) for ms in mats)
    if need > len(robot_ids):
        return (f"the tasks need at least {need} robots and only {len(robot_ids)} are "
                f"available ({list(robot_ids)})")  # fmt: skip
    for t, ms in zip(tasks, mats, strict=True):
        if all(np.any(~np.isfinite(E).any(axis=0)) for E in ms):
            return f"task {t.task_id!r}: every candidate has a grasp that no robot can reach"
    return "no combination of candidates has enough distinct robots with feasible bids"


def assign_makespan(
    robot_ids: Sequence[str],
    tasks: GraspTask | Sequence[GraspTask],
    *,
    max_combinations: int = MAX_COMBINATIONS,
) -> Assignment:
    """The exact assignment of robots to the grasps of every task (one candidate per task) with the
    smallest makespan, ties broken by the smallest total ETA.

    Raises :class:`InfeasibleAssignmentError` when no assignment exists, and
    :class:`InvalidInputError` when the candidate combinations exceed ``max_combinations``."""
    task_list = [tasks] if isinstance(tasks, GraspTask) else list(tasks)
    mats = _check_tasks(robot_ids, task_list)
    n_combos = math.prod(len(ms) for ms in mats)
    if n_combos > max_combinations:
        raise InvalidInputError(
            f"{n_combos} candidate combinations exceed max_combinations = {max_combinations}; "
            "pass fewer candidates per task or raise the limit"
        )
    best: tuple[float, float] | None = None
    best_assignment: Assignment | None = None
    for combo in itertools.product(*(range(len(ms)) for ms in mats)):
        blocks = [mats[t][c] for t, c in enumerate(combo)]
        E = np.hstack(blocks).T if blocks else np.zeros((0, len(robot_ids)))  # slots x robots
        if E.shape[0] > E.shape[1]:
            continue
        if best is not None and E.shape[0] and float(np.max(np.min(E, axis=1))) > best[0] + TIE_TOLERANCE_S:
            continue  # some slot's fastest robot is already later than the best makespan
        solved = min_makespan_assignment(E)
        if solved is None:
            continue
        cols, makespan, total = solved
        if _better((makespan, total), best):
            best = (makespan, total)
            best_assignment = _build(robot_ids, task_list, combo, mats, cols.tolist())
    if best_assignment is None:
        raise InfeasibleAssignmentError(f"no feasible assignment: {_why_infeasible(robot_ids, task_list, mats)}")
    return best_assignment


def assign_brute_force(robot_ids: Sequence[str], tasks: GraspTask | Sequence[GraspTask]) -> Assignment:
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
        raise InfeasibleAssignmentError(f"no feasible assignment: {_why_infeasible(robot_ids, task_list, mats)}")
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


def grasp_task_from_eta(task_id: str, eta: ArrayLike, index: Sequence[tuple[int, int]]) -> GraspTask:
    """Split an (R, C) ETA matrix whose columns are the (candidate, grasp) pairs of ``index`` (as
    :func:`coordinator.grasps.bid_poses` returns) into a :class:`GraspTask`."""
    E = np.asarray(eta, dtype=float)
    if E.ndim != 2 or E.shape[1] != len(index):
        raise InvalidInputError(f"ETA has shape {E.shape}; expected (R, {len(index)}), one "
                                "column per (candidate, grasp)")  # fmt: skip
    n_cand = 1 + max((c for c, _g in index), default=-1)
    blocks: list[Array] = []
    for c in range(n_cand):
        cols = sorted((g, k) for k, (ci, g) in enumerate(index) if ci == c)
        blocks.append(E[:, [k for _g, k in cols]])
    return GraspTask(task_id, tuple(blocks))
