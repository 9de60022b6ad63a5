"""One loop iteration as one row of float64 numbers, and a ring of such rows.

The loop's side of a recording (:meth:`RowRing.put`) copies the iteration's numbers into a
preallocated row (the scalars' ``struct`` bytes and each array's ``tobytes()``, joined and written
with one slice assignment); no dict, no JSON, no pickling, no object kept alive. The writer's side
(:func:`row_record`) turns a row back into exactly what :meth:`spjctl.record.writer._LogWriter.row`
was given before the ring existed (:func:`spjctl.record.writer.record_row` of the
:class:`~spjctl.sink.IterationRecord`), so the messages are the same (tested on every kind of
row). A row the layout cannot carry (another dtype, another size, a frame to encode, a control
output of another class or with other scalar types) goes the slow way, as that tuple
(``put`` returns False).

Row layout (``RowLayout``; n joints, p points), float64 each::

    k, t, flags, reason id, sigma, lam, delta, err_norm, err_inf, cond, rank, wall (not logged),
    q (n), s (2p), Z (p), cMo (16), eJe (6n), cMo_true (16), qdot_cmd (n), qdot_applied (n),
    fMc_true (16), fMo_true (16)

An event (:meth:`RowRing.put_event`: a ``/spjctl/events`` message, its log time and JSON) takes one
or more rows of its own, in order with the iterations' rows: each says ``F_EVENT`` (the first) or
``F_EVENT_MORE`` in ``flags``, the log time (int64) in place of ``t``, the rows it takes in place of
``reason id``, the JSON's length in place of ``sigma``, ``wall``; the JSON fills the rest of its rows.

An absent array (None) is written as zeros and its flag left clear. The ring's counters are three
int64 in front of the rows: rows committed (written by the loop, after the row's numbers), rows
done (written by the writer once it has encoded them) and "failed" (set by the writer when the log
cannot be written: the loop looks at it without a system call). The loop never writes over a row
the writer has not done (it waits, bounded: ``McapRecorder._room``).
"""

from __future__ import annotations

import struct
from functools import lru_cache
from typing import Any

import numpy as np

from spjctl.sink import IterationRecord
from spjctl.step import ControlOutput

N_SCALARS = 12
K, T, FLAGS, REASON, SIGMA, LAM, DELTA, ERR_NORM, ERR_INF, COND, RANK, WALL = range(12)
F_VALID, F_OUT, F_TIE, F_CMO, F_EJE, F_CMO_TRUE, F_FMC, F_FMO = (1 << i for i in range(8))
F_EVENT, F_EVENT_MORE = 1 << 8, 1 << 9  # an event's first row, its other rows (an iteration's flags are < 256)
#: An event row's scalars: 0, the log time (ns, int64), flags, rows, bytes, six zeros, wall.
_EVENT_HEAD = struct.Struct("<dq10d")
MAX_EVENT_ROWS = 8  # a longer event goes the slow way (a message to the writer)

_F64 = np.dtype(np.float64)  # the canonical instance: an array of float64 has this very object
_SCALARS = struct.Struct("<12d")
_FLOATS = (float, np.float64)
_INTS = (int, np.int64, np.intp)
_BOOLS = (bool, np.bool_)
HEADER_BYTES = 64  # the counters, on a cache line of their own


class RowLayout:
    """Where each number of an iteration goes in a row, for ``n`` joints and ``p`` points."""

    def __init__(self, n_joints: int, n_points: int) -> None:
        n, p = int(n_joints), int(n_points)
        self.n_joints, self.n_points = n, p
        self.sizes = (n, 2 * p, p, 16, 6 * n, 16, n, n, 16, 16)
        self.slices: list[slice] = []
        o = N_SCALARS
        for size in self.sizes:
            self.slices.append(slice(o, o + size))
            o += size
        self.width = o

    def as_tuple(self) -> tuple[int, int]:
        return self.n_joints, self.n_points


@lru_cache(maxsize=64)
def _mode(sigma: int) -> str:
    """ControlOutput.mode of a sigma, from the class itself (one definition of the names)."""
    return ControlOutput(np.zeros(0), sigma, 0.0, 0.0, 0.0, 0.0, 0.0, 0).mode


class RowRing:
    """``capacity`` rows of a layout over a buffer (shared memory with the writer process, or
    this process's own for the inline writer), with its counters.

    :meth:`put` is the loop's side (it never blocks: the caller checks :meth:`full` first and
    waits or drains); :meth:`committed`, :meth:`block` and :meth:`done` the writer's.
    """

    def __init__(self, layout: RowLayout, buf: Any, offset: int = 0, nbytes: int | None = None) -> None:
        self.layout = layout
        nbytes = len(buf) - offset if nbytes is None else nbytes
        w = layout.width
        self.capacity = (nbytes - HEADER_BYTES) // (8 * w)
        if self.capacity < 2:
            raise ValueError(f"a ring of {nbytes} bytes holds no rows of {w} numbers")
        self.counters = np.frombuffer(buf, dtype=np.int64, count=3, offset=offset)
        self.rows = np.frombuffer(buf, dtype=np.float64, count=self.capacity * w, offset=offset + HEADER_BYTES)
        self.rows = self.rows.reshape(self.capacity, w)
        self._mv = memoryview(self.rows.reshape(-1)).cast("B")
        self._stride = 8 * w
        # The loop's state: rows committed, the writer's last known done count, reason ids,
        # the target transform last sent (the target does not move: sent when it changes).
        self.count = 0
        self.freed = 0
        self.reasons: dict[str, int] = {"": 0}
        self.target_M: Any = None
        n, p = layout.n_joints, layout.n_points
        self._n = (n, 2 * p, p)  # sizes checked one by one (the others: by the row's total)
        self._z16, self._zJ, self._zq = bytes(8 * 16), bytes(8 * 6 * n), bytes(8 * n)

    def reset(self) -> None:
        """Start empty (a ring reused by the next recorder of this process)."""
        self.counters[:] = 0
        self.count = self.freed = 0
        self.reasons = {"": 0}
        self.target_M = None

    # -- the loop's side ---------------------------------------------------------------------
    def full(self, rows: int = 1) -> bool:
        """Fewer than ``rows`` free rows (as far as the writer's done count, re-read here, says)."""
        if self.count + rows - self.freed <= self.capacity:
            return False
        self.freed = int(self.counters[1])
        return self.count + rows - self.freed > self.capacity

    def event_rows(self, nbytes: int) -> int:
        """Rows an event of ``nbytes`` of JSON takes (:meth:`put_event`)."""
        per = self._stride - _EVENT_HEAD.size
        return max(1, -(-nbytes // per))

    def carries_event(self, rows: int, ns: int) -> bool:
        """Whether :meth:`put_event` takes an event of ``rows`` rows at log time ``ns``."""
        return rows <= MAX_EVENT_ROWS and 4 * rows <= self.capacity and -(1 << 63) <= ns < (1 << 63)

    def put_event(self, ns: int, payload: bytes, wall: float = 0.0) -> bool:
        """Copy one event (log time ``ns``, its JSON ``payload``) into the next rows and commit
        them: True. False when it takes more than :data:`MAX_EVENT_ROWS` or more than a quarter
        of the ring, or its time is not an int64 (the caller sends it the slow way). The caller
        made sure :meth:`event_rows` rows are free (:meth:`full`). No system call and nothing
        for the writer to wake up for: it reads the event at its next look, in order with the rows
        (a message to the writer cost the loop ~40 us of pipe write and wake-up, measured)."""
        n = self.event_rows(len(payload))
        if not self.carries_event(n, ns):
            return False
        stride, head, per = self._stride, _EVENT_HEAD.size, self._stride - _EVENT_HEAD.size
        mv, cap, c = self._mv, self.capacity, self.count
        size = len(payload)
        for j in range(n):
            o = ((c + j) % cap) * stride
            flag = F_EVENT if j == 0 else F_EVENT_MORE
            mv[o : o + head] = _EVENT_HEAD.pack(0.0, ns, flag, n, size, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, wall)
            part = payload[j * per : (j + 1) * per]
            mv[o + head : o + head + len(part)] = part
        self.count = c = c + n  # (our count first, as put)
        self.counters[0] = c
        return True

    def put(self, rec: IterationRecord, wall: float = 0.0) -> bool | str:
        """Copy one iteration into the next row and commit it: True. False when the layout cannot
        carry it (the caller sends it the slow way); a reason string not seen before (the caller
        tells the writer its id in :attr:`reasons`, then puts again). The caller made sure a
        row is free (:meth:`full`) and that no frame of this iteration is to be logged.
        ``wall``: the loop's monotonic clock now (not logged: the writer closes a chunk where
        the loop's wall time crossed a flush period, as when the loop itself said when).

        The row is one ``bytes.join`` of the scalars' ``struct`` bytes and each array's
        ``tobytes()`` (C order, as ``ravel``), written with one slice assignment: measured 1.1 us
        against 2.3 us for ``np.concatenate(..., out=row)`` (whose dispatch is per array)."""
        obs, out = rec.obs, rec.out
        valid = obs.valid
        rid = self.reasons.get(obs.reason)
        if rid is None:
            return obs.reason if obs.reason.__class__ is str else False
        q, s, Z, applied = obs.q, obs.s, obs.Z, rec.applied
        n, n2p, np_ = self._n
        f64 = _F64
        if (q.size != n or s.size != n2p or Z.size != np_ or applied.size != n or valid.__class__ not in _BOOLS
                or rec.k.__class__ is not int or obs.t.__class__ not in _FLOATS or q.dtype is not f64
                or s.dtype is not f64 or Z.dtype is not f64 or applied.dtype is not f64):
            return False
        z16 = self._z16
        flags = F_VALID if valid else 0
        cMo, eJe, cMo_t, fMc = obs.cMo, rec.eJe, obs.cMo_true, obs.fMc_true
        if fMc is None:
            b_fMc = b_fMo = z16
        elif fMc.dtype is not f64:
            return False
        else:
            flags |= F_FMC
            b_fMc, b_fMo = fMc.tobytes(), z16
            fMo = obs.fMo_true
            if fMo is not None and fMo is not self.target_M:
                if fMo.dtype is not f64:
                    return False
                b_fMo = fMo.tobytes()
                flags |= F_FMO
        if cMo is None:
            b_cMo = z16
        elif cMo.dtype is not f64:
            return False
        else:
            flags |= F_CMO
            b_cMo = cMo.tobytes()
        if eJe is None:
            b_eJe = self._zJ
        elif eJe.dtype is not f64:
            return False
        else:
            flags |= F_EJE
            b_eJe = eJe.tobytes()
        if cMo_t is None:
            b_cMo_t = z16
        elif cMo_t.dtype is not f64:
            return False
        else:
            flags |= F_CMO_TRUE
            b_cMo_t = cMo_t.tobytes()
        if out is None:
            b_qdot = self._zq
            scalars = _SCALARS.pack(rec.k, obs.t, flags, rid, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, wall)
        else:
            if out.__class__ is not ControlOutput:
                return False
            sigma, lam, delta, en, ei, cond, rank, tie = (
                out.sigma, out.lam, out.delta, out.err_norm, out.err_inf, out.cond, out.rank, out.tie_break)
            f = _FLOATS
            if (sigma.__class__ not in _INTS or rank.__class__ not in _INTS or tie.__class__ not in _BOOLS
                    or lam.__class__ not in f or delta.__class__ not in f or en.__class__ not in f
                    or ei.__class__ not in f or cond.__class__ not in f):
                return False
            qdot = out.qdot
            if qdot.dtype is not f64:
                return False
            b_qdot = qdot.tobytes()
            flags |= (F_OUT | F_TIE) if tie else F_OUT
            scalars = _SCALARS.pack(rec.k, obs.t, flags, rid, sigma, lam, delta, en, ei, cond, rank, wall)
        blob = b"".join((scalars, q.tobytes(), s.tobytes(), Z.tobytes(), b_cMo, b_eJe, b_cMo_t, b_qdot,
                         applied.tobytes(), b_fMc, b_fMo))
        if len(blob) != self._stride:  # a pose, eJe or a command of another size
            return False
        o = (self.count % self.capacity) * self._stride
        self._mv[o : o + self._stride] = blob
        if flags & F_FMO:
            self.target_M = obs.fMo_true
        # Commit: the writer reads a row only once the counter says so. (Our count first: a
        # signal between the two lines leaves the row to be committed with the next one.)
        self.count = c = self.count + 1
        self.counters[0] = c
        return True

    # -- the writer's side -------------------------------------------------------------------
    def committed(self) -> int:
        return int(self.counters[0])

    def block(self, start: int, stop: int) -> list[np.ndarray]:
        """Rows [start, stop) as one or two views (a wrap), in order."""
        cap = self.capacity
        a, b = start % cap, stop - start
        if a + b <= cap:
            return [self.rows[a : a + b]]
        return [self.rows[a:], self.rows[: a + b - cap]]

    def done(self, n: int) -> None:
        self.counters[1] = n

    def event_heads(self, start: int, stop: int) -> list[int]:
        """The rows in [start, stop) that begin an event (absolute row numbers, in order)."""
        out: list[int] = []
        at = start
        for blk in self.block(start, stop):
            out.extend((np.flatnonzero(blk[:, FLAGS] == F_EVENT) + at).tolist())
            at += len(blk)
        return out

    def event_at(self, i: int) -> tuple[int, bytes, int]:
        """(log time ns, JSON, rows taken) of the event that begins at row ``i``."""
        stride, head, cap = self._stride, _EVENT_HEAD.size, self.capacity
        o = (i % cap) * stride
        _, ns, _, n, size, *_ = _EVENT_HEAD.unpack_from(self._mv, o)
        n, size = int(n), int(size)
        parts = [bytes(self._mv[((i + j) % cap) * stride + head : ((i + j) % cap + 1) * stride]) for j in range(n)]
        return ns, b"".join(parts)[:size], n

    def fail(self) -> None:
        """The writer's side: this log failed (the loop then reads why from the pipe)."""
        self.counters[2] = 1

    def failed(self) -> bool:
        return bool(self.counters[2])


def row_record(layout: RowLayout, row: np.ndarray, reasons: list[str]) -> tuple[tuple[Any, ...], list[Any]]:
    """One ring row -> (head, arrays) as :func:`spjctl.record.writer.record_row` makes them from
    the :class:`~spjctl.sink.IterationRecord` (head = (k, t, valid, reason, out, image); out =
    (sigma, mode, lam, delta, err_norm, err_inf, cond, rank, tie_break) or None when held; the
    arrays flat views of the row, None where absent)."""
    return _record(layout, row, row[:11].tolist(), reasons)


def block_records(layout: RowLayout, rows: np.ndarray, reasons: list[str]) -> Any:
    """:func:`row_record` of each row of a block, in order (the scalars of the whole block are
    turned into Python numbers at once)."""
    for row, scalars in zip(rows, rows[:, :11].tolist(), strict=True):
        yield _record(layout, row, scalars, reasons)


def _record(layout: RowLayout, row: np.ndarray, scalars: list[float],
            reasons: list[str]) -> tuple[tuple[Any, ...], list[Any]]:
    k, t, flags, reason, sigma, lam, delta, en, ei, cond, rank = scalars[:11]
    flags = int(flags)
    out = None
    if flags & F_OUT:
        sigma = int(sigma)
        out = (sigma, _mode(sigma), lam, delta, en, ei, cond, int(rank), bool(flags & F_TIE))
    head = (int(k), t, bool(flags & F_VALID), reasons[int(reason)], out, None)
    sl = layout.slices
    return head, [
        row[sl[0]], row[sl[1]], row[sl[2]],
        row[sl[3]] if flags & F_CMO else None,
        row[sl[4]] if flags & F_EJE else None,
        row[sl[5]] if flags & F_CMO_TRUE else None,
        row[sl[6]] if flags & F_OUT else None,
        row[sl[7]],
        row[sl[8]] if flags & F_FMC else None,
        row[sl[9]] if flags & F_FMO else None,
    ]


def finite_rows(layout: RowLayout, rows: np.ndarray) -> np.ndarray:
    """Per row: every number of its arrays is finite (absent arrays are zeros). What the
    writer's ``finite`` fast path needs: the scalars are checked where they are encoded."""
    return np.isfinite(rows[:, N_SCALARS:]).all(axis=1)
