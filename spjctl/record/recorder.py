"""The recorder: a :class:`spjctl.sink.Sink` that writes one run to an MCAP file.

- Nothing overwritten: the file is created exclusively (an existing log is refused unless
  ``overwrite``; a default name gets a ``-2``, ``-3``... suffix) and locked (``flock``) for the
  whole run, so a second run on the same path refuses.
- Nothing lost on a kill: the queued iterations go to the writer at least every half
  ``record.flush_period_s`` of wall time *and* of the run's own (simulated) time, and the open
  chunk is closed at least every ``flush_period_s`` of wall time. A ``kill -9`` of the loop's
  process loses at most that (the writer process finalizes what it was sent); ``close()``
  finalizes the file on every other exit.
- Nothing silently partial: when the file cannot be written any more (disk full, writer
  process killed, file deleted) the next ``iteration()`` raises :class:`spjctl.sink.RecordError`
  and the loop stops the run (``record_failed``); later calls do nothing; what was written
  stays readable (``spjctl recover``).
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import signal
import stat
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from spjctl.config import RunConfig, config_to_dict
from spjctl.driver import DriverInfo
from spjctl.kinematics import DHChain, URDFChain, chain_to_dict
from spjctl.record.schemas import SCHEMA_VERSION, T_EVENT, T_IMAGE, _dumps, _ns, clean, versions
from spjctl.record.writer import (
    _all_finite,
    _flat,
    _image_payload,
    _jpeg,
    _LogWriter,
    _pack,
    _unpack,
    _writer_process,
    error_text,
)
from spjctl.sink import IterationRecord, RecordError


class LogExistsError(FileExistsError):
    """An explicit log path names an existing file and overwriting was not asked for."""


class LogBusyError(OSError):
    """Another run holds the lock of this log file."""


class LogCreateError(OSError):
    """The log file or its folder cannot be created (read-only, a file in the way, ...)."""


_HELD = {signal.SIGINT, signal.SIGTERM}


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Ctrl-C / SIGTERM wait until a write is whole: an interrupt in the middle of a pipe
    message or of the MCAP writer's output would leave a log nobody can finalize. (The
    signal is delivered, and the run stops, right after.)"""
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    except (AttributeError, ValueError, OSError):  # no pthread_sigmask here
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def open_log(path: str | Path, overwrite: bool = False, unique: bool = False) -> tuple[int, Path]:
    """Create (or, with ``overwrite``, reuse) the log file and lock it; (fd, path).

    ``unique``: an existing file is never touched, the name gets the first free ``-N``
    suffix instead (two runs started in the same second with the same config). The lock is
    ``flock(LOCK_EX)`` on the returned descriptor, held until it is closed.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogCreateError(f"{path.parent}: cannot create the log folder: {exc.strerror or exc}") from None
    n = 1
    while True:
        p = path if n == 1 else path.with_name(f"{path.stem}-{n}{path.suffix}")
        # O_NONBLOCK: an existing FIFO without a reader is refused (ENXIO) instead of hanging here.
        flags = os.O_WRONLY | os.O_CREAT | os.O_NONBLOCK | (0 if overwrite and not unique else os.O_EXCL)
        try:
            fd = os.open(p, flags, 0o644)
        except FileExistsError:
            if unique:
                n += 1
                continue
            raise LogExistsError(f"{p}: log exists (pass --overwrite to replace it)") from None
        except OSError as exc:
            raise LogCreateError(f"{p}: cannot create the log: {exc.strerror or exc}") from None
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # --overwrite of /dev/null, a FIFO, a tty
            os.close(fd)
            raise LogCreateError(f"{p}: not a regular file (a device or pipe): a log is written to a file")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise LogBusyError(f"{p}: another run is writing this log") from None
        os.ftruncate(fd, 0)  # only now: a refused run never truncates anyone's file
        return fd, p


class LiveServerError(OSError):
    """The live WebSocket server could not start (address in use, not allowed...)."""


class McapRecorder:
    """Sink that writes one run to an MCAP file; a context manager that always finalizes.

    With ``record.writer = "process"`` (where a child can be forked) the loop's process only
    queues the records and, at each drain, packs their numbers into one buffer sent to the
    writer process, which encodes, compresses and writes them; ``close()`` returns when the
    file is final. ``"inline"`` does all of it here. Both write the same bytes.

    ``lock_fd``: the descriptor :func:`open_log` returned (the caller created the file before
    building the driver); without it the file is opened here (``overwrite`` as given).
    """

    CLOSE_TIMEOUT_S = 60.0
    SYNC_TIMEOUT_S = 10.0  # a safety_stop waits this long, at most, to be on disk
    MAX_PENDING = 256  # iterations queued at most (memory; a drain costs less per iteration in bulk)
    LIVE_PERIOD_S = 0.1  # with --live: a viewer sees the run 10 times a second

    def __init__(
        self,
        path: str | Path,
        cfg: RunConfig,
        info: DriverInfo,
        *,
        overwrite: bool = True,
        lock_fd: int | None = None,
        wall_clock: bool = False,
        live: tuple[str, int] | None = None,
    ) -> None:
        if lock_fd is None:
            lock_fd, path = open_log(path, overwrite=overwrite)
        self.path = Path(path)
        self._fd: int | None = lock_fd
        self.law = cfg.controller.law
        self.flush_period = cfg.record.flush_period_s
        self.image_every = cfg.record.image_every
        meta = {
            "spjctl": {
                "schema_version": str(SCHEMA_VERSION),
                "config": orjson.dumps(config_to_dict(cfg)).decode(),
                "seed": str(cfg.seed),
                "driver": cfg.driver,
                "versions": orjson.dumps(versions()).decode(),
            },
            "driver_info": {
                "name": info.name,
                "n_joints": str(info.n_joints),
                "eMc": _dumps(_flat(info.eMc)).decode(),
                "q_min": _dumps(info.q_min).decode(),
                "q_max": _dumps(info.q_max).decode(),
                "qdot_max": _dumps(info.qdot_max).decode(),
                "roll_joint": str(info.roll_joint),
            },
        }
        if info.s_star is not None:  # a taught s* (drivers.inject): replay needs it
            meta["driver_info"]["s_star"] = _dumps(_flat(info.s_star)).decode()
        if info.feature_noise is not None:  # the tie break's noise allowance: replay needs it
            meta["driver_info"]["feature_noise"] = repr(float(info.feature_noise))
        if isinstance(info.kinematics, DHChain | URDFChain):  # the tie break's arm model: replay needs it
            meta["driver_info"]["kinematics"] = orjson.dumps(chain_to_dict(info.kinematics)).decode()
        if info.injected is not None:  # the errors of a simulation study, as drawn
            meta["driver_info"]["injected"] = orjson.dumps(info.injected).decode()
        from spjctl.target import Target

        # What the viewer draws (issue 11.3), for the writer's side only (not metadata).
        viz = {
            "urdf": info.urdf,
            "intrinsics": None if info.intrinsics is None else list(info.intrinsics),
            "s_star": _flat(info.s_star if info.s_star is not None else Target(cfg).s_star).tolist(),
            "half_size": cfg.target.half_size,
            "trails": cfg.camera.kind != "analytic" and cfg.record.image_every > 0,
            "live": live,
        }
        self.viz = viz
        self._failed: str | None = None
        self._raised = False
        self._closed = False
        try:
            self._proc = _writer_process() if getattr(cfg.record, "writer", "inline") == "process" else None
            self._lw: _LogWriter | None = None
            if self._proc is None:
                self._lw = _LogWriter(self.path, self.law, meta, viz)
            else:
                with self._proc.lock:
                    self._rid = self._proc.next_id
                    self._proc.next_id += 1
                with _signals_held():
                    self._proc.send(("o", self._rid, str(self.path), self.law, meta, viz))
                if live is not None:  # the server must be up (or its error known) before the run
                    self._sync()
                    if self._failed is not None:
                        raise LiveServerError(self._failed)
        except BaseException:
            self._release()
            raise
        self._wall_clock = wall_clock
        self._last_flush = time.monotonic()
        self._t = 0.0
        self._t_sent: float | None = None  # run time of the last drain (first iteration's at first)
        self._w_sent = self._last_flush  # wall time of the last drain
        self._send_period = self.flush_period / 2
        if live is not None:  # a viewer sees the run LIVE_PERIOD_S after it happens, at most
            self._send_period = min(self._send_period, self.LIVE_PERIOD_S)
        self._target_M: np.ndarray | None = None
        self._pending: list[IterationRecord] = []

    @property
    def writer(self) -> str:
        """"process" or "inline": where the file is written."""
        return "inline" if self._proc is None else "process"

    @property
    def failed(self) -> str | None:
        """Why the log cannot be written any more (None while it can)."""
        return self._failed

    # -- Sink -------------------------------------------------------------
    def iteration(self, rec: IterationRecord) -> None:
        """Queue one iteration; it is encoded and written at the next drain.

        Encoding in bulk, at most every ``record.flush_period_s`` (or 256
        iterations), costs less than half of encoding each iteration between
        the simulator's and the solver's calls (measured: the per-iteration
        path cost ~50 us inside the loop against ~18 us in isolation). The
        records hold the loop's own arrays, which the loop never mutates.
        Raises :class:`RecordError` (once) when the log cannot be written.
        """
        if self._failed is not None:
            self._raise_once()
            return
        t = rec.obs.t
        self._t = t
        if self._wall_clock:
            self._wall(t)
        if self._t_sent is None:
            self._t_sent = t
        self._pending.append(rec)
        if rec.obs.image is not None:
            self._drain()  # frames are large: do not hold them
        now = time.monotonic()
        if len(self._pending) >= self.MAX_PENDING or now - self._last_flush >= self.flush_period:
            self._drain(("f",))
            self._last_flush = self._w_sent = now
            self._t_sent = t
        elif t - self._t_sent >= self._send_period or now - self._w_sent >= self._send_period:
            # Half a period of the run's own time (faster than real time in a simulation) or
            # of wall time: hand it to the writer process, which finalizes it if this process
            # dies, so a kill loses < flush_period_s of either; inline, only a closed chunk
            # survives a kill.
            self._drain() if self._lw is None else self._drain(("f",))
            self._t_sent, self._w_sent = t, now
        if self._failed is not None:
            self._raise_once()

    def _wall(self, t: float) -> None:
        """A run on a wall clock: before its first message, tell the writer the wall-clock ns
        at run time 0 (every log time and stamp is shifted by it)."""
        self._wall_clock = False
        self._drain(("w", time.time_ns() - _ns(t)))

    def _row(self, rec: IterationRecord) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        """The numbers of one record, and what only this side can decide: whether the
        target's transform goes out (the target does not move: once, and again if it ever
        changes; Foxglove keeps the latest transform of each frame) and the frame's JPEG."""
        obs, out = rec.obs, rec.out
        fMc, fMo = obs.fMc_true, None
        if fMc is not None and obs.fMo_true is not None and obs.fMo_true is not self._target_M:
            fMo = self._target_M = obs.fMo_true
        image = None
        if obs.image is not None and self.image_every and rec.k % self.image_every == 0:
            jpg = _jpeg(obs.image)
            image = None if jpg is None else (jpg, obs.corners_px)
        if out is None:
            head = (rec.k, obs.t, obs.valid, obs.reason, None, image)
            qdot = None
        else:
            o = (out.sigma, out.mode, out.lam, out.delta, out.err_norm, out.err_inf, out.cond, out.rank,
                 out.tie_break)
            head = (rec.k, obs.t, obs.valid, obs.reason, o, image)
            qdot = out.qdot
        return head, (obs.q, obs.s, obs.Z, obs.cMo, rec.eJe, obs.cMo_true, qdot, rec.applied, fMc, fMo)

    def _fail(self, why: str) -> None:
        if self._failed is None:
            self._failed = f"{self.path}: {why}"
            self._pending = []

    def _raise_once(self) -> None:
        if not self._raised:
            self._raised = True
            raise RecordError(self._failed)

    def _check_file(self) -> None:
        """The file must still be where the user will look for it."""
        if self._fd is not None and os.fstat(self._fd).st_nlink == 0:
            self._fail("the log file was deleted while recording")

    def _drain(self, *tail: tuple[Any, ...]) -> None:
        """Write (or send) the queued iterations, then the ``tail`` operations, in order."""
        if self._failed is not None:
            return
        with _signals_held():
            self._drain_now(tail)

    def _drain_now(self, tail: tuple[tuple[Any, ...], ...]) -> None:
        pending, self._pending = self._pending, []
        rows = [self._row(rec) for rec in pending]
        if self._lw is not None:
            try:
                # The writer process's own path (pack, one finiteness check, unpack): same bytes.
                heads, sizes, blob = _pack(rows)
                finite = _all_finite(sizes, blob)
                for head, arrays in _unpack(heads, sizes, blob):
                    self._lw.row(head, arrays, finite)
                for op in tail:
                    self._lw.apply(op)
                self._lw.check()
            except OSError as exc:
                self._fail(f"cannot write the log: {error_text(exc)}")
                with contextlib.suppress(Exception):
                    self._lw.finish()
                return
        elif rows or tail:
            proc = self._proc
            assert proc is not None
            heads, sizes, blob = _pack(rows)
            try:
                proc.send(("b", self._rid, heads, sizes, blob, tail))
                with proc.lock:
                    proc.poll()
            except (OSError, EOFError) as exc:
                self._fail(f"the log writer process died (pid {proc.pid}; {error_text(exc)})")
                return
            err = proc.errors.get(self._rid)
            if err is not None:
                self._fail(f"cannot write the log: {err}")
                return
        self._check_file()

    def image(self, t: float, gray: np.ndarray, corners_px: np.ndarray | None = None) -> None:
        msg = _image_payload(t, gray, corners_px)
        if msg is not None:
            self._drain(("m", T_IMAGE, *msg))

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        """Record an event; a failure is kept for the next ``iteration()`` or ``close()``
        (events come from the loop's stop path, which must not be interrupted)."""
        t = t if math.isfinite(t) else self._t
        if self._wall_clock:
            self._wall(t)
        op = ("m", T_EVENT, _ns(t), _dumps(clean({"t": t, "kind": kind, "data": data})))
        if kind == "safety_stop":  # the arm was stopped: make the reason durable at once
            self._drain(op, ("f",))
            if self._proc is not None:
                self._sync()  # on disk when this returns, as with the inline writer
            self._last_flush = time.monotonic()
        else:
            self._drain(op)  # queued iterations first: the file stays in time order

    def _sync(self) -> None:
        """Wait until the writer process has written everything sent so far. One that does not
        answer is killed: the file keeps what it flushed, and close() reports the failure."""
        proc = self._proc
        assert proc is not None
        if self._failed is not None:
            return
        try:
            proc.send(("b", self._rid, [], [], b"", (("s",),)))
            with proc.lock:
                err = proc.wait_ack(self._rid, self.SYNC_TIMEOUT_S)
        except (OSError, EOFError, TimeoutError) as exc:
            self._fail(f"the log writer process did not write the safety stop ({error_text(exc)})")
            proc.kill()
            return
        if err is not None:
            self._fail(f"cannot write the log: {err}")

    # -- lifetime ---------------------------------------------------------
    def close(self) -> None:
        """Finalize the file; when this returns it is complete (both writers). Raises
        :class:`RecordError` if the log could not be written and nobody was told yet."""
        if self._closed:
            return
        self._closed = True
        try:
            with _signals_held():
                self._close()
        finally:
            self._release()
        if self._failed is not None:
            self._raise_once()

    def _close(self) -> None:
        if self._lw is not None:
            if self._failed is None:
                self._drain()
            try:
                self._lw.finish()
            except OSError as exc:
                self._fail(f"cannot finalize the log: {error_text(exc)}")
            return
        proc = self._proc
        assert proc is not None
        self._drain()  # (nothing once failed)
        if self._failed is not None and not proc.alive():
            return
        with proc.lock:  # one reader of the answers at a time
            try:
                proc.send(("b", self._rid, [], [], b"", (("c",),)))
                err = proc.wait_ack(self._rid, self.CLOSE_TIMEOUT_S)
            except (OSError, EOFError, TimeoutError) as exc:
                proc.kill()
                self._fail(f"the log writer process failed: {error_text(exc)}")
                return
        if err is not None:
            self._fail(f"cannot write the log: {err}")

    def _release(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)  # releases the flock
            self._fd = None

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        try:
            self.close()
        except RecordError:
            if exc_type is None:
                raise  # else the exception in flight says more; the failure stays in .failed
