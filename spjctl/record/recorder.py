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
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from spjctl.config import RunConfig, config_to_dict
from spjctl.driver import DriverInfo
from spjctl.kinematics import DHChain, URDFChain, chain_to_dict
from spjctl.record.process import _writer_process
from spjctl.record.ring import HEADER_BYTES, RowLayout, RowRing
from spjctl.record.schemas import SCHEMA_VERSION, T_EVENT, T_IMAGE, _dumps, _ns, clean, versions
from spjctl.record.writer import (
    _all_finite,
    _flat,
    _image_payload,
    _LogWriter,
    _pack,
    _unpack,
    error_text,
    record_row,
    write_ring_rows,
)
from spjctl.sink import IterationRecord, RecordError

#: The recorders open in this process (a forked child's copies are told they are copies).
_OPEN: weakref.WeakSet[McapRecorder] = weakref.WeakSet()


def _after_fork_in_child() -> None:
    for rec in list(_OPEN):
        rec._forked()


os.register_at_fork(after_in_child=_after_fork_in_child)


class LogExistsError(FileExistsError):
    """An explicit log path names an existing file and overwriting was not asked for."""


class LogBusyError(OSError):
    """Another run holds the lock of this log file."""


class LogCreateError(OSError):
    """The log file or its folder cannot be created (read-only, a file in the way, ...)."""


_HELD = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}  # the ones spjctl.episode turns into an interrupt


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Ctrl-C / SIGTERM / SIGHUP wait until a write is whole: an interrupt in the middle of a pipe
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


def open_log(
    path: str | Path, overwrite: bool = False, unique: bool = False, truncate: bool = True
) -> tuple[int, Path]:
    """Create (or, with ``overwrite``, reuse) the log file and lock it; (fd, path).

    ``unique``: an existing file is never touched, the name gets the first free ``-N``
    suffix instead (two runs started in the same second with the same config). The lock is
    ``flock(LOCK_EX)`` on the returned descriptor, held until it is closed. ``truncate=False``:
    a file ``overwrite`` reuses keeps its bytes until the recorder's writer replaces it, so a
    run that never starts (its driver cannot be built) leaves the old log as it was.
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
        if truncate:
            os.ftruncate(fd, 0)  # only now: a refused run never truncates anyone's file
        return fd, p


def discard_log(fd: int, path: Path) -> None:
    """Close a log :func:`open_log` made when the run never started (its driver could not be
    built, Ctrl-C while it was): the still-empty file is removed, so it neither poses as a log
    nor blocks the next run on the same path ("log exists"). A file with bytes in it is kept."""
    try:
        st = os.fstat(fd)
        with contextlib.suppress(OSError):
            here = os.stat(path)
            if st.st_size == 0 and (here.st_dev, here.st_ino) == (st.st_dev, st.st_ino):
                os.unlink(path)  # under the lock, and only the file this descriptor is
    finally:
        os.close(fd)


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
    INLINE_ROWS = 256  # the inline writer's ring: encoded in bulk when full (or at a drain)
    #: A full ring waits for the writer process while it frees rows; this long without any: failed.
    RING_STALL_S = 1.0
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
        self._in_child = False  # a copy of this recorder in a forked child (it writes nothing)
        layout = RowLayout(info.n_joints, len(viz["s_star"]) // 2)
        self._slot: int | None = None
        self._unanswered = 0  # syncs an interrupt left waiting for their answer (close() takes them)
        self._reasons = [""]  # the inline writer's reason ids (the writer process keeps its own)
        try:
            self._proc = _writer_process() if cfg.record.writer == "process" else None
            got = None if self._proc is None else self._proc.ring(layout)
            if got is None:  # no child here, or every slot of its arena in use: write inline
                self._proc = None
                self._ring = RowRing(layout, bytearray(HEADER_BYTES + 8 * layout.width * self.INLINE_ROWS))
            else:
                self._slot, self._ring = got
                self._proc.keep_off_this_cpu()
            self._lw: _LogWriter | None = None
            if self._proc is None:
                self._lw = _LogWriter(self.path, self.law, meta, viz)
            else:
                with self._proc.lock:
                    self._rid = self._proc.next_id
                    self._proc.next_id += 1
                spec = (self._slot, *layout.as_tuple(), self.flush_period, time.monotonic())
                with _signals_held():
                    self._proc.send(("o", self._rid, str(self.path), self.law, meta, viz, spec))
                if live is not None:  # the server must be up (or its error known) before the run
                    self._sync()
                    if self._failed is not None:
                        raise LiveServerError(self._failed)
        except BaseException:
            if self._proc is not None and self._slot is not None:
                # Never sent, or the writer refused the log (the live server did not start; it
                # keeps no log for it) or was killed for not answering: the slot is unused.
                self._proc.give_back(self._slot)
            self._release()
            raise
        self._wall_clock = wall_clock
        self._t = 0.0
        self._t_sent: float | None = None  # run time of the last check (first iteration's at first)
        self._w_sent = time.monotonic()  # wall time of the last check
        self._send_period = self.flush_period / 2
        if live is not None:  # a viewer sees the run LIVE_PERIOD_S after it happens, at most
            self._send_period = min(self._send_period, self.LIVE_PERIOD_S)
        _OPEN.add(self)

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
        """Copy one iteration's numbers into the next row of the ring (no objects kept: see
        :mod:`spjctl.record.ring`); the writer process reads them from there on its own and
        encodes them, the inline writer at the next drain. A row the ring cannot carry (a
        frame to log, another dtype) goes the slow way, in order. Every half
        ``record.flush_period_s`` of wall or run time the writer's health is checked.
        Raises :class:`RecordError` (once) when the log cannot be written."""
        if self._closed:
            self._after_close()
        if self._failed is not None:
            self._raise_once()
            return
        obs = rec.obs
        t = obs.t
        self._t = t
        if self._wall_clock:
            self._wall(t)
        ring = self._ring
        if ring.count - ring.freed >= ring.capacity and ring.full():
            self._room()
            if self._failed is not None:
                self._raise_once()
                return
        now = time.monotonic()
        if obs.image is not None and self.image_every and rec.k % self.image_every == 0:
            self._slow(rec)  # a frame to encode (JPEG) and send
        else:
            put = ring.put(rec, now)
            if put is not True:
                if put is not False:  # a reason string not seen before: its id first
                    self._new_reason(put)
                    put = ring.put(rec, now)
                if put is not True:
                    self._slow(rec)
        if self._t_sent is None:
            self._t_sent = t
        if now - self._w_sent >= self._send_period:
            self._t_sent, self._w_sent = t, now
            self._periodic(now, True)
        elif t - self._t_sent >= self._send_period:
            self._t_sent = t
            self._periodic(now, False)
        if self._failed is not None:
            self._raise_once()

    def _periodic(self, now: float, wall: bool) -> None:
        """Every half ``flush_period_s`` of run time or (``wall``) of wall time. Inline: encode
        the rows and close the chunk (only a closed chunk survives a kill). Process: the writer
        reads and flushes on its own; its failure flag and the file are looked at, and on the
        wall clock whether it lives (system calls that cost more than a row's copy)."""
        if self._lw is not None:
            self._drain(("f",))
        elif wall or self._ring.failed():
            self._check()
        else:
            self._check_file()

    def _check(self) -> None:
        """The writer process's errors (disk full...), its death, the file's deletion."""
        proc = self._proc
        assert proc is not None
        if not self._writer_answers(proc):
            return
        if not proc.alive():
            self._fail(f"the log writer process died (pid {proc.pid})")
        else:
            self._check_file()
            proc.keep_off_this_cpu()  # (the loop may have moved to another CPU)

    def _writer_answers(self, proc: Any, msg: tuple | None = None) -> bool:
        """Send ``msg`` (if any), read the writer's replies; False (the log failed) when the
        pipe broke or the writer reported an error for this log (disk full...)."""
        try:
            if msg is not None:
                proc.send(msg)
            with proc.lock:
                proc.poll()
        except (OSError, EOFError) as exc:
            self._fail(f"the log writer process died (pid {proc.pid}; {error_text(exc)})")
            return False
        err = proc.errors.get(self._rid)
        if err is not None:
            self._fail(f"cannot write the log: {err}")
            return False
        return True

    def _room(self, rows: int = 1) -> None:
        """The ring is full. Inline: encode it. Process: wait for the writer, which is behind
        (a loaded machine); as long as it makes progress the loop waits, never drops a row;
        a writer that frees nothing for RING_STALL_S fails the log (record_failed)."""
        ring = self._ring
        if self._lw is not None:
            self._drain()
            return
        since = time.monotonic()
        freed = ring.freed
        # Any row the writer frees restarts the stall clock (an event waits for several rows).
        while ring.full(rows):
            if ring.freed != freed:
                since, freed = time.monotonic(), ring.freed
            self._check()
            if self._failed is not None:
                return
            if time.monotonic() - since >= self.RING_STALL_S:
                self._fail(
                    f"the log writer process (pid {self._proc.pid}) wrote nothing for {self.RING_STALL_S:g} s "  # type: ignore[union-attr]
                    f"with its ring of {ring.capacity} rows full"
                )
                return
            time.sleep(0.0005)

    def _new_reason(self, text: str) -> None:
        ring = self._ring
        ring.reasons[text] = len(ring.reasons)
        if self._lw is not None:
            self._reasons.append(text)
        else:
            self._drain(("r", text))

    def _slow(self, rec: IterationRecord) -> None:
        self._drain(rows=[record_row(rec, self._ring, self.image_every)])

    def _wall(self, t: float) -> None:
        """A run on a wall clock: before its first message, tell the writer the wall-clock ns
        at run time 0 (every log time and stamp is shifted by it)."""
        self._wall_clock = False
        self._drain(("w", time.time_ns() - _ns(t)))

    def _fail(self, why: str) -> None:
        if self._failed is None:
            self._failed = f"{self.path}: {why}"

    def _raise_once(self) -> None:
        if not self._raised:
            self._raised = True
            raise RecordError(self._failed)

    def _after_close(self) -> None:
        """Nothing is recorded after close(): the file is final, and the writer process's ring
        slot may be another recorder's by now."""
        self._fail("the log is closed: nothing more can be recorded in it")

    def _check_file(self) -> None:
        """The file must still be where the user will look for it."""
        if self._fd is not None and os.fstat(self._fd).st_nlink == 0:
            self._fail("the log file was deleted while recording")

    def _drain(self, *tail: tuple[Any, ...], rows: list[Any] | None = None) -> None:
        """Write (or send) the ring's rows, then ``rows`` (slow-path rows), then the ``tail``
        operations, in order."""
        if self._failed is not None:
            return
        with _signals_held():
            self._drain_now(rows or [], tail)

    def _drain_now(self, rows: list[Any], tail: tuple[tuple[Any, ...], ...]) -> None:
        ring = self._ring
        if self._lw is not None:
            try:
                done = int(ring.counters[1])
                if ring.count > done:
                    write_ring_rows(self._lw, ring.layout, ring.block(done, ring.count), self._reasons)
                    ring.done(ring.count)
                if rows:
                    # The writer process's path for these (pack, one finiteness check, unpack).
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
        else:
            proc = self._proc
            assert proc is not None
            heads, sizes, blob = _pack(rows)
            if not self._writer_answers(proc, ("b", self._rid, ring.count, heads, sizes, blob, tail)):
                return
        self._check_file()

    def image(self, t: float, gray: np.ndarray, corners_px: np.ndarray | None = None) -> None:
        """Record a frame outside an iteration (raw JPEG on /camera/image); one the encoder
        refuses is left out."""
        if self._closed:
            self._after_close()
            return
        msg = _image_payload(t, gray, corners_px)
        if msg is not None:
            self._drain(("m", T_IMAGE, *msg))

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        """Record an event; a failure is kept for the next ``iteration()`` or ``close()``
        (events come from the loop's stop path, which must not be interrupted)."""
        if self._closed:
            self._after_close()
            return
        t = t if math.isfinite(t) else self._t
        if self._wall_clock:
            self._wall(t)
        op = ("m", T_EVENT, _ns(t), _dumps(clean({"t": t, "kind": kind, "data": data})))
        if kind == "safety_stop":  # the arm was stopped: make the reason durable at once
            if self._proc is not None:
                self._sync(op, ("f",))  # on disk when this returns, as with the inline writer
            else:
                self._drain(op, ("f",))
        elif self._proc is None or not self._ring_event(op[2], op[3]):
            self._drain(op)  # queued iterations first: the file stays in time order

    def _ring_event(self, ns: int, payload: bytes) -> bool:
        """The writer process's ring carries the event, after the rows before it (False: too
        long for it, sent the slow way). As durable as a message: the writer reads every row
        committed, events too, when the loop's process dies (its pipe's EOF)."""
        ring = self._ring
        n = ring.event_rows(len(payload))
        if not ring.carries_event(n, ns):
            return False
        if self._failed is not None:
            return True  # (nothing is recorded any more, as _drain)
        if ring.count + n - ring.freed > ring.capacity and ring.full(n):
            self._room(n)
            if self._failed is not None:
                return True
        if not ring.put_event(ns, payload, time.monotonic()):
            return False
        self._check_file()
        return True

    def _sync(self, *tail: tuple[Any, ...]) -> None:
        """Send the ring's rows and the ``tail`` operations, and wait until the writer process has
        written everything sent so far: one message and one answer (a safety_stop's event, its
        flush and the request to answer travel together; measured, 180 deg episode: a message
        and a wake-up of the writer fewer at the final stop). One that does not answer is
        killed: the file keeps what it flushed, and close() reports the failure."""
        proc = self._proc
        assert proc is not None
        if self._failed is not None:
            return
        if tail:  # the loop waits: its CPU is the writer's too until the next recorder
            proc.let_on_every_cpu()
        try:
            with _signals_held():  # (a message is never cut in two)
                proc.send(("b", self._rid, self._ring.count, [], [], b"", (*tail, ("s",))))
        except OSError as exc:  # as a drain says it (_writer_answers)
            self._fail(f"the log writer process died (pid {proc.pid}; {error_text(exc)})")
            return
        try:
            with proc.lock:
                err = proc.wait_ack(self._rid, self.SYNC_TIMEOUT_S)
        except (OSError, EOFError, TimeoutError) as exc:
            self._fail(f"the log writer process did not write the safety stop ({error_text(exc)})")
            proc.kill()
            return
        except BaseException:  # an interrupt while waiting: the answer comes later, close() takes it first
            self._unanswered += 1
            raise
        if err is not None:
            self._fail(f"cannot write the log: {err}")
            return
        self._check_file()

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
        _OPEN.discard(self)
        if self._in_child:
            return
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
        if self._failed is not None and not proc.alive():
            return
        with proc.lock:  # one reader of the answers at a time
            try:  # every row committed, then finish
                while self._unanswered:  # a sync's answer first: it is not the close's
                    late = proc.wait_ack(self._rid, self.CLOSE_TIMEOUT_S)
                    self._unanswered -= 1
                    if late is not None:
                        self._fail(f"cannot write the log: {late}")
                proc.send(("b", self._rid, self._ring.count, [], [], b"", (("c",),)))
                err = proc.wait_ack(self._rid, self.CLOSE_TIMEOUT_S)
            except (OSError, EOFError, TimeoutError) as exc:
                proc.kill()
                self._fail(f"the log writer process failed: {error_text(exc)}")
                return
        if self._slot is not None:  # acknowledged: the child reads this slot no more
            proc.give_back(self._slot)
            self._slot = None
        if err is not None:
            self._fail(f"cannot write the log: {err}")

    def _forked(self) -> None:
        """This is a forked child's copy: it must never write into its parent's ring or pipe."""
        self._in_child = True
        self._fail("a forked child cannot write its parent's log")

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
