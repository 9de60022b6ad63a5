"""Calibration files (ROS, OpenCV, Kalibr) and their lens models, against OpenCV's own functions.

Each sample file in tests/data/calibration/ is written the way its tool writes it; the
expected values below are transcribed from the file by hand. Undistorted points must agree
with OpenCV's ``undistortPoints`` / ``fisheye.undistortPoints`` on the same coefficients
(the file was parsed right: order, layout, model) and with the ideal pin-hole projection of
3-D points that OpenCV's ``projectPoints`` / ``fisheye.projectPoints`` distorted (the model
is undone, not merely passed through).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from cli_helpers import one_line, spjctl

from drivers.calibration import EQUIDISTANT, PLUMB_BOB, RATIONAL, load_calibration
from spjctl.config import ConfigError

DATA = Path(__file__).parent / "data" / "calibration"


def K_of(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


#: file -> (K, coefficients, model, (width, height), source), transcribed from the files.
SAMPLES = {
    "ros_plumb_bob.yaml": (K_of(615.2, 613.9, 318.4, 242.1), [-0.2412, 0.0873, 0.0012, -0.0007, -0.0141],
                           PLUMB_BOB, (640, 480), "ros"),
    "ros_rational_polynomial.yaml": (K_of(905.3, 904.8, 641.7, 362.9),
                                     [0.412, -0.118, 0.0004, -0.0009, 0.0021, 0.781, -0.062, 0.0135],
                                     RATIONAL, (1280, 720), "ros"),
    "ros_equidistant.yaml": (K_of(451.3, 450.8, 639.1, 401.6), [-0.0121, 0.0317, -0.0265, 0.0068],
                             EQUIDISTANT, (1280, 800), "ros"),
    "opencv_sample.yaml": (K_of(621.18, 619.87, 319.52, 238.11), [0.12173, -0.29118, 0.00081, -0.0013, 0.15426],
                           PLUMB_BOB, (640, 480), "opencv"),
    "opencv_fisheye.yaml": (K_of(452.10, 451.77, 640.33, 399.82), [-0.01187, 0.03091, -0.02583, 0.00654],
                            EQUIDISTANT, (1280, 800), "opencv"),
    "opencv.xml": (K_of(604.51, 603.88, 322.17, 239.04), [-0.04112, 0.0531, -0.00021, 0.00033, -0.0204],
                   PLUMB_BOB, (640, 480), "opencv"),
    "opencv.json": (K_of(911.32, 910.54, 638.77, 361.21),
                    [0.381, -0.097, 0.0003, -0.0006, 0.0018, 0.752, -0.049, 0.0112], RATIONAL, (1280, 720), "opencv"),
    "opencv_interactive.xml": (K_of(925.14, 924.61, 641.12, 358.77), [0.1072, -0.2415, 0.0006, -0.0021, 0.1104],
                               PLUMB_BOB, (1280, 720), "opencv-interactive"),
    "kalibr_radtan.yaml": (K_of(458.654, 457.296, 367.215, 248.375),
                           [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05], PLUMB_BOB, (752, 480), "kalibr"),
    "kalibr_equidistant.yaml": (K_of(380.81, 380.34, 510.29, 514.35), [-0.0141, 0.0358, -0.0312, 0.0087],
                                EQUIDISTANT, (1024, 1024), "kalibr"),
}


def grid(w: int, h: int, n: int = 9) -> np.ndarray:
    """Pixels over the whole image, its corners included."""
    u, v = np.meshgrid(np.linspace(0.0, w - 1.0, n), np.linspace(0.0, h - 1.0, n))
    return np.column_stack((u.ravel(), v.ravel()))


@pytest.mark.parametrize("name", list(SAMPLES))
def test_each_format_and_model_is_read_as_written(name: str) -> None:
    K, dist, model, size, source = SAMPLES[name]
    c = load_calibration(DATA / name)
    np.testing.assert_array_equal(c.K, K)
    np.testing.assert_array_equal(c.dist, np.array(dist))
    assert (c.model, (c.width, c.height), c.source) == (model, size, source)


@pytest.mark.parametrize("name", list(SAMPLES))
def test_undistorted_points_equal_opencv_on_the_same_coefficients(name: str) -> None:
    K, dist, model, (w, h), _ = SAMPLES[name]
    c = load_calibration(DATA / name)
    uv = grid(w, h)
    D = np.array(dist, dtype=np.float64)
    pts = uv.reshape(-1, 1, 2)
    if model == EQUIDISTANT:
        ref = cv2.fisheye.undistortPoints(pts, K, D.reshape(4, 1), P=K).reshape(-1, 2)
    else:
        ref = cv2.undistortPoints(pts, K, D, P=K).reshape(-1, 2)
    assert np.max(np.linalg.norm(c.undistort_px(uv) - ref, axis=1)) < 0.01
    # normalized coordinates are the ideal pixels through K^-1
    s = c.normalized(uv)
    back = np.column_stack((K[0, 0] * s[:, 0] + K[0, 2], K[1, 1] * s[:, 1] + K[1, 2]))
    assert np.max(np.abs(back - ref)) < 0.01


@pytest.mark.parametrize("name", list(SAMPLES))
def test_the_model_is_undone_not_passed_through(name: str) -> None:
    """3-D points distorted by OpenCV's projection come back to their pin-hole pixels."""
    K, dist, model, (w, h), _ = SAMPLES[name]
    c = load_calibration(DATA / name)
    D = np.array(dist, dtype=np.float64)
    # rays through the central 60 % of the image (where a real target is), one metre away
    uv0 = grid(w, h, 7) * 0.6 + np.array([0.2 * (w - 1), 0.2 * (h - 1)])
    xy = (uv0 - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
    obj = np.column_stack((xy, np.ones(len(xy)))).reshape(-1, 1, 3)
    if model == EQUIDISTANT:
        distorted, _ = cv2.fisheye.projectPoints(obj, np.zeros(3), np.zeros(3), K, D.reshape(4, 1))
    else:
        distorted, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K, D)
    distorted = distorted.reshape(-1, 2)
    moved = np.max(np.linalg.norm(distorted - uv0, axis=1))
    assert moved > 1.0  # the lens moves these points by pixels ...
    assert np.max(np.linalg.norm(c.undistort_px(distorted) - uv0, axis=1)) < 0.01  # ... and back


def test_a_fisheye_read_as_plumb_bob_would_be_wrong_by_tens_of_pixels() -> None:
    c = load_calibration(DATA / "ros_equidistant.yaml")
    corners = np.array([[0.0, 0.0], [1279.0, 0.0], [1279.0, 799.0], [0.0, 799.0]])
    right = c.undistort_px(corners)
    wrong = cv2.undistortPoints(corners.reshape(-1, 1, 2), c.K, c.dist, P=c.K).reshape(-1, 2)  # k1 k2 p1 p2
    assert np.min(np.linalg.norm(right - wrong, axis=1)) > 20.0


def test_unknown_lens_model_is_refused_in_one_line(tmp_path: Path) -> None:
    p = DATA / "ros_unknown_model.yaml"
    with pytest.raises(ConfigError) as e:
        load_calibration(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: camera.calibration: distortion_model: 'fov' is not a lens model")
    assert "plumb_bob, rational_polynomial, equidistant" in msg and "\n" not in msg
    r = spjctl("run", "--driver", "kortex-fake", "--no-record", "--set", "camera.kind=opencv",
               "--set", f"camera.calibration={p}")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "distortion_model: 'fov' is not a lens model" in one_line(r.stderr)


@pytest.mark.parametrize(
    ("text", "expect"),
    [
        ("cam0:\n  camera_model: omni\n  intrinsics: [1, 1, 1, 1]\n  distortion_model: radtan\n"
         "  distortion_coeffs: [0, 0, 0, 0]\n  resolution: [640, 480]\n", "cam0.camera_model: 'omni'"),
        ("cam0:\n  camera_model: pinhole\n  intrinsics: [400, 400, 320]\n  distortion_model: radtan\n"
         "  distortion_coeffs: [0, 0, 0, 0]\n  resolution: [640, 480]\n", "cam0.intrinsics: needs [fu, fv, pu, pv]"),
        ("cam0:\n  camera_model: pinhole\n  intrinsics: [400, 400, 320, 240]\n  distortion_model: fov\n"
         "  distortion_coeffs: [0.9]\n  resolution: [640, 480]\n", "distortion_model: 'fov' is not a lens model"),
        ("image_width: 640\nimage_height: 480\ncamera_matrix: [[600, 0, 320], [0, 600, 240], [0, 0, 1]]\n"
         "distortion_model: equidistant\ndistortion_coefficients: [0.1, 0.01, 0, 0, 0]\n",
         "the equidistant model takes 4 values, got 5"),
        ("image_width: 640\nimage_height: 480\ncamera_matrix: [[600, 0, 320], [0, 600, 240], [0, 0, 1]]\n"
         "distortion_model: rational_polynomial\ndistortion_coefficients: [0.1, 0.01, 0, 0, 0]\n",
         "the rational_polynomial model takes 8 or 12 or 14 values, got 5"),
        ("image_width: 640\nimage_height: 480\ncamera_matrix: [[600, 0, 320], [0, 600, 240], [0, 0, 1]]\n"
         "distortion_coefficients: [.nan, 0, 0, 0, 0]\n", "distortion_coefficients: not finite"),
        ("cameraResolution: [640]\ncameraMatrix: [[600, 0, 320], [0, 600, 240], [0, 0, 1]]\n"
         "dist_coeffs: [0, 0, 0, 0, 0]\n", "missing field(s): image_width, image_height"),
    ],
)
def test_bad_files_are_refused_naming_the_field(tmp_path: Path, text: str, expect: str) -> None:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_calibration(p)
    assert expect in str(e.value) and str(p) in str(e.value)


def test_no_distortion_is_the_identity() -> None:
    from drivers.calibration import pinhole

    c = pinhole(600.0, 601.0, 320.0, 240.0, 640, 480)
    uv = grid(640, 480)
    np.testing.assert_array_equal(c.undistort_px(uv), uv)
    np.testing.assert_allclose(c.normalized(uv)[:, 0], (uv[:, 0] - 320.0) / 600.0, rtol=0, atol=1e-15)


def test_hostile_files_end_in_one_line_quickly(tmp_path: Path) -> None:
    bomb = tmp_path / "bomb.yaml"  # billion laughs: 9 levels of 9 aliases
    lines = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
    lines += ["image_width: 640", "image_height: 480", "camera_matrix: *a8", "distortion_coefficients: *a8"]
    bomb.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match="missing field"):
        load_calibration(bomb)
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"image_width: \xff\xfe\x00 640\n")
    with pytest.raises(ConfigError, match="not an OpenCV YAML/XML/JSON file"):
        load_calibration(binary)
    big = tmp_path / "big.yaml"
    big.write_bytes(b"#" * (2 << 20))
    with pytest.raises(ConfigError, match="not a calibration file"):
        load_calibration(big)
    inf = tmp_path / "inf.yaml"
    inf.write_text("image_width: 640\nimage_height: 480\ncamera_matrix: [[.inf, 0, 320], [0, 600, 240], [0, 0, 1]]\n"
                   "distortion_coefficients: [0, 0, 0, 0, 0]\n")
    with pytest.raises(ConfigError, match="camera_matrix: not a camera matrix"):
        load_calibration(inf)
