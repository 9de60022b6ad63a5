"""camera.fov: enforce — the analytic camera loses a target with a point off the image."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.cameras import AnalyticCamera, Intrinsics
from spjctl.config import ConfigError, load_config
from spjctl.driver import make_driver
from spjctl.geometry import translation
from spjctl.loop import run_loop

INTR = Intrinsics(868.0, 869.0, 320.0, 240.0, 640, 480)


def _camera_seeing_u(u: float, fov: str) -> AnalyticCamera:
    """One model point at depth 1 m that projects to pixel column u (row v0)."""
    x = (u - INTR.u0) / INTR.px
    return AnalyticCamera(np.array([[x, 0.0, 0.0]]), INTR, pose_source="truth", fov=fov)


def test_pixel_bounds_are_half_open() -> None:
    fMo = translation(0.0, 0.0, 1.0)
    # u = 0 is the first pixel column, u = width lies past the last one.
    assert _camera_seeing_u(0.0, "enforce").observe(np.eye(4), fMo).valid
    assert _camera_seeing_u(639.999, "enforce").observe(np.eye(4), fMo).valid
    for u in (640.0, -1e-6, 5000.0):
        r = _camera_seeing_u(u, "enforce").observe(np.eye(4), fMo)
        assert not r.valid and r.reason == "out_of_fov"
        assert _camera_seeing_u(u, "ignore").observe(np.eye(4), fMo).valid


def _run(*sets: str):
    cfg = load_config(None, ["record.enabled=false", "loop.max_iterations=20", *sets])
    d = make_driver(cfg)
    try:
        return run_loop(cfg, d)
    finally:
        d.close()


def test_target_starting_off_image_is_lost_only_when_enforced() -> None:
    # The target 0.4 m to the side at 1 m: its points project at u ~ 650-730 px (> 640).
    start = ["scenario.roll_deg=0", "scenario.translation=[0.4, 0.0, 0.0]"]
    lost = _run(*start, "camera.fov=enforce")
    assert lost.reason == "lost_target" and "out_of_fov" in lost.detail
    seen = _run(*start)  # default: unbounded image plane, as before
    assert seen.reason != "lost_target"


def test_bad_fov_value_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"camera\.fov"):
        load_config(None, ["camera.fov=sometimes"])
