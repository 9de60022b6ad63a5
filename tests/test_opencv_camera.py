"""The OpenCV camera: calibration files, devices, AprilTag features on synthetic and recorded frames."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from cli_helpers import one_line, spjctl

from drivers.apriltag import TagDetector, official_tag_image, synth_frame, tag_features
from drivers.opencv_camera import OpenCvCamera, load_calibration
from spjctl.config import ConfigError, load_config
from spjctl.geometry import homogeneous, rot_x, rot_y, rot_z
from spjctl.target import Target, project, square_points

ROOT = Path(__file__).parent.parent
K = np.array([[615.0, 0.0, 320.0], [0.0, 612.0, 241.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.25, 0.08, 0.001, -0.0005, 0.0])
TAG = 0.096


def write_opencv_calib(path: Path, K: np.ndarray = K, dist: np.ndarray = DIST) -> Path:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", dist.reshape(1, -1))
    fs.release()
    return path




# -- calibration files ---------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["opencv.yaml", "opencv.json", "ros.yaml", "plain.json"])
def test_calibration_formats(tmp_path: Path, kind: str) -> None:
    p = tmp_path / kind
    if kind.startswith("opencv"):
        write_opencv_calib(p)
    elif kind == "ros.yaml":  # ROS camera_info style: {rows, cols, data}, no OpenCV tags
        p.write_text(
            "image_width: 640\nimage_height: 480\n"
            f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {K.ravel().tolist()}\n"
            f"distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: {DIST.tolist()}\n"
        )
    else:  # aliases and nested lists
        p.write_text(json.dumps({"K": K.tolist(), "D": DIST.tolist(), "width": 640, "height": 480}))
    c = load_calibration(p)
    np.testing.assert_array_equal(c.K, K)
    np.testing.assert_array_equal(c.dist, DIST)
    assert (c.width, c.height) == (640, 480)


def test_calibration_missing_fields_are_named(tmp_path: Path) -> None:
    p = tmp_path / "partial.yaml"
    p.write_text("image_width: 640\ncamera_matrix: [[600, 0, 320], [0, 600, 240], [0, 0, 1]]\n")
    with pytest.raises(ConfigError) as e:
        load_calibration(p)
    assert str(e.value) == f"{p}: camera.calibration: missing field(s): distortion_coefficients, image_height"
    r = spjctl("run", "--driver", "kortex-fake", "--no-record", "--set", "camera.kind=opencv",
               "--set", f"camera.calibration={p}")
    assert r.returncode == 2
    line = one_line(r.stderr)
    assert "missing field(s): distortion_coefficients, image_height" in line and str(p) in line


def test_calibration_bad_values_and_files(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    write_opencv_calib(p, dist=np.zeros(3))
    with pytest.raises(ConfigError, match="distortion_coefficients: needs 4, 5, 8, 12 or 14 values, got 3"):
        load_calibration(p)
    with pytest.raises(ConfigError, match="no such file"):
        load_calibration(tmp_path / "nope.yaml")
    g = tmp_path / "garbage.yaml"
    g.write_text("camera_matrix: [1, 2\n  foo: }")
    with pytest.raises(ConfigError, match="not an OpenCV YAML/XML/JSON file"):
        load_calibration(g)


# -- devices -----------------------------------------------------------------------------------
def test_camera_index_that_does_not_exist_says_so() -> None:
    r = spjctl("run", "--driver", "kortex-fake", "--no-record", "--set", "camera.kind=opencv",
               "--set", "camera.px=600", "--set", "camera.py=600", "--set", "camera.u0=320",
               "--set", "camera.v0=240", "--set", "camera.device=9")
    assert r.returncode == 2
    assert "camera.device: no camera at index 9" in one_line(r.stderr)


def test_missing_video_file_and_missing_intrinsics(tmp_path: Path) -> None:
    cfg = load_config(None, ["camera.kind=opencv", f"camera.device={tmp_path / 'none.avi'}",
                             "camera.px=600", "camera.py=600", "camera.u0=320", "camera.v0=240"])
    with pytest.raises(ConfigError, match="no such video file"):
        OpenCvCamera(cfg, Target(cfg).points_o)
    cfg = load_config(None, ["camera.kind=opencv", "camera.px=600"])
    with pytest.raises(ConfigError, match=r"camera.calibration: needed .* camera.py, camera.u0, camera.v0"):
        OpenCvCamera(cfg, Target(cfg).points_o)


# -- AprilTag features ------------------------------------------------------------------------------
POSES = {
    "upright": homogeneous(np.eye(3), np.array([0.0, 0.0, 0.40])),
    "rolled 30 + tilted": homogeneous(rot_z(math.radians(30)) @ rot_y(math.radians(20)), np.array([0.03, -0.02, 0.45])),
    "rolled 180": homogeneous(rot_z(math.pi) @ rot_x(math.radians(10)), np.array([-0.02, 0.01, 0.50])),
}


@pytest.mark.parametrize("name", list(POSES))
@pytest.mark.parametrize("dist", [None, DIST], ids=["pinhole", "distorted"])
def test_features_of_a_synthetic_tag_match_its_pose(name: str, dist: np.ndarray | None) -> None:
    cMo = POSES[name]
    frame = synth_frame(cMo, K, dist, 640, 480, TAG, tag_id=0)
    det = TagDetector().detect(frame)
    assert det.ok and det.tag_id == 0
    pts = square_points(TAG / 2)
    s, Z, cMo_est = tag_features(det.corners_px, pts, K, dist)
    s_true, Z_true = project(cMo, pts)
    # corner order: detected point i is model point i ((-h,-h), (h,-h), (h,h), (-h,h)), to < 1 px
    assert np.max(np.abs(s - s_true)) * 615.0 < 1.0
    assert cMo_est is not None
    assert np.linalg.norm(cMo_est[:3, 3] - cMo[:3, 3]) < 3e-3
    R_err = cMo_est[:3, :3].T @ cMo[:3, :3]
    assert abs(math.degrees(math.atan2(R_err[1, 0], R_err[0, 0]))) < 0.5  # roll about the optical axis
    if name == "upright":
        # Fronto-parallel planar target: the tilt is ill-conditioned (PnP's two-fold ambiguity);
        # 0.33 px of corner error gave a 6 deg tilt and 7 mm of depth spread (measured).
        assert np.max(np.abs(Z - Z_true)) < 1e-2
    else:
        assert np.max(np.abs(Z - Z_true)) < 3e-3
        assert math.degrees(math.acos(min(1.0, (np.trace(R_err) - 1) / 2))) < 1.5


def test_upright_tag_at_the_desired_pose_gives_s_star() -> None:
    cfg = load_config(None, ["target.half_size=0.048", "target.desired_depth=0.4"])
    t = Target(cfg)
    det = TagDetector().detect(synth_frame(t.cdMo, K, None, 640, 480, TAG))
    s, _, _ = tag_features(det.corners_px, t.points_o, K, None)
    assert np.max(np.abs(s - t.s_star)) * 615.0 < 0.5
    assert s[0, 0] < 0 and s[0, 1] < 0  # (-h, -h): upper left of the image


def test_opencv_aruco_image_is_the_official_tag_turned_180() -> None:
    """cv2.aruco's DICT_APRILTAG_36h11 image, pasted unrotated, reads as the tag rolled 180 deg."""
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    raw = cv2.aruco.generateImageMarker(d, 0, 160)
    canvas = np.full((480, 640), 255, np.uint8)
    canvas[160:320, 240:400] = raw
    official = np.full((480, 640), 255, np.uint8)
    official[160:320, 240:400] = official_tag_image(0, 20, quiet_cells=0)
    c_raw = TagDetector().detect(canvas).corners_px
    c_off = TagDetector().detect(official).corners_px
    np.testing.assert_allclose(c_raw, np.roll(c_off, 2, axis=0), atol=0.6)  # 2 corners = 180 deg
    assert c_off[0, 0] < 260 and c_off[0, 1] < 180  # official: (-h, -h) is the upper-left corner


# -- the camera on a recorded video ---------------------------------------------------------------
def test_recorded_video_drives_the_camera_then_reports_no_frame(tmp_path: Path) -> None:
    video = tmp_path / "tag.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25, (640, 480), False)
    poses = [homogeneous(rot_z(math.radians(150 + 10 * i)), np.array([0.0, 0.01, 0.45])) for i in range(4)]
    for cMo in poses:
        w.write(synth_frame(cMo, K, DIST, 640, 480, TAG))
    w.write(np.full((480, 640), 255, np.uint8))  # a frame without the tag
    w.release()
    calib = write_opencv_calib(tmp_path / "calib.yaml")
    cfg = load_config(None, ["camera.kind=opencv", f"camera.device={video}", f"camera.calibration={calib}",
                             "target.half_size=0.048"])
    cam = OpenCvCamera(cfg, Target(cfg).points_o)
    try:
        for cMo in poses:
            r = cam.observe()
            assert r.valid, r.reason
            s_true, _ = project(cMo, Target(cfg).points_o)
            assert np.max(np.abs(r.s - s_true)) * 615.0 < 1.5  # through MJPEG compression
            assert r.corners_px is not None and r.image is not None
        assert cam.observe().reason == "tag_not_found"
        r = cam.observe()
        assert not r.valid and r.reason == "no_frame"
    finally:
        cam.close()


def test_frame_size_must_match_the_calibration(tmp_path: Path) -> None:
    video = tmp_path / "small.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25, (320, 240), False)
    w.write(np.full((240, 320), 255, np.uint8))
    w.release()
    calib = write_opencv_calib(tmp_path / "calib.yaml")
    cfg = load_config(None, ["camera.kind=opencv", f"camera.device={video}", f"camera.calibration={calib}",
                             "target.half_size=0.048"])
    cam = OpenCvCamera(cfg, Target(cfg).points_o)
    r = cam.observe()
    cam.close()
    assert not r.valid and r.reason == "frame_size 320x240 differs from the calibration's 640x480"
