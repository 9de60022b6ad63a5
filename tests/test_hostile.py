"""Adversarial inputs (issue 10): every bad value is refused in one line, nothing moves the arm.

Each case asserts the exact exit code, a one-line message naming the file and
field, no traceback; where an arm (the Kortex fake) is involved, exactly one
Stop in the fake's own record and no non-zero command after it. Cases run
in-process (typer's CliRunner, or the loop itself) to keep the suite fast.

Sections (others add theirs below, under their own headers):
  1. config values          (hostile_cases.CONFIG_VALUES)
  2. config files and --set (hostile_cases.CONFIG_FILES)
  3. the CLI edge           (driver rejections, --out, logs for info/replay, resim)
  4. supervisor: feedback   (jumps, NaN/Inf, partial detections)
  5. supervisor: the stop   (no command after Stop; a failed Stop retried)
  6. bounded resources      (rate keeper statistics, reprs)
  7. secrets                (robot.password)
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hostile_cases import CONFIG_FILES, CONFIG_VALUES
from kortex_helpers import assert_stopped_once, fake_cfg, run_fake, wire_deg
from typer.testing import CliRunner

from drivers.kortex.fake import make_kortex_fake
from spjctl.cli import app
from spjctl.driver import Observation

runner = CliRunner()


def invoke(*args: str, env: dict[str, str] | None = None) -> tuple[int, str, str]:
    """Run ``spjctl ARGS`` in-process: (exit code, stdout, stderr); an uncaught exception fails."""
    r = runner.invoke(app, list(args), env=env)
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise AssertionError(f"uncaught {type(r.exception).__name__}: {r.exception!r}") from r.exception
    return r.exit_code, r.stdout, r.stderr


def one_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert len(lines[0]) < 600, lines[0]  # bounded, whatever the input
    return lines[0]


def set_args(sets: list[str]) -> list[str]:
    return [a for s in sets for a in ("--set", s)]


# == 1. config values ==========================================================================
@pytest.mark.parametrize(
    ("case", "text", "sets", "code", "fragments"), CONFIG_VALUES, ids=[c[0] for c in CONFIG_VALUES]
)
def test_config_value_refused_at_load(
    tmp_path: Path, case: str, text: str | None, sets: list[str], code: int, fragments: list[str]
) -> None:
    args = []
    if text is not None:
        (tmp_path / "c.yaml").write_text(text)
        args.append(str(tmp_path / "c.yaml"))
    rc, out, err = invoke("config", "show", *args, *set_args(sets))
    line = one_line(err)
    assert rc == code, line
    assert out == ""  # nothing resolved, nothing printed
    for f in fragments:
        assert f in line, (f, line)
    if text is not None:
        assert str(tmp_path / "c.yaml") in line


def test_a_refused_value_never_builds_the_driver(tmp_path: Path) -> None:
    """`run` refuses before any driver exists: the Kortex fake's journal is never created."""
    j = tmp_path / "journal.jsonl"
    rc, _, err = invoke(
        "run", "--no-record", "--driver", "kortex-fake", "--set", f"robot.fake.journal={j}",
        "--set", "robot.speed_limit=-0.3",
    )
    assert rc == 2 and "robot.speed_limit" in one_line(err)
    assert not j.exists()


# == 2. config files and --set ==================================================================
@pytest.mark.parametrize(
    ("case", "content", "sets", "code", "fragments"), CONFIG_FILES, ids=[c[0] for c in CONFIG_FILES]
)
def test_config_file_refused(
    tmp_path: Path, case: str, content: bytes, sets: list[str], code: int, fragments: list[str]
) -> None:
    p = tmp_path / "c.yaml"
    p.write_bytes(content)
    # (an alias bomb is refused by counting its distinct nodes, not expanded: 6 GB, 3 min before)
    rc, out, err = invoke("config", "show", str(p), *set_args(sets))
    line = one_line(err)
    assert rc == code and out == "", line
    for f in fragments:
        assert f in line, (f, line)


@pytest.mark.parametrize("what", ["missing", "directory"])
def test_config_path_that_is_not_a_file(tmp_path: Path, what: str) -> None:
    p = tmp_path / "nope.yaml"
    if what == "directory":
        p.mkdir()
    rc, _, err = invoke("run", str(p), "--no-record")
    assert rc == 2 and str(p) in one_line(err)


def test_good_config_still_loads(tmp_path: Path) -> None:
    """The checks refuse what is wrong, not what is merely unusual."""
    rc, out, err = invoke(
        "config", "show", "--set", "robot.speed_limit=[0.5, 0.5, 0.5, 0.5, 0.5, 0.6]",
        "--set", "robot.q0=[0, -1.5708, 3.1416, 0, 1.5708, 0]", "--set", "controller.part_jacobian=[{joint: 6}]",
        "--set", "safety.accel_limit=2.0", "--set", "robot.ip=arm-1.lab.example",
    )
    assert rc == 0, err
    assert "speed_limit:" in out and "arm-1.lab.example" in out


# == 4. supervisor: feedback plausibility (the Kortex fake, in-process) ========================
def _after_stop(fake: Any) -> list[dict[str, Any]]:
    """Accepted speed commands that reached the fake after its first accepted Stop."""
    recs = [r for r in fake.record if r["ok"] and r["method"] in ("Stop", "SendJointSpeedsCommand")]
    first = next((i for i, r in enumerate(recs) if r["method"] == "Stop"), len(recs))
    return recs[first + 1:]


def _jump(deg: float, joint: int = 2) -> Callable[[Any], None]:
    def fault(drv: Any) -> None:
        fake = drv.fake
        with fake._lock:  # the arm's own state, as if the encoder (or its decoding) jumped
            fake._advance()
            fake.q[joint] += deg
    return fault


def _feedback(value: float, joint: int = 3) -> Callable[[Any], None]:
    def fault(drv: Any) -> None:
        inner = drv.arm.positions_deg

        def positions_deg() -> np.ndarray:
            p = inner()
            p[joint] = value  # what RefreshFeedback().actuators[joint].position said
            return p

        drv.arm.positions_deg = positions_deg
    return fault


def _observation(edit: Callable[[Observation], Observation]) -> Callable[[Any], None]:
    def fault(drv: Any) -> None:
        inner = drv.read
        drv.read = lambda: edit(inner())
    return fault


def _corners(n: int) -> Callable[[Observation], Observation]:
    def edit(o: Observation) -> Observation:
        s = np.vstack([o.s, o.s[:1] + 0.01])[:n] if n > len(o.s) else o.s[:n]
        z = np.concatenate([o.Z, o.Z[:1]])[:n] if n > len(o.Z) else o.Z[:n]
        return dataclasses.replace(o, s=s, Z=z)
    return edit


def _nan_corner(o: Observation) -> Observation:
    s = o.s.copy()
    s[2, 0] = np.nan
    return dataclasses.replace(o, s=s)


def _inf_depth(o: Observation) -> Observation:
    z = o.Z.copy()
    z[1] = np.inf
    return dataclasses.replace(o, Z=z)


def _nan_q_lost_tag(o: Observation) -> Observation:
    q = o.q.copy()
    q[0] = np.nan
    return dataclasses.replace(o, q=q, valid=False, reason="tag_not_found")


def _short_q(o: Observation) -> Observation:
    return dataclasses.replace(o, q=o.q[:5])


def _nan_time_and_jump(o: Observation) -> Observation:
    q = o.q.copy()
    q[4] += math.radians(30.0)
    return dataclasses.replace(o, q=q, t=float("nan"))


FEEDBACK_FAULTS: list[tuple[str, Callable[[Any], None], str]] = [
    ("jump_30deg_one_period", _jump(30.0), "feedback_jump"),
    ("jump_minus_45deg_joint_1", _jump(-45.0, 0), "feedback_jump"),
    ("jump_179deg_across_the_wrap", _jump(179.0, 6), "feedback_jump"),
    ("jump_10deg_wrist", _jump(10.0, 5), "feedback_jump"),
    ("position_nan", _feedback(float("nan")), "feedback_nan"),
    ("position_inf", _feedback(float("inf")), "feedback_nan"),
    ("position_minus_inf", _feedback(float("-inf"), 0), "feedback_nan"),
    ("position_1e30", _feedback(1e30), "feedback_jump"),
    ("three_of_four_corners", _observation(_corners(3)), "partial_detection"),
    ("two_of_four_corners", _observation(_corners(2)), "partial_detection"),
    ("five_corners", _observation(_corners(5)), "partial_detection"),
    ("nan_corner", _observation(_nan_corner), "nan"),
    ("inf_depth", _observation(_inf_depth), "nan"),
    ("nan_joint_while_the_tag_is_lost", _observation(_nan_q_lost_tag), "feedback_nan"),
    ("five_joints_of_seven", _observation(_short_q), "feedback_nan"),
    ("jump_with_nan_timestamp", _observation(_nan_time_and_jump), "feedback_jump"),
]


@pytest.mark.parametrize(("case", "fault", "reason"), FEEDBACK_FAULTS, ids=[c[0] for c in FEEDBACK_FAULTS])
def test_implausible_feedback_stops_the_arm_once(
    tmp_path: Path, case: str, fault: Callable[[Any], None], reason: str
) -> None:
    """The fault starts at iteration 10 of a moving run: a named stop, one Stop, nothing after it."""
    cfg = fake_cfg(tmp_path, "loop.max_iterations=60")
    drv = make_kortex_fake(cfg)
    inner, calls = drv.read, {"n": 0}

    def read() -> Observation:
        calls["n"] += 1
        if calls["n"] == 10:
            drv.read = inner
            fault(drv)
            return drv.read()
        return inner()

    drv.read = read
    run = run_fake(cfg, drv)
    assert run.error is None, run.error
    assert run.result is not None and run.result.reason == reason, run.result.detail
    assert not run.result.converged
    assert run.fake.speed_commands and np.any(wire_deg(run.fake.speed_commands[-1]) != 0)  # it was moving
    assert_stopped_once(run, reason)
    assert _after_stop(run.fake) == []
    assert len(run.events("end")) == 1 and run.log.complete


def test_plausible_motion_is_not_a_jump(tmp_path: Path) -> None:
    """The default 60-iteration run on the fake moves at its speed limit without a false alarm."""
    run = run_fake(fake_cfg(tmp_path, "loop.max_iterations=60", "robot.speed_limit=0.6"))
    assert run.result is not None and run.result.reason == "budget", run.result.detail
    assert_stopped_once(run, "budget")


# == 5. supervisor: the stop (no command after it; a failed one retried) ===========================
def test_a_stop_that_times_out_is_retried_and_logged(tmp_path: Path) -> None:
    cfg = fake_cfg(tmp_path, "loop.max_iterations=5")
    drv = make_kortex_fake(cfg)
    inner, n = drv.write, {"k": 0}

    def write(qdot: np.ndarray) -> None:
        inner(qdot)
        n["k"] += 1
        if n["k"] == 5:  # the next call is the final Stop: it stalls past its timeout once
            drv.fake.stall_next_call(10.0)

    drv.write = write
    run = run_fake(cfg, drv)
    assert run.result is not None and run.result.reason == "budget"
    stops = run.fake.calls("Stop")
    assert [r["ok"] for r in stops] == [False, True]  # no answer in time, then accepted
    ss = run.safety_stop
    assert ss["stop_delivered"] is True and ss["stop_retried"] is True and ss["stop_attempts"] == 2
    assert len(ss["stop_errors"]) == 1 and "Stop" in ss["stop_errors"][0]
    assert _after_stop(run.fake) == []


def test_a_stop_that_never_gets_through_says_so(tmp_path: Path) -> None:
    run = run_fake(fake_cfg(tmp_path, "robot.fake.drop_at_s=0.4", "safety.stop_attempts=4"))
    assert run.result is not None and run.result.reason == "connection_lost"
    ss = run.safety_stop
    assert ss["stop_delivered"] is False and ss["stop_attempts"] == 4 and len(ss["stop_errors"]) == 4
    assert run.log.complete


@pytest.mark.parametrize("hang_s", [0.3, 1.2])
def test_watchdog_stop_follows_the_command_in_flight(tmp_path: Path, hang_s: float) -> None:
    """Real time: a joint-speed call hangs past the deadline; the watchdog decides to stop.

    0.3 s: the stop waits for the call (at most max(2 x deadline, 0.5 s)), so the one Stop
    is the last thing the arm receives. 1.2 s: the stop cannot wait any longer; it is sent,
    and sent again when the hung call returns, so the arm still ends on a Stop.
    """
    cfg = fake_cfg(tmp_path, "loop.realtime=true", "loop.dt=0.05", "loop.deadline_factor=3",
                   "loop.max_iterations=40")
    drv = make_kortex_fake(cfg)
    inner, n = drv.arm.send_speeds_deg, {"k": 0}

    def send_speeds_deg(deg: np.ndarray) -> None:
        n["k"] += 1
        if n["k"] == 8:
            time.sleep(hang_s)  # on its way to the arm (the fake still accepts it afterwards)
        inner(deg)

    drv.arm.send_speeds_deg = send_speeds_deg
    run = run_fake(cfg, drv)
    assert run.result is not None and run.result.reason == "deadline" and "watchdog" in run.result.detail
    recs = [r for r in run.fake.record if r["ok"] and r["method"] in ("Stop", "SendJointSpeedsCommand")]
    assert recs[-1]["method"] == "Stop"  # the arm ends stopped
    ss = run.safety_stop
    if hang_s < 0.5:
        assert run.fake.stop_count == 1 and _after_stop(run.fake) == []
        assert ss["stop_sent_by"] == "watchdog" and "stops" not in ss
    else:
        assert run.fake.stop_count == 2 and ss["stops"] == 2
    assert run.log.complete


def test_no_command_after_a_safety_stop_in_the_limits(tmp_path: Path) -> None:
    """A joint driven into its margin: the stop comes instead of the command, not after it."""
    # joint 2 of the Gen3 goes from 15 to 77 deg on this approach; its limit less 60 deg is 68.3
    run = run_fake(fake_cfg(tmp_path, "scenario.translation=[0.2, 0.1, 0.4]", "scenario.roll_deg=30",
                            "safety.position_margin_deg=60"))
    assert run.result is not None and run.result.reason == "joint_limit" and "joint 2" in run.result.detail
    assert_stopped_once(run, "joint_limit")
    assert _after_stop(run.fake) == []
