"""The loop's per-iteration checks on Python floats (issue 13.7) decide and compute as the NumPy
forms they replaced: the same bits, the same refusals, NaN/Inf/zero-limit corners included; the
simulator's eJe cache gives the true Jacobian of whatever q it is asked about."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.models import viper850
from spjctl.config import load_config
from spjctl.driver import Observation, make_driver
from spjctl.laws import saturate
from spjctl.loop import _finite, _first_out_of_limits
from spjctl.metrics import MetricsAccumulator
from spjctl.safety import SafetyStop, Supervisor
from spjctl.sink import NullSink

RNG = np.random.default_rng(7)


def _fd_eJe(q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """eJe by central differences of the readable fMe (frames()): v = eRf dp/dq, [w]x = eRf dR/dq."""
    chain = viper850.CHAIN
    eRf = chain.fMe(q)[:3, :3].T
    J = np.zeros((6, q.size))
    for i in range(q.size):
        dq = np.zeros(q.size)
        dq[i] = h
        Mp, Mm = chain.fMe(q + dq), chain.fMe(q - dq)
        J[:3, i] = eRf @ (Mp[:3, 3] - Mm[:3, 3]) / (2 * h)
        W = eRf @ (Mp[:3, :3] - Mm[:3, :3]) / (2 * h)
        J[3:, i] = [W[2, 1], W[0, 2], W[1, 0]]
    return J


def test_sim_eJe_cache_is_the_jacobian_of_the_q_asked() -> None:
    d = make_driver(load_config(None, ["driver=viper850-sim", "record.enabled=false"]))
    try:
        obs = d.read()
        J = d.eJe(obs.q)  # the cached one
        np.testing.assert_allclose(J, _fd_eJe(obs.q), atol=1e-8)
        J[0, 0] = 99.0  # a copy: the cache is not changed through it
        np.testing.assert_allclose(d.eJe(obs.q), _fd_eJe(obs.q), atol=1e-8)
        other = obs.q + np.array([0.3, -0.2, 0.1, 0.4, -0.5, 0.6])
        np.testing.assert_allclose(d.eJe(other), _fd_eJe(other), atol=1e-8)
        assert np.abs(d.eJe(other) - d.eJe(obs.q)).max() > 1e-2
        obs.q[1] += 0.25  # the same array changed in place: not the q that was read
        np.testing.assert_allclose(d.eJe(obs.q), _fd_eJe(obs.q), atol=1e-8)
        d.write(np.full(6, 0.1))  # the arm moved: the next read's eJe is of the new q
        obs2 = d.read()
        np.testing.assert_allclose(d.eJe(obs2.q), _fd_eJe(obs2.q), atol=1e-8)
    finally:
        d.close()


def test_saturate_floats_equal_the_array_form() -> None:
    vmax = np.array([2.3, 2.3, 2.3, 7.1, 7.1, 11.0])
    for _ in range(500):
        q = RNG.normal(0.0, 6.0, 6) * RNG.choice([1e-3, 1.0, 10.0])
        ratio = np.max(np.abs(q) / vmax)
        want = q if not ratio > 1.0 else q / ratio
        np.testing.assert_array_equal(saturate(q, vmax), want)
    nan = np.array([0.1, math.nan, 50.0, 0.0, 0.0, 0.0])
    assert saturate(nan, vmax) is nan  # NaN passes through unchanged (np.max propagates it)
    with np.errstate(divide="ignore", invalid="ignore"):
        np.testing.assert_array_equal(saturate(np.array([1.0, 2.0]), np.array([0.0, 1.0])), [0.0, 0.0])
    np.testing.assert_array_equal(saturate(np.array([4.0, -1.0]), 2.0), [2.0, -0.5])  # scalar limit


def test_metrics_maxima_pick_the_first_largest_joint_as_argmax() -> None:
    acc = MetricsAccumulator(np.eye(4), 1e-4)
    acc.step(1, 1.0, 2.0, np.array([0.5, -0.7, 0.7, 0.1]), np.array([0.2, 0.0, -0.2, 0.0]), False)
    m = acc.m
    assert (m.max_qdot_cmd, m.max_qdot_cmd_joint) == (0.7, 2)  # |-0.7| ties with 0.7: the first
    assert (m.max_qdot_applied, m.max_qdot_applied_joint) == (0.2, 1)
    assert m.peak_energy == 0.2 * 0.2 + 0.2 * 0.2
    acc.step(1, 1.0, 2.0, np.array([0.1, math.nan, 9.0, 0.0]), np.array([0.0, 0.0, 0.0, 0.0]), False)
    assert (m.max_qdot_cmd, m.max_qdot_cmd_joint) == (0.7, 2)  # np.argmax -> the NaN: no new max


def _reference_limit(g: Supervisor, qdot: np.ndarray, obs: Observation) -> np.ndarray:
    """Supervisor.limit as it was (NumPy on every step), for its bits and its refusals."""
    if not (np.all(np.isfinite(qdot)) and np.all(np.isfinite(obs.q))):
        raise SafetyStop("nan", "non-finite command or joint position")
    if obs.Z is not None and np.any(np.asarray(obs.Z) <= 0.0):
        raise SafetyStop("point_behind_camera", f"depth {float(np.min(obs.Z)):.3g} m <= 0")
    if g.vmax is not None:
        ratio = float(np.max(np.abs(qdot) / g.vmax))
        if ratio > 1.0 + 1e-9:
            qdot = qdot / ratio
    if g.amax is not None:
        dq = qdot - g.prev
        ratio = float(np.max(np.abs(dq) / (g.amax * g.dt)))
        if ratio > 1.0:
            qdot = g.prev + dq / ratio
    q_next = obs.q + qdot * g.dt
    bad = np.flatnonzero(((q_next < g.lo) & (qdot < 0)) | ((q_next > g.hi) & (qdot > 0)))
    if bad.size:
        raise SafetyStop("joint_limit", "")
    return qdot


@pytest.mark.parametrize("extra", [[], ["safety.accel_limit=3.0"], ["safety.position_margin_deg=5"]])
def test_supervisor_limit_floats_equal_the_array_form(extra: list[str]) -> None:
    cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false", *extra])
    d = make_driver(cfg)
    try:
        g = Supervisor(cfg, d, NullSink())
        lo, hi = d.info.q_min, d.info.q_max
        for i in range(400):
            # joints near their limits half the time, commands in and beyond the speed limit
            q = np.where(RNG.random(6) < 0.5, RNG.uniform(lo, hi), np.where(RNG.random(6) < 0.5, lo, hi) + RNG.normal(
                0.0, 0.01, 6))
            qdot = RNG.normal(0.0, 3.0, 6)
            Z = np.full(4, 0.5) if i % 50 else np.array([0.5, 0.5, -0.1, 0.5])
            obs = Observation(t=0.0, q=q, s=np.zeros((4, 2)), Z=Z, cMo=None)
            g.prev = RNG.normal(0.0, 1.0, 6)
            g._prev_l = g.prev.tolist()
            try:
                want = _reference_limit(g, qdot.copy(), obs)
            except SafetyStop as exc:
                with pytest.raises(SafetyStop) as got:
                    g.limit(qdot.copy(), obs)
                assert got.value.reason == exc.reason
                continue
            np.testing.assert_array_equal(g.limit(qdot.copy(), obs), want)
        bad = Observation(t=0.0, q=np.full(6, math.nan), s=np.zeros((4, 2)), Z=np.ones(4), cMo=None)
        with pytest.raises(SafetyStop, match="non-finite"):
            g.limit(np.zeros(6), bad)
        with pytest.raises(SafetyStop, match="non-finite"):
            g.limit(np.array([0.0, math.inf, 0.0, 0.0, 0.0, 0.0]), obs)
    finally:
        d.close()


def test_feedback_allowance_uses_the_larger_command_in_effect() -> None:
    """The quick test against factor x v_limit alone is only a pre-check: a move above it but within
    factor x (the larger command in effect) x dt + tol passes; above that it is a feedback_jump."""
    cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false", "robot.speed_limit=1.0"])
    d = make_driver(cfg)
    try:
        g = Supervisor(cfg, d, NullSink())
        dt, f, tol = g.dt, g.feedback_factor, g.feedback_tol
        q0 = np.zeros(6)
        g.check_feedback(Observation(t=0.0, q=q0, s=np.zeros((4, 2)), Z=np.ones(4), cMo=None), 4)
        g.prev, g._prev_l = np.full(6, 2.0), [2.0] * 6  # a 2 rad/s command in effect (limit 1)
        step = f * 1.5 * dt + tol  # above f x 1 x dt + tol, below f x 2 x dt + tol
        g.check_feedback(Observation(t=dt, q=q0 + step, s=np.zeros((4, 2)), Z=np.ones(4), cMo=None), 4)
        jump = q0 + step + (f * 2.0 * dt + tol) * 1.01
        with pytest.raises(SafetyStop) as got:
            g.check_feedback(Observation(t=2 * dt, q=jump, s=np.zeros((4, 2)), Z=np.ones(4), cMo=None), 4)
        assert got.value.reason == "feedback_jump" and "joint 1 moved" in got.value.detail
        with pytest.raises(SafetyStop) as got:
            g.check_feedback(Observation(t=3 * dt, q=np.full(5, 0.0), s=np.zeros((4, 2)), Z=np.ones(4), cMo=None), 4)
        assert got.value.reason == "feedback_nan"
    finally:
        d.close()


def test_look_ahead_and_finite_on_floats() -> None:
    lo, hi = [-1.0, -2.0, -math.inf], [1.0, 2.0, math.inf]
    for _ in range(300):
        q, v = RNG.uniform(-1.5, 1.5, 3), RNG.normal(0.0, 5.0, 3)
        q_next = q + v * 0.04
        bad = np.flatnonzero((q_next < lo) | (q_next > hi))
        assert _first_out_of_limits(q.tolist(), v.tolist(), 0.04, lo, hi) == (int(bad[0]) if bad.size else -1)
    assert _finite(np.zeros(3), None, np.ones((2, 2)))
    assert not _finite(np.zeros(3), np.array([[1.0, math.nan]]))
    assert not _finite(np.array([math.inf, -math.inf]))
    assert not _finite([1.0, math.inf])


def test_loop_takes_joint_feedback_as_a_list() -> None:
    """A driver whose Observation.q is a plain list of floats: the float checks take it as the arrays
    did (same outcome and iterations as the simulator's own arrays)."""
    from dataclasses import replace

    from spjctl.loop import run_loop

    cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false"])
    d = make_driver(cfg)
    try:
        want = run_loop(cfg, d)
    finally:
        d.close()
    d = make_driver(cfg)
    sim_read = d.read

    def read_list() -> Observation:
        obs = sim_read()
        return replace(obs, q=obs.q.tolist())

    d.read = read_list  # type: ignore[method-assign]
    try:
        got = run_loop(cfg, d)
    finally:
        d.close()
    assert (got.reason, got.metrics.iterations) == (want.reason, want.metrics.iterations)
