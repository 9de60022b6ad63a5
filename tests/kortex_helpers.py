"""Helpers for the Kortex, safety and OpenCV-camera tests (not a test module)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spjctl.config import RunConfig, load_config
from spjctl.loop import RunResult, run_loop
from spjctl.record import T_EVENT, LogData, McapRecorder, read_log


def fake_cfg(tmp_path: Path, *sets: str) -> RunConfig:
    return load_config(None, ["driver=kortex-fake", f"record.path={tmp_path / 'run.mcap'}", *sets])


@dataclass
class FakeRun:
    result: RunResult | None
    error: BaseException | None
    driver: Any
    log: LogData

    @property
    def fake(self) -> Any:
        return self.driver.fake

    def events(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.log.topic(T_EVENT) if e.get("kind") == kind]

    @property
    def safety_stop(self) -> dict[str, Any]:
        ev = self.events("safety_stop")
        assert len(ev) == 1, ev  # recorded exactly once
        return ev[0]["data"]


def run_fake(cfg: RunConfig, driver: Any = None) -> FakeRun:
    """One recorded run on the fake; exceptions are kept, the log is read back."""
    from drivers.kortex.fake import make_kortex_fake

    drv = driver if driver is not None else make_kortex_fake(cfg)
    path = Path(cfg.record.path or "run.mcap")
    result, error = None, None
    try:
        with McapRecorder(path, cfg, drv.info) as rec:
            result = run_loop(cfg, drv, rec)
    except BaseException as exc:  # the test inspects it
        error = exc
    finally:
        drv.close()
    return FakeRun(result, error, drv, read_log(path))


def assert_stopped_once(run: FakeRun, reason: str) -> None:
    """Stop() reached the arm exactly once, after every speed command, and the log says why."""
    fake = run.fake
    assert fake.stop_count == 1, [r["method"] for r in fake.record]
    methods = [r["method"] for r in fake.record if r["method"] in ("Stop", "SendJointSpeedsCommand")]
    assert methods[-1] == "Stop"  # nothing was sent after the stop
    assert run.log.complete, run.log.problems
    ss = run.safety_stop
    assert ss["reason"] == reason and ss["stop_delivered"] is True
    end = run.events("end")
    assert len(end) == 1 and end[0]["data"]["reason"] == reason
    timing = run.events("timing")  # the fixed-rate loop's statistics are logged too
    assert len(timing) == 1 and timing[0]["data"]["dt"] == run.log.config["loop"]["dt"]


def journal(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:  # a line being written
            break
    return out


def wire_deg(rec: dict[str, Any]) -> np.ndarray:
    """Speeds of one recorded SendJointSpeedsCommand, ordered by joint identifier (deg/s)."""
    pairs = sorted(rec["speeds_deg"])
    return np.array([v for _, v in pairs])


DEG = 180.0 / math.pi


def tag_video(path: Path, K: np.ndarray, poses: list[np.ndarray]) -> Path:
    """An MJPEG file of the rendered AprilTag (0.096 m) at each pose, 640x480 grey, as the camera sees it."""
    import cv2

    from drivers.apriltag import synth_frame

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (640, 480), False)
    for cMo in poses:
        w.write(synth_frame(cMo, K, None, 640, 480, 0.096))
    w.release()
    return path
