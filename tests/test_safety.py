"""The safety supervisor: limits, deadline, and a stop sent exactly once on every failure path.

Fault injection runs against the Kortex fake (its own record says what reached
the arm); SIGINT and SIGTERM go to a real ``spjctl run`` process.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from kortex_helpers import assert_stopped_once, fake_cfg, journal, run_fake

from drivers.kortex.fake import make_kortex_fake
from spjctl.config import load_config
from spjctl.controller import Controller
from spjctl.driver import DriverInfo, Observation
from spjctl.geometry import homogeneous, rot_z
from spjctl.loop import run_loop
from spjctl.record import T_CMD, T_EVENT, read_log
from spjctl.safety import SafetyStop, Supervisor

ROOT = Path(__file__).parent.parent


# -- the supervisor on its own (a stub driver) -----------------------------------------------
class StubDriver:
    def __init__(self, n: int = 3, simulated: bool = False) -> None:
        self.info = DriverInfo(
            name="stub",
            n_joints=n,
            q_min=np.radians(np.full(n, -90.0)),
            q_max=np.radians(np.full(n, 90.0)),
            qdot_max=np.array([1.0, 0.5, 2.0])[:n],
            eMc=np.eye(4),
            roll_joint=n - 1,
            simulated=simulated,
        )
        self.sent: list[np.ndarray] = []
        self.stops = 0

    def write(self, qdot: np.ndarray) -> None:
        self.sent.append(np.array(qdot))

    def stop(self) -> None:
        self.stops += 1

    def close(self) -> None:
        pass


class ListSink:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def iteration(self, rec: Any) -> None:
        pass

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        self.events.append((kind, data))


def obs(q: list[float], Z: float = 1.0) -> Observation:
    return Observation(0.0, np.radians(q), np.zeros((4, 2)), np.full(4, Z), None)


def guard(*sets: str, simulated: bool = False) -> tuple[Supervisor, StubDriver, ListSink]:
    # The stub has 3 joints, not the config's driver's: its per-joint values are checked by the
    # supervisor against the stub (DriverInfo), not at load against viper850-sim's model.
    cfg = load_config(None, ["loop.dt=0.1", *sets], check_driver=False)
    d, s = StubDriver(simulated=simulated), ListSink()
    return Supervisor(cfg, d, s), d, s  # type: ignore[arg-type]


def test_speed_limit_scales_the_whole_vector() -> None:
    g, _, _ = guard()
    # joint 2 is 4x over its 0.5 rad/s: everything is divided by 4, direction kept
    out = g.limit(np.array([1.0, 2.0, -1.0]), obs([0, 0, 0]))
    np.testing.assert_allclose(out, [0.25, 0.5, -0.25])


def test_acceleration_limit_scales_the_change() -> None:
    g, d, _ = guard("safety.accel_limit=[2.0, 2.0, 2.0]")
    # from rest, 2 rad/s^2 x 0.1 s allows 0.2 rad/s per joint: (0.5, 0.25, 0) -> (0.2, 0.1, 0)
    out = g.limit(np.array([0.5, 0.25, 0.0]), obs([0, 0, 0]))
    np.testing.assert_allclose(out, [0.2, 0.1, 0.0])
    g.send(out)
    out = g.limit(np.array([0.5, 0.25, 0.0]), obs([0, 0, 0]))  # next step: +0.2 more on joint 1
    np.testing.assert_allclose(out, [0.4, 0.2, 0.0])
    assert len(d.sent) == 1


def test_position_margin_stops_only_towards_the_limit() -> None:
    g, _, _ = guard()  # a real arm: 5 deg margin by default
    # joint 1 at 84 deg, limit 90: 0.2 rad/s x 0.1 s = 1.15 deg -> 85.15 > 85, towards the limit
    with pytest.raises(SafetyStop) as e:
        g.limit(np.array([0.2, 0.0, 0.0]), obs([84, 0, 0]))
    assert e.value.reason == "joint_limit" and "5 deg margin" in e.value.detail
    # inside the margin, moving away: allowed, and passed on unchanged
    away = g.limit(np.array([-0.2, 0.0, 0.0]), obs([88, 0, 0]))
    np.testing.assert_array_equal(away, [-0.2, 0.0, 0.0])
    gs, _, _ = guard(simulated=True)  # a simulator: no margin unless configured
    np.testing.assert_array_equal(gs.limit(np.array([0.2, 0.0, 0.0]), obs([84, 0, 0])), [0.2, 0.0, 0.0])
    # ...but its limit itself still holds: 89.5 + 1.15 deg crosses 90
    with pytest.raises(SafetyStop) as e:
        gs.limit(np.array([0.2, 0.0, 0.0]), obs([89.5, 0, 0]))
    assert e.value.reason == "joint_limit" and "joint 1" in e.value.detail


def test_nan_and_nonpositive_depth_stop() -> None:
    g, _, _ = guard()
    with pytest.raises(SafetyStop) as e:
        g.limit(np.array([np.nan, 0.0, 0.0]), obs([0, 0, 0]))
    assert e.value.reason == "nan"
    with pytest.raises(SafetyStop) as e:
        g.limit(np.array([np.inf, 0.0, 0.0]), obs([0, 0, 0]))
    assert e.value.reason == "nan"
    with pytest.raises(SafetyStop) as e:
        g.limit(np.zeros(3), obs([0, 0, 0], Z=0.0))
    assert e.value.reason == "point_behind_camera"


def test_stop_is_sent_once_and_recorded() -> None:
    g, d, s = guard()
    g.send(np.array([0.1, 0.0, 0.0]))
    g.stop("converged", "|e| small")
    g.stop("error", "again")
    assert d.stops == 1
    kinds = [k for k, _ in s.events]
    assert kinds.count("safety_stop") == 1
    data = dict(s.events)["safety_stop"]
    assert data["reason"] == "converged" and data["stop_delivered"] and data["commands_sent"] == 1


def test_dry_run_sends_no_command_but_still_stops() -> None:
    g, d, s = guard("dry_run=true")
    g.send(g.limit(np.array([0.3, 0.1, 0.0]), obs([0, 0, 0])))
    g.stop("budget", "done")
    assert d.sent == [] and d.stops == 1
    assert dict(s.events)["safety_stop"]["dry_run"] is True


def test_ctrl_c_inside_any_driver_stops_once(tmp_path: Path) -> None:
    """Every driver goes through the supervisor: KeyboardInterrupt in read() of the Viper850 sim."""
    from spjctl.driver import make_driver

    cfg = load_config(None, [f"record.path={tmp_path / 'v.mcap'}"])
    drv = make_driver(cfg)
    stops = []
    real_read, real_stop = drv.read, drv.stop
    calls = {"n": 0}

    def read() -> Observation:
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return real_read()

    drv.read = read  # type: ignore[method-assign]
    drv.stop = lambda: (stops.append(1), real_stop())  # type: ignore[method-assign]
    from spjctl.record import McapRecorder

    with pytest.raises(KeyboardInterrupt):
        with McapRecorder(cfg.record.path, cfg, drv.info) as rec:
            run_loop(cfg, drv, rec)
    drv.close()
    assert stops == [1]
    data = read_log(cfg.record.path)
    assert data.complete
    ev = [e for e in data.topic(T_EVENT) if e["kind"] == "safety_stop"]
    assert len(ev) == 1 and ev[0]["data"]["reason"] == "interrupted"


# -- fault injection against the Kortex fake -----------------------------------------------------
def test_exception_in_the_control_step(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = Controller.step
    n = {"k": 0}

    def step(self: Controller, *a: Any, **kw: Any) -> Any:
        n["k"] += 1
        if n["k"] == 10:
            raise RuntimeError("boom in the control law")
        return real(self, *a, **kw)

    monkeypatch.setattr(Controller, "step", step)
    run = run_fake(fake_cfg(tmp_path))
    assert isinstance(run.error, RuntimeError)
    assert len(run.fake.speed_commands) == 9  # the arm was moving when the exception came
    assert_stopped_once(run, "error")
    assert "boom in the control law" in run.safety_stop["detail"]


def test_nan_from_the_controller(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = Controller.step
    n = {"k": 0}

    def step(self: Controller, *a: Any, **kw: Any) -> Any:
        out = real(self, *a, **kw)
        n["k"] += 1
        if n["k"] == 10:
            out.qdot = out.qdot.copy()
            out.qdot[3] = np.nan
        return out

    monkeypatch.setattr(Controller, "step", step)
    run = run_fake(fake_cfg(tmp_path))
    assert run.result is not None and run.result.reason == "nan"
    assert all(np.all(np.isfinite([v for _, v in c["speeds_deg"]])) for c in run.fake.speed_commands)
    assert len(run.fake.speed_commands) == 9
    assert_stopped_once(run, "nan")


def test_missed_deadline(tmp_path: Path) -> None:
    # At t = 1 s the arm stalls one feedback call by 60 ms (under the 80 ms method timeout):
    # the command in effect then ages 40 + 60 = 100 ms > 2 x 40 ms.
    run = run_fake(fake_cfg(tmp_path, "robot.fake.delay_at_s=1.0", "robot.fake.delay_s=0.06"))
    assert run.result is not None and run.result.reason == "deadline", run.result.detail
    assert "100.0 ms on one command, deadline 80.0 ms" in run.result.detail
    assert_stopped_once(run, "deadline")
    t = run.result.timing
    assert t is not None and t["clock"] == "simulated" and t["period_max"] == pytest.approx(0.04)


def write_video(path: Path, frames: int, K: np.ndarray) -> None:
    from drivers.apriltag import synth_frame

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (640, 480), False)
    assert w.isOpened()
    for i in range(frames):
        cMo = homogeneous(rot_z(math.radians(20.0 - i)), np.array([0.0, 0.0, 0.45]))
        w.write(synth_frame(cMo, K, None, 640, 480, 0.096, tag_id=0))
    w.release()


def test_camera_that_stops_delivering_frames(tmp_path: Path) -> None:
    """A recorded video drives the OpenCV camera on the fake arm; when it ends, the arm stops."""
    K = np.array([[615.0, 0.0, 320.0], [0.0, 615.0, 240.0], [0.0, 0.0, 1.0]])
    video, calib = tmp_path / "tag.avi", tmp_path / "calib.yaml"
    write_video(video, 12, K)
    fs = cv2.FileStorage(str(calib), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()
    cfg = fake_cfg(
        tmp_path, "camera.kind=opencv", f"camera.device={video}", f"camera.calibration={calib}",
        "target.half_size=0.048", "target.desired_depth=0.384",
    )
    run = run_fake(cfg)
    assert run.result is not None and run.result.reason == "lost_target"
    assert "no_frame for 6 frames" in run.result.detail
    moving = [c for c in run.fake.speed_commands if any(v for _, v in c["speeds_deg"])]
    assert len(moving) == 12  # one command per video frame, then holds at zero, then Stop
    assert_stopped_once(run, "lost_target")


def test_watchdog_stops_a_loop_stuck_in_the_camera(tmp_path: Path) -> None:
    """Real time: the camera hangs; the watchdog sends Stop while the loop is still stuck."""
    cfg = fake_cfg(tmp_path, "loop.realtime=true", "loop.dt=0.05", "loop.deadline_factor=3")
    drv = make_kortex_fake(cfg)
    inner, fake = drv.camera, drv.fake
    seen = {"n": 0, "released_by_stop": None}

    class Hanging:
        def observe(self, fMc: np.ndarray, fMo: np.ndarray) -> Any:
            seen["n"] += 1
            if seen["n"] == 11:  # hangs until the arm is stopped (10 s at most)
                t_end = time.monotonic() + 10.0
                while fake.stop_count == 0 and time.monotonic() < t_end:
                    time.sleep(0.005)
                seen["released_by_stop"] = fake.stop_count == 1
            return inner.observe(fMc, fMo)

    drv.camera = Hanging()
    run = run_fake(cfg, drv)
    assert seen["released_by_stop"] is True  # the Stop came while the loop was stuck
    assert run.result is not None and run.result.reason == "deadline"
    assert "watchdog" in run.result.detail
    assert run.safety_stop["stop_sent_by"] == "watchdog"
    assert run.result.timing is not None and run.result.timing["clock"] == "real"
    assert_stopped_once(run, "deadline")


def test_dry_run_on_the_fake_computes_and_logs_but_sends_nothing(tmp_path: Path) -> None:
    run = run_fake(fake_cfg(tmp_path, "dry_run=true", "loop.max_iterations=40"))
    assert run.result is not None and run.result.reason == "budget"
    assert run.fake.speed_commands == [] and run.fake.stop_count == 1
    assert any(np.any(m["qdot_applied"]) for m in run.log.topic(T_CMD))  # computed and logged
    assert run.safety_stop["dry_run"] is True


# -- signals to a real process ----------------------------------------------------------------
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_to_a_running_spjctl_stops_the_arm_once(tmp_path: Path, sig: signal.Signals) -> None:
    log, jfile = tmp_path / "run.mcap", tmp_path / "journal.jsonl"
    p = subprocess.Popen(
        [sys.executable, "-m", "spjctl", "run", "--driver", "kortex-fake", "--log", str(log),
         "--set", "loop.realtime=true", "--set", f"robot.fake.journal={jfile}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        t_end = time.monotonic() + 60.0
        while time.monotonic() < t_end:  # the log exists and the arm is moving
            moving = [x for x in journal(jfile) if x["method"] == "SendJointSpeedsCommand"
                      and any(v for _, v in x["speeds_deg"])]
            if log.exists() and len(moving) >= 3:
                break
            assert p.poll() is None, p.communicate()
            time.sleep(0.02)
        else:
            pytest.fail("the run did not start moving")
        p.send_signal(sig)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "arm stopped, log finalized" in err
    calls = [x["method"] for x in journal(jfile)]
    assert calls.count("Stop") == 1
    last_stop = max(i for i, m in enumerate(calls) if m == "Stop")
    assert "SendJointSpeedsCommand" not in calls[last_stop:]
    data = read_log(log)
    assert data.complete, data.problems
    ev = [e["data"] for e in data.topic(T_EVENT) if e["kind"] == "safety_stop"]
    assert len(ev) == 1 and ev[0]["reason"] == "interrupted" and ev[0]["stop_delivered"]
    assert ev[0]["detail"] == ("SIGTERM" if sig == signal.SIGTERM else "SIGINT (KeyboardInterrupt)")


def test_a_second_ctrl_c_during_the_stop_waits_until_it_is_done() -> None:
    """SIGINT arriving while the stop is being sent is held, then delivered after the log is written."""
    g, d, s = guard()
    g.send(np.array([0.1, 0.0, 0.0]))
    real_stop = d.stop

    def stop_interrupted() -> None:
        os.kill(os.getpid(), signal.SIGINT)  # the user presses Ctrl-C again, mid-stop
        time.sleep(0.01)
        real_stop()

    d.stop = stop_interrupted  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        with g.stopping("interrupted", "SIGINT"):
            s.event(0.0, "end", {"reason": "interrupted"})
    assert d.stops == 1
    assert [k for k, _ in s.events] == ["safety_stop", "end"]  # both written before the interrupt
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored
