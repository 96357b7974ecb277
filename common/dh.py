"""Denavit-Hartenberg chains (thesis eq. 2.2-2.4).

Each row is ``(a, alpha, d, theta_offset)`` and the joint transform is

    T_{i-1,i} = Trans_z(d_i) Rot_z(theta_i) Trans_x(a_i) Rot_x(alpha_i)          (eq. 2.3)

so ``T = prod_i T_{i-1,i}`` (eq. 2.2). The thesis prints eq. 2.4 with ``cos(alpha)`` where the
standard matrix has ``sin(alpha)`` in the first two rows of the third column; we use the standard
matrix (it is what eq. 2.3 multiplies out to).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import InvalidInputError

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DHRow:
    a: float
    alpha: float
    d: float
    theta_offset: float = 0.0


def dh_matrix(a: float, alpha: float, d: float, theta: float) -> Array:
    """The standard DH matrix of one joint (eq. 2.4, corrected)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


@dataclass(frozen=True)
class DHChain:
    """A serial chain of revolute joints given by DH rows."""

    rows: tuple[DHRow, ...]
    name: str = "dh_chain"

    @property
    def n(self) -> int:
        return len(self.rows)

    def _check(self, theta: ArrayLike) -> Array:
        t = np.asarray(theta, dtype=float)
        if t.shape != (self.n,) or not np.all(np.isfinite(t)):
            raise InvalidInputError(
                f"joint angles {np.asarray(theta).tolist()} are not valid: {self.name} needs "
                f"{self.n} finite angles [rad]"
            )
        return t

    def link_transforms(self, theta: ArrayLike) -> list[Array]:
        """``T_0i`` for i = 1..n."""
        t = self._check(theta)
        out, T = [], np.eye(4)
        for row, ti in zip(self.rows, t, strict=True):
            T = T @ dh_matrix(row.a, row.alpha, row.d, ti + row.theta_offset)
            out.append(T)
        return out

    def fk(self, theta: ArrayLike) -> Array:
        """End pose ``T_0n`` (eq. 2.2)."""
        return self.link_transforms(theta)[-1]

    def to_urdf(self) -> str:
        """The same chain as a URDF: joint i turns about z of frame i-1, and the static part of
        row i (``Trans_z(d) Trans_x(a) Rot_x(alpha)``, which commutes past ``Rot_z(theta)``) is the
        origin of joint i+1 (or of the fixed end frame)."""
        parts = [f'<?xml version="1.0"?>\n<robot name="{self.name}">', '  <link name="link_0"/>']
        prev = (0.0, 0.0, 0.0, 0.0)  # (d, a, alpha, theta_offset) of the previous row
        for i, row in enumerate(self.rows, start=1):
            d, a, alpha, off = prev
            xyz, rpy = _static_origin(d, a, alpha, off)
            parts.append(f'  <link name="link_{i}"/>')
            parts.append(
                f'  <joint name="j{i}" type="revolute"><parent link="link_{i - 1}"/>'
                f'<child link="link_{i}"/><origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="0 0 1"/>'
                f'<limit lower="-6.3" upper="6.3" velocity="1" effort="1"/></joint>'
            )
            prev = (row.d, row.a, row.alpha, row.theta_offset)
        d, a, alpha, off = prev
        xyz, rpy = _static_origin(d, a, alpha, off)
        parts.append('  <link name="end"/>')
        parts.append(
            f'  <joint name="end_joint" type="fixed"><parent link="link_{self.n}"/>'
            f'<child link="end"/><origin xyz="{xyz}" rpy="{rpy}"/></joint>'
        )
        parts.append("</robot>\n")
        return "\n".join(parts)


def _static_origin(d: float, a: float, alpha: float, theta_offset: float) -> tuple[str, str]:
    """xyz and rpy strings of ``Rot_z(offset) Trans_z(d) Trans_x(a) Rot_x(alpha)``."""
    c, s = math.cos(theta_offset), math.sin(theta_offset)
    xyz = (a * c, a * s, d)
    # Rz(offset) Rx(alpha) in URDF rpy (R = Rz(y) Ry(p) Rx(r)) is r = alpha, p = 0, y = offset.
    return " ".join(f"{v:.12g}" for v in xyz), f"{alpha:.12g} 0 {theta_offset:.12g}"


def elbow_manipulator(l: float = 1.0, k: float = 0.8, m: float = 0.3) -> DHChain:
    """The thesis's elbow manipulator (table 2.1): a = (0, l, k, m, 0, 0),
    alpha = (90, 0, 0, -90, 90, 0) deg, d = 0. Link lengths in m."""
    for name, v in (("l", l), ("k", k), ("m", m)):
        if not (math.isfinite(v) and v > 0):
            raise InvalidInputError(
                f"elbow link length {name} = {v} is not valid: use a length > 0 m"
            )
    deg = math.pi / 180
    rows = (
        DHRow(0.0, 90 * deg, 0.0),
        DHRow(l, 0.0, 0.0),
        DHRow(k, 0.0, 0.0),
        DHRow(m, -90 * deg, 0.0),
        DHRow(0.0, 90 * deg, 0.0),
        DHRow(0.0, 0.0, 0.0),
    )
    return DHChain(rows, name="elbow_manipulator")
