"""The tie break fires only at ties and turns the way that fits the joint limits (issue 13 part 6)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.models import viper850
from spjctl.config import load_config
from spjctl.driver import make_driver
from spjctl.geometry import rot_x, rot_z
from spjctl.loop import RunResult, build_controller, run_loop
from spjctl.target import Target
from spjctl.tiebreak import ik, rotation_vector


def run(*sets: str) -> RunResult:
    cfg = load_config(None, list(sets))
    d = make_driver(cfg)
    try:
        return run_loop(cfg, d)
    finally:
        d.close()


def first_step(*sets: str):
    cfg = load_config(None, list(sets))
    d = make_driver(cfg)
    try:
        c = build_controller(cfg, d, Target(cfg))
        obs = d.read()
        return c.step(obs.s, obs.Z, obs.cMo, d.eJe(obs.q), obs.q), c, d.eJe(obs.q)
    finally:
        d.close()


@pytest.mark.parametrize("angle", [0.3, 2.0, math.pi - 1e-6, math.pi])
def test_rotation_vector_is_the_log_map(angle: float) -> None:
    n = np.array([1.0, -2.0, 0.5]) / math.sqrt(5.25)
    K = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
    v = rotation_vector(R)
    assert np.linalg.norm(v) == pytest.approx(angle, abs=1e-9)
    assert abs(abs(v @ n) / angle - 1.0) < 1e-6  # about n (either sign of n at exactly pi)
    np.testing.assert_allclose(rotation_vector(rot_z(0.0) @ rot_x(1e-9)), [1e-9, 0, 0], atol=1e-18)


def test_ik_finds_the_pose_near_its_seed() -> None:
    q_goal = np.array([0.2, -1.4, 2.9, 0.3, 1.2, 2.5])
    seed = q_goal + np.array([0.05, -0.05, 0.05, 0.1, -0.1, 0.2])
    q = ik(viper850.CHAIN, seed, viper850.CHAIN.fMe(q_goal))
    assert q is not None
    np.testing.assert_allclose(q, q_goal, atol=1e-7)


def test_round_off_tie_fires_and_a_real_command_does_not() -> None:
    out, _, _ = first_step()  # 180 deg: a.e / (|a| |e|) = 1e-16 at this start
    assert out.tie_break
    for sets in (["scenario.roll_deg=179.5"], ["scenario.roll_deg=-179.5"], ["scenario.tilt_deg=5"]):
        out, _, _ = first_step(*sets)  # a.e / (|a| |e|) = 4e-3 .. 1.6e-2: the law's own command
        assert not out.tie_break, sets


def test_tie_turns_away_from_the_nearer_limit() -> None:
    # Hardware limits +-360 deg on joint 6, start q6 = 100 deg: the +z camera turn (joint +180 deg, as
    # w = +1 here) ends 80 deg from the limit, the other at -80 deg, 280 deg from it: that one.
    q0 = "robot.q0=[0, -1.5708, 3.1416, 0, 1.5708, 1.7453]"
    out, c, eJe = first_step(q0)
    w = float(c.cVe[5] @ eJe[:, 5])
    assert w > 0.9
    assert out.tie_break and out.qdot[5] < 0.0
    out, _, _ = first_step(q0, "controller.tie_break.direction=1")  # the configured direction is the last resort
    assert out.qdot[5] < 0.0


def test_tie_takes_the_turn_that_fits_the_simulator_limits() -> None:
    # ViSP's simulator limits (+-184 deg), q6 = 183.3 deg: only the negative joint turn fits.
    q0 = "robot.q0=[0, -1.5708, 3.1416, 0, 1.5708, 3.2]"
    out, _, _ = first_step(q0, "robot.joint_limits=simulator", "controller.tie_break.direction=1")
    assert out.tie_break and out.qdot[5] < 0.0
    r = run(q0, "robot.joint_limits=simulator")
    assert r.converged


@pytest.mark.parametrize("tilt", [-10, -5, 5, 10])
def test_tilted_180_converges_under_both_limits(tilt: int) -> None:
    sim = run(f"scenario.tilt_deg={tilt}", "robot.joint_limits=simulator")
    hw = run(f"scenario.tilt_deg={tilt}")
    assert sim.converged and hw.converged
    # Hardware limits: the law's own side fits, so the tie break leaves it alone (= kappa 0).
    hw0 = run(f"scenario.tilt_deg={tilt}", "controller.tie_break.kappa=0")
    assert hw.metrics.tie_break_iterations == 0
    assert (hw.metrics.iterations, hw.metrics.rfm_iterations) == (hw0.metrics.iterations, hw0.metrics.rfm_iterations)
    # Simulator limits: the law's side ends past 184 deg (kappa 0 fails); the tie break pushes the other way.
    sim0 = run(f"scenario.tilt_deg={tilt}", "robot.joint_limits=simulator", "controller.tie_break.kappa=0")
    assert sim0.reason == "joint_limit" and sim.metrics.tie_break_iterations > 0


@pytest.mark.parametrize("roll", [179.5, -179.5, 140.0])
@pytest.mark.parametrize("tilt", [-10, 0, 10])
def test_counts_away_from_the_tie_equal_kappa_zero(roll: float, tilt: int) -> None:
    a = run(f"scenario.roll_deg={roll}", f"scenario.tilt_deg={tilt}")
    b = run(f"scenario.roll_deg={roll}", f"scenario.tilt_deg={tilt}", "controller.tie_break.kappa=0")
    assert a.metrics.tie_break_iterations == 0
    assert a.reason == b.reason
    assert (a.metrics.iterations, a.metrics.rfm_iterations) == (b.metrics.iterations, b.metrics.rfm_iterations)


def test_without_joint_state_the_configured_direction_is_used() -> None:
    cfg = load_config(None, ["controller.tie_break.direction=-1"])
    d = make_driver(cfg)
    try:
        c = build_controller(cfg, d, Target(cfg))
        obs = d.read()
        eJe = d.eJe(obs.q)
        out = c.step(obs.s, obs.Z, obs.cMo, eJe)  # no q: nothing to check limits against
    finally:
        d.close()
    assert out.tie_break
    assert np.sign((c.cVe @ eJe @ out.qdot)[5]) == -1.0  # camera roll about -z


class _PythonWalk:
    """The Viper850 chain behind a type that is not DHChain: the IK takes its Python fMe_eJe."""

    def __init__(self) -> None:
        from drivers.models import viper850

        self.chain = viper850.CHAIN
        self.calls = 0

    def fMe(self, q: np.ndarray) -> np.ndarray:
        return self.chain.fMe(q)

    def eJe(self, q: np.ndarray) -> np.ndarray:
        return self.chain.eJe(q)

    def fMe_eJe(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls += 1
        return self.chain.fMe_eJe_python(q)


def test_ik_through_the_compiled_walk_gives_the_python_walks_numbers() -> None:
    """spjctl.native's walk (when in use) and DHChain.fMe_eJe give the same IK, bit for bit: from
    random seeds to random goals, converged or not, and q of other dtypes or layouts."""
    from drivers.models import viper850
    from spjctl import native
    from spjctl.tiebreak import fused_fk

    chain = viper850.CHAIN
    rng = np.random.default_rng(13)
    for i in range(40):
        q_goal = rng.uniform(-2.0, 2.0, 6)
        seed = q_goal + rng.normal(0.0, 0.3 if i % 4 else 3.0, 6)  # every 4th far away: may not converge
        py = _PythonWalk()
        want = ik(py, seed, chain.fMe(q_goal))
        got = ik(chain, seed, chain.fMe(q_goal))
        assert py.calls > 0
        assert (got is None) == (want is None)
        if got is not None:
            assert got.tobytes() == want.tobytes()
    from spjctl import kinematics

    f = fused_fk(chain)
    assert f == chain.fMe_eJe
    assert (kinematics._COMPILED[0] is not None) == native.available()  # the walk handed over
    q = rng.uniform(-2.0, 2.0, 12)[::2]  # a strided view, then ints: the Python walk takes them
    for arg in (q, np.arange(6), q.astype(np.float32)):
        for a, b in zip(f(arg), chain.fMe_eJe_python(np.asarray(arg, dtype=np.float64)), strict=True):
            assert a.tobytes() == b.tobytes()


def test_ik_without_a_fused_call_uses_fMe_and_eJe() -> None:
    from drivers.models import viper850
    from spjctl.tiebreak import fused_fk

    class Plain:
        def fMe(self, q: np.ndarray) -> np.ndarray:
            return viper850.CHAIN.fMe(q)

        def eJe(self, q: np.ndarray) -> np.ndarray:
            return viper850.CHAIN.eJe(q)

    assert fused_fk(Plain()) is None
    q_goal = np.array([0.1, -0.5, 0.3, 0.2, 0.4, -0.1])
    got = ik(Plain(), q_goal + 0.05, viper850.CHAIN.fMe(q_goal))
    assert got is not None
    np.testing.assert_allclose(viper850.CHAIN.fMe(got), viper850.CHAIN.fMe(q_goal), atol=1e-8)
