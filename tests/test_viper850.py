"""Viper850 model: URDF vs DH, eJe vs finite differences, SPEC's reference values."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.models import viper850
from drivers.sim import PyBulletArm
from drivers.urdf_gen import URDF_DIR, urdf_text
from spjctl.geometry import inv_h, twist_transform


def random_configs(n: int, seed: int = 0) -> np.ndarray:
    lo, hi = viper850.joint_limits("hardware")
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 6))


def test_committed_urdf_is_the_generated_one() -> None:
    assert (URDF_DIR / "viper850.urdf").read_text() == urdf_text(viper850.MODEL)


def test_urdf_forward_kinematics_equals_dh_model() -> None:
    arm = PyBulletArm(URDF_DIR / "viper850.urdf")
    try:
        worst_t = worst_r = 0.0
        for q in random_configs(100):
            arm.set_q(q)
            for link, M in (("ee", viper850.CHAIN.fMe(q)), ("camera", viper850.CHAIN.fMe(q) @ viper850.EMC)):
                P = arm.link_pose(link)
                worst_t = max(worst_t, float(np.linalg.norm(P[:3, 3] - M[:3, 3])))
                worst_r = max(worst_r, float(np.abs(P[:3, :3] - M[:3, :3]).max()))
        assert worst_t < 1e-6
        assert worst_r < 1e-6
    finally:
        arm.close()


def test_flange_position_at_zero() -> None:
    # SPEC section 3: at q = 0 the (mechanical) flange is at (0.35, 0, 0.82) m.
    arm = PyBulletArm(URDF_DIR / "viper850.urdf")
    try:
        arm.set_q(np.zeros(6))
        np.testing.assert_allclose(arm.link_pose("flange")[:3, 3], [0.35, 0.0, 0.82], atol=1e-9)
    finally:
        arm.close()


def _fd_eJe(q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """eJe by central differences of fMe: v = eRf dp/dq, [w]x = eRf dR/dq."""
    fMe = viper850.CHAIN.fMe(q)
    eRf = fMe[:3, :3].T
    J = np.zeros((6, q.size))
    for i in range(q.size):
        dq = np.zeros(q.size)
        dq[i] = h
        Mp, Mm = viper850.CHAIN.fMe(q + dq), viper850.CHAIN.fMe(q - dq)
        J[:3, i] = eRf @ (Mp[:3, 3] - Mm[:3, 3]) / (2 * h)
        W = eRf @ (Mp[:3, :3] - Mm[:3, :3]) / (2 * h)
        J[3:, i] = [W[2, 1], W[0, 2], W[1, 0]]
    return J


def test_eJe_equals_finite_differences() -> None:
    for q in random_configs(20, seed=1):
        np.testing.assert_allclose(viper850.CHAIN.eJe(q), _fd_eJe(q), atol=1e-8)


def test_reference_columns_at_q0() -> None:
    # SPEC: at q0, eJe's roll column is (0,0,0,0,0,1) and cVe's roll column is
    # (0.04556, 0.00194, 0.00015, -0.00237, -0.02246, 0.99974).
    eJe = viper850.CHAIN.eJe(viper850.Q0)
    np.testing.assert_allclose(eJe[:, 5], [0, 0, 0, 0, 0, 1], atol=1e-15)
    cVe = twist_transform(inv_h(viper850.EMC))
    np.testing.assert_allclose(
        cVe[:, 5], [0.04556, 0.00194, 0.00015, -0.00237, -0.02246, 0.99974], atol=6e-6
    )


@pytest.mark.parametrize("which", ["hardware", "simulator"])
def test_joint_limits_tables(which: str) -> None:
    lo, hi = viper850.joint_limits(which)
    assert np.all(lo < hi)
    assert np.all((viper850.Q0 >= lo) & (viper850.Q0 <= hi))
