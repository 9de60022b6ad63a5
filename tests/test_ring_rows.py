"""The ring's rows by hand, in process (no writer process, no loop): a layout's offsets counted
from the module's table; a ring's capacity from its bytes; every kind of row the ring cannot
carry goes the slow way (False), each alone; what comes back from row_record/block_records is
the numbers put in, absent arrays None; wrap-around at exact capacity; and, through an inline
McapRecorder whose ring is smaller than the run, the decoded log (official ``mcap`` reader) has
every iteration in order, the slow-path rows among them."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from spjctl.config import load_config
from spjctl.controller import ControlOutput
from spjctl.driver import DriverInfo, Observation
from spjctl.record import T_CMD, T_CTRL, T_OBS, McapRecorder
from spjctl.record.ring import HEADER_BYTES, RowLayout, RowRing, block_records, finite_rows, row_record
from spjctl.sink import IterationRecord

N, P = 3, 2  # 3 joints, 2 points: 2 / P != 2 * P (a 1-point layout hides a '/' for a '*')
# 12 scalars, q 3, s 4, Z 2, cMo 16, eJe 18, cMo_true 16, qdot 3, applied 3, fMc 16, fMo 16
WIDTH = 12 + 3 + 4 + 2 + 16 + 18 + 16 + 3 + 3 + 16 + 16
CMO = np.arange(16.0).reshape(4, 4) / 16
CMO_T = CMO + 1.0
FMC = CMO + 2.0
FMO = CMO + 3.0


def _ring(rows: int = 4, lay: RowLayout | None = None) -> RowRing:
    lay = lay or RowLayout(N, P)
    return RowRing(lay, bytearray(HEADER_BYTES + 8 * lay.width * rows))


def _rec(k: int, *, valid: bool = True, out: bool = True, tie: bool = False, reason: str = "",
         fmc: bool = True, fmo: np.ndarray | None = FMO) -> IterationRecord:
    o = ControlOutput(qdot=np.array([1.0, 2.0, 3.0]) * k, sigma=1, lam=0.5, delta=0.25, err_norm=2.0,
                      err_inf=1.5, cond=4.0, rank=3, tie_break=tie) if out else None
    return IterationRecord(
        k=k,
        obs=Observation(t=0.5 * k, q=np.array([0.1, 0.2, 0.3]) + k, s=np.array([[1.0, 2.0], [3.0, 4.0]]) * (k + 1),
                        Z=np.array([5.0, 6.0]) + k, cMo=CMO if valid else None, valid=valid, reason=reason,
                        cMo_true=CMO_T, fMc_true=FMC if fmc else None, fMo_true=fmo),
        eJe=np.arange(18.0).reshape(6, 3) + k if out else None,
        out=o,
        applied=np.array([-1.0, -2.0, -3.0]) * k,
    )


# == the layout and the ring's size =============================================================
def test_the_layout_counts_each_array_where_the_table_says() -> None:
    lay = RowLayout(N, P)
    assert lay.width == WIDTH == 109 and lay.as_tuple() == (3, 2)
    starts = [12, 15, 19, 21, 37, 55, 71, 74, 77, 93]
    assert [(s.start, s.stop) for s in lay.slices] == list(zip(starts, [*starts[1:], 109], strict=True))
    assert lay.slices[-1] == slice(93, 109)  # fMo: the last 16
    assert RowLayout(6, 4).width == 12 + 6 + 8 + 4 + 16 + 36 + 16 + 6 + 6 + 16 + 16


def test_a_rings_capacity_is_what_its_bytes_hold_after_the_counters() -> None:
    w = 8 * WIDTH
    assert _ring(5).capacity == 5
    lay = RowLayout(N, P)
    assert RowRing(lay, bytearray(HEADER_BYTES + 5 * w + w - 1)).capacity == 5  # a part row is no row
    assert RowRing(lay, bytearray(HEADER_BYTES + 2 * w)).capacity == 2  # the smallest ring
    for short in (HEADER_BYTES + 2 * w - 1, HEADER_BYTES + w, HEADER_BYTES):
        with pytest.raises(ValueError, match="holds no rows"):
            RowRing(lay, bytearray(short))
    # nbytes given: only that many count, the rest of the buffer is another ring's
    buf = bytearray(2 * (HEADER_BYTES + 3 * w) + 100)
    a = RowRing(lay, buf, 0, HEADER_BYTES + 3 * w)
    b = RowRing(lay, buf, HEADER_BYTES + 3 * w, HEADER_BYTES + 3 * w)
    rest = RowRing(lay, buf, HEADER_BYTES + 3 * w)  # nbytes None: the buffer's bytes after the offset
    assert (a.capacity, b.capacity, rest.capacity) == (3, 3, (HEADER_BYTES + 3 * w + 100 - HEADER_BYTES) // w)
    assert a.put(_rec(1)) is True and b.put(_rec(2)) is True and b.put(_rec(3)) is True
    # The counters are three int64 at the ring's own offset; the rows follow the 64 header bytes.
    assert struct.unpack_from("<3q", buf, 0) == (1, 0, 0)
    assert struct.unpack_from("<3q", buf, HEADER_BYTES + 3 * w) == (2, 0, 0)
    assert struct.unpack_from("<d", buf, HEADER_BYTES)[0] == 1.0  # a's row 0: k
    assert struct.unpack_from("<d", buf, 2 * HEADER_BYTES + 3 * w)[0] == 2.0  # b's row 0
    assert struct.unpack_from("<d", buf, 2 * HEADER_BYTES + 4 * w)[0] == 3.0  # b's row 1
    assert a.committed() == 1 and b.committed() == 2 and a.counters.tolist() == [1, 0, 0]


def test_full_at_exact_capacity_and_free_again_once_the_writer_is_done() -> None:
    ring = _ring(3)
    assert not ring.full()
    for k in range(3):
        assert not ring.full() and ring.put(_rec(k)) is True
    assert ring.full() and ring.committed() == 3
    ring.done(1)  # the writer encoded row 0
    assert not ring.full() and ring.freed == 1
    assert ring.put(_rec(3)) is True  # into row 0 again: the wrap
    assert ring.full() and ring.rows[0, 0] == 3.0 and ring.rows[1, 0] == 1.0
    ring.done(4)
    assert not ring.full()
    ring.fail()
    assert ring.failed() and ring.committed() == 4
    ring.reset()
    assert (ring.count, ring.freed, ring.counters.tolist(), ring.reasons) == (0, 0, [0, 0, 0], {"": 0})


def test_blocks_come_back_in_order_across_the_wrap() -> None:
    ring = _ring(4)

    def ks(start: int, stop: int) -> list[list[int]]:
        return [[int(r[0]) for r in part] for part in ring.block(start, stop)]

    for k in range(4):
        ring.put(_rec(k))
    assert ks(0, 4) == [[0, 1, 2, 3]]  # the whole ring, exactly: one view
    assert ks(1, 4) == [[1, 2, 3]]
    ring.done(4)
    for k in range(4, 7):
        ring.put(_rec(k))
    assert ks(4, 7) == [[4, 5, 6]]  # rows 0..2 again
    assert ks(3, 7) == [[3], [4, 5, 6]]  # across the end: two views, in order
    assert ks(2, 5) == [[6, 3], [4]]  # positions 2, 3 (row 2 now holds k = 6), then 0
    lay = ring.layout
    heads = [h for part in ring.block(3, 7) for h, _ in block_records(lay, part, [""])]
    assert [h[0] for h in heads] == [3, 4, 5, 6] and [h[1] for h in heads] == [1.5, 2.0, 2.5, 3.0]


# == what comes back is what went in ============================================================
def test_a_full_row_reads_back_as_its_numbers() -> None:
    ring = _ring()
    assert ring.put(_rec(2, tie=True), wall=7.25) is True
    head, a = row_record(ring.layout, ring.rows[0], [""])
    assert head == (2, 1.0, True, "", (1, "full", 0.5, 0.25, 2.0, 1.5, 4.0, 3, True), None)
    assert head[0].__class__ is int and head[4][0].__class__ is int and head[4][7].__class__ is int
    assert a[0].tolist() == [2.1, 2.2, 2.3] and a[1].tolist() == [3.0, 6.0, 9.0, 12.0]
    assert a[2].tolist() == [7.0, 8.0]
    assert a[3].tolist() == CMO.ravel().tolist() and a[5].tolist() == CMO_T.ravel().tolist()
    assert a[4].tolist() == (np.arange(18.0) + 2).tolist()
    assert a[6].tolist() == [2.0, 4.0, 6.0] and a[7].tolist() == [-2.0, -4.0, -6.0]
    assert a[8].tolist() == FMC.ravel().tolist() and a[9].tolist() == FMO.ravel().tolist()
    assert ring.rows[0, 11] == 7.25  # the wall column (the writer's flush clock)
    assert ring.put(_rec(3)) is True and ring.rows[1, 11] == 0.0  # no wall given: 0
    head, _ = row_record(ring.layout, ring.rows[1], [""])
    assert head[4][-1] is False  # tie_break False stays False


def test_a_held_row_without_any_optional_array() -> None:
    ring = _ring()
    ring.reasons["occluded"] = 1
    rec = _rec(4, valid=False, out=False, reason="occluded", fmc=False, fmo=None)
    rec.obs.cMo_true = None
    assert ring.put(rec) is True
    row = ring.rows[0]
    head, a = row_record(ring.layout, row, ["", "occluded"])
    assert head == (4, 2.0, False, "occluded", None, None)
    assert [x is None for x in a] == [False, False, False, True, True, True, True, False, True, True]
    assert a[0].tolist() == [4.1, 4.2, 4.3] and a[2].tolist() == [9.0, 10.0] and a[7].tolist() == [-4.0, -8.0, -12.0]
    assert not row[4:11].any()  # the law's numbers: zeros, as the table says of what is absent
    assert not row[ring.layout.slices[3].start : ring.layout.slices[6].stop].any()
    assert not row[ring.layout.slices[8].start :].any()


@pytest.mark.parametrize("absent", ["cMo", "eJe", "cMo_true", "fMc", "fMo"])
def test_each_optional_array_absent_alone(absent: str) -> None:
    ring = _ring()
    rec = _rec(1)
    if absent == "eJe":
        rec.eJe = None
    elif absent == "fMo":
        rec.obs.fMo_true = None
    else:
        setattr(rec.obs, absent + "_true" if absent == "fMc" else absent, None)
    assert ring.put(rec) is True
    head, a = row_record(ring.layout, ring.rows[0], [""])
    idx = {"cMo": 3, "eJe": 4, "cMo_true": 5, "fMc": 8, "fMo": 9}
    gone = {idx[absent]} | ({9} if absent == "fMc" else set())  # no camera pose: no target pose either
    assert [i for i, x in enumerate(a) if x is None] == sorted(gone)
    assert head[2] is True and head[4] is not None  # the other flags are kept
    assert a[6].tolist() == [1.0, 2.0, 3.0]


def test_the_target_pose_is_sent_when_it_changes() -> None:
    ring = _ring(6)
    other = FMO.copy()
    assert ring.put(_rec(0, fmc=False)) is True  # no camera pose: the target is not sent ...
    assert ring.put(_rec(1)) is True  # ... so the first row with one carries it
    assert ring.put(_rec(2)) is True  # the same array: not again
    assert ring.put(_rec(3, fmo=other)) is True  # another array (equal numbers): sent
    got = [row_record(ring.layout, ring.rows[i], [""])[1][9] for i in range(4)]
    assert [g is None for g in got] == [True, False, True, False]
    assert got[1].tolist() == FMO.ravel().tolist() and got[3].tolist() == FMO.ravel().tolist()


def test_non_finite_numbers_and_numpy_scalars_are_carried_as_they_are() -> None:
    ring = _ring()
    rec = _rec(1)
    rec.k = 1
    rec.obs.t = np.float64(0.5)
    rec.obs.q = np.array([np.nan, np.inf, -np.inf])
    rec.out.cond = float("inf")  # type: ignore[union-attr]
    rec.out.sigma, rec.out.rank = np.int64(2), np.intp(3)  # type: ignore[union-attr]
    rec.out.tie_break = np.bool_(True)  # type: ignore[union-attr]
    rec.obs.valid = np.bool_(True)  # type: ignore[assignment]
    assert ring.put(rec) is True
    head, a = row_record(ring.layout, ring.rows[0], [""])
    assert head[:4] == (1, 0.5, True, "") and head[4][0] == 2 and head[4][1] == "rfm"
    assert head[4][6] == float("inf") and head[4][7] == 3 and head[4][8] is True
    assert np.isnan(a[0][0]) and a[0][1:].tolist() == [np.inf, -np.inf]
    assert finite_rows(ring.layout, ring.rows[:1]).tolist() == [False]
    assert ring.put(_rec(2)) is True and finite_rows(ring.layout, ring.rows[:2]).tolist() == [False, True]


# == the slow way, each cause alone =============================================================
def _longer(rec: IterationRecord, name: str, m: int) -> None:
    """``name`` m numbers longer and eJe m shorter: the row's total is unchanged, so only the
    array's own size check can tell."""
    if name == "s":
        rec.obs.s = np.full((P + m // 2, 2), 0.5)
    elif name == "applied":
        rec.applied = np.zeros(N + m)
    else:
        setattr(rec.obs, name, np.zeros({"q": N, "Z": P}[name] + m))
    rec.eJe = np.zeros(6 * N - m)


SLOW = {
    "q longer": lambda r: _longer(r, "q", 1),
    "s longer": lambda r: _longer(r, "s", 2),
    "Z longer": lambda r: _longer(r, "Z", 1),
    "applied longer": lambda r: _longer(r, "applied", 1),
    "int valid": lambda r: setattr(r.obs, "valid", 1),
    "numpy k": lambda r: setattr(r, "k", np.int64(r.k)),
    "int t": lambda r: setattr(r.obs, "t", 1),
    "float32 t": lambda r: setattr(r.obs, "t", np.float32(0.5)),
    "int64 q": lambda r: setattr(r.obs, "q", np.array([1, 2, 3])),
    "int64 s": lambda r: setattr(r.obs, "s", np.ones((P, 2), dtype=np.int64)),
    "int64 Z": lambda r: setattr(r.obs, "Z", np.array([5, 6])),
    "int64 applied": lambda r: setattr(r, "applied", np.array([0, 0, 0])),
    "int64 fMc": lambda r: setattr(r.obs, "fMc_true", np.eye(4, dtype=np.int64)),
    "int64 fMo": lambda r: setattr(r.obs, "fMo_true", np.eye(4, dtype=np.int64)),
    "int64 cMo": lambda r: setattr(r.obs, "cMo", np.eye(4, dtype=np.int64)),
    "int64 cMo_true": lambda r: setattr(r.obs, "cMo_true", np.eye(4, dtype=np.int64)),
    "int64 eJe": lambda r: setattr(r, "eJe", np.ones((6, N), dtype=np.int64)),
    "int64 qdot": lambda r: setattr(r.out, "qdot", np.array([1, 2, 3])),
    "3x3 cMo": lambda r: setattr(r.obs, "cMo", np.eye(3)),
    "float sigma": lambda r: setattr(r.out, "sigma", 1.0),
    "float rank": lambda r: setattr(r.out, "rank", 3.0),
    "int tie": lambda r: setattr(r.out, "tie_break", 1),
    "int lam": lambda r: setattr(r.out, "lam", 1),
    "int delta": lambda r: setattr(r.out, "delta", 0),
    "int err_norm": lambda r: setattr(r.out, "err_norm", 2),
    "int err_inf": lambda r: setattr(r.out, "err_inf", 1),
    "int cond": lambda r: setattr(r.out, "cond", 4),
    "new reason, not a str": lambda r: setattr(r.obs, "reason", np.str_("occluded")),
}


@pytest.mark.parametrize("change", list(SLOW))
def test_what_the_ring_cannot_carry_goes_the_slow_way_alone(change: str) -> None:
    ring = _ring()
    assert ring.put(_rec(0)) is True  # the same record unchanged goes in
    rec = _rec(1)
    SLOW[change](rec)
    assert ring.put(rec) is False
    assert ring.count == 1 and ring.counters[0] == 1 and int(ring.rows[1, 0]) == 0  # nothing written


def test_a_new_reason_is_named_first() -> None:
    ring = _ring()
    rec = _rec(0, valid=False, reason="tag_not_found")
    got = ring.put(rec)
    assert got == "tag_not_found" and got.__class__ is str and ring.count == 0
    ring.reasons["tag_not_found"] = 1
    assert ring.put(rec) is True
    assert row_record(ring.layout, ring.rows[0], ["", "tag_not_found"])[0][2:4] == (False, "tag_not_found")


# == through the recorder: the decoded log ======================================================
def _info() -> DriverInfo:
    return DriverInfo(name="hand", n_joints=N, q_min=-np.ones(N) * 9, q_max=np.ones(N) * 9,
                      qdot_max=np.ones(N), eMc=np.eye(4), roll_joint=2)


def _messages(p: Path, topic: str) -> list[dict]:
    with open(p, "rb") as f:
        return [orjson.loads(m.data) for _, ch, m in make_reader(f).iter_messages(topics=[topic])]


def test_an_inline_recorder_with_a_small_ring_logs_every_row_in_order(tmp_path: Path) -> None:
    """10 rows through a ring of 3: full at exactly 3 when k = 3 comes (drained, not written
    over), one row (k = 4: int64 q) the slow way between ring rows, one held with a new reason
    (k = 8)."""
    p = tmp_path / "small.mcap"
    rec = McapRecorder(p, load_config(None, ["record.writer=inline", "record.flush_period_s=1000"]), _info())
    rec._ring = _ring(3)
    recs = [_rec(k) for k in range(10)]
    recs[4].obs.q = np.array([3, 4, 5])
    recs[8] = _rec(8, valid=False, out=False, reason="occluded")
    for r in recs:
        rec.iteration(r)
    rec.close()
    obs = _messages(p, T_OBS)
    assert [o["k"] for o in obs] == list(range(10))
    assert [o["q"] for o in obs] == [[3, 4, 5] if k == 4 else [0.1 + k, 0.2 + k, 0.3 + k] for k in range(10)]
    assert [o["t"] for o in obs] == [0.5 * k for k in range(10)]
    assert [o["s"] for o in obs] == [[1.0 * (k + 1), 2.0 * (k + 1), 3.0 * (k + 1), 4.0 * (k + 1)] for k in range(10)]
    assert [o["reason"] for o in obs] == [""] * 8 + ["occluded", ""]
    assert [o["valid"] for o in obs] == [True] * 8 + [False, True]
    cmd = _messages(p, T_CMD)
    assert [c["qdot_cmd"] for c in cmd] == [[1.0 * k, 2.0 * k, 3.0 * k] if k != 8 else [0.0, 0.0, 0.0]
                                             for k in range(10)]
    assert [c["qdot_applied"] for c in cmd] == [[-1.0 * k, -2.0 * k, -3.0 * k] for k in range(10)]
    ctrl = _messages(p, T_CTRL)
    assert [c["held"] for c in ctrl] == [False] * 8 + [True, False]
    assert ctrl[9]["sigma"] == 1 and ctrl[9]["rank"] == 3 and ctrl[9]["cond"] == 4.0


def test_non_finite_values_of_a_ring_row_are_left_out_of_the_decoded_log(tmp_path: Path) -> None:
    p = tmp_path / "nan.mcap"
    rec = McapRecorder(p, load_config(None, ["record.writer=inline", "record.flush_period_s=1000"]), _info())
    rec._ring = _ring(3)
    a, b = _rec(0), _rec(1)
    a.obs.q = np.array([np.nan, 0.0, 0.0])
    b.out.cond = float("inf")  # type: ignore[union-attr]
    b.applied = np.array([0.0, np.inf, 0.0])
    for r in (a, b, _rec(2)):
        rec.iteration(r)
    rec.close()
    obs, ctrl, cmd = _messages(p, T_OBS), _messages(p, T_CTRL), _messages(p, T_CMD)
    assert "q" not in obs[0] and obs[0]["unset"] == ["q"] and obs[0]["s"] == [1.0, 2.0, 3.0, 4.0]
    assert obs[1]["q"] == [1.1, 1.2, 1.3] and obs[2]["q"] == [2.1, 2.2, 2.3]
    assert "unset" not in obs[1] and "unset" not in obs[2]  # every array there and finite
    assert "cond" not in ctrl[1] and ctrl[1]["unset"] == ["cond"] and ctrl[1]["rank"] == 3
    assert ctrl[0]["cond"] == 4.0 and ctrl[2]["cond"] == 4.0 and "unset" not in ctrl[0]
    assert ctrl[0]["delta_deg"] == math.degrees(0.25) and ctrl[0]["mode"] == "full"
    assert "qdot_applied" not in cmd[1] and cmd[1]["unset"] == ["qdot_applied"]
    assert cmd[2]["qdot_applied"] == [-2.0, -4.0, -6.0] and cmd[1]["qdot_cmd"] == [1.0, 2.0, 3.0]
    assert cmd[0] == {"k": 0, "t": 0.0, "qdot_cmd": [0.0, 0.0, 0.0], "qdot_applied": [0.0, 0.0, 0.0]}


# == events in the ring (RowRing.put_event) ======================================================
def test_an_event_takes_the_rows_its_bytes_need_and_reads_back_whole() -> None:
    """Each row carries 8 * (width - 12) bytes of JSON after its scalars; an event of exactly
    that many takes one row, one byte more two; what comes back is the bytes and time put in."""
    ring = _ring(rows=16)
    per = 8 * (WIDTH - 12)
    assert (ring.event_rows(0), ring.event_rows(1), ring.event_rows(per), ring.event_rows(per + 1)) == (1, 1, 1, 2)
    payloads = [b"", b'{"kind":"x"}', bytes(range(256)) * 3 + b"z" * (per - 768), b"\x00" + b"y" * per]
    ns_list = [0, 7, 2**62 + 1, -(2**63)]  # an int64 of any size, exactly (not a float64's 53 bits)
    for ns, payload in zip(ns_list, payloads, strict=True):
        at = ring.count
        assert ring.put_event(ns, payload, wall=3.5) is True
        assert ring.count == at + ring.event_rows(len(payload)) == ring.committed()
        assert ring.event_at(at) == (ns, payload, ring.event_rows(len(payload)))
    assert ring.event_heads(0, ring.count) == [0, 1, 2, 3]
    assert ring.rows[0, 11] == 3.5  # the loop's wall clock, as an iteration's row has it


def test_events_among_rows_and_across_the_wrap_are_found_in_order() -> None:
    ring = _ring(rows=12)
    per = 8 * (WIDTH - 12)
    for k in range(10):
        assert ring.put(_rec(k)) is True
    ring.done(10)  # the writer took them
    big = b"a" * per + b"b" * per + b"c"  # three rows: 10, 11 and (wrapped) 0
    assert ring.full(3) is False and ring.put_event(123, big) is True
    assert ring.put(_rec(10)) is True  # row 13 (slot 1)
    assert ring.event_heads(10, 14) == [10]
    assert ring.event_at(10) == (123, big, 3)
    assert ring.event_heads(0, 10) == []  # iterations' rows are no events (their flags < 256)
    (head, _), = (row_record(ring.layout, r, [""]) for r in ring.block(13, 14)[0])
    assert head[0] == 10  # the row after the event is the iteration's


def test_an_event_too_long_or_with_a_time_out_of_int64_is_refused() -> None:
    ring = _ring(rows=64)
    per = 8 * (WIDTH - 12)
    assert ring.put_event(0, b"x" * per * 8) is True  # MAX_EVENT_ROWS
    assert ring.put_event(0, b"x" * (per * 8 + 1)) is False
    assert ring.put_event(2**63, b"{}") is False and ring.put_event(-(2**63) - 1, b"{}") is False
    small = _ring(rows=7)
    assert small.put_event(0, b"x" * (per + 1)) is False  # 2 rows > a quarter of 7
    assert small.put_event(0, b"x" * per) is True
    assert ring.count == 8 and small.count == 1  # nothing written by a refusal


def test_full_counts_the_rows_asked_for() -> None:
    ring = _ring(rows=4)
    for k in range(3):
        assert ring.put(_rec(k)) is True
    assert ring.full(1) is False and ring.full(2) is True
    ring.done(1)
    assert ring.full(2) is False and ring.full(3) is True
