"""Red-team probes of the CLI as a careless or hostile user runs it (each a defect found on main).

Each case runs the real ``spjctl`` command and asserts the exit code, a one-line message on
stderr and no traceback.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_helpers import spjctl

from spjctl.record import read_log


def one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.mark.parametrize(
    ("sets", "reason"),
    [
        (["robot.fake.silence_at_s=1.0"], "timeout"),  # a call times out first (80 ms < 1 s session)
        (["robot.fake.silence_at_s=1.0", "robot.session_timeout_ms=50"], "connection_lost"),
    ],
)
def test_a_stop_that_never_reached_the_arm_is_said_on_the_failure_line(
    tmp_path: Path, sets: list[str], reason: str
) -> None:
    # Before: only "run failed: <reason> (...)", wrapped over two lines, with no word that the Stop
    # was never acknowledged and the real arm may still move.
    log = tmp_path / "silent.mcap"
    args = ["run", "--driver", "kortex-fake", "-q", "--log", str(log)]
    for s in sets:
        args += ["--set", s]
    p = spjctl(*args)
    assert p.returncode == 1 and "Traceback" not in p.stderr
    line = one_line(p.stderr)
    assert line.startswith(f"run failed: {reason} (")
    assert "Stop NOT confirmed: the arm may still be moving, use the emergency stop" in line
    stops = [m["data"] for m in read_log(log).messages["/spjctl/events"] if m["kind"] == "safety_stop"]
    assert len(stops) == 1 and stops[0]["stop_delivered"] is False


def test_a_delivered_stop_is_not_called_unconfirmed(tmp_path: Path) -> None:
    p = spjctl("run", "--driver", "kortex-fake", "-q", "--no-record", "--set", "loop.max_iterations=5")
    assert p.returncode == 1 and "Traceback" not in p.stderr
    line = one_line(p.stderr)
    assert line.startswith("run failed: budget (5 iterations)") and "NOT confirmed" not in line
