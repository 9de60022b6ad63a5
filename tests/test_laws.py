"""Control laws against hand-derived cases (no simulator)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spjctl import laws
from spjctl.config import ConfigError, ControllerConfig
from spjctl.controller import SIGMA_FULL, SIGMA_RFM, Controller, make_gain
from spjctl.geometry import homogeneous, inv_h, rot_z, twist_transform
from spjctl.target import project, square_points

H = 0.045
P_O = square_points(H)
CDMO = homogeneous(t=np.array([0.0, 0.0, 1.0]))
S_STAR, Z_STAR = project(CDMO, P_O)
I6 = np.eye(6)


def rotated(theta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features after rotating the target by theta about the optical axis."""
    cMo = homogeneous(rot_z(theta)) @ CDMO
    s, Z = project(cMo, P_O)
    return s, Z, cMo


@pytest.mark.parametrize(("deg", "expected"), [(140, 2.75), (165, 7.60), (175, 22.9), (90, 1.0)])
def test_esm_first_command_is_pure_roll_2_lambda_tan_half(deg: float, expected: float) -> None:
    # Camera-twist control (cVe = eJe = I): the ESM command for a pure optical-axis
    # rotation theta is a pure roll of 2 lambda tan(theta/2) (SPEC section 2).
    lam = 0.5
    s, Z, _ = rotated(math.radians(deg))
    e = laws.feature_error(s, S_STAR)
    L = laws.interaction_matrix(s, Z)
    L_star = laws.interaction_matrix(S_STAR, Z_STAR)
    v = laws.esm(e, L, L_star, I6, I6, lam).qdot
    roll = 2 * lam * math.tan(math.radians(deg) / 2)
    # The target turned by +theta, so the camera must turn by +theta too.
    np.testing.assert_allclose(v, [0, 0, 0, 0, 0, roll], atol=1e-9 * max(1.0, roll))
    assert v[5] == pytest.approx(expected, rel=5e-3)  # the law's own output against the hand table


def test_interaction_matrix_matches_finite_difference_of_projection() -> None:
    rng = np.random.default_rng(3)
    cMo = homogeneous(rot_z(0.3), np.array([0.05, -0.02, 0.8]))
    s0, Z0 = project(cMo, P_O)
    L = laws.interaction_matrix(s0, Z0)
    for _ in range(5):
        v = rng.normal(size=6)
        h = 1e-7
        # Camera moves with twist v for h seconds: c'Mc = exp(-[v] h) ~ I - [v]h.
        dM = np.eye(4)
        dM[:3, :3] -= h * np.array([[0, -v[5], v[4]], [v[5], 0, -v[3]], [-v[4], v[3], 0]])
        dM[:3, 3] = -h * v[:3]
        s1, _ = project(dM @ cMo, P_O)
        np.testing.assert_allclose((s1 - s0).reshape(-1) / h, L @ v, atol=1e-5)


def test_pinv_drops_small_singular_values_and_reports_kept_condition() -> None:
    J = np.diag([10.0, 2.0, 1e-8])
    p = laws.pinv(J)
    assert p.rank == 2
    assert p.cond == pytest.approx(5.0)
    np.testing.assert_allclose(p.J_pinv, np.diag([0.1, 0.5, 0.0]))


def _viper_q0():
    from drivers.models.viper850 import CHAIN, EMC, Q0

    return CHAIN.eJe(Q0), twist_transform(inv_h(EMC))


@pytest.mark.parametrize("deg", [90, 140, 179, 180])
def test_J_sp_in_roll_first_mode_has_condition_number_one(deg: float) -> None:
    _eJe, cVe = _viper_q0()
    s, Z, _ = rotated(math.radians(deg))
    L, L_star = laws.interaction_matrix(s, Z), laws.interaction_matrix(S_STAR, Z_STAR)
    J_p = laws.part_jacobian(6, [(5, 5, 1.0)])
    J_sp = laws.switched_part_jacobian(L, L_star, cVe, J_p)
    p = laws.pinv(J_sp)
    assert p.rank == 1
    assert p.cond == 1.0
    # Only the roll joint moves.
    out = laws.spj(laws.feature_error(s, S_STAR), L, L_star, cVe, J_p, 0.5)
    assert np.count_nonzero(out.qdot[:5]) == 0


def test_joint_speed_is_inversely_proportional_to_alpha() -> None:
    # J_sp is linear in alpha, so J_sp^+ e scales as 1/alpha (Table 2: v alpha ~ const).
    _eJe, cVe = _viper_q0()
    s, Z, _ = rotated(math.radians(165))
    e = laws.feature_error(s, S_STAR)
    L, L_star = laws.interaction_matrix(s, Z), laws.interaction_matrix(S_STAR, Z_STAR)
    v1 = laws.spj(e, L, L_star, cVe, laws.part_jacobian(6, [(5, 5, 1.0)]), 1.0).qdot[5]
    for alpha in (0.75, 1.5, 2.0):
        va = laws.spj(e, L, L_star, cVe, laws.part_jacobian(6, [(5, 5, alpha)]), 1.0).qdot[5]
        assert va * alpha == pytest.approx(v1, rel=1e-12)


def test_mesm_equals_esm_when_T_is_identity() -> None:
    eJe, cVe = _viper_q0()
    s, Z, _cMo = rotated(math.radians(60))
    e = laws.feature_error(s, S_STAR)
    L, L_star = laws.interaction_matrix(s, Z), laws.interaction_matrix(S_STAR, Z_STAR)
    a = laws.esm(e, L, L_star, cVe, eJe, 0.5)
    b = laws.mesm(e, L, L_star, np.eye(6), cVe, eJe, 0.5)
    np.testing.assert_allclose(b.qdot, a.qdot, rtol=0, atol=1e-14)
    # And T of MESM is the identity at the desired pose.
    np.testing.assert_allclose(laws.mesm_T(CDMO, CDMO), np.eye(6), atol=1e-15)


def test_mesm_T_is_twist_transform_of_desired_to_current() -> None:
    _, _, cMo = rotated(math.radians(30))
    T = laws.mesm_T(CDMO, cMo)
    cMcd = cMo @ inv_h(CDMO)
    np.testing.assert_allclose(T[:3, :3], cMcd[:3, :3])
    np.testing.assert_allclose(T[3:, 3:], cMcd[:3, :3])


def test_adaptive_gain_limits_and_slope() -> None:
    lam0, lam_inf, slope0 = 3.0, 0.3, 10.0
    assert laws.adaptive_gain(0.0, lam0, lam_inf, slope0) == pytest.approx(lam0)
    assert laws.adaptive_gain(1e6, lam0, lam_inf, slope0) == pytest.approx(lam_inf)
    h = 1e-7
    slope = (laws.adaptive_gain(h, lam0, lam_inf, slope0) - lam0) / h
    assert slope == pytest.approx(-slope0, rel=1e-5)


def test_gain_input_readings() -> None:
    from spjctl.config import GainConfig

    e = np.array([0.1, -0.2])
    u = np.array([1.0, -3.0])
    for which, x in (("feature_error", 0.2), ("joint_command", 3.0), ("visp", 6.0)):
        g = make_gain(GainConfig(kind="adaptive", input=which))
        assert g(e, u, 2.0) == pytest.approx(laws.adaptive_gain(x, 3.0, 0.3, 10.0))


def test_saturation_scales_whole_vector_per_joint_limits() -> None:
    qdot = np.array([0.35, -1.4, 0.7])
    out = laws.saturate(qdot, np.array([0.7, 0.7, 1.4]))
    np.testing.assert_allclose(out, qdot / 2.0)  # joint 2 is the binding one (1.4 / 0.7)
    within = np.array([0.1, 0.2, 0.3])
    assert laws.saturate(within, np.full(3, 0.7)) is within


def test_mjp_is_mean_of_pseudo_inverses() -> None:
    eJe, cVe = _viper_q0()
    s, Z, _ = rotated(math.radians(45))
    e = laws.feature_error(s, S_STAR)
    L, L_star = laws.interaction_matrix(s, Z), laws.interaction_matrix(S_STAR, Z_STAR)
    a = laws.jpc_current(e, L, cVe, eJe, 1.0).qdot
    b = laws.jpc_desired(e, L_star, cVe, eJe, 1.0).qdot
    np.testing.assert_allclose(laws.mjp(e, L, L_star, cVe, eJe, 1.0).qdot, 0.5 * (a + b), atol=1e-14)


def _controller(**kw) -> Controller:
    from drivers.models.viper850 import EMC

    return Controller(ControllerConfig(**kw), S_STAR, Z_STAR, CDMO, EMC, 6, 5)


def test_switching_latched_and_hysteresis() -> None:
    eJe, _ = _viper_q0()
    for mode in ("latched", "hysteresis"):
        c = _controller(law="spjasm", switching=mode, epsilon_deg=45, hysteresis_deg=5)
        seq = []
        for deg in (120, 60, 44, 48, 52, 30):
            s, Z, cMo = rotated(math.radians(deg))
            seq.append(c.step(s, Z, cMo, eJe).sigma)
        R, F = SIGMA_RFM, SIGMA_FULL
        if mode == "latched":
            assert seq == [R, R, F, F, F, F]
        else:  # back to RFM only beyond epsilon + hysteresis (50 deg)
            assert seq == [R, R, F, F, R, F]


def test_exact_180_is_an_equilibrium_without_tie_break() -> None:
    # a.e = 0 by symmetry: the plain law commands (numerically) nothing.
    eJe, _ = _viper_q0()
    s, Z, cMo = rotated(math.pi)
    c = _controller(law="spjasm", tie_break={"kappa": 0.0})
    out = c.step(s, Z, cMo, eJe)
    assert out.sigma == SIGMA_RFM and np.max(np.abs(out.qdot)) < 1e-12


def test_tie_break_leaves_180_deterministically_in_configured_direction() -> None:
    eJe, cVe = _viper_q0()
    s, Z, cMo = rotated(math.pi)
    outs = []
    for direction in (1, -1):
        c = _controller(law="spjasm", tie_break={"kappa": 0.05, "direction": direction})
        out = c.step(s, Z, cMo, eJe)
        assert out.tie_break
        # Camera roll rate produced by the command has the configured sign.
        w_cam = (cVe @ eJe @ out.qdot)[5]
        assert np.sign(w_cam) == direction
        outs.append(out.qdot)
    np.testing.assert_array_equal(outs[0], -outs[1])
    # Floor magnitude: kappa |e| / |a|, times 2 lambda(x) with x = that command.
    e = laws.feature_error(s, S_STAR)
    a = laws.switched_part_jacobian(
        laws.interaction_matrix(s, Z), laws.interaction_matrix(S_STAR, Z_STAR), cVe, laws.part_jacobian(6, [(5, 5, 1)])
    )[:, 5]
    u = 0.05 * np.linalg.norm(e) / np.linalg.norm(a)
    lam = laws.adaptive_gain(u, 3.0, 0.3, 10.0)
    assert abs(outs[0][5]) == pytest.approx(2 * lam * u, rel=1e-12)


def test_tie_break_inactive_away_from_the_equilibrium() -> None:
    eJe, _cVe = _viper_q0()
    s, Z, cMo = rotated(math.radians(120))
    on = _controller(law="spjasm").step(s, Z, cMo, eJe)
    off = _controller(law="spjasm", tie_break={"kappa": 0.0}).step(s, Z, cMo, eJe)
    assert not on.tie_break
    np.testing.assert_array_equal(on.qdot, off.qdot)


@pytest.mark.parametrize("law", ["esm", "mjp", "mesm", "jpc_current", "jpc_desired", "spjesm"])
def test_every_law_reduces_a_small_error(law: str) -> None:
    # One small step along any law's command must reduce |e| (descent direction).
    eJe, cVe = _viper_q0()
    gain = {"kind": "constant", "lam": 0.5} if law != "spjasm" else {}
    c = _controller(law=law, gain=gain, epsilon_deg=20)
    s, Z, cMo = rotated(math.radians(10))
    out = c.step(s, Z, cMo, eJe)
    v = cVe @ eJe @ out.qdot
    L = laws.interaction_matrix(s, Z)
    e = laws.feature_error(s, S_STAR)
    assert e @ (L @ v) < 0


def test_part_jacobian_with_the_wrong_roll_sign_is_refused() -> None:
    eJe, _ = _viper_q0()
    s, Z, cMo = rotated(math.radians(120))
    # Joint 6 turns the camera about +z; an entry of -1 claims -z.
    c = _controller(law="spjasm", part_jacobian=[{"joint": 6, "axis": "wz", "value": -1.0}])
    with pytest.raises(ConfigError, match=r"part_jacobian.*flip its sign"):
        c.step(s, Z, cMo, eJe)
    ok = _controller(law="spjasm", alpha=2.0)
    assert ok.step(s, Z, cMo, eJe).sigma == SIGMA_RFM
