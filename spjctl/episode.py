"""One episode end to end: driver, recorder, signals, loop, cleanup.

Used by ``spjctl run`` and by the experiment engine's process executor. Whatever happens (convergence,
failure, exception, Ctrl-C, SIGTERM) the arm is stopped by the loop and the
log is finalized here.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from spjctl.config import RunConfig
from spjctl.driver import make_driver
from spjctl.loop import RunResult, run_loop
from spjctl.sink import Sink


class Terminated(KeyboardInterrupt):
    """SIGTERM, delivered like Ctrl-C so every cleanup path runs."""


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into :class:`Terminated` for the duration (main thread only)."""

    def handler(signum: int, frame: Any) -> None:
        raise Terminated("SIGTERM")

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def default_log_path(cfg: RunConfig) -> Path:
    if cfg.record.path:
        return Path(cfg.record.path)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = f"{stamp}_{cfg.driver}_{cfg.controller.law}_{cfg.scenario.roll_deg:g}deg.mcap"
    return Path(cfg.record.dir) / name


def run_episode(
    cfg: RunConfig,
    log_path: Path | None = None,
    on_iteration: Callable[[int, float], None] | None = None,
    tap: Callable[[Sink | None], Sink] | None = None,
    overwrite: bool = False,
    live: tuple[str, int] | None = None,
) -> tuple[RunResult, Path | None]:
    """Run one episode; record it to ``log_path`` (default: ``record.dir``) when enabled.

    ``tap`` wraps the sink (the recorder, or None) in one that also sees every
    iteration (the engine's result columns).

    The log file is created and locked before the driver is built (an existing explicit log
    is refused unless ``overwrite``: :class:`spjctl.record.LogExistsError`; a default name
    is made unique). A log that fails mid-run ends the run as ``record_failed``.

    ``live`` (host, port): the writer also serves the run on a Foxglove WebSocket server
    (:mod:`spjctl.record.live`). A run on a wall clock (a real arm, ``loop.realtime``) logs
    wall-clock times, so its log lines up with other recordings.
    """
    if not cfg.record.enabled:
        driver = make_driver(cfg)
        try:
            return run_loop(cfg, driver, tap(None) if tap else None, on_iteration), None
        finally:
            driver.close()
    from spjctl.record import McapRecorder
    from spjctl.record.recorder import open_log
    from spjctl.sink import RecordError

    explicit = log_path is not None or bool(cfg.record.path)
    fd, path = open_log(log_path or default_log_path(cfg), overwrite=overwrite, unique=not explicit)
    try:
        driver = make_driver(cfg)
    except BaseException:
        os.close(fd)
        raise
    try:
        wall = bool(getattr(getattr(driver, "clock", None), "realtime", False)) or cfg.loop.realtime
        rec = McapRecorder(path, cfg, driver.info, lock_fd=fd, wall_clock=wall, live=live)
        result: RunResult | None = None
        try:
            with rec:
                result = run_loop(cfg, driver, tap(rec) if tap else rec, on_iteration)
        except RecordError as exc:  # found only when finalizing: the run's outcome says so
            if result is None:
                raise
            result = dataclasses.replace(result, reason="record_failed", detail=str(exc))
        return result, path
    finally:
        driver.close()
