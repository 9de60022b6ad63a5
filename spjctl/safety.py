"""The safety supervisor between the controller and every driver.

A joint-velocity command keeps a real arm (Kinova Kortex) moving until it is
stopped, so the loop never talks to a driver's ``write``/``stop`` directly:
:class:`Supervisor` does, and guarantees

* every command is finite and within the per-joint speed limit (the whole
  vector is scaled, direction kept, like :func:`spjctl.laws.saturate`), its
  change from the previous command is within the per-joint acceleration limit
  (the change is scaled as a whole), and it does not drive a joint into the
  margin before its position limit;
* the observation it answers is finite with every depth Z > 0;
* joint feedback is plausible (:meth:`Supervisor.check_feedback`): finite, one
  value per joint, and no joint moved between two readings faster than
  ``safety.feedback_speed_factor`` x the larger of its speed limit and the
  command in effect (a 30 deg jump in one 40 ms period is 13 rad/s: a sensor,
  unwrapping or transport fault, not motion); a camera measurement that
  claims to be valid has all of its points (a tag seen with 3 of 4 corners is
  not a measurement);
* a moving arm is never left with a command older than the deadline
  ``loop.deadline_factor x loop.dt`` (checked at every iteration and before
  every command; in real time a watchdog thread also sends the stop while the
  loop is stuck inside a call);
* no command reaches the arm after the stop: driver calls are serialized (one
  lock around ``write`` and ``stop``), so a stop decided while a command is on
  its way is sent after that command returns, and every later command is
  refused; a stop that fails is retried (``safety.stop_attempts``) and the log
  says how many attempts it took;
* the stop command is sent exactly once when the run ends, whatever ended it
  (convergence, a named failure, an exception, Ctrl-C, SIGTERM), while
  SIGINT/SIGTERM are deferred, and it is recorded as a ``safety_stop`` event
  (topic ``/spjctl/events``) with its reason;
* ``dry_run``: commands are computed, limited and logged, never sent (the
  final stop still is: it can only make the arm safer).

Violations raise :class:`SafetyStop` with a named reason; the loop turns it
into the run's outcome. Drivers raise subclasses of it for robot-side
failures (fault, emergency stop, lost connection, ...).
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
from collections.abc import Iterator
from operator import truediv
from typing import TYPE_CHECKING, Any

import numpy as np

from spjctl.rate import Clock, MonotonicClock, RateKeeper, TimingStats

if TYPE_CHECKING:
    from spjctl.config import RunConfig
    from spjctl.driver import Driver, Observation
    from spjctl.sink import Sink

Array = np.ndarray
#: float64's dtype: a float64 array's dtype is this object (an identity test is ~2x cheaper than ==; an
#: equal dtype that is not it takes the converting path, which gives the same numbers).
_F64 = np.dtype(np.float64)

#: Stop reasons the supervisor and robot drivers add to :data:`spjctl.loop.REASONS`.
SAFETY_REASONS = {
    "deadline": "a moving arm's command became older than loop.deadline_factor x loop.dt",
    "robot_fault": "the robot reported a fault",
    "emergency_stop": "the robot is in emergency stop",
    "speed_rejected": "the robot refused a speed above its limit",
    "wrong_servoing_mode": "the robot is not in the servoing mode the driver needs",
    "timeout": "a robot call timed out",
    "connection_lost": "the connection to the robot was lost",
    "actuator_count_mismatch": "the robot's joint count differs from the kinematic model's",
    "robot_error": "the robot refused a command (other server error)",
    "router_error": "the driver's transport reported an error that no call raised (kortex_api's RouterClient "
    "error callback): the link to the arm is no longer trusted",
    "feedback_nan": "a joint reading was NaN, Inf or of the wrong length",
    "feedback_jump": "a joint reading implies a speed far above the arm's limit",
    "partial_detection": "a valid camera measurement lacks some of the target's points",
}


class SafetyStop(Exception):  # noqa: N818 - a stop, not an error
    """Ends a run with a named ``reason`` (the arm is then stopped by the supervisor)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def _per_joint(value: float | list[float] | None, n: int, what: str) -> Array | None:
    if value is None:
        return None
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,) or not np.all(a > 0):
        from spjctl.config import ConfigError

        raise ConfigError(f"{what}: needs one positive value or {n} of them (got {value!r})")
    return a


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT/SIGTERM/SIGHUP while the arm is being stopped; deliver them afterwards.

    Blocking with ``pthread_sigmask`` is not enough in Python: the C handler may
    run on any thread (OpenCV's workers) and Python then raises in the main
    thread anyway. Swapping the Python handlers is reliable (main thread only).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    # SIGHUP too (spjctl.episode turns it into an interrupt), unless ignored (nohup): it stays so.
    signums = [s for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP) if signal.getsignal(s) is not signal.SIG_IGN]
    old = {s: signal.getsignal(s) for s in signums}
    for s in signums:
        signal.signal(s, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        if pending:
            signal.raise_signal(pending[0])  # now handled as usual (KeyboardInterrupt, Terminated)


class Supervisor:
    """Guards one run of one driver; see the module docstring."""

    def __init__(self, cfg: RunConfig, driver: Driver, sink: Sink) -> None:
        info = driver.info
        self.driver = driver
        self.sink = sink
        self.n = info.n_joints
        self._shape = (self.n,)  # a command's and a reading's shape
        for name in ("q_min", "q_max", "qdot_max"):
            # One value per joint: the per-joint checks below zip these tables with the readings
            # and commands, and a short table would leave a joint unchecked.
            shape = np.shape(getattr(info, name))
            if shape != (self.n,):
                raise ValueError(
                    f"driver {info.name}: info.{name} has shape {shape}, not ({self.n},) (one value per joint)"
                )
        self.dt = cfg.loop.dt
        self.dry_run = cfg.dry_run
        sc = cfg.safety
        # A simulated arm run unsaturated on purpose (ESM studies) is not limited here;
        # a real arm (or its fake) always is.
        self.vmax: Array | None = (
            np.asarray(info.qdot_max, dtype=np.float64) if (cfg.robot.saturate or not info.simulated) else None
        )
        self.amax = _per_joint(sc.accel_limit, self.n, "safety.accel_limit")
        margin_deg = sc.position_margin_deg
        if margin_deg is None:
            margin_deg = 0.0 if info.simulated else 5.0
        self.margin = math.radians(margin_deg)
        self.lo = np.asarray(info.q_min, dtype=np.float64) + self.margin
        self.hi = np.asarray(info.q_max, dtype=np.float64) - self.margin
        # The driver's clock (a fake on simulated time, a real arm on real time) or,
        # for a simulator asked to run in real time, the wall clock.
        clock: Clock | None = getattr(driver, "clock", None)
        if clock is None and cfg.loop.realtime:
            clock = MonotonicClock()
        self.clock = clock
        self.deadline = cfg.loop.deadline_factor * self.dt
        self.rate = RateKeeper(clock, self.dt, self.deadline) if clock is not None else None
        self.prev = np.zeros(self.n)  # last command sent (or, dry run, that would have been)
        # Feedback plausibility: against the driver's speed limits or the command in effect.
        self.v_feedback = np.asarray(info.qdot_max, dtype=np.float64)
        self.feedback_factor = sc.feedback_speed_factor
        self.feedback_tol = math.radians(sc.feedback_tolerance_deg)
        self._ql_prev: list[float] | None = None  # the previous reading, as floats
        self._t_prev = 0.0
        # The per-iteration checks run on Python floats: the limits and commands as lists too.
        self._vf_l: list[float] = self.v_feedback.tolist()
        self._fvf_l: list[float] = [self.feedback_factor * v for v in self._vf_l]
        self._bound_span = math.nan  # the span the pre-check's bounds _bound_l were computed for
        self._bound_l: list[float] = []
        self._vmax_l: list[float] | None = (
            self.vmax.tolist() if self.vmax is not None and bool(np.all(self.vmax > 0.0)) else None
        )
        self._lo_l: list[float] = self.lo.tolist()
        self._hi_l: list[float] = self.hi.tolist()
        self._prev_l: list[float] = [0.0] * self.n  # self.prev as floats
        self._v_prev_l: list[float] = [0.0] * self.n  # the command in effect before the previous reading
        self.stop_attempts = sc.stop_attempts
        # One driver call at a time: write() and stop() never overlap, so a stop decided
        # while a command is on its way follows that command to the arm.
        self._io = threading.Lock()
        self._io_wait = max(2.0 * self.deadline, 0.5)  # longest a stop waits for an in-flight call
        self._stop_raced = False  # the stop could not wait: it may have overtaken a command
        self.commands_sent = 0
        self.scaled_speed = 0  # commands scaled by the speed limit
        self.scaled_accel = 0  # commands scaled by the acceleration limit
        self._lock = threading.Lock()
        self._moving = False  # the last command sent was non-zero
        self._last_send = 0.0
        self._trip: tuple[str, str] | None = None  # set by the watchdog
        self._stop_sent = False
        self._stop_result: dict[str, Any] = {}
        self._finished = False
        self._halt = threading.Event()
        self._watchdog: threading.Thread | None = None
        if clock is not None and getattr(clock, "realtime", False) and sc.watchdog:
            self._watchdog = threading.Thread(target=self._watch, name="spjctl-watchdog", daemon=True)
            self._watchdog.start()

    # -- per iteration ------------------------------------------------------
    def begin(self, k: int) -> None:
        """Top of iteration k: keep the rate, then check the deadline."""
        if self.rate is not None:
            self.rate.tick()
        self._check("at the start of iteration", k)  # worded only when it refuses

    def check_feedback(self, obs: Observation, n_points: int) -> None:
        """Refuse an implausible reading (raises SafetyStop) before anything uses it.

        The checks run on Python floats (6 numbers cost less than NumPy's per-call overhead);
        the same comparisons as :meth:`_feedback_fault`, which words the refusal.
        """
        q = obs.q
        if type(q) is not np.ndarray or q.dtype is not _F64:
            q = np.asarray(q, dtype=np.float64)
        if q.shape != self._shape:
            self._feedback_fault(q, obs)
        ql = q.tolist()
        # A sum is finite iff every term is, unless it overflows: then the exact test decides.
        if not math.isfinite(sum(ql)) and not all(map(math.isfinite, ql)):
            self._feedback_fault(q, obs)
        t = float(obs.t) if obs.t is not None and math.isfinite(obs.t) else math.nan
        qp = self._ql_prev
        if qp is not None:
            span = t - self._t_prev if math.isfinite(t) and math.isfinite(self._t_prev) else math.nan
            span = max(span, self.dt) if math.isfinite(span) else self.dt
            f, tol = self.feedback_factor, self.feedback_tol
            # |q - q_prev| > factor x max(v_limit, |command now|, |command before|) x span + tol.
            # First against factor x v_limit alone ((f v) span: the same roundings as f max(...) span
            # when v is the max), a lower bound of each joint's allowance: almost always enough.
            # Those bounds, fv span + tol per joint, change only with span (one period, almost always).
            if span != self._bound_span:
                self._bound_l = [fv * span + tol for fv in self._fvf_l]
                self._bound_span = span
            for a, b, bound in zip(ql, qp, self._bound_l, strict=True):
                if abs(a - b) > bound:
                    break
            else:
                bound = None
            if bound is not None:
                for a, b, v, c, d in zip(ql, qp, self._vf_l, self._prev_l, self._v_prev_l, strict=True):
                    if abs(a - b) > f * max(v, max(abs(c), abs(d))) * span + tol:
                        self._feedback_fault(q, obs)
        self._ql_prev, self._t_prev = ql, t
        self._v_prev_l = self._prev_l  # lists are never changed in place: no copy needed
        if obs.valid and obs.s is not None:
            s = obs.s if type(obs.s) is np.ndarray else np.asarray(obs.s)
            z = None if obs.Z is None else (obs.Z if type(obs.Z) is np.ndarray else np.asarray(obs.Z))
            if s.shape != (n_points, 2) or (z is not None and z.shape != (n_points,)):
                got = s.shape[0] if s.ndim == 2 else s.size
                raise SafetyStop(
                    "partial_detection",
                    f"the camera reported {got} of the target's {n_points} points as a valid measurement",
                )

    def _feedback_fault(self, q: Array, obs: Observation) -> None:
        """Raise the SafetyStop of an implausible reading (the NumPy form of check_feedback's tests)."""
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            raise SafetyStop(
                "feedback_nan",
                f"joint feedback {np.array2string(q.ravel()[:12], precision=4)} "
                f"(expected {self.n} finite values)",
            )
        t = float(obs.t) if obs.t is not None and math.isfinite(obs.t) else math.nan
        span = t - self._t_prev if math.isfinite(t) and math.isfinite(self._t_prev) else math.nan
        span = max(span, self.dt) if math.isfinite(span) else self.dt
        dq = np.abs(q - np.asarray(self._ql_prev))
        # The command sent since the last reading, or the one before it (an arm decelerates).
        v_ref = np.maximum(self.v_feedback, np.maximum(np.abs(self._prev_l), np.abs(self._v_prev_l)))
        bound = self.feedback_factor * v_ref * span + self.feedback_tol
        bad = np.flatnonzero(dq > bound)
        j = int(bad[int(np.argmax(dq[bad] / bound[bad]))])
        raise SafetyStop(
            "feedback_jump",
            f"joint {j + 1} moved {math.degrees(dq[j]):.2f} deg in {span * 1e3:.0f} ms "
            f"({dq[j] / span:.3g} rad/s; plausible at most {self.feedback_factor:g} x "
            f"{v_ref[j]:.3g} rad/s + {math.degrees(self.feedback_tol):g} deg)",
        )

    def limit(self, qdot: Array, obs: Observation) -> Array:
        """The command as it will be sent: checked and limited (raises SafetyStop)."""
        return self.limit_ahead(qdot, obs)[0]

    def limit_ahead(self, qdot: Array, obs: Observation) -> tuple[Array, list[float]]:
        """:meth:`limit`'s command, and the joint positions it leads to after one period,
        q + q_dot dt (floats, one per joint: the loop's look-ahead reads them, not computing them again).

        On Python floats where only a decision is made (finiteness, ratios, the look-ahead);
        a command that changes is scaled as an array, with the same IEEE operations as before.
        """
        if type(qdot) is not np.ndarray or qdot.dtype is not _F64:
            qdot = np.asarray(qdot, dtype=np.float64)
        ql = qdot.ravel().tolist()
        if len(ql) != self.n:  # before anything counts or scales it (the per-joint tables are n long)
            raise ValueError(f"a command of {len(ql)} values for an arm of {self.n} joints")
        # float64 like the command (a reading with a None in an object array is then NaN, refused below)
        q = obs.q if type(obs.q) is np.ndarray and obs.q.dtype is _F64 else np.asarray(obs.q, dtype=np.float64)
        qo = q.ravel().tolist()
        # A sum is finite iff every term is, unless it overflows: then the exact test decides.
        if not math.isfinite(sum(ql) + sum(qo)) and not (all(map(math.isfinite, ql)) and all(map(math.isfinite, qo))):
            raise SafetyStop("nan", "non-finite command or joint position")
        Z = obs.Z
        if Z is not None:
            if type(Z) is not np.ndarray:
                Z = np.asarray(Z)
            for z in Z.ravel().tolist():
                if z <= 0.0:
                    raise SafetyStop("point_behind_camera", f"depth {float(np.min(Z)):.3g} m <= 0")
        if self.vmax is not None:
            if self._vmax_l is not None:
                ratio = max(map(truediv, map(abs, ql), self._vmax_l))  # |q_dot_i| / v_i, as floats
            else:  # a zero limit: NumPy's x / 0 = inf (Python would raise)
                with np.errstate(divide="ignore", invalid="ignore"):
                    ratio = float(np.max(np.abs(qdot) / self.vmax))
            # Above round-off only: saturate()'s output may exceed by an ulp, and
            # leaving it bit-identical keeps recorded simulations reproducible.
            # (Drivers that must never exceed on the wire clip there.)
            if ratio > 1.0 + 1e-9:
                self.scaled_speed += 1
                qdot = qdot / ratio
                ql = qdot.ravel().tolist()
        if self.amax is not None:
            dq = qdot - self.prev
            ratio = float(np.max(np.abs(dq) / (self.amax * self.dt)))
            if ratio > 1.0:
                # A convex combination of two in-limit vectors: the speed limit still holds.
                self.scaled_accel += 1
                qdot = self.prev + dq / ratio
                ql = qdot.ravel().tolist()
        dt = self.dt
        nxt = [a + v * dt for a, v in zip(qo, ql, strict=True)]  # = (q + qdot * dt)[j], the same two roundings
        for qn, v, lo, hi in zip(nxt, ql, self._lo_l, self._hi_l, strict=True):
            if (qn < lo and v < 0.0) or (qn > hi and v > 0.0):
                self._margin_fault(q, qdot)
        return qdot, nxt

    def _margin_fault(self, q: Array, qdot: Array) -> None:
        """Raise the SafetyStop of a command that enters a position margin (see :meth:`limit`)."""
        q_next = q + qdot * self.dt
        bad = np.flatnonzero(((q_next < self.lo) & (qdot < 0)) | ((q_next > self.hi) & (qdot > 0)))
        j = int(bad[0])
        lim = self.lo[j] if qdot[j] < 0 else self.hi[j]
        raise SafetyStop(
            "joint_limit",
            f"joint {j + 1} at {math.degrees(q[j]):.2f} deg would enter the "
            f"{math.degrees(self.margin):g} deg margin of its limit "
            f"({math.degrees(lim + (-self.margin if qdot[j] < 0 else self.margin)):.1f} deg)",
        )

    def send(self, qdot: Array) -> None:
        """Send a command that went through :meth:`limit` (or a zero hold)."""
        if type(qdot) is not np.ndarray or qdot.dtype is not _F64:
            qdot = np.asarray(qdot, dtype=np.float64)
        if qdot.shape != self._shape:  # never to the arm, nor into the feedback check's commands in effect
            raise ValueError(f"a command of shape {qdot.shape} for an arm of {self.n} joints")
        self._check("before sending a command")
        if self.dry_run:
            self.prev, self._prev_l = qdot, qdot.tolist()
            return
        with self._io:  # held across the check and the call: no stop can slip in between
            with self._lock:
                if self._trip is not None or self._stop_sent:
                    raise SafetyStop(*(self._trip or ("deadline", "the arm was already stopped")))
            try:
                self.driver.write(qdot)
            finally:
                with self._lock:
                    tripped = self._trip is not None
                    raced = self._stop_raced
                    if not tripped:
                        ql = qdot.ravel().tolist()
                        self._moving = any(ql)  # = np.any(qdot != 0) (0.0 and -0.0 are falsy, NaN truthy)
                        self._last_send = self._now()
        if tripped:
            if raced:
                # The watchdog could not wait for this (hung) call and stopped the arm
                # meanwhile: the command may have landed after that stop. Stop again.
                self._send_stop("loop (a command was in flight during the watchdog stop)", force=True)
            raise SafetyStop(*self._trip)  # type: ignore[misc]
        self.prev, self._prev_l = qdot, ql
        self.commands_sent += 1

    # -- the end -----------------------------------------------------------------
    @contextlib.contextmanager
    def stopping(self, reason: str, detail: str) -> Iterator[None]:
        """Stop the arm (exactly once) and record why; signals wait until the block ends."""
        with deferred_signals():
            self.stop(reason, detail)
            yield

    def stop(self, reason: str, detail: str) -> None:
        if self._finished:
            return
        self._finished = True
        self._halt.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=1.0)
            if self._watchdog.is_alive():
                # Still inside the driver's Stop (a call that hangs): nothing says the arm stopped,
                # so the log and the run's result must not read as a confirmed stop.
                self._stop_result.setdefault("stop_sent_by", "watchdog")
                self._stop_result.setdefault("stop_delivered", False)
                self._stop_result.setdefault(
                    "stop_error", "the watchdog's Stop had not returned 1 s after the run ended"
                )
        self._send_stop("loop")
        data: dict[str, Any] = {
            "reason": reason,
            "detail": detail,
            **self._stop_result,
            "dry_run": self.dry_run,
            "commands_sent": self.commands_sent,
            "speed_scaled": self.scaled_speed,
            "accel_scaled": self.scaled_accel,
        }
        if self._trip is not None:
            data["trigger"] = {"reason": self._trip[0], "detail": self._trip[1]}
        self.sink.event(float("nan"), "safety_stop", data)
        timing = self.timing()
        if timing is not None:
            self.sink.event(float("nan"), "timing", timing.to_dict())

    def timing(self) -> TimingStats | None:
        return self.rate.stats() if self.rate is not None else None

    @property
    def stop_result(self) -> dict[str, Any]:
        """How the Stop went (``stop_delivered``, ``stop_error``, ...), as in the safety_stop event."""
        return dict(self._stop_result)

    @property
    def stop_sent(self) -> bool:
        return self._stop_sent

    # -- internals -----------------------------------------------------------------
    def _now(self) -> float:
        return self.clock.now() if self.clock is not None else 0.0

    def _age(self) -> float | None:
        """Age of the command in effect when the arm is moving, else None."""
        if self.clock is None or not self._moving:
            return None
        return self.clock.now() - self._last_send

    def _check(self, where: str, k: int | None = None) -> None:
        """Refuse a tripped watchdog or a command older than the deadline; ``where`` (and iteration
        ``k``) word the refusal."""
        with self._lock:
            if self._trip is not None:
                raise SafetyStop(*self._trip)
            age = self._age()
        if age is not None and age > self.deadline:
            if k is not None:
                where = f"{where} {k}"
            raise SafetyStop(
                "deadline",
                f"{where}: the arm ran {age * 1e3:.1f} ms on one command, deadline "
                f"{self.deadline * 1e3:.1f} ms (loop.deadline_factor x loop.dt)",
            )

    def _watch(self) -> None:
        """Real time only: stop a moving arm when the loop is stuck past the deadline."""
        poll = min(self.dt / 4.0, 0.01)
        while not self._halt.wait(poll):
            with self._lock:
                if self._stop_sent:
                    return
                age = self._age()
                if age is None or age <= self.deadline:
                    continue
                self._trip = (
                    "deadline",
                    f"watchdog: the loop sent no command for {age * 1e3:.1f} ms while the arm moved "
                    f"(deadline {self.deadline * 1e3:.1f} ms)",
                )
            self._send_stop("watchdog")
            return

    def _send_stop(self, by: str, force: bool = False) -> None:
        with self._lock:
            if self._stop_sent and not force:
                return
            self._stop_sent = True  # from here on send() refuses every command
            self._moving = False
        # Wait for a command on its way (bounded: per-period calls time out at the deadline).
        got_io = self._io.acquire(timeout=self._io_wait)
        if not got_io:
            with self._lock:
                self._stop_raced = True
        result: dict[str, Any] = {"stop_sent_by": by, "stop_delivered": False}
        errors: list[str] = []
        attempt = 0
        try:
            while attempt < self.stop_attempts:
                attempt += 1
                try:
                    self.driver.stop()
                except Exception as exc:  # the arm may still move: try again, and say so in the log
                    errors.append(f"{type(exc).__name__}: {exc}"[:300])
                    continue
                result["stop_delivered"] = True
                break
        finally:
            if got_io:
                self._io.release()
        result["stop_attempts"] = attempt
        result["stop_retried"] = attempt > 1
        if errors:
            result["stop_error"] = errors[-1]
            result["stop_errors"] = errors
        if force:
            result["stops"] = 2
        self._stop_result.update(result)
