"""Serial-chain kinematics from a standard Denavit-Hartenberg table.

Pure math used by drivers for their kinematic model: forward kinematics fMe
and the manipulator Jacobian eJe (twist of the end effector expressed in its
own frame, ViSP convention (v, w)).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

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

    @property
    def cos_alpha(self) -> float:
        return math.cos(self.alpha)

    @property
    def sin_alpha(self) -> float:
        return math.sin(self.alpha)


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

    def __post_init__(self) -> None:
        # The constants of the hot-path walk as Python floats, once (cos/sin of alpha, the base).
        b = self.base
        object.__setattr__(
            self,
            "_consts",
            (
                tuple(float(v) for v in b[:3, :3].reshape(-1)),
                (float(b[0, 3]), float(b[1, 3]), float(b[2, 3])),
                tuple((r.sign, r.offset, r.a, r.d, math.cos(r.alpha), math.sin(r.alpha)) for r in self.rows),
            ),
        )
        object.__setattr__(self, "_memo", [None])  # the last walk's frame before the last joint (_prefix)
        # The same constants for the compiled walk: base R, p, then (sign, offset, a, d, cos, sin) a joint.
        R9, p, rows = self._consts  # type: ignore[attr-defined]
        object.__setattr__(self, "_native", np.array([*R9, *p, *(v for r in rows for v in r)], dtype=np.float64))
        object.__setattr__(self, "_tool64", np.ascontiguousarray(self.tool, dtype=np.float64))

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
        """Jacobian in the end-effector frame: [[eRf, 0], [0, eRf]] fJe (22).

        On the hot path of every iteration, so it is written on Python floats:
        ~6x cheaper than the same algebra on 3-vectors in NumPy (``fJe`` is the
        readable version; a test checks both against finite differences).
        """
        return self.fMe_eJe(q)[1]

    def fMe_eJe(self, q: Array) -> tuple[Array, Array]:
        """fMe(q) and eJe(q) from one pass over the joints (the simulator needs both each step).

        With the compiled walk in use (:func:`use_compiled_walk`) a float64 q array goes to it: the
        same numbers (checked by :mod:`spjctl.native` before it is handed over).
        """
        walk = _COMPILED[0]
        if walk is not None and type(q) is np.ndarray:
            try:
                return walk(self._native, q, self._tool64)  # type: ignore[attr-defined]
            except TypeError:  # not n contiguous float64 numbers: the Python walk takes it (or refuses it)
                pass
        return _pose_and_jacobian(*self._walk(q), self.tool)

    def fMe_eJe_python(self, q: Array) -> tuple[Array, Array]:
        """:meth:`fMe_eJe` on Python floats always (the reference the compiled walk is checked against)."""
        return _pose_and_jacobian(*self._walk(q), self.tool)

    def _walk(self, q: Array) -> tuple[tuple[float, ...], tuple[float, float, float], list[tuple[float, ...]]]:
        """Last joint frame (R row-major, p) and each joint's (z, origin), on Python floats.

        When q differs from the last call's in the last joint only (roll-first mode turns the
        roll joint alone), the walk resumes at the last joint from the frame it had there
        (:func:`_prefix`): the same floats, since a joint's frame depends only on q before it.
        """
        ql = _floats(q)
        memo = self._memo  # type: ignore[attr-defined]
        key, hit = _prefix(memo, q, ql)
        rows = self._consts[2]  # type: ignore[attr-defined]
        if hit is not None:
            (r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz), cols = hit[1], hit[2][:]
            start = len(rows) - 1
        else:
            (r00, r01, r02, r10, r11, r12, r20, r21, r22), (px, py, pz), _ = self._consts  # type: ignore[attr-defined]
            cols = []
            start = 0
        last = len(rows) - 1
        for i, ((sg, off, a, d, ca, sa), qi) in enumerate(zip(rows[start:], ql[start:], strict=True), start):
            if i == last and key is not None:
                memo[0] = (key, (r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz), cols[:])
            cols.append((r02 * sg, r12 * sg, r22 * sg, px, py, pz))
            th = sg * qi + off
            ct, st = math.cos(th), math.sin(th)
            # A = Rz(th) Tz(d) Tx(a) Rx(alpha): columns x = (ct, st, 0), y = (-st ca, ct ca, sa),
            # z = (st sa, -ct sa, ca), origin (a ct, a st, d); then R <- R A[:3,:3], p <- p + R A[:3,3].
            ox, oy, oz = a * ct, a * st, d
            px, py, pz = (
                px + r00 * ox + r01 * oy + r02 * oz,
                py + r10 * ox + r11 * oy + r12 * oz,
                pz + r20 * ox + r21 * oy + r22 * oz,
            )
            yx, yy, zx, zy = -st * ca, ct * ca, st * sa, -ct * sa
            r00, r01, r02 = r00 * ct + r01 * st, r00 * yx + r01 * yy + r02 * sa, r00 * zx + r01 * zy + r02 * ca
            r10, r11, r12 = r10 * ct + r11 * st, r10 * yx + r11 * yy + r12 * sa, r10 * zx + r11 * zy + r12 * ca
            r20, r21, r22 = r20 * ct + r21 * st, r20 * yx + r21 * yy + r22 * sa, r20 * zx + r21 * zy + r22 * ca
        return (r00, r01, r02, r10, r11, r12, r20, r21, r22), (px, py, pz), cols



#: The compiled DH walk (spjctl._native.fk_jacobian) once spjctl.native has checked it gives this
#: module's numbers bit for bit on this machine; None: the Python walk. Handed over, not imported:
#: spjctl.native checks against this module, so this module cannot import it.
_COMPILED: list[Any] = [None]


def use_compiled_walk(walk: Any) -> None:
    """Let :meth:`DHChain.fMe_eJe` use ``walk`` (``spjctl._native.fk_jacobian``; None: Python)."""
    _COMPILED[0] = walk


def _floats(q: Array) -> list[float]:
    """q as Python floats (``tolist`` is the cheapest way out of an array)."""
    return q.tolist() if isinstance(q, np.ndarray) else [float(v) for v in q]


#: A chain's last walk: (q[:-1] as float64 bytes, the frame before the last joint (R row-major
#: then p, 12 floats), the columns of the joints before it).
_Memo = tuple[bytes, tuple[float, ...], list[tuple[float, ...]]]


def _prefix(memo: list[_Memo | None], q: Array, ql: list[float]) -> tuple[bytes | None, _Memo | None]:
    """(the key of q[:-1], the last walk if its q[:-1] is this one's bit for bit, else None).

    Bits, not values: 0.0 and -0.0 are equal but sin keeps the sign. The memo is read once
    (another thread's walk replaces it whole, never changes it); key None = not a 1-D q of
    floats (the walk then raises, or computes, as without the memo).
    """
    if type(q) is np.ndarray and q.ndim == 1 and q.dtype == np.float64:
        key = q[:-1].tobytes()
    else:
        try:
            key = struct.pack(f"={len(ql) - 1}d", *ql[:-1])
        except (struct.error, TypeError):
            return None, None
    last = memo[0]
    return key, (last if last is not None and last[0] == key else None)


def rpy_matrix(roll: float, pitch: float, yaw: float) -> Array:
    """URDF origin rotation R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def origin_matrix(xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> Array:
    """4x4 transform of a URDF ``<origin xyz rpy>``."""
    M = np.eye(4)
    M[:3, :3] = rpy_matrix(*rpy)
    M[:3, 3] = xyz
    return M


@dataclass(frozen=True)
class URDFJoint:
    """A revolute URDF joint: child = parent . origin(xyz, rpy) . Rot(axis, q), axis (0, 0, +-1)."""

    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis_sign: float = 1.0

    @property
    def origin(self) -> Array:
        return origin_matrix(self.xyz, self.rpy)


@dataclass(frozen=True)
class URDFChain:
    """fMe(q) = base . O_1 Rz(s_1 q_1) . O_2 Rz(s_2 q_2) ... O_n Rz(s_n q_n) . tool.

    The serial chain of a URDF whose revolute joints turn about their own z
    axis (Kinova's Gen3 descriptions), joint origins O_i carried over as
    published. Same interface as :class:`DHChain` (``n``, ``frames``,
    ``fMe``, ``fJe``, ``eJe``).
    """

    joints: tuple[URDFJoint, ...]
    base: Array = field(default_factory=lambda: np.eye(4))
    tool: Array = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        # The origins as Python floats, once: eJe runs on the hot path.
        origins = []
        for j in self.joints:
            O = j.origin
            origins.append(
                (tuple(float(v) for v in O[:3, :3].reshape(-1)), tuple(float(v) for v in O[:3, 3]), float(j.axis_sign))
            )
        object.__setattr__(self, "_origins", tuple(origins))
        b = self.base
        base_R = tuple(float(v) for v in b[:3, :3].reshape(-1))
        object.__setattr__(self, "_base", (base_R, (float(b[0, 3]), float(b[1, 3]), float(b[2, 3]))))
        object.__setattr__(self, "_memo", [None])  # as DHChain's (_prefix)

    @property
    def n(self) -> int:
        return len(self.joints)

    def frames(self, q: Array) -> list[Array]:
        """Base-frame poses of the joint frames after each joint (frame i turned by q_i), base first."""
        T = self.base.copy()
        out = [T]
        for j, qi in zip(self.joints, q, strict=True):
            c, s = math.cos(j.axis_sign * qi), math.sin(j.axis_sign * qi)
            Rz = np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
            T = T @ j.origin @ Rz
            out.append(T)
        return out

    def fMe(self, q: Array) -> Array:
        return self.frames(q)[-1] @ self.tool

    def fJe(self, q: Array) -> Array:
        """Geometric Jacobian of the end effector in the base frame (6, n)."""
        fr = self.frames(q)
        p_e = (fr[-1] @ self.tool)[:3, 3]
        J = np.zeros((6, self.n))
        for i, j in enumerate(self.joints):
            z = fr[i + 1][:3, 2] * j.axis_sign  # joint i turns about its child frame's z
            J[:3, i] = np.cross(z, p_e - fr[i + 1][:3, 3])
            J[3:, i] = z
        return J

    def eJe(self, q: Array) -> Array:
        """Jacobian in the end-effector frame, (22); on Python floats like :meth:`DHChain.eJe`."""
        return self.fMe_eJe(q)[1]

    def fMe_eJe(self, q: Array) -> tuple[Array, Array]:
        """fMe(q) and eJe(q) from one pass over the joints."""
        return _pose_and_jacobian(*self._walk(q), self.tool)

    def _walk(self, q: Array) -> tuple[tuple[float, ...], tuple[float, float, float], list[tuple[float, ...]]]:
        """As :meth:`DHChain._walk` (resumed at the last joint when only it moved)."""
        ql = _floats(q)
        memo = self._memo  # type: ignore[attr-defined]
        key, hit = _prefix(memo, q, ql)
        origins = self._origins  # type: ignore[attr-defined]
        last = len(origins) - 1
        if hit is not None:
            (r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz), cols = hit[1], hit[2][:]
            start = last
        else:
            (r00, r01, r02, r10, r11, r12, r20, r21, r22), (px, py, pz) = self._base  # type: ignore[attr-defined]
            cols = []
            start = 0
        for i, ((o, t, sg), qi) in enumerate(zip(origins[start:], ql[start:], strict=True), start):
            if i == last and key is not None:
                memo[0] = (key, (r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz), cols[:])
            # p <- p + R t; R <- R O (the joint's frame), then R <- R Rz(s q).
            px, py, pz = (
                px + r00 * t[0] + r01 * t[1] + r02 * t[2],
                py + r10 * t[0] + r11 * t[1] + r12 * t[2],
                pz + r20 * t[0] + r21 * t[1] + r22 * t[2],
            )
            o00, o01, o02, o10, o11, o12, o20, o21, o22 = o
            r00, r01, r02 = (
                r00 * o00 + r01 * o10 + r02 * o20,
                r00 * o01 + r01 * o11 + r02 * o21,
                r00 * o02 + r01 * o12 + r02 * o22,
            )
            r10, r11, r12 = (
                r10 * o00 + r11 * o10 + r12 * o20,
                r10 * o01 + r11 * o11 + r12 * o21,
                r10 * o02 + r11 * o12 + r12 * o22,
            )
            r20, r21, r22 = (
                r20 * o00 + r21 * o10 + r22 * o20,
                r20 * o01 + r21 * o11 + r22 * o21,
                r20 * o02 + r21 * o12 + r22 * o22,
            )
            cols.append((r02 * sg, r12 * sg, r22 * sg, px, py, pz))  # z is unchanged by Rz
            th = sg * qi
            c, s = math.cos(th), math.sin(th)
            r00, r01 = r00 * c + r01 * s, -r00 * s + r01 * c
            r10, r11 = r10 * c + r11 * s, -r10 * s + r11 * c
            r20, r21 = r20 * c + r21 * s, -r20 * s + r21 * c
        return (r00, r01, r02, r10, r11, r12, r20, r21, r22), (px, py, pz), cols



def _pose_and_jacobian(
    R9: tuple[float, ...], p: tuple[float, float, float], cols: list[tuple[float, ...]], tool: Array
) -> tuple[Array, Array]:
    """fMe = [R p] tool and eJe = [[eRf, 0], [0, eRf]] [z_i x (p_e - p_i); z_i] (22).

    Column by column on Python floats (eRf's rows are fRe's columns), one array at the end:
    ~15 % cheaper than stacking base-frame columns and two matrix products (measured).
    """
    r0_, r1_, r2_, r3_, r4_, r5_, r6_, r7_, r8_ = R9
    # Struct-packed into a bytearray: the same float64 array (C order, aligned, writable) at half
    # the cost of np.array of nested sequences.
    T = np.frombuffer(bytearray(_PACK16(r0_, r1_, r2_, p[0], r3_, r4_, r5_, p[1], r6_, r7_, r8_, p[2],
                                        0.0, 0.0, 0.0, 1.0))).reshape(4, 4)
    fMe = T @ tool
    (a00, a01, a02, ex), (a10, a11, a12, ey), (a20, a21, a22, ez) = fMe[:3].tolist()
    # The six rows of eJe built directly (one C-ordered array, no transpose of per-column tuples).
    r0: list[float] = []
    r1: list[float] = []
    r2: list[float] = []
    r3: list[float] = []
    r4: list[float] = []
    r5: list[float] = []
    for zx, zy, zz, qx, qy, qz in cols:
        dx, dy, dz = ex - qx, ey - qy, ez - qz
        vx, vy, vz = zy * dz - zz * dy, zz * dx - zx * dz, zx * dy - zy * dx
        r0.append(a00 * vx + a10 * vy + a20 * vz)
        r1.append(a01 * vx + a11 * vy + a21 * vz)
        r2.append(a02 * vx + a12 * vy + a22 * vz)
        r3.append(a00 * zx + a10 * zy + a20 * zz)
        r4.append(a01 * zx + a11 * zy + a21 * zz)
        r5.append(a02 * zx + a12 * zy + a22 * zz)
    n = len(r0)
    pack = _PACK_J.get(n)
    if pack is None:
        pack = _PACK_J[n] = struct.Struct(f"={6 * n}d").pack
    return fMe, np.frombuffer(bytearray(pack(*r0, *r1, *r2, *r3, *r4, *r5))).reshape(6, n)


_PACK16 = struct.Struct("=16d").pack
_PACK_J: dict[int, Any] = {}  # n joints -> struct packing a (6, n) eJe


def urdf_fk_and_jacobian(chain: URDFChain, q: Array) -> tuple[Array, Array, Array]:
    """Batched :meth:`URDFChain.fMe_eJe`: (fRe (B,3,3), fte (B,3), eJe (B,6,n)) at q (B, n).

    For B episodes stepped together (the vectorized executor): frame i = frame i-1 . O_i .
    Rz(s_i q_i), columns [z_i x (p_e - p_i); z_i] turned into e; the same return shape as
    the executor's DH form, so either chain kind can be stepped in bulk.
    """
    q = np.asarray(q, dtype=np.float64)
    B = q.shape[0]
    R = np.broadcast_to(chain.base[:3, :3], (B, 3, 3)).copy()
    p = np.broadcast_to(chain.base[:3, 3], (B, 3)).copy()
    zs, ps = [], []
    for i, j in enumerate(chain.joints):
        O = j.origin
        p = p + R @ O[:3, 3]
        R = R @ O[:3, :3]
        zs.append(R[:, :, 2] * j.axis_sign)
        ps.append(p)
        th = j.axis_sign * q[:, i]
        c, s = np.cos(th), np.sin(th)
        Rz = np.zeros((B, 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
        R = R @ Rz
    Re = R @ chain.tool[:3, :3]
    pe = p + R @ chain.tool[:3, 3]
    Z = np.stack(zs, axis=2)  # (B, 3, n)
    P = pe[:, :, None] - np.stack(ps, axis=2)
    ReT = np.swapaxes(Re, 1, 2)
    J = np.empty((B, 6, chain.n))
    J[:, :3] = ReT @ np.cross(Z, P, axis=1)
    J[:, 3:] = ReT @ Z
    return Re, pe, J


#: What a kinematic model's chain offers (both chain kinds above).
KinematicChain = DHChain | URDFChain
Chain = DHChain | URDFChain


def chain_to_dict(chain: Chain) -> dict[str, Any]:
    """A kinematic chain as plain lists (recorded in a log's driver_info, :func:`chain_from_dict`)."""
    out: dict[str, Any] = {
        "base": np.asarray(chain.base, dtype=np.float64).reshape(-1).tolist(),
        "tool": np.asarray(chain.tool, dtype=np.float64).reshape(-1).tolist(),
    }
    if isinstance(chain, DHChain):
        out["rows"] = [[r.a, r.d, r.alpha, r.offset, r.sign] for r in chain.rows]
    else:
        out["urdf_joints"] = [[list(j.xyz), list(j.rpy), j.axis_sign] for j in chain.joints]
    return out


def chain_from_dict(d: dict[str, Any]) -> Chain:
    base = np.asarray(d["base"], dtype=np.float64).reshape(4, 4)
    tool = np.asarray(d["tool"], dtype=np.float64).reshape(4, 4)
    if "rows" in d:
        return DHChain(tuple(DHRow(*map(float, r)) for r in d["rows"]), base, tool)
    joints = tuple(
        URDFJoint(tuple(map(float, xyz)), tuple(map(float, rpy)), float(sg)) for xyz, rpy, sg in d["urdf_joints"]
    )
    return URDFChain(joints, base, tool)
