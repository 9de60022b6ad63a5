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
from spjctl.loop import _finite, _first_outside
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
        assert _first_outside(q_next.tolist(), lo, hi) == (int(bad[0]) if bad.size else -1)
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


# -- the loop's hot path takes each float once (issue 13.7, later round) ----------------------------


def test_saturate_floats_equal_saturate() -> None:
    from spjctl.laws import saturate_floats, saturation_limits

    vmax = np.array([2.3, 2.3, 2.3, 7.1, 7.1, 11.0])
    ml = saturation_limits(vmax)
    assert ml == vmax.tolist()
    for _ in range(500):
        q = RNG.normal(0.0, 6.0, 6) * RNG.choice([1e-300, 1e-3, 1.0, 10.0, 1e300])
        got, want = saturate_floats(q, q.tolist(), ml), saturate(q, vmax)
        np.testing.assert_array_equal(got, want)
        assert (got is q) == (want is q)  # unchanged: the same array, as saturate() returns it
    # limits the float form cannot take: saturate() decides (NumPy's x / 0, NaN, Inf, ints, 2-D)
    for bad in ([2.0, 0.0], [2.0, -1.0], [2.0, math.nan], [2.0, math.inf], np.array([2, 3]), np.ones((2, 1))):
        assert saturation_limits(bad) is None
    assert saturation_limits([2.0, 3.0]) == [2.0, 3.0]  # a list of floats is one value per joint


def test_limit_ahead_gives_the_positions_one_period_ahead() -> None:
    cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false"])
    d = make_driver(cfg)
    try:
        g = Supervisor(cfg, d, NullSink())
        lo, hi = d.info.q_min, d.info.q_max
        for _ in range(200):
            q = RNG.uniform(lo, hi)
            qdot = RNG.normal(0.0, 3.0, 6)
            o = Observation(t=0.0, q=q, s=np.zeros((4, 2)), Z=np.full(4, 0.5), cMo=None)
            try:
                got, nxt = g.limit_ahead(qdot.copy(), o)
            except SafetyStop:
                with pytest.raises(SafetyStop):
                    g.limit(qdot.copy(), o)
                continue
            np.testing.assert_array_equal(got, g.limit(qdot.copy(), o))
            assert nxt == (q + got * g.dt).tolist()  # the array form's two roundings, bit for bit
            # a list reading, an int command: the same floats
            got_l, nxt_l = g.limit_ahead(qdot.copy(), Observation(0.0, q.tolist(), o.s, o.Z, None))
            np.testing.assert_array_equal(got_l, got)
            assert nxt_l == nxt
        _, nxt = g.limit_ahead(np.zeros(6, dtype=np.int64), o)
        assert nxt == o.q.tolist()
        counted = (g.scaled_speed, g.scaled_accel)
        with pytest.raises(ValueError, match="a command of 5 values for an arm of 6 joints"):
            g.limit_ahead(np.full(5, 50.0), o)  # beyond every speed limit: refused before it is counted
        with pytest.raises(ValueError):
            g.limit_ahead(np.full((2, 6), 50.0), o)  # 12 values
        assert (g.scaled_speed, g.scaled_accel) == counted
        with pytest.raises(SafetyStop, match="non-finite"):
            g.limit_ahead(np.array([0.0, 0.0, math.nan, 0.0, 0.0, 0.0]), o)
        with pytest.raises(SafetyStop) as e:
            g.limit_ahead(np.zeros(6), Observation(0.0, o.q, o.s, [0.5, 0.5, 0.0, 0.5], None))  # Z as a list
        assert e.value.reason == "point_behind_camera"
    finally:
        d.close()


def test_finite_tests_that_overflow_decide_exactly() -> None:
    """A reading or a command of huge but finite values: its sum overflows to Inf, yet nothing in it
    is NaN or Inf, so it is not refused as non-finite (the exact test decides)."""
    cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false", "robot.saturate=false"])
    d = make_driver(cfg)
    try:
        g = Supervisor(cfg, d, NullSink())
        g.lo, g.hi = np.full(6, -math.inf), np.full(6, math.inf)
        g._lo_l, g._hi_l = g.lo.tolist(), g.hi.tolist()
        huge = Observation(0.0, np.full(6, 1e308), np.zeros((4, 2)), np.ones(4), None)
        g.check_feedback(huge, 4)  # no feedback_nan
        got, nxt = g.limit_ahead(np.zeros(6), huge)
        np.testing.assert_array_equal(got, np.zeros(6))
        assert nxt == [1e308] * 6
        with pytest.raises(SafetyStop) as e:  # and a true Inf still is refused
            g.check_feedback(Observation(0.04, np.array([1e308] * 5 + [math.inf]), huge.s, huge.Z, None), 4)
        assert e.value.reason == "feedback_nan"
    finally:
        d.close()


def test_feedback_bounds_follow_the_time_between_readings() -> None:
    """The pre-check's bounds are kept for one span: a longer gap between readings allows a longer
    move, and the next regular period is held to its own bound again."""
    cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false", "robot.speed_limit=1.0"])
    d = make_driver(cfg)
    try:
        g = Supervisor(cfg, d, NullSink())
        dt, f, tol = g.dt, g.feedback_factor, g.feedback_tol
        s, z = np.zeros((4, 2)), np.ones(4)
        q = np.zeros(6)
        g.check_feedback(Observation(0.0, q, s, z, None), 4)
        g.check_feedback(Observation(dt, q, s, z, None), 4)
        move = (f * 1.0 * 10 * dt + tol) * 0.9  # within the allowance of a 10-period gap
        q = q + move
        g.check_feedback(Observation(11 * dt, q, s, z, None), 4)
        with pytest.raises(SafetyStop) as e:  # the same move in one period: a jump
            g.check_feedback(Observation(12 * dt, q + move, s, z, None), 4)
        assert e.value.reason == "feedback_jump"
    finally:
        d.close()


def test_metrics_step_floats_equal_the_array_form() -> None:
    def reference(acc: MetricsAccumulator, cmd: np.ndarray, app: np.ndarray) -> None:
        m = acc.m
        for arr, key in ((cmd, "max_qdot_cmd"), (app, "max_qdot_applied")):
            a = np.abs(arr)
            j = int(np.argmax(a))
            if a[j] > getattr(m, key):
                setattr(m, key, float(a[j]))
                setattr(m, key + "_joint", j + 1)
        m.peak_energy = max(m.peak_energy, float(app @ app))

    vals = [0.0, -0.0, 0.3, -0.3, 2.0, math.nan, math.inf, -math.inf, 1e-300]
    for _ in range(300):
        got, want = MetricsAccumulator(np.eye(4), 1e-4), MetricsAccumulator(np.eye(4), 1e-4)
        for _ in range(4):
            cmd = np.array(RNG.choice(vals, 5))
            app = np.where(RNG.random(5) < 0.5, np.array(RNG.choice(vals, 5)), RNG.normal(0, 1, 5))
            got.step_floats(1, 0.5, 3.0, cmd.tolist(), app, app.tolist(), False)
            reference(want, cmd, app)
        for key in ("max_qdot_cmd", "max_qdot_cmd_joint", "max_qdot_applied", "max_qdot_applied_joint",
                    "peak_energy"):
            assert getattr(got.m, key) == getattr(want.m, key), key


def test_metrics_to_dict_is_asdict() -> None:
    import dataclasses

    acc = MetricsAccumulator(np.eye(4), 1e-4)
    acc.step(2, 0.1, math.inf, np.array([0.1, -0.2]), np.array([0.1, -0.2]), True)
    m = acc.finish()
    assert m.to_dict() == dataclasses.asdict(m)
    assert list(m.to_dict()) == [f.name for f in dataclasses.fields(m)]


def test_a_sink_derived_from_null_sink_still_gets_every_iteration() -> None:
    """The loop builds no records for NullSink itself; a sink built on it (the bench's fingerprint
    sink, a test's) still receives one record per iteration."""
    from spjctl.loop import run_loop
    from spjctl.sink import IterationRecord

    class Count(NullSink):
        def __init__(self) -> None:
            self.ks: list[int] = []

        def iteration(self, rec: IterationRecord) -> None:
            self.ks.append(rec.k)

    cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false", "loop.max_iterations=12"])
    d = make_driver(cfg)
    try:
        sink = Count()
        res = run_loop(cfg, d, sink)
    finally:
        d.close()
    assert res.reason == "budget" and sink.ks == list(range(12))


@pytest.mark.parametrize("dtype", [np.dtype(np.float64, metadata={"unit": "rad"}), np.dtype(">f8")], ids=["meta", "be"])
def test_float64_arrays_of_another_dtype_object_give_the_same_numbers(dtype: np.dtype) -> None:
    """The hot path tests a float64 array by its dtype's identity; an equal dtype that is another
    object (with metadata) or a byte-swapped float64 takes the converting path: the same results."""
    from spjctl.controller import SIGMA_FULL
    from spjctl.loop import build_controller
    from spjctl.target import Target

    cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false"])
    d = make_driver(cfg)
    try:
        obs = d.read()
        eJe = d.eJe(obs.q)
        odd = Observation(obs.t, obs.q.astype(dtype), obs.s.astype(dtype), obs.Z.astype(dtype), obs.cMo)
        g1, g2 = Supervisor(cfg, d, NullSink()), Supervisor(cfg, d, NullSink())
        g1.check_feedback(obs, 4)
        g2.check_feedback(odd, 4)
        assert g1._ql_prev == g2._ql_prev
        qdot = np.array([0.3, -0.2, 0.1, 0.5, -0.4, 9.0])
        a1, n1 = g1.limit_ahead(qdot, obs)
        a2, n2 = g2.limit_ahead(qdot.astype(dtype), odd)
        assert a1.tobytes() == a2.astype(np.float64).tobytes() and n1 == n2
        target = Target(cfg)
        for sigma in (0, SIGMA_FULL):
            c1, c2 = build_controller(cfg, d, target), build_controller(cfg, d, target)
            c1.sigma = c2.sigma = sigma
            o1 = c1.step(obs.s, obs.Z, obs.cMo, eJe, obs.q)
            o2 = c2.step(odd.s, odd.Z, odd.cMo, eJe, odd.q)
            assert o1.qdot.tobytes() == o2.qdot.tobytes() and (o1.err_norm, o1.sigma) == (o2.err_norm, o2.sigma)
        g2.send(a2.astype(dtype))  # a command of that dtype is sent as float64
        assert g2.prev.dtype == np.float64 and g2._prev_l == a1.tolist()
    finally:
        d.close()
