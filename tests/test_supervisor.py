"""The safety supervisor's stop paths, timing and limits, pinned case by case.

A stub arm keeps a time-stamped journal of what reached it (write / stop); the
watchdog tests run on the real monotonic clock and assert only generous bounds
(the stop is never *early*; it comes within deadline + poll period + slack), the
rest run on the simulated clock, where time is exact.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import pytest

from spjctl.config import ConfigError, load_config
from spjctl.driver import DriverInfo, Observation
from spjctl.rate import MonotonicClock, SimClock
from spjctl.safety import SafetyStop, Supervisor

DT = 0.02  # s: deadline 2 x 20 ms = 40 ms, watchdog poll min(dt / 4, 10 ms) = 5 ms
SLACK = 0.25  # s: scheduling on a shared 2-core machine; a bound, not a speed claim


class Arm:
    """A stub arm: a journal of (what, monotonic time, value), optional clock and faults."""

    def __init__(self, clock: Any = None, simulated: bool = False, n: int = 3) -> None:
        self.info = DriverInfo(
            name="stub",
            n_joints=n,
            q_min=np.radians(np.full(n, -90.0)),
            q_max=np.radians(np.full(n, 90.0)),
            qdot_max=np.array([1.0, 0.5, 2.0])[:n],
            eMc=np.eye(4),
            roll_joint=n - 1,
            simulated=simulated,
        )
        if clock is not None:
            self.clock = clock
        self.journal: list[tuple[str, float, Any]] = []
        self.block_write: threading.Event | None = None  # a write waits for this (or 5 s)
        self.write_delay = 0.0  # s: a write that takes this long, then returns
        self.stop_error: Exception | None = None
        self.stopped = threading.Event()

    def write(self, qdot: np.ndarray) -> None:
        self.journal.append(("write", time.monotonic(), np.array(qdot)))
        if self.block_write is not None:
            self.block_write.wait(5.0)
        time.sleep(self.write_delay)
        self.journal.append(("write_done", time.monotonic(), None))

    def stop(self) -> None:
        self.journal.append(("stop", time.monotonic(), None))
        self.stopped.set()
        if self.block_write is not None:
            self.block_write.set()  # the arm answers the command in flight once it is stopped
        if self.stop_error is not None:
            raise self.stop_error

    def calls(self) -> list[str]:
        return [w for w, _, _ in self.journal if w != "write_done"]


class Events:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def iteration(self, rec: Any) -> None:
        pass

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        self.events.append((kind, data))

    def one(self, kind: str) -> dict[str, Any]:
        found = [d for k, d in self.events if k == kind]
        assert len(found) == 1, self.events
        return found[0]


def obs(q_deg: list[float], Z: float = 1.0) -> Observation:
    return Observation(0.0, np.radians(q_deg), np.zeros((4, 2)), np.full(4, Z), None)


def make(*sets: str, clock: Any = None, simulated: bool = False, accel: Any = None) -> tuple[Supervisor, Arm, Events]:
    cfg = load_config(None, [f"loop.dt={DT}", *sets])
    if accel is not None:  # per-joint values for the 3-joint stub (the config is checked against a 6-joint model)
        cfg.safety.accel_limit = accel
    arm, sink = Arm(clock, simulated), Events()
    return Supervisor(cfg, arm, sink), arm, sink  # type: ignore[arg-type]


# -- the watchdog (real time) --------------------------------------------------------------------
def test_watchdog_stops_a_stuck_loop_after_the_deadline_and_within_one_poll() -> None:
    g, arm, sink = make(clock=MonotonicClock())
    assert g.deadline == pytest.approx(2 * DT)
    poll = min(DT / 4.0, 0.01)
    g.send(np.array([0.1, 0.0, 0.0]))  # the arm moves; then the loop is stuck (we wait here)
    t_sent = arm.journal[-1][1]  # the command took effect when write() returned
    assert arm.stopped.wait(5.0), "the watchdog never stopped the arm"
    t_stop = next(t for w, t, _ in arm.journal if w == "stop")
    waited = t_stop - t_sent
    assert waited > g.deadline  # never before the deadline
    assert waited <= g.deadline + poll + SLACK, waited
    assert arm.calls() == ["write", "stop"]
    # the loop wakes up: its next command is refused and nothing more is sent
    with pytest.raises(SafetyStop) as e:
        g.send(np.array([0.1, 0.0, 0.0]))
    assert e.value.reason == "deadline" and e.value.detail.startswith("watchdog:")
    g.stop("deadline", e.value.detail)
    assert arm.calls() == ["write", "stop"]  # the final stop was not sent twice
    ss = sink.one("safety_stop")
    assert ss["stop_sent_by"] == "watchdog" and ss["stop_delivered"] is True and "stops" not in ss
    assert ss["trigger"]["reason"] == "deadline" and "while the arm moved" in ss["trigger"]["detail"]
    assert ss["commands_sent"] == 1


def test_watchdog_leaves_an_arm_at_rest_alone() -> None:
    g, arm, sink = make(clock=MonotonicClock())
    g.send(np.zeros(3))  # a zero command: the arm is not moving, nothing ages
    time.sleep(4 * g.deadline)
    assert arm.calls() == ["write"]
    g.stop("converged", "done")
    assert arm.calls() == ["write", "stop"]
    assert sink.one("safety_stop")["stop_sent_by"] == "loop" and "trigger" not in sink.one("safety_stop")


def test_command_in_flight_when_the_watchdog_fires_is_stopped_after_it_returns() -> None:
    g, arm, sink = make(clock=MonotonicClock())
    g.send(np.array([0.1, 0.0, 0.0]))
    arm.write_delay = g.deadline + 0.1  # the next command takes longer than the deadline, then lands
    with pytest.raises(SafetyStop) as e:
        g.send(np.array([0.2, 0.0, 0.0]))
    assert e.value.reason == "deadline" and e.value.detail.startswith("watchdog:")
    g.stop("deadline", e.value.detail)  # joins the watchdog
    # the watchdog fired during the write, waited for it, then stopped the arm: once, after it
    assert [w for w, _, _ in arm.journal] == ["write", "write_done", "write", "write_done", "stop"]
    ss = sink.one("safety_stop")
    assert ss["stop_sent_by"] == "watchdog" and "stops" not in ss and ss["stop_attempts"] == 1


def test_command_hung_when_the_watchdog_fires_is_followed_by_a_second_stop() -> None:
    g, arm, sink = make(clock=MonotonicClock())
    g.send(np.array([0.1, 0.0, 0.0]))
    arm.block_write = threading.Event()  # the next command hangs (until the arm is stopped)
    with pytest.raises(SafetyStop) as e:
        g.send(np.array([0.2, 0.0, 0.0]))
    assert e.value.reason == "deadline"
    # write (in flight) -> watchdog Stop -> the write returns -> Stop again; nothing after it
    assert arm.calls() == ["write", "write", "stop", "stop"]
    kinds = [w for w, _, _ in arm.journal]
    assert kinds.index("stop") < kinds.index("write_done", 2)  # the first stop came during the write
    with pytest.raises(SafetyStop):
        g.send(np.zeros(3))
    g.stop("deadline", e.value.detail)
    assert arm.calls() == ["write", "write", "stop", "stop"]
    ss = sink.one("safety_stop")
    assert ss["stops"] == 2 and ss["stop_delivered"] is True
    assert ss["stop_sent_by"] == "loop (a command was in flight during the watchdog stop)"
    assert ss["trigger"]["reason"] == "deadline"
    assert ss["commands_sent"] == 1  # the one in flight is not counted as delivered


def test_watchdog_only_in_real_time_and_when_enabled() -> None:
    g, _, _ = make(clock=SimClock())
    assert g._watchdog is None  # simulated time cannot stall: the loop's own check suffices
    g, arm, _ = make("safety.watchdog=false", clock=MonotonicClock())
    g.send(np.array([0.1, 0.0, 0.0]))
    time.sleep(4 * g.deadline)
    assert arm.calls() == ["write"]  # no thread stopped it...
    with pytest.raises(SafetyStop) as e:  # ...but the loop's own check does, at its next step
        g.begin(1)
    assert e.value.reason == "deadline" and "at the start of iteration 1" in e.value.detail
    g.stop("deadline", "x")


def test_a_simulator_run_in_real_time_gets_the_wall_clock() -> None:
    g, _arm, _ = make("loop.realtime=true", simulated=True)  # the stub has no clock of its own
    assert isinstance(g.clock, MonotonicClock) and g._watchdog is not None
    g.begin(0)
    g.begin(1)
    t = g.timing()
    assert t is not None and t.clock == "real" and t.iterations == 2
    g.stop("budget", "x")
    g2, _, _ = make(simulated=True)
    assert g2.clock is None and g2.timing() is None


# -- the deadline on a simulated clock (exact) --------------------------------------------------------
def test_deadline_is_strict_on_the_simulated_clock() -> None:
    clock = SimClock()
    g, arm, _ = make(clock=clock)
    g.send(np.array([0.1, 0.0, 0.0]))
    clock.sleep(g.deadline)  # exactly the deadline: still allowed
    g.begin(1)
    g.send(np.array([0.1, 0.0, 0.0]))  # a fresh command restarts the age
    clock.sleep(g.deadline)
    g.begin(2)
    clock.sleep(1e-6)
    with pytest.raises(SafetyStop) as e:
        g.send(np.array([0.1, 0.0, 0.0]))
    assert e.value.reason == "deadline"
    assert e.value.detail == (
        "before sending a command: the arm ran 40.0 ms on one command, deadline 40.0 ms "
        "(loop.deadline_factor x loop.dt)"
    )
    assert len([c for c in arm.calls() if c == "write"]) == 2


def test_an_arm_at_rest_has_no_deadline() -> None:
    clock = SimClock()
    g, _, _ = make(clock=clock)
    g.send(np.array([0.1, 0.0, 0.0]))
    g.send(np.zeros(3))  # stopped by a zero command
    clock.sleep(100 * g.deadline)
    g.begin(3)  # no stop
    g.send(np.array([0.1, 0.0, 0.0]))


# -- the end ----------------------------------------------------------------------------------------
def test_stop_that_fails_is_recorded_as_not_delivered() -> None:
    g, arm, sink = make()
    g.send(np.array([0.1, 0.0, 0.0]))
    arm.stop_error = RuntimeError("socket closed")
    g.stop("error", "boom")
    ss = sink.one("safety_stop")
    assert ss["stop_delivered"] is False and ss["stop_error"] == "RuntimeError: socket closed"
    assert ss["stop_attempts"] == 3 and arm.calls() == ["write", "stop", "stop", "stop"]  # retried
    assert ss["reason"] == "error" and ss["detail"] == "boom" and ss["dry_run"] is False
    assert g.stop_sent


def test_nothing_is_sent_after_the_stop_even_past_the_deadline() -> None:
    clock = SimClock()
    g, arm, _ = make(clock=clock)
    g.send(np.array([0.1, 0.0, 0.0]))
    g.stop("converged", "done")
    clock.sleep(10 * g.deadline)  # the arm is stopped: no command is in effect, nothing ages
    g.begin(5)
    with pytest.raises(SafetyStop) as e:
        g.send(np.zeros(3))
    assert (e.value.reason, e.value.detail) == ("deadline", "the arm was already stopped")
    assert arm.calls() == ["write", "stop"]


def test_nothing_is_sent_after_the_stop() -> None:
    g, arm, sink = make()
    g.send(np.array([0.1, 0.0, 0.0]))
    g.stop("converged", "done")
    with pytest.raises(SafetyStop) as e:
        g.send(np.zeros(3))
    assert (e.value.reason, e.value.detail) == ("deadline", "the arm was already stopped")
    assert arm.calls() == ["write", "stop"]
    assert [k for k, _ in sink.events] == ["safety_stop"]  # no clock: no timing event


def test_timing_event_follows_the_safety_stop_on_a_clocked_arm() -> None:
    g, _, sink = make(clock=SimClock())
    g.begin(0)
    g.begin(1)
    g.stop("budget", "2 iterations")
    assert [k for k, _ in sink.events] == ["safety_stop", "timing"]
    t = sink.one("timing")
    assert t["clock"] == "simulated" and t["iterations"] == 2 and t["dt"] == DT


def test_safety_stop_counts_what_was_sent_and_shaped() -> None:
    g, _, sink = make("safety.accel_limit=5.0")  # 5 rad/s^2 x 20 ms = 0.1 rad/s per period
    o = obs([0, 0, 0])
    g.send(g.limit(np.array([0.05, 0.0, 0.0]), o))  # within both limits
    g.send(g.limit(np.array([0.3, 0.0, 0.0]), o))  # accel-limited: 0.05 -> 0.15
    g.send(g.limit(np.array([2.0, 0.0, 0.0]), o))  # speed-limited to 1.0, then accel to 0.25
    assert g.prev == pytest.approx([0.25, 0.0, 0.0])
    g.stop("budget", "x")
    ss = sink.one("safety_stop")
    assert (ss["commands_sent"], ss["speed_scaled"], ss["accel_scaled"]) == (3, 1, 2)


def test_safety_stop_is_str_of_reason_and_detail() -> None:
    e = SafetyStop("joint_limit", "joint 2 at 44.0 deg")
    assert str(e) == "joint_limit: joint 2 at 44.0 deg"
    assert (e.reason, e.detail) == ("joint_limit", "joint 2 at 44.0 deg")


# -- limits -----------------------------------------------------------------------------------------------
def test_speed_limit_boundary_is_round_off_only() -> None:
    g, _, _ = make()
    at = np.array([0.5, 0.5 * (1 + 1e-10), 0.0])  # joint 2's limit is 0.5: 1e-10 over is round-off
    out = g.limit(at, obs([0, 0, 0]))
    assert out.tobytes() == at.tobytes() and g.scaled_speed == 0
    over = np.array([0.0, 0.5 * 1.001, 0.0])
    np.testing.assert_allclose(g.limit(over, obs([0, 0, 0])), [0.0, 0.5, 0.0], rtol=1e-15)
    assert g.scaled_speed == 1


def test_acceleration_limit_boundary_and_direction() -> None:
    g, _, _ = make(accel=[5.0, 5.0, 5.0])  # 0.1 rad/s per period
    exactly = np.array([0.1, -0.1, 0.0])
    assert g.limit(exactly, obs([0, 0, 0])).tobytes() == exactly.tobytes() and g.scaled_accel == 0
    g.send(np.array([-0.3, 0.0, 0.0]))  # previous command (sent as is: limit() was not asked)
    # from -0.3 towards +0.3: the change 0.6 is scaled to 0.1, so -0.2 (not +0.4 or -0.4)
    np.testing.assert_allclose(g.limit(np.array([0.3, 0.0, 0.0]), obs([0, 0, 0])), [-0.2, 0.0, 0.0])
    assert g.scaled_accel == 1


def test_unsaturated_simulator_is_not_speed_limited_but_a_real_arm_is() -> None:
    fast = np.array([3.0, 0.0, 0.0])
    g, _, _ = make("robot.saturate=false", simulated=True)
    assert g.vmax is None
    np.testing.assert_array_equal(g.limit(fast, obs([0, 0, 0])), fast)
    for sets, sim in ((["robot.saturate=false"], False), (["robot.saturate=true"], True), ([], False)):
        g, _, _ = make(*sets, simulated=sim)
        np.testing.assert_allclose(g.limit(fast, obs([0, 0, 0])), [1.0, 0.0, 0.0])


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_position_margin_on_both_sides(sign: float) -> None:
    g, _, _ = make()  # a real arm: 5 deg before the +-90 deg limits
    step = math.radians(1.0) / DT  # one degree per period
    # from 83.5 deg one degree on: 84.5 < 85, allowed; from 84.5: 85.5 > 85, refused
    np.testing.assert_array_equal(g.limit(np.array([sign * step, 0, 0]), obs([sign * 83.5, 0, 0])),
                                  [sign * step, 0, 0])
    with pytest.raises(SafetyStop) as e:
        g.limit(np.array([sign * step, 0, 0]), obs([sign * 84.5, 0, 0]))
    assert e.value.reason == "joint_limit"
    assert e.value.detail == (
        f"joint 1 at {sign * 84.5:.2f} deg would enter the 5 deg margin of its limit ({sign * 90.0:.1f} deg)"
    )
    # moving away from the limit inside the margin is allowed, on both sides
    back = np.array([-sign * step, 0, 0])
    np.testing.assert_array_equal(g.limit(back, obs([sign * 88.0, 0, 0])), back)
    still = np.zeros(3)  # and so is standing still there
    np.testing.assert_array_equal(g.limit(still, obs([sign * 88.0, 0, 0])), still)


def test_configured_margin_and_simulator_default() -> None:
    step = math.radians(1.0) / DT
    gs, _, _ = make(simulated=True)  # no margin: the limit itself
    gs.limit(np.array([step, 0, 0]), obs([88.9, 0, 0]))
    with pytest.raises(SafetyStop) as e:
        gs.limit(np.array([step, 0, 0]), obs([89.1, 0, 0]))
    assert "0 deg margin of its limit (90.0 deg)" in e.value.detail
    g10, _, _ = make("safety.position_margin_deg=10", simulated=True)
    g10.limit(np.array([step, 0, 0]), obs([78.9, 0, 0]))
    with pytest.raises(SafetyStop) as e:
        g10.limit(np.array([step, 0, 0]), obs([79.1, 0, 0]))
    assert "10 deg margin of its limit (90.0 deg)" in e.value.detail


def test_non_finite_joint_position_stops() -> None:
    g, _, _ = make()
    o = obs([0, 0, 0])
    o.q[1] = np.nan
    with pytest.raises(SafetyStop) as e:
        g.limit(np.zeros(3), o)
    assert (e.value.reason, e.value.detail) == ("nan", "non-finite command or joint position")
    o = obs([0, 0, 0], Z=-0.5)
    with pytest.raises(SafetyStop) as e:
        g.limit(np.zeros(3), o)
    assert e.value.reason == "point_behind_camera" and e.value.detail == "depth -0.5 m <= 0"


def test_dry_run_shapes_but_sends_nothing_and_the_ramp_goes_on() -> None:
    g, arm, sink = make("dry_run=true", "safety.accel_limit=5.0")
    o = obs([0, 0, 0])
    shaped = []
    for _ in range(4):
        q = g.limit(np.array([0.35, 0.0, 0.0]), o)
        g.send(q)
        shaped.append(float(q[0]))
    assert shaped == pytest.approx([0.1, 0.2, 0.3, 0.35])  # the ramp continues from what would have been sent
    g.stop("budget", "x")
    assert arm.calls() == ["stop"]  # only the final stop reached the arm
    ss = sink.one("safety_stop")
    assert ss["dry_run"] is True and ss["commands_sent"] == 0 and ss["accel_scaled"] == 3


def test_accel_limit_of_another_joint_count_is_refused() -> None:
    # The config is checked against the driver's model at load; a driver whose arm has another
    # joint count (here the 3-joint stub) is caught by the supervisor itself.
    with pytest.raises(ConfigError) as e:
        make(accel=[1.0, 2.0])
    assert str(e.value) == "safety.accel_limit: needs one positive value or 3 of them (got [1.0, 2.0])"
    g, _, _ = make(accel=[1.0, 2.0, 3.0])
    np.testing.assert_array_equal(g.amax, [1.0, 2.0, 3.0])


def test_accel_limit_one_value_for_every_joint() -> None:
    g, _, _ = make("safety.accel_limit=2")
    assert g.amax is not None and g.amax.dtype == np.float64
    np.testing.assert_array_equal(g.amax, [2.0, 2.0, 2.0])


# -- feedback plausibility (hand-derived bounds) -------------------------------------------------------
# bound per joint = feedback_speed_factor (3) x v_ref x span + 0.5 deg, v_ref = the larger of the
# joint's speed limit (1.0, 0.5, 2.0 rad/s) and the commands in effect; span = time between the
# readings, never less than dt.
TOL = math.radians(0.5)


def reading(t: float, q: list[float], **kw: Any) -> Observation:
    return Observation(t, np.array(q, dtype=np.float64), np.zeros((4, 2)), np.ones(4), None, **kw)


@pytest.mark.parametrize("q", [[0.0, np.nan, 0.0], [0.0, 0.0, np.inf], [0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
def test_feedback_that_is_not_one_finite_value_per_joint(q: list[float]) -> None:
    g, _, _ = make()
    with pytest.raises(SafetyStop) as e:
        g.check_feedback(reading(0.0, q), 4)
    assert e.value.reason == "feedback_nan" and "(expected 3 finite values)" in e.value.detail


def test_feedback_jump_bound_over_the_time_between_readings() -> None:
    g, _, _ = make()
    g.check_feedback(reading(0.0, [5.0, 5.0, 5.0]), 4)  # the first reading has nothing to jump from
    bound = 3.0 * 0.5 * 0.1 + TOL  # joint 2, 100 ms later
    g.check_feedback(reading(0.1, [5.0, 5.0 + bound * (1 - 1e-9), 5.0]), 4)
    g2, _, _ = make()
    g2.check_feedback(reading(1.0, [0.0, 0.0, 0.0]), 4)
    with pytest.raises(SafetyStop) as e:  # 1.0 -> 1.1 s: the same 100 ms span
        g2.check_feedback(reading(1.1, [0.0, -bound * (1 + 1e-6), 0.0]), 4)
    assert e.value.reason == "feedback_jump"
    assert e.value.detail.startswith("joint 2 moved ") and " in 100 ms " in e.value.detail
    assert "plausible at most 3 x 0.5 rad/s + 0.5 deg" in e.value.detail
    g3, _, _ = make()  # exactly on the bound (the same float operations): still plausible
    g3.check_feedback(reading(0.0, [0.0, 0.0, 0.0]), 4)
    g3.check_feedback(reading(0.1, [0.0, 3.0 * 0.5 * 0.1 + math.radians(0.5), 0.0]), 4)


@pytest.mark.parametrize("t2", [0.005, math.nan, None], ids=["closer-than-dt", "nan-time", "no-time"])
def test_feedback_span_is_at_least_dt(t2: float) -> None:
    g, _, _ = make()
    g.check_feedback(reading(0.0, [0.0, 0.0, 0.0]), 4)
    at_dt = 3.0 * 1.0 * DT + TOL  # joint 1 over one dt, whatever the readings' times say
    g.check_feedback(reading(t2, [at_dt * (1 - 1e-9), 0.0, 0.0]), 4)
    g.check_feedback(reading(t2, [at_dt * (1 - 1e-9), 0.0, 0.0]), 4)  # no motion at all: fine
    with pytest.raises(SafetyStop) as e:
        g.check_feedback(reading(t2, [2 * at_dt, 0.0, 0.0]), 4)
    assert e.value.reason == "feedback_jump" and " in 20 ms " in e.value.detail


def test_feedback_bound_follows_the_commands_in_effect() -> None:
    g, _, _ = make("robot.saturate=false", simulated=True)  # a command above the limit goes out
    g.check_feedback(reading(0.0, [0.0, 0.0, 0.0]), 4)
    g.send(np.array([0.0, 0.0, 4.0]))  # joint 3: 4 rad/s, twice its 2 rad/s limit
    step = 3.0 * 4.0 * 0.1 + TOL
    g.check_feedback(reading(0.1, [0.0, 0.0, step * (1 - 1e-9)]), 4)
    g.send(np.zeros(3))  # the arm is told to stop: it decelerates, the previous command still counts
    g.check_feedback(reading(0.2, [0.0, 0.0, 2 * step * (1 - 1e-9)]), 4)
    g.send(np.zeros(3))
    with pytest.raises(SafetyStop) as e:  # two readings after the command, only the limit counts
        g.check_feedback(reading(0.3, [0.0, 0.0, 2 * step * (1 - 1e-9) + step * (1 - 1e-9)]), 4)
    assert e.value.reason == "feedback_jump" and "joint 3" in e.value.detail


def test_feedback_jump_names_the_worst_joint() -> None:
    g, _, _ = make()
    g.check_feedback(reading(0.0, [0.0, 0.0, 0.0]), 4)
    # joint 1 is 3x its bound, joint 3 2x its (bounds 3 x 1.0 x dt + tol and 3 x 2.0 x dt + tol): joint 1
    # is the worse by ratio though joint 3 moved farther
    b1, b3 = 3.0 * 1.0 * DT + TOL, 3.0 * 2.0 * DT + TOL
    with pytest.raises(SafetyStop) as e:
        g.check_feedback(reading(DT, [3 * b1, 0.0, 2 * b3]), 4)
    assert e.value.detail.startswith("joint 1 moved")


@pytest.mark.parametrize(
    ("s", "Z", "got"),
    [((3, 2), (4,), 3), ((4, 2), (3,), 4), ((6,), (4,), 6), ((5, 2), None, 5), ((2, 2, 2), (4,), 8)],
)
def test_a_valid_measurement_must_have_every_point(s: tuple[int, ...], Z: tuple[int, ...] | None, got: int) -> None:
    g, _, _ = make()
    o = Observation(0.0, np.zeros(3), np.zeros(s), None if Z is None else np.ones(Z), None)
    with pytest.raises(SafetyStop) as e:
        g.check_feedback(o, 4)
    assert e.value.reason == "partial_detection"
    assert e.value.detail == f"the camera reported {got} of the target's 4 points as a valid measurement"


def test_an_invalid_or_depthless_measurement_is_not_partial() -> None:
    g, _, _ = make()
    g.check_feedback(Observation(0.0, np.zeros(3), np.zeros((2, 2)), np.ones(2), None, valid=False), 4)
    g.check_feedback(Observation(0.0, np.zeros(3), None, None, None), 4)  # type: ignore[arg-type]
    g.check_feedback(Observation(0.0, np.zeros(3), np.zeros((4, 2)), None, None), 4)


# -- stop attempts -------------------------------------------------------------------------------------
def test_a_stop_that_fails_then_succeeds_is_retried_and_logged() -> None:
    g, arm, sink = make()
    g.send(np.array([0.1, 0.0, 0.0]))
    failures = [RuntimeError("attempt 1"), RuntimeError("attempt 2")]
    real = arm.stop

    def flaky() -> None:
        real()
        if failures:
            raise failures.pop(0)

    arm.stop = flaky  # type: ignore[method-assign]
    g.stop("converged", "done")
    ss = sink.one("safety_stop")
    assert ss["stop_delivered"] is True and ss["stop_attempts"] == 3 and ss["stop_retried"] is True
    assert ss["stop_error"] == "RuntimeError: attempt 2"  # the last failure
    assert ss["stop_errors"] == ["RuntimeError: attempt 1", "RuntimeError: attempt 2"]


def test_a_stop_that_works_the_second_time_was_retried() -> None:
    g, arm, sink = make()
    real, failed = arm.stop, []

    def once() -> None:
        real()
        if not failed:
            failed.append(1)
            raise RuntimeError("busy")

    arm.stop = once  # type: ignore[method-assign]
    g.stop("converged", "done")
    ss = sink.one("safety_stop")
    assert ss["stop_attempts"] == 2 and ss["stop_retried"] is True and ss["stop_delivered"] is True


def test_a_first_time_stop_is_not_retried_and_long_errors_are_cut() -> None:
    g, _, sink = make()
    g.stop("converged", "done")
    ss = sink.one("safety_stop")
    assert ss["stop_attempts"] == 1 and ss["stop_retried"] is False and "stop_error" not in ss
    g2, arm2, sink2 = make("safety.stop_attempts=1")
    arm2.stop_error = RuntimeError("x" * 1000)
    g2.stop("error", "boom")
    ss2 = sink2.one("safety_stop")
    assert ss2["stop_error"] == ("RuntimeError: " + "x" * 1000)[:300] and ss2["stop_attempts"] == 1


# -- odds and ends ------------------------------------------------------------------------------------------
def test_speed_ratio_of_exactly_one_plus_round_off_is_left_alone() -> None:
    g, _, _ = make()
    at = np.array([1.0 + 1e-9, 0.0, 0.0])  # joint 1's limit is 1.0: the ratio is exactly the threshold
    assert g.limit(at, obs([0, 0, 0])).tobytes() == at.tobytes() and g.scaled_speed == 0
    for _ in range(2):
        g.limit(np.array([2.0, 0.0, 0.0]), obs([0, 0, 0]))
    assert g.scaled_speed == 2


@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_a_next_position_exactly_on_the_limit_is_allowed(side: float) -> None:
    g, _, _ = make(simulated=True)  # no margin: the limit is +-90 deg
    q = [side * 90.0, 0.0, 0.0]
    tiny = np.array([side * 1e-300, 0.0, 0.0])  # towards the limit, but q + qdot dt == q exactly
    np.testing.assert_array_equal(g.limit(tiny, obs(q)), tiny)


def test_a_clock_without_realtime_is_simulated_time() -> None:
    class Bare:  # a driver clock that does not say: taken as simulated (no watchdog thread)
        def now(self) -> float:
            return 0.0

        def sleep(self, s: float) -> None:
            pass

    g, _, _ = make(clock=Bare())
    assert g._watchdog is None
    g2, _, _ = make(clock=MonotonicClock())
    assert g2._watchdog is not None and g2._watchdog.daemon  # a forgotten supervisor never keeps a process alive
    g2.stop("budget", "x")
    assert not g2._watchdog.is_alive()


def test_hung_command_the_watchdog_waits_for_at_most_twice_the_deadline() -> None:
    # dt 0.2 s: deadline 0.4 s; the watchdog waits max(2 x 0.4, 0.5) = 0.8 s for a hung call.
    g, arm, _ = make("loop.dt=0.2", clock=MonotonicClock())
    g.send(np.array([0.1, 0.0, 0.0]))
    t_sent = arm.journal[-1][1]
    arm.block_write = threading.Event()
    with pytest.raises(SafetyStop):
        g.send(np.array([0.1, 0.0, 0.0]))
    t_stop = next(t for w, t, _ in arm.journal if w == "stop")
    assert 0.4 + 0.8 - 0.02 <= t_stop - t_sent <= 0.4 + 0.8 + 0.01 + SLACK, t_stop - t_sent
    g.stop("deadline", "x")


def test_feedback_jump_across_zero_is_seen() -> None:
    # -0.5 rad -> +0.5 rad in 100 ms: a 1 rad jump whose end points sum to zero (a check that
    # compared |a + b| instead of |a - b| would see nothing); joint 1's bound is 3 x 1.0 x 0.1 + tol
    g, _, _ = make()
    g.check_feedback(reading(0.0, [-0.5, 0.0, 0.0]), 4)
    with pytest.raises(SafetyStop) as e:
        g.check_feedback(reading(0.1, [0.5, 0.0, 0.0]), 4)
    assert e.value.reason == "feedback_jump" and e.value.detail.startswith("joint 1 moved 57.30 deg"), e.value.detail


def test_plain_lists_and_float32_arrays_are_taken_as_float64() -> None:
    # a driver may hand Python lists or float32 arrays: the same decisions and numbers as float64
    g, arm, _ = make(simulated=True)
    o = Observation(0.0, [0.0, 0.1, 0.0], [[0.0, 0.0]] * 4, [1.0] * 4, None)  # type: ignore[arg-type]
    g.check_feedback(o, 4)
    out = g.limit([0.5, 0.25, 0.0], o)  # type: ignore[arg-type]
    assert type(out) is np.ndarray and out.dtype == np.float64 and out.tolist() == [0.5, 0.25, 0.0]
    out32 = g.limit(np.array([0.5, 0.25, 0.0], dtype=np.float32), o)
    assert out32.dtype == np.float64 and out32.tolist() == [0.5, 0.25, 0.0]
    g.send([0.5, 0.25, 0.0])  # type: ignore[arg-type]
    sent = arm.journal[-2][2]
    assert sent.dtype == np.float64 and sent.tolist() == [0.5, 0.25, 0.0]
    with pytest.raises(SafetyStop) as e:  # 3 joints given as a list of 2: refused, not a traceback
        g.check_feedback(Observation(0.02, [0.0, 0.1], np.zeros((4, 2)), np.ones(4), None), 4)  # type: ignore[arg-type]
    assert e.value.reason == "feedback_nan"


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_margin_refusal_names_the_joint_that_enters_it_not_its_neighbours(sign: float) -> None:
    # joint 1 stands still inside the margin (allowed), joint 2 moves away from its limit far
    # from it, joint 3 enters the margin: the refusal names joint 3 and its limit
    g, _, _ = make()  # a real arm: 5 deg before the +-90 deg limits
    step = math.radians(1.0) / DT
    with pytest.raises(SafetyStop) as e:
        g.limit(np.array([0.0, -sign * step, sign * step]), obs([-sign * 88.0, 0.0, sign * 84.5]))
    assert e.value.detail == (
        f"joint 3 at {sign * 84.5:.2f} deg would enter the 5 deg margin of its limit ({sign * 90.0:.1f} deg)"
    )


def test_a_joint_with_a_zero_speed_limit_never_moves() -> None:
    # a driver declaring 0 rad/s for joint 2: any command on it scales the whole command to zero
    # (|0.1| / 0 = inf), a command without it goes out unchanged
    import dataclasses

    cfg = load_config(None, [f"loop.dt={DT}"])
    arm, sink = Arm(None, True), Events()
    arm.info = dataclasses.replace(arm.info, qdot_max=np.array([1.0, 0.0, 2.0]))
    g = Supervisor(cfg, arm, sink)  # type: ignore[arg-type]
    assert g.limit(np.array([0.0, 0.1, 0.0]), obs([0, 0, 0])).tolist() == [0.0, 0.0, 0.0]
    assert g.limit(np.array([0.5, 0.0, 1.0]), obs([0, 0, 0])).tolist() == [0.5, 0.0, 1.0]


# -- what the mutation run (tools/mutation.py safety) found unguarded -------------------------------------
def _arm_with(**info: Any) -> Arm:
    import dataclasses

    arm = Arm(None, True)
    arm.info = dataclasses.replace(arm.info, **info)
    return arm


@pytest.mark.parametrize("name", ["q_min", "q_max", "qdot_max"])
@pytest.mark.parametrize("value", [np.zeros(2), np.zeros(4), np.float64(1.0), np.zeros((1, 3))], ids=str)
def test_a_driver_table_without_one_value_per_joint_is_refused(name: str, value: np.ndarray) -> None:
    # the per-joint checks zip these tables with the readings: a short one would leave a joint unchecked
    cfg = load_config(None, [f"loop.dt={DT}"])
    with pytest.raises(ValueError) as e:
        Supervisor(cfg, _arm_with(**{name: value}), Events())  # type: ignore[arg-type]
    assert str(e.value) == f"driver stub: info.{name} has shape {value.shape}, not (3,) (one value per joint)"


def test_a_reading_with_a_missing_value_is_refused_as_non_finite() -> None:
    # a driver that builds its reading from values one of which is missing: an object array holding
    # None, taken as float64 (None -> NaN), so a named refusal and not a TypeError from the checks
    g, arm, _ = make()
    missing = Observation(0.0, np.array([0.0, None, 0.0], dtype=object), np.zeros((4, 2)), np.ones(4), None)
    with pytest.raises(SafetyStop) as e:
        g.check_feedback(missing, 4)
    assert e.value.reason == "feedback_nan"
    assert e.value.detail == "joint feedback [ 0. nan  0.] (expected 3 finite values)"
    with pytest.raises(SafetyStop) as e:
        g.limit(np.zeros(3), missing)
    assert (e.value.reason, e.value.detail) == ("nan", "non-finite command or joint position")
    assert arm.calls() == []


def test_send_hands_the_driver_float64_whatever_it_is_given() -> None:
    # an integer zero hold (np.zeros(n, int)) reaches the driver as float64 zeros, like every command
    g, arm, _ = make()
    g.send(np.zeros(3, dtype=np.int64))
    g.send(np.array([1, 0, 0], dtype=np.int32))
    sent = [v for w, _, v in arm.journal if w == "write"]
    assert [v.dtype for v in sent] == [np.float64, np.float64]
    assert [v.tolist() for v in sent] == [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    assert g.prev.dtype == np.float64 and g.prev.tolist() == [1.0, 0.0, 0.0]


def test_feedback_jump_names_the_joint_past_its_allowance_not_one_within_it() -> None:
    # allowances over one dt (3 x v x 20 ms + 0.5 deg): joint 2 0.03 + 0.00873 = 0.03873 rad,
    # joint 3 0.12 + 0.00873 = 0.12873 rad. Joint 3 moves 0.13 rad (1 % past), joint 2 0.035
    # (within: 90 % of its allowance, though 165 % of 3 x v x dt without the tolerance).
    g, _, _ = make()
    g.check_feedback(reading(0.0, [0.0, 0.0, 0.0]), 4)
    with pytest.raises(SafetyStop) as e:
        g.check_feedback(reading(DT, [0.0, 0.035, 0.13]), 4)
    assert e.value.reason == "feedback_jump"
    # 0.13 rad = 7.45 deg, 0.13 / 0.02 = 6.5 rad/s
    assert e.value.detail == "joint 3 moved 7.45 deg in 20 ms (6.5 rad/s; plausible at most 3 x 2 rad/s + 0.5 deg)"


def test_feedback_jump_with_no_tolerance_names_the_moving_joint_not_a_locked_one() -> None:
    # joint 1 is locked (speed limit 0) and still: its allowance is 0 and its move 0, which is not a
    # jump (0 > 0 is false); joint 2 jumps. The refusal names joint 2.
    cfg = load_config(None, [f"loop.dt={DT}", "safety.feedback_tolerance_deg=0"])
    g = Supervisor(cfg, _arm_with(qdot_max=np.array([0.0, 0.5, 2.0])), Events())  # type: ignore[arg-type]
    g.check_feedback(reading(0.0, [0.0, 0.0, 0.0]), 4)
    g.check_feedback(reading(DT, [0.0, 0.02, 0.0]), 4)  # joint 2 within 3 x 0.5 x 0.02 = 0.03 rad
    with pytest.raises(SafetyStop) as e:
        g.check_feedback(reading(2 * DT, [0.0, 0.06, 0.0]), 4)  # 0.04 rad: past it
    assert e.value.detail == "joint 2 moved 2.29 deg in 20 ms (2 rad/s; plausible at most 3 x 0.5 rad/s + 0 deg)"


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_margin_refusal_does_not_name_a_joint_that_lands_exactly_on_its_limit(sign: float) -> None:
    # no margin (a simulator): joint 1 stands exactly on its limit and is nudged towards it, so
    # q + qdot dt == q == the limit (allowed: not beyond it); joint 3 crosses. The refusal names joint 3.
    g, _, _ = make(simulated=True)
    step = math.radians(1.0) / DT
    q = [sign * 90.0, 0.0, sign * 89.5]
    np.testing.assert_array_equal(g.limit(np.array([sign * 1e-300, 0.0, 0.0]), obs(q)), [sign * 1e-300, 0.0, 0.0])
    with pytest.raises(SafetyStop) as e:
        g.limit(np.array([sign * 1e-300, 0.0, sign * step]), obs(q))
    assert e.value.detail == (
        f"joint 3 at {sign * 89.5:.2f} deg would enter the 0 deg margin of its limit ({sign * 90.0:.1f} deg)"
    )


@pytest.mark.parametrize("sets", [["robot.saturate=false"], []], ids=["unlimited-simulator", "real-arm"])
@pytest.mark.parametrize("n", [2, 4])
def test_a_command_for_another_joint_count_never_comes_out_of_limit(sets: list[str], n: int) -> None:
    g, arm, _ = make(*sets, simulated=bool(sets))
    assert (g.vmax is None) == bool(sets)
    with pytest.raises(ValueError):  # 5 rad/s: beyond every joint's limit, yet not counted as scaled
        g.limit(np.full(n, 5.0), obs([0, 0, 0]))
    assert (g.scaled_speed, g.scaled_accel) == (0, 0)
    for dry in (False, True):
        g.dry_run = dry
        with pytest.raises(ValueError) as e:
            g.send(np.zeros(n))
        assert str(e.value) == f"a command of shape ({n},) for an arm of 3 joints"
    assert arm.calls() == [] and g.commands_sent == 0 and g.prev.tolist() == [0.0, 0.0, 0.0]
    g.check_feedback(reading(0.0, [0.0, 0.0, 0.0]), 4)  # the commands in effect are still the 3 zeros
    g.check_feedback(reading(DT, [0.0, 0.0, 0.0]), 4)


def test_a_reading_exactly_on_the_allowance_of_the_command_in_effect_is_plausible() -> None:
    # joint 3 runs at 4 rad/s (twice its limit: an unsaturated simulator); 100 ms later it has moved
    # exactly 3 x 4 x 0.1 + 0.5 deg (the check's own float operations): on the bound, not past it
    g, _, _ = make("robot.saturate=false", simulated=True)
    g.check_feedback(reading(0.0, [0.0, 0.0, 0.0]), 4)
    g.send(np.array([0.0, 0.0, 4.0]))
    g.check_feedback(reading(0.1, [0.0, 0.0, 3.0 * 4.0 * 0.1 + TOL]), 4)
    with pytest.raises(SafetyStop) as e:  # one ulp more, 100 ms later again: past it
        g.check_feedback(reading(0.2, [0.0, 0.0, 2 * (3.0 * 4.0 * 0.1 + TOL) * (1 + 1e-15)]), 4)
    assert e.value.reason == "feedback_jump" and e.value.detail.startswith("joint 3 moved")


def test_the_watchdog_leaves_a_command_exactly_as_old_as_the_deadline() -> None:
    # a real-time clock held still: the command's age is exactly the deadline, which the watchdog (like
    # the loop's own check) allows; a nanosecond more and it stops the arm
    class Held:
        realtime = True

        def __init__(self) -> None:
            self.t = 0.0

        def now(self) -> float:
            return self.t

        def sleep(self, s: float) -> None:
            pass

    clock = Held()
    g, arm, _ = make(clock=clock)
    g.send(np.array([0.1, 0.0, 0.0]))  # sent at t = 0
    clock.t = g.deadline
    time.sleep(0.2)  # 40 watchdog polls of 5 ms
    g.begin(1)  # the loop's own check agrees
    assert arm.calls() == ["write"]
    clock.t = g.deadline + 1e-9
    assert arm.stopped.wait(5.0)
    assert arm.calls() == ["write", "stop"]
    g.stop("deadline", "x")


def test_a_watchdog_stop_that_hangs_is_not_reported_as_delivered() -> None:
    # the watchdog fires and its driver Stop never returns: the loop's stop() does not wait for it
    # for ever (1 s), and the safety_stop event and the run's result say the Stop was not confirmed
    from spjctl.loop import stop_confirmed

    g, arm, sink = make(clock=MonotonicClock())
    entered, release, returned = threading.Event(), threading.Event(), threading.Event()
    real = arm.stop

    def hang() -> None:
        entered.set()
        real()
        release.wait(10.0)
        returned.set()

    arm.stop = hang  # type: ignore[method-assign]
    g.send(np.array([0.1, 0.0, 0.0]))
    assert entered.wait(5.0)  # the watchdog is inside the driver's Stop
    g.stop("deadline", "x")
    assert not returned.is_set()  # stop() came back while the driver's Stop still hung
    ss = sink.one("safety_stop")
    assert ss["stop_sent_by"] == "watchdog" and ss["stop_delivered"] is False
    assert ss["stop_error"] == "the watchdog's Stop had not returned 1 s after the run ended"
    assert not stop_confirmed(g.stop_result) and arm.calls() == ["write", "stop"]
    release.set()
    assert returned.wait(5.0)


def test_feedback_jump_names_the_worst_joint_when_it_is_not_the_first() -> None:
    # joints 1 and 3 both past their allowance, joint 3 by more (ratio 3 against 1.5): joint 3
    g, _, _ = make()
    g.check_feedback(reading(0.0, [0.0, 0.0, 0.0]), 4)
    b1, b3 = 3.0 * 1.0 * DT + TOL, 3.0 * 2.0 * DT + TOL
    with pytest.raises(SafetyStop) as e:
        g.check_feedback(reading(DT, [1.5 * b1, 0.0, 3 * b3]), 4)
    assert e.value.detail.startswith("joint 3 moved")


def test_a_zero_speed_limit_scales_without_a_numpy_warning() -> None:
    # |0.1| / 0 = inf and 0 / 0 = NaN are expected there: nothing is printed on the user's terminal
    import warnings

    cfg = load_config(None, [f"loop.dt={DT}"])
    g = Supervisor(cfg, _arm_with(qdot_max=np.array([1.0, 0.0, 2.0])), Events())  # type: ignore[arg-type]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert g.limit(np.array([0.0, 0.1, 0.0]), obs([0, 0, 0])).tolist() == [0.0, 0.0, 0.0]
        assert g.limit(np.array([0.5, 0.0, 0.0]), obs([0, 0, 0])).tolist() == [0.5, 0.0, 0.0]
