# ruff: noqa: RUF059  (every probe unpacks the same 4-tuple; not every one reads stdout)
"""Before/after tally of issue 10's hostile probes (config, CLI, supervisor, Kortex-fake faults).

Not a test module: a probe runner for the closing note of issue 10. Run it with the venv of the
checkout under test, from that checkout (it may be an older one, e.g. ``git worktree add /tmp/orig 897182f``):
    cd CHECKOUT && .venv/bin/python /path/to/this/tests/hostile_tally.py      (TALLY_NOTES=1: why each failed)
The probe data come from hostile_cases.py beside this file (plain data, no spjctl imports); the
criteria are those of tests/test_hostile.py, stated per class below.
A probe is "clean" when it ended as a careful user would expect (see each class); anything else
(traceback, wrong exit code, several lines, the arm kept moving or got a command after its Stop,
a silently accepted bad value, a hang) is "other".
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import hostile_cases as hc
from typer.testing import CliRunner

from spjctl.cli import app

R = CliRunner()
TMP = Path(tempfile.mkdtemp(prefix="tally"))
tally: dict[str, Counter] = {}
notes: dict[str, list[str]] = {}


def record(cls: str, case: str, clean: bool, why: str = "") -> None:
    tally.setdefault(cls, Counter())["tried"] += 1
    tally[cls]["clean" if clean else "other"] += 1
    if not clean:
        notes.setdefault(cls, []).append(f"{case}: {why[:140]}")


def invoke(*args: str, env: dict[str, str] | None = None) -> tuple[int, str, str, BaseException | None]:
    r = R.invoke(app, list(args), env=env)
    exc = r.exception if r.exception is not None and not isinstance(r.exception, SystemExit) else None
    return r.exit_code, r.stdout, r.stderr, exc


def one_line(err: str) -> str | None:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    return lines[0] if len(lines) == 1 and "Traceback" not in err else None


def sargs(sets: list[str]) -> list[str]:
    return [a for s in sets for a in ("--set", s)]


# -- A. config values: `run` refuses in one line naming the field, exit 2 -------------------------
def config_values() -> None:
    for case, text, sets, code, frags in hc.CONFIG_VALUES:
        args = []
        if text is not None:
            p = TMP / f"{case}.yaml"
            p.write_text(text)
            args.append(str(p))
        rc, _out, err, exc = invoke("run", "--no-record", "-q", *args, *sargs(["loop.max_iterations=30", *sets]))
        line = one_line(err)
        ok = exc is None and rc == code and line is not None and all(f.split(".")[0] in line for f in frags[:1])
        record(
            "A config values (run)", case, ok, f"rc={rc} exc={type(exc).__name__ if exc else ''} {err.strip()[-100:]}"
        )


# -- B. config files and --set: subprocess (a bomb may need the memory limit) ------------------------
def config_files() -> None:
    for case, content, sets, code, _frags in hc.CONFIG_FILES:
        p = TMP / "c.yaml"
        p.write_bytes(content)
        cmd = f"ulimit -v 3000000; exec {sys.executable} -m spjctl config show {p} " + " ".join(
            "--set " + subprocess.list2cmdline([s]) for s in sets
        )
        t0 = time.monotonic()
        try:
            r = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=30)
            rc, err = r.returncode, r.stderr
        except subprocess.TimeoutExpired:
            rc, err = -1, "timeout after 30 s"
        line = one_line(err)
        ok = rc == code and line is not None and (str(p) in line or "--set" in line)
        record("B config files / --set", case, ok, f"rc={rc} {time.monotonic() - t0:.1f}s {err.strip()[-120:]}")


# -- C. malformed logs: info/replay name the file, exit 2, one line ---------------------------------
def malformed_logs() -> None:
    good = TMP / "good.mcap"
    invoke("run", "--set", "loop.max_iterations=30", "--log", str(good), "-q")
    for case, msg, meta, command, code, _frag in hc.MALFORMED_LOGS:
        try:
            bad = hc._rewrite(good, TMP / f"{case}.mcap", msg, meta)
        except Exception as exc:
            record("C malformed logs", case, False, f"could not build: {exc!r}")
            continue
        rc, _out, err, exc = invoke(command, str(bad))
        line = one_line(err)
        ok = exc is None and rc == code and line is not None and str(bad) in line
        record("C malformed logs", case, ok, f"rc={rc} exc={type(exc).__name__ if exc else ''} {err.strip()[-100:]}")


# -- D/E. the Kortex fake: a named stop, one accepted Stop, no command after it ---------------------
class ListSink:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict]] = []

    def iteration(self, rec: Any) -> None:
        pass

    def event(self, t: float, kind: str, data: dict) -> None:
        self.events.append((kind, data))

    def __getattr__(self, name: str) -> Any:
        return lambda *a, **k: None


def make_fake(sets: list[str]) -> tuple[Any, Any]:
    from spjctl.config import load_config

    try:
        from drivers.kortex.fake import make_kortex_fake
    except ImportError:
        from drivers.kortex import make_kortex_fake
    cfg = load_config(None, ["driver=kortex-fake", "record.enabled=false", *sets])
    return cfg, make_kortex_fake(cfg)


def run_fake(cfg: Any, drv: Any) -> tuple[Any, BaseException | None, ListSink]:
    from spjctl.loop import run_loop

    sink = ListSink()
    res, err = None, None
    try:
        res = run_loop(cfg, drv, sink)
    except BaseException as exc:
        err = exc
    finally:
        with contextlib.suppress(Exception):
            drv.close()
    return res, err, sink


def accepted(fake: Any) -> list[dict]:
    return [r for r in fake.record if r["ok"] and r["method"] in ("Stop", "SendJointSpeedsCommand")]


def feedback_faults() -> None:
    for case, fault, _reason in hc.FEEDBACK_FAULTS:
        cfg, drv = make_fake(["loop.max_iterations=60"])
        inner, calls = drv.read, {"n": 0}

        def read(inner: Any = inner, calls: dict = calls, drv: Any = drv, fault: Any = fault) -> Any:
            calls["n"] += 1
            if calls["n"] == 10:
                drv.read = inner
                fault(drv)
                return drv.read()
            return inner()

        drv.read = read
        res, err, _ = run_fake(cfg, drv)
        recs = accepted(drv.fake)
        stops = [i for i, r in enumerate(recs) if r["method"] == "Stop"]
        ok = (
            err is None
            and res is not None
            and res.reason not in ("converged", "budget", "error")
            and len(stops) == 1
            and stops[0] == len(recs) - 1
        )
        record(
            "D feedback faults (fake)",
            case,
            ok,
            f"reason={getattr(res, 'reason', None)} err={type(err).__name__ if err else ''} stops={len(stops)}",
        )


def stop_faults() -> None:
    # a Stop that fails once: retried and delivered
    cfg, drv = make_fake(["loop.max_iterations=5"])
    inner, n = drv.write, {"k": 0}

    def write(q: Any) -> None:
        inner(q)
        n["k"] += 1
        if n["k"] == 5:
            drv.fake.stall_next_call(10.0)

    drv.write = write
    res, err, sink = run_fake(cfg, drv)
    ss = dict(sink.events).get("safety_stop", {})
    ok = err is None and ss.get("stop_delivered") is True and [r["ok"] for r in drv.fake.calls("Stop")][-1] is True
    record(
        "E stop faults (fake)",
        "stop_fails_once_then_retried",
        ok,
        f"{ss.get('stop_delivered')} {ss.get('stop_error', '')}",
    )
    for hang in (0.3, 1.2):
        cfg, drv = make_fake(["loop.realtime=true", "loop.dt=0.05", "loop.deadline_factor=3", "loop.max_iterations=40"])
        inner2, m = drv.arm.send_speeds_deg, {"k": 0}

        def send(deg: Any, inner2: Any = inner2, m: dict = m, hang: float = hang) -> None:
            m["k"] += 1
            if m["k"] == 8:
                time.sleep(hang)
            inner2(deg)

        drv.arm.send_speeds_deg = send
        res, err, sink = run_fake(cfg, drv)
        recs = accepted(drv.fake)
        stops = [i for i, r in enumerate(recs) if r["method"] == "Stop"]
        if hang < 0.5:  # one Stop, after the command in flight
            ok = err is None and len(stops) == 1 and stops[0] == len(recs) - 1
        else:  # the arm ends on a Stop
            ok = err is None and recs and recs[-1]["method"] == "Stop"
        record(
            "E stop faults (fake)",
            f"watchdog_with_command_in_flight_{hang}s",
            ok,
            f"reason={getattr(res, 'reason', None)} stops={len(stops)} last={recs[-1]['method'] if recs else None}",
        )


# -- F. the CLI edge ---------------------------------------------------------------------------------
def cli_edge() -> None:
    cases = [
        ("opencv_on_sim", ["run", "--no-record", "--set", "camera.kind=opencv"], 2),
        (
            "fake_rendered_camera",
            ["run", "--no-record", "--set", "driver=kortex-fake", "--set", "camera.kind=rendered"],
            2,
        ),
        (
            "fake_unreachable_ip",
            [
                "run",
                "--no-record",
                "--set",
                "driver=kortex-fake",
                "--set",
                "robot.ip=10.0.0.9",
                "--set",
                "robot.connection_timeout_ms=10",
            ],
            2,
        ),
        (
            "fake_wrong_password",
            ["run", "--no-record", "--set", "driver=kortex-fake", "--set", "robot.password=wrong"],
            2,
        ),
        (
            "fake_six_actuators",
            ["run", "--no-record", "--set", "driver=kortex-fake", "--set", "robot.fake.actuators=6"],
            2,
        ),
        ("kortex_without_api", ["run", "--no-record", "--set", "driver=kortex"], 2),
    ]
    (TMP / "afile").write_text("x")
    cases += [
        (
            "log_under_a_file",
            ["run", "-q", "--set", "loop.max_iterations=3", "--log", str(TMP / "afile" / "x.mcap")],
            2,
        ),
        ("log_is_a_dir", ["run", "-q", "--set", "loop.max_iterations=3", "--log", str(TMP)], 2),
        ("log_under_dev_null", ["run", "-q", "--set", "loop.max_iterations=3", "--log", "/dev/null/x.mcap"], 2),
        ("plot_out_under_a_file", ["plot", str(TMP / "good.mcap"), "--out", str(TMP / "afile" / "p.png")], 2),
        ("info_on_a_directory", ["info", str(TMP)], 2),
        ("info_on_a_text_file", ["info", str(TMP / "afile")], 2),
    ]
    for case, args, code in cases:
        rc, out, err, exc = invoke(*args)
        ok = exc is None and rc == code and one_line(err) is not None
        record("F CLI edge", case, ok, f"rc={rc} exc={type(exc).__name__ if exc else ''} {err.strip()[-100:]}")
    # a run that raises inside the loop: exit 1, `run failed: error (...)`, one line
    from spjctl import controller

    real = controller.Controller.step
    calls = {"n": 0}

    def step(self: Any, *a: Any, **k: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 5:
            raise ZeroDivisionError("a bug in the step")
        return real(self, *a, **k)

    controller.Controller.step = step
    try:
        rc, out, err, exc = invoke("run", "--log", str(TMP / "err.mcap"), "-q", "--set", "controller.fast_path=false")
    finally:
        controller.Controller.step = real
    line = one_line(err)
    record(
        "F CLI edge",
        "run_raises_in_the_loop",
        exc is None and rc == 1 and line is not None and "run failed" in line,
        f"rc={rc} exc={type(exc).__name__ if exc else ''}",
    )
    rc, out, err, exc = invoke("info", str(TMP / "err.mcap"))
    record("F CLI edge", "info_on_a_run_that_ended_in_error", exc is None and rc == 0, f"rc={rc} {err.strip()[-80:]}")
    # resim: only simulators, no path from the log
    good = TMP / "good.mcap"
    for case, edit in [
        ("kortex", lambda c: hc._set(c, "driver", "kortex")),
        ("kortex_fake", lambda c: hc._set(c, "driver", "kortex-fake")),
        ("unknown_driver", lambda c: hc._set(c, "driver", "evil")),
        (
            "opencv_camera",
            lambda c: (
                hc._set(hc._set(c, "camera.kind", "opencv"), "camera.depth", "estimated")
                if "depth" in c["camera"]
                else hc._set(c, "camera.kind", "opencv")
            ),
        ),
    ]:
        bad = hc._rewrite(good, TMP / f"resim_{case}.mcap", meta=hc._config(edit))
        rc, _out, err, exc = invoke("replay", "--resim", str(bad))
        record(
            "F CLI edge",
            f"resim_{case}",
            exc is None and rc == 2 and one_line(err) is not None,
            f"rc={rc} exc={type(exc).__name__ if exc else ''} {err.strip()[-80:]}",
        )
    victim = TMP / "precious.txt"
    victim.write_text("keep me")

    def edit(c: dict) -> dict:
        hc._set(c, "robot.fake.journal", str(victim))
        hc._set(c, "record.path", str(victim))
        return c

    bad = hc._rewrite(good, TMP / "resim_paths.mcap", meta=hc._config(edit))
    rc, _out, err, exc = invoke("replay", "--resim", str(bad))
    record(
        "F CLI edge",
        "resim_paths_from_the_log",
        victim.read_text() == "keep me" and exc is None,
        f"rc={rc} victim={victim.read_text()[:20]!r}",
    )


# -- G. secrets ----------------------------------------------------------------------------------
def secrets() -> None:
    s = "hunter2-s3cret"
    p = TMP / "pw.yaml"
    p.write_text(f"driver: kortex-fake\nrobot:\n  password: {s}\n")
    rc, out, err, exc = invoke("config", "show", str(p))
    record("G secrets", "config_show", exc is None and s not in out + err, "printed")
    log = TMP / "pw.mcap"
    invoke("run", "--set", f"robot.password={s}", "--set", "loop.max_iterations=5", "--log", str(log), "-q")
    record("G secrets", "log_bytes", log.exists() and s.encode() not in log.read_bytes(), "in the log")
    rc, out, err, exc = invoke("info", str(log))
    record("G secrets", "info", exc is None and s not in out + err, "printed by info")
    rc, out, err, exc = invoke("run", "--driver", "kortex-fake", "--no-record", "-q", env={"SPJCTL_ROBOT_PASSWORD": s})
    record("G secrets", "env_password_used", rc == 2 and "password" in err, f"rc={rc}: the env password was not used")
    rc, out, err, exc = invoke("config", "show", "--set", "robot.password=[13, 37]")
    record("G secrets", "bad_password_not_echoed", "13, 37" not in err and rc == 2, f"rc={rc} {err.strip()[-60:]}")


# -- hc. bounded resources --------------------------------------------------------------------------
def bounded() -> None:
    from spjctl.rate import RateKeeper, SimClock

    clock = SimClock()
    rk = RateKeeper(clock, 0.04, 0.08)
    for _ in range(20_000):
        rk.tick()
        clock.sleep(0.01)
    grows = [k for k, v in vars(rk).items() if isinstance(v, list) and len(v) > 1000]
    record("H bounded", "rate_keeper_20000_periods", not grows, f"lists growing per period: {grows}")
    rc, _out, err, exc = invoke("config", "show", "--set", "robot.q0=" + "[" + ",".join(["1"] * 100_000) + "]")
    record(
        "H bounded",
        "error_message_for_a_100k_list",
        exc is None and rc == 2 and len(err) < 2000,
        f"stderr {len(err)} chars",
    )


def fake_cli_faults() -> None:
    import json

    for case, sets, stops in [
        ("fault", ["robot.fake.fault_at_s=1.0"], 1),
        ("estop", ["robot.fake.estop_at_s=1.0"], 1),
        ("timeout", ["robot.fake.delay_at_s=1.0", "robot.fake.delay_s=5.0"], 1),
        ("stall", ["robot.fake.delay_at_s=1.0", "robot.fake.delay_s=0.07"], 1),
        ("drop", ["robot.fake.drop_at_s=1.0"], 0),
        (
            "margin",
            ["safety.position_margin_deg=60", "scenario.translation=[0.2, 0.1, 0.4]", "scenario.roll_deg=30"],
            1,
        ),
    ]:
        j = TMP / f"j_{case}.jsonl"
        rc, _out, err, exc = invoke(
            "run", "--driver", "kortex-fake", "-q", "--no-record", "--set", f"robot.fake.journal={j}", *sargs(sets)
        )
        recs = [json.loads(x) for x in j.read_text().splitlines()] if j.exists() else []
        calls = [r for r in recs if r["method"] in ("Stop", "SendJointSpeedsCommand")]
        at = [i for i, r in enumerate(calls) if r["method"] == "Stop"]
        line = one_line(err)
        ok = (
            exc is None
            and rc == 1
            and line is not None
            and line.startswith("run failed:")
            and len(at) == stops
            and (not stops or at[0] == len(calls) - 1)
        )
        record("E2 Kortex-fake faults (CLI)", case, ok, f"rc={rc} stops={len(at)} {err.strip()[-90:]!r}")


config_values()
fake_cli_faults()
config_files()
malformed_logs()
feedback_faults()
stop_faults()
cli_edge()
secrets()
bounded()
tot = Counter()
print(f"{'class':32s} tried clean other")
for cls in sorted(tally):
    c = tally[cls]
    tot.update(c)
    print(f"{cls:32s} {c['tried']:5d} {c['clean']:5d} {c['other']:5d}")
print(f"{'total':32s} {tot['tried']:5d} {tot['clean']:5d} {tot['other']:5d}")
if os.environ.get("TALLY_NOTES"):
    for cls, ns in sorted(notes.items()):
        print(f"\n## {cls}")
        for n in ns:
            print("  ", n)
