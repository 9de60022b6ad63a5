"""Events through the writer process's ring (McapRecorder._ring_event, RowRing.put_event): a
mode_switch, timing or end event costs the loop no message and no wake-up of the writer, and
the log is the one the messages made. Attacked: a run's whole log against the inline writer's,
an event too long for the ring (a message, in order), a ring full when an event needs several
rows (the loop waits for the writer; a stalled writer fails the log, the stop path never raises),
the loop's process killed (-9) right after an event (the writer writes it at its pipe's EOF), a
log deleted (the event's hand-off looks at the file), a safety stop right after (its sync writes
the event first). Behaviour only, read back from the files.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from test_recording_ring import _info, _step4, small_rings  # noqa: F401 (a fixture)

from spjctl.config import load_config
from spjctl.driver import make_driver
from spjctl.loop import run_loop
from spjctl.record import T_EVENT, T_OBS, McapRecorder, read_log
from spjctl.record import process as process_mod
from spjctl.record.ring import RowRing
from spjctl.sink import RecordError


def _all_messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _order(path: Path) -> list[Any]:
    """k of each observation and kind of each event, in file order."""
    out: list[Any] = []
    import orjson

    for topic, _, data in _all_messages(path):
        if topic == T_OBS:
            out.append(orjson.loads(data)["k"])
        elif topic == T_EVENT:
            out.append(orjson.loads(data)["kind"])
    return out


class _Sent:
    """What the loop's side sends the writer process (the ops of each batch)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.ops: list[tuple[str, ...]] = []
        real = process_mod._WriterProcess.send

        def send(proc: process_mod._WriterProcess, msg: tuple[Any, ...]) -> None:
            if msg[0] == "b":
                self.ops.append(tuple(op[0] for op in msg[6]))
            real(proc, msg)

        monkeypatch.setattr(process_mod._WriterProcess, "send", send)


def test_a_runs_log_is_the_inline_writers_message_for_message(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The 180 deg run (two mode switches, the safety stop, the end): its events went through
    the ring with the writer process, and the two logs hold the same messages in the same order."""
    put = RowRing.put_event
    kinds: list[int] = []

    def counting(self: RowRing, ns: int, payload: bytes, wall: float = 0.0) -> bool:
        ok = put(self, ns, payload, wall)
        kinds.append(ok)
        return ok

    monkeypatch.setattr(RowRing, "put_event", counting)
    paths = {}
    for writer in ("process", "inline"):
        cfg = load_config(None, [f"record.writer={writer}", "record.flush_period_s=1000", "scenario.roll_deg=180"])
        p = paths[writer] = tmp_path / f"{writer}.mcap"
        d = make_driver(cfg)
        try:
            with McapRecorder(p, cfg, d.info) as rec:
                assert rec.writer == writer
                run_loop(cfg, d, rec)
        finally:
            d.close()
    assert kinds and all(kinds)  # mode_switch x2 and the end went in the ring (the stop is a sync)
    assert _all_messages(paths["process"]) == _all_messages(paths["inline"])
    events = [k for k in _order(paths["process"]) if isinstance(k, str)]
    assert events.count("mode_switch") >= 1 and events[-2:] == ["safety_stop", "end"]


@pytest.mark.usefixtures("small_rings")
def test_an_event_sends_nothing_and_is_written_between_its_rows(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    sent = _Sent(monkeypatch)
    p = tmp_path / "ev.mcap"
    rec = McapRecorder(p, load_config(None, ["record.writer=process", "record.flush_period_s=1000"]), _info())
    for k in range(3):
        rec.iteration(_step4(k))
    sent.ops.clear()
    rec.event(0.08, "mode_switch", {"k": 2, "from": 1, "to": 2})
    assert sent.ops == []
    rec.iteration(_step4(3))
    rec.event(0.12, "end", {"reason": "hand"})
    rec.close()
    assert _order(p) == [0, 1, 2, "mode_switch", 3, "end"]


@pytest.mark.usefixtures("small_rings")
def test_an_event_too_long_for_the_ring_goes_as_a_message_in_order(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    sent = _Sent(monkeypatch)
    p = tmp_path / "long.mcap"
    rec = McapRecorder(p, load_config(None, ["record.writer=process", "record.flush_period_s=1000"]), _info())
    rec.iteration(_step4(0))
    sent.ops.clear()
    rec.event(0.0, "note", {"text": "x" * 20_000})  # more rows than a quarter of the 16
    assert sent.ops == [("m",)]
    rec.iteration(_step4(1))
    rec.close()
    assert _order(p) == [0, "note", 1]
    assert len(read_log(p).topic(T_EVENT)[0]["data"]["text"]) == 20_000


@pytest.mark.usefixtures("small_rings")
def test_an_event_waits_for_the_rows_it_needs_while_the_writer_is_behind(
        tmp_path: Path) -> None:
    p = tmp_path / "behind.mcap"
    rec = McapRecorder(p, load_config(None, ["record.writer=process", "record.flush_period_s=1000"]), _info())
    pid = rec._proc.pid  # type: ignore[union-attr]
    os.kill(pid, signal.SIGSTOP)
    threading.Timer(0.3, os.kill, (pid, signal.SIGCONT)).start()
    for k in range(15):  # one row left of 16
        rec.iteration(_step4(k))
    rec.event(0.6, "note", {"text": "y" * 1500})  # two rows: waits for the writer
    assert rec.failed is None
    rec.close()
    assert _order(p) == [*range(15), "note"]


@pytest.mark.usefixtures("small_rings")
def test_an_event_behind_a_stalled_writer_fails_the_log_without_raising(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """On the stop path an event never raises: the failure is kept for the next iteration (or
    close()), and what the ring held is written when the writer runs again."""
    monkeypatch.setattr(McapRecorder, "RING_STALL_S", 0.2)
    p = tmp_path / "stalled.mcap"
    rec = McapRecorder(p, load_config(None, ["record.writer=process", "record.flush_period_s=1000"]), _info())
    pid = rec._proc.pid  # type: ignore[union-attr]
    os.kill(pid, signal.SIGSTOP)
    try:
        for k in range(16):
            rec.iteration(_step4(k))
        rec.event(0.6, "end", {"reason": "hand"})
        assert rec.failed is not None and "wrote nothing for 0.2 s with its ring of 16 rows full" in rec.failed
        with pytest.raises(RecordError, match="wrote nothing"):
            rec.iteration(_step4(16))
    finally:
        os.kill(pid, signal.SIGCONT)
    rec.close()
    data = read_log(p)
    assert data.complete and [o["k"] for o in data.topic(T_OBS)] == list(range(16))
    assert data.topic(T_EVENT) == []


@pytest.mark.usefixtures("small_rings")
def test_a_deleted_log_is_noticed_by_the_event(tmp_path: Path) -> None:
    p = tmp_path / "gone.mcap"
    rec = McapRecorder(p, load_config(None, ["record.writer=process", "record.flush_period_s=1000"]), _info())
    rec.iteration(_step4(0))
    p.unlink()
    rec.event(0.0, "mode_switch", {"k": 0, "from": 1, "to": 2})
    assert rec.failed is not None and "deleted" in rec.failed
    with pytest.raises(RecordError):
        rec.close()


@pytest.mark.usefixtures("small_rings")
def test_a_safety_stop_after_events_writes_them_first(tmp_path: Path) -> None:
    p = tmp_path / "stop.mcap"
    rec = McapRecorder(p, load_config(None, ["record.writer=process", "record.flush_period_s=1000"]), _info())
    rec.iteration(_step4(0))
    rec.event(0.0, "mode_switch", {"k": 0, "from": 1, "to": 2})
    rec.iteration(_step4(1))
    rec.event(0.04, "safety_stop", {"reason": "test"})
    now = read_log(p)  # the file as it is now (not finalized)
    assert not now.complete and [e["kind"] for e in now.topic(T_EVENT)] == ["mode_switch", "safety_stop"]
    rec.close()
    assert _order(p) == [0, "mode_switch", 1, "safety_stop"]


_KILLED = r"""
import os, signal, sys
import numpy as np
sys.path.insert(0, sys.argv[2])
from test_recording_ring import _info, _step4
from spjctl.config import load_config
from spjctl.record import McapRecorder
rec = McapRecorder(sys.argv[1], load_config(None, ["record.writer=process", "record.flush_period_s=1000"]), _info())
assert rec.writer == "process"
for k in range(3):
    rec.iteration(_step4(k))
rec.event(0.08, "mode_switch", {"k": 2, "from": 1, "to": 2})
rec.iteration(_step4(3))
rec.event(0.12, "end", {"reason": "killed"})
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_kill_9_right_after_an_event_loses_neither_it_nor_a_row(tmp_path: Path) -> None:
    """The events were in the ring, no message: the writer process, at its pipe's EOF, writes
    every row the loop committed, events too, and finalizes the log."""
    p = tmp_path / "killed.mcap"
    tests = str(Path(__file__).parent)
    r = subprocess.run([sys.executable, "-c", _KILLED, str(p), tests], capture_output=True, text=True,
                       env={**os.environ, "MPLBACKEND": "Agg"}, timeout=120)
    assert r.returncode == -signal.SIGKILL, r.stderr
    deadline = time.monotonic() + 60  # the writer (a session of its own) finalizes after the kill
    while not read_log(p).complete:
        assert time.monotonic() < deadline, "the writer never finalized the log"
        time.sleep(0.05)
    assert _order(p) == [0, 1, 2, "mode_switch", 3, "end"]
