"""The writer process: one per process, forked at the first recorder and reused by the next
ones (fork costs ~3-5 ms in a process that holds PyBullet; an episode is ~40 ms).

- :class:`_WriterProcess`: the loop's side (fork, arena of ring slots, pipes, answers);
- :class:`Server` and :func:`serve`: the child's side, the loop over the pipe and the rings,
  runnable in any process or thread (the tests drive it in theirs, on a clock of their own);
- :func:`_serve`: the child's process set-up (scheduling, signals, gc) around :func:`serve`.

The encoding itself (:class:`~spjctl.record.writer._LogWriter`) is :mod:`spjctl.record.writer`'s.
"""

from __future__ import annotations

import contextlib
import gc
import os
import pickle
import signal
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from spjctl.record.ring import WALL, RowLayout, RowRing
from spjctl.record.schemas import T_EVENT
from spjctl.record.writer import _all_finite, _LogWriter, _unpack, error_text, write_ring_rows

Clock = Callable[[], float]


class _WriterProcess:
    """A forked child that encodes, compresses and writes the iterations of every recorder of
    this process. Each open log has a ring of rows in shared memory (a slot of :attr:`arena`,
    an anonymous shared mapping made before the fork: no name, nothing left behind by a kill)
    that the loop fills and the child reads on its own, every :data:`POLL_S`; everything else
    (opening, events, frames, rare rows, flush, close) comes down one pipe, each message saying
    how many rows of its log come before it. The child runs in a session and process group of
    its own (:func:`_own_session`) and ignores SIGINT/SIGTERM (the loop's process handles them
    and closes its recorder) and, when the pipe reaches EOF (the loop's process died), writes
    every row the loop committed and finalizes every open log."""

    SLOTS = 8  # logs open at once per process with a ring (more: the inline writer)
    SLOT_BYTES = 4 << 20  # ~3,700 rows of a 6-joint, 4-point run (1.1 KB a row)

    def __init__(self) -> None:
        import mmap
        from multiprocessing.connection import Connection

        # Pages are allocated on first touch; a slot is reused by the next recorder (warm).
        self.arena = mmap.mmap(-1, self.SLOTS * self.SLOT_BYTES)
        r_ops, w_ops = os.pipe()
        r_ack, w_ack = os.pipe()
        try:  # a whole batch (~1 KB per iteration) fits: the loop never waits on the child
            import fcntl

            fcntl.fcntl(w_ops, fcntl.F_SETPIPE_SZ, 1 << 20)
        except (ImportError, AttributeError, OSError):
            pass
        # Every descriptor the child inherits but its pipes and stdio is closed first (worked out
        # here: the child's own steps are invisible to coverage, and so to mutation testing).
        inherited = _inherited(r_ops, w_ack, limit=os.sysconf("SC_OPEN_MAX"))
        pid = os.fork()
        if pid == 0:  # the child: never returns into the caller's stack
            failed = False  # (the exit code from a flag: os._exit of a non-int returns into the caller)
            try:
                for lo, hi in inherited:
                    os.closerange(lo, hi)
                _own_session()  # (here, not in _serve: a test runs _serve in its own process)
                _serve(Connection(r_ops, writable=False), Connection(w_ack, readable=False), self.arena,
                       self.SLOT_BYTES)
            except BaseException:
                failed = True
                with contextlib.suppress(BaseException):  # (a stderr the fork left closed)
                    traceback.print_exc()
            finally:
                os._exit(1 if failed else 0)
        if pid <= 0:  # pragma: no mutate
            # Only a mutant of the test above gets here (mutation testing): the child taking the
            # parent's path, whose kill() of pid 0 would kill the whole process group (mutmut).
            # It breaks the pipe (a frame that does not unpickle) so the other side fails, exit 1.
            with contextlib.suppress(OSError):  # pragma: no mutate
                Connection(w_ops, readable=False).send_bytes(b"x")  # pragma: no mutate
            os._exit(70)  # pragma: no mutate
        os.close(r_ops)
        os.close(w_ack)
        self.pid = pid
        self.owner = os.getpid()
        self.tx = Connection(w_ops, readable=False)
        self.rx = Connection(r_ack, writable=False)
        self.lock = threading.Lock()
        self.next_id = 0
        self.free_slots = list(range(self.SLOTS - 1, -1, -1))
        self.off_cpu: int | None = None  # the CPU the writer is kept off (keep_off_this_cpu)
        self.errors: dict[int, str] = {}  # rid -> the first error of that log
        self.acks: dict[int, str | None] = {}
        self.clock: Clock = time.monotonic  # wait_ack's deadline (a test's own clock)

    def ring(self, layout: RowLayout) -> tuple[int, RowRing] | None:
        """A free slot of the arena as an empty ring of ``layout`` (None: all in use)."""
        with self.lock:
            if not self.free_slots:
                return None
            slot = self.free_slots.pop()
        try:
            ring = RowRing(layout, self.arena, slot * self.SLOT_BYTES, self.SLOT_BYTES)
        except ValueError:  # rows too wide for a slot: refused, the slot stays free
            self.give_back(slot)
            raise
        ring.reset()
        return slot, ring

    def keep_off_this_cpu(self) -> None:
        """Let the writer run on every CPU this process may use but the one it runs on now (the
        loop's), if there is another; again only when the loop has moved. Measured (180 deg held
        1,500 it, load 1.7 on 2 cores, paired): the recording's wall-clock cost per iteration
        35 us unpinned (16-48: the woken writer often time-shared the loop's core) and 20.5 us
        pinned (17-23), the loop thread's CPU 10.3 vs 9.7 us."""
        cpu = _current_cpu()
        if cpu is None or cpu == self.off_cpu:
            return
        self.off_cpu = cpu
        with contextlib.suppress(AttributeError, OSError):
            allowed = os.sched_getaffinity(0)
            if len(allowed) > 1:
                os.sched_setaffinity(self.pid, allowed - {cpu})

    def let_on_every_cpu(self) -> None:
        """Undo :meth:`keep_off_this_cpu` while the loop waits for the writer (the final safety
        stop's sync): the loop's CPU is idle then, and the writer may take it when the other one
        is busy (a shared machine). The next :meth:`keep_off_this_cpu` keeps it off again.
        Measured (180 deg episode, 100 pairs in one process, load 1.7-2.0): from the last
        iteration to run_loop's return 5.0 / 4.7 ms pinned, 4.1 / 4.1 ms let on every CPU."""
        if self.off_cpu is None:
            return
        self.off_cpu = None
        with contextlib.suppress(AttributeError, OSError):
            os.sched_setaffinity(self.pid, os.sched_getaffinity(0))

    def give_back(self, slot: int) -> None:
        """The slot's log was closed and acknowledged: the child reads it no more."""
        with self.lock:
            self.free_slots.append(slot)

    def alive(self) -> bool:
        if self.owner != os.getpid():
            return False
        try:
            return os.waitpid(self.pid, os.WNOHANG) == (0, 0)
        except ChildProcessError:
            return False

    def send(self, msg: tuple[Any, ...]) -> None:
        self.tx.send_bytes(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))

    def poll(self, timeout: float = 0.0) -> None:
        """Take the child's messages that have arrived: ("e", rid, error) as soon as a log
        fails, ("a", rid, error | None) when a log was closed."""
        while self.rx.poll(timeout):
            kind, rid, err = pickle.loads(self.rx.recv_bytes())
            if kind == "e":
                self.errors.setdefault(rid, err)
            else:
                self.acks[rid] = err
            timeout = 0.0

    def wait_ack(self, rid: int, timeout: float) -> Any:
        deadline = self.clock() + timeout
        while rid not in self.acks:
            left = deadline - self.clock()
            if left <= 0:
                raise TimeoutError(f"the log writer process did not answer within {timeout:.0f} s")
            self.poll(left)
        self.errors.pop(rid, None)
        return self.acks.pop(rid)

    def kill(self) -> None:
        try:
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
        except (ProcessLookupError, ChildProcessError):
            pass
        self.drop()

    def drop(self) -> None:
        """Close this process's ends (a forked child of the owner must not keep them open:
        the writer would never see EOF)."""
        for c in (self.tx, self.rx):
            try:
                c.close()
            except OSError:
                pass


def _current_cpu() -> int | None:
    """The CPU this thread runs on now (Linux: field 39 of /proc/thread-self/stat)."""
    try:
        with open("/proc/thread-self/stat", "rb") as f:
            return int(f.read().rsplit(b")", 1)[1].split()[36])
    except (OSError, ValueError, IndexError):
        return None


def _inherited(*keep: int, limit: int) -> list[tuple[int, int]]:
    """The [lo, hi) ranges of descriptors a forked child closes to keep only stdio and ``keep``:
    above all the flock'ed log files of the recorders open at the fork (a lock lives as long
    as any holder of its descriptor, so the child would lock those paths for its whole life),
    and the parent's sockets (a simulator's, a robot's), which the child must never touch.
    Up to ``limit``, the descriptor limit (as CPython's subprocess does without /proc)."""
    out = []
    lo = 3
    for fd in sorted(keep):
        out.append((lo, fd))
        lo = fd + 1
    out.append((lo, limit))
    return out


#: How often the writer process looks at the rings when no message wakes it (a live viewer
#: sees a row this late at most, plus its encoding). Measured (bench --only recording, load 5):
#: 2 ms cost the writer ~4 us more CPU per iteration in wake-ups than 20 ms, and the loop more
#: wall time; 50 ms made the final safety stop wait longer for the backlog. With the block
#: encoder (writer.py rows()), paired, 180 deg held 1,500 it, 24 rounds each, load 3-3.5: the
#: recording's wall-clock cost 11.7 / 15.0 us at 20 ms, 8.4 / 8.4 us at 10 ms, 22.7 us at 5 ms
#: (writer CPU 22-23 us an iteration at 10-20 ms, 25.9 at 5 ms): the final safety stop waits
#: for a smaller backlog.
POLL_S = 0.01
#: The poll period while rows are coming (the last look found some): the backlog a safety stop
#: waits for is then this long, not POLL_S. Measured (180 deg episode, 177 it, load 0.5): the
#: final safety stop waited 17-20 us an iteration at 10 ms (91 rows encoded while the loop
#: waited), 5-9 us at 2 ms, 5-6 us at 1 ms; a look every 2 ms still finds ~17 rows, enough for
#: the block encoder's templates (writer.py rows(): 8 rows and up).
POLL_ACTIVE_S = 0.002


class _OpenLog:
    """The writer process's side of one open log: its writer, its ring and how far it got,
    the reason strings the loop named, and when to close the open chunk: after the row at
    which the loop's wall clock (each row carries it) passed ``flush_period_s`` since the last
    flush, as when the loop's process said when (the chunks of a run are laid out as before),
    and on this process's own clock for anything else unflushed (an event with no rows after)."""

    def __init__(self, w: _LogWriter, ring: RowRing | None, flush_period: float, wall0: float,
                 clock: Clock = time.monotonic) -> None:
        self.w, self.ring = w, ring
        self.done = 0
        self.reasons = [""]
        self.flush_period = flush_period
        self.clock = clock
        self.flushed_at = clock()
        self.flushed_wall = wall0  # the loop's wall clock at the last flush (its open at first)
        self.last_wall = wall0
        self.dirty = False

    def catch_up(self, upto: int) -> None:
        """Encode the ring's rows up to ``upto`` (committed by the loop), then free them; an
        event's rows (:meth:`RowRing.put_event`) are written where they are, as its message was."""
        ring = self.ring
        if ring is None or upto <= self.done:
            return
        at = self.done
        for head in ring.event_heads(at, upto):
            if head > at:
                self._rows(at, head)
            ns, payload, n = ring.event_at(head)
            self.apply(("m", T_EVENT, ns, payload))
            at = head + n
        if at < upto:
            self._rows(at, upto)
        self.done = upto
        ring.done(upto)

    def _rows(self, start: int, stop: int) -> None:
        """Encode the iterations' rows [start, stop), closing the chunk after the row at which the
        loop's wall clock passed the flush period."""
        ring = self.ring
        assert ring is not None
        period, layout = self.flush_period, ring.layout
        for blk in ring.block(start, stop):
            start = 0
            walls = blk[:, WALL].tolist()
            for i, wall in enumerate(walls):
                if wall - self.flushed_wall >= period:
                    write_ring_rows(self.w, layout, [blk[start : i + 1]], self.reasons)
                    self._flush(wall)
                    start = i + 1
            if start < len(blk):
                write_ring_rows(self.w, layout, [blk[start:]], self.reasons)
                self.dirty = True
            self.last_wall = walls[-1]

    def _flush(self, wall: float) -> None:
        self.w.flush()
        self.flushed_at, self.flushed_wall, self.dirty = self.clock(), wall, False

    def apply(self, op: tuple[Any, ...]) -> None:
        if op[0] == "r":  # the id of a reason string (the next one)
            self.reasons.append(op[1])
            return
        self.w.apply(op)
        if op[0] == "f":
            self.flushed_at, self.flushed_wall, self.dirty = self.clock(), self.last_wall, False
        elif op[0] == "m":
            self.dirty = True

    def flush_due(self, now: float) -> float:
        """Flush if this process's clock passed the period with something unflushed; seconds
        until that is due."""
        if not self.dirty:
            return self.flush_period
        left = self.flushed_at + self.flush_period - now
        if left <= 0:
            self._flush(self.last_wall)
            return self.flush_period
        return left


class Server:
    """The writer process's state and steps: the open logs (by recorder id) and their first
    errors; answers go out on ``tx`` (a :class:`multiprocessing.connection.Connection`).
    :func:`serve` is the loop over these steps; a test can take them one at a time.

    Messages (pickled tuples, from :class:`~spjctl.record.recorder.McapRecorder`):
    ``("o", rid, path, law, meta, viz, ring_spec)`` opens a log, ``ring_spec`` = (slot,
    n_joints, n_points, flush_period, wall0) or None (no ring: rows come in messages, flushed
    every second of this process's clock); ``("b", rid, upto, heads, sizes, blob, tail)``: the
    ring's rows before ``upto`` first, then the packed rows, then the ``tail`` operations
    (:meth:`_OpenLog.apply`); a ``("c",)`` in it closes the log and a ``("s",)`` asks for an
    answer once written: ``("a", rid, error | None)``. A log's first error goes out at once
    as ``("e", rid, error)``, and the log is finalized as far as it got."""

    def __init__(self, tx: Any, arena: Any, slot_bytes: int, clock: Clock = time.monotonic) -> None:
        self.tx, self.arena, self.slot_bytes, self.clock = tx, arena, slot_bytes, clock
        self.logs: dict[int, _OpenLog] = {}
        self.errors: dict[int, str] = {}
        self.streaming = False  # the last look at the rings found rows: look again sooner
        self._fed = False  # a message's catch-up encoded rows since the last look (rows are coming too)

    def _answer(self, *msg: Any) -> None:
        with contextlib.suppress(OSError):  # the loop's process is gone: nobody to tell
            self.tx.send_bytes(pickle.dumps(msg))

    def failed(self, rid: int, exc: BaseException) -> None:
        first = rid not in self.errors
        self.errors.setdefault(rid, error_text(exc))
        lg = self.logs.pop(rid, None)
        if lg is not None:
            if lg.ring is not None:
                lg.ring.fail()
            with contextlib.suppress(Exception):
                lg.w.finish()
        if first:  # tell the loop at once: a run that cannot be recorded must stop
            self._answer("e", rid, self.errors[rid])

    def handle(self, msg: tuple[Any, ...]) -> None:
        rid = msg[1]
        closing = syncing = False
        try:
            if msg[0] == "o":
                _, _, path, law, meta, viz, ring_spec = msg
                ring = None
                flush_period = 1.0
                if ring_spec is not None:
                    slot, n_joints, n_points, flush_period, wall0 = ring_spec
                    ring = RowRing(RowLayout(n_joints, n_points), self.arena, slot * self.slot_bytes,
                                   self.slot_bytes)
                else:
                    wall0 = self.clock()
                self.logs[rid] = _OpenLog(_LogWriter(Path(path), law, meta, viz), ring, flush_period, wall0,
                                          self.clock)
                # Its run's rows come next: the first look POLL_ACTIVE_S away, not POLL_S (a 180 deg
                # episode is ~15 ms: its whole first half was the final safety stop's backlog).
                self._fed = ring is not None
            else:
                _, _, upto, heads, sizes, blob, tail = msg
                closing = any(op[0] == "c" for op in tail)
                syncing = any(op[0] == "s" for op in tail)  # the sender waits until this is written
                lg = self.logs.get(rid)
                if lg is not None:
                    if upto > lg.done:  # rows are coming (what the next look must know: catch_up)
                        self._fed = True
                    lg.catch_up(upto)  # the rows before this message first
                    if heads:
                        finite = _all_finite(sizes, blob)
                        for head, arrays in _unpack(heads, sizes, blob):
                            lg.w.row(head, arrays, finite)
                        lg.dirty = True
                    for op in tail:
                        lg.apply(op)
                    lg.w.check()  # a write error inside the SDK's log() raises nowhere else
        except Exception as exc:
            self.failed(rid, exc)
        if closing:
            self.logs.pop(rid, None)
            self._answer("a", rid, self.errors.pop(rid, None))
        elif syncing:  # answered like a close, the log stays open
            self._answer("a", rid, self.errors.get(rid))

    def committed(self) -> list[tuple[int, int]]:
        """(rid, rows committed) of every log with a ring, read before the messages: a row
        committed before this read was committed after every message sent before it."""
        return [(rid, lg.ring.committed()) for rid, lg in self.logs.items() if lg.ring is not None]

    def catch_up(self, counts: list[tuple[int, int]]) -> None:
        """Encode the rings' rows up to ``counts`` (from :meth:`committed`). Rows are coming
        (:attr:`streaming`) when this look found some *or* a message since the last look had
        rows to encode first: a mode_switch event's batch takes the rows the look would have
        found, and the next look was POLL_S away instead of POLL_ACTIVE_S (measured, 180 deg
        episode: the final safety stop then found 91 rows to encode, ~2.9 ms, in half the runs)."""
        self.streaming, self._fed = self._fed, False
        for rid, upto in counts:
            lg = self.logs.get(rid)
            if lg is not None and upto > lg.done:
                self.streaming = True
                try:
                    lg.catch_up(upto)
                    lg.w.check()
                except Exception as exc:
                    self.failed(rid, exc)

    def flush_due(self, now: float) -> float | None:
        """Flush every log that is due at ``now``; how long to wait for messages (None: no log
        open, nothing to look at until one comes)."""
        timeout = None if not self.logs else POLL_ACTIVE_S if self.streaming else POLL_S
        for rid, lg in list(self.logs.items()):
            try:
                timeout = min(timeout, lg.flush_due(now))  # type: ignore[type-var]
            except Exception as exc:
                self.failed(rid, exc)
        return timeout

    def at_eof(self) -> None:
        """The loop's process is gone: write what it committed, finalize every open log."""
        for lg in self.logs.values():
            with contextlib.suppress(Exception):
                if lg.ring is not None:
                    lg.catch_up(lg.ring.committed())
                lg.w.finish()


def serve(rx: Any, tx: Any, arena: Any, slot_bytes: int, clock: Clock = time.monotonic) -> None:
    """The writer process's loop until ``rx`` reaches EOF: wait for a message or the next poll
    of the rings (never longer than :data:`POLL_S` while a log is open), take every message
    that is there, the rings' rows, the flushes that are due."""
    srv = Server(tx, arena, slot_bytes, clock)
    eof = False
    timeout: float | None = None
    while not eof:
        ready = rx.poll(timeout)
        counts = srv.committed()  # before the messages (Server.committed)
        while ready:
            try:
                msg = pickle.loads(rx.recv_bytes())
            except EOFError:
                eof = True
                break
            srv.handle(msg)
            ready = rx.poll(0)
        srv.catch_up(counts)
        timeout = srv.flush_due(clock())
    srv.at_eof()


def _batch_scheduling() -> None:
    """Linux SCHED_BATCH for the writer process: it never preempts the loop when it wakes up.
    Measured: a pipe write wakes its reader "synchronously" (the kernel runs the woken writer
    on the loop's core at once), and the loop's 200-byte event write then returned only after
    the writer had encoded its backlog: 5-12 ms per mode_switch event, 60-190 us with
    SCHED_BATCH (load 4.6 on 2 cores). Same priority otherwise; allowed without privileges."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))


def _own_session() -> None:
    """The writer process in a session of its own, hence (Linux, ``sched_autogroup_enabled``)
    in a scheduling group of its own: the kernel shares the CPU fairly between groups first, so
    in the loop's group the writer's CPU was taken from the loop's share. Measured (180 deg held
    1,500 it, paired, 16 rounds each, load 5.5-6.6 on 2 cores): the recording's wall-clock cost
    67.5 / 76.2 us an iteration in the loop's session, 32.8 / 31.2 us in its own; the loop
    thread's CPU and the writer's unchanged. Also: a signal to the loop's process group (Ctrl-C,
    a job killed with ``kill -9 -PGID``, a terminal's hangup) no longer reaches the writer, which
    still ends at EOF of its pipe, after finalizing every log (tests/test_writer_session.py)."""
    with contextlib.suppress(AttributeError, OSError):
        os.setsid()


def _serve(rx: Any, tx: Any, arena: Any, slot_bytes: int) -> None:
    """The forked child: its process set-up, then :func:`serve`."""
    _batch_scheduling()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # The parent's objects were copied by fork: never collect (and finalize) any of them here.
    gc.freeze()
    serve(rx, tx, arena, slot_bytes)


_PROC: _WriterProcess | None = None
_PROC_LOCK = threading.Lock()


def _after_fork_in_child() -> None:
    global _PROC
    if _PROC is not None:
        _PROC.drop()
        _PROC = None


os.register_at_fork(after_in_child=_after_fork_in_child)


def _writer_process() -> _WriterProcess | None:
    """This process's writer child, started on first use; None where none can be made
    (daemonic workers such as Dask's or multiprocessing.Pool's, no fork, fork failed)."""
    global _PROC
    import multiprocessing

    if not hasattr(os, "fork") or multiprocessing.current_process().daemon:
        return None
    with _PROC_LOCK:
        if _PROC is not None and not _PROC.alive():
            _PROC.drop()
            _PROC = None
        if _PROC is None:
            try:
                _PROC = _WriterProcess()
            except OSError:
                return None
        return _PROC
