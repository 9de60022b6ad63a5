"""Write the URDF of a robot model (:class:`drivers.models.RobotModel`): simple shapes, exact kinematics.

The model is data; this module never imports a particular robot (only
:func:`main` walks the registry to regenerate the committed files:
``python -m drivers.urdf_gen``).

DH chains: URDF link ``link_i`` is DH frame i-1 turned by joint i (before the
link's d, a, alpha), so joint i+1's origin is Tz(d_i) Tx(a_i) Rx(alpha_i)
Rz(offset_{i+1}) and its axis is z times the row's sign. URDF chains (Kinova's
Gen3): the published joint origins, written as given. Either way a fixed
``ee`` joint carries the tool transform (link ``ee``, the end-effector frame e
of eJe and eMc) and a fixed ``camera`` joint carries eMc; a joint without
position limits is ``continuous``. Cylinders join consecutive joint origins.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from drivers.models.robot import RobotModel
from spjctl.geometry import rot_z, rpy_from_matrix
from spjctl.kinematics import DHChain, DHRow, URDFChain, dh_matrix

URDF_DIR = Path(__file__).parent / "urdf"


def _xyz_rpy(xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> str:
    return '<origin xyz="{:.17g} {:.17g} {:.17g}" rpy="{:.17g} {:.17g} {:.17g}"/>'.format(*xyz, *rpy)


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


def _limit(lo: float, hi: float, qdot_max: float) -> tuple[str, str]:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "continuous", f'<limit effort="100" velocity="{qdot_max:.6g}"/>'
    return "revolute", f'<limit lower="{lo:.12g}" upper="{hi:.12g}" effort="100" velocity="{qdot_max:.6g}"/>'


def urdf_chain_to_urdf(
    name: str,
    chain: URDFChain,
    q_min: np.ndarray,
    q_max: np.ndarray,
    qdot_max: np.ndarray,
    eMc: np.ndarray,
    radius: float = 0.04,
) -> str:
    """URDF text of a published joint chain: origins as given, ``ee`` = chain.tool, ``camera`` = eMc."""
    out = [f'<?xml version="1.0"?>\n<robot name="{name}">\n', _link("base_link", "", 0.0)]
    grey, orange = "0.6 0.6 0.65 1", "0.95 0.55 0.1 1"
    parent = "base_link"
    for i, j in enumerate(chain.joints):
        child = f"link_{i + 1}"
        nxt = chain.joints[i + 1].origin if i + 1 < chain.n else chain.tool
        out.append(_link(child, _segment_visual(nxt[:3, 3], radius, orange if i % 2 else grey)))
        jtype, limit = _limit(q_min[i], q_max[i], qdot_max[i])
        out.append(
            f'  <joint name="joint_{i + 1}" type="{jtype}">\n    <parent link="{parent}"/><child link="{child}"/>\n'
            f'    {_xyz_rpy(j.xyz, j.rpy)}<axis xyz="0 0 {j.axis_sign:g}"/>{limit}\n  </joint>\n'
        )
        parent = child
    out.append(_tail(parent, chain.tool, eMc))
    return "".join(out)


def _tail(parent: str, tool: np.ndarray, eMc: np.ndarray) -> str:
    cam_vis = (
        '<visual><origin xyz="0 0 -0.02" rpy="0 0 0"/><geometry><box size="0.04 0.04 0.04"/></geometry>'
        '<material name="cam"><color rgba="0.1 0.1 0.1 1"/></material></visual>'
    )
    return (
        _link("ee", "", 0.1)
        + f'  <joint name="ee_joint" type="fixed">\n    <parent link="{parent}"/><child link="ee"/>\n'
        f"    {_origin(tool)}\n  </joint>\n"
        + _link("camera", cam_vis, 0.05)
        + '  <joint name="camera_joint" type="fixed">\n    <parent link="ee"/><child link="camera"/>\n'
        f"    {_origin(eMc)}\n  </joint>\n"
        + "</robot>\n"
    )


def urdf_text(model: RobotModel) -> str:
    """The URDF of a model (hardware joint limits, the model's speeds)."""
    lo, hi = model.limits("hardware")
    if isinstance(model.chain, DHChain):
        return dh_to_urdf(
            model.name, model.chain, lo, hi, model.qdot_max, model.eMc, radius=model.link_radius, flange=model.flange
        )
    return urdf_chain_to_urdf(model.name, model.chain, lo, hi, model.qdot_max, model.eMc, radius=model.link_radius)


def urdf_path(model: RobotModel) -> Path:
    return URDF_DIR / model.urdf_file


def generate_all() -> dict[str, str]:
    from drivers.models import MODEL_NAMES, get_model

    return {get_model(n).urdf_file: urdf_text(get_model(n)) for n in MODEL_NAMES}


def main() -> None:
    URDF_DIR.mkdir(exist_ok=True)
    for fname, text in generate_all().items():
        (URDF_DIR / fname).write_text(text)
        print(f"wrote {URDF_DIR / fname}")


if __name__ == "__main__":
    main()
