"""drivers.apriltag: the one AprilTag detection module (corner order, named reasons, SQPnP pose, safe freeing)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import drivers.apriltag as at
from drivers.apriltag import (
    TagDetection,
    TagDetector,
    normalized,
    official_tag_image,
    synth_frame,
    tag_pose,
    tag_reading,
    to_target_order,
)
from drivers.cameras import solve_pnp
from spjctl.geometry import homogeneous, rot_x, rot_z, rotation_angle
from spjctl.target import project, square_points

ROOT = Path(__file__).parent.parent
K = np.array([[615.0, 0.0, 320.0], [0.0, 612.0, 241.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.25, 0.08, 0.001, -0.0005, 0.0])
TAG = 0.096
PTS = square_points(TAG / 2)


def _canvas(*tags: tuple[np.ndarray, int]) -> np.ndarray:
    """A white 400 x 240 frame with the given tag images pasted at (x, 60)."""
    frame = np.full((240, 400), 255, dtype=np.uint8)
    for img, x in tags:
        frame[60 : 60 + img.shape[0], x : x + img.shape[1]] = img
    return frame


# -- corner order and pixel convention ------------------------------------------------------


def test_pupil_corners_become_target_order_in_opencv_pixels() -> None:
    """Hand-derived: an upright tag whose black square spans OpenCV pixels lo..hi comes from
    pupil as bottom-left, bottom-right, top-right, top-left at +0.5; the target order is
    (-h,-h) top-left, (h,-h) top-right, (h,h) bottom-right, (-h,h) bottom-left."""
    lo, hi = 10.0, 50.0
    pupil = np.array([[lo, hi], [hi, hi], [hi, lo], [lo, lo]]) + 0.5
    np.testing.assert_array_equal(to_target_order(pupil), [[lo, lo], [hi, lo], [hi, hi], [lo, hi]])


def test_detected_upright_tag_corners_are_the_black_square_corners() -> None:
    # 10 px cells, 1 quiet cell, pasted at x = 20: the black square spans pixels 30..109 (edges 29.5, 109.5).
    frame = _canvas((official_tag_image(0, 10, quiet_cells=1), 20))
    with TagDetector(refine=True) as det:
        d = det.detect(frame)
    assert d.ok and d.tag_id == 0
    a, b, top, bottom = 29.5, 109.5, 69.5, 149.5
    np.testing.assert_allclose(d.corners_px, [[a, top], [b, top], [b, bottom], [a, bottom]], atol=0.3)


# -- named reasons ----------------------------------------------------------------------------


def test_no_tag_low_margin_and_ambiguous_are_named() -> None:
    tag = official_tag_image(0, 8, quiet_cells=2)
    with TagDetector() as det:
        none = det.detect(np.full((240, 400), 255, np.uint8))
    assert (none.ok, none.reason, none.corners_px) == (False, "tag_not_found", None)
    with TagDetector(min_decision_margin=1000.0) as det:
        low = det.detect(_canvas((tag, 20)))
    assert low.reason == "tag_low_margin" and low.corners_px is not None and low.decision_margin < 1000.0
    with TagDetector(tag_id=0) as det:
        two = det.detect(_canvas((tag, 20), (tag, 220)))
    assert (two.reason, two.corners_px) == ("tag_ambiguous", None)


def test_a_weak_copy_is_ignored_and_other_ids_are_not_ambiguous() -> None:
    tag0 = official_tag_image(0, 8, quiet_cells=2)
    faint = (255 - 0.15 * (255 - tag0.astype(np.float64))).astype(np.uint8)  # 15 % contrast
    frame = _canvas((tag0, 20), (faint, 220))
    with TagDetector(min_decision_margin=30.0, tag_id=0) as det:
        margins = sorted(d.decision_margin for d in det.detections(frame))
        assert len(margins) == 2 and margins[0] < 30.0 < margins[1]  # the faint copy is weak
        d = det.detect(frame)
    assert d.ok and d.corners_px[:, 0].max() < 200  # the strong copy, on the left
    with TagDetector(min_decision_margin=0.0, tag_id=0) as det:
        assert det.detect(frame).reason == "tag_ambiguous"  # both trusted now
    frame = _canvas((tag0, 20), (official_tag_image(1, 8, quiet_cells=2), 220))
    with TagDetector() as det:
        assert det.detect(frame).ok  # any id: two different tags are not one tag twice
    with TagDetector(tag_id=1) as det:
        d = det.detect(frame)
    assert d.ok and d.tag_id == 1 and d.corners_px[:, 0].min() > 200


def test_pose_failed_and_point_behind_camera(monkeypatch: pytest.MonkeyPatch) -> None:
    det = TagDetection("", np.array([[300.0, 220.0], [340.0, 220.0], [340.0, 260.0], [300.0, 260.0]]), 0, 100.0)
    behind = homogeneous(np.eye(3), np.array([0.0, 0.0, -0.5]))
    r = tag_reading(det, PTS, K, None, None, behind)
    assert (r.valid, r.reason) == (False, "point_behind_camera")
    monkeypatch.setattr(cv2, "solvePnP", lambda *a, **k: (False, np.zeros((3, 1)), np.zeros((3, 1))))
    r = tag_reading(det, PTS, K)
    assert (r.valid, r.reason, r.cMo) == (False, "pose_failed", None)
    assert r.corners_px is det.corners_px and np.all(np.isnan(r.Z))


# -- features and pose ----------------------------------------------------------------------------


def test_normalized_is_the_pinhole_inverse_and_undoes_distortion() -> None:
    uv = np.array([[320.0, 241.0], [935.0, 853.0]])  # the principal point; one focal length right and down
    np.testing.assert_array_equal(normalized(uv, K, None), [[0.0, 0.0], [1.0, 1.0]])
    np.testing.assert_array_equal(normalized(uv, K, np.zeros(5)), [[0.0, 0.0], [1.0, 1.0]])
    x = np.array([[0.1, -0.05], [-0.2, 0.15]])
    uv_d, _ = cv2.projectPoints(np.column_stack((x, np.ones(2))), np.zeros(3), np.zeros(3), K, DIST)
    np.testing.assert_allclose(normalized(uv_d.reshape(-1, 2), K, DIST), x, atol=1e-6)


def test_solve_pnp_method_order(monkeypatch: pytest.MonkeyPatch) -> None:
    """The analytic camera's default tries IPPE first; tag_pose tries SQPnP first, IPPE if it fails."""
    cMo = homogeneous(rot_z(0.4) @ rot_x(0.3), np.array([0.01, -0.02, 0.5]))
    s, _ = project(cMo, PTS)
    uv = np.column_stack((K[0, 0] * s[:, 0] + K[0, 2], K[1, 1] * s[:, 1] + K[1, 2]))
    real = cv2.solvePnP
    calls: list[int] = []

    def spy(*args: object, flags: int, **kw: object) -> tuple:
        calls.append(flags)
        if flags == cv2.SOLVEPNP_SQPNP and fail_sqpnp:
            return False, np.zeros((3, 1)), np.zeros((3, 1))
        return real(*args, flags=flags, **kw)

    monkeypatch.setattr(cv2, "solvePnP", spy)
    fail_sqpnp = False
    for solve, first in ((solve_pnp, cv2.SOLVEPNP_IPPE), (tag_pose, cv2.SOLVEPNP_SQPNP)):
        est = solve(PTS, uv, K)
        assert calls == [first]
        np.testing.assert_allclose(est, cMo, atol=1e-9)  # exact points: both solvers are exact
        calls.clear()
    fail_sqpnp = True
    est = tag_pose(PTS, uv, K)
    assert calls == [cv2.SOLVEPNP_SQPNP, cv2.SOLVEPNP_IPPE]
    np.testing.assert_allclose(est, cMo, atol=1e-9)


@pytest.mark.parametrize("dist", [None, DIST], ids=["pinhole", "distorted"])
def test_near_frontal_pose_by_sqpnp(dist: np.ndarray | None) -> None:
    """A fronto-parallel tag at 0.40 m, rolled 0 and 180 deg: the pose within 2 deg
    (IPPE on the same corners: 4.6-4.8 deg, measured) and 3 mm; the roll to 0.5 deg."""
    for roll in (0.0, math.pi):
        cMo = homogeneous(rot_z(roll), np.array([0.0, -0.01, 0.40]))
        with TagDetector(tag_id=0) as det:
            d = det.detect(synth_frame(cMo, K, dist, 640, 480, TAG))
        r = tag_reading(d, PTS, K, dist)
        assert r.valid, r.reason
        assert math.degrees(rotation_angle(r.cMo[:3, :3] @ cMo[:3, :3].T)) < 2.0  # measured 1.0-1.35
        assert np.linalg.norm(r.cMo[:3, 3] - cMo[:3, 3]) < 3e-3
        R = r.cMo[:3, :3].T @ cMo[:3, :3]
        assert abs(math.degrees(math.atan2(R[1, 0], R[0, 0]))) < 0.5


# -- the pupil-apriltags Detector is freed safely ---------------------------------------------------


def test_detectors_are_freed_safely_under_malloc_perturb() -> None:
    """pupil-apriltags' own __del__ frees the families before the detector (pupil-labs/apriltags#46):
    with MALLOC_PERTURB_ the freed memory is poisoned and the old order crashes every time.
    Collected, closed twice, used after close, and left for interpreter exit: no crash."""
    code = (
        "import gc, numpy as np\n"
        "from drivers.apriltag import TagDetector, official_tag_image\n"
        "f = np.pad(official_tag_image(0, 10), 20, constant_values=255)\n"
        "for _ in range(20):\n"
        "    d = TagDetector(); assert d.detect(f).ok; del d; gc.collect()\n"
        "d = TagDetector(); d.close(); d.close()\n"
        "try:\n"
        "    d.detect(f)\n"
        "except RuntimeError:\n"
        "    pass\n"
        "else:\n"
        "    raise SystemExit('detect after close')\n"
        "keep = TagDetector(); keep.detect(f)\n"
        "print('ok')\n"
    )
    env = {**os.environ, "MALLOC_PERTURB_": "165"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert (r.returncode, r.stdout.strip()) == (0, "ok"), r.stderr


def test_both_cameras_use_this_module() -> None:
    import drivers.opencv_camera as oc
    import drivers.rendered_camera as rc

    assert oc.TagDetector is at.TagDetector and rc.TagDetector is at.TagDetector
    assert oc.tag_reading is at.tag_reading and rc.tag_reading is at.tag_reading
    assert not hasattr(rc, "refine_corners") and not hasattr(rc, "_free_detector")
