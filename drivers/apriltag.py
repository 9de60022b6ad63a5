"""AprilTag (tag36h11) detection and the features of the 4 tag corners.

Shared by the cameras that look at a real or rendered tag. Detection is
pupil-apriltags; the tag's 4 outer corners are the target points of
:class:`spjctl.target.Target`, so ``tag_size`` must be ``2 * target.half_size``.

Corner order. pupil-apriltags returns, for an upright tag, bottom-left,
bottom-right, top-right, top-left (image y down). The target's points are
(-h, -h), (h, -h), (h, h), (-h, h) in the tag frame (x right, y down, z into
the tag), i.e. top-left, top-right, bottom-right, bottom-left of the upright
tag: the reversed order. An upright tag seen from the desired pose cdMo =
T(0, 0, Z*) then gives exactly s*.

OpenCV's ``cv2.aruco`` DICT_APRILTAG_36h11 marker images decode with the same
ids but are rotated 180 deg against the official tags; :func:`official_tag_image`
turns them back, so synthetic frames match a printed official tag.

Pixel convention: pupil-apriltags reports corners with pixel centres at
i + 0.5, OpenCV's camera model has them at integers; the detector shifts by
-0.5 px (measured on warped synthetic tags: +0.50 px without it).

Features: the detected pixel corners are undistorted with the calibration
(``cv2.undistortPoints``), which gives the normalized coordinates s directly;
the pose cMo comes from ``solvePnP`` on the same corners (with distortion) and
the depths Z from that pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drivers.cameras import solve_pnp

Array = np.ndarray

FAMILY = "tag36h11"


@dataclass
class TagDetection:
    tag_id: int
    corners_px: Array  # (4, 2), target order: (-h,-h), (h,-h), (h,h), (-h,h)
    decision_margin: float


def official_tag_image(tag_id: int, cell_px: int = 10, quiet_cells: int = 1) -> Array:
    """The official-orientation tag36h11 image (8 x 8 cells incl. the black border)
    with ``quiet_cells`` of white around it; uint8, 255 = white."""
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    m = cv2.aruco.generateImageMarker(d, tag_id, 8 * cell_px)
    m = np.ascontiguousarray(np.rot90(m, 2))  # OpenCV's marker is rotated 180 deg
    q = quiet_cells * cell_px
    return cv2.copyMakeBorder(m, q, q, q, q, cv2.BORDER_CONSTANT, value=255)


class TagDetector:
    """Best tag36h11 detection in a grayscale frame (largest decision margin)."""

    def __init__(self, min_decision_margin: float = 30.0, tag_id: int | None = None, nthreads: int = 1) -> None:
        from pupil_apriltags import Detector

        # quad_decimate 1: full-resolution quads (corner accuracy matters more than ~1 ms).
        self.det = Detector(families=FAMILY, nthreads=nthreads, quad_decimate=1.0, refine_edges=1)
        self.min_margin = min_decision_margin
        self.tag_id = tag_id

    def detect(self, gray: Array) -> TagDetection | None:
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
        gray = np.ascontiguousarray(gray, dtype=np.uint8)
        best = None
        for d in self.det.detect(gray):
            if self.tag_id is not None and d.tag_id != self.tag_id:
                continue
            if d.decision_margin < self.min_margin:
                continue
            if best is None or d.decision_margin > best.decision_margin:
                best = d
        if best is None:
            return None
        # pupil-apriltags puts pixel centres at i + 0.5 (measured: +0.5 px on warped synthetic
        # tags); OpenCV's camera model (K, undistortPoints, solvePnP) at integers.
        corners = np.asarray(best.corners, dtype=np.float64)[::-1] - 0.5
        return TagDetection(int(best.tag_id), corners, float(best.decision_margin))


def tag_features(
    det: TagDetection, points_o: Array, K: Array, dist: Array | None
) -> tuple[Array, Array, Array | None]:
    """(s, Z, cMo): normalized undistorted corners, their depths, the pose (None if PnP fails)."""
    uv = det.corners_px.reshape(-1, 1, 2)
    s = cv2.undistortPoints(uv, K, dist).reshape(-1, 2).astype(np.float64)
    cMo = solve_pnp(points_o, det.corners_px, K, dist)
    if cMo is None:
        return s, np.full(len(s), np.nan), None
    Z = points_o @ cMo[2, :3] + cMo[2, 3]
    return s, Z, cMo


def synth_frame(
    cMo: Array,
    K: Array,
    dist: Array | None,
    width: int,
    height: int,
    tag_size: float,
    tag_id: int = 0,
    cell_px: int = 32,
) -> Array:
    """A grayscale frame of an official tag36h11 at pose cMo, seen through (K, dist).

    For tests and recorded-video fixtures: the tag image is mapped by the
    homography of its 4 outer corners (pixel centres at integers, OpenCV's
    convention), then lens distortion is applied by remapping every output
    pixel through ``cv2.undistortPoints``. White background.
    """
    from spjctl.target import project, square_points

    img = official_tag_image(tag_id, cell_px, quiet_cells=1)
    a, b = cell_px - 0.5, 9 * cell_px - 0.5  # outer corners of the black border
    src = np.array([[a, a], [b, a], [b, b], [a, b]], dtype=np.float64)
    s, Z = project(cMo, square_points(tag_size / 2.0))
    if np.any(Z <= 0):
        raise ValueError("the tag is behind the camera")
    uv = np.column_stack((K[0, 0] * s[:, 0] + K[0, 2], K[1, 1] * s[:, 1] + K[1, 2]))
    H = cv2.getPerspectiveTransform(uv.astype(np.float32), src.astype(np.float32))  # image -> tag
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pix = np.stack((xs.ravel(), ys.ravel()), axis=1)
    if dist is not None and np.any(np.asarray(dist) != 0):
        pix = cv2.undistortPoints(pix.reshape(-1, 1, 2), K, dist, P=K).reshape(-1, 2)
    ph = np.column_stack((pix, np.ones(len(pix)))) @ H.T
    mp = (ph[:, :2] / ph[:, 2:3]).astype(np.float32)
    map_x = mp[:, 0].reshape(height, width)
    map_y = mp[:, 1].reshape(height, width)
    return cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=255)
