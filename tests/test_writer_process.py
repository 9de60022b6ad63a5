"""The writer process (spjctl.record.process), driven in the test's own process: its serving
loop over real pipes (``multiprocessing`` Connections on ``os.pipe()``), a real shared arena
and real MCAP files read back with the official ``mcap`` reader; time given by the test's own
clock (no timed assertions). And the loop's side of it: a real forked writer, its slots, its
answers, its death; the child's process set-up (scheduling, signals, descriptors)."""

from __future__ import annotations

import ctypes
import gc
import io
import mmap
import multiprocessing
import os
import pickle
import resource
import signal
import threading
import time
from collections.abc import Iterator
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from log_helpers import chunks, messages
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from spjctl.config import load_config
from spjctl.controller import ControlOutput
from spjctl.driver import DriverInfo, Observation
from spjctl.record import T_EVENT, T_OBS, McapRecorder
from spjctl.record import process as proc_mod
from spjctl.record.process import (
    POLL_ACTIVE_S,
    POLL_S,
    Server,
    _after_fork_in_child,
    _batch_scheduling,
    _current_cpu,
    _inherited,
    _serve,
    _writer_process,
    _WriterProcess,
    serve,
)
from spjctl.record.ring import HEADER_BYTES, RowLayout, RowRing
from spjctl.record.writer import _pack, error_text, record_row
from spjctl.sink import IterationRecord

I4 = np.eye(4)
LAYOUT = RowLayout(2, 4)
CAP = 8  # rows a slot holds here
SLOT_BYTES = HEADER_BYTES + 8 * LAYOUT.width * CAP
MS = 1_000_000  # ns


class Clock:
    """The writer's clock, set by the test."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def _rec(k: int, reason: str = "") -> IterationRecord:
    """A 2-joint, 4-point iteration at t = 0.04 k (numbers that tell rows apart)."""
    out = ControlOutput(qdot=np.array([0.25, -0.5]) * k, sigma=2, lam=0.5, delta=0.0, err_norm=1.0 / (k + 1),
                        err_inf=0.75, cond=3.0, rank=2, tie_break=False)
    obs = Observation(t=0.04 * k, q=np.array([0.125, 2.0]) + k, s=np.full((4, 2), 0.1), Z=np.full(4, 1.5),
                      cMo=I4, valid=reason == "", reason=reason, cMo_true=I4)
    return IterationRecord(k=k, obs=obs, eJe=np.arange(12.0).reshape(6, 2), out=out, applied=np.array([0.25, -0.5]))


def _pipe() -> tuple[Connection, Connection]:
    """(read end, write end) of a fresh pipe."""
    r, w = os.pipe()
    return Connection(r, writable=False), Connection(w, readable=False)


def _answers(rx: Connection) -> list[tuple[Any, ...]]:
    out = []
    while rx.poll(0):
        out.append(pickle.loads(rx.recv_bytes()))
    return out


def _chunks_on_disk(path: Path) -> list[tuple[int, int]]:
    """(message_start_time, message_end_time) of each chunk already in the file, read with the
    official stream reader up to where the file (maybe still being written) ends."""
    out = []
    try:
        for r in StreamReader(io.BytesIO(path.read_bytes()), emit_chunks=True).records:
            if isinstance(r, Chunk):
                out.append((r.message_start_time, r.message_end_time))
    except Exception:  # the unfinished end of a file being written
        pass
    return out


def _finalized(path: Path) -> bool:
    with open(path, "rb") as f:
        return make_reader(f).get_summary() is not None


def _ks(path: Path) -> list[int]:
    return [o["k"] for o in messages(path, T_OBS)]


def _batch(rid: int, upto: int, *tail: tuple[Any, ...], rows: list[IterationRecord] = ()) -> tuple[Any, ...]:
    """A batch message as the recorder sends it: ring rows before ``upto``, packed rows, tail."""
    heads, sizes, blob = _pack([record_row(r, _Target(), 0) for r in rows])
    return ("b", rid, upto, heads, sizes, blob, tuple(tail))


class _Target:
    target_M = None


class Bench:
    """A Server over a real arena and pipe, and the loop's side of its rings."""

    def __init__(self, tmp: Path, clock: Clock | None = None, slots: int = 4) -> None:
        self.tmp = tmp
        self.arena = mmap.mmap(-1, slots * SLOT_BYTES)
        self.rx, tx = _pipe()
        self.clock = clock or Clock(50.0)
        self.srv = Server(tx, self.arena, SLOT_BYTES, self.clock)
        self.rings: dict[int, RowRing] = {}

    def open(self, rid: int, slot: int | None, flush_period: float = 1.0, wall0: float = 100.0,
             name: str | None = None) -> Path:
        path = self.tmp / (name or f"log{rid}.mcap")
        spec = None
        if slot is not None:
            ring = self.rings[rid] = RowRing(LAYOUT, self.arena, slot * SLOT_BYTES, SLOT_BYTES)
            ring.reset()
            spec = (slot, *LAYOUT.as_tuple(), flush_period, wall0)
        self.srv.handle(("o", rid, str(path), "spjasm", {"m": {"x": "1"}}, {}, spec))
        return path

    def put(self, rid: int, k: int, wall: float, reason: str = "") -> None:
        assert self.rings[rid].put(_rec(k, reason), wall=wall) is True

    def close(self, rid: int) -> list[tuple[Any, ...]]:
        ring = self.rings.get(rid)
        self.srv.handle(_batch(rid, 0 if ring is None else ring.count, ("c",)))
        return _answers(self.rx)


# == the serving steps, one at a time ==========================================================
def test_open_rows_ops_close_make_the_log_in_order(tmp_path: Path) -> None:
    """Ring rows (before ``upto``), then the batch's own rows, then its tail; the reason the
    loop named by id; the close answered once and the log finalized (read by mcap)."""
    b = Bench(tmp_path)
    p = b.open(1, slot=2)  # not slot 0: the ring is where the slot says in the arena
    b.put(1, 0, wall=100.0)
    b.srv.handle(_batch(1, 1, ("r", "occluded")))  # reason id 1 from here on
    ring = b.rings[1]
    ring.reasons["occluded"] = 1
    b.put(1, 1, wall=100.1, reason="occluded")
    b.put(1, 2, wall=100.2)
    ev = orjson.dumps({"t": 0.1, "kind": "mode_switch", "data": {"k": 2, "from": 2, "to": 1}})
    b.srv.handle(_batch(1, 3, ("m", T_EVENT, 100 * MS, ev), rows=[_rec(3)]))
    assert ring.counters[1] == 3  # the rows it encoded are free again
    assert _answers(b.rx) == []  # nothing to say yet
    assert b.close(1) == [("a", 1, None)]
    assert _finalized(p) and b.srv.logs == {}
    obs = messages(p, T_OBS)
    assert [o["k"] for o in obs] == [0, 1, 2, 3]
    assert [o["reason"] for o in obs] == ["", "occluded", "", ""]
    assert obs[2]["q"] == [2.125, 4.0] and obs[3]["t"] == 0.04 * 3
    assert [e["kind"] for e in messages(p, T_EVENT)] == ["mode_switch"]
    with open(p, "rb") as f:
        assert {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}["m"] == {"x": "1"}


def test_a_sync_is_answered_and_the_log_stays_open(tmp_path: Path) -> None:
    b = Bench(tmp_path)
    p = b.open(4, slot=0)
    b.put(4, 0, wall=100.0)
    b.srv.handle(_batch(4, 1, ("f",), ("s",)))
    assert _answers(b.rx) == [("a", 4, None)]
    assert [ks for ks in _chunks_on_disk(p)] == [(0, 0)]  # flushed and on disk before the answer
    b.put(4, 1, wall=100.1)
    assert b.close(4) == [("a", 4, None)]
    assert _ks(p) == [0, 1]


def test_a_batch_with_no_new_rows_and_a_closed_logs_rows(tmp_path: Path) -> None:
    """The same ``upto`` twice (an event with no iteration between) writes nothing twice; a
    log closed while the loop had read its counters is not caught up after."""
    b = Bench(tmp_path)
    p = b.open(1, slot=0)
    b.put(1, 0, wall=100.0)
    b.srv.handle(_batch(1, 1))
    b.srv.handle(_batch(1, 1, ("m", T_EVENT, 0, b'{"t":0.0,"kind":"x","data":{}}')))
    counts = b.srv.committed()
    assert counts == [(1, 1)]
    b.put(1, 1, wall=100.1)
    assert b.close(1) == [("a", 1, None)]
    b.srv.catch_up([*counts, (1, 2)])  # the log is gone: nothing, no error
    assert _answers(b.rx) == [] and _ks(p) == [0, 1]


def test_several_logs_at_once_each_in_its_slot(tmp_path: Path) -> None:
    b = Bench(tmp_path)
    p1, p3 = b.open(1, slot=1), b.open(3, slot=3)
    for k in range(5):
        b.put(1, k, wall=100.0 + 0.1 * k)
        b.put(3, 10 + k, wall=100.0 + 0.1 * k)
    assert sorted(b.srv.committed()) == [(1, 5), (3, 5)]
    b.srv.catch_up(b.srv.committed())
    assert b.rings[1].counters[1] == 5 and b.rings[3].counters[1] == 5
    assert b.close(3) == [("a", 3, None)]
    b.put(1, 5, wall=100.5)
    assert b.close(1) == [("a", 1, None)]
    assert _ks(p1) == [0, 1, 2, 3, 4, 5] and _ks(p3) == [10, 11, 12, 13, 14]


def test_rows_across_the_end_of_the_ring_come_out_in_order(tmp_path: Path) -> None:
    b = Bench(tmp_path)
    p = b.open(1, slot=0)
    for k in range(6):
        b.put(1, k, wall=100.0)
    b.srv.catch_up(b.srv.committed())
    for k in range(6, 12):  # rows 8.. wrap to the start of the slot
        b.put(1, k, wall=100.0)
    b.srv.catch_up(b.srv.committed())
    b.close(1)
    assert _ks(p) == list(range(12))


def test_a_chunk_closes_exactly_when_the_loops_clock_reaches_the_flush_period(tmp_path: Path) -> None:
    """Flush period 1 s from the open (wall 100.0): the row at wall 101.0 (exactly 1 s) closes
    the chunk, the rows after it are in the next one (t = 0.04 k: the rows' log times)."""
    b = Bench(tmp_path)
    p = b.open(1, slot=0, flush_period=1.0, wall0=100.0)
    walls = [100.0, 100.25, 100.5, 100.75, 101.0, 101.25, 101.5]
    for k, w in enumerate(walls):
        b.put(1, k, wall=w)
    b.srv.catch_up(b.srv.committed())
    assert _chunks_on_disk(p) == [(0, 160 * MS)]  # rows 0-4
    # Rows 5, 6 wait: the next flush is at wall 102.0 (1 s after the row that flushed).
    b.put(1, 7, wall=101.75)
    b.srv.catch_up(b.srv.committed())
    assert len(_chunks_on_disk(p)) == 1
    b.put(1, 8, wall=102.0)
    b.srv.catch_up(b.srv.committed())
    assert _chunks_on_disk(p) == [(0, 160 * MS), (200 * MS, 320 * MS)]
    b.close(1)
    assert [(c.message_start_time, c.message_end_time) for c in chunks(p)] == [(0, 160 * MS), (200 * MS, 320 * MS)]
    assert _ks(p) == list(range(9))


def test_two_flush_periods_in_one_catch_up_and_a_chunk_ending_on_a_flush(tmp_path: Path) -> None:
    b = Bench(tmp_path, Clock(7.0))
    p = b.open(1, slot=0, flush_period=0.5, wall0=10.0)
    for k, w in enumerate([10.0, 10.5, 10.75, 11.0]):  # flushes after rows 1 and 3
        b.put(1, k, wall=w)
    b.srv.catch_up(b.srv.committed())
    assert _chunks_on_disk(p) == [(0, 40 * MS), (80 * MS, 120 * MS)]
    assert b.srv.flush_due(7.25) == POLL_ACTIVE_S  # nothing unflushed: only the rings' poll (rows came)
    assert b.srv.logs[1].flush_due(7.25) == 0.5
    b.close(1)
    assert _ks(p) == [0, 1, 2, 3]


def test_unflushed_rows_are_flushed_on_the_writers_clock(tmp_path: Path) -> None:
    """Rows that did not reach the loop's flush period are flushed once this process's clock
    passed it since the last flush (an event with no rows after, a loop that stopped)."""
    clock = Clock(50.0)
    b = Bench(tmp_path, clock)
    p = b.open(1, slot=0, flush_period=1.0, wall0=100.0)
    lg = b.srv.logs[1]
    assert lg.flush_due(50.5) == 1.0  # nothing to flush yet: a whole period to wait
    b.put(1, 0, wall=100.25)
    b.srv.catch_up(b.srv.committed())
    assert lg.flush_due(50.25) == 0.75 and _chunks_on_disk(p) == []
    assert b.srv.flush_due(50.25) == POLL_ACTIVE_S  # (the rings are looked at more often, rows came)
    clock.t = 51.0
    assert lg.flush_due(51.0) == 1.0  # due exactly now: flushed
    assert _chunks_on_disk(p) == [(0, 0)]
    # The loop's clock goes on from the last row (100.25): 100.75 is not a period after it.
    b.put(1, 1, wall=100.75)
    b.srv.catch_up(b.srv.committed())
    assert len(_chunks_on_disk(p)) == 1
    assert lg.flush_due(51.5) == 0.5
    b.put(1, 2, wall=101.25)  # a period after the row the clock flushed at
    b.srv.catch_up(b.srv.committed())
    assert _chunks_on_disk(p) == [(0, 0), (40 * MS, 80 * MS)]
    b.close(1)


def test_a_flush_op_and_an_event_set_when_the_next_flush_is_due(tmp_path: Path) -> None:
    clock = Clock(20.0)
    b = Bench(tmp_path, clock)
    p = b.open(1, slot=0, flush_period=1.0, wall0=100.0)
    lg = b.srv.logs[1]
    b.put(1, 0, wall=100.5)
    clock.t = 20.5
    b.srv.handle(_batch(1, 1, ("f",)))  # the loop's process said: flush (at the loop's 100.5)
    assert _chunks_on_disk(p) == [(0, 0)]
    assert lg.flush_due(20.75) == 1.0  # nothing unflushed
    b.srv.handle(_batch(1, 1, ("m", T_EVENT, 10 * MS, b'{"t":0.01,"kind":"x","data":{}}')))
    assert lg.flush_due(20.75) == 0.75  # the event waits, a period after the flush op's time
    b.put(1, 1, wall=101.25)  # < 1 s after the flush op's loop time (100.5): no flush
    b.srv.catch_up(b.srv.committed())
    assert len(_chunks_on_disk(p)) == 1
    b.put(1, 2, wall=101.5)  # 1 s after it
    b.srv.catch_up(b.srv.committed())
    assert len(_chunks_on_disk(p)) == 2
    b.close(1)
    assert _ks(p) == [0, 1, 2]


def test_a_flush_before_the_first_row_counts_the_period_from_the_open(tmp_path: Path) -> None:
    """A safety stop before any iteration (event, flush): the loop's clock of the open (wall0)
    is where the next period starts."""
    b = Bench(tmp_path, Clock(3.0))
    p = b.open(1, slot=0, flush_period=1.0, wall0=100.0)
    b.srv.handle(_batch(1, 0, ("m", T_EVENT, 0, b'{"t":0.0,"kind":"safety_stop","data":{}}'), ("f",)))
    assert len(_chunks_on_disk(p)) == 1
    b.put(1, 0, wall=100.5)
    b.put(1, 1, wall=101.0)  # 1 s after the open: flushed
    b.put(1, 2, wall=101.25)
    b.srv.catch_up(b.srv.committed())
    assert _chunks_on_disk(p)[1:] == [(0, 40 * MS)]
    b.close(1)
    assert _ks(p) == [0, 1, 2]


def test_a_log_without_a_ring_takes_its_rows_from_the_messages(tmp_path: Path) -> None:
    """No slot (ring_spec None): rows come in the batches, flushed a second after the open on
    this process's clock."""
    clock = Clock(30.0)
    b = Bench(tmp_path, clock)
    p = b.open(2, slot=None)
    assert b.srv.committed() == []
    b.srv.handle(_batch(2, 0, rows=[_rec(0), _rec(1)]))
    lg = b.srv.logs[2]
    assert lg.flush_due(30.25) == 0.75 and _chunks_on_disk(p) == []
    assert lg.flush_due(31.0) == 1.0 and _chunks_on_disk(p) == [(0, 40 * MS)]
    b.srv.handle(_batch(2, 0, rows=[_rec(2)]))
    assert b.close(2) == [("a", 2, None)]
    assert _ks(p) == [0, 1, 2]


def test_rows_with_non_finite_numbers_are_written_with_them_left_out(tmp_path: Path) -> None:
    b = Bench(tmp_path)
    p = b.open(2, slot=None)
    r = _rec(0)
    r.obs.q = np.array([np.nan, 1.0])
    b.srv.handle(_batch(2, 0, rows=[r, _rec(1)]))
    b.close(2)
    obs = messages(p, T_OBS)
    assert "q" not in obs[0] and obs[0]["unset"] == ["q"] and obs[0]["s"] == [0.1] * 8
    assert obs[1]["q"] == [1.125, 3.0] and "unset" not in obs[1]


def test_rows_a_message_encoded_first_count_as_rows_coming(tmp_path: Path) -> None:
    """A batch (a mode_switch event) that came between two looks encodes the ring's rows before
    it: the next look finds none, yet rows are coming, so it is POLL_ACTIVE_S away, not POLL_S
    (the final safety stop would otherwise find POLL_S of rows to encode). A batch with no row
    before it (a sync right after a look) says nothing of the kind."""
    b = Bench(tmp_path)
    p = b.open(1, slot=0)
    b.srv.catch_up(b.srv.committed())
    assert b.srv.flush_due(50.0) == POLL_ACTIVE_S  # just opened: the run's rows come next
    b.srv.catch_up(b.srv.committed())
    assert b.srv.flush_due(50.0) == POLL_S  # nothing came
    counts = b.srv.committed()  # the serving loop reads the counts, then the messages
    b.put(1, 0, wall=100.0)
    b.put(1, 1, wall=100.0)
    b.srv.handle(_batch(1, 2, ("m", T_EVENT, 0, orjson.dumps({"t": 0.0, "kind": "mode_switch", "data": {}}))))
    b.srv.catch_up(counts)  # rows 0 and 1 are done: this look finds nothing new
    assert b.rings[1].counters[1] == 2
    assert b.srv.flush_due(50.0) == POLL_ACTIVE_S
    b.srv.catch_up(b.srv.committed())  # the next look: nothing came, no message either
    assert b.srv.flush_due(50.0) == POLL_S
    b.srv.handle(_batch(1, 2, ("s",)))  # nothing before it to encode
    b.srv.catch_up(b.srv.committed())
    assert b.srv.flush_due(50.0) == POLL_S
    b.close(1)
    assert _ks(p) == [0, 1] and [e["kind"] for e in messages(p, T_EVENT)] == ["mode_switch"]


def _all_messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def test_events_in_the_ring_are_written_where_their_messages_were(tmp_path: Path) -> None:
    """The same run twice: its events as messages (each after the ring's rows before it) and as
    ring rows (RowRing.put_event), one of them longer than a row, another across the ring's
    wrap: the logs hold the same messages (topic, log time, bytes: the events' /rosout lines too)
    in the same order; the rows the writer took are free again."""
    b = Bench(tmp_path, slots=2)
    p_msg, p_ring = b.open(1, slot=0), b.open(2, slot=1)
    per = 8 * (LAYOUT.width - 12)
    evs = [orjson.dumps({"t": 0.04 * k, "kind": "mode_switch", "data": {"k": k, "pad": "x" * (per if k == 5 else 0)}})
           for k in range(8)]
    k = 0
    for _look in range(4):  # four looks of the writer, 2 rows and 2 events between each
        for _ in range(2):
            for rid in (1, 2):
                b.put(rid, k, wall=100.0)
            b.srv.handle(_batch(1, b.rings[1].count, ("m", T_EVENT, 40 * MS * k, evs[k])))
            assert b.rings[2].put_event(40 * MS * k, evs[k], wall=100.0) is True
            k += 1
        b.srv.catch_up(b.srv.committed())
        assert b.rings[2].counters[1] == b.rings[2].count  # all taken (the ring of 8 rows wrapped)
    b.close(1)
    b.close(2)
    assert b.rings[2].count > CAP
    got_msg, got_ring = _all_messages(p_msg), _all_messages(p_ring)
    assert got_ring == got_msg
    assert [m["data"]["k"] for m in messages(p_ring, T_EVENT)] == list(range(8))
    assert _ks(p_ring) == list(range(8))


def test_flush_due_waits_the_poll_period_at_most_and_forever_with_no_log(tmp_path: Path) -> None:
    b = Bench(tmp_path)
    assert b.srv.flush_due(0.0) is None  # nothing open: wait for a message
    b.open(1, slot=None)
    b.srv.handle(_batch(1, 0, rows=[_rec(0)]))
    assert b.srv.flush_due(50.5) == POLL_S
    assert b.srv.flush_due(50.99) == pytest.approx(0.01)  # the flush is nearer than the poll
    b.close(1)
    assert b.srv.flush_due(51.0) is None


def test_rows_coming_make_the_next_look_sooner(tmp_path: Path) -> None:
    """A look at the rings that found rows is followed by one after POLL_ACTIVE_S (rows are
    coming: a smaller backlog for the final safety stop to wait for); one that found none, or
    found only rows already written, by POLL_S again; a flush nearer than either comes first."""
    assert 0.0 < POLL_ACTIVE_S < POLL_S
    clock = Clock(50.0)
    b = Bench(tmp_path, clock)
    b.open(1, slot=0, flush_period=1.0, wall0=100.0)
    b.open(2, slot=1, flush_period=1.0, wall0=100.0)
    b.srv.catch_up(b.srv.committed())
    assert b.srv.flush_due(50.0) == POLL_ACTIVE_S  # logs just opened: their runs' rows come next
    b.srv.catch_up(b.srv.committed())
    assert b.srv.flush_due(50.0) == POLL_S  # nothing came
    b.put(2, 0, wall=100.0)  # rows in the second ring only
    b.srv.catch_up(b.srv.committed())
    assert b.srv.flush_due(50.0) == POLL_ACTIVE_S
    b.srv.catch_up(b.srv.committed())  # the same count again: nothing new
    assert b.srv.flush_due(50.0) == POLL_S
    b.put(1, 0, wall=100.0)
    b.srv.catch_up(b.srv.committed())
    assert b.srv.flush_due(50.0) == POLL_ACTIVE_S
    assert b.srv.flush_due(50.9995) == pytest.approx(0.0005)  # the writer's-clock flush is nearer
    b.close(1)
    b.close(2)
    assert _ks(tmp_path / "log1.mcap") == [0] and _ks(tmp_path / "log2.mcap") == [0]


# == errors ====================================================================================
def test_a_log_that_cannot_be_opened_is_reported_at_once_and_once(tmp_path: Path) -> None:
    b = Bench(tmp_path)
    b.srv.handle(("o", 5, str(tmp_path / "no" / "dir.mcap"), "spjasm", {}, {}, None))
    assert _answers(b.rx) == [("e", 5, "No such file or directory (ENOENT)")]
    b.srv.handle(_batch(5, 0, rows=[_rec(0)]))  # the loop may still send before it reads that
    assert _answers(b.rx) == []
    assert b.close(5) == [("a", 5, "No such file or directory (ENOENT)")]
    # Another log is not affected.
    p = b.open(6, slot=0)
    b.put(6, 0, wall=100.0)
    assert b.close(6) == [("a", 6, None)] and _ks(p) == [0]


def test_a_full_disk_is_named_at_once() -> None:
    b = Bench(Path("/dev"))
    b.srv.handle(("o", 1, "/dev/full", "spjasm", {}, {}, None))
    assert _answers(b.rx) == [("e", 1, "No space left on device (ENOSPC)")]


def test_an_error_fails_the_ring_and_finalizes_what_was_written(tmp_path: Path) -> None:
    """A message the log cannot take (a topic no schema knows) fails that log: "e" at once,
    the loop's side of its ring marked failed, the file finalized with the rows before it,
    the close answered with the error."""
    b = Bench(tmp_path)
    p = b.open(1, slot=1)
    for k in range(3):
        b.put(1, k, wall=100.0)
    b.srv.handle(_batch(1, 3, ("m", "/no/such/topic", 0, b"{}")))
    assert _answers(b.rx) == [("e", 1, "KeyError: '/no/such/topic'")]
    assert b.rings[1].failed() and 1 not in b.srv.logs
    assert _finalized(p) and _ks(p) == [0, 1, 2]
    b.srv.handle(_batch(1, 3, ("m", "/no/such/topic", 0, b"{}")))  # again: said once
    assert _answers(b.rx) == []
    assert b.close(1) == [("a", 1, "KeyError: '/no/such/topic'")]
    assert b.close(1) == [("a", 1, None)]  # (the error went with the first answer)


def test_a_ring_row_the_writer_cannot_read_fails_only_its_log(tmp_path: Path) -> None:
    """A ring row naming a reason the writer was never told (the catch-up of the rings)."""
    b = Bench(tmp_path)
    p1, p2 = b.open(1, slot=0), b.open(2, slot=1)
    b.rings[1].reasons["never told"] = 1
    b.put(1, 0, wall=100.0, reason="never told")
    b.put(2, 0, wall=100.0)
    b.srv.catch_up(b.srv.committed())
    assert _answers(b.rx) == [("e", 1, "IndexError: list index out of range")]
    assert b.rings[1].failed() and not b.rings[2].failed()
    assert _finalized(p1) and _ks(p1) == []
    assert b.close(2) == [("a", 2, None)] and _ks(p2) == [0]


@pytest.fixture
def file_size_limit() -> Iterator[Any]:
    """set(n): writes past n bytes fail with EFBIG (a full disk, for this process only)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:
        yield lambda n: resource.setrlimit(resource.RLIMIT_FSIZE, (n, hard))
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old)


def test_a_write_error_at_a_flush_is_reported_once(tmp_path: Path, file_size_limit: Any) -> None:
    clock = Clock(0.0)
    b = Bench(tmp_path, clock)
    p = b.open(1, slot=0)
    b.put(1, 0, wall=100.0)
    b.srv.catch_up(b.srv.committed())  # encoded, in the open chunk (in memory)
    file_size_limit(p.stat().st_size)
    try:
        b.srv.flush_due(1.0)  # due: the flush fails
    finally:
        file_size_limit(resource.RLIM_INFINITY)
    assert _answers(b.rx) == [("e", 1, "File too large (EFBIG)")]
    assert b.rings[1].failed() and b.srv.logs == {}
    assert b.srv.flush_due(2.0) is None
    assert b.close(1) == [("a", 1, "File too large (EFBIG)")]


def test_a_write_error_while_catching_up_is_reported_once(tmp_path: Path, file_size_limit: Any) -> None:
    b = Bench(tmp_path)
    p = b.open(1, slot=0, flush_period=0.5)
    file_size_limit(p.stat().st_size)
    try:
        b.put(1, 0, wall=100.5)  # reaches the flush period: the chunk is written
        b.srv.catch_up(b.srv.committed())
    finally:
        file_size_limit(resource.RLIM_INFINITY)
    assert _answers(b.rx) == [("e", 1, "File too large (EFBIG)")]
    assert b.rings[1].failed() and b.srv.logs == {}


def test_error_text_names_the_errno_or_the_exception() -> None:
    assert error_text(OSError(28, "No space left on device")) == "No space left on device (ENOSPC)"
    assert error_text(OSError(9999, "odd")) == "odd (9999)"
    assert error_text(OSError("no errno")) == "OSError: no errno"
    assert error_text(ValueError("bad")) == "ValueError: bad"
    assert error_text(PermissionError(13, "Permission denied", "/x")) == "Permission denied (EACCES)"


# == the whole loop, in a thread ===============================================================
class Served:
    """serve() in a thread over real pipes; the loop's ends kept here."""

    def __init__(self, tmp: Path, clock: Clock | None = None) -> None:
        self.tmp = tmp
        self.arena = mmap.mmap(-1, 4 * SLOT_BYTES)
        self.ops_rx, self.ops_tx = _pipe()
        self.ack_rx, ack_tx = _pipe()
        self.error: BaseException | None = None

        def run() -> None:
            try:
                serve(self.ops_rx, ack_tx, self.arena, SLOT_BYTES, *(() if clock is None else (clock,)))
            except BaseException as exc:
                self.error = exc

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def send(self, msg: tuple[Any, ...]) -> None:
        self.ops_tx.send_bytes(pickle.dumps(msg))

    def open(self, rid: int, slot: int, name: str) -> tuple[Path, RowRing]:
        ring = RowRing(LAYOUT, self.arena, slot * SLOT_BYTES, SLOT_BYTES)
        ring.reset()
        path = self.tmp / name
        self.send(("o", rid, str(path), "spjasm", {}, {}, (slot, *LAYOUT.as_tuple(), 1000.0, 0.0)))
        return path, ring

    def answer(self, timeout: float = 30.0) -> tuple[Any, ...]:
        assert self.ack_rx.poll(timeout), "the writer did not answer"
        return pickle.loads(self.ack_rx.recv_bytes())

    def eof(self) -> None:
        """The loop's process is gone: its end of the pipe closes."""
        self.ops_tx.close()
        self.thread.join(30.0)
        assert not self.thread.is_alive() and self.error is None


def _until(cond: Any, what: str, limit: float = 30.0) -> None:
    """Wait for the writer (another thread) to do something; ``limit`` only bounds a failure."""
    end = time.monotonic() + limit
    while not cond():
        assert time.monotonic() < end, what
        time.sleep(0.002)


def test_the_loop_reads_the_rings_on_its_own(tmp_path: Path) -> None:
    """Rows committed with no message after them are encoded and freed by the writer's poll."""
    s = Served(tmp_path)
    p, ring = s.open(1, 0, "own.mcap")
    for k in range(3):
        ring.put(_rec(k), wall=float(k))
    _until(lambda: ring.counters[1] == 3, "the writer never read the ring")
    s.send(_batch(1, 3, ("c",)))
    assert s.answer() == ("a", 1, None)
    s.eof()
    assert _ks(p) == [0, 1, 2]


def test_eof_writes_every_committed_row_and_finalizes_every_log(tmp_path: Path) -> None:
    """The loop's process died (kill -9): the pipe's EOF. Every row it committed, also those
    no message announced, is written, and every open log finalized; ringless ones too."""
    s = Served(tmp_path, Clock(0.0))
    p1, r1 = s.open(1, 0, "a.mcap")
    p2, r2 = s.open(2, 3, "b.mcap")
    p3 = tmp_path / "c.mcap"
    s.send(("o", 3, str(p3), "spjasm", {}, {}, None))
    s.send(_batch(3, 0, rows=[_rec(7)]))
    s.send(_batch(1, 0, ("s",)))
    assert s.answer() == ("a", 1, None)  # everything before is handled
    for k in range(4):
        r1.put(_rec(k), wall=0.0)
        r2.put(_rec(20 + k), wall=0.0)
    s.eof()
    assert _finalized(p1) and _finalized(p2) and _finalized(p3)
    assert _ks(p1) == [0, 1, 2, 3] and _ks(p2) == [20, 21, 22, 23] and _ks(p3) == [7]


def test_serve_answers_each_log_in_the_order_asked(tmp_path: Path) -> None:
    s = Served(tmp_path)
    p1, r1 = s.open(1, 1, "x.mcap")
    p2, _ = s.open(2, 2, "y.mcap")
    r1.put(_rec(0), wall=0.0)
    s.send(_batch(1, 1, ("s",)))
    s.send(_batch(2, 0, ("c",)))
    s.send(_batch(1, 1, ("c",)))
    assert [s.answer(), s.answer(), s.answer()] == [("a", 1, None), ("a", 2, None), ("a", 1, None)]
    s.eof()
    assert _ks(p1) == [0] and _ks(p2) == []


def test_the_child_set_up_then_serve(tmp_path: Path) -> None:
    """_serve, as the forked child runs it (here in the test's main thread, then undone):
    batch scheduling, SIGINT/SIGTERM ignored (Ctrl-C reaches the whole process group; the loop
    closes the log), the inherited objects frozen for the collector; then the loop to EOF."""
    arena = mmap.mmap(-1, SLOT_BYTES)
    ops_rx, ops_tx = _pipe()
    _, ack_tx = _pipe()
    p = tmp_path / "s.mcap"
    ring = RowRing(LAYOUT, arena, 0, SLOT_BYTES)
    ring.reset()
    ops_tx.send_bytes(pickle.dumps(("o", 1, str(p), "spjasm", {}, {}, (0, *LAYOUT.as_tuple(), 1.0, 0.0))))
    ring.put(_rec(0), wall=0.0)
    ops_tx.close()
    old = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM), os.sched_getscheduler(0))
    try:
        _serve(ops_rx, ack_tx, arena, SLOT_BYTES)
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
        assert gc.get_freeze_count() > 0
        if hasattr(os, "SCHED_BATCH"):
            assert os.sched_getscheduler(0) == os.SCHED_BATCH
    finally:
        gc.unfreeze()
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGTERM, old[1])
        os.sched_setscheduler(0, old[2], os.sched_param(0))
    assert _ks(p) == [0]


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="Linux scheduling policy")
def test_batch_scheduling_applies_to_the_calling_thread() -> None:
    got: list[int] = []

    def run() -> None:
        _batch_scheduling()
        got.append(os.sched_getscheduler(0))

    t = threading.Thread(target=run)
    t.start()
    t.join()
    assert got == [os.SCHED_BATCH]
    assert os.sched_getscheduler(0) != os.SCHED_BATCH  # (the test's own thread is untouched)


# == the loop's side: a real forked writer ======================================================
@pytest.fixture
def writer() -> Iterator[_WriterProcess]:
    p = _WriterProcess()
    try:
        yield p
    finally:
        p.kill()


def test_the_slots_are_given_out_once_each_and_come_back(writer: _WriterProcess) -> None:
    got = [writer.ring(LAYOUT) for _ in range(_WriterProcess.SLOTS)]
    assert [g[0] for g in got] == list(range(_WriterProcess.SLOTS))  # type: ignore[index]
    assert writer.ring(LAYOUT) is None  # all in use: the recorder writes inline
    ring = got[3][1]  # type: ignore[index]
    assert ring.count == 0 and ring.capacity == (_WriterProcess.SLOT_BYTES - HEADER_BYTES) // (8 * LAYOUT.width)
    ring.put(_rec(0))
    writer.give_back(3)
    again = writer.ring(LAYOUT)
    assert again is not None and again[0] == 3 and again[1].count == 0 and again[1].committed() == 0


def test_the_pipe_to_the_writer_holds_a_whole_batch(writer: _WriterProcess) -> None:
    import fcntl

    assert fcntl.fcntl(writer.tx.fileno(), fcntl.F_GETPIPE_SZ) == 1 << 20


def test_a_real_writer_writes_reports_and_answers(writer: _WriterProcess, tmp_path: Path) -> None:
    slot, ring = writer.ring(LAYOUT)  # type: ignore[misc]
    p = tmp_path / "real.mcap"
    writer.send(("o", 0, str(p), "spjasm", {}, {}, (slot, *LAYOUT.as_tuple(), 1.0, 0.0)))
    writer.send(("o", 1, str(tmp_path / "no" / "x.mcap"), "spjasm", {}, {}, None))
    for k in range(3):
        ring.put(_rec(k), wall=0.0)
    writer.send(_batch(0, 3, ("c",)))
    assert writer.wait_ack(0, 30.0) is None
    assert writer.errors == {1: "No such file or directory (ENOENT)"} and 1 not in writer.acks
    writer.send(_batch(1, 0, ("c",)))
    assert writer.wait_ack(1, 30.0) == "No such file or directory (ENOENT)"
    assert writer.errors == {} and writer.acks == {}
    assert _ks(p) == [0, 1, 2]


def test_wait_ack_takes_an_answer_already_there_and_times_out_on_its_clock(writer: _WriterProcess,
                                                                          tmp_path: Path) -> None:
    p = tmp_path / "w.mcap"
    writer.send(("o", 0, str(p), "spjasm", {}, {}, None))
    writer.send(_batch(0, 0, ("s",)))
    assert writer.rx.poll(30.0)  # the answer is in the pipe, not read yet
    clock = Clock(5.0)
    writer.clock = clock
    assert writer.wait_ack(0, 0.9) is None  # read, though less than a second was left
    writer.send(_batch(0, 0, ("s",)))
    assert writer.rx.poll(30.0)
    calls = iter([5.0, 5.5])  # the deadline, then exactly at it: no more waiting
    writer.clock = lambda: next(calls)
    with pytest.raises(TimeoutError, match=r"^the log writer process did not answer within 0 s$"):
        writer.wait_ack(0, 0.5)
    writer.clock = time.monotonic
    with pytest.raises(TimeoutError, match=r"within 0 s"):
        writer.wait_ack(99, 0.05)  # no such log: nothing comes


def test_poll_keeps_the_first_error_of_a_log(writer: _WriterProcess, tmp_path: Path) -> None:
    writer.send(("o", 0, str(tmp_path / "none" / "a.mcap"), "spjasm", {}, {}, None))
    writer.send(_batch(0, 0, ("s",)))
    writer.poll(30.0)
    _until(lambda: (writer.poll(0.01), 0 in writer.acks)[1], "no answer to the sync")
    assert writer.errors[0] == "No such file or directory (ENOENT)" and writer.acks[0] == writer.errors[0]


def test_alive_until_killed_and_not_in_a_forked_child(writer: _WriterProcess) -> None:
    assert writer.alive()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the copy in a child is not that child's writer
        os.write(w, b"1" if writer.alive() else b"0")
        os._exit(0)
    os.waitpid(pid, 0)
    assert os.read(r, 1) == b"0"
    os.close(r)
    os.close(w)
    writer.kill()
    with pytest.raises(ChildProcessError):  # reaped by kill: no zombie left
        os.waitpid(writer.pid, os.WNOHANG)
    assert not writer.alive()


def test_the_writer_exits_0_at_eof_and_1_on_a_broken_message() -> None:
    a, b = _WriterProcess(), _WriterProcess()
    a.drop()  # the loop's ends closed: EOF
    _, status = os.waitpid(a.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    b.tx.send_bytes(b"not a pickle")
    _, status = os.waitpid(b.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 1
    b.drop()


def test_a_daemonic_process_gets_no_writer(monkeypatch: pytest.MonkeyPatch) -> None:
    me = multiprocessing.current_process()
    monkeypatch.setattr(me, "_config", {**me._config, "daemon": True})
    assert me.daemon and _writer_process() is None


def test_a_dead_writer_is_replaced(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(proc_mod, "_PROC", None)
    first = _writer_process()
    assert first is not None and _writer_process() is first  # reused while it lives
    first.kill()
    second = _writer_process()
    try:
        assert second is not None and second is not first and second.alive() and second.pid != first.pid
    finally:
        second.kill()  # type: ignore[union-attr]


def _log_done(p: Path) -> bool:
    try:
        return _finalized(p)
    except Exception:  # not there yet, or unfinished
        return False


def test_the_at_fork_hook_lets_go_of_the_parents_writer(monkeypatch: pytest.MonkeyPatch) -> None:
    """In a forked child the parent's writer is let go of (its pipe ends closed: a writer
    whose loop's process died sees EOF though a child of it lives on)."""
    w = _WriterProcess()
    monkeypatch.setattr(proc_mod, "_PROC", w)
    _after_fork_in_child()  # (here, as if this were the child: this process's ends close)
    assert proc_mod._PROC is None
    _until(lambda: os.waitpid(w.pid, os.WNOHANG) != (0, 0), "the writer did not see EOF")
    _after_fork_in_child()  # nothing to let go of


def test_a_forked_child_lets_go_of_its_parents_writer(tmp_path: Path) -> None:
    """A process records, forks a child that lives on, and dies with the log open: its writer
    sees EOF (the child closed its copies of the pipe at the fork) and finalizes the log; the
    child gets a writer of its own when it records."""
    p = tmp_path / "orphan.mcap"
    r, w = os.pipe()
    cfg = load_config(None, ["record.writer=process"])
    info = DriverInfo(name="hand", n_joints=2, q_min=-np.ones(2), q_max=np.ones(2), qdot_max=np.ones(2),
                      eMc=I4, roll_joint=1)
    loop_pid = os.fork()
    if loop_pid == 0:  # the loop's process
        code = 1
        try:
            rec = McapRecorder(p, cfg, info)
            for k in range(3):
                rec.iteration(_rec(k))
            parent_writer = proc_mod._PROC.pid  # type: ignore[union-attr]
            kid = os.fork()
            if kid == 0:  # lives on after its parent
                own = _writer_process()
                os.write(w, b"+" if own is not None and own.pid != parent_writer and own.alive() else b"-")
                time.sleep(60)
                os._exit(0)
            os.write(w, b"%10d" % kid)
            code = 0
        finally:
            os._exit(code)  # dies with the log open, like kill -9
    os.close(w)
    got = b""
    while len(got) < 11:
        part = os.read(r, 11)
        assert part, got
        got += part
    os.close(r)
    os.waitpid(loop_pid, 0)
    kid = int(got.replace(b"+", b"").replace(b"-", b""))
    try:
        _until(lambda: _log_done(p), "the log was not finalized while the loop's child lives on")
        assert b"+" in got  # the child's own writer
        assert _ks(p) == [0, 1, 2]
    finally:
        if kid > 0:
            os.kill(kid, signal.SIGKILL)


# == the child's helpers =======================================================================
def _pin_to(cpu: int) -> Any:
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    return before


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="Linux CPU affinity")
def test_current_cpu_is_the_one_this_thread_runs_on() -> None:
    cpus = sorted(os.sched_getaffinity(0))
    before = _pin_to(cpus[-1])  # the highest: not 0, which a neighbouring field also reads
    try:
        assert _current_cpu() == cpus[-1]
        # A thread name with ")" and spaces in it: the stat line's command field ends at the last ")".
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_NAME, PR_GET_NAME = 15, 16
        old = ctypes.create_string_buffer(32)
        libc.prctl(PR_GET_NAME, old, 0, 0, 0)
        libc.prctl(PR_SET_NAME, b"a) b) c d e", 0, 0, 0)
        try:
            assert _current_cpu() == cpus[-1]
        finally:
            libc.prctl(PR_SET_NAME, old, 0, 0, 0)
    finally:
        os.sched_setaffinity(0, before)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_the_writer_is_kept_off_the_loops_cpu(writer: _WriterProcess) -> None:
    """The writer may run on every CPU the loop may but the one the loop runs on; again only
    when the loop has moved (each iteration asks). Where the loop's thread runs is read around
    each call: the checks hold for a thread that did not move meanwhile (a fresh pin makes it
    stay, as a running thread is rarely moved)."""
    allowed = os.sched_getaffinity(0)
    c = max(allowed)
    try:
        os.sched_setaffinity(0, {c})
        os.sched_setaffinity(0, allowed)
        cpu = _current_cpu()
        writer.keep_off_this_cpu()
        got = os.sched_getaffinity(writer.pid)
        assert len(got) == len(allowed) - 1 and got < allowed
        if _current_cpu() == cpu:
            assert got == allowed - {cpu}
        os.sched_setaffinity(writer.pid, allowed)  # undone by someone else; the loop did not move:
        before = _current_cpu()
        writer.keep_off_this_cpu()  # nothing is done again
        if before == cpu == _current_cpu():
            assert os.sched_getaffinity(writer.pid) == allowed
    finally:
        os.sched_setaffinity(0, allowed)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_a_loop_allowed_one_cpu_leaves_the_writer_where_it_is(writer: _WriterProcess) -> None:
    start = os.sched_getaffinity(writer.pid)
    before = _pin_to(max(start))
    try:
        writer.keep_off_this_cpu()
        assert os.sched_getaffinity(writer.pid) == start
    finally:
        os.sched_setaffinity(0, before)


def test_the_ranges_a_child_closes_leave_stdio_and_the_kept_ones() -> None:
    assert _inherited(9, 5, limit=100) == [(3, 5), (6, 9), (10, 100)]  # in any order
    assert _inherited(3, 4, limit=20) == [(3, 3), (4, 4), (5, 20)]  # (empty ranges close nothing)
    assert _inherited(limit=1024) == [(3, 1024)]


def test_the_writer_keeps_only_stdio_and_its_pipes(tmp_path: Path) -> None:
    """A log file open (and locked) in the loop's process at the fork is not open in the writer."""
    f = open(tmp_path / "held.mcap", "wb")
    w = _WriterProcess()
    try:
        w.send(("b", 7, 0, [], [], b"", (("s",),)))  # answered once the child is serving
        assert w.wait_ack(7, 30.0) is None
        fds = os.listdir(f"/proc/{w.pid}/fd")
        targets = {os.readlink(f"/proc/{w.pid}/fd/{fd}") for fd in fds}
        assert len(fds) == 5 and str(tmp_path / "held.mcap") not in targets  # 0-2 and two pipes
        assert sum(t.startswith("pipe:") for t in targets) >= 2
    finally:
        w.kill()
        f.close()
