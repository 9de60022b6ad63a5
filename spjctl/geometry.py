"""Rigid-body helpers: homogeneous transforms, twist transforms, rotations.

Conventions follow ViSP: a homogeneous matrix ``aMb`` maps coordinates in frame
b to frame a; twists are ordered (vx, vy, vz, wx, wy, wz).
"""

from __future__ import annotations

import math

import numpy as np

Array = np.ndarray


def rot_x(a: float) -> Array:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> Array:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> Array:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def homogeneous(R: Array | None = None, t: Array | None = None) -> Array:
    M = np.eye(4)
    if R is not None:
        M[:3, :3] = R
    if t is not None:
        M[:3, 3] = t
    return M


def translation(x: float, y: float, z: float) -> Array:
    return homogeneous(t=np.array([x, y, z], dtype=float))


def inv_h(M: Array) -> Array:
    """Inverse of a homogeneous transform (exact for a rotation block)."""
    R = M[:3, :3]
    out = np.empty((4, 4))  # (cheaper than eye: every entry is written)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ M[:3, 3]
    out[3] = _LAST_ROW
    return out


_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])


def skew(t: Array) -> Array:
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])


def twist_transform(aMb: Array) -> Array:
    """6x6 velocity twist matrix aVb = [[R, [t]x R], [0, R]] (ViSP vpVelocityTwistMatrix)."""
    R = aMb[:3, :3]
    V = np.zeros((6, 6))
    V[:3, :3] = R
    V[:3, 3:] = skew(aMb[:3, 3]) @ R
    V[3:, 3:] = R
    return V


def rxyz(rx: float, ry: float, rz: float) -> Array:
    """Rotation R = Rx(rx) . Ry(ry) . Rz(rz) (ViSP vpRxyzVector convention)."""
    return rot_x(rx) @ rot_y(ry) @ rot_z(rz)


def rotation_angle(R: Array) -> float:
    """Angle (rad) of the rotation R, robust near 0 and pi."""
    c = (np.trace(R) - 1.0) / 2.0
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return math.atan2(s, c)


def rpy_from_matrix(R: Array) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if abs(math.cos(pitch)) < 1e-12:  # gimbal lock: put everything in yaw
        return 0.0, pitch, math.atan2(-R[0, 1], R[1, 1])
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def roll_error(cdMo: Array, cMo: Array) -> float:
    """Roll error delta (rad) about the optical axis, in (-pi, pi].

    delta = atan2(R[1,0], R[0,0]) of R = rot(cdMo . cMo^-1), the rotation of the
    current camera frame expressed in the desired one (SPEC section 2). For a pure
    rotation theta of the camera about its optical axis delta = theta.
    """
    R = cdMo[:3, :3] @ cMo[:3, :3].T
    return math.atan2(R[1, 0], R[0, 0])


def quaternion_from_matrix(R: Array) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    return float(x), float(y), float(z), float(w)
