"""The recorder's life and its failures, both writers (inline: no writer process, as in a daemonic
worker; process: the forked writer), read back from the files they leave:

- a full disk (a real file object whose write / seek / flush / close raises ENOSPC, as the file
  system does) is reported once, naming the file and ENOSPC, even when the disk has room again at
  the next call; the lock is released and what was flushed before stays readable;
- a log file deleted while recording, a writer process killed: noticed at the next check, at the
  latest when the ring is exactly full;
- a forked child's copy of a recorder writes nothing into its parent's log;
- the live server listens while the log is written, and one that cannot start refuses the log;
- a real-time run's log times are the wall clock's; an event at a non-finite time is logged at the
  last iteration's time (0 before any);
- close() twice, ``with`` blocks with and without an exception in flight.
"""

from __future__ import annotations

import builtins
import errno
import json
import math
import os
import signal
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from mcap.reader import make_reader

from spjctl.config import load_config
from spjctl.controller import ControlOutput
from spjctl.driver import DriverInfo, Observation
from spjctl.record import McapRecorder, read_log
from spjctl.record import recorder as recorder_mod
from spjctl.record.recorder import LiveServerError, LogBusyError, open_log
from spjctl.sink import IterationRecord, RecordError

T_OBS = "/spjctl/observation"
ENOSPC_TEXT = f"{os.strerror(errno.ENOSPC)} (ENOSPC)"


def _info() -> DriverInfo:
    return DriverInfo(name="hand", n_joints=2, q_min=-np.ones(2), q_max=np.ones(2), qdot_max=np.ones(2),
                      eMc=np.eye(4), roll_joint=1)


def _rec(k: int, t: float) -> IterationRecord:
    obs = Observation(t=t, q=np.array([0.125, -0.25]), s=np.full((4, 2), 0.1), Z=np.full(4, 1.5), cMo=np.eye(4),
                      cMo_true=np.eye(4), fMc_true=np.eye(4))
    out = ControlOutput(qdot=np.array([0.25, -0.5]), sigma=1, lam=0.5, delta=0.0, err_norm=0.5, err_inf=0.25,
                        cond=2.0, rank=2, tie_break=False)
    return IterationRecord(k=k, obs=obs, eJe=np.ones((6, 2)), out=out, applied=np.array([0.25, -0.5]))


def _cfg(writer: str, *sets: str) -> Any:
    return load_config(None, [f"record.writer={writer}", *sets])


def _ks(path: Path) -> list[int]:
    return [o["k"] for o in read_log(path).topic(T_OBS)]


@pytest.fixture
def own_writer(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """A writer process of this test's own, forked at its first recorder (after the test's
    patches, which the child then has too), killed at the end."""
    mod = sys.modules[recorder_mod._writer_process.__module__]
    monkeypatch.setattr(mod, "_PROC", None)
    yield
    if mod._PROC is not None:
        mod._PROC.kill()


# -- a full disk ------------------------------------------------------------------------------------
class _Disk:
    """When ``full`` (a file exists: the writer process sees it too), the next call of one of
    ``methods`` of the log's file raises ENOSPC: once (``persistent`` False) or every time."""

    def __init__(self, flag: Path, methods: tuple[str, ...], persistent: bool) -> None:
        self.flag, self.methods, self.persistent, self.fired = flag, methods, persistent, False

    def fill(self) -> None:
        self.flag.touch()

    def check(self, method: str) -> None:
        if method in self.methods and (self.persistent or not self.fired) and self.flag.exists():
            self.fired = True
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


class _FileOnDisk:
    """The real file object, through a disk that can fill."""

    def __init__(self, f: Any, disk: _Disk) -> None:
        self._f, self._disk = f, disk

    def write(self, data: Any) -> int:
        self._disk.check("write")
        return self._f.write(data)

    def seek(self, *args: Any) -> int:
        self._disk.check("seek")
        return self._f.seek(*args)

    def flush(self) -> None:
        self._disk.check("flush")
        self._f.flush()

    def close(self) -> None:
        try:
            self._disk.check("close")
        finally:
            self._f.close()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)


def _on_disk(monkeypatch: pytest.MonkeyPatch, path: Path, disk: _Disk) -> None:
    real = builtins.open

    def opener(file: Any, mode: str = "r", *args: Any, **kw: Any) -> Any:
        f = real(file, mode, *args, **kw)
        if "w" in mode and isinstance(file, str | os.PathLike) and Path(file) == path:
            return _FileOnDisk(f, disk)
        return f

    monkeypatch.setattr(builtins, "open", opener)


@pytest.mark.parametrize("method", ["write", "seek", "flush"])
def test_inline_a_write_error_is_reported_once_naming_the_file_and_enospc(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, method: str) -> None:
    """One call of the file fails (the disk has room again at the next): the log has a hole, so the
    run is told, once, at the next iteration (each one here is half a flush period of run time)."""
    p = tmp_path / "full.mcap"
    disk = _Disk(tmp_path / "full", (method,), persistent=False)
    _on_disk(monkeypatch, p, disk)
    rec = McapRecorder(p, _cfg("inline"), _info())
    for k in range(3):
        rec.iteration(_rec(k, 0.5 * k))
    disk.fill()
    with pytest.raises(RecordError) as e:
        rec.iteration(_rec(3, 1.5))
    assert str(e.value) == f"{p}: cannot write the log: {ENOSPC_TEXT}"
    assert rec.failed == str(e.value)
    rec.iteration(_rec(4, 2.0))  # told once: the loop is stopping the run
    rec.event(2.0, "safety_stop", {"reason": "record_failed"})
    rec.close()  # no second error
    fd, _ = open_log(p, overwrite=True)  # the lock was released
    os.close(fd)


def test_inline_an_error_while_finalizing_is_reported_by_close(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = tmp_path / "close.mcap"
    disk = _Disk(tmp_path / "full", ("close",), persistent=False)
    _on_disk(monkeypatch, p, disk)
    rec = McapRecorder(p, _cfg("inline"), _info())
    for k in range(3):
        rec.iteration(_rec(k, 0.5 * k))
    disk.fill()
    with pytest.raises(RecordError) as e:
        rec.close()
    assert str(e.value) == f"{p}: cannot finalize the log: {ENOSPC_TEXT}"
    rec.close()  # closed: nothing more, no second error


@pytest.mark.parametrize("writer", ["inline", "process"])
def test_a_disk_that_stays_full_fails_the_log_once_and_keeps_what_was_flushed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, own_writer: None, writer: str) -> None:
    """From some point on every write fails (a full disk). The run is told once by an iteration
    (not only at close), the file named; close() says nothing more; the rows flushed before the
    disk filled are read back, in order."""
    p = tmp_path / f"{writer}.mcap"
    disk = _Disk(tmp_path / "full", ("write", "seek", "flush", "close"), persistent=True)
    _on_disk(monkeypatch, p, disk)
    rec = McapRecorder(p, _cfg(writer, "record.flush_period_s=0.05"), _info())
    rec.iteration(_rec(0, 0.0))
    rec.event(0.0, "safety_stop", {"reason": "test"})  # durable at once (both writers): k = 0 on disk
    disk.fill()
    errors = []
    for k in range(1, 400):
        try:
            rec.iteration(_rec(k, 0.025 * k))  # half a flush period of run time each: a check each
        except RecordError as exc:
            errors.append((k, str(exc)))
        if errors and k > errors[0][0] + 5:
            break
        time.sleep(0.005)  # (the writer process's flush is on the loop's wall clock)
    assert [m for _, m in errors] == [f"{p}: cannot write the log: {ENOSPC_TEXT}"]
    rec.close()
    data = read_log(p)
    ks = [o["k"] for o in data.topic(T_OBS)]
    assert ks[:1] == [0] and ks == list(range(len(ks)))
    assert [e["data"]["reason"] for e in data.topic("/spjctl/events")] == ["test"]


# -- a deleted file, a dead writer ------------------------------------------------------------------
def test_inline_a_deleted_log_is_noticed_when_the_ring_is_exactly_full(tmp_path: Path) -> None:
    """No periodic check happens here (one run time, a 100 s flush period): the inline writer
    encodes its ring when it is full, INLINE_ROWS rows, and looks at the file then."""
    p = tmp_path / "deleted.mcap"
    rec = McapRecorder(p, _cfg("inline", "record.flush_period_s=100"), _info())
    rec.iteration(_rec(0, 0.0))
    p.unlink()
    n = McapRecorder.INLINE_ROWS
    for k in range(1, n):
        rec.iteration(_rec(k, 0.0))
    with pytest.raises(RecordError, match=r"deleted\.mcap: the log file was deleted while recording"):
        rec.iteration(_rec(n, 0.0))  # the ring holds n rows: this one finds it full
    rec.close()


@pytest.mark.parametrize("writer", ["inline", "process"])
def test_a_deleted_log_is_noticed_at_the_next_wall_clock_check(tmp_path: Path, own_writer: None,
                                                               writer: str) -> None:
    p = tmp_path / "gone.mcap"
    rec = McapRecorder(p, _cfg(writer, "record.flush_period_s=0.05"), _info())
    rec.iteration(_rec(0, 0.0))
    p.unlink()
    with pytest.raises(RecordError, match=r"gone\.mcap: the log file was deleted while recording"):
        for k in range(1, 200):  # one run time: only the wall clock's checks (every 25 ms) see it
            rec.iteration(_rec(k, 0.0))
            time.sleep(0.01)
    assert k < 199
    rec.close()


def test_a_killed_writer_process_is_noticed_at_the_next_wall_clock_check(tmp_path: Path, own_writer: None) -> None:
    p = tmp_path / "dead.mcap"
    rec = McapRecorder(p, _cfg("process", "record.flush_period_s=0.05"), _info())
    assert rec.writer == "process"
    rec.iteration(_rec(0, 0.0))
    pid = rec._proc.pid  # type: ignore[union-attr]
    os.kill(pid, signal.SIGKILL)
    with pytest.raises(RecordError, match=rf"dead\.mcap: the log writer process died \(pid {pid}"):
        for k in range(1, 200):  # far fewer rows than its ring holds: the check, not a full ring
            rec.iteration(_rec(k, 0.0))
            time.sleep(0.01)
    assert k < 199
    rec.close()


def test_a_writer_process_dead_before_close_fails_the_close(tmp_path: Path, own_writer: None) -> None:
    p = tmp_path / "dead_close.mcap"
    rec = McapRecorder(p, _cfg("process", "record.flush_period_s=100"), _info())
    rec.iteration(_rec(0, 0.0))
    pid = rec._proc.pid  # type: ignore[union-attr]
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    with pytest.raises(RecordError, match=r"dead_close\.mcap: the log writer process failed"):
        rec.close()
    rec.close()  # once


def test_close_twice_says_nothing_more_even_with_the_writer_gone_in_between(tmp_path: Path,
                                                                          own_writer: None) -> None:
    p = tmp_path / "twice.mcap"
    rec = McapRecorder(p, _cfg("process"), _info())
    rec.iteration(_rec(0, 0.0))
    rec.close()
    rec._proc.kill()  # type: ignore[union-attr]
    rec.close()
    with McapRecorder(p, _cfg("inline"), _info()) as again:
        again.iteration(_rec(5, 0.0))
        again.close()
    assert _ks(p) == [5]


# -- the lock ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("writer", ["inline", "process"])
def test_the_log_is_locked_while_recording_and_released_by_close(tmp_path: Path, writer: str) -> None:
    p = tmp_path / "lock.mcap"
    rec = McapRecorder(p, _cfg(writer), _info())
    with pytest.raises(LogBusyError, match="another run is writing this log"):
        open_log(p, overwrite=True)
    rec.iteration(_rec(0, 0.0))
    rec.close()
    assert _ks(p) == [0]
    fd, _ = open_log(p, overwrite=True)
    os.close(fd)


# -- a forked child ---------------------------------------------------------------------------------
@pytest.mark.parametrize("writer", ["inline", "process"])
def test_a_forked_childs_copy_writes_nothing_into_its_parents_log(tmp_path: Path, writer: str) -> None:
    p = tmp_path / "parent.mcap"
    rec = McapRecorder(p, _cfg(writer), _info())
    rec.iteration(_rec(0, 0.0))
    pid = os.fork()
    if pid == 0:  # the child: its copy refuses, once, and its close finalizes nothing
        code = 3
        try:
            try:
                rec.iteration(_rec(99, 0.5))
            except RecordError as exc:
                code = 0 if str(exc) == f"{p}: a forked child cannot write its parent's log" else 4
            rec.iteration(_rec(98, 0.5))
            rec.event(0.5, "end", {"reason": "child"})
            rec.close()
        except BaseException:
            code = 5
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    for k in range(1, 4):
        rec.iteration(_rec(k, 0.5 * k))
    rec.close()
    data = read_log(p)
    assert data.complete and not data.problems
    assert [o["k"] for o in data.topic(T_OBS)] == [0, 1, 2, 3] and data.topic("/spjctl/events") == []
    with open(p, "rb") as f:  # the official reader agrees
        assert sum(1 for _ in make_reader(f).iter_messages(topics=[T_OBS])) == 4


# -- live -------------------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _watch_live(port: int, rec: McapRecorder, ks: range) -> tuple[set[str], list[dict[str, Any]]]:
    """A foxglove.sdk.v1 client: the channels advertised, then, subscribed to the observations,
    the ones the recorder sends while ``ks`` are recorded (the writer logs each as it encodes it)."""
    pytest.importorskip("websockets")
    from websockets.sync.client import connect

    # (Generous bounds, no timing asserted: under mutation testing on a loaded machine a forked
    # child's server took over 5 s to answer its first handshake.)
    with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=60) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        channels: dict[str, int] = {}
        while "/spjctl/events" not in channels:
            msg = json.loads(ws.recv(timeout=60))
            if msg["op"] == "advertise":
                channels |= {c["topic"]: c["id"] for c in msg["channels"]}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels[T_OBS]}]}))
        time.sleep(0.2)  # (the subscription reaches the server's threads)
        for k in ks:
            rec.iteration(_rec(k, 0.5 * k))  # half a flush period each: the rows go out at once
        got: list[dict[str, Any]] = []
        while not got or got[-1]["k"] < ks[-1]:
            m = ws.recv(timeout=60)
            if isinstance(m, bytes):
                op, sub = m[0], int.from_bytes(m[1:5], "little")
                assert (op, sub) == (1, 7)  # message data, on our subscription
                got.append(json.loads(m[13:]))
        return set(channels), got


def _refused(path: Path) -> None:
    fd, _ = open_log(path, overwrite=True)  # not locked any more
    os.close(fd)


def _stopped(port: int) -> bool:
    for _ in range(100):  # the SDK's server stops on its own threads: a moment after stop()
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) != 0:
                return True
        time.sleep(0.05)
    return False


def _live_checks(tmp_path: Path, writer: str) -> None:
    port = _free_port()
    p = tmp_path / "live.mcap"
    rec = McapRecorder(p, _cfg(writer), _info(), live=("127.0.0.1", port))
    try:
        assert rec.writer == writer and rec.viz["live"] == ("127.0.0.1", port)
        rec.iteration(_rec(0, 0.0))
        rec.iteration(_rec(1, 0.5))
        topics, seen = _watch_live(port, rec, range(2, 6))
        assert {T_OBS, "/spjctl/controller", "/spjctl/command", "/tf", "/spjctl/events"} <= topics
    finally:
        rec.close()
    assert _ks(p) == [0, 1, 2, 3, 4, 5]
    file_obs = read_log(p).topic(T_OBS)
    assert [o["k"] for o in seen if o["k"] >= 2] == [2, 3, 4, 5]  # (a latched earlier one may come first)
    assert all(o == next(f for f in file_obs if f["k"] == o["k"]) for o in seen)  # what the file has
    assert _stopped(port)  # with the log
    # A port in use: the recorder refuses at once (the run does not start), naming the address; the
    # log's lock is released, and its writer slot is free again (more refusals than slots, then a
    # log written through the writer process).
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        for i in range(10 if writer == "process" else 1):
            p = tmp_path / f"refused{i}.mcap"
            with pytest.raises(OSError, match=rf"live server at 127\.0\.0\.1:{port} did not start") as e:
                McapRecorder(p, _cfg(writer), _info(), live=("127.0.0.1", port))
            if writer == "process":
                assert isinstance(e.value, LiveServerError) and str(e.value).startswith(f"{p}: ")
            _refused(p)
    after = McapRecorder(tmp_path / "after.mcap", _cfg(writer), _info())
    assert after.writer == writer
    after.iteration(_rec(0, 0.0))
    after.close()
    assert _ks(tmp_path / "after.mcap") == [0]


def test_live_with_the_writer_process(tmp_path: Path) -> None:
    _live_checks(tmp_path, "process")



# -- times ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("writer", ["inline", "process"])
def test_a_real_time_runs_log_times_are_the_wall_clock(tmp_path: Path, writer: str) -> None:
    """wall_clock: log time = the wall-clock ns at run time 0 (taken at the first record) + the
    run's time, for every message, events included; the offset is in the metadata."""
    p = tmp_path / "wall.mcap"
    rec = McapRecorder(p, _cfg(writer), _info(), wall_clock=True)
    before = time.time_ns()
    rec.iteration(_rec(0, 0.5))
    after = time.time_ns()
    rec.iteration(_rec(1, 1.0))
    rec.event(1.25, "mode_switch", {"k": 1, "from": 1, "to": 2})
    rec.close()
    with open(p, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        msgs = [(ch.topic, m.log_time, json.loads(m.data)) for _, ch, m in reader.iter_messages(log_time_order=False)]
    off = int(meta["spjctl.log_time"]["wall_clock_offset_ns"])
    assert before - 500_000_000 <= off <= after - 500_000_000
    for topic, log_time, m in msgs:
        t = m["t"] if "t" in m else None
        if topic == "/tf":
            stamp = m["transforms"][0]["timestamp"]
            assert log_time == stamp["sec"] * 1_000_000_000 + stamp["nsec"]
            t = (log_time - off) / 1e9
        elif topic == "/spjctl/log":
            t = 1.25
        assert t is not None, topic
        assert log_time == off + round(t * 1e9), (topic, m)
    assert sorted({topic for topic, _, _ in msgs}) == sorted(
        {"/spjctl/observation", "/spjctl/controller", "/spjctl/command", "/tf", "/spjctl/events", "/spjctl/log"})
    assert [lt - off for topic, lt, _ in msgs if topic == T_OBS] == [500_000_000, 1_000_000_000]


@pytest.mark.parametrize("writer", ["inline", "process"])
def test_an_event_at_a_non_finite_time_is_logged_at_the_last_iterations_time(tmp_path: Path, writer: str) -> None:
    p = tmp_path / "nan_event.mcap"
    with McapRecorder(p, _cfg(writer), _info()) as rec:
        rec.event(math.nan, "timing", {"p50_ms": 1.0})  # before any iteration: t = 0
        rec.iteration(_rec(0, 1.5))
        rec.event(math.inf, "end", {"reason": "budget"})
    with open(p, "rb") as f:
        ev = [(m.log_time, json.loads(m.data)) for _, _, m in make_reader(f).iter_messages(topics=["/spjctl/events"],
                                                                                           log_time_order=False)]
    assert [(t, m["t"], m["kind"]) for t, m in ev] == [(0, 0.0, "timing"), (1_500_000_000, 1.5, "end")]


# -- with blocks ------------------------------------------------------------------------------------
def test_with_reports_a_failure_found_at_close_unless_an_exception_is_in_flight(tmp_path: Path) -> None:
    p = tmp_path / "with.mcap"
    with pytest.raises(RecordError, match=r"with\.mcap: the log file was deleted while recording"):
        with McapRecorder(p, _cfg("inline", "record.flush_period_s=100"), _info()) as rec:
            rec.iteration(_rec(0, 0.0))
            p.unlink()  # nothing checks the file before close
    q = tmp_path / "with2.mcap"
    with pytest.raises(KeyError, match="in flight"):
        with McapRecorder(q, _cfg("inline", "record.flush_period_s=100"), _info()) as rec2:
            rec2.iteration(_rec(0, 0.0))
            q.unlink()
            raise KeyError("in flight")  # says more than the log's failure, which stays in .failed
    assert rec2.failed == f"{q}: the log file was deleted while recording"


def test_live_inline(tmp_path: Path) -> None:
    """The inline writer (no writer process) runs the live server in the recording process: here a
    forked child of the test, because foxglove-sdk's runtime, once started in a process, is not
    usable in a writer process forked from it later (the runtime's threads are not forked, and the
    writer closes the descriptors it inherits), and later tests fork writers."""
    import traceback

    report = tmp_path / "child.txt"
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            _live_checks(tmp_path, "inline")
            code = 0
        except BaseException:
            report.write_text(traceback.format_exc())
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, report.read_text() if report.exists() else status


def test_nothing_is_recorded_after_close_not_even_into_the_next_logs_ring(tmp_path: Path) -> None:
    """A closed recorder's ring slot goes to the next recorder of the process: a late iteration of
    the closed one must not land in that log (it raises, once; a late event or frame is dropped)."""
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    ra = McapRecorder(a, _cfg("process"), _info())
    ra.iteration(_rec(0, 0.0))
    ra.close()
    rb = McapRecorder(b, _cfg("process"), _info())
    rb.iteration(_rec(10, 0.0))
    with pytest.raises(RecordError, match=r"a\.mcap: the log is closed: nothing more can be recorded in it"):
        ra.iteration(_rec(99, 0.5))
    ra.iteration(_rec(98, 0.5))  # said once
    ra.event(0.5, "end", {"reason": "late"})
    ra.image(0.5, np.zeros((4, 4), dtype=np.uint8))
    ra.close()
    rb.iteration(_rec(11, 0.5))
    rb.close()
    assert _ks(a) == [0] and read_log(a).topic("/spjctl/events") == []
    assert _ks(b) == [10, 11] and read_log(b).topic("/spjctl/events") == []


def test_a_row_too_wide_for_a_writer_slot_is_refused_and_the_slots_stay_usable(tmp_path: Path,
                                                                                own_writer: None) -> None:
    """A target of 100,000 points: one row (~300,000 numbers) does not fit twice in a slot of the
    writer process's arena. The recorder refuses, naming the ring, and the slot list is intact: a
    log of every slot can still be opened and written through the writer process."""
    from dataclasses import replace

    mod = sys.modules[recorder_mod._writer_process.__module__]
    wide = replace(_info(), s_star=np.zeros((100_000, 2)))
    with pytest.raises(ValueError, match="holds no rows of"):
        McapRecorder(tmp_path / "wide.mcap", _cfg("process"), wide)
    _refused(tmp_path / "wide.mcap")
    recs = [McapRecorder(tmp_path / f"s{i}.mcap", _cfg("process"), _info()) for i in range(mod._WriterProcess.SLOTS)]
    try:
        assert [r.writer for r in recs] == ["process"] * mod._WriterProcess.SLOTS
        for r in recs:
            r.iteration(_rec(0, 0.0))
    finally:
        for r in recs:
            r.close()
    assert all(_ks(tmp_path / f"s{i}.mcap") == [0] for i in range(mod._WriterProcess.SLOTS))


# -- in this process (what mutation testing can see: the forked parts above run in children) ---------
class _SpyServer:
    """Stands in for spjctl.record.live.LiveServer (the real one: test_live_inline above, in a
    forked child, and tests/test_live.py) to see, in the test's own process, what the inline
    writer gives it: its address, the channels advertised at once, every message, the stop."""

    made: ClassVar[list[_SpyServer]] = []

    def __init__(self, host: str, port: int, eager: tuple[str, ...] = ()) -> None:
        self.host, self.port, self.eager = host, port, eager
        self.sent: list[tuple[str, int, bytes]] = []
        self.stopped = False
        _SpyServer.made.append(self)

    def log(self, topic: str, ns: int, payload: bytes) -> None:
        self.sent.append((topic, ns, payload))

    def stop(self) -> None:
        self.stopped = True


def test_the_inline_writer_gives_the_live_server_every_message_the_file_gets(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from spjctl.record import live

    monkeypatch.setattr(live, "LiveServer", _SpyServer)
    _SpyServer.made = []
    p = tmp_path / "spy.mcap"
    rec = McapRecorder(p, _cfg("inline"), _info(), live=("127.0.0.2", 9876))
    for k in range(20):  # a block of ring rows (and the first row, which goes row by row)
        r = _rec(k, 0.01 * k)
        if k % 5 == 4:
            r.out, r.eJe, r.applied = None, None, np.zeros(2)  # a held step
        rec.iteration(r)
    rec.event(0.25, "end", {"reason": "converged"})
    rec.close()
    (srv,) = _SpyServer.made
    assert (srv.host, srv.port) == ("127.0.0.2", 9876) and srv.stopped
    assert set(srv.eager) == {T_OBS, "/spjctl/controller", "/spjctl/command", "/spjctl/events", "/tf"}
    with open(p, "rb") as f:
        in_file = [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    assert sorted(srv.sent) == sorted(in_file) and len(in_file) > 60


def test_the_fork_hook_makes_every_open_recorder_a_copy_that_writes_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """What os.register_at_fork runs in a child, run here on a recorder of this test's own: the
    copy refuses (once), and its close finalizes nothing (the file stays as the parent left it)."""
    import weakref

    monkeypatch.setattr(recorder_mod, "_OPEN", weakref.WeakSet())
    p = tmp_path / "copy.mcap"
    rec = McapRecorder(p, _cfg("inline"), _info())
    rec.iteration(_rec(0, 0.0))
    rec.event(0.0, "safety_stop", {"reason": "test"})  # on disk now
    size = p.stat().st_size
    recorder_mod._after_fork_in_child()
    with pytest.raises(RecordError) as e:
        rec.iteration(_rec(1, 0.5))
    assert str(e.value) == f"{p}: a forked child cannot write its parent's log"
    rec.event(0.5, "end", {"reason": "copy"})
    rec.close()  # said once; the parent's file untouched
    assert p.stat().st_size == size
    data = read_log(p)
    assert not data.complete and [o["k"] for o in data.topic(T_OBS)] == [0]


def test_a_log_deleted_is_noticed_after_an_event_with_the_writer_process(tmp_path: Path,
                                                                         own_writer: None) -> None:
    """No periodic check (one run time, a 100 s flush period): the event's hand-off looks at the
    file, and the next iteration says it."""
    p = tmp_path / "ev.mcap"
    rec = McapRecorder(p, _cfg("process", "record.flush_period_s=100"), _info())
    rec.iteration(_rec(0, 0.0))
    p.unlink()
    rec.event(0.0, "mode_switch", {"k": 0, "from": 1, "to": 2})
    with pytest.raises(RecordError, match=r"ev\.mcap: the log file was deleted while recording"):
        rec.iteration(_rec(1, 0.0))
    rec.close()
