"""Rendered camera: TinyRenderer AprilTag plate + pupil-apriltags (issue 5, SPEC section 3)."""

from __future__ import annotations

import base64
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.apriltag import TagDetector
from drivers.cameras import Intrinsics
from drivers.models import jaco2
from drivers.rendered_camera import (
    TAG_CELLS,
    RenderedCamera,
    TagScene,
    bench_render,
    tag_image,
)
from spjctl.config import ConfigError, load_config
from spjctl.driver import make_driver
from spjctl.geometry import homogeneous, inv_h, roll_error, rot_x, rot_y, rot_z, rotation_angle
from spjctl.loop import run_loop
from spjctl.record import T_IMAGE, McapRecorder, read_log
from spjctl.sink import IterationRecord, NullSink
from spjctl.target import project, square_points

PI = math.pi
JACO = "configs/jaco2_tables8_9.yaml"


def _pose(R: np.ndarray, t: tuple[float, float, float]) -> np.ndarray:
    return homogeneous(R, np.array(t, dtype=float))


def _camera(cfg_overrides: list[str], intr: Intrinsics, config: str | None = JACO) -> RenderedCamera:
    cfg = load_config(config, cfg_overrides)
    return RenderedCamera(-1, np.eye(4), intr, cfg)  # world = object frame: fMc = cMo^-1


def _truth_px(intr: Intrinsics, cMo: np.ndarray, half: float) -> np.ndarray:
    s, _ = project(cMo, square_points(half))
    return intr.to_pixels(s)


# -- the tag image and the corner order ------------------------------------------------


def test_tag_image_is_the_official_orientation() -> None:
    """pupil-apriltags gives an upright official tag's corners bottom-left, bottom-right,
    top-right, top-left; cv2.aruco's own image comes out turned 180 deg (first corner top-right)."""
    det = TagDetector()  # pupil's raw detections, freed safely (pupil-labs/apriltags#46)
    img = tag_image(cell_px=10)  # 12 x 12 cells, the black square spans pixels 20..99
    (d,) = det.detections(np.pad(img, 20, constant_values=255))
    c = np.asarray(d.corners) - 20.0 - 0.5  # pixel centres at integers
    lo, hi = 20 - 0.5, 99 + 0.5
    assert d.tag_id == 0
    assert np.abs(c - np.array([[lo, hi], [hi, hi], [hi, lo], [lo, lo]])).max() < 0.6
    aruco = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), 0, 80)
    (d2,) = det.detections(np.pad(aruco, 40, constant_values=255))
    first = np.asarray(d2.corners[0]) - 40.0
    assert first[0] > 60 and first[1] < 20  # top-right: the same tag turned 180 deg


def test_plain_render_samples_pixel_centres_of_the_pinhole_model() -> None:
    """TinyRenderer convention (hand-derived expectation): a pixel is black iff its centre
    (u, v integers) projects inside the black border. Checked along the top border row and
    the left border column, with off-centre principal point."""
    intr = Intrinsics(600.0, 610.0, 301.3, 228.7, 640, 480)
    tag = 0.096
    scene = TagScene(tag, np.eye(4))
    try:
        cMo = _pose(rot_z(0.0), (0.0071, -0.0043, 0.4123))
        gray = scene.render(inv_h(cMo), intr)
        c = _truth_px(intr, cMo, tag / 2)  # (-h,-h) top-left ... (-h,h) bottom-left
        cell = (c[1, 0] - c[0, 0]) / TAG_CELLS
        v_row = int(round(c[0, 1] + cell / 2))  # middle of the border's top cell row
        black = np.flatnonzero(gray[v_row] < 128)
        assert black.min() == math.ceil(c[0, 0]) and black.max() == math.floor(c[1, 0])
        u_col = int(round(c[0, 0] + cell / 2))
        black = np.flatnonzero(gray[:, u_col] < 128)
        assert black.min() == math.ceil(c[0, 1]) and black.max() == math.floor(c[3, 1])
    finally:
        scene.close()


# -- accuracy ---------------------------------------------------------------------------

POSES = [
    ("desired", rot_z(0.0), (0.0, 0.0, 0.384)),
    ("start 180", rot_z(PI), (0.0, 0.0, 0.561)),
    ("90 off-centre", rot_z(PI / 2), (0.03, -0.02, 0.45)),
    ("tilt 25 + 180", rot_z(PI) @ rot_y(math.radians(25)), (0.0, 0.0, 0.5)),
    ("140 tilted", rot_z(math.radians(140)) @ rot_x(math.radians(-20)), (-0.02, 0.015, 0.6)),
]


@pytest.mark.parametrize(
    "intr",
    [Intrinsics(*jaco2.INTRINSICS_640, 640, 480), Intrinsics(310.0, 305.0, 152.4, 124.6, 320, 240)],
    ids=["640x480", "320x240-off-centre"],
)
@pytest.mark.parametrize(("name", "R", "t"), POSES, ids=[p[0] for p in POSES])
def test_corners_within_1px_and_pose_within_2mm_1deg(intr: Intrinsics, name: str, R, t) -> None:
    cam = _camera([], intr)
    try:
        cMo = _pose(R, t)
        r = cam.observe(inv_h(cMo), np.eye(4))
        assert r.valid, r.reason
        truth = _truth_px(intr, cMo, 0.048)
        assert np.abs(r.corners_px - truth).max() < 1.0  # measured: < 0.1 px
        assert intr.to_pixels(r.s) == pytest.approx(r.corners_px, abs=1e-9)
        assert np.linalg.norm(r.cMo[:3, 3] - cMo[:3, 3]) < 2e-3
        assert math.degrees(rotation_angle(r.cMo[:3, :3] @ cMo[:3, :3].T)) < 1.0
        _, Z_true = project(cMo, square_points(0.048))
        assert r.Z == pytest.approx(Z_true, abs=3e-3)
        assert r.image.shape == (intr.height, intr.width) and r.image.dtype == np.uint8
    finally:
        cam.close()


def test_corner_order_survives_a_180_deg_rotation_of_the_tag() -> None:
    """Rolled by 180 deg each feature is still its own model point (so s = -s* for a centred
    tag), and the pose gives delta = 180 deg: what roll-first mode needs."""
    intr = Intrinsics(*jaco2.INTRINSICS_640, 640, 480)
    cam = _camera([], intr)
    try:
        up = cam.observe(inv_h(_pose(rot_z(0.0), (0, 0, 0.5))), np.eye(4))
        cMo = _pose(rot_z(PI), (0, 0, 0.5))
        turned = cam.observe(inv_h(cMo), np.eye(4))
        assert turned.valid and up.valid
        assert np.abs(turned.corners_px - _truth_px(intr, cMo, 0.048)).max() < 1.0
        assert turned.s == pytest.approx(-up.s, abs=2.0 / intr.px)
        cdMo = _pose(np.eye(3), (0, 0, 0.384))
        assert abs(math.degrees(roll_error(cdMo, turned.cMo))) == pytest.approx(180.0, abs=1.0)
        assert math.degrees(roll_error(cdMo, up.cMo)) == pytest.approx(0.0, abs=1.0)
    finally:
        cam.close()


def test_pose_source_truth() -> None:
    intr = Intrinsics(*jaco2.INTRINSICS_640, 640, 480)
    cam = _camera(["camera.pose_source=truth"], intr)
    try:
        cMo = _pose(rot_z(0.3), (0.01, 0.0, 0.45))
        r = cam.observe(inv_h(cMo), np.eye(4))
        assert np.abs(r.cMo - cMo).max() < 1e-12
    finally:
        cam.close()


# -- named conditions ---------------------------------------------------------------------


def test_frame_without_the_tag_is_tag_not_found() -> None:
    intr = Intrinsics(*jaco2.INTRINSICS_640, 640, 480)
    cam = _camera([], intr)
    try:
        for cMo in (_pose(np.eye(3), (2.0, 0.0, 0.5)), _pose(rot_y(PI), (0.0, 0.0, 0.5))):  # aside; from behind
            r = cam.observe(inv_h(cMo), np.eye(4))
            assert (r.valid, r.reason) == (False, "tag_not_found")
            assert r.cMo is None and np.all(np.isnan(r.s)) and r.image is not None
    finally:
        cam.close()


def test_low_decision_margin_is_named() -> None:
    intr = Intrinsics(*jaco2.INTRINSICS_640, 640, 480)
    cam = _camera(["camera.min_decision_margin=1000"], intr)
    try:
        r = cam.observe(inv_h(_pose(np.eye(3), (0, 0, 0.5))), np.eye(4))
        assert (r.valid, r.reason) == (False, "tag_low_margin")
        assert r.corners_px is not None  # still drawn on the logged frame
    finally:
        cam.close()


def test_two_copies_of_the_tag_are_ambiguous() -> None:
    tag = tag_image(cell_px=8)
    frame = np.full((240, 400), 255, dtype=np.uint8)
    frame[60 : 60 + tag.shape[0], 20 : 20 + tag.shape[1]] = tag
    frame[60 : 60 + tag.shape[0], 220 : 220 + tag.shape[1]] = tag
    assert TagDetector(30.0, tag_id=0).detect(frame).reason == "tag_ambiguous"
    assert TagDetector(30.0, tag_id=0).detect(frame[:, :200].copy()).reason == ""


class _Records(NullSink):
    def __init__(self) -> None:
        self.recs: list[IterationRecord] = []

    def iteration(self, rec: IterationRecord) -> None:
        self.recs.append(rec)


@pytest.mark.parametrize("hold", [0, 3])
def test_lost_tag_holds_then_stops_with_lost_target(hold: int) -> None:
    """The target 2 m to the side: every frame is tag_not_found; the loop sends zero for
    hold_frames frames and stops with lost_target at the next one, the arm never moved."""
    cfg = load_config(
        None,
        [
            "camera.kind=rendered",
            "record.enabled=false",
            "scenario.translation=[2.0, 0, 0]",
            f"camera.hold_frames={hold}",
        ],
    )
    drv = make_driver(cfg)
    sink = _Records()
    try:
        q0 = drv.q.copy()
        res = run_loop(cfg, drv, sink)
        q1 = drv.q.copy()
    finally:
        drv.close()
    assert res.reason == "lost_target"
    assert "tag_not_found" in res.detail
    assert len(sink.recs) == hold + 1
    assert all(r.out is None and not r.obs.valid and np.all(r.applied == 0) for r in sink.recs)
    assert np.array_equal(q0, q1)


# -- closed loop ----------------------------------------------------------------------------


class _Speeds(NullSink):
    def __init__(self) -> None:
        self.applied: list[np.ndarray] = []

    def iteration(self, rec: IterationRecord) -> None:
        self.applied.append(rec.applied.copy())


def _run(config: str | None, overrides: list[str]) -> tuple:
    cfg = load_config(config, ["record.enabled=false", *overrides])
    drv = make_driver(cfg)
    sink = _Speeds()
    try:
        res = run_loop(cfg, drv, sink)
    finally:
        drv.close()
    return res, np.array(sink.applied)


def test_tables_8_9_converge_with_the_rendered_camera() -> None:
    res, applied = _run(JACO, [])
    m = res.metrics
    assert res.reason == "converged", res.detail
    assert m.iterations < 250 and 90 < m.rfm_iterations < 130  # measured 161 (111)
    assert np.all(np.max(np.abs(applied), axis=0) <= jaco2.SPEED_LIMIT * (1 + 1e-12))
    assert m.retreat_m < 1e-3 and m.advance_m < 1e-3  # depth stays within [0.384, 0.561] m
    assert m.final_translation_mm < 2.0 and m.final_rotation_deg < 0.5


def test_viper850_180_converges_rendered_as_analytic() -> None:
    threshold = ["loop.threshold=1e-3"]
    r_rend, _ = _run(None, ["camera.kind=rendered", *threshold])
    r_ana, _ = _run(None, ["camera.kind=analytic", *threshold])
    assert r_rend.reason == r_ana.reason == "converged"
    assert abs(r_rend.metrics.iterations - r_ana.metrics.iterations) <= 10  # measured 141 vs 139
    assert abs(r_rend.metrics.rfm_iterations - r_ana.metrics.rfm_iterations) <= 2


# -- the log --------------------------------------------------------------------------------


def test_logged_frames_are_raw_jpeg_and_the_detected_corners_annotations(tmp_path: Path) -> None:
    """Issue 11.3: the frame is kept raw (nothing burnt in); the detected corners go to
    /camera/annotations at their pixels, drawn by the viewer."""
    cfg = load_config(JACO, ["loop.max_iterations=11", "record.image_every=5"])
    drv = make_driver(cfg)
    log = tmp_path / "run.mcap"
    corners: list[np.ndarray] = []

    class Tap(McapRecorder):
        def iteration(self, rec: IterationRecord) -> None:
            if rec.k % 5 == 0:
                corners.append(rec.obs.corners_px.copy())
            super().iteration(rec)

    try:
        with Tap(log, cfg, drv.info) as rec:
            run_loop(cfg, drv, rec)
    finally:
        drv.close()
    data = read_log(log)
    frames, annots = data.topic(T_IMAGE), data.topic("/camera/annotations")
    assert len(frames) == len(annots) == 3  # k = 0, 5, 10
    for msg, a, c in zip(frames, annots, corners, strict=True):
        assert msg["format"] == "jpeg"
        img = cv2.imdecode(np.frombuffer(base64.b64decode(msg["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
        assert img.shape == (480, 640)  # the raw grey frame: no colour drawn on it
        red = [p for p in a["points"] if p["type"] == 1 and p["outline_color"]["r"] == 1.0]
        assert len(red) == 1
        np.testing.assert_allclose([(p["x"], p["y"]) for p in red[0]["points"]], c, atol=1e-9)


# -- config and speed -------------------------------------------------------------------------


def test_tag_size_follows_the_target_and_must_agree() -> None:
    assert load_config(JACO).camera.tag_size == pytest.approx(0.096)
    assert load_config(None, ["camera.kind=rendered"]).camera.tag_size == pytest.approx(0.09)
    with pytest.raises(ConfigError, match=r"camera\.tag_size"):
        load_config(JACO, ["camera.tag_size=0.1"])


def test_the_arm_is_not_in_the_cameras_scene() -> None:
    """The camera's client holds the plate only (one body); the bench can add the arm."""
    intr = Intrinsics(*jaco2.INTRINSICS_640, 640, 480)
    cam = _camera([], intr)
    try:
        from drivers._pybullet import pb

        assert pb.getNumBodies(physicsClientId=cam.scene.client) == 1
    finally:
        cam.close()
    times = bench_render(320, 240, frames=2)
    assert set(times) == {"render_ms", "detect_ms"}
