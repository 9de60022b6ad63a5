"""The link transforms of a URDF at joint positions q, for the log's ``/tf`` channel.

Foxglove's 3D panel draws a URDF (``/robot_description``) link by link, each link in the
frame of its own name, and places the frames by the transforms it is given: one
``parent link -> child link`` transform per joint, ``origin . R(axis, q_j)`` for a revolute
or continuous joint (URDF spec: the joint frame is the child link frame; ``rpy`` is fixed-axis
roll, pitch, yaw, R = Rz(y) Ry(p) Rx(r)), ``origin`` for a fixed one. The core cannot import
the drivers' models: the writer reads the URDF text the driver published (DriverInfo.urdf)
with the standard library's XML parser (a URDF joint is five attributes; a URDF package
would pull in meshes and trimesh for nothing).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson

from spjctl.geometry import quaternion_from_matrix

Quat = tuple[float, float, float, float]  # x, y, z, w


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    quat: Quat  # of the origin's rpy
    axis: tuple[float, float, float]  # unit
    index: int  # into q; -1 for a fixed joint


class UrdfError(ValueError):
    """The URDF text cannot be read as a kinematic tree."""


def _floats(text: str | None, default: str, what: str) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in (text or default).split())
    except ValueError:
        raise UrdfError(f"{what}: not 3 numbers: {text!r}") from None
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise UrdfError(f"{what}: not 3 finite numbers: {text!r}")
    return v  # type: ignore[return-value]


def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def parse_urdf(text: str) -> tuple[str, list[UrdfJoint]]:
    """(root link, joints in document order); movable joints take q in that order."""
    try:
        robot = ET.fromstring(text)
    except ET.ParseError as exc:
        raise UrdfError(f"not XML: {exc}") from None
    joints: list[UrdfJoint] = []
    n = 0
    for j in robot.iter("joint"):
        name = j.get("name", "?")
        kind = j.get("type", "")
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None or not parent.get("link") or not child.get("link"):
            raise UrdfError(f"joint {name}: no parent or child link")
        origin = j.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else None, "0 0 0", f"joint {name} origin xyz")
        rpy = _floats(origin.get("rpy") if origin is not None else None, "0 0 0", f"joint {name} origin rpy")
        if kind in ("revolute", "continuous"):
            ax_el = j.find("axis")
            ax = np.array(_floats(ax_el.get("xyz") if ax_el is not None else None, "1 0 0", f"joint {name} axis"))
            norm = float(np.linalg.norm(ax))
            if norm == 0.0:
                raise UrdfError(f"joint {name}: zero axis")
            axis = tuple(float(a) for a in ax / norm)
            index = n
            n += 1
        elif kind == "fixed":
            axis, index = (0.0, 0.0, 1.0), -1
        else:
            raise UrdfError(f"joint {name}: type {kind!r} is not revolute, continuous or fixed")
        quat = quaternion_from_matrix(_rpy_matrix(*rpy))
        joints.append(UrdfJoint(name, parent.get("link", ""), child.get("link", ""), xyz, quat, axis, index))  # type: ignore[arg-type]
    children = {j.child for j in joints}
    roots = [j.parent for j in joints if j.parent not in children]
    if not roots:
        raise UrdfError("no root link")
    return roots[0], joints


#: Where a transform's stamp goes in :meth:`LinkTransforms.json_rows`' text: a byte orjson never
#: writes (it escapes control characters inside strings), replaced by the caller.
STAMP = b"\x00"


class LinkTransforms:
    """The pose of each joint's child link in its parent's frame at q, as FrameTransform dicts:
    ``origin . R(axis, q_j)`` for a movable joint (it turns after its origin, so its translation
    is the origin's), ``origin`` for a fixed one. Fast enough for every iteration in the writer
    process: the constant parts (frame names, translations, fixed joints'
    rotations) are built once and shared; per call, one quaternion product per movable joint
    (plain floats: for 6-7 joints, NumPy's per-call overhead costs more than the arithmetic)
    and one dict per transform. :meth:`json_rows` gives the same transforms for a block of q
    at once as their JSON text."""

    def __init__(self, joints: list[UrdfJoint]) -> None:
        self._rows: list[tuple[str, str, dict[str, float], Any]] = []
        pieces: list[bytes] = []
        movable: list[tuple[int, float, float, float, float, float, float, float]] = []
        for j in joints:
            t = {"x": j.xyz[0], "y": j.xyz[1], "z": j.xyz[2]}
            head = (b'{"timestamp":' + STAMP + b',"parent_frame_id":' + orjson.dumps(j.parent)
                    + b',"child_frame_id":' + orjson.dumps(j.child) + b',"translation":' + orjson.dumps(t)
                    + b',"rotation":').replace(b"%", b"%%")
            if j.index >= 0:
                self._rows.append((j.parent, j.child, t, (j.index, *j.quat, *j.axis)))
                movable.append((j.index, *j.quat, *j.axis))
                pieces.append(head + b'{"x":%s,"y":%s,"z":%s,"w":%s}}')
            else:
                rot = {"x": j.quat[0], "y": j.quat[1], "z": j.quat[2], "w": j.quat[3]}
                self._rows.append((j.parent, j.child, t, rot))
                pieces.append(head + orjson.dumps(rot).replace(b"%", b"%%") + b"}")
        # json_rows: the transforms' text with a %s per rotation component of a movable joint,
        # and the movable joints' constants as columns (index into q, origin quaternion, axis).
        self._template = b",".join(pieces)
        cols = np.array(movable, dtype=float).reshape(-1, 8).T
        self._index = cols[0].astype(np.intp)
        self._consts = tuple(cols[1:])

    def json_rows(self, q: np.ndarray) -> list[bytes]:
        """For each row of ``q`` (rows, dof), the text of :meth:`__call__`'s transforms as orjson
        writes them, comma-separated (no brackets), byte for byte, with :data:`STAMP` where each
        timestamp goes. The same arithmetic as ``__call__`` in the same order, on columns
        (NumPy's elementwise products and sums round as Python's floats do; sin and cos are the
        math module's, as there); the numbers formatted by one orjson call per block."""
        n = len(q)
        if not len(self._index):
            return [self._template % ()] * n
        ax, ay, az, aw, ux, uy, uz = self._consts
        h = 0.5 * q[:, self._index]
        hl = h.ravel().tolist()
        s = np.array(list(map(math.sin, hl))).reshape(h.shape)
        c = np.array(list(map(math.cos, hl))).reshape(h.shape)
        bx, by, bz = ux * s, uy * s, uz * s
        quat = np.stack(
            (
                aw * bx + ax * c + ay * bz - az * by,
                aw * by - ax * bz + ay * c + az * bx,
                aw * bz + ax * by - ay * bx + az * c,
                aw * c - ax * bx - ay * by - az * bz,
            ),
            axis=-1,
        )
        toks = orjson.dumps(quat.reshape(-1), option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")
        w = 4 * len(self._index)
        tmpl = self._template
        return [tmpl % tuple(toks[o : o + w]) for o in range(0, n * w, w)]

    def __call__(self, stamp: dict[str, int], q: np.ndarray) -> list[dict[str, Any]]:
        ql = q.tolist()
        sin, cos = math.sin, math.cos
        out: list[dict[str, Any]] = []
        for parent, child, t, r in self._rows:
            if r.__class__ is tuple:
                i, ax, ay, az, aw, ux, uy, uz = r
                h = 0.5 * ql[i]
                s, c = sin(h), cos(h)
                bx, by, bz = ux * s, uy * s, uz * s
                r = {
                    "x": aw * bx + ax * c + ay * bz - az * by,
                    "y": aw * by - ax * bz + ay * c + az * bx,
                    "z": aw * bz + ax * by - ay * bx + az * c,
                    "w": aw * c - ax * bx - ay * by - az * bz,
                }
            out.append({"timestamp": stamp, "parent_frame_id": parent, "child_frame_id": child, "translation": t,
                        "rotation": r})
        return out
