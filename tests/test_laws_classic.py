"""The Table 10 laws (spjctl.laws_classic) against hand-derived cases.

Oracles: finite differences of each feature over a camera motion (the
interaction matrices), OpenCV's Rodrigues (theta-u), the geometry of a pure
optical-axis rotation (the image of the square turns rigidly: the polar and
partitioned errors are pure roll), and PBVS's straight line.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from drivers.models.viper850 import CHAIN as VIPER_CHAIN
from drivers.models.viper850 import EMC as VIPER_EMC
from drivers.models.viper850 import Q0 as VIPER_Q0
from spjctl import laws_classic as lc
from spjctl.classic_task import CLASSIC_LAWS
from spjctl.config import ConfigError, ControllerConfig, load_config
from spjctl.controller import Controller
from spjctl.geometry import (
    homogeneous,
    inv_h,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle,
    skew,
    translation,
    twist_transform,
)
from spjctl.target import project, square_points

H = 0.045
P_O = square_points(H)
CDMO = translation(0.0, 0.0, 1.0)
S_STAR, Z_STAR = project(CDMO, P_O)
I6 = np.eye(6)
LAM = 0.5

ALL_LAWS = {
    "jpc_current": {"law": "jpc_current", "gain": {"kind": "constant", "lam": LAM}},
    "jpc_desired": {"law": "jpc_desired", "gain": {"kind": "constant", "lam": LAM}},
    "esm": {"law": "esm", "gain": {"kind": "constant", "lam": LAM}},
    "mjp": {"law": "mjp", "gain": {"kind": "constant", "lam": LAM}},
    "mesm": {"law": "mesm", "gain": {"kind": "constant", "lam": LAM}},
    "spjesm": {"law": "spjesm", "gain": {"kind": "constant", "lam": LAM}},
    "spjasm": {"law": "spjasm"},
    **{name: {"law": name, "gain": {"kind": "constant", "lam": LAM}} for name in sorted(CLASSIC_LAWS)},
}


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """exp of the twist xi = (v, w) (closed form)."""
    v, w = xi[:3], xi[3:]
    th = float(np.linalg.norm(w))
    W = skew(w)
    if th < 1e-12:
        return homogeneous(np.eye(3) + W, v + 0.5 * W @ v)
    A, B, C = math.sin(th) / th, (1 - math.cos(th)) / th**2, (th - math.sin(th)) / th**3
    R = np.eye(3) + A * W + B * W @ W
    V = np.eye(3) + B * W + C * W @ W
    return homogeneous(R, V @ v)


def moved(cMo: np.ndarray, xi: np.ndarray, h: float) -> np.ndarray:
    """Target pose after the camera moves with twist xi (camera frame) for time h."""
    return se3_exp(-h * xi) @ cMo


def random_poses(n: int, seed: int = 7) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        R = rot_z(rng.uniform(-math.pi, math.pi)) @ rot_x(rng.uniform(-0.5, 0.5)) @ rot_y(rng.uniform(-0.5, 0.5))
        t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.6, 1.4)])
        out.append(homogeneous(R, t))
    return out


def fd_check(feature, interaction, cMo: np.ndarray, h: float = 1e-6, tol: float = 2e-7) -> None:
    """Central differences of feature(cMo) along each camera twist axis equal interaction(cMo)'s columns."""
    L = interaction(cMo)
    num = np.empty_like(L)
    for j in range(6):
        xi = np.zeros(6)
        xi[j] = 1.0
        num[:, j] = (feature(moved(cMo, xi, h)) - feature(moved(cMo, xi, -h))) / (2 * h)
    np.testing.assert_allclose(L, num, atol=tol * max(1.0, float(np.abs(L).max())), rtol=0)


# --- theta-u ------------------------------------------------------------------------------------


def test_theta_u_recovers_the_rotation_vector_up_to_pi() -> None:
    """R built from theta*u by OpenCV's Rodrigues; the log gives theta*u back, near 0 and pi too.

    (OpenCV's inverse is no oracle there: measured, it returns 0 at 1e-9 rad and flips u at pi - 1e-6.)
    """
    rng = np.random.default_rng(3)
    for angle in (0.0, 1e-9, 0.3, 2.0, 3.0, math.pi - 1e-6, math.pi - 1e-9):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        R, _ = cv2.Rodrigues(angle * u)
        np.testing.assert_allclose(lc.theta_u(R), angle * u, atol=1e-9, rtol=0)


def test_theta_u_at_exactly_pi_about_z() -> None:
    tu = lc.theta_u(rot_z(math.pi))
    assert abs(abs(tu[2]) - math.pi) < 1e-15 and abs(tu[0]) < 1e-15 and abs(tu[1]) < 1e-15
    # Either sign is the same rotation; the result is a valid angle-axis of R.
    np.testing.assert_allclose(cv2.Rodrigues(tu)[0], rot_z(math.pi), atol=1e-15)


def test_wrap_angle_half_open_interval() -> None:
    assert lc.wrap_angle(math.pi) == math.pi
    assert lc.wrap_angle(-math.pi) == math.pi
    assert lc.wrap_angle(1.5 * math.pi) == pytest.approx(-0.5 * math.pi, abs=1e-15)
    assert lc.wrap_angle(-1.5 * math.pi) == pytest.approx(0.5 * math.pi, abs=1e-15)
    assert lc.wrap_angle(0.25) == 0.25


# --- interaction matrices by finite differences -----------------------------------------------


@pytest.mark.parametrize("cMo", random_poses(6))
def test_pbvs_interaction_finite_differences(cMo: np.ndarray) -> None:
    def f(M: np.ndarray) -> np.ndarray:
        return lc.pbvs_error(CDMO @ inv_h(M))

    fd_check(f, lambda M: lc.pbvs_interaction(CDMO @ inv_h(M), f(M)[3:]), cMo)


@pytest.mark.parametrize("cMo", random_poses(6, seed=8))
def test_two_half_interaction_finite_differences(cMo: np.ndarray) -> None:
    p_star = lc.image_centre(S_STAR)

    def f(M: np.ndarray) -> np.ndarray:
        s, Z = project(M, P_O)
        return lc.two_half_error(
            lc.image_centre(s), float(Z.mean()), p_star, 1.0, lc.theta_u(CDMO[:3, :3] @ M[:3, :3].T)
        )

    def L(M: np.ndarray) -> np.ndarray:
        s, Z = project(M, P_O)
        return lc.two_half_interaction(lc.image_centre(s), float(Z.mean()), f(M)[3:])

    fd_check(f, L, cMo)
    # the image centre is the projection of the target origin, its depth the corners' mean
    s, Z = project(cMo, P_O)
    np.testing.assert_allclose(lc.image_centre(s), cMo[:2, 3] / cMo[2, 3], atol=1e-14)
    assert float(Z.mean()) == pytest.approx(cMo[2, 3], abs=1e-14)


@pytest.mark.parametrize("cMo", random_poses(6, seed=9))
def test_polar_interaction_finite_differences(cMo: np.ndarray) -> None:
    fd_check(
        lambda M: lc.polar_features(project(M, P_O)[0]).reshape(-1),
        lambda M: lc.polar_interaction(*project(M, P_O)),
        cMo,
    )


@pytest.mark.parametrize("cMo", random_poses(6, seed=10))
def test_partitioned_interaction_finite_differences(cMo: np.ndarray) -> None:
    def f(M: np.ndarray) -> np.ndarray:
        th, sg = lc.partitioned_features(project(M, P_O)[0])
        return np.array([th, math.log(sg)])

    fd_check(f, lambda M: lc.partitioned_interaction(*project(M, P_O)), cMo)


def test_partitioned_signs_fronto_parallel() -> None:
    """A camera roll turns the image the other way; moving forward grows sqrt(area) by 1/Z."""
    L = lc.partitioned_interaction(*project(homogeneous(rot_z(0.7)) @ CDMO, P_O))
    assert L[0, 5] == pytest.approx(-1.0, abs=1e-12)
    assert L[1, 2] == pytest.approx(1.0, abs=1e-12)  # Z = 1 m


# --- pure rotation about the optical axis ---------------------------------------------------------


def _viper_arm() -> tuple[np.ndarray, np.ndarray]:
    return twist_transform(inv_h(VIPER_EMC)), VIPER_CHAIN.eJe(VIPER_Q0)


@pytest.mark.parametrize("roll_deg", [30.0, 90.0, 140.0, 179.0])
@pytest.mark.parametrize("arm", ["free", "viper850"])
def test_pure_rotation_is_commanded_as_pure_roll(roll_deg: float, arm: str) -> None:
    cVe, eJe = (I6, I6) if arm == "free" else _viper_arm()
    th = math.radians(roll_deg)
    cMo = homogeneous(rot_z(th)) @ CDMO
    s, Z = project(cMo, P_O)
    cdMc = CDMO @ inv_h(cMo)
    outs = {
        "ibvs_cylindrical": lc.ibvs_cylindrical(s, Z, S_STAR, cVe, eJe, LAM),
        "ibvs_partitioned": lc.ibvs_partitioned(s, Z, S_STAR, cVe, eJe, LAM),
        "ibvs_2half": lc.ibvs_2half(
            lc.image_centre(s), float(Z.mean()), lc.image_centre(S_STAR), 1.0, cdMc[:3, :3], cVe, eJe, LAM
        ),
        "pbvs": lc.pbvs(cdMc, cVe, eJe, LAM),
    }
    for name, out in outs.items():
        v = cVe @ eJe @ out.qdot  # the camera twist the joints produce
        # the image (and the camera) turns back by theta: wz = +lambda theta
        assert v[5] == pytest.approx(LAM * th, rel=1e-9), name
        if name in ("ibvs_cylindrical", "ibvs_partitioned"):
            assert np.max(np.abs(v[:5])) < 1e-12, (name, v)
        else:  # 2 1/2 D and PBVS: no translation
            assert np.max(np.abs(v[:3])) < 1e-12, (name, v)


# --- PBVS's straight line -----------------------------------------------------------------------


def test_pbvs_centre_velocity_points_at_the_goal_on_the_arm() -> None:
    """On the Viper850's Jacobian, the commanded camera centre velocity in the desired frame is -lambda cd t c."""
    cVe = twist_transform(inv_h(VIPER_EMC))
    rng = np.random.default_rng(5)
    for cMo in random_poses(8, seed=11):
        q = VIPER_Q0 + rng.uniform(-0.3, 0.3, size=6)
        eJe = VIPER_CHAIN.eJe(q)
        cdMc = CDMO @ inv_h(cMo)
        out = lc.pbvs(cdMc, cVe, eJe, LAM)
        v = cVe @ eJe @ out.qdot
        np.testing.assert_allclose(cdMc[:3, :3] @ v[:3], -LAM * cdMc[:3, 3], atol=1e-12)


def test_pbvs_moves_the_camera_centre_on_a_straight_line() -> None:
    """Exact pose, the centre's velocity held in the desired (fixed) frame over each period (a Cartesian
    stage carrying a wrist): the centre stays on the start-goal line within 1e-6 m while the attitude turns 140 deg."""
    cMo = homogeneous(rot_z(math.radians(140.0))) @ translation(0.1, -0.1, 0.2) @ CDMO @ homogeneous(rot_y(0.3))
    cdMc = CDMO @ inv_h(cMo)
    p0 = cdMc[:3, 3].copy()
    u = p0 / np.linalg.norm(p0)
    dt, worst = 0.04, 0.0
    for _ in range(400):
        v = lc.pbvs(cdMc, I6, I6, LAM).qdot
        R = cdMc[:3, :3]
        t = cdMc[:3, 3] + dt * (R @ v[:3])
        R = R @ cv2.Rodrigues(dt * v[3:])[0]
        cdMc = homogeneous(R, t)
        worst = max(worst, float(np.linalg.norm(t - (t @ u) * u)))
    assert worst < 1e-6
    assert np.linalg.norm(cdMc[:3, 3]) < 1e-3 * np.linalg.norm(p0)  # it got there
    assert rotation_angle(cdMc[:3, :3]) < 1e-3


# --- zero at the goal, every law ----------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(ALL_LAWS))
def test_every_law_commands_zero_at_the_goal(name: str) -> None:
    cfg = ControllerConfig.model_validate(ALL_LAWS[name])
    ctrl = Controller(cfg, S_STAR, Z_STAR, CDMO, VIPER_EMC, 6, 5)
    out = ctrl.step(S_STAR, Z_STAR, CDMO.copy(), VIPER_CHAIN.eJe(VIPER_Q0))
    assert out.err_norm == 0.0
    assert np.all(out.qdot == 0.0), (name, out.qdot)


# --- switched IBVS/PBVS -------------------------------------------------------------------------


def test_hybrid_switch_rule_by_hand() -> None:
    # PBVS runs; IBVS's V at the last switch was 1.0; gamma 2: 2.0 is still allowed, 2.1 is not.
    assert lc.hybrid_switch("pbvs", 2.0, 0.5, 1.0, 2.0) == ("pbvs", 1.0, False)
    assert lc.hybrid_switch("pbvs", 2.1, 0.5, 1.0, 2.0) == ("ibvs", 0.5, True)
    # IBVS runs with PBVS's bound 0.5: V_p 1.2 > 1.0 hands control back, bound = V_i now.
    assert lc.hybrid_switch("ibvs", 0.3, 1.2, 0.5, 2.0) == ("pbvs", 0.3, True)
    assert lc.hybrid_switch("ibvs", 0.3, 0.9, 0.5, 2.0) == ("ibvs", 0.5, False)


def test_hybrid_gamma_must_exceed_one() -> None:
    with pytest.raises(ConfigError, match=r"controller\.classic\.hybrid_gamma"):
        load_config(None, ["controller.law=hybrid_switched", "controller.classic.hybrid_gamma=1.0"])


def test_classic_laws_need_a_pose_estimate() -> None:
    for name in ("pbvs", "ibvs_2half", "hybrid_switched"):
        cfg = ControllerConfig.model_validate(ALL_LAWS[name])
        ctrl = Controller(cfg, S_STAR, Z_STAR, CDMO, VIPER_EMC, 6, 5)
        with pytest.raises(ValueError, match="pose estimate"):
            ctrl.step(S_STAR, Z_STAR, None, VIPER_CHAIN.eJe(VIPER_Q0))


@pytest.mark.parametrize("name", sorted(CLASSIC_LAWS))
def test_fast_path_runs_the_reference_for_classic_laws(name: str) -> None:
    cMo = random_poses(1, seed=12)[0]
    s, Z = project(cMo, P_O)
    eJe = VIPER_CHAIN.eJe(VIPER_Q0)
    outs = []
    for fast in (True, False):
        cfg = ControllerConfig.model_validate({**ALL_LAWS[name], "fast_path": fast})
        ctrl = Controller(cfg, S_STAR, Z_STAR, CDMO, VIPER_EMC, 6, 5)
        outs.append(ctrl.step(s, Z, cMo, eJe))
    assert np.array_equal(outs[0].qdot, outs[1].qdot) and outs[0].sigma == outs[1].sigma


def test_hybrid_start_mode_is_configurable_and_reset() -> None:
    cMo = random_poses(1, seed=13)[0]
    s, Z = project(cMo, P_O)
    eJe = VIPER_CHAIN.eJe(VIPER_Q0)
    for start, sigma in (("pbvs", 3), ("ibvs", 4)):
        cfg = ControllerConfig.model_validate({**ALL_LAWS["hybrid_switched"], "classic": {"hybrid_start": start}})
        ctrl = Controller(cfg, S_STAR, Z_STAR, CDMO, VIPER_EMC, 6, 5)
        first = ctrl.step(s, Z, cMo, eJe)
        assert first.sigma == sigma and first.mode == start
        ctrl.reset()
        again = ctrl.step(s, Z, cMo, eJe)
        assert np.array_equal(again.qdot, first.qdot)
