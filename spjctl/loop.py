"""The servo loop: read -> control -> write, with stop reasons and metrics.

``run_loop`` is the only place that sequences a driver, the controller and a
sink. Commands and the final stop go through the safety supervisor
(:class:`spjctl.safety.Supervisor`: limits, deadline, fixed rate, stop exactly
once on every exit path, before returning or raising). Outcomes are named
(:data:`REASONS`).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from spjctl.config import RunConfig
from spjctl.controller import Controller
from spjctl.driver import Driver
from spjctl.laws import saturate, saturate_floats, saturation_limits
from spjctl.metrics import Metrics, MetricsAccumulator
from spjctl.safety import SAFETY_REASONS, SafetyStop, Supervisor
from spjctl.sink import IterationRecord, NullSink, RecordError, Sink
from spjctl.target import Target

#: float64's dtype: a float64 array's dtype is this object (an identity test is ~2x cheaper than ==; an
#: equal dtype that is not it takes the converting path, which gives the same numbers).
_F64 = np.dtype(np.float64)

REASONS = {
    "converged": "|e|_2 fell below loop.threshold",
    "settled": "a noisy camera's |e|_2 stayed below loop.settle_factor x its noise floor for "
    "loop.settle_iterations iterations (a success, reported apart from converged)",
    "diverged": "|e|_2 grew beyond loop.divergence_factor x its initial value",
    "joint_limit": "the next command would cross a joint limit",
    "point_behind_camera": "a target point has depth <= 0",
    "nan": "a NaN or Inf in the features, depths or command",
    "budget": "loop.max_iterations reached",
    "lost_target": "features invalid for more than camera.hold_frames frames",
    "interrupted": "stopped by a signal or the user",
    "error": "an exception in the driver or the controller",
    "record_failed": "the log could not be written (disk full, writer gone, file deleted)",
    **SAFETY_REASONS,
}


#: Outcomes that are a success (the others are named failures).
SUCCESS_REASONS = frozenset({"converged", "settled"})


def settle_threshold(cfg: RunConfig, feature_noise: float | None) -> float | None:
    """|e|_2 below which a noisy loop counts as settled: settle_factor x the noise floor."""
    if feature_noise is None or not feature_noise > 0.0:
        return None
    return cfg.loop.settle_factor * feature_noise


def stop_confirmed(stop: dict | None, reports: list[dict] | None = None) -> bool:
    """False when the final Stop was not acknowledged (the safety_stop's ``stop_delivered``) or
    the driver reported a Stop of its own that failed (a ``stop_failed`` driver report, e.g. a Stop
    at close): a real arm may then still be moving."""
    if any(r.get("level") == "stop_failed" for r in reports or ()):
        return False
    return stop is None or bool(stop.get("stop_delivered", True))


@dataclass
class RunResult:
    reason: str
    detail: str
    metrics: Metrics
    timing: dict | None = None  # loop timing (spjctl.rate.TimingStats) when the loop kept a rate
    stop: dict | None = None  # how the final Stop went (the safety_stop event's stop_* fields)
    #: What the driver reported that no call raised (spjctl.driver.take_reports, as dicts: level,
    #: source, detail), taken when the episode closed it (spjctl.episode.run_episode).
    reports: list[dict] = field(default_factory=list)

    @property
    def stop_confirmed(self) -> bool:
        """False when the driver never acknowledged the Stop: a real arm may still be moving."""
        return stop_confirmed(self.stop, self.reports)

    @property
    def converged(self) -> bool:
        return self.reason == "converged"

    @property
    def succeeded(self) -> bool:
        """Converged, or settled at a noisy camera's floor."""
        return self.reason in SUCCESS_REASONS


def build_controller(cfg: RunConfig, driver: Driver, target: Target) -> Controller:
    info = driver.info
    s_star = target.s_star if info.s_star is None else info.s_star  # a taught s* (drivers.inject)
    return Controller(
        cfg.controller, s_star, target.Z_star, target.cdMo, info.eMc, info.n_joints, info.roll_joint,
        info.kinematics, (info.q_min, info.q_max), info.feature_noise,
    )


def _finite(*arrays: np.ndarray | None) -> bool:
    # A sum is finite iff every term is (NaN and Inf propagate): one sum per array, on Python
    # floats (tolist + sum is ~3x cheaper than np.add.reduce on these 4-16 numbers).
    for a in arrays:
        if a is None:
            continue
        if type(a) is not np.ndarray:
            a = np.asarray(a, dtype=np.float64)
        if not math.isfinite(sum(a.ravel().tolist())):
            return False
    return True


def _first_outside(q_next: list[float], lo: list[float], hi: list[float]) -> int:
    """Index of the first joint whose q_next (q + q_dot dt, from Supervisor.limit_ahead) is outside
    [lo, hi], -1 if none (the loop's look-ahead)."""
    for j, (qn, low, high) in enumerate(zip(q_next, lo, hi, strict=True)):
        if qn < low or qn > high:
            return j
    return -1


def run_loop(
    cfg: RunConfig,
    driver: Driver,
    sink: Sink | None = None,
    on_iteration: Callable[[int, float], None] | None = None,
) -> RunResult:
    """Run one episode until convergence or a named failure. Always stops the arm."""
    sink = sink or NullSink()
    target = Target(cfg)
    ctrl = build_controller(cfg, driver, target)
    info = driver.info
    acc = MetricsAccumulator(target.cdMo, cfg.loop.coarse_threshold)
    lp = cfg.loop
    zero = np.zeros(info.n_joints)
    err0: float | None = None
    held = 0
    sigma_prev = 0
    reason, detail = "budget", f"{lp.max_iterations} iterations"
    settle = settle_threshold(cfg, info.feature_noise)
    streak = 0  # consecutive iterations below the settle threshold
    guard = Supervisor(cfg, driver, sink)
    in_flight: BaseException | None = None  # an exception on its way out (after the Stop)
    n_points = len(target.points_o)
    q_lo, q_hi = np.asarray(info.q_min, dtype=np.float64).tolist(), np.asarray(info.q_max, dtype=np.float64).tolist()
    # The speed limits as floats, read once like the Supervisor's (None: saturate() decides each time).
    sat = cfg.robot.saturate
    sat_l = saturation_limits(info.qdot_max) if sat else None
    record = type(sink) is not NullSink  # NullSink keeps nothing: no record is built for it
    try:
        for k in range(lp.max_iterations):
            guard.begin(k)  # fixed rate (real time or a driver's clock) and the deadline
            obs = driver.read()
            guard.check_feedback(obs, n_points)  # finite, plausible joints; all points or none
            acc.observe_pose(obs.cMo_true if obs.cMo_true is not None else obs.cMo)
            if not obs.valid:
                if obs.reason == "point_behind_camera":
                    reason, detail = "point_behind_camera", f"at t = {obs.t:.2f} s"
                    sink.iteration(IterationRecord(k, obs, None, None, zero))
                    break
                held += 1
                sink.iteration(IterationRecord(k, obs, None, None, zero))
                if held > cfg.camera.hold_frames:
                    reason, detail = "lost_target", f"{obs.reason or 'invalid features'} for {held} frames"
                    break
                guard.send(zero)  # hold still while the camera recovers
                continue
            held = 0
            # (q: check_feedback has refused a non-finite one)
            if not _finite(obs.s, obs.Z, obs.cMo):
                reason, detail = "nan", "non-finite observation"
                sink.iteration(IterationRecord(k, obs, None, None, zero))
                break
            eJe = driver.eJe(obs.q)
            out = ctrl.step(obs.s, obs.Z, obs.cMo, eJe, obs.q)
            if out.sigma != sigma_prev:
                sink.event(obs.t, "mode_switch", {"k": k, "from": sigma_prev, "to": out.sigma})
                sigma_prev = out.sigma
            if err0 is None:
                err0 = out.err_norm
            if out.err_norm < lp.threshold:
                acc.step(out.sigma, out.err_norm, out.cond, zero, zero, out.tie_break)
                sink.iteration(IterationRecord(k, obs, eJe, out, zero))
                reason, detail = "converged", f"|e|_2 = {out.err_norm:.3g}"
                break
            if settle is not None:
                streak = streak + 1 if out.err_norm < settle else 0
                if streak >= lp.settle_iterations:
                    acc.step(out.sigma, out.err_norm, out.cond, zero, zero, out.tie_break)
                    sink.iteration(IterationRecord(k, obs, eJe, out, zero))
                    reason = "settled"
                    detail = f"|e|_2 < {settle:.3g} for {streak} iterations (since k = {k - streak + 1})"
                    break
            qdot = out.qdot
            if type(qdot) is np.ndarray and qdot.dtype is _F64 and qdot.ndim == 1:
                cmd_l = qdot.tolist()
                finite = math.isfinite(sum(cmd_l))  # = _finite(qdot), on the floats taken once
            else:  # what a law should not return: the general forms
                cmd_l, finite = None, _finite(qdot)
            if not finite:
                sink.iteration(IterationRecord(k, obs, eJe, out, zero))
                reason, detail = "nan", "non-finite command"
                break
            if not sat:
                applied = qdot
            elif sat_l is not None and cmd_l is not None and len(cmd_l) == len(sat_l):
                applied = saturate_floats(qdot, cmd_l, sat_l)  # finite, float64, one per joint
            else:
                applied = saturate(qdot, info.qdot_max)
            try:
                # speed/acceleration limits, position margins; and q + applied dt for the look-ahead
                applied, q_next = guard.limit_ahead(applied, obs)
            except SafetyStop:
                sink.iteration(IterationRecord(k, obs, eJe, out, zero))
                raise
            applied_l = applied.tolist()
            if cmd_l is not None:
                acc.step_floats(out.sigma, out.err_norm, out.cond, cmd_l, applied, applied_l, out.tie_break)
            else:
                acc.step(out.sigma, out.err_norm, out.cond, qdot, applied, out.tie_break)
            j = _first_outside(q_next, q_lo, q_hi)
            if j >= 0:
                sink.iteration(IterationRecord(k, obs, eJe, out, zero))
                reason = "joint_limit"
                detail = f"joint {j + 1} at {math.degrees(obs.q[j]):.1f} deg"
                break
            if out.err_norm > lp.divergence_factor * err0:
                sink.iteration(IterationRecord(k, obs, eJe, out, zero))
                reason, detail = "diverged", f"|e|_2 = {out.err_norm:.3g} (initial {err0:.3g})"
                break
            if record:
                sink.iteration(IterationRecord(k, obs, eJe, out, applied))
            guard.send(applied)  # not sent in a dry run
            if on_iteration is not None:
                on_iteration(k, out.err_norm)
    except RecordError as exc:  # a run that cannot be recorded does not go on
        reason, detail = "record_failed", str(exc)
    except SafetyStop as exc:
        reason, detail = exc.reason, exc.detail
    except KeyboardInterrupt as exc:
        reason, detail = "interrupted", str(exc) or "SIGINT (KeyboardInterrupt)"
        in_flight = exc
        raise
    except Exception as exc:
        reason, detail = "error", f"{type(exc).__name__}: {exc}"
        in_flight = exc
        raise
    finally:
        # Stop exactly once and record why (safety_stop event); SIGINT/SIGTERM wait.
        with guard.stopping(reason, detail):  # also logs the "timing" event
            metrics = acc.finish()
            sink.event(
                float("nan"),
                "end",
                {"reason": reason, "detail": detail, "metrics": metrics.to_dict()},
            )
        if in_flight is not None:  # the CLI must say whether the arm was stopped, exception or not
            with contextlib.suppress(AttributeError, TypeError):
                in_flight.spjctl_stop = guard.stop_result  # type: ignore[attr-defined]
    timing = guard.timing()
    return RunResult(reason, detail, metrics, None if timing is None else timing.to_dict(), guard.stop_result)
