"""The Gen3 vision module as the camera: colour stream through OpenCV, intrinsics from VisionConfig."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from kortex_helpers import fake_cfg, tag_video

from drivers.kortex import adapter
from drivers.kortex import fake as kf
from drivers.models import get_model
from spjctl.config import ConfigError
from spjctl.geometry import homogeneous, rot_z
from spjctl.rate import SimClock
from spjctl.target import Target, project

GEN3 = get_model("gen3")


def test_intrinsics_come_from_the_arms_vision_config_service(tmp_path: Path) -> None:
    fx, fy, cx, cy = GEN3.intrinsics_640  # what the fake's vision module reports
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    poses = [homogeneous(rot_z(math.radians(170 + 5 * i)), np.array([0.0, 0.01, 0.45])) for i in range(3)]
    video = tag_video(tmp_path / "tag.avi", K, poses)
    cfg = fake_cfg(tmp_path, "camera.kind=opencv", f"camera.device={video}", "target.half_size=0.048")  # no calib
    drv = kf.make_kortex_fake(cfg)
    try:
        calib = drv.camera.calib
        assert calib.source == "VisionConfig" and (calib.width, calib.height) == (640, 480)
        # protobuf float fields: the float32 of Kinova's default calibration
        np.testing.assert_array_equal(calib.K, np.float32(K).astype(np.float64))
        assert [r["method"] for r in drv.fake.record[-2:]] == ["ReadAllDevices", "GetIntrinsicParameters"]
        for cMo in poses:
            obs = drv.read()
            assert obs.valid, obs.reason
            s_true, _ = project(cMo, Target(cfg).points_o)
            assert np.max(np.abs(obs.s - s_true)) * fx < 1.5  # through MJPEG
    finally:
        drv.close()


def test_an_arm_without_a_vision_module_and_no_calibration_is_named(tmp_path: Path) -> None:
    cfg = fake_cfg(tmp_path, "camera.kind=opencv", "camera.device=none.avi")
    clock = SimClock()
    model = adapter.kortex_model(cfg)
    arm = kf.make_fake_arm(cfg, clock, model)
    arm.vision = None
    net = kf.FakeNetwork(clock)
    net.add(cfg.robot.fake.ip, arm)
    with pytest.raises(ConfigError) as e:
        adapter.KortexDriver(cfg, kf.make_api(net), clock, "opencv", model, fake=arm)
    assert str(e.value).startswith("camera.calibration: needed for camera.kind opencv: the arm at 192.168.1.10:10000")
    assert "0 vision modules registered" in str(e.value)
    assert arm.record[-1]["method"] == "CloseSession"  # the session was closed on the way out


def test_the_vision_stream_that_cannot_be_opened_is_one_clear_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    # make_kortex as it is, with the fake standing in for kortex_api: the camera defaults to the
    # vision module's stream rtsp://<robot.ip>/color, here on a host where nothing serves RTSP.
    cfg = fake_cfg(tmp_path, "driver=kortex", "robot.ip=127.0.0.1", "robot.fake.ip=127.0.0.1")
    clock = SimClock()
    model = adapter.kortex_model(cfg)
    arm = kf.make_fake_arm(cfg, clock, model)
    net = kf.FakeNetwork(clock)
    net.add("127.0.0.1", arm)
    monkeypatch.setattr(adapter, "load_kortex_api", lambda: kf.make_api(net))
    monkeypatch.setattr(adapter, "MonotonicClock", lambda: clock)
    capfd.readouterr()
    with pytest.raises(ConfigError) as e:
        adapter.make_kortex(cfg)
    msg = str(e.value)
    assert msg.startswith("camera.device: cannot open the Gen3 vision module's colour stream rtsp://127.0.0.1/color")
    assert "\n" not in msg
    assert capfd.readouterr().err == ""  # FFmpeg's own complaint is not on stderr
    assert arm.record[-1]["method"] == "CloseSession"
