"""The controller's switching (25)-(26) at its boundaries, on both paths (reference and fast).

The roll error delta is made exactly equal to epsilon (or epsilon + hysteresis) by building
the pose from matrix entries whose atan2 is that value in float64 (checked first).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.models.viper850 import CHAIN, EMC, Q0
from spjctl.config import ControllerConfig
from spjctl.controller import SIGMA_FULL, SIGMA_RFM, Controller, make_gain
from spjctl.geometry import homogeneous, rot_z
from spjctl.target import project, square_points

P_O = square_points(0.045)
CDMO = homogeneous(t=np.array([0.0, 0.0, 1.0]))
S_STAR, Z_STAR = project(CDMO, P_O)
EJE = CHAIN.eJe(Q0)


def ctrl(fast: bool, **kw: object) -> Controller:
    return Controller(ControllerConfig(fast_path=fast, **kw), S_STAR, Z_STAR, CDMO, EMC, 6, 5)


def at_roll(R2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features and pose with the target turned by the 2x2 rotation block R2 about the optical axis."""
    R = np.eye(3)
    R[:2, :2] = R2
    cMo = homogeneous(R) @ CDMO
    s, Z = project(cMo, P_O)
    return s, Z, cMo


def exactly(deg: float, sign: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A pose whose roll error is exactly sign x radians(deg) (asserted), with its features."""
    want = sign * math.radians(deg)
    if deg == 45.0:  # cos = sin exactly: atan2(h, h) is pi/4 = radians(45) in float64
        h = math.sqrt(0.5)
        R2 = np.array([[h, sign * h], [-sign * h, h]])
    else:
        c, s = math.cos(want), math.sin(want)
        R2 = np.array([[c, s], [-s, c]])
    s_, Z, cMo = at_roll(R2)
    out = ctrl(False, law="esm").reference_step(s_, Z, cMo, EJE)
    assert out.delta == want, (out.delta, want)  # the precondition: delta is exactly epsilon
    return s_, Z, cMo, want


def rotated(deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cMo = homogeneous(rot_z(math.radians(deg))) @ CDMO
    s, Z = project(cMo, P_O)
    return s, Z, cMo


@pytest.mark.parametrize("fast", [False, True], ids=["reference", "fast"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_first_step_at_exactly_epsilon_is_the_full_law(fast: bool, sign: float) -> None:
    s, Z, cMo, delta = exactly(45.0, sign)
    c = ctrl(fast, law="spjasm", epsilon_deg=45.0)
    assert c.step(s, Z, cMo, EJE).sigma == SIGMA_FULL  # RFM only while |delta| > epsilon
    above = ctrl(fast, law="spjasm", epsilon_deg=math.degrees(abs(delta)) * (1 - 1e-12))
    assert above.step(s, Z, cMo, EJE).sigma == SIGMA_RFM


@pytest.mark.parametrize("fast", [False, True], ids=["reference", "fast"])
def test_rfm_hands_over_at_exactly_epsilon(fast: bool) -> None:
    c = ctrl(fast, law="spjasm", epsilon_deg=45.0)
    assert c.step(*rotated(120.0), EJE).sigma == SIGMA_RFM
    s, Z, cMo, _ = exactly(45.0)
    out = c.step(s, Z, cMo, EJE)
    assert out.sigma == SIGMA_FULL and out.mode == "full"
    # and the full law's command is ESM's (the same step with law=esm)
    esm = ctrl(fast, law="esm").step(s, Z, cMo, EJE)
    np.testing.assert_allclose(out.qdot, esm.qdot, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("fast", [False, True], ids=["reference", "fast"])
def test_hysteresis_boundary_is_epsilon_plus_hysteresis_exclusive(fast: bool) -> None:
    # epsilon 45 + hysteresis 5: back to RFM only when |delta| > 50 deg.
    c = ctrl(fast, law="spjasm", switching="hysteresis", epsilon_deg=45.0, hysteresis_deg=5.0)
    assert c.epsilon + c.hysteresis == math.radians(50.0)
    assert c.step(*rotated(30.0), EJE).sigma == SIGMA_FULL
    s, Z, cMo, _ = exactly(50.0)
    assert c.step(s, Z, cMo, EJE).sigma == SIGMA_FULL  # exactly at the band's edge: stays
    assert c.step(*rotated(50.001), EJE).sigma == SIGMA_RFM
    latched = ctrl(fast, law="spjasm", epsilon_deg=45.0, hysteresis_deg=5.0)
    latched.step(*rotated(30.0), EJE)
    assert latched.step(*rotated(170.0), EJE).sigma == SIGMA_FULL  # latched: never back


@pytest.mark.parametrize("fast", [False, True], ids=["reference", "fast"])
def test_no_pose_starts_in_rfm_then_keeps_the_mode(fast: bool) -> None:
    c = ctrl(fast, law="spjasm")
    s, Z, _ = rotated(120.0)
    out = c.step(s, Z, None, EJE)
    assert out.sigma == SIGMA_RFM and math.isnan(out.delta)
    c.step(*rotated(10.0), EJE)  # a pose again: full law
    assert c.step(s, Z, None, EJE).sigma == SIGMA_FULL  # no pose: keep what it was
    c.reset()
    assert c.step(s, Z, None, EJE).sigma == SIGMA_RFM


@pytest.mark.parametrize("fast", [False, True], ids=["reference", "fast"])
def test_non_switching_laws_report_sigma_zero(fast: bool) -> None:
    for law in ("esm", "mjp", "jpc_current", "jpc_desired", "mesm"):
        gain = {"kind": "constant", "lam": 0.5}
        out = ctrl(fast, law=law, gain=gain).step(*rotated(120.0), EJE)
        assert out.sigma == 0 and out.lam == 0.5, law


def test_gain_inputs() -> None:
    # (24) lambda(x) = (lam0 - lam_inf) exp(-slope0 x / (lam0 - lam_inf)) + lam_inf, with x from:
    e = np.array([0.1, -0.4])
    u = np.array([0.2, -0.05])

    def lam(x: float) -> float:
        return 2.7 * math.exp(-10.0 * x / 2.7) + 0.3

    for which, x in (("feature_error", 0.4), ("joint_command", 0.2), ("visp", 2.0 * 0.2)):
        g = make_gain(ControllerConfig(gain={"kind": "adaptive", "lam0": 3.0, "lam_inf": 0.3, "slope0": 10.0,
                                              "input": which}).gain)
        assert callable(g)
        assert g(e, u, 2.0) == pytest.approx(lam(x), rel=1e-12), which
    assert make_gain(ControllerConfig(law="esm", gain={"kind": "constant", "lam": 0.7}).gain) == 0.7


# -- construction, the part Jacobian check, classic laws ------------------------------------------------
def test_part_jacobian_joint_must_exist() -> None:
    ok = ctrl(False, law="spjasm", part_jacobian=[{"joint": 1, "axis": "wz", "value": 1.0},
                                                  {"joint": 6, "axis": "wz", "value": 1.0}])
    assert ok.J_p[5, 0] == 1.0 and ok.J_p[5, 5] == 1.0 and ok.tie_joint == 0  # the first roll entry
    with pytest.raises(ValueError) as e:
        ctrl(False, law="spjasm", part_jacobian=[{"joint": 7, "axis": "wz", "value": 1.0}])
    assert str(e.value) == "part_jacobian joint 7 outside 1..6"


@pytest.mark.parametrize("fast", [False, True], ids=["reference", "fast"])
def test_without_a_roll_entry_there_is_no_tie_break(fast: bool) -> None:
    c = ctrl(fast, law="spjasm", part_jacobian=[{"joint": 6, "axis": "wy", "value": 1.0}])
    assert c.tie_joint == -1
    out = c.step(*rotated(180.0), EJE)
    assert out.sigma == SIGMA_RFM and not out.tie_break
    with_roll = ctrl(fast, law="spjasm").step(*rotated(180.0), EJE)
    assert with_roll.tie_break  # the same pose with the roll entry does break the tie


def _reversed_roll(scale: float) -> np.ndarray:
    """eJe whose roll joint turns the camera by -scale x what the part Jacobian's entry models."""
    c = ctrl(False, law="spjasm")
    eJe = EJE.copy()
    eJe[:, 5] = -scale * c.J_p[:, 5]
    return eJe


def test_part_jacobian_check_threshold_is_half_the_model_inclusive() -> None:
    with pytest.raises(Exception, match="flip its sign"):
        ctrl(False, law="spjasm").step(*rotated(120.0), _reversed_roll(0.5))  # exactly half: refused
    c = ctrl(False, law="spjasm")
    w_model = float(c.cVe[5] @ c.J_p[:, 5])
    below = 0.5 * abs(w_model) * (1 - 1e-6) / abs(w_model)
    ctrl(False, law="spjasm").step(*rotated(120.0), _reversed_roll(below))  # a weak reversal: the user's choice
    above = 0.5 * (1 + 1e-4)
    with pytest.raises(Exception, match="flip its sign"):
        ctrl(False, law="spjasm").step(*rotated(120.0), _reversed_roll(above))


def test_part_jacobian_check_on_a_joint_that_does_not_roll_the_camera() -> None:
    out = ctrl(False, law="spjasm").step(*rotated(120.0), _reversed_roll(0.0))  # w_arm = 0: not a reversal
    assert np.all(np.isfinite(out.qdot))


def test_part_jacobian_is_checked_once_and_only_for_switching_laws() -> None:
    c = ctrl(False, law="spjasm")
    c.step(*rotated(120.0), EJE)
    c.step(*rotated(119.0), _reversed_roll(1.0))  # checked at the first step only
    ctrl(False, law="esm", gain={"kind": "constant", "lam": 0.5}).step(*rotated(120.0), _reversed_roll(1.0))


def test_part_jacobian_check_on_joint_one() -> None:
    w1 = float(ctrl(False, law="esm", gain={"kind": "constant", "lam": 0.5}).cVe[5] @ EJE[:, 0])
    assert abs(w1) > 0.5  # joint 1 rolls the camera at q0 (the camera looks along the base axis)
    bad = [{"joint": 1, "axis": "wz", "value": -math.copysign(1.0, w1)}]
    with pytest.raises(Exception, match="roll entry on joint 1"):
        ctrl(False, law="spjasm", part_jacobian=bad).step(*rotated(120.0), EJE)
    good = [{"joint": 1, "axis": "wz", "value": math.copysign(1.0, w1)}]
    out = ctrl(False, law="spjasm", part_jacobian=good).step(*rotated(180.0), EJE)
    assert out.tie_break  # a roll entry on joint 1 (index 0) gets the tie break too


@pytest.mark.parametrize("fast", [False, True], ids=["reference", "fast"])
def test_mesm_without_a_pose_is_an_error(fast: bool) -> None:
    s, Z, _ = rotated(30.0)
    with pytest.raises(ValueError) as e:
        ctrl(fast, law="mesm", gain={"kind": "constant", "lam": 0.5}).step(s, Z, None, EJE)
    assert str(e.value) == "MESM needs a pose estimate (camera gave none)"


def test_classic_laws_run_through_their_task() -> None:
    from spjctl.controller import CLASSIC_LAWS

    assert CLASSIC_LAWS
    for law in sorted(CLASSIC_LAWS):
        c = ctrl(False, law=law, gain={"kind": "constant", "lam": 0.5})
        assert c.classic is not None
        out = c.step(*rotated(30.0), EJE)
        assert out.qdot.shape == (6,) and np.all(np.isfinite(out.qdot)) and np.any(out.qdot), law
    assert ctrl(False, law="esm", gain={"kind": "constant", "lam": 0.5}).classic is None


# -- the tie break's joint and joint state (issue 16: the controller's two open mutants) ------------------
# A two-joint arm, built so that the numbers can be worked by hand: the camera sits 5 cm along y_e
# (eMc a pure translation), joint 1 rolls the end effector about +z_e, joint 2 about -z_e. At exactly
# 180 deg (s = -s*, the 4 points of a square of half-side 0.1 at Z = 1) the roll column of
# J_sp = (L_s + L_s*) cVe J_p is a = 0.1 on each point's x row (the lever: v_x = -0.05 per rad/s, times
# -2/Z), |a| = 0.2, and a.e = 0 exactly (a round-off tie); |e| = 2 |s*| = 2 sqrt(8 x 0.01).
# The tie break's floor on joint 1 is then q_dot_1 = 2 lambda kappa |e| / |a| x d, with lambda = 0.5
# (SPJESM, constant gain) and kappa = 0.05: 0.05 x 2 sqrt(0.08) / 0.2 = 0.1414213562 rad/s, d the direction.
TIE_S_STAR = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])
TIE_EMC = homogeneous(t=np.array([0.0, 0.05, 0.0]))
TIE_EJE = np.zeros((6, 2))
TIE_EJE[5, 0], TIE_EJE[5, 1] = 1.0, -1.0
TIE_FLOOR = 0.05 * 2.0 * math.sqrt(0.08) / 0.2


def tie_ctrl(fast: bool, limits=None, **tie: object) -> Controller:
    cfg = ControllerConfig(fast_path=fast, law="spjesm", gain={"kind": "constant", "lam": 0.5}, tie_break=tie)
    return Controller(cfg, TIE_S_STAR.ravel(), np.ones(4), CDMO, TIE_EMC, 2, 0, None, limits)


@pytest.mark.parametrize("fast", [False, True], ids=["reference", "fast"])
@pytest.mark.parametrize("direction", [1, -1])
def test_tie_break_on_joint_one_turns_by_joint_ones_own_roll(fast: bool, direction: int) -> None:
    # The roll entry on joint 1 (index 0): the configured camera direction through joint 1's roll (+1),
    # not joint 2's (-1).
    out = tie_ctrl(fast, direction=direction).step(-TIE_S_STAR.ravel(), np.ones(4), None, TIE_EJE)
    assert out.sigma == SIGMA_RFM and out.tie_break
    np.testing.assert_allclose(out.qdot, [direction * TIE_FLOOR, 0.0], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("fast", [False, True], ids=["reference", "fast"])
def test_tie_break_sees_the_joint_state_it_is_given(fast: bool) -> None:
    # Joint 1 limited to +-3.5 rad. A camera turn of pi is a joint turn of pi (|w| = 1): from q1 = 0.5 the
    # + way ends at 3.64 (past the limit), the - way at -2.64 (0.86 rad inside); from -0.5 the other way
    # round. Without a joint state (q None) the limits cannot be checked: the configured direction (+1).
    limits = (np.array([-3.5, -np.inf]), np.array([3.5, np.inf]))
    s, Z = -TIE_S_STAR.ravel(), np.ones(4)
    for q, d in ((np.array([0.5, 0.0]), -1.0), (np.array([-0.5, 0.0]), 1.0), (None, 1.0)):
        out = tie_ctrl(fast, limits).step(s, Z, None, TIE_EJE, q)
        assert out.tie_break
        np.testing.assert_allclose(out.qdot, [d * TIE_FLOOR, 0.0], rtol=1e-12, atol=1e-15)
