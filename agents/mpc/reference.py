"""What the MPC tracks: a time-varying end-effector pose T_ref(t), an optional base pose, weights.

>>> ref = Reference(ee_target=T)                                  # constant pose
>>> ref = Reference(ee_target=lambda t: T_obj(t) @ T_grasp)         # callable
>>> ref = Reference(ee_target=SampledPoses(times, poses))          # sampled trajectory
>>> ref = Reference(base_target=(1.0, 0.5, 0.3))                   # base only (no arm)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from common.errors import InvalidInputError
from common.se3 import batch_log3, check_se3, check_se3_batch

Array = NDArray[np.float64]
PoseFunction = Callable[[float], ArrayLike]


class TrackingWeights(BaseModel):
    """Weights of the tracking terms. Running terms are integrated over the horizon (per second);
    terminal terms act once on the last node."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    ee_position: float = Field(
        default=100.0, ge=0.0, description="running EE position weight [1/(m^2 s)]"
    )
    ee_orientation: float = Field(
        default=20.0, ge=0.0, description="running EE orientation weight [1/(rad^2 s)]"
    )
    base_position: float = Field(
        default=20.0, ge=0.0, description="running base x, y weight [1/(m^2 s)]"
    )
    base_yaw: float = Field(
        default=5.0, ge=0.0, description="running base yaw weight [1/(rad^2 s)]"
    )
    terminal_factor: float = Field(
        default=4.0, ge=0.0, description="terminal weight = factor x running weight x 1 s"
    )


def batch_exp3(w: Array) -> Array:
    """(B, 3, 3) rotations from rotation vectors (B, 3) (Rodrigues)."""
    theta = np.sqrt(np.sum(w * w, axis=1))
    small = theta < 1e-9
    th = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(th) / th)
    b = np.where(small, 0.5, (1.0 - np.cos(th)) / (th * th))
    K = np.zeros((w.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2] = -w[:, 2], w[:, 1]
    K[:, 1, 0], K[:, 1, 2] = w[:, 2], -w[:, 0]
    K[:, 2, 0], K[:, 2, 1] = -w[:, 1], w[:, 0]
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


@dataclass(frozen=True)
class SampledPoses:
    """A pose trajectory sampled at increasing times (K,) [s] with poses (K, 4, 4). Between samples
    the position is linear and the rotation geodesic; outside it holds the end samples."""

    times: Array
    poses: Array
    _log: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float)
        P = np.asarray(self.poses, dtype=float)
        if t.ndim != 1 or t.size == 0 or P.shape != (t.size, 4, 4):
            raise InvalidInputError(
                f"sampled poses need times (K,) and poses (K, 4, 4); got {t.shape} and {P.shape}"
            )
        if np.any(np.diff(t) <= 0.0) or not np.all(np.isfinite(t)):
            raise InvalidInputError(f"sample times {t.tolist()} must be finite and increasing")
        check_se3_batch(P, "pose sample")
        rel = batch_log3(np.einsum("kji,kjl->kil", P[:-1, :3, :3], P[1:, :3, :3]))
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "poses", P)
        object.__setattr__(self, "_log", rel.reshape(-1, 3))

    def translated(self, offsets: Array) -> SampledPoses:
        """These samples with each position moved by ``offsets`` (K, 3), the rotations (and
        their interpolation) as they are: no check or logarithm computed again."""
        d = np.asarray(offsets, dtype=float)
        if d.shape != (self.times.size, 3) or not np.all(np.isfinite(d)):
            raise InvalidInputError(
                f"offsets of shape {d.shape} for {self.times.size} samples: give finite (K, 3)"
            )
        P = self.poses.copy()
        P[:, :3, 3] += d
        out = object.__new__(SampledPoses)
        object.__setattr__(out, "times", self.times)
        object.__setattr__(out, "poses", P)
        object.__setattr__(out, "_log", self._log)
        return out

    def sample(self, times: Array) -> tuple[Array, Array]:
        t, P = self.times, self.poses
        if t.size == 1:
            B = times.shape[0]
            return np.repeat(P[:1, :3, 3], B, 0), np.repeat(P[:1, :3, :3], B, 0)
        i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, t.size - 2)
        s = np.clip((times - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
        p = P[i, :3, 3] + s[:, None] * (P[i + 1, :3, 3] - P[i, :3, 3])
        R = P[i, :3, :3] @ batch_exp3(s[:, None] * self._log[i])
        return p, R


EeTarget = Array | SampledPoses | PoseFunction


@dataclass(frozen=True)
class Reference:
    """End-effector and base references of one MPC step.

    Attributes:
        ee_target: a constant (4, 4) pose of the end-effector frame in the world, a
            :class:`SampledPoses` trajectory, or a callable ``t [s] -> (4, 4)``; ``None`` for a
            base-only reference (required for a robot without an arm).
        base_target: optional (x [m], y [m], yaw [rad]) of base_link.
        weights: the tracking weights.
    """

    ee_target: EeTarget | None = None
    base_target: ArrayLike | None = None
    weights: TrackingWeights = field(default_factory=lambda: TrackingWeights())
    # A timed base path (times (K,) [s], poses (K, 3)): the base's target at each node is the
    # path's pose at the node's time (held at its ends); ``base_target`` is then its pose now.
    base_path: tuple[ArrayLike, ArrayLike] | None = None

    def __post_init__(self) -> None:
        if self.ee_target is None and self.base_target is None:
            raise InvalidInputError(
                "a reference needs an ee_target (pose, SampledPoses or callable) or a base_target"
            )
        if (
            self.ee_target is not None
            and not callable(self.ee_target)
            and not isinstance(self.ee_target, SampledPoses)
        ):
            object.__setattr__(self, "ee_target", check_se3(self.ee_target, "ee_target"))
        if self.base_target is not None:
            b = np.asarray(self.base_target, dtype=float)
            if b.shape != (3,) or not np.all(np.isfinite(b)):
                raise InvalidInputError(
                    f"base_target {np.asarray(self.base_target).tolist()!r} is not valid: "
                    "give 3 finite numbers x [m], y [m], yaw [rad]"
                )
            object.__setattr__(self, "base_target", b)
        if self.base_path is not None:
            if self.base_target is None:
                raise InvalidInputError(
                    "a base_path needs the base_target it starts from (its pose now)"
                )
            t = np.asarray(self.base_path[0], dtype=float)
            p = np.asarray(self.base_path[1], dtype=float)
            if (
                t.ndim != 1
                or t.size < 2
                or p.shape != (t.size, 3)
                or not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)))
                or np.any(np.diff(t) <= 0.0)
            ):
                raise InvalidInputError(
                    f"base_path needs K >= 2 increasing finite times (K,) and poses (K, 3); got "
                    f"{t.shape} and {p.shape}"
                )
            p = p.copy()
            p[:, 2] = np.unwrap(p[:, 2])
            object.__setattr__(self, "base_path", (t, p))

    @property
    def has_ee(self) -> bool:
        return self.ee_target is not None

    def ee_at(self, times: Array) -> tuple[Array, Array] | None:
        """End-effector target positions (B, 3) and rotations (B, 3, 3) at ``times`` (B,)."""
        target = self.ee_target
        if target is None:
            return None
        if isinstance(target, SampledPoses):
            return target.sample(times)
        if callable(target):
            poses = np.array(
                [check_se3(target(float(t)), f"ee_target({float(t):.3f})") for t in times]
            )
            return poses[:, :3, 3].copy(), poses[:, :3, :3].copy()
        T = np.asarray(target)
        B = times.shape[0]
        return np.broadcast_to(T[:3, 3], (B, 3)).copy(), np.broadcast_to(
            T[:3, :3], (B, 3, 3)
        ).copy()

    def base_at(self, times: Array) -> Array | None:
        if self.base_target is None:
            return None
        if self.base_path is not None:
            t = np.asarray(self.base_path[0], dtype=float)
            p = np.asarray(self.base_path[1], dtype=float)
            tq = np.asarray(times, dtype=float)
            return np.column_stack([np.interp(tq, t, p[:, k]) for k in range(3)])
        return np.broadcast_to(
            np.asarray(self.base_target, dtype=float), (times.shape[0], 3)
        ).copy()

    def ee_pose_at(self, t: float) -> Array | None:
        """The (4, 4) end-effector target at one time."""
        s = self.ee_at(np.array([t]))
        if s is None:
            return None
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = s[1][0], s[0][0]
        return T


def angle_between(R: Array, R_ref: Array) -> float:
    """Rotation angle [rad] between two rotations."""
    c = (float(np.trace(R_ref.T @ R)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))
