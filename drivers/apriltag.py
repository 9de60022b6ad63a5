"""AprilTag (tag36h11) detection: the one module the tag-seeing cameras use.

The rendered camera (:mod:`drivers.rendered_camera`) and the OpenCV camera
(:mod:`drivers.opencv_camera`) both turn a grayscale frame into a
:class:`~drivers.cameras.CameraReading` here: :class:`TagDetector` finds the
tag (pupil-apriltags), :func:`tag_reading` gives the features s of its 4
corners, their depths Z and the pose cMo. The tag's 4 outer corners are the
target points of :class:`spjctl.target.Target`, so ``tag_size`` must be
``2 * target.half_size``.

Corner order (:func:`to_target_order`). pupil-apriltags returns, for an
upright official tag, bottom-left, bottom-right, top-right, top-left (image y
down), i.e. tag-frame points (-h, h), (h, h), (h, -h), (-h, -h) (x right, y
down, z into the tag). The target's points are (-h, -h), (h, -h), (h, h),
(-h, h) (``spjctl.target.square_points``): the reversed order. An upright tag
seen from the desired pose cdMo = T(0, 0, Z*) then gives exactly s*; rolled by
180 deg, each feature is still its own model point (s = -s*), as roll-first
switching needs.

Pixel convention: pupil-apriltags puts pixel centres at i + 0.5, OpenCV's
camera model (K, undistortPoints, solvePnP) at integers; the corners are
shifted by -0.5 px (measured on warped synthetic tags: +0.50 px without it).

OpenCV's ``cv2.aruco`` DICT_APRILTAG_36h11 marker images decode with the same
ids but are rotated 180 deg against the official tags (and against
pupil-apriltags' corner order); :func:`official_tag_image` turns them back, so
synthetic and rendered frames match a printed official tag.

Edge refinement (:func:`refine_corners`, ``TagDetector(refine=True)``): a line
fitted to each edge of the black square; pupil's own refinement leaves 0.1 px
steps between neighbouring camera positions. The edges are straight lines only
in an undistorted image, so it is meant for pin-hole frames (the rendered
camera); the OpenCV camera leaves it off.

Pose (:func:`tag_pose`): ``cv2.solvePnP`` SQPnP, IPPE only if SQPnP fails.
Near fronto-parallel views a tag's tilt barely shows (1 deg moves the corners
0.04 px at the Tables 8-9 start at 320x240) and the planar estimators differ
there: worst rotation error on rendered test poses at 640x480 / 320x240, SQPnP
0.6 / 0.6 deg, IPPE 2.3 / 4.9 deg, pupil's own pose_R/pose_t 1.1 / 2.6 deg
(from its unrefined corners). On :func:`synth_frame` frames (30 poses: roll 0,
30, 180 deg, tilt 0-25 deg, 0.40 / 0.55 m; pin-hole / with lens distortion)
without refinement, median and worst rotation error: IPPE 0.77 and 4.9 /
1.0 and 4.6 deg, SQPnP 0.46 and 2.0 / 0.26 and 3.0 deg. (The analytic
camera's exact points keep IPPE first: exact there, and 2x cheaper.)

Named failures, never an exception (the loop holds, then stops with
``lost_target``): :data:`TAG_NOT_FOUND`, :data:`TAG_AMBIGUOUS` (the tag found
more than once), :data:`TAG_LOW_MARGIN` (decision margin below
``camera.min_decision_margin``), :data:`POSE_FAILED`, and
:data:`POINT_BEHIND_CAMERA` for a pose that puts a corner behind the camera.

pupil-apriltags 1.0.4's ``Detector.__del__`` frees the tag families before the
detector, whose destruction reads them: intermittent segfaults when a Detector
is collected (pupil-labs/apriltags#46; a bus error every time under
``MALLOC_PERTURB_``). :class:`TagDetector` frees it in the safe order
(:func:`free_detector`) and disarms pupil's ``__del__``.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import cv2
import numpy as np
from pupil_apriltags import Detector

from drivers.cameras import CameraReading, solve_pnp

Array = np.ndarray

FAMILY = "tag36h11"
TAG_CELLS = 8  # black border + 6 x 6 data cells: the part whose edge is the tag size

# Named reasons of an invalid reading.
TAG_NOT_FOUND = "tag_not_found"
TAG_AMBIGUOUS = "tag_ambiguous"
TAG_LOW_MARGIN = "tag_low_margin"
POSE_FAILED = "pose_failed"
POINT_BEHIND_CAMERA = "point_behind_camera"


@dataclass
class TagDetection:
    """One frame's detection: ``reason`` is "" when the tag was found and trusted."""

    reason: str
    #: (4, 2) OpenCV pixels in target order (-h,-h), (h,-h), (h,h), (-h,h); also given for
    #: tag_low_margin (to draw on the logged frame), None for not found / ambiguous.
    corners_px: Array | None
    tag_id: int = -1
    decision_margin: float = math.nan

    @property
    def ok(self) -> bool:
        return not self.reason


def official_tag_image(tag_id: int, cell_px: int = 10, quiet_cells: int = 1) -> Array:
    """The official-orientation tag36h11 image (8 x 8 cells incl. the black border)
    with ``quiet_cells`` of white around it; uint8, 255 = white."""
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    m = cv2.aruco.generateImageMarker(d, tag_id, TAG_CELLS * cell_px, borderBits=1)
    m = np.ascontiguousarray(np.rot90(m, 2))  # OpenCV's marker is rotated 180 deg
    q = quiet_cells * cell_px
    return cv2.copyMakeBorder(m, q, q, q, q, cv2.BORDER_CONSTANT, value=255)


def to_target_order(pupil_corners: Any) -> Array:
    """pupil-apriltags corners -> (4, 2) float64 in target order, OpenCV pixel centres.

    Reversed (pupil: bottom-left, bottom-right, top-right, top-left of the upright
    tag) and shifted by -0.5 px (pupil's pixel centres sit at i + 0.5).
    """
    return (np.asarray(pupil_corners, dtype=np.float64) - 0.5)[::-1].copy()


def free_detector(det: Detector) -> None:
    """Free a pupil-apriltags Detector in the safe order, then disarm its ``__del__``.

    The detector goes first, as in AprilTag's own example, then the families
    (pupil-labs/apriltags#46: its ``__del__`` does the reverse, a use after free).
    """
    ptr = getattr(det, "tag_detector_ptr", None)
    if ptr is None:
        return
    det.tag_detector_ptr = None  # pupil's __del__ does nothing after this
    det.libc.apriltag_detector_destroy.restype = None
    det.libc.apriltag_detector_destroy(ptr)
    for family, tf in det.tag_families.items():
        destroy = getattr(det.libc, f"{family}_destroy")
        destroy.restype = None
        destroy(tf)
    det.tag_families = {}


def refine_corners(gray: Array, corners: Array, reach: float = 3.0, step: float = 0.25) -> Array | None:
    """Corners of a dark quad on a bright surround, from a line fitted to each edge.

    ``corners`` (4, 2) go around the quad. Along each edge (its ends left
    out), the image is sampled (bilinear) on normals within ``reach`` px; the
    edge point on each normal is the centroid of the dark-to-bright intensity
    rise; a total-least-squares line goes through them, and adjacent lines meet
    at the refined corners. None when an edge has too few points.
    """
    img = np.asarray(gray, dtype=np.float32)
    c = np.asarray(corners, dtype=np.float64)
    centre = c.mean(axis=0)
    ks = np.arange(-reach, reach + 1e-9, step)
    kc = 0.5 * (ks[1:] + ks[:-1])
    lines: list[tuple[Array, Array]] = []
    for i in range(4):
        a, b = c[i], c[(i + 1) % 4]
        length = float(np.linalg.norm(b - a))
        if length < 4.0 * reach:
            return None
        d = (b - a) / length
        n = np.array([-d[1], d[0]])
        if n @ (0.5 * (a + b) - centre) < 0.0:
            n = -n  # outward: dark inside, bright outside
        m = max(8, min(200, int(length)))
        end = min(0.45, (reach + 2.0) / length)  # keep clear of the other edges
        t = np.linspace(end, 1.0 - end, m) * length
        P = a[None, :] + t[:, None] * d[None, :]
        S = P[:, None, :] + ks[None, :, None] * n[None, None, :]
        prof = cv2.remap(
            img,
            S[..., 0].astype(np.float32),
            S[..., 1].astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).astype(np.float64)
        rise = np.clip(np.diff(prof, axis=1), 0.0, None)
        w = rise.sum(axis=1)
        ok = w > 1e-3 * max(float(w.max()), 1e-12)
        if np.count_nonzero(ok) < 4:
            return None
        off = (rise[ok] @ kc) / w[ok]
        pts = P[ok] + off[:, None] * n[None, :]
        mu = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - mu, full_matrices=False)
        lines.append((mu, vt[0]))
    out = np.empty((4, 2))
    for i in range(4):
        (p1, d1), (p2, d2) = lines[i - 1], lines[i]
        A = np.column_stack((d1, -d2))
        if abs(np.linalg.det(A)) < 1e-6:
            return None
        s = np.linalg.solve(A, p2 - p1)
        out[i] = p1 + s[0] * d1
    return out


class TagDetector:
    """tag36h11 detection in a grayscale frame, corners in target order (see the module docstring).

    ``tag_id`` None accepts any id (the strongest detection wins); a tag id
    found more than once among the trusted detections (decision margin >=
    ``min_decision_margin``) is ambiguous; weaker ones are ignored, and only
    when no detection is trusted is the reading ``tag_low_margin``.
    ``refine`` fits the edges (:func:`refine_corners`, pin-hole frames); a
    refinement that moves a corner by more than ``max_refine_px`` fitted
    something else and is dropped. Use ``close()`` or ``with``; an unclosed
    detector is freed safely on collection or at exit.
    """

    def __init__(
        self,
        min_decision_margin: float = 30.0,
        tag_id: int | None = None,
        refine: bool = False,
        nthreads: int = 1,
        max_refine_px: float = 1.0,
    ) -> None:
        self.min_margin = min_decision_margin
        self.tag_id = tag_id
        self.refine = refine
        self.max_refine_px = max_refine_px
        # quad_decimate 1: full-resolution quads (corner accuracy matters more than ~1 ms).
        self.detector = Detector(families=FAMILY, nthreads=nthreads, quad_decimate=1.0, refine_edges=1)
        # On collection or at exit, whichever comes first, before pupil's own __del__.
        self._finalizer = weakref.finalize(self, free_detector, self.detector)

    def close(self) -> None:
        self._finalizer()

    def __enter__(self) -> TagDetector:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def detections(self, gray: Array) -> list[Any]:
        """pupil-apriltags' own detections (its corner order and pixel convention)."""
        if not self._finalizer.alive:
            raise RuntimeError("TagDetector is closed")
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
        return list(self.detector.detect(np.ascontiguousarray(gray, dtype=np.uint8)))

    def detect(self, gray: Array) -> TagDetection:
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
        found = [d for d in self.detections(gray) if self.tag_id is None or d.tag_id == self.tag_id]
        if not found:
            return TagDetection(TAG_NOT_FOUND, None)
        trusted = [d for d in found if d.decision_margin >= self.min_margin]
        if not trusted:
            weak = max(found, key=lambda d: d.decision_margin)
            return TagDetection(
                TAG_LOW_MARGIN, to_target_order(weak.corners), int(weak.tag_id), float(weak.decision_margin)
            )
        best = max(trusted, key=lambda d: d.decision_margin)
        if sum(d.tag_id == best.tag_id for d in trusted) > 1:
            return TagDetection(TAG_AMBIGUOUS, None, int(best.tag_id), float(best.decision_margin))
        corners = to_target_order(best.corners)
        if self.refine:
            fine = refine_corners(gray, corners)
            if fine is not None and float(np.max(np.abs(fine - corners))) <= self.max_refine_px:
                corners = fine
        return TagDetection("", corners, int(best.tag_id), float(best.decision_margin))


def tag_pose(points_o: Array, corners_px: Array, K: Array, dist: Array | None = None) -> Array | None:
    """cMo from the tag's corners: SQPnP, IPPE only if SQPnP fails (see the module docstring)."""
    return solve_pnp(points_o, corners_px, K, dist, method="sqpnp")


def normalized(corners_px: Array, K: Array, dist: Array | None = None) -> Array:
    """Normalized (undistorted) coordinates s of pixel points: ``cv2.undistortPoints``
    with distortion, the pin-hole x = (u - u0) / px, y = (v - v0) / py without."""
    uv = np.asarray(corners_px, dtype=np.float64)
    if (dist is None or not np.any(np.asarray(dist))) and K[0, 1] == 0.0:
        return np.column_stack(((uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]))
    return cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist).reshape(-1, 2).astype(np.float64)


def tag_features(
    corners_px: Array, points_o: Array, K: Array, dist: Array | None = None, cMo: Array | None = None
) -> tuple[Array, Array, Array | None]:
    """(s, Z, cMo): normalized corners, the depths of the model points under the pose,
    the pose (:func:`tag_pose` unless ``cMo`` is given; None and NaN depths if PnP fails)."""
    s = normalized(corners_px, K, dist)
    if cMo is None:
        cMo = tag_pose(points_o, corners_px, K, dist)
    if cMo is None:
        return s, np.full(len(s), np.nan), None
    Z = points_o @ cMo[2, :3] + cMo[2, 3]
    return s, Z, cMo


def tag_reading(
    det: TagDetection,
    points_o: Array,
    K: Array,
    dist: Array | None = None,
    image: Array | None = None,
    cMo: Array | None = None,
) -> CameraReading:
    """The camera reading of a detection: features, depths, pose, or a named failure.

    ``cMo`` replaces the estimated pose (``camera.pose_source: truth``).
    """
    k = len(points_o)
    if not det.ok:
        return CameraReading(
            np.full((k, 2), np.nan), np.full(k, np.nan), None, False, det.reason, image, det.corners_px
        )
    assert det.corners_px is not None
    s, Z, pose = tag_features(det.corners_px, points_o, K, dist, cMo)
    if pose is None:
        return CameraReading(s, Z, None, False, POSE_FAILED, image, det.corners_px)
    if np.any(Z <= 0.0):
        return CameraReading(s, Z, pose, False, POINT_BEHIND_CAMERA, image, det.corners_px)
    return CameraReading(s, Z, pose, True, "", image, det.corners_px)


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
