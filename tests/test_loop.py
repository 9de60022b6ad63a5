"""The servo loop's named outcomes, each reached and pinned to the check that produced it.

Real PyBullet (viper850-sim); faults are injected by wrapping the real driver's ``read()``
(a frame the camera lost, a NaN in the features, a negative depth). The sink keeps every
iteration record and event, so each test sees what the loop decided and sent.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from spjctl.config import load_config
from spjctl.controller import Controller
from spjctl.driver import Observation, make_driver
from spjctl.loop import REASONS, RunResult, run_loop
from spjctl.sink import IterationRecord

Q0 = [0.0, -math.pi / 2, math.pi, 0.0, math.pi / 2, 0.0]


class Recorded:
    def __init__(self) -> None:
        self.records: list[IterationRecord] = []
        self.events: list[tuple[str, dict[str, Any]]] = []

    def iteration(self, rec: IterationRecord) -> None:
        self.records.append(rec)

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        self.events.append((kind, data))

    def kinds(self, kind: str) -> list[dict[str, Any]]:
        return [d for k, d in self.events if k == kind]

    @property
    def err(self) -> list[float]:
        return [r.out.err_norm for r in self.records if r.out is not None]


class Faulty:
    """The real driver, with ``fault(k, obs) -> obs`` applied to the k-th reading; counts writes."""

    def __init__(self, inner: Any, fault: Callable[[int, Observation], Observation]) -> None:
        self._inner, self._fault, self._k = inner, fault, 0
        self.sent: list[np.ndarray] = []
        self.stops = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def read(self) -> Observation:
        o = self._fault(self._k, self._inner.read())
        self._k += 1
        return o

    def write(self, qdot: np.ndarray) -> None:
        self.sent.append(np.array(qdot))
        self._inner.write(qdot)

    def stop(self) -> None:
        self.stops += 1
        self._inner.stop()


Fault = Callable[[int, Observation], Observation]


def run(*sets: str, fault: Fault | None = None) -> tuple[RunResult, Recorded, Faulty]:
    cfg = load_config(None, list(sets))
    d = Faulty(make_driver(cfg), fault or (lambda k, o: o))
    sink = Recorded()
    try:
        res = run_loop(cfg, d, sink)  # type: ignore[arg-type]
    finally:
        d.close()
    assert d.stops == 1  # every outcome stops the arm exactly once
    assert sink.kinds("end")[-1]["reason"] == res.reason
    ss = sink.kinds("safety_stop")[0]
    assert ss["reason"] == res.reason
    assert res.stop == {k: v for k, v in ss.items() if k.startswith("stop")}  # how the Stop went, as logged
    for i, r in enumerate(sink.records):  # one record per iteration: its reading, and what was sent
        assert r.k == i and r.obs is not None and r.applied.shape == (d.info.n_joints,)
        assert (r.out is None) == (r.eJe is None)  # a step that ran the controller logs its Jacobian
    return res, sink, d


def test_every_named_outcome_has_a_description() -> None:
    for name in ("converged", "diverged", "joint_limit", "point_behind_camera", "nan", "budget", "lost_target",
                 "interrupted", "error", "deadline"):
        assert REASONS[name]


def test_converged_at_the_first_error_below_the_threshold() -> None:
    res, sink, d = run("scenario.roll_deg=30", "loop.threshold=1e-3")
    assert res.reason == "converged"
    err = sink.err
    assert err[-1] < 1e-3 and all(e >= 1e-3 for e in err[:-1])
    assert res.detail == f"|e|_2 = {err[-1]:.3g}"
    assert not sink.records[-1].applied.any()  # the converged step sends nothing
    assert len(d.sent) == len(sink.records) - 1 == res.metrics.iterations - 1
    assert res.metrics.final_error_norm == err[-1]  # the converged step is counted, with its |e|_2


def test_diverged_when_the_error_outgrows_its_initial_value() -> None:
    # The desired-features Jacobian at 170 deg makes |e| grow from the first step (SPEC section 2).
    res, sink, d = run("controller.law=jpc_desired", "controller.gain.kind=constant", "controller.gain.lam=0.5",
                       "scenario.roll_deg=170", "loop.divergence_factor=1.001")
    assert res.reason == "diverged"
    err = sink.err
    assert err[-1] > 1.001 * err[0] and all(e <= 1.001 * err[0] for e in err[:-1])
    assert res.detail == f"|e|_2 = {err[-1]:.3g} (initial {err[0]:.3g})"
    assert not sink.records[-1].applied.any()  # the diverging command was not sent
    assert len(d.sent) == len(sink.records) - 1


def test_diverged_needs_the_full_factor() -> None:
    # The same run with the default factor 10 does not stop for divergence in its first 40 steps.
    res, sink, _ = run("controller.law=jpc_desired", "controller.gain.kind=constant", "controller.gain.lam=0.5",
                       "scenario.roll_deg=170", "loop.max_iterations=40")
    assert res.reason != "diverged"
    assert max(sink.err) > 1.001 * sink.err[0]


def test_joint_limit_from_the_supervisor_moving_towards_the_limit() -> None:
    # Joint 6 of the simulator stops at 184 deg; starting at 183.35 deg roll-first mode turns it further
    # (a 170 deg start: at 180 deg the tie break would take the other turn, which fits).
    res, sink, _d = run("robot.joint_limits=simulator", "robot.q0=[0, -1.5708, 3.1416, 0, 1.5708, 3.2]",
                        "scenario.roll_deg=170")
    assert res.reason == "joint_limit"
    assert "would enter the 0 deg margin of its limit (184.0 deg)" in res.detail
    last = sink.records[-1]
    q_next = last.obs.q[5] + last.out.qdot[5] * 0.04
    assert q_next > math.radians(184.0) and not last.applied.any()
    assert all(abs(r.obs.q[5]) <= math.radians(184.0) for r in sink.records)


def test_joint_limit_from_the_loop_for_a_joint_already_outside() -> None:
    # The arm reports joint 1 at 55 deg, outside the simulator's +-50 deg (a start pose outside
    # the limits is refused at load, so the reading is injected). Roll-first mode moves only
    # joint 6, so the supervisor (which refuses motion *towards* a limit) lets the command
    # through; the loop's own check refuses any next position outside the limits.
    def outside(k: int, o: Observation) -> Observation:
        q = o.q.copy()
        q[0] = math.radians(55.0)
        return dataclasses.replace(o, q=q)

    res, sink, d = run("robot.joint_limits=simulator", fault=outside)
    assert res.reason == "joint_limit"
    assert res.detail == "joint 1 at 55.0 deg" and "margin" not in res.detail
    assert len(sink.records) == 1 and sink.records[0].out.sigma == 2 and d.sent == []


def test_point_behind_camera_reported_by_the_camera() -> None:
    # cMo0 = Rz . T(0, 0, -1.5) . T(0, 0, 1): the target starts half a metre behind the camera.
    res, sink, d = run("scenario.translation=[0, 0, -1.5]")
    assert res.reason == "point_behind_camera" and res.detail == "at t = 0.00 s"
    assert len(sink.records) == 1 and sink.records[0].out is None and d.sent == []


def test_point_behind_camera_in_a_valid_reading_is_stopped_by_the_supervisor() -> None:
    def negative_depth(k: int, o: Observation) -> Observation:
        return dataclasses.replace(o, Z=-o.Z) if k == 4 else o

    res, sink, d = run(fault=negative_depth)
    assert res.reason == "point_behind_camera" and res.detail.startswith("depth -")
    assert len(d.sent) == 4 and len(sink.records) == 5 and not sink.records[-1].applied.any()


def test_nan_in_the_features() -> None:
    def nan_s(k: int, o: Observation) -> Observation:
        if k != 3:
            return o
        s = o.s.copy()
        s[1, 0] = np.nan
        return dataclasses.replace(o, s=s)

    res, sink, d = run(fault=nan_s)
    assert (res.reason, res.detail) == ("nan", "non-finite observation")
    assert len(d.sent) == 3 and sink.records[-1].out is None


@pytest.mark.parametrize("field", ["Z", "cMo"])
def test_nan_in_the_depths_or_the_pose_estimate(field: str) -> None:
    # a valid measurement with one NaN depth (or a NaN in the pose estimate): the loop's own check
    # stops it before the controller runs, and nothing more is sent
    def nan_at_3(k: int, o: Observation) -> Observation:
        if k != 3:
            return o
        a = np.array(getattr(o, field), dtype=np.float64)
        a.flat[2] = np.nan
        return dataclasses.replace(o, **{field: a})

    res, sink, d = run(fault=nan_at_3)
    assert (res.reason, res.detail) == ("nan", "non-finite observation")
    assert len(d.sent) == 3 and sink.records[-1].out is None and sink.records[-1].k == 3


def test_nan_in_the_command(monkeypatch: pytest.MonkeyPatch) -> None:
    real = Controller.step

    def step(self: Controller, *a: Any) -> Any:
        out = real(self, *a)
        if self.sigma and len(calls) == 2:
            out.qdot = np.full_like(out.qdot, np.inf)
        calls.append(1)
        return out

    calls: list[int] = []
    monkeypatch.setattr(Controller, "step", step)
    res, sink, d = run()
    assert (res.reason, res.detail) == ("nan", "non-finite command")
    assert len(d.sent) == 2 and not sink.records[-1].applied.any()


def test_budget() -> None:
    res, sink, d = run("loop.max_iterations=7")
    assert (res.reason, res.detail) == ("budget", "7 iterations")
    assert len(sink.records) == 7 and len(d.sent) == 7


def drop(frames: set[int]) -> Callable[[int, Observation], Observation]:
    def fault(k: int, o: Observation) -> Observation:
        return dataclasses.replace(o, valid=False, reason="occluded") if k in frames else o

    return fault


def test_lost_frame_count_resets_after_a_good_frame() -> None:
    # Two separate dropouts of hold_frames (5) frames each: held, then the run goes on and converges.
    lost = set(range(10, 15)) | set(range(30, 35))
    res, sink, d = run("camera.hold_frames=5", "scenario.roll_deg=60", "loop.threshold=1e-3", fault=drop(lost))
    assert res.reason == "converged", res.detail
    held = [r.k for r in sink.records if r.out is None]
    assert held == sorted(lost)
    # a held frame sends a zero command: the arm holds still while the camera recovers
    zero_sends = [i for i, q in enumerate(d.sent) if not q.any()]
    assert len(zero_sends) == 10


def test_one_dropout_longer_than_hold_frames_is_lost_target() -> None:
    res, sink, d = run("camera.hold_frames=5", fault=drop(set(range(10, 16))))
    assert res.reason == "lost_target" and res.detail == "occluded for 6 frames"
    assert sink.records[-1].k == 15 and len(d.sent) == 10 + 5  # 10 commands, 5 holds, no 6th


def test_hold_frames_zero_stops_at_the_first_lost_frame() -> None:
    res, _sink, d = run("camera.hold_frames=0", fault=drop({3}))
    assert res.reason == "lost_target" and res.detail == "occluded for 1 frames"
    assert len(d.sent) == 3


def test_an_exception_in_the_driver_is_error_and_propagates() -> None:
    def boom(k: int, o: Observation) -> Observation:
        if k == 2:
            raise RuntimeError("camera cable")
        return o

    cfg = load_config(None, [])
    d = Faulty(make_driver(cfg), boom)
    sink = Recorded()
    with pytest.raises(RuntimeError, match="camera cable") as e:
        run_loop(cfg, d, sink)  # type: ignore[arg-type]
    d.close()
    assert d.stops == 1 and len(d.sent) == 2
    # the exception carries how the Stop went: the CLI says whether the arm was stopped
    stop = e.value.spjctl_stop  # type: ignore[attr-defined]
    ss = sink.kinds("safety_stop")[0]
    assert stop["stop_delivered"] is True and all(ss[k] == v for k, v in stop.items())  # the event's stop_* fields
    end = sink.kinds("end")[0]
    assert end["reason"] == "error" and end["detail"] == "RuntimeError: camera cable"
    assert [k for k, _ in sink.events if k in ("safety_stop", "end")] == ["safety_stop", "end"]


def test_mode_switch_events_and_progress_callback() -> None:
    cfg = load_config(None, ["scenario.roll_deg=90", "loop.threshold=1e-3"])
    d = make_driver(cfg)
    sink, seen = Recorded(), []
    try:
        res = run_loop(cfg, d, sink, on_iteration=lambda k, e: seen.append((k, e)))
    finally:
        d.close()
    assert res.converged
    switches = sink.kinds("mode_switch")
    sig = [r.out.sigma for r in sink.records]
    k_full = sig.index(1)
    assert switches == [{"k": 0, "from": 0, "to": 2}, {"k": k_full, "from": 2, "to": 1}]
    # one callback per command sent, with that step's |e|_2
    assert seen == [(r.k, r.out.err_norm) for r in sink.records[:-1]]


# -- settled (a noisy camera), taught s*, and the rest of the outcomes -----------------------------------
def test_settle_threshold_is_the_factor_times_the_noise_floor() -> None:
    from spjctl.loop import settle_threshold

    cfg = load_config(None, ["loop.settle_factor=2.5"])
    assert settle_threshold(cfg, 1e-3) == 2.5e-3
    assert settle_threshold(cfg, 0.4) == pytest.approx(1.0)
    for none in (None, 0.0, -1e-3, math.nan):
        assert settle_threshold(cfg, none) is None


def test_settled_at_the_first_run_of_settle_iterations_below_the_floor() -> None:
    from spjctl.loop import settle_threshold

    sets = ("camera.noise_px=1.0", "scenario.roll_deg=30", "loop.settle_iterations=10", "loop.max_iterations=600")
    res, sink, d = run(*sets)
    assert res.reason == "settled" and res.succeeded and not res.converged
    settle = settle_threshold(load_config(None, list(sets)), d.info.feature_noise)
    assert settle is not None and settle > 1e-5
    err = sink.err
    below = [e < settle for e in err]
    # the first index where 10 consecutive steps are below the floor is the last step
    first = next(i for i in range(9, len(below)) if all(below[i - 9 : i + 1]))
    assert first == len(err) - 1
    k_start = sink.records[first - 9].k
    assert res.detail == f"|e|_2 < {settle:.3g} for 10 iterations (since k = {k_start})"
    assert res.metrics.final_error_norm == err[-1] and res.metrics.iterations == len(err)
    assert not sink.records[-1].applied.any() and len(d.sent) == len(sink.records) - 1
    # earlier steps below the floor whose streaks broke: each broken streak counted from zero again
    assert sum(below[: first - 9]) >= 3 and not below[first - 10]
    # the final pose error is the true pose's (cMo_true), not the noisy estimate's
    last = sink.records[-1].obs
    cdMo = np.eye(4)
    cdMo[2, 3] = 1.0
    assert res.metrics.final_translation_mm == pytest.approx(
        float(np.linalg.norm(last.cMo_true[:3, 3] - cdMo[:3, 3]) * 1e3), rel=1e-12)


def test_a_noise_free_camera_never_settles() -> None:
    res, _, d = run("scenario.roll_deg=30", "loop.settle_iterations=1", "loop.threshold=1e-3")
    assert d.info.feature_noise is None or d.info.feature_noise == 0.0
    assert res.reason == "converged"


def test_a_taught_desired_feature_set_is_the_one_servoed_to() -> None:
    from spjctl.loop import build_controller
    from spjctl.target import Target

    cfg = load_config(None, [])
    d = make_driver(cfg)
    try:
        target = Target(cfg)
        taught = target.s_star * 1.01
        d.info = dataclasses.replace(d.info, s_star=taught)
        np.testing.assert_array_equal(build_controller(cfg, d, target).s_star, taught)
        d.info = dataclasses.replace(d.info, s_star=None)
        np.testing.assert_array_equal(build_controller(cfg, d, target).s_star, target.s_star)
    finally:
        d.close()


def test_a_dropout_from_the_very_first_frame_is_counted_from_zero() -> None:
    res, sink, _ = run("camera.hold_frames=5", "scenario.roll_deg=60", "loop.threshold=1e-3",
                       fault=drop(set(range(5))))
    assert res.reason == "converged", res.detail
    assert [r.k for r in sink.records if r.out is None] == [0, 1, 2, 3, 4]


def test_lost_target_without_a_reason_from_the_camera() -> None:
    def unnamed(k: int, o: Observation) -> Observation:
        return dataclasses.replace(o, valid=False, reason="") if k >= 2 else o

    res, _, _ = run("camera.hold_frames=1", fault=unnamed)
    assert (res.reason, res.detail) == ("lost_target", "invalid features for 2 frames")


def test_the_loop_saturates_before_the_supervisor_when_asked() -> None:
    # Saturation on (the default): the loop scales the command, the supervisor has nothing left to scale.
    res, sink, _ = run("loop.max_iterations=20")
    ss = sink.kinds("safety_stop")[0]
    assert res.metrics.max_qdot_cmd > 0.7 and res.metrics.max_qdot_applied == pytest.approx(0.7)
    assert ss["speed_scaled"] == 0
    # Off, in a simulator (ESM studies): the command goes out as computed.
    res, sink, d = run("robot.saturate=false", "loop.max_iterations=3", "controller.law=esm",
                       "controller.gain.kind=constant", "controller.gain.lam=0.5", "scenario.roll_deg=175")
    assert max(float(np.max(np.abs(q))) for q in d.sent) > 0.7
    assert all(np.array_equal(r.applied, r.out.qdot) for r in sink.records)


@pytest.mark.parametrize("side", ["q_min", "q_max"])
def test_a_joint_exactly_on_its_limit_and_still_is_not_a_limit_stop(side: str) -> None:
    # Roll-first mode moves only joint 6: joint 1 reported exactly on its limit stays there.
    def on_limit(k: int, o: Observation) -> Observation:
        q = o.q.copy()
        q[0] = math.radians(-50.0 if side == "q_min" else 50.0)
        return dataclasses.replace(o, q=q)

    res, sink, d = run("robot.joint_limits=simulator", "loop.max_iterations=4", fault=on_limit)
    assert res.reason == "budget" and all(r.out.sigma == 2 for r in sink.records) and len(d.sent) == 4


def test_moving_away_from_a_limit_is_not_a_limit_stop() -> None:
    # Joint 6 reported 0.01 deg inside -184 deg while roll-first mode turns it positive (away).
    def near(k: int, o: Observation) -> Observation:
        q = o.q.copy()
        q[5] += math.radians(-184.0 + 0.01)
        return dataclasses.replace(o, q=q)

    res, sink, d = run("robot.joint_limits=simulator", "loop.max_iterations=4", fault=near)
    assert sink.records[0].out.qdot[5] > 0
    assert res.reason == "budget" and len(d.sent) == 4


def test_a_log_that_cannot_be_written_ends_the_run() -> None:
    from spjctl.sink import RecordError

    class Failing(Recorded):
        def iteration(self, rec: IterationRecord) -> None:
            super().iteration(rec)
            if rec.k == 3:
                raise RecordError("/x/run.mcap: disk full")

    cfg = load_config(None, [])
    d = Faulty(make_driver(cfg), lambda k, o: o)
    sink = Failing()
    try:
        res = run_loop(cfg, d, sink)  # type: ignore[arg-type]
    finally:
        d.close()
    assert (res.reason, res.detail) == ("record_failed", "/x/run.mcap: disk full")
    assert d.stops == 1 and len(d.sent) == 3
    end = sink.kinds("end")[0]
    assert end["reason"] == "record_failed" and end["metrics"] == res.metrics.to_dict()


@pytest.mark.parametrize(("message", "detail"), [("", "SIGINT (KeyboardInterrupt)"), ("SIGTERM", "SIGTERM")])
def test_interrupted_names_the_signal(message: str, detail: str) -> None:
    def interrupt(k: int, o: Observation) -> Observation:
        if k == 2:
            raise KeyboardInterrupt(message) if message else KeyboardInterrupt
        return o

    cfg = load_config(None, [])
    d = Faulty(make_driver(cfg), interrupt)
    sink = Recorded()
    with pytest.raises(KeyboardInterrupt):
        run_loop(cfg, d, sink)  # type: ignore[arg-type]
    d.close()
    end = sink.kinds("end")[0]
    assert (end["reason"], end["detail"]) == ("interrupted", detail) and d.stops == 1


def test_settled_from_the_first_step_when_the_run_starts_at_the_goal() -> None:
    from spjctl.loop import settle_threshold

    sets = ("camera.noise_px=1.0", "scenario.roll_deg=0", "loop.settle_iterations=5", "loop.max_iterations=100")
    res, sink, d = run(*sets)
    settle = settle_threshold(load_config(None, list(sets)), d.info.feature_noise)
    below = [e < settle for e in sink.err]
    first = next(i for i in range(4, len(below)) if all(below[i - 4 : i + 1]))
    assert res.reason == "settled" and first == len(below) - 1 == 4  # below the floor from k = 0
    assert res.detail.endswith("(since k = 0)")


def test_without_a_true_pose_the_metrics_use_the_estimate() -> None:
    def no_truth(k: int, o: Observation) -> Observation:
        return dataclasses.replace(o, cMo_true=None)

    res, sink, _ = run("scenario.roll_deg=30", "loop.threshold=1e-3", fault=no_truth)
    assert res.converged
    last = sink.records[-1].obs
    assert res.metrics.final_translation_mm == pytest.approx(
        float(np.linalg.norm(last.cMo[:3, 3] - np.array([0.0, 0.0, 1.0])) * 1e3), rel=1e-12)


def test_ctrl_c_in_the_loop_stops_once_and_says_how_the_stop_went() -> None:
    def interrupt(k: int, o: Observation) -> Observation:
        if k == 3:
            raise KeyboardInterrupt
        return o

    cfg = load_config(None, [])
    d = Faulty(make_driver(cfg), interrupt)
    sink = Recorded()
    with pytest.raises(KeyboardInterrupt) as e:
        run_loop(cfg, d, sink)  # type: ignore[arg-type]
    d.close()
    assert d.stops == 1 and len(d.sent) == 3
    assert sink.kinds("end")[0]["reason"] == "interrupted"
    assert e.value.spjctl_stop["stop_delivered"] is True  # type: ignore[attr-defined]


def test_stop_confirmed_only_when_the_driver_did_not_deny_it() -> None:
    from spjctl.loop import stop_confirmed

    assert stop_confirmed(None) is True  # no Stop report (a dry run): nothing to deny
    assert stop_confirmed({}) is True and stop_confirmed({"stop_delivered": True}) is True
    assert stop_confirmed({"stop_delivered": False}) is False


def test_finite_checks_every_array_given_lists_too() -> None:
    from spjctl.loop import _finite

    nan = float("nan")
    assert _finite(None, np.array([1.0, 2.0]), [3.0]) is True
    assert _finite(None, np.array([1.0, nan])) is False  # an absent array before a bad one
    assert _finite(np.zeros(2), None, np.array([np.inf])) is False
    assert _finite([1.0, nan]) is False and _finite([1.0, 2.0]) is True  # type: ignore[list-item]


# -- the three |e|_2 bounds at exactly their value ------------------------------------------------------------------
# A first run gives an |e|_2; the second, with the bound set to exactly that float, is the same run up to
# there (nothing else reads the bound), so it shows which side of the bound the equal value falls on.
def _factor_for(target: float, base: float) -> float:
    """A float f with f x base == target exactly (the loop's own product)."""
    f = target / base
    for _ in range(8):
        if f * base == target:
            return f
        f = math.nextafter(f, math.inf if f * base < target else -math.inf)
    raise AssertionError(f"no float factor gives {target!r} from {base!r}")


def test_an_error_exactly_at_the_threshold_has_not_converged() -> None:
    # converged means |e|_2 < threshold: the threshold set to the |e|_2 of the step before convergence
    # (every earlier step above it) stops the run one step later, where the first one stopped
    _, sink, _ = run("scenario.roll_deg=30", "loop.threshold=1e-3")
    err = sink.err
    k = len(err) - 2
    assert min(err[:k]) > err[k] > err[k + 1]
    res, sink2, d = run("scenario.roll_deg=30", f"loop.threshold={err[k]!r}")
    assert res.reason == "converged" and sink2.err == err and len(d.sent) == k + 1


def test_an_error_exactly_at_the_divergence_bound_has_not_diverged() -> None:
    # diverged means |e|_2 > divergence_factor x |e_0|: a factor whose product is exactly the |e|_2
    # that first passed 1.001 x |e_0| lets that step through and stops at the next, larger one
    sets = ("controller.law=jpc_desired", "controller.gain.kind=constant", "controller.gain.lam=0.5",
            "scenario.roll_deg=170")
    _, sink, _ = run(*sets, "loop.divergence_factor=1.001")
    err = sink.err
    f = _factor_for(err[-1], err[0])
    res, sink2, d = run(*sets, f"loop.divergence_factor={f!r}")
    assert res.reason == "diverged"
    assert sink2.err[: len(err)] == err and len(sink2.err) == len(err) + 1 and sink2.err[-1] > f * err[0]
    assert len(d.sent) == len(err)  # the step exactly on the bound was sent


def test_an_error_exactly_at_the_settle_bound_is_not_below_it() -> None:
    # settled counts steps with |e|_2 < settle_factor x noise floor: with one such step enough, a factor
    # putting the bound exactly on a step's |e|_2 (lower than every earlier one) settles at the next step
    from spjctl.loop import settle_threshold

    sets = ("camera.noise_px=1.0", "scenario.roll_deg=30", "loop.settle_iterations=1", "loop.max_iterations=600")
    _, sink, d = run(*sets)
    err, noise = sink.err, d.info.feature_noise
    k = max(i for i in range(1, len(err) - 1) if err[i] < min(err[:i]) and err[i + 1] < err[i])
    f = _factor_for(err[k], noise)
    assert settle_threshold(load_config(None, [*sets, f"loop.settle_factor={f!r}"]), noise) == err[k]
    res, sink2, _ = run(*sets, f"loop.settle_factor={f!r}")
    assert res.reason == "settled" and sink2.err == err[: k + 2]
    assert res.detail == f"|e|_2 < {err[k]:.3g} for 1 iterations (since k = {sink2.records[-1].k})"


def test_a_final_stop_the_driver_refuses_makes_the_run_unconfirmed() -> None:
    # the run converges, but every Stop the driver is sent fails: the result says so (the CLI then
    # tells the user the arm may still be moving), with the driver's error, as the log's safety_stop
    class Refusing(Faulty):
        def stop(self) -> None:
            self.stops += 1
            raise RuntimeError("Stop refused")

    cfg = load_config(None, ["scenario.roll_deg=30", "loop.threshold=1e-3"])
    d = Refusing(make_driver(cfg), lambda k, o: o)
    sink = Recorded()
    try:
        res = run_loop(cfg, d, sink)  # type: ignore[arg-type]
    finally:
        d.close()
    assert res.reason == "converged" and d.stops == 3  # safety.stop_attempts
    assert not res.stop_confirmed and res.stop is not None
    assert res.stop["stop_delivered"] is False and res.stop["stop_error"] == "RuntimeError: Stop refused"
    assert sink.kinds("safety_stop")[0]["stop_delivered"] is False
