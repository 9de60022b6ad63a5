"""A pose estimate that cannot be silently wrong (issue 13 part 2).

OpenCV 4.8.0 and 4.14.0's IPPE return a finite but wrong pose at the 180 deg
start (roll 122.4 deg, reprojection 51 px, measured with the floor and 4.14 in
scratch environments); OpenCV 5.1's is right. The check is tested here on any
installed OpenCV by handing solve_pnp the wrong answer OpenCV 4.14 gives.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from drivers import cameras
from drivers.cameras import reprojection_error, solve_pnp
from spjctl.geometry import homogeneous, rot_y, rot_z

H = 0.045
P = np.array([[-H, -H, 0.0], [H, -H, 0.0], [H, H, 0.0], [-H, H, 0.0]])
K = np.array([[868.0, 0.0, 320.0], [0.0, 869.0, 240.0], [0.0, 0.0, 1.0]])


def pixels(cMo: np.ndarray) -> np.ndarray:
    X = P @ cMo[:3, :3].T + cMo[:3, 3]
    return np.column_stack((868.0 * X[:, 0] / X[:, 2] + 320.0, 869.0 * X[:, 1] / X[:, 2] + 240.0))


def pose(roll_deg: float, tilt_deg: float = 0.0) -> np.ndarray:
    return homogeneous(rot_z(math.radians(roll_deg)) @ rot_y(math.radians(tilt_deg)), np.array([0.0, 0.0, 1.0]))


def roll_of(M: np.ndarray) -> float:
    return math.degrees(math.atan2(M[1, 0], M[0, 0]))


def test_reprojection_error_by_hand() -> None:
    M = pose(180.0)
    assert reprojection_error(P, pixels(M), K, M) < 1e-9
    # Rolled 122.4 deg instead of 180 deg: the corner at radius h sqrt(2) at 1 m (55.2 px) lands
    # 2 x 55.2 x sin(57.6 deg / 2) = 53.2 px away (868/869 px focal lengths: within 0.1 px).
    wrong = pose(122.4)
    assert reprojection_error(P, pixels(M), K, wrong) == pytest.approx(
        2 * 868.5 * H * math.sqrt(2) * math.sin(math.radians(57.6 / 2)), abs=0.2)
    behind = homogeneous(np.eye(3), np.array([0.0, 0.0, -1.0]))
    assert reprojection_error(P, pixels(M), K, behind) == math.inf


@pytest.mark.parametrize("method", ["ippe", "ippe_square"])
@pytest.mark.parametrize("roll, tilt", [(180.0, 0.0), (180.0 - 1e-7, 0.0), (180.0, 5.0), (179.9, 0.0),
                                        (-179.9, 0.0), (179.5, 0.0)])
def test_pose_at_and_near_180_is_right(roll: float, tilt: float, method: str) -> None:
    M = pose(roll, tilt)
    est = solve_pnp(P, pixels(M), K, method=method)
    assert est is not None
    np.testing.assert_allclose(est, M, atol=1e-6)


def test_a_wrong_ippe_pose_falls_back_to_sqpnp(monkeypatch: pytest.MonkeyPatch) -> None:
    # What OpenCV 4.8.0 / 4.14.0's IPPE returns at the 180 deg start (measured): roll 122.39 deg.
    real = cv2.solvePnP
    wrong_rvec = cv2.Rodrigues(rot_z(math.radians(122.3864)))[0]

    def solve(obj, img, K_, dist, flags):
        if flags == cv2.SOLVEPNP_IPPE:
            return True, wrong_rvec, np.array([[0.0], [0.0], [1.0]])
        return real(obj, img, K_, dist, flags=flags)

    monkeypatch.setattr(cameras.cv2, "solvePnP", solve)
    est = solve_pnp(P, pixels(pose(180.0)), K)
    assert est is not None and abs(abs(roll_of(est)) - 180.0) < 1e-6


def test_no_solver_that_explains_the_points_is_no_pose(monkeypatch: pytest.MonkeyPatch) -> None:
    wrong_rvec = cv2.Rodrigues(rot_z(math.radians(122.3864)))[0]
    monkeypatch.setattr(cameras.cv2, "solvePnP", lambda *a, **k: (True, wrong_rvec, np.array([[0.0], [0.0], [1.0]])))
    assert solve_pnp(P, pixels(pose(180.0)), K) is None


def test_noisy_points_keep_their_pose() -> None:
    # 1 px of noise: residuals of a right pose stay within the analytic camera's 6 sigma bound.
    rng = np.random.default_rng(1)
    M = pose(140.0)
    uv = pixels(M) + rng.normal(0.0, 1.0, size=(4, 2))
    assert solve_pnp(P, uv, K, max_reproj_px=6.0) is not None


def test_analytic_camera_marks_an_unexplained_pose_invalid(monkeypatch: pytest.MonkeyPatch) -> None:
    from spjctl.config import load_config
    from spjctl.driver import make_driver

    wrong_rvec = cv2.Rodrigues(rot_z(math.radians(122.3864)))[0]
    monkeypatch.setattr(cameras.cv2, "solvePnP", lambda *a, **k: (True, wrong_rvec, np.array([[0.0], [0.0], [1.0]])))
    d = make_driver(load_config(None, []))
    try:
        obs = d.read()
    finally:
        d.close()
    assert not obs.valid and obs.reason == "pose_failed"


def test_square_target_detection() -> None:
    from spjctl.target import square_points

    assert cameras.is_square_target(square_points(0.045)) and cameras.is_square_target(P)
    assert not cameras.is_square_target(P[[1, 0, 2, 3]])  # another corner order
    assert not cameras.is_square_target(P + np.array([0.0, 0.0, 0.01]))  # not in z = 0
    assert not cameras.is_square_target(P * np.array([1.0, 2.0, 1.0]))  # a rectangle
    assert not cameras.is_square_target(P[:3])
    with pytest.raises(ValueError, match="ippe_square"):
        solve_pnp(P * np.array([1.0, 2.0, 1.0]), pixels(pose(30.0)), K, method="ippe_square")


def test_a_wrong_ippe_square_pose_falls_back_to_sqpnp(monkeypatch: pytest.MonkeyPatch) -> None:
    """IPPE_SQUARE gets the corners in its own order ((-h, h), (h, h), (h, -h), (-h, -h)); a wrong
    answer from it (OpenCV 4.8's at 180 deg, measured) is refused and SQPnP's taken."""
    real = cv2.solvePnP
    wrong_rvec = cv2.Rodrigues(rot_z(math.radians(122.3864)))[0]
    calls: list[int] = []

    def solve(obj, img, K_, dist, flags):
        calls.append(flags)
        if flags == cv2.SOLVEPNP_IPPE_SQUARE:
            h = obj[1, 0]
            np.testing.assert_array_equal(obj, [[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
            return True, wrong_rvec, np.array([[0.0], [0.0], [1.0]])
        return real(obj, img, K_, dist, flags=flags)

    monkeypatch.setattr(cameras.cv2, "solvePnP", solve)
    est = solve_pnp(P, pixels(pose(180.0)), K, method="ippe_square")
    assert calls == [cv2.SOLVEPNP_IPPE_SQUARE, cv2.SOLVEPNP_SQPNP]
    assert est is not None and abs(abs(roll_of(est)) - 180.0) < 1e-6


def test_analytic_camera_solves_the_square_with_ippe_square() -> None:
    """The analytic camera's target is the square: IPPE_SQUARE first, the pose at the 180 deg start
    equal to the simulator's true one (hand: rot_z(pi) at Z* = 1 m about the optical axis)."""
    from spjctl.config import load_config
    from spjctl.driver import make_driver

    d = make_driver(load_config(None, []))
    try:
        assert d.camera.pnp_method == "ippe_square"
        obs = d.read()
    finally:
        d.close()
    assert obs.valid
    np.testing.assert_allclose(obs.cMo, obs.cMo_true, atol=1e-12)
    np.testing.assert_allclose(obs.cMo_true[:3, :3], rot_z(math.pi), atol=1e-12)


def test_odd_inputs_give_no_pose_or_the_same_pose() -> None:
    uv = pixels(pose(30.0))
    assert solve_pnp(P, uv[:, :1], K) is None  # 2 points for 4 model points
    assert solve_pnp(P, np.append(uv.ravel(), 1.0), K) is None  # an odd count
    np.testing.assert_array_equal(solve_pnp(P[:, None, :], uv[:, None, :], K), solve_pnp(P, uv, K))


def test_solve_pnp_of_a_strided_view_of_points() -> None:
    """A (k, 2) view with a row stride (a slice of a bigger array) gives the pose of the same
    points in a fresh array: OpenCV's IPPE and SQPnP misread such views (they failed)."""
    from spjctl.target import project, square_points

    pts = square_points(0.05)
    K = np.array([[868.0, 0.0, 320.0], [0.0, 868.0, 240.0], [0.0, 0.0, 1.0]])
    cMo = np.eye(4)
    cMo[:3, 3] = [0.01, 0.02, 0.5]
    s, _ = project(cMo, pts)
    uv = s * 868.0 + [320.0, 240.0]
    strided = np.repeat(uv, 2, axis=0)[::2]
    assert not strided.flags.c_contiguous
    for method in ("ippe", "sqpnp", "ippe_square"):
        got, want = solve_pnp(pts, strided, K, method=method), solve_pnp(pts, uv, K, method=method)
        assert got is not None and np.array_equal(got, want)
        assert np.allclose(got, cMo, atol=1e-9)
