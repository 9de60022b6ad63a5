"""Depth source (camera.depth), injected errors (inject.*) and the settled outcome (issue 13).

Expected values are derived by hand from the pin-hole model and the config, not
from the code under test.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import orjson
import pytest
from cli_helpers import one_line, spjctl

from drivers.inject import FRAME_DROPPED, axis_angle, believed_eMc
from spjctl.config import ConfigError, load_config
from spjctl.driver import make_driver
from spjctl.geometry import inv_h, rotation_angle
from spjctl.loop import run_loop, settle_threshold

PX, PY, U0, V0 = 868.0, 869.0, 320.0, 240.0  # Viper850 camera at 640x480 (drivers/models/viper850.py)
H = 0.045  # target half size, desired depth 1 m: s* = (+-0.045, +-0.045)


def driver(*sets: str):
    return make_driver(load_config(None, list(sets)))


def read(*sets: str):
    d = driver(*sets)
    try:
        return d.read(), d.info
    finally:
        d.close()


def test_axis_angle_is_rodrigues() -> None:
    np.testing.assert_allclose(axis_angle(np.array([0.0, 0.0, 1.0]), math.pi / 2), [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
                               atol=1e-15)
    R = axis_angle(np.array([1.0, 1.0, 1.0]) / math.sqrt(3), 2 * math.pi / 3)  # cycles the axes
    np.testing.assert_allclose(R, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-15)


def test_hand_eye_error_has_the_configured_size_and_is_seeded() -> None:
    eMc = np.eye(4)
    eMc[:3, 3] = (0.1, 0.0, 0.05)
    M, axis, direction = believed_eMc(eMc, 3.0, 10.0, seed=7)
    dM = inv_h(eMc) @ M
    assert math.degrees(rotation_angle(dM[:3, :3])) == pytest.approx(3.0, abs=1e-12)
    assert np.linalg.norm(dM[:3, 3]) == pytest.approx(0.010, abs=1e-15)
    assert np.linalg.norm(axis) == pytest.approx(1.0) and np.linalg.norm(direction) == pytest.approx(1.0)
    np.testing.assert_array_equal(M, believed_eMc(eMc, 3.0, 10.0, seed=7)[0])  # the seed decides
    assert not np.array_equal(M, believed_eMc(eMc, 3.0, 10.0, seed=8)[0])


def test_depth_sources_at_the_start() -> None:
    # Default start: 180 deg about the optical axis at 1 m, so every true depth is 1 m.
    obs, _ = read()
    np.testing.assert_allclose(obs.Z, 1.0, atol=1e-12)
    obs, _ = read("camera.depth=estimated")  # from the PnP pose of exact points
    np.testing.assert_allclose(obs.Z, 1.0, atol=1e-9)
    obs, _ = read("camera.depth=desired", "scenario.translation=[0, 0, 0.3]")  # true depth 1.3, Z* 1
    np.testing.assert_array_equal(obs.Z, [1.0, 1.0, 1.0, 1.0])
    obs, _ = read("inject.depth_scale=0.5", "scenario.translation=[0, 0, 0.3]")
    np.testing.assert_allclose(obs.Z, 0.65, atol=1e-12)
    obs, _ = read("camera.depth=estimated", "inject.depth_scale=1.5", "scenario.tilt_deg=20")
    # Tilted 20 deg about the target's y axis (Ry: z' = -x sin + z cos): a point at x sits at
    # 1 - x sin(20 deg), with x = -h, h, h, -h in the target's order.
    z = 1.0 - H * math.sin(math.radians(20.0)) * np.array([-1.0, 1.0, 1.0, -1.0])
    np.testing.assert_allclose(obs.Z, 1.5 * z, atol=1e-8)


def test_intrinsics_error_normalizes_true_pixels_with_the_believed_k() -> None:
    # At 180 deg the point (-h, -h) of the target is seen at (+h, +h): u = PX h + U0.
    obs, info = read("inject.fx=0.1", "inject.cy=8")
    x_true = np.array([H, -H, -H, H])
    y_true = np.array([H, H, -H, -H])
    np.testing.assert_allclose(obs.s[:, 0], (PX * x_true) / (1.1 * PX), atol=1e-12)
    np.testing.assert_allclose(obs.s[:, 1], (PY * y_true - 8.0) / PY, atol=1e-12)
    # s* is taught: what this camera reports at the desired pose (target point order).
    np.testing.assert_allclose(info.s_star[:, 0], PX * np.array([-H, H, H, -H]) / (1.1 * PX), atol=1e-12)
    np.testing.assert_allclose(info.s_star[:, 1], (PY * np.array([-H, -H, H, H]) - 8.0) / PY, atol=1e-12)
    assert info.injected["intrinsics_believed"] == pytest.approx([1.1 * PX, PY, U0, V0 + 8.0])


def test_latency_delays_the_camera_not_the_joints() -> None:
    qdot = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5])
    plain, late = driver(), driver("inject.latency_frames=2")
    try:
        seen, got = [], []
        for _ in range(5):
            a, b = plain.read(), late.read()
            seen.append(a.s.copy())
            got.append(b.s.copy())
            np.testing.assert_array_equal(a.q, b.q)  # joint state is current
            plain.write(qdot)
            late.write(qdot)
        for k in range(5):
            np.testing.assert_array_equal(got[k], seen[max(0, k - 2)])  # 2 frames old (the first before)
    finally:
        plain.close()
        late.close()


def test_dropped_frames_are_seeded_and_named() -> None:
    def drops(seed: int) -> list[int]:
        d = driver("inject.drop_rate=0.3", f"seed={seed}")
        try:
            return [k for k in range(400) if d.read().reason == FRAME_DROPPED]
        finally:
            d.close()

    a = drops(3)
    assert a == drops(3)
    assert a != drops(4)
    assert 0.3 * 400 - 4 * math.sqrt(400 * 0.21) < len(a) < 0.3 * 400 + 4 * math.sqrt(400 * 0.21)


def test_injected_errors_are_recorded_and_replay_exactly(tmp_path: Path) -> None:
    log = tmp_path / "inj.mcap"
    sets = ["inject.fx=0.05", "inject.eMc_rot_deg=3", "inject.eMc_trans_mm=10", "inject.latency_frames=1",
            "inject.drop_rate=0.05", "camera.depth=estimated", "inject.depth_scale=0.8", "seed=5"]
    r = spjctl("run", "--log", str(log), "-q", *(a for s in sets for a in ("--set", s)))
    assert r.returncode in (0, 1), r.stderr  # whatever the outcome, the log must replay
    from spjctl.record import read_log

    meta = read_log(log, set()).metadata["driver_info"]
    inj = orjson.loads(meta["injected"])
    assert inj["depth"] == "estimated" and inj["depth_scale"] == 0.8 and inj["latency_frames"] == 1
    M_true = np.array(inj["eMc_true"]).reshape(4, 4)
    M = np.array(inj["eMc_believed"]).reshape(4, 4)
    assert math.degrees(rotation_angle((inv_h(M_true) @ M)[:3, :3])) == pytest.approx(3.0, abs=1e-9)
    np.testing.assert_array_equal(np.array(orjson.loads(meta["eMc"])).reshape(4, 4), M)  # what the law used
    r = spjctl("replay", str(log))
    assert r.returncode == 0, r.stdout + r.stderr


def test_config_errors_are_one_line() -> None:
    with pytest.raises(ConfigError, match=r"inject\.drop_rate"):
        load_config(None, ["inject.drop_rate=1.0"])
    with pytest.raises(ConfigError, match=r"inject\.depth_scale"):
        load_config(None, ["inject.depth_scale=-1"])
    with pytest.raises(ConfigError, match=r"inject\.latency_frames"):
        load_config(None, ["inject.latency_frames=-1"])
    with pytest.raises(ConfigError, match="OpenCV camera has no true depth"):
        load_config(None, ["camera.kind=opencv", "camera.depth=true"])
    r = spjctl("run", "-q", "--no-record", "--driver", "kortex-fake", "--set", "inject.fx=0.1")
    assert r.returncode == 2
    assert "inject: errors are injected into the simulator drivers only" in one_line(r.stderr)


def test_settle_threshold_is_the_noise_floor() -> None:
    cfg = load_config(None, ["camera.noise_px=0.5"])
    _, info = read("camera.noise_px=0.5")
    floor = 0.5 * math.sqrt(4 * (1 / PX**2 + 1 / PY**2))  # RMS |e|_2 of 0.5 px on 4 points
    assert info.feature_noise == pytest.approx(floor, rel=1e-12)
    assert floor == pytest.approx(1.628e-3, abs=1e-6)  # the "~1.6e-3 at 0.5 px"
    assert settle_threshold(cfg, info.feature_noise) == pytest.approx(2.0 * floor)
    _, info = read()
    assert info.feature_noise is None  # no noise model: never settles, converges


@pytest.mark.parametrize("noise", [0.25, 1.0])
def test_noisy_run_settles_instead_of_running_out_of_budget(noise: float) -> None:
    cfg = load_config(None, [f"camera.noise_px={noise}", "loop.max_iterations=600"])
    d = make_driver(cfg)
    try:
        r = run_loop(cfg, d)
    finally:
        d.close()
    assert r.reason == "settled" and r.succeeded and not r.converged
    assert r.metrics.final_error_norm < 2.0 * noise * math.sqrt(4 * (1 / PX**2 + 1 / PY**2))
    assert r.metrics.final_translation_mm < 10.0


def test_settled_run_exits_zero() -> None:
    r = spjctl("run", "-q", "--no-record", "--set", "camera.noise_px=0.5")
    assert r.returncode == 0, r.stderr
