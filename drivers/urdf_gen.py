"""Write a URDF from a DH table (simple shapes, exact kinematics).

URDF link ``link_i`` is DH frame i-1 turned by joint i (before the link's
d, a, alpha), so joint i+1's origin is Tz(d_i) Tx(a_i) Rx(alpha_i) Rz(offset_{i+1})
and its axis is z times the row's sign. A fixed ``ee`` joint carries the
tool transform (link ``ee``, the end-effector frame e of eJe and eMc) and a
fixed ``camera`` joint carries eMc. Regenerate the
committed files with ``python -m drivers.urdf_gen``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from spjctl.geometry import rot_z, rpy_from_matrix
from spjctl.kinematics import DHChain, DHRow, dh_matrix

URDF_DIR = Path(__file__).parent / "urdf"


def _origin(M: np.ndarray) -> str:
    r, p, y = rpy_from_matrix(M[:3, :3])
    x = M[:3, 3]
    return f'<origin xyz="{x[0]:.12g} {x[1]:.12g} {x[2]:.12g}" rpy="{r:.12g} {p:.12g} {y:.12g}"/>'


def _fixed_part(r: DHRow) -> np.ndarray:
    return dh_matrix(r.a, r.d, r.alpha, 0.0)


def _rz(a: float) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = rot_z(a)
    return M


def _segment_visual(v: np.ndarray, radius: float, rgba: str) -> str:
    """A cylinder from the link origin to point v (link frame)."""
    length = float(np.linalg.norm(v))
    if length < 1e-6:
        return (
            f'<visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="{radius * 1.3:.4g}"/>'
            f'</geometry><material name="m"><color rgba="{rgba}"/></material></visual>'
        )
    z = v / length
    # rotation taking +z to the segment direction
    axis = np.cross([0.0, 0.0, 1.0], z)
    s, c = np.linalg.norm(axis), float(z[2])
    if s < 1e-9:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = axis / s
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        ang = math.atan2(s, c)
        R = np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = v / 2
    return (
        f"<visual>{_origin(M)}<geometry>"
        f'<cylinder radius="{radius:.4g}" length="{length:.6g}"/></geometry>'
        f'<material name="m"><color rgba="{rgba}"/></material></visual>'
    )


def _link(name: str, visuals: str = "", mass: float = 1.0) -> str:
    return (
        f'  <link name="{name}">\n    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="{mass}"/>'
        '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>\n'
        f"    {visuals}\n  </link>\n"
    )


def dh_to_urdf(
    name: str,
    chain: DHChain,
    q_min: np.ndarray,
    q_max: np.ndarray,
    qdot_max: np.ndarray,
    eMc: np.ndarray,
    radius: float = 0.04,
    flange: np.ndarray | None = None,
) -> str:
    """URDF text whose ``ee`` link is chain.fMe(q) and ``camera`` link fMe(q) eMc.

    ``flange`` optionally places a ``flange`` link (the mechanical flange) at
    that transform from the last DH frame, when it differs from the tool frame.
    """
    rows = chain.rows
    out = [f'<?xml version="1.0"?>\n<robot name="{name}">\n', _link("base_link", "", 0.0)]
    parent, parent_to_joint = "base_link", chain.base @ _rz(rows[0].offset)
    grey, orange = "0.6 0.6 0.65 1", "0.95 0.55 0.1 1"
    for i, r in enumerate(rows):
        child = f"link_{i + 1}"
        lo, hi = q_min[i], q_max[i]
        continuous = not (math.isfinite(lo) and math.isfinite(hi))
        # Next origin in this link's frame, for the shape of this link.
        nxt = _fixed_part(r) @ (_rz(rows[i + 1].offset) if i + 1 < len(rows) else chain.tool)
        vis = _segment_visual(nxt[:3, 3], radius, orange if i % 2 else grey)
        out.append(_link(child, vis))
        jtype = "continuous" if continuous else "revolute"
        limit = (
            f'<limit effort="100" velocity="{qdot_max[i]:.6g}"/>'
            if continuous
            else f'<limit lower="{lo:.12g}" upper="{hi:.12g}" effort="100" velocity="{qdot_max[i]:.6g}"/>'
        )
        out.append(
            f'  <joint name="joint_{i + 1}" type="{jtype}">\n    <parent link="{parent}"/><child link="{child}"/>\n'
            f'    {_origin(parent_to_joint)}<axis xyz="0 0 {r.sign:g}"/>{limit}\n  </joint>\n'
        )
        parent = child
        parent_to_joint = _fixed_part(r) @ (_rz(rows[i + 1].offset) if i + 1 < len(rows) else np.eye(4))
    if flange is not None:
        out.append(_link("flange", "", 0.1))
        out.append(
            f'  <joint name="flange_joint" type="fixed">\n    <parent link="{parent}"/><child link="flange"/>\n'
            f"    {_origin(parent_to_joint @ flange)}\n  </joint>\n"
        )
    out.append(_link("ee", "", 0.1))
    out.append(
        f'  <joint name="ee_joint" type="fixed">\n    <parent link="{parent}"/><child link="ee"/>\n'
        f"    {_origin(parent_to_joint @ chain.tool)}\n  </joint>\n"
    )
    cam_vis = (
        '<visual><origin xyz="0 0 -0.02" rpy="0 0 0"/><geometry><box size="0.04 0.04 0.04"/></geometry>'
        '<material name="cam"><color rgba="0.1 0.1 0.1 1"/></material></visual>'
    )
    out.append(_link("camera", cam_vis, 0.05))
    out.append(
        '  <joint name="camera_joint" type="fixed">\n    <parent link="ee"/><child link="camera"/>\n'
        f"    {_origin(eMc)}\n  </joint>\n"
    )
    out.append("</robot>\n")
    return "".join(out)


def generate_all() -> dict[str, str]:
    from drivers import jaco2, viper850

    return {"viper850.urdf": viper850.urdf_text(), "jaco2.urdf": jaco2.urdf_text()}


def main() -> None:
    URDF_DIR.mkdir(exist_ok=True)
    for fname, text in generate_all().items():
        (URDF_DIR / fname).write_text(text)
        print(f"wrote {URDF_DIR / fname}")


if __name__ == "__main__":
    main()
