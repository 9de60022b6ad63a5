"""Clocks and the fixed-rate keeper of the servo loop (period, jitter, overruns).

The control law is discrete: q_dot is computed for a period ``loop.dt`` and a
real arm keeps executing it until the next command. A real-time loop must
therefore start an iteration every ``dt`` and know when it did not. Two clocks
share one interface: :class:`MonotonicClock` (``time.monotonic``, real time)
and :class:`SimClock`, a simulated clock that only moves when the loop sleeps
or a fake device is told to take time, so tests of timing faults are exact
and instantaneous. Time never enters the control math; it only paces the loop
and feeds the deadline check of :mod:`spjctl.safety`.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any, Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on this clock's time line."""
        ...

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass (real clock: block; simulated clock: advance)."""
        ...


class MonotonicClock:
    """Real time: ``time.monotonic`` and ``time.sleep``."""

    realtime = True

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0.0:
            time.sleep(seconds)


class SimClock:
    """Simulated time, advanced only by :meth:`sleep` (thread-safe)."""

    realtime = False

    def __init__(self, t0: float = 0.0) -> None:
        self._t = float(t0)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def sleep(self, seconds: float) -> None:
        if seconds > 0.0:
            with self._lock:
                self._t += seconds


@dataclass
class TimingStats:
    """Loop timing over one run (seconds). ``jitter_std`` is the standard deviation
    of the measured periods, ``jitter_max`` the largest |period - dt|; an overrun is
    an iteration whose work did not fit in its period (the next tick was missed)."""

    clock: str
    dt: float
    iterations: int
    period_mean: float
    period_min: float
    period_max: float
    jitter_std: float
    jitter_max: float
    work_mean: float
    work_max: float
    overruns: int
    deadline: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        ms = 1e3
        return (
            f"period {self.period_mean * ms:.3f} ms (target {self.dt * ms:.3f}, min {self.period_min * ms:.3f}, "
            f"max {self.period_max * ms:.3f}), jitter {self.jitter_std * ms:.3f} ms std / "
            f"{self.jitter_max * ms:.3f} ms max, work {self.work_mean * ms:.3f} ms mean / "
            f"{self.work_max * ms:.3f} ms max, overruns {self.overruns}/{self.iterations} "
            f"({self.clock} clock, deadline {self.deadline * ms:.1f} ms)"
        )


class RunningStats:
    """Count, mean, population standard deviation, min and max of a stream, in O(1) memory.

    Welford's update (Knuth, TAOCP vol. 2, 4.2.2): a real-time loop at 1 kHz for a day is
    86 million periods, which a list of floats would hold as ~2.7 GB.
    """

    __slots__ = ("_m2", "max", "mean", "min", "n")

    def __init__(self) -> None:
        self.n = 0
        self.mean = 0.0
        self._m2 = 0.0
        self.min = math.inf
        self.max = -math.inf

    def add(self, x: float) -> None:
        self.n += 1
        d = x - self.mean
        self.mean += d / self.n
        self._m2 += d * (x - self.mean)
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x

    @property
    def std(self) -> float:
        return math.sqrt(max(self._m2, 0.0) / self.n) if self.n else math.nan


class RateKeeper:
    """Start one iteration every ``period`` on ``clock``; measure what happened.

    :meth:`tick` is called at the top of every iteration: it waits for the next
    tick (not before the first iteration) and returns the measured period. A
    late iteration does not cause a burst of catch-up iterations: the schedule
    is re-based on the late start (ROS's ``Rate`` does the same).
    """

    def __init__(self, clock: Clock, period: float, deadline: float) -> None:
        self.clock = clock
        self.period = float(period)
        self.deadline = float(deadline)
        self.started: float | None = None  # start of the current iteration
        self._next = 0.0
        # Running statistics, not lists: memory stays constant however long the run.
        self.periods = RunningStats()
        self.works = RunningStats()
        self.jitter_max = 0.0  # largest |period - dt|
        self.overruns = 0

    def tick(self) -> float | None:
        """Wait for the next period; return the measured period (None on the first tick)."""
        now = self.clock.now()
        if self.started is None:
            self.started = now
            self._next = now + self.period
            return None
        self.works.add(now - self.started)
        if now < self._next:
            self.clock.sleep(self._next - now)
            self._next += self.period
        else:
            self.overruns += 1
            self._next = now + self.period
        start = self.clock.now()
        measured = start - self.started
        self.periods.add(measured)
        self.jitter_max = max(self.jitter_max, abs(measured - self.period))
        self.started = start
        return measured

    def elapsed(self) -> float:
        """Time since the current iteration started."""
        return 0.0 if self.started is None else self.clock.now() - self.started

    def stats(self) -> TimingStats:
        p, w = self.periods, self.works
        n = p.n
        return TimingStats(
            clock="real" if getattr(self.clock, "realtime", False) else "simulated",
            dt=self.period,
            iterations=n + (1 if self.started is not None else 0),
            period_mean=p.mean if n else math.nan,
            period_min=p.min if n else math.nan,
            period_max=p.max if n else math.nan,
            jitter_std=p.std,
            jitter_max=self.jitter_max if n else math.nan,
            work_mean=w.mean if w.n else math.nan,
            work_max=w.max if w.n else math.nan,
            overruns=self.overruns,
            deadline=self.deadline,
        )
