"""The depth source of the features and the errors injected into simulation studies.

:class:`Injector` sits between a camera and the observation a driver returns:

- ``camera.depth`` picks the depths Z of the interaction matrix (3): the
  simulator's true depths, the depths of the model points under the pose
  estimate (what a real camera gives), or the constant desired depths Z*
  (the classic IBVS approximation L_s(s, Z*)); ``inject.depth_scale``
  multiplies them (a depth estimate off by a factor).
- ``inject.fx/fy/cx/cy``: the controller believes intrinsics K' != K. The
  camera projects with the true K and the pixels are normalized (and the pose
  estimated) with K'. The desired features are taught, as a user teaches
  them: s* is what the miscalibrated camera reports at the desired pose, so
  the goal in the image is still the right pose and the error acts on L_s,
  the pose estimate and the transient (teach-by-showing).
- ``inject.eMc_rot_deg/eMc_trans_mm``: the controller's hand-eye transform is
  the true eMc times a rotation about a random axis and a translation in a
  random direction (seeded); the camera still moves with the true one.
- ``inject.latency_frames``: the camera reading is that many periods old (the
  joint state is current), like an image pipeline's delay.
- ``inject.drop_rate``: a frame is lost with this probability (seeded): the
  reading is invalid with reason ``frame_dropped`` and the loop holds still,
  as for any invalid frame (``camera.hold_frames``).

Draws use their own streams of ``seed`` (``[seed, 13]`` for the hand-eye axes,
``[seed, 14]`` for the drops), so the pixel noise of ``camera.noise_px`` (stream
``seed``) is unchanged by turning an error on. :attr:`Injector.injected` holds
the values used, recorded in the log's driver_info.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace
from typing import Any

import numpy as np

from drivers.cameras import CameraReading, Intrinsics
from spjctl.config import RunConfig, resolve_depth
from spjctl.geometry import homogeneous, inv_h
from spjctl.target import Target, project

Array = np.ndarray

#: Reason of an invalid reading whose frame was lost (inject.drop_rate).
FRAME_DROPPED = "frame_dropped"
#: Seed-sequence streams of the draws: [seed, stream].
HAND_EYE_STREAM = 13
DROP_STREAM = 14


def axis_angle(axis: Array, angle: float) -> Array:
    """Rotation matrix of ``angle`` (rad) about the unit ``axis`` (Rodrigues' formula)."""
    k = np.asarray(axis, dtype=np.float64)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def unit_vector(rng: np.random.Generator) -> Array:
    """A direction uniform on the sphere (normalized Gaussian)."""
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def believed_eMc(eMc: Array, rot_deg: float, trans_mm: float, seed: int) -> tuple[Array, Array, Array]:
    """(eMc', rotation axis, translation direction): eMc' = eMc . [R(axis, rot), trans dir]."""
    rng = np.random.default_rng([seed, HAND_EYE_STREAM])
    axis, direction = unit_vector(rng), unit_vector(rng)
    dM = homogeneous(axis_angle(axis, math.radians(rot_deg)), direction * (trans_mm * 1e-3))
    return eMc @ dM, axis, direction


def believed_intrinsics(intr: Intrinsics, fx: float, fy: float, cx: float, cy: float) -> Intrinsics:
    return replace(intr, px=intr.px * (1.0 + fx), py=intr.py * (1.0 + fy), u0=intr.u0 + cx, v0=intr.v0 + cy)


def taught_features(target: Target, true: Intrinsics, believed: Intrinsics) -> Array:
    """s* as a camera with intrinsics ``true``, normalized with ``believed``, sees it at cdMo."""
    s, _ = project(target.cdMo, target.points_o)
    return believed.to_normalized(true.to_pixels(s))


class Injector:
    """Depth source, calibration errors, latency and dropped frames of one simulated camera."""

    def __init__(self, cfg: RunConfig, intr: Intrinsics, eMc: Array, target: Target) -> None:
        inj = cfg.inject
        self.depth = resolve_depth(cfg.camera)
        self.native_depth = "true" if cfg.camera.kind == "analytic" else "estimated"
        self.scale = float(inj.depth_scale)
        self.Z_star = np.asarray(target.Z_star, dtype=np.float64)
        self.points_o = target.points_o
        self.intr = intr
        self.calibrated = inj.fx == 0.0 and inj.fy == 0.0 and inj.cx == 0.0 and inj.cy == 0.0
        self.believed = intr if self.calibrated else believed_intrinsics(intr, inj.fx, inj.fy, inj.cx, inj.cy)
        #: s* the controller must use (None: the target model's, no calibration error).
        self.s_star = None if self.calibrated else taught_features(target, intr, self.believed)
        self.eMc = eMc
        axis = direction = None
        if inj.eMc_rot_deg > 0.0 or inj.eMc_trans_mm > 0.0:
            self.eMc, axis, direction = believed_eMc(eMc, inj.eMc_rot_deg, inj.eMc_trans_mm, cfg.seed)
        self.latency = int(inj.latency_frames)
        self.buffer: deque[CameraReading] = deque(maxlen=self.latency + 1)
        self.drop_rate = float(inj.drop_rate)
        self.drop_rng = np.random.default_rng([cfg.seed, DROP_STREAM])
        self.dropped = 0
        #: Nothing to do: the camera's reading goes through untouched (the default).
        self.passthrough = self.depth == self.native_depth and self.scale == 1.0 and self.latency == 0 and (
            self.drop_rate == 0.0
        )
        self.injected: dict[str, Any] | None = None
        if inj.active() or self.depth != self.native_depth:
            self.injected = {
                "depth": self.depth,
                "depth_scale": self.scale,
                "intrinsics_true": [intr.px, intr.py, intr.u0, intr.v0],
                "intrinsics_believed": [self.believed.px, self.believed.py, self.believed.u0, self.believed.v0],
                "s_star": None if self.s_star is None else self.s_star.reshape(-1).tolist(),
                "eMc_true": np.asarray(eMc).reshape(-1).tolist(),
                "eMc_believed": np.asarray(self.eMc).reshape(-1).tolist(),
                "eMc_rot_axis": None if axis is None else axis.tolist(),
                "eMc_trans_dir": None if direction is None else direction.tolist(),
                "latency_frames": self.latency,
                "drop_rate": self.drop_rate,
                "seed_streams": {"hand_eye": [cfg.seed, HAND_EYE_STREAM], "drop": [cfg.seed, DROP_STREAM]},
            }

    def feature_noise(self, noise_px: float) -> float | None:
        """RMS |e|_2 of pixel noise sigma on every point, normalized with the believed K:
        sigma sqrt(k (1/px^2 + 1/py^2)) (loop.settle_factor); None without noise."""
        if not noise_px > 0.0:
            return None
        k = len(self.points_o)
        return noise_px * math.sqrt(k * (1.0 / self.believed.px**2 + 1.0 / self.believed.py**2))

    def depths(self, r: CameraReading, fMc: Array | None, fMo: Array | None) -> CameraReading:
        """The reading with the configured depth source and scale."""
        if not r.valid:
            return r
        if self.depth == "desired":
            Z = self.Z_star.copy()
        elif self.depth == self.native_depth:
            Z = r.Z
        elif self.depth == "estimated":
            if r.cMo is None:
                return replace(r, valid=False, reason="pose_failed")
            Z = self.points_o @ r.cMo[2, :3] + r.cMo[2, 3]
        else:  # true depths for a camera that estimates them
            if fMc is None or fMo is None:
                raise ValueError("camera.depth true needs the simulator's camera pose")
            cMo = inv_h(fMc) @ fMo
            Z = self.points_o @ cMo[2, :3] + cMo[2, 3]
        if self.scale != 1.0:
            Z = Z * self.scale
        if not np.all(Z > 0.0):
            return replace(r, Z=Z, valid=False, reason="point_behind_camera")
        return replace(r, Z=Z)

    def __call__(self, r: CameraReading, fMc: Array | None, fMo: Array | None) -> CameraReading:
        """One frame through depth source, latency and drops."""
        if self.passthrough:
            return r
        if r.valid or r.reason != "point_behind_camera":
            r = self.depths(r, fMc, fMo)
        if self.latency:
            self.buffer.append(r)
            r = self.buffer[0]  # latency frames old once the buffer is full; the first frame before
        if self.drop_rate > 0.0 and self.drop_rng.random() < self.drop_rate:
            self.dropped += 1
            return replace(r, valid=False, reason=FRAME_DROPPED, image=None)
        return r
