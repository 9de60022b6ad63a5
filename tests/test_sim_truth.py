"""Float64 truth (issue 13.1): the simulated camera pose is the kinematic model's, PyBullet agrees to float32.

PyBullet's getLinkState returns float32 numbers: a 1e-10 rad joint move is below
its resolution (the camera sits ~1 m from the base, float32 spacing there is
~6e-8 m). The simulator's truth is therefore the float64 model; these tests
check that a 1e-10 rad move of each joint changes the simulated camera pose by
the model's first-order amount (from eJe, not from another FK call), and that
the PyBullet scene still agrees with the model within float32 precision.
"""

from __future__ import annotations

import numpy as np
import pytest

from drivers.models import MODEL_NAMES, SIM_DRIVER_MODELS
from drivers.sim import make_sim
from spjctl.config import load_config

SIMS = {m: d for d, m in SIM_DRIVER_MODELS.items()}
DQ = 1e-10


def _vee_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation within ~1e-9 rad of identity (first order is exact here)."""
    W = (R - R.T) / 2
    return np.array([W[2, 1], W[0, 2], W[1, 0]])


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_a_1e_10_rad_move_of_each_joint_moves_the_camera_by_the_models_amount(model: str) -> None:
    cfg = load_config(None, [f"driver={SIMS[model]}", "record.enabled=false"])
    drv = make_sim(cfg)
    try:
        q = drv.q.copy()
        fMc0 = drv.read().fMc_true
        J = drv.eJe(q)  # (v, w) of e in e
        fRe = drv.model.chain.fMe(q)[:3, :3]
        p_ec = fRe @ drv.model.eMc[:3, 3]  # camera origin from e, base frame
        for i in range(drv.info.n_joints):
            qdot = np.zeros(drv.info.n_joints)
            qdot[i] = DQ / drv.dt
            drv.q = q.copy()
            drv.write(qdot)
            fMc1 = drv.read().fMc_true
            v, w = fRe @ J[:3, i] * DQ, fRe @ J[3:, i] * DQ
            want = np.concatenate((v + np.cross(w, p_ec), w))
            got = np.concatenate((fMc1[:3, 3] - fMc0[:3, 3], _vee_log(fMc1[:3, :3] @ fMc0[:3, :3].T)))
            assert np.linalg.norm(want) > 1e-12, (model, i)
            rel = np.linalg.norm(got - want) / np.linalg.norm(want)
            assert rel < 1e-3, (model, i, rel)
    finally:
        drv.close()


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_the_pybullet_scene_agrees_with_the_model_to_float32(model: str) -> None:
    cfg = load_config(None, [f"driver={SIMS[model]}", "record.enabled=false"])
    drv = make_sim(cfg)
    rng = np.random.default_rng(4)
    try:
        lo, hi = drv.info.q_min, drv.info.q_max
        worst = 0.0
        for _ in range(10):
            drv.write(rng.uniform(-0.5, 0.5, drv.info.n_joints))
            drv.q = np.clip(drv.q, lo, hi)
            obs = drv.read()
            P = drv.scene_link_pose("camera")  # the arm follows q before PyBullet is asked
            worst = max(worst, float(np.abs(P - obs.fMc_true).max()))
        assert worst < 2e-6  # float32: ~6e-8 relative, a few ulp of metre-size numbers
        assert drv.arm.get_q() == pytest.approx(drv.q, abs=1e-6)
    finally:
        drv.close()


def test_the_target_is_placed_from_the_float64_pose() -> None:
    cfg = load_config(None, ["record.enabled=false"])
    drv = make_sim(cfg)
    try:
        np.testing.assert_allclose(drv.fMo, drv.model.fMc(drv.model.q0) @ drv.target.cMo0, rtol=0, atol=1e-15)
        np.testing.assert_allclose(drv.read().cMo_true, drv.target.cMo0, atol=1e-15)
    finally:
        drv.close()


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_one_pass_pose_and_jacobian_equal_the_readable_ones(model: str) -> None:
    cfg = load_config(None, [f"driver={SIMS[model]}", "record.enabled=false"])
    drv = make_sim(cfg)
    rng = np.random.default_rng(2)
    try:
        for _ in range(5):
            q = drv.model.q0 + rng.uniform(-0.3, 0.3, drv.info.n_joints)
            fMe, J = drv.model.chain.fMe_eJe(q)
            np.testing.assert_allclose(fMe, drv.model.chain.fMe(q), rtol=0, atol=1e-15)
            fJe = drv.model.chain.fJe(q)
            eRf = fMe[:3, :3].T
            np.testing.assert_allclose(J, np.vstack((eRf @ fJe[:3], eRf @ fJe[3:])), rtol=0, atol=1e-14)
            # The driver's eJe after a read is the one of the observed q, and a fresh array.
            drv.q = q
            obs = drv.read()
            J1 = drv.eJe(obs.q)
            np.testing.assert_array_equal(J1, J)
            J1[:] = 0.0
            np.testing.assert_array_equal(drv.eJe(obs.q), J)
            np.testing.assert_array_equal(drv.eJe(obs.q + 1e-3), drv.model.chain.eJe(obs.q + 1e-3))
    finally:
        drv.close()
