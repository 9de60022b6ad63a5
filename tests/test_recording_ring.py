"""The ring of rows (spjctl.record.ring): what the loop copies and the writer reads back is what
the slow path (the record itself) gives, message for message and byte for byte; a full ring
waits for a writer that is behind and fails one that stalls or dies; a forked child's copy of
a recorder writes nothing; more logs open at once than the arena has slots fall back inline."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from spjctl.config import load_config
from spjctl.controller import ControlOutput
from spjctl.driver import DriverInfo, Observation, make_driver
from spjctl.loop import run_loop
from spjctl.record import T_OBS, McapRecorder, read_log
from spjctl.record import process as process_mod
from spjctl.record import writer as writer_mod
from spjctl.record.ring import HEADER_BYTES, RowLayout, RowRing, row_record
from spjctl.sink import IterationRecord, RecordError

I4 = np.eye(4)
FMO = np.array([[1.0, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 2.0], [0, 0, 0, 1]])  # one object: the target


def _info(n: int = 2) -> DriverInfo:
    return DriverInfo(name="hand", n_joints=n, q_min=-np.ones(n), q_max=np.ones(n), qdot_max=np.ones(n) / 2,
                      eMc=I4, roll_joint=1)


def _step(k: int, *, valid: bool = True, reason: str = "", out: bool = True) -> IterationRecord:
    """A record of a 2-joint arm and one point (s*, from the default 4-point target, is not
    used by these rows: the layout is given)."""
    o = ControlOutput(qdot=np.array([0.25, -0.5]) * k, sigma=2, lam=0.5, delta=np.pi / 2, err_norm=1.0 / (k + 1),
                      err_inf=0.75, cond=3.0, rank=2, tie_break=k % 2 == 1) if out else None
    return IterationRecord(
        k=k,
        obs=Observation(t=0.04 * k, q=np.array([0.125, 2.0]) + k, s=np.array([[0.1, 0.2]]), Z=np.array([1.5]),
                        cMo=I4 if valid else None, valid=valid, reason=reason, cMo_true=I4,
                        fMc_true=I4[:, ::-1], fMo_true=FMO),
        eJe=np.arange(12.0).reshape(6, 2) if out else None,
        out=o,
        applied=np.array([0.25, -0.5]) if out else np.zeros(2),
    )


# == the row itself, by hand ===================================================================
def test_a_row_holds_the_numbers_where_the_layout_says() -> None:
    lay = RowLayout(2, 1)
    # 12 scalars, then q 2, s 2, Z 1, cMo 16, eJe 12, cMo_true 16, qdot 2, applied 2, fMc 16, fMo 16
    assert lay.width == 12 + 2 + 2 + 1 + 16 + 12 + 16 + 2 + 2 + 16 + 16 == 97
    assert [(s.start, s.stop) for s in lay.slices][:3] == [(12, 14), (14, 16), (16, 17)]
    assert lay.slices[-1] == slice(81, 97)
    ring = RowRing(lay, bytearray(HEADER_BYTES + 8 * 97 * 4))
    assert ring.capacity == 4
    assert ring.put(_step(3)) is True
    row = ring.rows[0]
    flags = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128  # valid, out, tie (k odd), cMo, eJe, cMo_true, fMc, fMo
    assert row[:11].tolist() == [3, 0.04 * 3, flags, 0, 2, 0.5, np.pi / 2, 0.25, 0.75, 3.0, 2]
    assert row[12:14].tolist() == [3.125, 5.0] and row[16] == 1.5
    assert row[33:45].tolist() == list(range(12))  # eJe, row-major as ravel()
    assert row[61:63].tolist() == [0.75, -1.5]  # qdot = (0.25, -0.5) * 3
    assert row[65:81].tolist() == I4[:, ::-1].ravel().tolist()  # a non-contiguous pose, C order
    assert row[84] == 0.5 and row[92] == 2.0  # fMo's translation
    assert ring.counters[0] == 1 and ring.count == 1
    # The target did not move (the same array): its transform is not in the next row.
    assert ring.put(_step(4)) is True
    row = ring.rows[1]
    assert int(row[2]) & 128 == 0 and not row[81:97].any()
    head, arrays = row_record(lay, row, [""])
    assert head == (4, 0.16, True, "", (2, "rfm", 0.5, np.pi / 2, 0.2, 0.75, 3.0, 2, False), None)
    assert arrays[9] is None and arrays[8].tolist() == I4[:, ::-1].ravel().tolist()


def test_a_held_step_and_a_new_reason() -> None:
    lay = RowLayout(2, 1)
    ring = RowRing(lay, bytearray(HEADER_BYTES + 8 * 97 * 4))
    rec = _step(0, valid=False, reason="tag_not_found", out=False)
    assert ring.put(rec) == "tag_not_found" and ring.count == 0  # the caller names it first
    ring.reasons["tag_not_found"] = 1
    assert ring.put(rec) is True
    head, arrays = row_record(lay, ring.rows[0], ["", "tag_not_found"])
    assert head == (0, 0.0, False, "tag_not_found", None, None)
    assert arrays[3] is None and arrays[4] is None and arrays[6] is None  # cMo, eJe, qdot_cmd
    assert arrays[5] is not None and arrays[7].tolist() == [0.0, 0.0]


@pytest.mark.parametrize(
    "change",
    ["int q", "float32 s", "3 points", "float sigma", "int lam", "other output class", "bool-like valid"],
)
def test_what_the_ring_cannot_carry_goes_the_slow_way(change: str) -> None:
    lay = RowLayout(2, 1)
    ring = RowRing(lay, bytearray(HEADER_BYTES + 8 * 97 * 4))
    rec = _step(1)
    if change == "int q":
        rec.obs.q = np.array([1, 2])
    elif change == "float32 s":
        rec.obs.s = rec.obs.s.astype(np.float32)
    elif change == "3 points":
        rec.obs.s, rec.obs.Z = np.zeros((3, 2)), np.ones(3)
    elif change == "float sigma":
        rec.out.sigma = 2.0  # type: ignore[union-attr]
    elif change == "int lam":
        rec.out.lam = 1  # type: ignore[union-attr]
    elif change == "other output class":
        class Other(ControlOutput):
            pass

        rec.out = Other(**vars(rec.out))
    else:
        rec.obs.valid = 1  # type: ignore[assignment]
    assert ring.put(rec) is False and ring.count == 0 and ring.counters[0] == 0


# == the same messages as the slow path ========================================================
def _chunks(p: Path) -> list[tuple[int, int, int, bytes]]:
    with open(p, "rb") as f:
        return [(r.message_start_time, r.message_end_time, r.uncompressed_crc, r.data)
                for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


CASES = {
    "viper850 180": ["scenario.roll_deg=180"],
    "jaco2": ["driver=jaco2-sim", "scenario.roll_deg=120", "loop.threshold=1e-3"],
    "kortex-fake": ["driver=kortex-fake", "loop.max_iterations=60"],
    "lost target": ["scenario.roll_deg=0", "scenario.translation=[0.4, 0.0, 0.0]", "camera.fov=enforce"],
    "rendered, frames": ["camera.kind=rendered", "loop.max_iterations=12", "record.image_every=5"],
}


@pytest.mark.parametrize("case", list(CASES))
def test_the_ring_writes_the_bytes_the_slow_path_writes(tmp_path: Path, case: str,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """Inline writer, one flush at close: the files' chunks are equal byte for byte whether the
    rows go through the ring or all through the slow path (the record itself, as before)."""
    sets = [*CASES[case], "record.writer=inline", "record.flush_period_s=1000"]
    put = RowRing.put
    counts = {"ring": 0, "slow": 0}

    def counting(self: RowRing, rec: IterationRecord, wall: float = 0.0) -> bool | str:
        r = put(self, rec, wall)
        counts["ring" if r is True else "slow"] += 1
        return r

    paths = []
    for how in ("ring", "slow"):
        if how == "slow":
            monkeypatch.setattr(RowRing, "put", lambda self, rec, wall=0.0: False)
        else:
            monkeypatch.setattr(RowRing, "put", counting)
        p = tmp_path / f"{how}.mcap"
        journal = [f"robot.fake.journal={tmp_path / how}.jsonl"] if "kortex-fake" in case else []
        cfg = load_config(None, [*sets, *journal])  # (the journal is in the metadata, not in the chunks)
        d = make_driver(cfg)
        try:
            with McapRecorder(p, cfg, d.info) as rec:
                run_loop(cfg, d, rec)
        finally:
            d.close()
        paths.append(p)
    monkeypatch.setattr(RowRing, "put", put)
    assert counts["ring"] > 5  # the rows did go through the ring
    a, b = _chunks(paths[0]), _chunks(paths[1])
    assert a == b and len(a) >= 1
    assert read_log(paths[0]).complete


def test_hand_records_through_the_ring_and_the_slow_path_same_bytes(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    recs = [_step(0, valid=False, reason="occluded", out=False), _step(1), _step(2, valid=False, reason="occluded"),
            _step(3, valid=False, reason="out_of_fov", out=False), _step(4)]
    recs[4].obs.t = np.float64(recs[4].obs.t)  # numpy scalars encode as the floats they are
    recs[4].out.cond = float("inf")  # type: ignore[union-attr]  # left out of the JSON, listed in unset
    recs[1].obs.s = np.array([[np.nan, 0.2]])  # a non-finite array: left out too
    out = []
    for how in ("ring", "slow"):
        if how == "slow":
            monkeypatch.setattr(RowRing, "put", lambda self, rec, wall=0.0: False)
        p = tmp_path / f"{how}.mcap"
        cfg = load_config(None, ["record.writer=inline", "record.flush_period_s=1000"])
        rec = McapRecorder(p, cfg, _info())
        rec._ring = RowRing(RowLayout(2, 1), bytearray(HEADER_BYTES + 8 * 97 * 3))  # 1 point; wraps
        for r in recs:
            rec.iteration(r)
        rec.event(0.2, "end", {"reason": "hand"})
        rec.close()
        out.append(_chunks(p))
    assert out[0] == out[1]
    obs = read_log(tmp_path / "ring.mcap").topic(T_OBS)
    assert [o["reason"] for o in obs] == ["occluded", "", "occluded", "out_of_fov", ""]
    assert obs[1]["s"] is None and obs[4]["t"] == 0.16


# == a full ring, the writer behind, stalled or dead ===========================================
@pytest.fixture
def small_rings(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """A writer process of its own whose slots hold 16 rows of the 2-joint, 4-point layout."""
    old = process_mod._PROC
    process_mod._PROC = None
    monkeypatch.setattr(process_mod._WriterProcess, "SLOT_BYTES", HEADER_BYTES + 8 * RowLayout(2, 4).width * 16)
    try:
        yield
    finally:
        if process_mod._PROC is not None:
            process_mod._PROC.kill()
        process_mod._PROC = old


def _step4(k: int) -> IterationRecord:
    """A 2-joint record with the default target's 4 points."""
    r = _step(k)
    r.obs.s, r.obs.Z = np.full((4, 2), 0.1), np.full(4, 1.5)
    return r


def _recorder(path: Path, stall_s: float, monkeypatch: pytest.MonkeyPatch) -> McapRecorder:
    monkeypatch.setattr(McapRecorder, "RING_STALL_S", stall_s)
    rec = McapRecorder(path, load_config(None, ["record.writer=process"]), _info())
    assert rec.writer == "process" and rec._ring.capacity == 16
    return rec


def test_a_stalled_writer_fails_the_log_and_loses_no_row(tmp_path: Path, small_rings: None,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    rec = _recorder(tmp_path / "stall.mcap", 0.3, monkeypatch)
    pid = rec._proc.pid  # type: ignore[union-attr]
    os.kill(pid, signal.SIGSTOP)
    try:
        put = 0
        with pytest.raises(RecordError, match=r"wrote nothing for 0\.3 s with its ring of 16 rows full"):
            for k in range(100):
                rec.iteration(_step4(k))
                put += 1
        assert put == 16  # the 17th waited, then failed: nothing was dropped or written over
    finally:
        os.kill(pid, signal.SIGCONT)
    rec.close()  # already said: no second error
    data = read_log(tmp_path / "stall.mcap")
    assert data.complete and [o["k"] for o in data.topic(T_OBS)] == list(range(16))


def test_a_writer_behind_makes_the_loop_wait_not_lose(tmp_path: Path, small_rings: None,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    rec = _recorder(tmp_path / "behind.mcap", 10.0, monkeypatch)
    pid = rec._proc.pid  # type: ignore[union-attr]
    os.kill(pid, signal.SIGSTOP)
    threading.Timer(0.3, os.kill, (pid, signal.SIGCONT)).start()
    t0 = time.monotonic()
    for k in range(60):  # 16 fit; the 17th waits until the writer runs again
        rec.iteration(_step4(k))
    assert time.monotonic() - t0 >= 0.25
    rec.close()
    data = read_log(tmp_path / "behind.mcap")
    assert data.complete and [o["k"] for o in data.topic(T_OBS)] == list(range(60))


def test_a_writer_killed_while_the_loop_waits(tmp_path: Path, small_rings: None,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    rec = _recorder(tmp_path / "dead.mcap", 30.0, monkeypatch)
    pid = rec._proc.pid  # type: ignore[union-attr]
    os.kill(pid, signal.SIGSTOP)
    threading.Timer(0.2, os.kill, (pid, signal.SIGKILL)).start()
    t0 = time.monotonic()
    with pytest.raises(RecordError, match=r"the log writer process died"):
        for k in range(100):
            rec.iteration(_step4(k))
    assert time.monotonic() - t0 < 10  # not the 30 s stall bound: death is seen at once
    rec.close()
    process_mod._PROC = None  # (dead; the fixture's kill is a no-op)


def test_a_forked_childs_copy_writes_nothing(tmp_path: Path) -> None:
    p = tmp_path / "parent.mcap"
    rec = McapRecorder(p, load_config(None, ["record.writer=process"]), _info())
    rec.iteration(_step(0))
    pid = os.fork()
    if pid == 0:  # the child: its copy must refuse, and never touch the parent's ring
        code = 3
        try:
            rec.iteration(_step(99))
        except RecordError as exc:
            code = 0 if "forked child" in str(exc) else 4
        except BaseException:
            code = 5
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    rec.iteration(_step(1))
    rec.close()
    assert [o["k"] for o in read_log(p).topic(T_OBS)] == [0, 1]


def test_more_logs_at_once_than_slots(tmp_path: Path) -> None:
    cfg = load_config(None, ["record.writer=process"])
    n = process_mod._WriterProcess.SLOTS + 1
    recs = [McapRecorder(tmp_path / f"m{i}.mcap", cfg, _info()) for i in range(n)]
    try:
        kinds = [r.writer for r in recs]
        assert kinds.count("inline") >= 1 and kinds[0] == "process"
        for k in range(3):
            for r in recs:
                r.iteration(_step(k))
    finally:
        for r in recs:
            r.close()
    for i in range(n):
        assert [o["k"] for o in read_log(tmp_path / f"m{i}.mcap").topic(T_OBS)] == [0, 1, 2]
    again = McapRecorder(tmp_path / "again.mcap", cfg, _info())  # the slots came back
    assert again.writer == "process"
    again.close()



@pytest.mark.parametrize("realtime", [False, True], ids=["fast", "realtime"])
def test_kill_9_of_the_loop_loses_no_iteration_it_reported(tmp_path: Path, realtime: bool) -> None:
    """The loop's process reports k after its sink call for k returned: the row was in the ring by
    then, and the writer process, seeing the loop die, writes it (before the ring, up to half a
    flush period could be lost)."""
    from test_hostile_logs import kill_and_measure

    r = kill_and_measure(tmp_path, realtime, 1.3)
    assert r["returncode"] == -signal.SIGKILL
    assert r["data"].complete and not r["data"].problems
    assert r["k_loop"] > 0 and r["k_log"] >= r["k_loop"], r
    assert [o["k"] for o in r["data"].topic(T_OBS)] == list(range(r["k_log"] + 1))


def test_chunks_close_where_the_loops_wall_clock_passed_the_flush_period(tmp_path: Path) -> None:
    """The writer process closes the open chunk after the row at which the loop's clock (carried
    in each row, never logged) passed record.flush_period_s since the last flush, as when the
    loop's process told it when: here 1 s, rows 0.3 s apart, so flushes after rows 4 and 8."""
    lay = RowLayout(2, 4)
    ring = RowRing(lay, bytearray(HEADER_BYTES + 8 * lay.width * 16))
    for k in range(10):
        assert ring.put(_step4(k), wall=100.0 + 0.3 * k) is True
    assert ring.rows[3, 11] == 100.0 + 0.9  # the wall column
    p = tmp_path / "chunks.mcap"
    lg = process_mod._OpenLog(writer_mod._LogWriter(p, "spjasm", {}, {}), ring, 1.0, 100.0)
    lg.catch_up(ring.count)
    assert ring.counters[1] == 10 and lg.dirty  # all freed; rows 9 not flushed yet
    lg.w.finish()
    with open(p, "rb") as f:
        times = [(r.message_start_time, r.message_end_time) for r in StreamReader(f, emit_chunks=True).records
                 if isinstance(r, Chunk)]
    ms = 1_000_000
    assert times == [(0, 160 * ms), (200 * ms, 320 * ms), (360 * ms, 360 * ms)]  # t = 0.04 k
    obs = read_log(p).topic(T_OBS)
    assert [o["k"] for o in obs] == list(range(10)) and all("wall" not in o for o in obs)
