"""Kinova Gen3 7-DoF and 6-DoF models (issue 12.1-12.2): published chain, limits, speeds, sims.

The published facts are test data here, transcribed from Kinovarobotics/ros2_kortex
(kortex_description/arms/gen3/...): the joints of GEN3_URDF_V12_vision.urdf and
GEN3-6DOF_VISION_URDF_ARM_V01.urdf (origin, axis, type; limits as there), the
vision module's color_module joint of gen3_macro.xacro, and 7dof/config/joint_limits.yaml.
The test computes forward kinematics of those joints and of spjctl's own URDF with
its own few lines of code (no spjctl kinematics involved).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml

from drivers.models import get_model
from drivers.models.gen3 import GEN3, GEN3_6DOF
from drivers.sim import PyBulletArm
from drivers.urdf_gen import URDF_DIR, urdf_path, urdf_text
from spjctl.config import load_config
from spjctl.driver import make_driver
from spjctl.geometry import inv_h, twist_transform
from spjctl.loop import run_loop
from spjctl.sink import IterationRecord, NullSink

PUBLISHED_7DOF = """<robot>
  <joint name="Actuator1" type="continuous"><origin xyz="0 0 0.15643" rpy="3.1416 2.7629E-18 -4.9305E-36" />
    <axis xyz="0 0 1" /><limit effort="39" velocity="0.8727" /></joint>
  <joint name="Actuator2" type="revolute"><origin xyz="0 0.005375 -0.12838" rpy="1.5708 2.1343E-17 -1.1102E-16" />
    <axis xyz="0 0 1" /><limit lower="-2.41" upper="2.41" effort="39" velocity="0.8727" /></joint>
  <joint name="Actuator3" type="continuous"><origin xyz="0 -0.21038 -0.006375" rpy="-1.5708 1.2326E-32 -2.9122E-16" />
    <axis xyz="0 0 1" /><limit effort="39" velocity="0.8727" /></joint>
  <joint name="Actuator4" type="revolute"><origin xyz="0 0.006375 -0.21038" rpy="1.5708 -6.6954E-17 -1.6653E-16" />
    <axis xyz="0 0 1" /><limit lower="-2.66" upper="2.66" effort="39" velocity="0.8727" /></joint>
  <joint name="Actuator5" type="continuous"><origin xyz="0 -0.20843 -0.006375" rpy="-1.5708 2.2204E-16 -6.373E-17" />
    <axis xyz="0 0 1" /><limit effort="9" velocity="0.8727" /></joint>
  <joint name="Actuator6" type="revolute"><origin xyz="0 0.00017505 -0.10593" rpy="1.5708 9.2076E-28 -8.2157E-15" />
    <axis xyz="0 0 1" /><limit lower="-2.23" upper="2.23" effort="9" velocity="0.8727" /></joint>
  <joint name="Actuator7" type="continuous"><origin xyz="0 -0.10593 -0.00017505" rpy="-1.5708 -5.5511E-17 9.6396E-17" />
    <axis xyz="0 0 1" /><limit effort="9" velocity="0.8727" /></joint>
  <joint name="EndEffector" type="fixed">
    <origin xyz="0 0 -0.0615250000000001" rpy="3.14159265358979 1.09937075168372E-32 0" /><axis xyz="0 0 0" /></joint>
</robot>"""

PUBLISHED_6DOF = """<robot>
  <joint name="Actuator1" type="continuous"><origin xyz="0 0 0.15643" rpy="-3.1416 0.0 0.0" />
    <axis xyz="0 0 1" /><limit effort="39" velocity="0.8727" /></joint>
  <joint name="Actuator2" type="revolute"><origin xyz="0 0.005375 -0.12838" rpy="1.5708 0.0 0.0" />
    <axis xyz="0 0 1" /><limit lower="-2.41" upper="2.41" effort="39" velocity="0.8727" /></joint>
  <joint name="Actuator3" type="revolute"><origin xyz="0 -0.41 0" rpy="3.1416 0 0" />
    <axis xyz="0 0 1" /><limit lower="-2.66" upper="2.66" effort="39" velocity="0.8727" /></joint>
  <joint name="Actuator4" type="continuous"><origin xyz="0 0.20843 -0.006375" rpy="1.5708 0.0 0.0" />
    <axis xyz="0 0 1" /><limit effort="9" velocity="0.8727" /></joint>
  <joint name="Actuator5" type="revolute"><origin xyz="0 -0.00017505 -0.10593" rpy="-1.5708 0.0 0.0" />
    <axis xyz="0 0 1" /><limit lower="-2.23" upper="2.23" effort="9" velocity="0.8727" /></joint>
  <joint name="Actuator6" type="continuous"><origin xyz="0 0.10593 -0.00017505" rpy="1.5708 0.0 0.0" />
    <axis xyz="0 0 1" /><limit effort="9" velocity="0.8727" /></joint>
  <joint name="EndEffector" type="fixed"><origin xyz="0 0 -0.061525" rpy="3.1416 0 -3.1416" />
    <axis xyz="0 0 0" /></joint>
</robot>"""

#: gen3_macro.xacro (vision, not sim_ignition): end_effector_link -> camera_color_frame.
PUBLISHED_COLOR_MODULE = '<origin xyz="0 0.05639 -0.00305" rpy="3.14159265358979 3.14159265358979 0" />'

#: 7dof/config/joint_limits.yaml ($(arg prefix) dropped).
PUBLISHED_JOINT_LIMITS_YAML = """
joint_names: [joint_1, joint_2, joint_3, joint_4, joint_5, joint_6, joint_7]
maximum_velocities: [0.8727, 0.8727, 0.8727, 0.8727, 0.8727, 0.8727, 0.8727]
maximum_accelerations: [1.0, 1.0, 1.0, 1.0, 10.0, 10.0, 10.0]
"""

#: Current gen3_macro.xacro limits of the limited joints (6-DoF file read; 7-DoF as SPEC section 6) and
#: its velocity attributes (the actuators' maxima).
XACRO_LIMITS = {"gen3": {1: 2.24, 3: 2.57, 5: 2.09}, "gen3-6dof": {1: 2.24, 2: 2.57, 4: 2.09}}
XACRO_SPEEDS = {"gen3": [1.3963] * 4 + [1.2218] * 3, "gen3-6dof": [1.3963] * 3 + [1.2218] * 3}

#: ros_kortex_vision launch/calibration/default_color_calib_640x480.ini, camera matrix.
KINOVA_COLOR_640 = (653.68229, 651.855994, 311.753415, 232.400954)


# -- an independent URDF forward kinematics -------------------------------------------


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _origin(el: ET.Element | None) -> np.ndarray:
    T = np.eye(4)
    if el is None:
        return T
    T[:3, :3] = _rpy(*(float(v) for v in el.get("rpy", "0 0 0").split()))
    T[:3, 3] = [float(v) for v in el.get("xyz", "0 0 0").split()]
    return T


def _axis_rotation(axis: np.ndarray, q: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + math.sin(q) * K + (1 - math.cos(q)) * K @ K
    return T


def chain_poses(xml: str, q: np.ndarray) -> dict[str, np.ndarray]:
    """Pose of every joint's child (by joint name), walking the joints in file order from the root."""
    root = ET.fromstring(xml)
    T = np.eye(4)
    out: dict[str, np.ndarray] = {}
    k = 0
    for j in root.iter("joint"):
        T = T @ _origin(j.find("origin"))
        if j.get("type") in ("revolute", "continuous"):
            T = T @ _axis_rotation(np.array([float(v) for v in j.find("axis").get("xyz").split()]), q[k])
            k += 1
        out[j.get("name")] = T
    assert k == q.size
    return out


def random_q(model_name: str, n: int, seed: int) -> np.ndarray:
    m = get_model(model_name)
    lo, hi = m.limits("hardware")
    rng = np.random.default_rng(seed)
    return rng.uniform(np.where(np.isfinite(lo), lo, -2 * math.pi), np.where(np.isfinite(hi), hi, 2 * math.pi),
                       size=(n, m.n))


CASES = [("gen3", PUBLISHED_7DOF), ("gen3-6dof", PUBLISHED_6DOF)]


@pytest.mark.parametrize(("name", "published"), CASES)
def test_committed_urdf_is_the_generated_one(name: str, published: str) -> None:
    assert urdf_path(get_model(name)).read_text() == urdf_text(get_model(name))


@pytest.mark.parametrize(("name", "published"), CASES)
def test_urdf_forward_kinematics_equals_the_published_chain(name: str, published: str) -> None:
    """spjctl's URDF (parsed here) and the model's chain vs Kinova's joints, 200 configurations."""
    ours = (URDF_DIR / f"{name}.urdf").read_text()
    model = get_model(name)
    color = _origin(ET.fromstring(PUBLISHED_COLOR_MODULE))
    flip = _axis_rotation(np.array([1.0, 0, 0]), math.pi)  # e = Kinova's end_effector_link turned pi about x
    worst_p = worst_r = 0.0
    for q in random_q(name, 200, seed=12):
        pub = chain_poses(published, q)
        fME_pub = pub["EndEffector"]
        fMc_pub = fME_pub @ color
        mine = chain_poses(ours, q)
        for M, P in (
            (mine["ee_joint"] @ flip, fME_pub),  # our ee is e; e turned back by pi about x is Kinova's
            (mine["camera_joint"], fMc_pub),
            (model.chain.fMe(q) @ flip, fME_pub),
            (model.fMc(q), fMc_pub),
        ):
            worst_p = max(worst_p, float(np.linalg.norm(M[:3, 3] - P[:3, 3])))
            worst_r = max(worst_r, float(np.abs(M[:3, :3] - P[:3, :3]).max()))
    assert worst_p < 1e-9
    assert worst_r < 1e-9


@pytest.mark.parametrize(("name", "published"), CASES)
def test_joint_types_follow_kinovas(name: str, published: str) -> None:
    pub = [j.get("type") for j in ET.fromstring(published).iter("joint") if j.get("type") != "fixed"]
    ours = [j.get("type") for j in ET.fromstring((URDF_DIR / f"{name}.urdf").read_text()).iter("joint")
            if j.get("type") != "fixed"]
    assert ours == pub
    assert get_model(name).continuous.tolist() == [t == "continuous" for t in pub]


@pytest.mark.parametrize("name", ["gen3", "gen3-6dof"])
def test_eJe_equals_finite_differences(name: str) -> None:
    m = get_model(name)
    h = 1e-6
    for q in random_q(name, 20, seed=3):
        fMe = m.chain.fMe(q)
        eRf = fMe[:3, :3].T
        J = np.zeros((6, m.n))
        for i in range(m.n):
            dq = np.zeros(m.n)
            dq[i] = h
            Mp, Mm = m.chain.fMe(q + dq), m.chain.fMe(q - dq)
            J[:3, i] = eRf @ (Mp[:3, 3] - Mm[:3, 3]) / (2 * h)
            W = eRf @ (Mp[:3, :3] - Mm[:3, :3]) / (2 * h)
            J[3:, i] = [W[2, 1], W[0, 2], W[1, 0]]
        np.testing.assert_allclose(m.eJe(q), J, atol=1e-8)
        # The readable base-frame version agrees with the fast one.
        fJe = m.chain.fJe(q)
        np.testing.assert_allclose(np.vstack((eRf @ fJe[:3], eRf @ fJe[3:])), m.eJe(q), atol=1e-12)


@pytest.mark.parametrize("name", ["gen3", "gen3-6dof"])
def test_roll_column_turns_the_camera_about_its_optical_axis(name: str) -> None:
    """The last joint turns e about +z_e (alpha = +1 in the part Jacobian), and the camera about its
    own optical axis: cVe's roll column is (~0, ~0, ~0, 0, 0, -1) less the 56 mm offset's lever."""
    m = get_model(name)
    col = m.eJe(m.q0)[:, m.roll_joint]
    np.testing.assert_allclose(col, [0, 0, 0, 0, 0, 1], atol=1e-4)  # 3.1416 and 1.5708 are not pi, pi/2
    w = (twist_transform(inv_h(m.eMc)) @ col)[3:]
    assert w[2] == pytest.approx(-1.0, abs=1e-4)


@pytest.mark.parametrize("name", ["gen3", "gen3-6dof"])
def test_limits_and_speeds_equal_kinovas_files(name: str) -> None:
    m = get_model(name)
    lo, hi = m.limits("hardware")
    limited = XACRO_LIMITS[name]
    for j in range(m.n):
        if j in limited:
            assert (lo[j], hi[j]) == (-limited[j], limited[j])
        else:
            assert lo[j] == -math.inf and hi[j] == math.inf
    # Narrower than the V12 / V01 URDF files' older ranges (which they replace).
    pub = PUBLISHED_7DOF if name == "gen3" else PUBLISHED_6DOF
    old = [float(e.get("upper")) for e in ET.fromstring(pub).iter("limit") if e.get("upper") is not None]
    assert all(new < was for new, was in zip(limited.values(), old, strict=True))
    assert m.qdot_max_actuator.tolist() == XACRO_SPEEDS[name]
    if name == "gen3":
        y = yaml.safe_load(PUBLISHED_JOINT_LIMITS_YAML)
        assert m.qdot_max.tolist() == y["maximum_velocities"]
        assert m.accel_max.tolist() == y["maximum_accelerations"]
    else:  # no joint_limits.yaml for the 6-DoF: the V01 URDF's velocity attributes
        assert m.qdot_max.tolist() == [float(e.get("velocity")) for e in ET.fromstring(pub).iter("limit")]
    assert m.intrinsics_640 == KINOVA_COLOR_640


def test_home_pose() -> None:
    # Kinova's Home (0, 15, 180, 230, 0, 55, 90) deg; joint 4 read in (-180, 180] to sit inside +-2.57 rad.
    home = np.radians([0, 15, 180, 230, 0, 55, 90])
    d = np.mod(GEN3.q0 - home + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(d, 0, atol=1e-12)
    # The 6-DoF start puts the camera where the 7-DoF Home does, within 11 mm and 1e-4 rad.
    A, B = GEN3.fMc(GEN3.q0), GEN3_6DOF.fMc(GEN3_6DOF.q0)
    assert np.linalg.norm(A[:3, 3] - B[:3, 3]) < 0.011
    assert np.abs(A[:3, :3] - B[:3, :3]).max() < 1e-4


@pytest.mark.parametrize("name", ["gen3", "gen3-6dof"])
def test_pybullet_loads_the_urdf_and_agrees_with_the_model(name: str) -> None:
    m = get_model(name)
    arm = PyBulletArm(urdf_path(m))
    try:
        assert len(arm.joints) == m.n
        worst = 0.0
        for q in random_q(name, 20, seed=8):
            arm.set_q(q)
            for link, M in (("ee", m.chain.fMe(q)), ("camera", m.fMc(q))):
                P = arm.link_pose(link)
                worst = max(worst, float(np.abs(P - M).max()))
        assert worst < 2e-6  # float32 getLinkState
    finally:
        arm.close()


class _Speeds(NullSink):
    def __init__(self) -> None:
        self.applied: list[np.ndarray] = []

    def iteration(self, rec: IterationRecord) -> None:
        self.applied.append(rec.applied.copy())


@pytest.mark.parametrize("driver", ["gen3-sim", "gen3-6dof-sim"])
@pytest.mark.parametrize("roll", [180.0, 140.0, 90.0])
def test_spjasm_converges_from_home_within_the_speed_limits(driver: str, roll: float) -> None:
    cfg = load_config(None, [f"driver={driver}", f"scenario.roll_deg={roll}", "record.enabled=false"])
    drv = make_driver(cfg)
    sink = _Speeds()
    try:
        res = run_loop(cfg, drv, sink)
        limit = drv.info.qdot_max
    finally:
        drv.close()
    assert res.reason == "converged", res.detail
    assert 0 < res.metrics.rfm_iterations < res.metrics.iterations
    peak = np.max(np.abs(np.array(sink.applied)), axis=0)
    assert np.all(peak <= limit * (1 + 1e-12))


@pytest.mark.parametrize("name", ["gen3", "gen3-6dof"])
def test_batched_kinematics_equal_the_single_ones(name: str) -> None:
    from spjctl.kinematics import urdf_fk_and_jacobian

    m = get_model(name)
    Q = random_q(name, 16, seed=21)
    fRe, fte, J = urdf_fk_and_jacobian(m.chain, Q)
    assert fRe.shape == (16, 3, 3) and fte.shape == (16, 3) and J.shape == (16, 6, m.n)
    for b, q in enumerate(Q):
        fMe, Jb = m.chain.fMe_eJe(q)
        np.testing.assert_allclose(fRe[b], fMe[:3, :3], rtol=0, atol=1e-14)
        np.testing.assert_allclose(fte[b], fMe[:3, 3], rtol=0, atol=1e-14)
        np.testing.assert_allclose(J[b], Jb, rtol=0, atol=1e-14)
