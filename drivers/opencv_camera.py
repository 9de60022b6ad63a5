"""A real camera through ``cv2.VideoCapture``, calibrated, looking for an AprilTag.

``camera.device`` is a device index ("0"), a video file or a stream URL
(anything ``cv2.VideoCapture`` opens). Intrinsics, distortion and the lens model
come from a calibration file (``camera.calibration``: ROS camera_info, OpenCV
FileStorage YAML/XML/JSON including the interactive-calibration tool's layout,
Kalibr camchain; :mod:`drivers.calibration`), corners being undistorted with the
file's model (plumb_bob, rational_polynomial, equidistant/fisheye).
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
import dataclasses
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from drivers.apriltag import TagDetector, tag_reading
from drivers.calibration import CameraCalibration as Calibration
from drivers.calibration import load_calibration, pinhole
from drivers.calibration import quiet_opencv as _quiet_opencv
from drivers.cameras import CameraReading
from spjctl.config import ConfigError, RunConfig

__all__ = ["Calibration", "OpenCvCamera", "load_calibration", "open_capture"]

Array = np.ndarray

def _calibration(cfg: RunConfig) -> Calibration:
    c = cfg.camera
    if c.calibration:
        return load_calibration(c.calibration)
    given = {k: getattr(c, k) for k in ("px", "py", "u0", "v0")}
    if any(v is None for v in given.values()):
        unset = ", ".join(f"camera.{k}" for k, v in given.items() if v is None)
        raise ConfigError(f"camera.calibration: needed for camera.kind opencv (or set {unset}; no distortion then)")
    return pinhole(c.px, c.py, c.u0, c.v0, c.width, c.height)


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """FFmpeg (inside cv2) writes its network errors to fd 2: the error line says it better."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def open_capture(device: int | str, what: str = "") -> cv2.VideoCapture:
    """cv2.VideoCapture on an index, a file or a URL; ConfigError when it cannot be opened.

    ``what`` names the source in the error (e.g. the Gen3 vision module's colour stream)."""
    dev = str(device).strip()
    with _quiet_opencv():
        if dev.isdigit():
            cap = cv2.VideoCapture(int(dev))
            if not cap.isOpened():
                raise ConfigError(
                    f"camera.device: no camera at index {dev} (cv2.VideoCapture could not open /dev/video{dev})"
                )
        elif "://" in dev:
            with _quiet_stderr():
                cap = cv2.VideoCapture(dev, cv2.CAP_ANY, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000])
            if not cap.isOpened():
                if what:
                    raise ConfigError(
                        f"camera.device: cannot open {what} {dev} within 5 s (is the arm on and reachable, "
                        f"the vision module present, its colour stream on? or set camera.device)"
                    )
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

    def __init__(
        self,
        cfg: RunConfig,
        points_o: Array,
        calib: Calibration | None = None,
        device: int | str | None = None,
        what: str = "",
    ) -> None:
        """``calib``/``device`` replace camera.calibration/camera.device (e.g. a Gen3's VisionConfig
        intrinsics and vision stream); ``what`` names the source in errors."""
        c = cfg.camera
        half = float(np.max(np.abs(points_o[:, :2])))
        if abs(2.0 * half - c.tag_size) > 1e-9:
            raise ConfigError(
                f"camera.tag_size: {c.tag_size} m but target.half_size is {half} m: the tag's corners are the "
                f"target points (set target.half_size: {c.tag_size / 2:g})"
            )
        self.calib = calib if calib is not None else _calibration(cfg)
        self.points_o = points_o
        self.cap = open_capture(c.device if device is None else device, what)
        self.detector = TagDetector(c.min_decision_margin)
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
        det = self.detector.detect(gray)
        if det.corners_px is None:
            return tag_reading(det, self.points_o, self.calib.K, None, gray)
        # Undistort with the file's lens model (plumb_bob / rational / equidistant), then a
        # pin-hole camera K sees the ideal corners; the reading keeps the detected pixels.
        ideal = dataclasses.replace(det, corners_px=self.calib.undistort_px(det.corners_px))
        reading = tag_reading(ideal, self.points_o, self.calib.K, None, gray)
        reading.corners_px = det.corners_px
        return reading

    def close(self) -> None:
        self.cap.release()
        self.detector.close()
