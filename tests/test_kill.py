"""Killing a running `spjctl run` (real processes): SIGINT and SIGTERM finalize the log;
after `kill -9` everything up to the last second is read back (finalized by the writer
process, which sees the loop's process die; with the inline writer, recovered)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from spjctl.record import T_CMD, T_EVENT, T_OBS, LogError, read_log, recover


def start_realtime_run(log: Path, *more: str) -> tuple[subprocess.Popen[str], float]:
    """A 180 deg run paced in real time (dt = 40 ms, ~7 s); returns when the log exists."""
    p = subprocess.Popen(
        [sys.executable, "-m", "spjctl", "run", "--log", str(log), "--set", "loop.realtime=true", *more],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 30
    while not log.exists():
        assert p.poll() is None, p.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.01)
    return p, time.monotonic()


#: A loaded machine (load 7 on 2 cores) deschedules the loop for longer than the default deadline
#: (2 x dt = 80 ms): the safety stop then ends the run ("deadline") before the signal comes. The
#: signal and kill tests are about the signal or the kill: their deadline is 1000 x dt (40 s).
NO_DEADLINE = ("--set", "loop.deadline_factor=1000")
#: ...and a run that only the signal ends (a 180 deg run converges in ~7 s of real time).
UNTIL_KILLED = ("--set", "loop.threshold=1e-300", "--set", "loop.max_iterations=200000")


def wait_for_observations(p: subprocess.Popen[str], log: Path, n: int, timeout: float = 120.0) -> None:
    """Until the log being written holds n observations (it is flushed at least once a second):
    a condition, not a fixed sleep, however slowly a loaded machine starts the run."""
    deadline = time.monotonic() + timeout
    while True:
        assert p.poll() is None, p.communicate()
        try:
            if len(read_log(log, {T_OBS}).topic(T_OBS)) >= n:
                return
        except LogError:  # nothing readable flushed yet
            pass
        assert time.monotonic() < deadline, f"fewer than {n} iterations logged in {timeout:g} s"
        time.sleep(0.1)


def stall(p: subprocess.Popen[str], seconds: float) -> None:
    """Deschedule the run for a while, as a loaded machine does (SIGSTOP ... SIGCONT)."""
    os.kill(p.pid, signal.SIGSTOP)
    time.sleep(seconds)
    os.kill(p.pid, signal.SIGCONT)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_sigint_and_sigterm_leave_a_finalized_log(tmp_path: Path, sig: signal.Signals) -> None:
    log = tmp_path / "run.mcap"
    p, _ = start_realtime_run(log, *NO_DEADLINE, *UNTIL_KILLED)
    wait_for_observations(p, log, 11)
    stall(p, 0.3)  # what failed under load: a stall past 2 x dt ended the run before the signal
    p.send_signal(sig)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    data = read_log(log)
    assert data.complete and not data.problems
    end = data.end_event()
    assert end is not None and end["data"]["reason"] == "interrupted"
    n = len(data.topic(T_OBS))
    assert n > 10 and len(data.topic(T_CMD)) == n


@pytest.mark.parametrize("writer", ["process", "inline"])
def test_kill_9_loses_at_most_the_last_second(tmp_path: Path, writer: str) -> None:
    log = tmp_path / "run.mcap"
    p, t_created = start_realtime_run(log, "--set", f"record.writer={writer}", *NO_DEADLINE)
    time.sleep(3.5)
    t_kill = time.monotonic()
    assert p.poll() is None, p.communicate()  # still running when killed
    os.kill(p.pid, signal.SIGKILL)
    _, err = p.communicate(timeout=30)
    assert p.returncode == -signal.SIGKILL, (p.returncode, err)
    data = read_log(log)
    if writer == "process":
        # The writer process got EOF when the loop's process died and finalized the file.
        assert data.complete and not data.problems
    else:
        assert not data.complete and data.problems  # never finalized...
    obs = data.topic(T_OBS)
    assert obs, "nothing recovered"
    # ...but in real time the loop's clock t tracks the wall clock since the log was
    # created, so the steps of all but the last second (plus scheduling slack) are there.
    lived = t_kill - t_created
    assert obs[-1]["t"] >= lived - 1.0 - 0.4, (obs[-1]["t"], lived)
    assert [o["k"] for o in obs] == list(range(len(obs)))  # no hole
    assert not any(e["kind"] == "end" for e in data.topic(T_EVENT))
    fixed = tmp_path / "fixed.mcap"
    recover(log, fixed)
    again = read_log(fixed)
    assert again.complete and len(again.topic(T_OBS)) == len(obs)
