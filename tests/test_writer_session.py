"""The writer process runs in a session (and process group) of its own: a kill of the loop's whole
process group leaves it alive, and it finalizes the log when its pipe reaches EOF."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from spjctl.record import T_CMD, T_OBS, LogError, read_log
from spjctl.record import process as process_mod


def test_the_writer_is_a_session_and_group_leader_of_its_own() -> None:
    old = process_mod._PROC
    process_mod._PROC = None
    try:
        proc = process_mod._writer_process()
        assert proc is not None
        deadline = time.monotonic() + 30
        while os.getsid(proc.pid) != proc.pid:  # (the child calls setsid first thing)
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert os.getpgid(proc.pid) == proc.pid
        assert os.getsid(0) != proc.pid and os.getpgid(0) != proc.pid
    finally:
        if process_mod._PROC is not None:
            process_mod._PROC.kill()
        process_mod._PROC = old


def test_kill_9_of_the_loops_process_group_leaves_a_finalized_log(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    p = subprocess.Popen(
        [sys.executable, "-m", "spjctl", "run", "--log", str(log), "--set", "loop.realtime=true",
         "--set", "loop.deadline_factor=1000", "--set", "loop.threshold=1e-300",
         "--set", "loop.max_iterations=200000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )
    deadline = time.monotonic() + 120
    while True:  # until 11 observations are flushed (at least once a second)
        assert p.poll() is None, p.communicate()
        try:
            if log.exists() and len(read_log(log, {T_OBS}).topic(T_OBS)) >= 11:
                break
        except LogError:
            pass
        assert time.monotonic() < deadline
        time.sleep(0.1)
    os.killpg(p.pid, signal.SIGKILL)  # the loop's process and its whole group at once
    _, err = p.communicate(timeout=60)  # (the writer holds its stdio until it has finished)
    assert p.returncode == -signal.SIGKILL, (p.returncode, err)
    data = read_log(log)
    assert data.complete and not data.problems
    n = len(data.topic(T_OBS))
    assert n >= 11 and len(data.topic(T_CMD)) == n
