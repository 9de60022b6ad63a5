"""Kinova Jaco-2 j2s7s300 model, URDF and driver (issue 5, SPEC section 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.models import jaco2
from drivers.sim import PyBulletArm
from drivers.urdf_gen import URDF_DIR, urdf_text
from spjctl import laws
from spjctl.config import load_config
from spjctl.controller import Controller
from spjctl.driver import make_driver
from spjctl.geometry import homogeneous, inv_h, rot_x, rot_y, rot_z, twist_transform
from spjctl.loop import run_loop
from spjctl.sink import IterationRecord, NullSink
from spjctl.target import Target

PI = math.pi
CONFIG = "configs/jaco2_tables8_9.yaml"


def random_q(rng: np.random.Generator) -> np.ndarray:
    lo, hi = jaco2.joint_limits()
    q = rng.uniform(-2 * PI, 2 * PI, 7)
    for j in (1, 3, 5):  # limited joints: inside their range
        q[j] = rng.uniform(lo[j], hi[j])
    return q


# -- model and URDF -----------------------------------------------------------


def test_committed_urdf_is_the_generated_one() -> None:
    assert (URDF_DIR / "jaco2.urdf").read_text() == urdf_text(jaco2.MODEL)


def test_urdf_forward_kinematics_match_the_model_over_100_configurations() -> None:
    arm = PyBulletArm(URDF_DIR / "jaco2.urdf")
    try:
        assert len(arm.joints) == 7  # continuous joints are JOINT_REVOLUTE to PyBullet too
        rng = np.random.default_rng(5)
        worst_p = worst_r = 0.0
        for _ in range(100):
            q = random_q(rng)
            arm.set_q(q)
            fMe = jaco2.CHAIN.fMe(q)
            for link, M in (("ee", fMe), ("camera", fMe @ jaco2.EMC)):
                P = arm.link_pose(link)
                worst_p = max(worst_p, float(np.linalg.norm(P[:3, 3] - M[:3, 3])))
                worst_r = max(worst_r, float(np.abs(P[:3, :3] - M[:3, :3]).max()))
        assert worst_p < 1e-6
        assert worst_r < 1e-6
    finally:
        arm.close()


def test_dh_table_by_hand_at_the_candle_pose() -> None:
    """q = (0, pi, 0, pi, 0, pi, 0): the arm stands straight up, gripper on top.

    Hand-derived: D1 + D2 + D3 + D4 + D5 + D6 + D7 = 1.2604 m above the base, e2
    sideways; the gripper frame g's z points up (out of the wrist), e = g Rx(pi).
    """
    q = np.array([0.0, PI, 0.0, PI, 0.0, PI, 0.0])
    fMe = jaco2.CHAIN.fMe(q)
    height = jaco2.D1 + jaco2.D2 + jaco2.D3 + jaco2.D4 + jaco2.D5 + jaco2.D6 + jaco2.D7
    assert fMe[2, 3] == pytest.approx(height, abs=1e-12)
    assert math.hypot(fMe[0, 3], fMe[1, 3]) == pytest.approx(jaco2.E2, abs=1e-12)
    fMg = fMe @ jaco2.EMG
    assert fMg[:3, 2] == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)  # tool axis up
    assert fMe[:3, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-12)  # e's z along joint 7's axis


def kinova_ros_fk(q: np.ndarray) -> np.ndarray:
    """Kinova's ROS URDF joint origins as quoted in SPEC section 3 (an independent model)."""

    def rpy(r: float, p: float, y: float) -> np.ndarray:
        return rot_z(y) @ rot_y(p) @ rot_x(r)

    origins = [
        ((0, 0, 0.15675), (0, PI, 0)),
        ((0, 0.0016, -0.11875), (-PI / 2, 0, PI)),
        ((0, -0.205, 0), (-PI / 2, 0, 0)),
        ((0, 0, -0.205), (PI / 2, 0, PI)),
        ((0, 0.2073, -0.0114), (-PI / 2, 0, PI)),
        ((0, 0, -0.10375), (PI / 2, 0, PI)),
        ((0, 0.10375, 0), (-PI / 2, 0, PI)),
    ]
    T = np.eye(4)
    for (xyz, r), qi in zip(origins, q, strict=True):
        T = T @ homogeneous(rpy(*r), np.array(xyz, dtype=float)) @ homogeneous(rot_z(qi))
    return T @ homogeneous(rpy(PI, 0, PI / 2), np.array([0.0, 0.0, -0.160]))


def test_kinova_ros_angles_map_to_the_model() -> None:
    """Same rotations for every configuration under q = ROS_SIGN * q_ros, ROS ee = g Rz(-pi/2).

    Positions differ by at most e2 + 11.4 + 1.6 mm = 22.8 mm: the ROS URDF puts the
    elbow offset on the other side of the arm (its 11.4 mm at J5 less 1.6 mm at J2)."""
    rng = np.random.default_rng(7)
    g_R_ros = rot_z(-PI / 2)
    worst_r = worst_p = 0.0
    for _ in range(100):
        q_ros = rng.uniform(0.0, 2 * PI, 7)
        fMg = jaco2.CHAIN.fMe(jaco2.from_ros_angles(q_ros)) @ jaco2.EMG
        R = kinova_ros_fk(q_ros)
        worst_r = max(worst_r, float(np.abs(fMg[:3, :3] @ g_R_ros - R[:3, :3]).max()))
        worst_p = max(worst_p, float(np.linalg.norm(fMg[:3, 3] - R[:3, 3])))
    assert worst_r < 1e-9
    # (+ 0.1 mm: D5 and D6 are 0.1038 m in the DH table, 0.10375 m in the URDF)
    assert worst_p < jaco2.E2 + 0.0114 + 0.0016 + 1e-4


def test_joint_limits_and_speeds() -> None:
    lo, hi = jaco2.joint_limits()
    for j in (0, 2, 4, 6):
        assert lo[j] == -np.inf and hi[j] == np.inf
    assert np.degrees(lo[[1, 3, 5]]) == pytest.approx([47, 30, 65])
    assert np.degrees(hi[[1, 3, 5]]) == pytest.approx([313, 330, 295])
    assert np.degrees(jaco2.SPEED_LIMIT) == pytest.approx([36, 36, 36, 36, 48, 48, 48])
    assert np.all((jaco2.Q0 > lo) & (jaco2.Q0 < hi))


def test_eJe_matches_finite_differences() -> None:
    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(20):
        q = random_q(rng)
        fMe = jaco2.CHAIN.fMe(q)
        eRf = fMe[:3, :3].T
        J = np.empty((6, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            Mp, Mm = jaco2.CHAIN.fMe(q + dq), jaco2.CHAIN.fMe(q - dq)
            J[:3, i] = eRf @ (Mp[:3, 3] - Mm[:3, 3]) / (2 * h)
            W = eRf @ (Mp[:3, :3] - Mm[:3, :3]) / (2 * h)  # [w]x in the e frame
            J[3:, i] = (W[2, 1], W[0, 2], W[1, 0])
        assert np.abs(jaco2.CHAIN.eJe(q) - J).max() < 1e-8


def test_roll_joint_column_is_the_part_jacobians() -> None:
    """eJe's joint-7 column is exactly (0, 0, 0, 0, 0, 1): e's z is joint 7's axis, so the
    part Jacobian's alpha = 1 on wz (20) is the true column. The camera's optical axis is
    parallel to that axis (the camera rolls at 1 rad/s per rad/s of joint 7, about -z_c
    since z_c = -z_e) and 7.94 mm off it (hypot(2.6, 7.5) mm): its centre moves at 7.94 mm/s."""
    rng = np.random.default_rng(3)
    cVe = twist_transform(inv_h(jaco2.EMC))
    for q in [jaco2.Q0, *(random_q(rng) for _ in range(5))]:
        col = jaco2.CHAIN.eJe(q)[:, 6]
        assert col == pytest.approx([0, 0, 0, 0, 0, 1], abs=1e-12)
        v_c = cVe @ col
        assert v_c[3:] == pytest.approx([0.0, 0.0, -1.0], abs=1e-12)
        assert np.linalg.norm(v_c[:3]) == pytest.approx(math.hypot(0.0026, 0.0075), abs=1e-12)


def test_start_pose_looks_straight_down() -> None:
    fMc = jaco2.CHAIN.fMe(jaco2.Q0) @ jaco2.EMC
    assert fMc[:3, 2] @ np.array([0.0, 0.0, -1.0]) > 0.9999
    assert fMc[:3, 3] == pytest.approx([0.20, -0.28, 0.40], abs=2e-3)


def test_part_jacobian_puts_alpha_on_joint_7() -> None:
    cfg = load_config(CONFIG, ["camera.kind=analytic", "controller.alpha=1.5"])
    drv = make_driver(cfg)
    try:
        assert drv.info.roll_joint == 6 and drv.info.n_joints == 7
        t = Target(cfg)
        ctrl = Controller(cfg.controller, t.s_star, t.Z_star, t.cdMo, drv.info.eMc, 7, drv.info.roll_joint)
        expected = np.zeros((6, 7))
        expected[5, 6] = 1.5
        assert np.array_equal(ctrl.J_p, expected)
        obs = drv.read()
        out = ctrl.step(obs.s, obs.Z, obs.cMo, drv.eJe(obs.q))
        assert out.sigma == 2  # 180 deg > epsilon: roll-first mode
        assert np.all(out.qdot[:6] == 0.0) and out.qdot[6] != 0.0
    finally:
        drv.close()


def _state(cfg_overrides: list[str]) -> tuple:
    """s, Z, cMo, eJe of a Jaco-2 start a little off the desired pose."""
    cfg = load_config(CONFIG, ["camera.kind=analytic", *cfg_overrides])
    drv = make_driver(cfg)
    try:
        obs = drv.read()
        return cfg, Target(cfg), obs, drv.eJe(obs.q), drv.info
    finally:
        drv.close()


@pytest.mark.parametrize("law", ["esm", "mjp", "mesm", "jpc_current", "jpc_desired", "spj"])
def test_a_7_dof_task_jacobian_works_in_every_law(law: str) -> None:
    _, t, obs, eJe, info = _state(["scenario.roll_deg=20", "scenario.translation=[0.02, -0.01, 0.05]"])
    assert eJe.shape == (6, 7)
    cVe = twist_transform(inv_h(info.eMc))
    L = laws.interaction_matrix(obs.s, obs.Z)
    Ls = laws.interaction_matrix(t.s_star, t.Z_star)
    e = laws.feature_error(obs.s, t.s_star)
    lam = 0.5
    if law == "esm":
        out, factor = laws.esm(e, L, Ls, cVe, eJe, lam), 2.0
    elif law == "mjp":
        out, factor = laws.mjp(e, L, Ls, cVe, eJe, lam), None
    elif law == "mesm":
        out, factor = laws.mesm(e, L, Ls, laws.mesm_T(t.cdMo, obs.cMo), cVe, eJe, lam), 2.0
    elif law == "jpc_current":
        out, factor = laws.jpc_current(e, L, cVe, eJe, lam), 1.0
    elif law == "jpc_desired":
        out, factor = laws.jpc_desired(e, Ls, cVe, eJe, lam), 1.0
    else:
        J_p = laws.part_jacobian(7, [(6, 5, 1.0)])
        out, factor = laws.spj(e, L, Ls, cVe, J_p, lam), 2.0
    assert out.qdot.shape == (7,) and np.all(np.isfinite(out.qdot))
    if law != "mjp":
        assert out.J.shape == (8, 7)
    if law == "spj":
        assert out.rank == 1 and np.all(out.qdot[:6] == 0.0)
    else:
        assert out.rank == 6  # 7 joints, 6-DoF camera twist: one null-space direction
    if factor is not None:
        # The command solves J qdot = -factor lam (J J+) e: the least-squares step on e.
        P = out.J @ np.linalg.pinv(out.J)
        assert out.J @ out.qdot == pytest.approx(-factor * lam * (P @ e), abs=1e-9)
    # And it reduces the error to first order: e . (J_true qdot) < 0.
    J_true = L @ cVe @ eJe
    assert float(e @ (J_true @ out.qdot)) < 0.0


@pytest.mark.parametrize("law", ["esm", "mjp", "mesm", "jpc_current", "jpc_desired", "spjasm"])
def test_every_law_converges_on_the_jaco2(law: str) -> None:
    gain = "controller.gain={kind: adaptive}" if law == "spjasm" else "controller.gain={kind: constant, lam: 0.8}"
    cfg = load_config(
        CONFIG,
        [
            "camera.kind=analytic",
            "record.enabled=false",
            f"controller.law={law}",
            gain,
            "scenario.roll_deg=40",
            "scenario.translation=[0.02, -0.01, 0.05]",
            "loop.max_iterations=600",
        ],
    )
    drv = make_driver(cfg)
    try:
        res = run_loop(cfg, drv)
    finally:
        drv.close()
    assert res.reason == "converged", (law, res.detail)


class _Speeds(NullSink):
    def __init__(self) -> None:
        self.applied: list[np.ndarray] = []
        self.q: list[np.ndarray] = []

    def iteration(self, rec: IterationRecord) -> None:
        self.applied.append(rec.applied.copy())
        self.q.append(rec.obs.q.copy())


def test_tables_8_9_converge_analytic_within_speed_limits_without_retreat() -> None:
    cfg = load_config(CONFIG, ["camera.kind=analytic", "record.enabled=false", "loop.threshold=1e-5"])
    drv = make_driver(cfg)
    sink = _Speeds()
    try:
        res = run_loop(cfg, drv, sink)
        lo, hi = drv.info.q_min, drv.info.q_max
    finally:
        drv.close()
    m = res.metrics
    assert res.reason == "converged"
    assert 0 < m.rfm_iterations < m.iterations < 400
    peak = np.max(np.abs(np.array(sink.applied)), axis=0)
    assert np.all(peak <= jaco2.SPEED_LIMIT * (1 + 1e-12))
    assert peak[6] == pytest.approx(jaco2.SPEED_LIMIT[6])  # the roll joint runs at its limit in RFM
    Q = np.array(sink.q)
    assert np.all((Q >= lo) & (Q <= hi))
    # Camera depth stays within [d*, d0] = [0.384, 0.561] m (metrics.py's definition).
    assert m.retreat_m < 1e-4 and m.advance_m < 1e-4
    assert m.final_translation_mm < 0.1 and m.final_rotation_deg < 0.01


def test_continuous_joints_pass_the_limit_check() -> None:
    """From q7 = 0.5 rad roll-first mode turns joint 7 by about -pi, below 0, without a
    joint-limit stop: continuous joints have limits -inf/inf."""
    q0 = [*jaco2.Q0[:6].tolist(), 0.5]
    cfg = load_config(CONFIG, ["camera.kind=analytic", "record.enabled=false", f"robot.q0={q0}"])
    drv = make_driver(cfg)
    try:
        res = run_loop(cfg, drv)
        q_end = drv.q.copy()
    finally:
        drv.close()
    assert res.reason == "converged"
    assert q_end[6] < 0.0
    assert q_end[6] - 0.5 == pytest.approx(-PI, abs=0.2)
