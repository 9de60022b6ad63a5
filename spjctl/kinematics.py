"""Serial-chain kinematics from a standard Denavit-Hartenberg table.

Pure math used by drivers for their kinematic model: forward kinematics fMe
and the manipulator Jacobian eJe (twist of the end effector expressed in its
own frame, ViSP convention (v, w)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

Array = np.ndarray


@dataclass(frozen=True)
class DHRow:
    """Standard DH link: A_i = Rz(theta) Tz(d) Tx(a) Rx(alpha), theta = sign * q + offset."""

    a: float
    d: float
    alpha: float
    offset: float = 0.0
    sign: float = 1.0


def dh_matrix(a: float, d: float, alpha: float, theta: float) -> Array:
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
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
    """fMe(q) = base . A_1(q1) ... A_n(qn) . tool."""

    rows: tuple[DHRow, ...]
    base: Array = field(default_factory=lambda: np.eye(4))
    tool: Array = field(default_factory=lambda: np.eye(4))

    @property
    def n(self) -> int:
        return len(self.rows)

    def frames(self, q: Array) -> list[Array]:
        """Base-frame poses of frames 0..n (frame i after joint i), before the tool."""
        T = self.base.copy()
        out = [T]
        for r, qi in zip(self.rows, q, strict=True):
            T = T @ dh_matrix(r.a, r.d, r.alpha, r.sign * qi + r.offset)
            out.append(T)
        return out

    def fMe(self, q: Array) -> Array:
        return self.frames(q)[-1] @ self.tool

    def fJe(self, q: Array) -> Array:
        """Geometric Jacobian of the end effector in the base frame (6, n)."""
        fr = self.frames(q)
        p_e = (fr[-1] @ self.tool)[:3, 3]
        J = np.zeros((6, self.n))
        for i, r in enumerate(self.rows):
            z = fr[i][:3, 2] * r.sign
            J[:3, i] = np.cross(z, p_e - fr[i][:3, 3])
            J[3:, i] = z
        return J

    def eJe(self, q: Array) -> Array:
        """Jacobian in the end-effector frame: [[eRf, 0], [0, eRf]] fJe (22)."""
        fr = self.frames(q)
        fMe = fr[-1] @ self.tool
        p_e = fMe[:3, 3]
        eRf = fMe[:3, :3].T
        J = np.empty((6, self.n))
        for i, r in enumerate(self.rows):
            z = fr[i][:3, 2] * r.sign
            J[:3, i] = eRf @ np.cross(z, p_e - fr[i][:3, 3])
            J[3:, i] = eRf @ z
        return J
