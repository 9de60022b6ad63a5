"""Closed-loop runs on the simulated Viper850 (real PyBullet, analytic camera)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from spjctl.config import load_config
from spjctl.driver import make_driver
from spjctl.loop import RunResult, run_loop

CONFIGS = Path(__file__).parent.parent / "configs"


def run(config: str | None, *sets: str) -> RunResult:
    cfg = load_config(CONFIGS / config if config else None, list(sets))
    d = make_driver(cfg)
    try:
        return run_loop(cfg, d)
    finally:
        d.close()


def test_default_180_converges_rfm_first_without_retreat() -> None:
    r = run("default.yaml")
    m = r.metrics
    assert r.reason == "converged"
    assert 0 < m.rfm_iterations < m.iterations
    assert m.max_qdot_applied <= 0.7 + 1e-12
    assert m.retreat_m < 1e-3
    assert m.final_translation_mm < 1.0 and m.final_rotation_deg < 0.1
    assert m.tie_break_iterations > 0  # the equilibrium was left by design


def test_rfm_comes_first(tmp_path: Path) -> None:
    from spjctl.episode import run_episode
    from spjctl.record import T_CTRL, read_log

    cfg = load_config(CONFIGS / "default.yaml")
    res, p = run_episode(cfg, tmp_path / "r.mcap")
    sig = [m["sigma"] for m in read_log(p).topic(T_CTRL)]
    n_rfm = res.metrics.rfm_iterations
    assert sig[:n_rfm] == [2] * n_rfm and set(sig[n_rfm:]) == {1}


def test_exact_180_lasts_about_as_long_in_rfm_as_179() -> None:
    # The tie break fires once (the round-off tie of the first step), then the law turns by itself:
    # 180 deg is 1 deg farther than 179 deg, at most one or two iterations more of roll-first mode.
    r180 = run("default.yaml")
    r179 = run("default.yaml", "scenario.roll_deg=179")
    assert r180.converged and r179.converged
    assert r180.metrics.tie_break_iterations == 1 and r179.metrics.tie_break_iterations == 0
    assert 0 <= r180.metrics.rfm_iterations - r179.metrics.rfm_iterations <= 2


def test_without_tie_break_180_leaves_by_round_off_only() -> None:
    """kappa = 0: the first commands are round-off (the float64 model keeps them: issue 13.1), grow, and the
    run converges, later than with the tie break (SPEC section 5's C++ reference: 231 (141))."""
    first = run("default.yaml", "controller.tie_break.kappa=0", "loop.max_iterations=10")
    assert first.reason == "budget" and first.metrics.max_qdot_cmd < 1e-9
    plain = run("default.yaml", "controller.tie_break.kappa=0")
    tied = run("default.yaml")
    assert plain.converged and tied.converged
    assert plain.metrics.rfm_iterations > tied.metrics.rfm_iterations + 40
    assert plain.metrics.tie_break_iterations == 0


@pytest.mark.parametrize("deg", [90, 140, 165, 175, 179, 180])
def test_spjasm_converges_without_retreat(deg: int) -> None:
    r = run("viper850_spjasm.yaml", f"scenario.roll_deg={deg}")
    assert r.converged, r.detail
    assert r.metrics.retreat_m < 1e-3
    assert r.metrics.max_qdot_applied <= 0.7 + 1e-12


@pytest.mark.parametrize("deg", [175, 179])
def test_unsaturated_esm_blows_up(deg: int) -> None:
    # Unsaturated in simulation ESM does converge, but only by asking for the camera roll
    # speed 2 lambda tan(theta/2) of SPEC section 2 (22.9 rad/s at 175 deg, 114.6 at 179,
    # lambda = 0.5): the largest joint command is at least that. A run that failed, or one
    # that stayed slow, fails this test.
    r = run("viper850_esm_unsaturated.yaml", f"scenario.roll_deg={deg}")
    assert r.converged, r.detail
    assert r.metrics.max_qdot_cmd >= 2 * 0.5 * math.tan(math.radians(deg) / 2)


def test_joint_limit_is_a_named_failure() -> None:
    # The ViSP simulator's joint 6 stops at +-184 deg: from q6 = 183.3 deg, a start at 170 deg (no tie:
    # the law turns the shorter way, +170 deg of joint 6) cannot turn.
    r = run("default.yaml", "robot.joint_limits=simulator", "robot.q0=[0, -1.5708, 3.1416, 0, 1.5708, 3.2]",
            "scenario.roll_deg=170")
    assert r.reason == "joint_limit"
    assert r.metrics.tie_break_iterations == 0
