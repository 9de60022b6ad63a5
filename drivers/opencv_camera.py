"""A real camera through ``cv2.VideoCapture``, calibrated, looking for an AprilTag.

``camera.device`` is a device index ("0"), a video file or a stream URL
(anything ``cv2.VideoCapture`` opens). Intrinsics and distortion come from an
OpenCV calibration file (``camera.calibration``, YAML or JSON as written by
``cv2.FileStorage`` / OpenCV's calibration sample, or the same fields as plain
lists or ROS ``{rows, cols, data}`` mappings):

    image_width, image_height, camera_matrix (3x3), distortion_coefficients (4, 5, 8, 12 or 14)

(also accepted: ``K``/``cameraMatrix``, ``D``/``dist_coeffs``/``distCoeffs``, ``width``/``height``).
Without a file, ``camera.px/py/u0/v0`` must all be set (no distortion). Each
frame is searched for the tag (:mod:`drivers.apriltag`, as in the rendered
camera: corners in s* order, SQPnP pose; no edge refinement, the lens bends
the edges); a missing frame, no tag, a tag seen twice or a weak detection
gives an invalid reading with the reason (``no_frame``, ``tag_not_found``,
``tag_ambiguous``, ``tag_low_margin``, ``pose_failed``; the loop holds still,
then stops with ``lost_target``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drivers.apriltag import TagDetector, tag_reading
from drivers.cameras import CameraReading
from spjctl.config import ConfigError, RunConfig

Array = np.ndarray

FIELDS = {
    "camera_matrix": ("camera_matrix", "cameraMatrix", "K"),
    "distortion_coefficients": ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D"),
    "image_width": ("image_width", "width"),
    "image_height": ("image_height", "height"),
}
DIST_SIZES = (4, 5, 8, 12, 14)


@dataclass(frozen=True)
class Calibration:
    K: Array
    dist: Array
    width: int
    height: int


@contextlib.contextmanager
def _quiet_opencv() -> Iterator[None]:
    """OpenCV logs warnings to stderr on a failed open; the error line says it better."""
    log = cv2.utils.logging
    old = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        log.setLogLevel(old)


def _values(node: cv2.FileNode) -> Array | None:
    """Numbers of a FileStorage node: opencv-matrix, {rows, cols, data}, a (nested) list, a scalar."""
    if node.empty() or node.isNone():
        return None
    if node.isMap():
        with contextlib.suppress(cv2.error, SystemError):
            m = node.mat()
            if m is not None:
                return np.asarray(m, dtype=np.float64)
        data = node.getNode("data")
        if data.empty():
            return None
        vals = _values(data)
        rows, cols = node.getNode("rows"), node.getNode("cols")
        if vals is not None and not rows.empty() and not cols.empty():
            with contextlib.suppress(ValueError):
                return vals.reshape(int(rows.real()), int(cols.real()))
        return vals
    if node.isSeq():
        items = [_values(node.at(i)) for i in range(node.size())]
        if any(v is None for v in items):
            return None
        try:
            return np.asarray(items, dtype=np.float64)
        except ValueError:
            return None
    if node.isReal() or node.isInt():
        return np.asarray(node.real(), dtype=np.float64)
    return None


def load_calibration(path: str | Path) -> Calibration:
    """Read an OpenCV calibration file; a ConfigError names the file and what is wrong."""
    p = Path(path)
    where = f"{p}: camera.calibration"
    if not p.is_file():
        raise ConfigError(f"{where}: no such file")
    try:
        with _quiet_opencv():
            fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except Exception as exc:  # cv2.error, or SystemError wrapping it
        msg = str(exc.__cause__ or exc).strip().splitlines()[-1]
        raise ConfigError(f"{where}: not an OpenCV YAML/JSON file ({msg})") from None
    if not fs.isOpened():
        raise ConfigError(f"{where}: not an OpenCV YAML/JSON file")
    found: dict[str, Array] = {}
    for name, aliases in FIELDS.items():
        for a in aliases:
            v = _values(fs.getNode(a))
            if v is not None:
                found[name] = v
                break
    fs.release()
    missing = [n for n in FIELDS if n not in found]
    if missing:
        raise ConfigError(f"{where}: missing field(s): {', '.join(missing)}")
    K = found["camera_matrix"]
    if K.size != 9:
        raise ConfigError(f"{where}: camera_matrix: needs 3x3 values, got {K.size}")
    K = K.reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])):
        raise ConfigError(f"{where}: camera_matrix: not a camera matrix [[fx,0,cx],[0,fy,cy],[0,0,1]]")
    dist = found["distortion_coefficients"].reshape(-1)
    if dist.size not in DIST_SIZES:
        raise ConfigError(f"{where}: distortion_coefficients: needs 4, 5, 8, 12 or 14 values, got {dist.size}")
    w, h = (float(found[k].reshape(-1)[0]) for k in ("image_width", "image_height"))
    if not (w > 0 and h > 0 and w == int(w) and h == int(h)):
        raise ConfigError(f"{where}: image_width/image_height: positive integers needed")
    return Calibration(K, dist, int(w), int(h))


def _calibration(cfg: RunConfig) -> Calibration:
    c = cfg.camera
    if c.calibration:
        return load_calibration(c.calibration)
    given = {k: getattr(c, k) for k in ("px", "py", "u0", "v0")}
    if any(v is None for v in given.values()):
        unset = ", ".join(f"camera.{k}" for k, v in given.items() if v is None)
        raise ConfigError(f"camera.calibration: needed for camera.kind opencv (or set {unset}; no distortion then)")
    K = np.array([[c.px, 0.0, c.u0], [0.0, c.py, c.v0], [0.0, 0.0, 1.0]])
    return Calibration(K, np.zeros(5), c.width, c.height)


def open_capture(device: int | str) -> cv2.VideoCapture:
    """cv2.VideoCapture on an index, a file or a URL; ConfigError when it cannot be opened."""
    dev = str(device).strip()
    with _quiet_opencv():
        if dev.isdigit():
            cap = cv2.VideoCapture(int(dev))
            if not cap.isOpened():
                raise ConfigError(
                    f"camera.device: no camera at index {dev} (cv2.VideoCapture could not open /dev/video{dev})"
                )
        elif "://" in dev:
            cap = cv2.VideoCapture(dev, cv2.CAP_ANY, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000])
            if not cap.isOpened():
                raise ConfigError(f"camera.device: cannot open the stream {dev}")
        else:
            if not Path(dev).is_file():
                raise ConfigError(f"camera.device: {dev}: no such video file")
            cap = cv2.VideoCapture(dev)
            if not cap.isOpened():
                raise ConfigError(f"camera.device: {dev}: cv2.VideoCapture cannot read this file")
    with contextlib.suppress(cv2.error):
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # live cameras: the newest frame, not a stale queue
    return cap


class OpenCvCamera:
    """Features of the tag's 4 corners from a cv2.VideoCapture source."""

    def __init__(self, cfg: RunConfig, points_o: Array) -> None:
        c = cfg.camera
        half = float(np.max(np.abs(points_o[:, :2])))
        if abs(2.0 * half - c.tag_size) > 1e-9:
            raise ConfigError(
                f"camera.tag_size: {c.tag_size} m but target.half_size is {half} m: the tag's corners are the "
                f"target points (set target.half_size: {c.tag_size / 2:g})"
            )
        self.calib = _calibration(cfg)
        self.points_o = points_o
        self.detector = TagDetector(c.min_decision_margin)
        self.cap = open_capture(c.device)
        self.frames = 0

    def _invalid(self, reason: str, image: Array | None = None, corners: Array | None = None) -> CameraReading:
        n = len(self.points_o)
        return CameraReading(np.full((n, 2), np.nan), np.full(n, np.nan), None, False, reason, image, corners)

    def observe(self, fMc: Array | None = None, fMo: Array | None = None) -> CameraReading:
        """The poses are ignored: a real camera sees what is there."""
        ok, frame = self.cap.read()
        if not ok or frame is None:
            return self._invalid("no_frame")
        self.frames += 1
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        h, w = gray.shape[:2]
        if (w, h) != (self.calib.width, self.calib.height):
            return self._invalid(
                f"frame_size {w}x{h} differs from the calibration's {self.calib.width}x{self.calib.height}"
            )
        return tag_reading(self.detector.detect(gray), self.points_o, self.calib.K, self.calib.dist, gray)

    def close(self) -> None:
        self.cap.release()
        self.detector.close()
