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

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hostile_cases import CONFIG_FILES, CONFIG_VALUES, FEEDBACK_FAULTS, MALFORMED_LOGS, _config, _rewrite, _set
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


# == 3. the CLI edge: logs that lie, paths that are wrong, drivers that refuse =====================
@pytest.fixture(scope="module")
def good_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("logs") / "good.mcap"
    rc, _, err = invoke("run", "--set", "loop.max_iterations=30", "--log", str(p), "-q")
    assert rc == 1 and "run failed: budget" in err  # 30 iterations: not converged, a complete log
    return p


@pytest.mark.parametrize(("case", "msg", "meta", "command", "code", "fragment"), MALFORMED_LOGS,
                         ids=[c[0] for c in MALFORMED_LOGS])
def test_malformed_log_field_is_named(
    good_log: Path, tmp_path: Path, case: str, msg: Any, meta: Any, command: str, code: int, fragment: str
) -> None:
    bad = _rewrite(good_log, tmp_path / f"{case}.mcap", msg, meta)
    rc, _, err = invoke(command, str(bad))
    line = one_line(err)
    assert rc == code, line
    assert str(bad) in line and fragment in line, line


def test_the_rewriter_itself_keeps_a_log_intact(good_log: Path, tmp_path: Path) -> None:
    """The copy without edits replays exactly: the failures above are the edits' doing."""
    rc, out, err = invoke("replay", str(_rewrite(good_log, tmp_path / "copy.mcap")))
    assert rc == 0 and "max |Δq̇| = 0" in out, err


def test_info_on_a_log_whose_run_ended_in_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The controller raises mid-run: `run` says `run failed: error (...)` (exit 1), the log is
    finalized, and `info` on it reads the recorded outcome."""
    from spjctl import controller

    real = controller.Controller.step
    calls = {"n": 0}

    def step(self: Any, *a: Any, **kw: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 5:
            raise ZeroDivisionError("a bug in the step")
        return real(self, *a, **kw)

    monkeypatch.setattr(controller.Controller, "step", step)
    log = tmp_path / "err.mcap"
    rc, _, err = invoke("run", "--log", str(log), "-q", "--set", "controller.fast_path=false")
    assert rc == 1 and one_line(err) == "run failed: error (ZeroDivisionError: a bug in the step)"
    rc, out, err = invoke("info", str(log))
    assert rc == 0, err
    assert "error" in out and "ZeroDivisionError" in out


@pytest.mark.parametrize("where", ["file_as_dir", "unwritable_dir", "dev_null_dir"])
def test_log_path_that_cannot_be_written(tmp_path: Path, where: str) -> None:
    # (A writable folder as --log is where the run's log goes: tests/test_log_folder.py.)
    (tmp_path / "afile").write_text("x")
    target = {"file_as_dir": tmp_path / "afile" / "x.mcap", "unwritable_dir": Path("/proc"),
              "dev_null_dir": Path("/dev/null/x.mcap")}[where]
    rc, _, err = invoke("run", "--set", "loop.max_iterations=3", "--log", str(target), "-q")
    assert rc == 2, err
    one_line(err)


def test_plot_out_that_is_a_file_path(good_log: Path, tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    rc, _, err = invoke("plot", str(good_log), "--out", str(tmp_path / "afile" / "p.png"))
    assert rc == 2 and "afile" in one_line(err)


@pytest.mark.parametrize(("sets", "fragment"), [
    (["camera.kind=opencv"], "not available in simulation"),
    (["driver=kortex-fake", "camera.kind=rendered"], "camera.kind"),
    (["driver=kortex-fake", "robot.ip=10.0.0.9", "robot.connection_timeout_ms=10"], "robot.ip"),
    (["driver=kortex-fake", "robot.password=wrong"], "robot.password"),
    (["driver=kortex-fake", "robot.fake.actuators=6"], "actuators"),
    (["driver=kortex"], "kortex_api"),
])
def test_values_a_driver_rejects(sets: list[str], fragment: str) -> None:
    rc, _, err = invoke("run", "--no-record", *set_args(sets))
    line = one_line(err)
    assert rc == 2 and fragment in line, line


# -- replay --resim: only simulators, no path from the log -------------------------------------------
@pytest.mark.parametrize(("case", "edit", "fragment"), [
    ("kortex", lambda c: _set(c, "driver", "kortex"), "simulator drivers only"),
    ("kortex_fake", lambda c: _set(c, "driver", "kortex-fake"), "simulator drivers only"),
    ("unknown_driver", lambda c: _set(c, "driver", "evil"), "unknown driver"),
    ("opencv_camera", lambda c: _set(_set(c, "camera.kind", "opencv"), "camera.depth", "estimated"), "camera.kind"),
])
def test_resim_refuses_what_is_not_a_simulator(good_log: Path, tmp_path: Path, case: str, edit: Any,
                                               fragment: str) -> None:
    bad = _rewrite(good_log, tmp_path / "x.mcap", meta=_config(edit))
    rc, _, err = invoke("replay", "--resim", str(bad))
    line = one_line(err)
    assert rc == 2 and fragment in line, line


def test_resim_takes_no_path_from_the_log(good_log: Path, tmp_path: Path) -> None:
    """A log naming a journal, a record path and a calibration file: resim writes none of them."""
    victim = tmp_path / "precious.txt"
    victim.write_text("keep me")

    def edit(c: dict) -> dict:
        _set(c, "robot.fake.journal", str(victim))
        _set(c, "record.path", str(victim))
        _set(c, "record.dir", str(tmp_path / "elsewhere"))
        return c

    bad = _rewrite(good_log, tmp_path / "x.mcap", meta=_config(edit))
    rc, _, err = invoke("replay", "--resim", str(bad))
    assert rc == 0, err
    assert victim.read_text() == "keep me" and not (tmp_path / "elsewhere").exists()


# == 6. bounded resources =======================================================================
def test_running_stats_match_the_textbook_formulas() -> None:
    import statistics

    from spjctl.rate import RunningStats

    xs = [0.04, 0.041, 0.039, 0.05, 0.04, 0.0405]
    rs = RunningStats()
    for x in xs:
        rs.add(x)
    assert rs.n == 6 and rs.min == 0.039 and rs.max == 0.05
    assert rs.mean == pytest.approx(sum(xs) / 6, rel=1e-15)
    assert rs.std == pytest.approx(statistics.pstdev(xs), rel=1e-12)


def test_rate_keeper_memory_does_not_grow_with_the_run() -> None:
    """200,000 periods (2.2 h at 40 ms): the statistics are exact and nothing is kept per period."""
    from spjctl.rate import RateKeeper, SimClock

    clock = SimClock()
    rk = RateKeeper(clock, 0.04, 0.08)
    for k in range(200_000):
        rk.tick()
        clock.sleep(0.01 if k % 1000 else 0.05)  # work: 10 ms, and a 50 ms overrun every 1000th
    st = rk.stats()
    assert st.iterations == 200_000 and st.overruns == 200  # the work of k = 0, 1000, ..., 199000
    assert st.work_max == pytest.approx(0.05) and st.period_max == pytest.approx(0.05)
    assert st.period_min == pytest.approx(0.04)
    assert not [k for k, v in vars(rk).items() if isinstance(v, list | dict | set)]


def test_error_messages_quote_inputs_boundedly() -> None:
    from spjctl.config import clip, short_repr

    deep: list[Any] = []
    node = deep
    for _ in range(10_000):
        node.append([])
        node = node[0]
    loop: list[Any] = [1]
    loop.append(loop)
    for value in (deep, loop, "x" * 10**6, 2**20_000, {"a": list(range(10**5))}):
        assert len(short_repr(value)) <= 120
    assert len(clip("y\n" * 10**6)) <= 200 and "\n" not in clip("a\nb")


# == 7. secrets: robot.password ==================================================================
SECRET = "hunter2-s3cret"


def test_password_is_never_printed_by_config_show(tmp_path: Path) -> None:
    (tmp_path / "c.yaml").write_text(f"driver: kortex-fake\nrobot:\n  password: {SECRET}\n")
    rc, out, err = invoke("config", "show", str(tmp_path / "c.yaml"))
    assert rc == 0 and SECRET not in out + err and "password: '**********'" in out


@pytest.mark.parametrize("value", ["x" * 2000, "[13, 37]", "{a: 1}", "2.5"])
def test_a_bad_password_is_refused_without_echoing_it(value: str) -> None:
    rc, _, err = invoke("config", "show", "--set", f"robot.password={value}")
    assert rc == 2 and "robot.password" in one_line(err) and value[:20] not in err and "13" not in err


def test_a_numeric_password_is_a_password() -> None:
    from spjctl.config import load_config

    assert load_config(None, ["robot.password=123456"]).robot.password.get_secret_value() == "123456"


def test_password_from_the_environment_reaches_the_arm_and_nothing_else(tmp_path: Path) -> None:
    from spjctl.config import PASSWORD_ENV, load_config

    # The fake arm's password is Kinova's default, "admin": a wrong one from the environment is refused.
    rc, _, err = invoke("run", "--driver", "kortex-fake", "--no-record", env={PASSWORD_ENV: SECRET})
    line = one_line(err)
    assert rc == 2 and "robot.password" in line and SECRET not in line
    import os

    old = os.environ.get(PASSWORD_ENV)
    os.environ[PASSWORD_ENV] = SECRET
    try:
        assert load_config(None).robot.password.get_secret_value() == SECRET
        assert load_config(None, [f"robot.password={SECRET}x"]).robot.password.get_secret_value() == SECRET + "x"
    finally:
        if old is None:
            del os.environ[PASSWORD_ENV]
        else:
            os.environ[PASSWORD_ENV] = old


def test_password_is_never_written_to_a_log_or_shown_by_info(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    rc, _, err = invoke("run", "--set", f"robot.password={SECRET}", "--set", "loop.max_iterations=5",
                        "--log", str(log), "-q")
    assert rc == 1 and log.exists(), err
    assert SECRET.encode() not in log.read_bytes()
    rc, out, err = invoke("info", str(log))
    assert rc == 0 and SECRET not in out + err and "**********" in out


# == 8. Kortex-fake faults through the CLI: the fake's own journal says what reached the arm ======
def _journal(p: Path) -> list[dict[str, Any]]:
    import json

    return [json.loads(ln) for ln in p.read_text().splitlines()] if p.exists() else []


@pytest.mark.parametrize(("sets", "reason", "stops"), [
    (["robot.fake.fault_at_s=1.0"], "robot_fault", 1),
    (["robot.fake.estop_at_s=1.0"], "emergency_stop", 1),
    (["robot.fake.delay_at_s=1.0", "robot.fake.delay_s=5.0"], "timeout", 1),
    (["robot.fake.delay_at_s=1.0", "robot.fake.delay_s=0.07"], "deadline", 1),  # a stall under the timeout
    (["robot.fake.drop_at_s=1.0"], "connection_lost", 0),  # nothing reaches the arm any more: the log says so
    (["safety.position_margin_deg=60", "scenario.translation=[0.2, 0.1, 0.4]", "scenario.roll_deg=30"],
     "joint_limit", 1),
], ids=["fault", "estop", "timeout", "stall", "drop", "margin"])
def test_kortex_fake_fault_via_the_cli(tmp_path: Path, sets: list[str], reason: str, stops: int) -> None:
    from spjctl.record import T_EVENT, read_log

    j, log = tmp_path / "journal.jsonl", tmp_path / "run.mcap"
    rc, _, err = invoke("run", "--driver", "kortex-fake", "-q", "--log", str(log),
                        "--set", f"robot.fake.journal={j}", *set_args(sets))
    line = one_line(err)
    assert rc == 1 and line.startswith(f"run failed: {reason} ("), line
    recs = _journal(j)
    calls = [r for r in recs if r["method"] in ("Stop", "SendJointSpeedsCommand")]
    stop_at = [i for i, r in enumerate(calls) if r["method"] == "Stop"]
    assert len(stop_at) == stops, [(r["method"], r["ok"]) for r in calls[-4:]]
    if stops:  # a Stop reached the arm (answered, or 19 ROBOT_NOT_MOVING on a braked arm), and nothing after it
        assert stop_at[0] == len(calls) - 1
    data = read_log(log)
    assert data.complete
    ss = [e["data"] for e in data.topic(T_EVENT) if e.get("kind") == "safety_stop"]
    assert len(ss) == 1 and ss[0]["reason"] == reason and ss[0]["stop_delivered"] is bool(stops)
