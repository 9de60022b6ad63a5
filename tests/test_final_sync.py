"""The final safety stop's sync with the writer process, attacked: the writer killed before it or
while it waits, a disk that fills at the stop, SIGTERM while the loop waits for the answer (in the
loop's stop path, where signals wait; and outside it, where the interrupt raises and close() must
still finalize the log), two processes recording at once. The event, its flush and the request to
answer travel in one message (recorder.McapRecorder._sync); the answer says the stop is on disk.

A writer process of each test's own (``own_writer``) is forked after the test's patches, so the
patched serving steps run in the child. Behaviour only, read back from the files.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from test_recorder_lifetime import _cfg, _Disk, _info, _ks, _on_disk, _rec

from spjctl.config import load_config
from spjctl.driver import make_driver
from spjctl.loop import run_loop
from spjctl.record import McapRecorder, read_log
from spjctl.record import process as proc_mod
from spjctl.sink import RecordError

EVENTS = "/spjctl/events"


@pytest.fixture
def own_writer(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """A writer process of this test's own, forked at its first recorder after the test's patches."""
    monkeypatch.setattr(proc_mod, "_PROC", None)
    yield
    if proc_mod._PROC is not None:
        proc_mod._PROC.kill()


def _on_sync(monkeypatch: pytest.MonkeyPatch, before: Any = None, on_close: Any = None) -> None:
    """The writer process calls ``before()`` when a message asks for an answer (a sync), then
    serves it as usual; ``on_close()`` likewise before a close."""
    real = proc_mod.Server.handle

    def handle(self: proc_mod.Server, msg: tuple[Any, ...]) -> None:
        if msg[0] == "b":
            ops = [op[0] for op in msg[6]]
            if "s" in ops and before is not None:
                before()
            if "c" in ops and on_close is not None:
                on_close()
        real(self, msg)

    monkeypatch.setattr(proc_mod.Server, "handle", handle)


def _kinds(path: Path) -> list[str]:
    return [e["kind"] for e in read_log(path).topic(EVENTS)]


def test_the_safety_stop_is_one_message_and_one_answer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       own_writer: None) -> None:
    """The rows, the event, its flush and the sync request in one message: the writer encodes the
    backlog, writes the event and closes the chunk before it answers (read back while open)."""
    sent: list[tuple[str, ...]] = []
    real = proc_mod._WriterProcess.send

    def send(self: proc_mod._WriterProcess, msg: tuple[Any, ...]) -> None:
        if msg[0] == "b":
            sent.append(tuple(op[0] for op in msg[6]))
        real(self, msg)

    monkeypatch.setattr(proc_mod._WriterProcess, "send", send)
    p = tmp_path / "one.mcap"
    rec = McapRecorder(p, _cfg("process", "record.flush_period_s=100"), _info())
    for k in range(5):
        rec.iteration(_rec(k, 0.04 * k))
    sent.clear()
    rec.event(0.2, "safety_stop", {"reason": "test"})
    assert sent == [("m", "f", "s")]
    now = read_log(p)
    assert not now.complete and _ks(p) == [0, 1, 2, 3, 4] and _kinds(p) == ["safety_stop"]
    rec.close()
    assert read_log(p).complete


def test_a_writer_killed_before_the_stop_fails_the_log_and_the_stop_returns(tmp_path: Path,
                                                                            own_writer: None) -> None:
    """The pipe is broken: the stop does not wait and does not raise (it is on the stop path);
    the failure is named once, by close(); what the first stop flushed stays readable."""
    p = tmp_path / "killed.mcap"
    rec = McapRecorder(p, _cfg("process", "record.flush_period_s=100"), _info())
    rec.iteration(_rec(0, 0.0))
    rec.event(0.0, "safety_stop", {"reason": "first"})  # on disk
    pid = rec._proc.pid  # type: ignore[union-attr]
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    rec.event(0.04, "safety_stop", {"reason": "second"})
    assert rec.failed is not None and f"the log writer process died (pid {pid}" in rec.failed
    with pytest.raises(RecordError, match=rf"killed\.mcap: the log writer process died \(pid {pid}"):
        rec.close()
    rec.close()  # once
    data = read_log(p)
    assert [o["k"] for o in data.topic("/spjctl/observation")] == [0]
    assert [e["data"]["reason"] for e in data.topic(EVENTS)] == ["first"]


def test_a_writer_dying_while_the_loop_waits_fails_the_log_without_hanging(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, own_writer: None) -> None:
    """The writer exits at the sync (before writing it): the loop's wait ends at the pipe's EOF
    (not at the sync's timeout), the log is failed and close() says so once."""
    _on_sync(monkeypatch, before=lambda: os._exit(9))
    p = tmp_path / "dies.mcap"
    rec = McapRecorder(p, _cfg("process", "record.flush_period_s=100"), _info())
    rec.iteration(_rec(0, 0.0))
    rec.event(0.0, "safety_stop", {"reason": "test"})
    assert rec.failed is not None and "did not write the safety stop" in rec.failed
    with pytest.raises(RecordError, match=r"dies\.mcap: the log writer process did not write the safety stop"):
        rec.close()


def test_a_disk_full_at_the_final_stop_is_named_and_keeps_the_earlier_stop(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, own_writer: None) -> None:
    """The stop's flush meets ENOSPC: the answer carries it, the log is failed (named once, at
    close), and the rows and the stop flushed before the disk filled are read back."""
    p = tmp_path / "full.mcap"
    disk = _Disk(tmp_path / "flag", ("write", "seek", "flush", "close"), persistent=True)
    _on_disk(monkeypatch, p, disk)
    rec = McapRecorder(p, _cfg("process", "record.flush_period_s=100"), _info())
    rec.iteration(_rec(0, 0.0))
    rec.event(0.0, "safety_stop", {"reason": "first"})
    rec.iteration(_rec(1, 0.04))
    disk.fill()
    rec.event(0.04, "safety_stop", {"reason": "second"})
    assert rec.failed is not None and "(ENOSPC)" in rec.failed
    with pytest.raises(RecordError, match=r"full\.mcap: cannot write the log: .*\(ENOSPC\)"):
        rec.close()
    data = read_log(p)
    assert [o["k"] for o in data.topic("/spjctl/observation")] == [0]
    assert [e["data"]["reason"] for e in data.topic(EVENTS)] == ["first"]


class _TermError(Exception):
    pass


def _raise_term(signum: int, frame: Any) -> None:
    raise _TermError(f"signal {signum}")


def test_sigterm_during_the_final_sync_of_a_run_waits_until_the_stop_is_on_disk(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, own_writer: None) -> None:
    """SIGTERM arrives while the loop waits for the stop's answer: it is held until the stop
    path is done (safety.deferred_signals), then raised; the log has the stop and the end and is
    finalized by the recorder's close."""
    parent = os.getpid()

    def term_then_wait() -> None:
        os.kill(parent, signal.SIGTERM)
        time.sleep(0.05)  # the loop is in its wait when the signal comes

    _on_sync(monkeypatch, before=term_then_wait)
    old = signal.signal(signal.SIGTERM, _raise_term)
    try:
        cfg = load_config(None, ["record.writer=process", "record.flush_period_s=100", "loop.max_iterations=5"])
        p = tmp_path / "term.mcap"
        d = make_driver(cfg)
        try:
            with pytest.raises(_TermError), McapRecorder(p, cfg, d.info) as rec:
                assert rec.writer == "process"
                run_loop(cfg, d, rec)
        finally:
            d.close()
    finally:
        signal.signal(signal.SIGTERM, old)
    data = read_log(p)
    assert data.complete
    assert _kinds(p)[-2:] == ["safety_stop", "end"] and len(data.topic("/spjctl/observation")) == 5


def test_an_interrupted_sync_is_answered_before_the_close_is(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, own_writer: None) -> None:
    """Outside the loop's stop path an interrupt raises out of the sync's wait; its answer comes
    later. close() takes it first and returns only once the log is final (a close that took the
    sync's answer for its own would return while the writer still writes the file)."""
    parent = os.getpid()

    def term_then_wait() -> None:
        os.kill(parent, signal.SIGTERM)
        time.sleep(0.05)

    _on_sync(monkeypatch, before=term_then_wait, on_close=lambda: time.sleep(0.2))
    old = signal.signal(signal.SIGTERM, _raise_term)
    try:
        p = tmp_path / "late.mcap"
        rec = McapRecorder(p, _cfg("process", "record.flush_period_s=100"), _info())
        rec.iteration(_rec(0, 0.0))
        with pytest.raises(_TermError):
            rec.event(0.0, "safety_stop", {"reason": "test"})
        rec.iteration(_rec(1, 0.04))
        rec.close()
    finally:
        signal.signal(signal.SIGTERM, old)
    data = read_log(p)
    assert data.complete  # final when close() returned
    assert _ks(p) == [0, 1] and _kinds(p) == ["safety_stop"]


def test_two_processes_stopping_at_once_each_have_their_stop_and_a_final_log(tmp_path: Path) -> None:
    """Two runs in two processes (a writer each), stopping at about the same time: each log has
    every iteration, the safety stop and the end, and is final."""
    code = (
        "import sys; from spjctl.episode import run_episode; from spjctl.config import load_config\n"
        "cfg = load_config(None, ['record.path=' + sys.argv[1], 'loop.max_iterations=30', "
        "'record.writer=process'])\n"
        "res, _ = run_episode(cfg)\n"
        "print(res.reason)\n"
    )
    logs = [tmp_path / f"p{i}.mcap" for i in range(2)]
    procs = [subprocess.Popen([sys.executable, "-c", code, str(p)], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "MPLBACKEND": "Agg"}) for p in logs]
    outs = [pr.communicate(timeout=300)[0].strip().splitlines() for pr in procs]
    assert [pr.returncode for pr in procs] == [0, 0]
    assert [o[-1] for o in outs] == ["budget", "budget"]
    for p in logs:
        data = read_log(p)
        assert data.complete and len(data.topic("/spjctl/observation")) == 30
        assert _kinds(p)[-2:] == ["safety_stop", "end"]


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_the_writer_may_take_the_loops_cpu_while_the_loop_waits_for_the_stop(tmp_path: Path,
                                                                             own_writer: None) -> None:
    """Kept off the loop's CPU while rows come; let on every CPU for the final sync (the loop
    only waits then); kept off again by the next recorder."""
    allowed = os.sched_getaffinity(0)
    rec = McapRecorder(tmp_path / "a.mcap", _cfg("process", "record.flush_period_s=100"), _info())
    proc = rec._proc
    assert proc is not None and proc.off_cpu is not None
    assert os.sched_getaffinity(proc.pid) == allowed - {proc.off_cpu}
    rec.iteration(_rec(0, 0.0))
    rec.event(0.0, "safety_stop", {"reason": "test"})
    assert proc.off_cpu is None and os.sched_getaffinity(proc.pid) == allowed
    rec.close()
    again = McapRecorder(tmp_path / "b.mcap", _cfg("process", "record.flush_period_s=100"), _info())
    assert again._proc is proc and proc.off_cpu is not None
    assert os.sched_getaffinity(proc.pid) == allowed - {proc.off_cpu}
    again.close()
