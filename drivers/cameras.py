"""Simulated cameras that see the target from a known camera pose.

A simulated camera turns the true camera and target poses into what a real
camera pipeline would give: feature points (normalized, ordered like s*), their
depths, and a pose estimate. The analytic camera projects the 4 model points
exactly (optional Gaussian pixel noise, seeded), gives the true depths (as
ViSP's simulation does) and estimates the pose with ``cv2.solvePnP`` on the 4
image points, as a real pipeline would.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Literal, Protocol

import cv2
import numpy as np

from spjctl import native
from spjctl.config import RunConfig
from spjctl.geometry import inv_h
from spjctl.target import project

Array = np.ndarray


@dataclass
class CameraReading:
    s: Array  # (k, 2) normalized coordinates
    Z: Array  # (k,) depths
    cMo: Array | None  # pose estimate
    valid: bool = True
    reason: str = ""
    image: Array | None = None
    corners_px: Array | None = None  # (k, 2) detected corners in pixels, s* order (rendered camera)


class SimCamera(Protocol):
    def observe(self, fMc: Array, fMo: Array) -> CameraReading: ...


@dataclass(frozen=True)
class Intrinsics:
    px: float
    py: float
    u0: float
    v0: float
    width: int
    height: int

    @property
    def K(self) -> Array:
        return np.array([[self.px, 0.0, self.u0], [0.0, self.py, self.v0], [0.0, 0.0, 1.0]])

    def to_pixels(self, s: Array) -> Array:
        return np.column_stack((self.px * s[:, 0] + self.u0, self.py * s[:, 1] + self.v0))

    def to_normalized(self, uv: Array) -> Array:
        return np.column_stack(((uv[:, 0] - self.u0) / self.px, (uv[:, 1] - self.v0) / self.py))


#: solvePnP flags by name.
PNP_METHODS = {"ippe": cv2.SOLVEPNP_IPPE, "sqpnp": cv2.SOLVEPNP_SQPNP, "ippe_square": cv2.SOLVEPNP_IPPE_SQUARE}
#: The solvers solve_pnp tries, in order, by method: the first, then the fallback.
PNP_ORDER = {
    "ippe": (cv2.SOLVEPNP_IPPE, cv2.SOLVEPNP_SQPNP),
    "sqpnp": (cv2.SOLVEPNP_SQPNP, cv2.SOLVEPNP_IPPE),
    "ippe_square": (cv2.SOLVEPNP_IPPE_SQUARE, cv2.SOLVEPNP_SQPNP),
}
#: IPPE_SQUARE takes the square's corners as (-h, h), (h, h), (h, -h), (-h, -h): the target's
#: order (spjctl.target.square_points: (-h, -h), (h, -h), (h, h), (-h, h)) reversed.
SQUARE_ORDER = [3, 2, 1, 0]
_SQUARE_INDEX = np.array(SQUARE_ORDER)  # for ndarray.take (a fancy index with a list costs ~1 us more)


def is_square_target(points_o: Array) -> bool:
    """The 4 points are spjctl.target.square_points(h) exactly (what IPPE_SQUARE solves for)."""
    P = np.asarray(points_o, dtype=np.float64)
    if P.shape != (4, 3):
        return False
    h = float(P[1, 0])
    return h > 0.0 and bool(np.array_equal(P, [[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]]))


#: A pose whose reprojection misses a point by more than this (px) is wrong, not noisy (default).
PNP_MAX_REPROJ_PX = 2.0


def reprojection_error(points_o: Array, uv: Array, K: Array, cMo: Array, dist: Array | None = None) -> float:
    """Largest distance (px) between the image points and the model points projected with cMo."""
    R, t = cMo[:3, :3], cMo[:3, 3]
    if dist is not None and np.any(np.asarray(dist)):
        proj, _ = cv2.projectPoints(points_o, cv2.Rodrigues(R)[0], t, K, dist)
        d = proj.reshape(-1, 2) - uv
        return float(np.sqrt(np.max(np.sum(d * d, axis=1))))
    return _reprojection_px(R.reshape(-1).tolist(), t.tolist(), points_o.tolist(), uv.tolist(), K.tolist())


def _reprojection_px(
    R9: list[float], t: list[float], points: list[list[float]], uv: list[list[float]], K: list[list[float]]
) -> float:
    """Pin-hole :func:`reprojection_error` on Python floats: 4 points cost less than NumPy's
    per-call overhead (on the hot path)."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = R9
    tx, ty, tz = t
    (fx, sk, cx), (_, fy, cy) = K[0], K[1]
    worst = 0.0
    for (px, py, pz), (u, v) in zip(points, uv, strict=True):
        z = r6 * px + r7 * py + r8 * pz + tz
        if not z > 0.0:
            return math.inf  # a pose that puts a point behind the camera explains no image
        x = (r0 * px + r1 * py + r2 * pz + tx) / z
        y = (r3 * px + r4 * py + r5 * pz + ty) / z
        du, dv = fx * x + sk * y + cx - u, fy * y + cy - v
        d2 = du * du + dv * dv
        if d2 > worst:  # = max(worst, d2) (a NaN d2 is dropped alike), without the builtin's call
            worst = d2
    return math.sqrt(worst)


_PACK16 = struct.Struct("=16d").pack


def _pose_matrix(r9: list[float], t: list[float]) -> Array:
    """= homogeneous(R, t): the same float64 numbers, packed into one writable array (a third of
    the cost of np.array of nested lists)."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = r9
    tx, ty, tz = t
    packed = _PACK16(r0, r1, r2, tx, r3, r4, r5, ty, r6, r7, r8, tz, 0.0, 0.0, 0.0, 1.0)
    return np.frombuffer(bytearray(packed)).reshape(4, 4)


def solve_pnp(
    points_o: Array,
    uv: Array,
    K: Array,
    dist: Array | None = None,
    method: Literal["ippe", "sqpnp", "ippe_square"] = "ippe",
    max_reproj_px: float = PNP_MAX_REPROJ_PX,
) -> Array | None:
    """Pose cMo of a planar target from its image points, None if no solver explains them.

    ``method`` is tried first, its fallback (:data:`PNP_ORDER`) if it fails, and a pose counts
    only if it reprojects every point within ``max_reproj_px``: a finite but
    wrong pose is not silently used. ``ippe_square`` (the target square of
    :func:`spjctl.target.square_points`, :func:`is_square_target`) is IPPE with
    the square's own closed-form homography, in half the time (10 vs 19 us,
    OpenCV 5.1; 7.4 vs 14.9 us, 4.8) and as exact: within 4e-8 of the true pose
    on every iteration of the 180 deg, tilted 25 deg and 140 deg MESM runs, as
    IPPE (2.5e-16 vs 2.1e-8 at the 180 deg start). OpenCV 4.8's is wrong at
    180 deg just as its IPPE is: SQPnP then. Measured at the 180 deg start (exact
    points, 868 px): OpenCV 4.8.0 and 4.14.0's IPPE return roll 122.4 deg
    (reprojection 51 px), at 180 - 1e-7 deg 90.4 deg (78 px), with a 5 deg tilt
    163.4 deg (13 px); SQPnP is right in all three (< 1e-7 px), and OpenCV
    5.1's IPPE is right too. Older IPPE also returned NaN within ~1e-7 rad of
    180 deg. Detected corners (:mod:`drivers.apriltag`) use SQPnP first: IPPE
    is unstable near fronto-parallel views of noisy corners.
    """
    # Contiguous: OpenCV's IPPE and SQPnP misread a strided view of (k, 2) points (they failed
    # where the same points in a fresh array gave the pose).
    obj = np.ascontiguousarray(points_o, dtype=np.float64)
    img = np.ascontiguousarray(uv, dtype=np.float64)
    if img.size % 2 or obj.size % 3 or img.size // 2 != obj.size // 3:
        return None  # no solver takes these (OpenCV would refuse them)
    if img.ndim != 2 or img.shape[1] != 2 or obj.ndim != 2 or obj.shape[1] != 3:
        obj, img = obj.reshape(-1, 3), img.reshape(-1, 2)  # (k, 1, 2) and such: the same points
    return PoseSolver(obj, K, dist, method, max_reproj_px)(img)


class PoseSolver:
    """:func:`solve_pnp` for one target and camera: what does not change from frame to frame
    (the model points as floats and in IPPE_SQUARE's order, K, the solver order) prepared once."""

    def __init__(
        self,
        points_o: Array,
        K: Array,
        dist: Array | None = None,
        method: Literal["ippe", "sqpnp", "ippe_square"] = "ippe",
        max_reproj_px: float = PNP_MAX_REPROJ_PX,
    ) -> None:
        self.obj = np.ascontiguousarray(points_o, dtype=np.float64)
        self.K = np.ascontiguousarray(K, dtype=np.float64)
        self.dist = dist
        self.order = PNP_ORDER[method]
        self.max_reproj_px = max_reproj_px
        if method == "ippe_square":
            if not is_square_target(self.obj):
                raise ValueError("solve_pnp: ippe_square needs the 4 points of spjctl.target.square_points")
            self.obj_sq = np.ascontiguousarray(self.obj[SQUARE_ORDER])
        self.plain = dist is None or not np.any(np.asarray(dist))
        self.pts = self.obj.tolist()
        self.Kl = self.K.tolist()
        #: spjctl.native.pose_checked when it is in use and there is no distortion, else None.
        self.checked = native.pose_checked if self.plain and native.available() else None

    def __call__(self, img: Array) -> Array | None:
        """cMo from the (k, 2) float64 image points, None if no solver explains them."""
        uvl = img.tolist()
        # NaN/Inf corners make OpenCV assert, not fail: one scalar test on floats (a sum is finite
        # iff every term is) instead of array reductions (~10 us on the hot path).
        if not math.isfinite(sum(map(sum, uvl))):  # = sum(u + v for u, v in uvl), without the generator
            return None
        K, dist = self.K, self.dist
        for flag in self.order:
            try:
                if flag == cv2.SOLVEPNP_IPPE_SQUARE:
                    ok, rvec, tvec = cv2.solvePnP(self.obj_sq, img.take(_SQUARE_INDEX, 0), K, dist, flags=flag)
                else:
                    ok, rvec, tvec = cv2.solvePnP(self.obj, img, K, dist, flags=flag)
            except cv2.error:  # degenerate points (all equal, collinear): this solver cannot
                continue
            if not ok:
                continue
            R, _ = cv2.Rodrigues(rvec)  # (NaN in, NaN out: the finite test below refuses it)
            if self.checked is not None:  # the compiled twin of the lines below (no distortion)
                try:
                    cMo = self.checked(img, rvec, tvec, R, self.obj, K, self.max_reproj_px)
                except TypeError:  # image points that are not contiguous float64: the Python lines
                    pass
                else:
                    if cMo is not None:
                        return cMo
                    continue
            (a, b, c), t = rvec.ravel().tolist(), tvec.ravel().tolist()
            if not math.isfinite(a + b + c + t[0] + t[1] + t[2]):
                continue
            r9 = R.ravel().tolist()
            if self.plain:
                err = _reprojection_px(r9, t, self.pts, uvl, self.Kl)
                if err <= self.max_reproj_px:
                    return _pose_matrix(r9, t)
            elif reprojection_error(self.obj, img, K, cMo := _pose_matrix(r9, t), dist) <= self.max_reproj_px:
                return cMo
        return None


class AnalyticCamera:
    """Pin-hole projection of the target's model points (ViSP's simulated camera)."""

    def __init__(
        self,
        points_o: Array,
        intrinsics: Intrinsics,
        noise_px: float = 0.0,
        pose_source: str = "pnp",
        seed: int = 0,
        fov: str = "ignore",
        believed: Intrinsics | None = None,
    ) -> None:
        self.points_o = points_o
        self.intr = intrinsics
        #: Intrinsics the pixels are normalized with (inject.fx...; None = the true ones).
        self.believed = believed if believed is not None and believed != intrinsics else None
        self.noise_px = noise_px
        self.pose_source = pose_source
        self.enforce_fov = fov == "enforce"
        # A right pose of noisy points reprojects within a few sigma; a wrong one misses by tens of px.
        self.max_reproj_px = max(PNP_MAX_REPROJ_PX, 6.0 * noise_px)
        self.rng = np.random.default_rng(seed)
        # Per-frame constants, once: K (the property builds a new array) and the pixel
        # mapping u = px x + u0, v = py y + v0 as one broadcast (the same two IEEE
        # operations per coordinate as Intrinsics.to_pixels).
        self.K = intrinsics.K
        # The target square: IPPE_SQUARE first (as exact, half the time of IPPE; solve_pnp).
        self.pnp_method: Literal["ippe", "ippe_square"] = "ippe_square" if is_square_target(points_o) else "ippe"
        self._pose = PoseSolver(points_o, self.K, None, self.pnp_method, self.max_reproj_px)
        self._pose_believed = (
            PoseSolver(points_o, self.believed.K, None, self.pnp_method, self.max_reproj_px)
            if self.believed is not None else None
        )
        self._scale = np.array([intrinsics.px, intrinsics.py])
        self._offset = np.array([intrinsics.u0, intrinsics.v0])

    def in_image(self, s: Array) -> bool:
        """Every point inside the image, [0, width) x [0, height) in pixels."""
        return self.uv_in_image(self.intr.to_pixels(s))

    def uv_in_image(self, uv: Array) -> bool:
        w, h = self.intr.width, self.intr.height
        return bool(np.all((uv[:, 0] >= 0.0) & (uv[:, 0] < w) & (uv[:, 1] >= 0.0) & (uv[:, 1] < h)))

    def observe(self, fMc: Array, fMo: Array, cMo_true: Array | None = None) -> CameraReading:
        """What the camera sees from fMc; ``cMo_true`` = inv_h(fMc) fMo when the caller has it."""
        if cMo_true is None:
            cMo_true = inv_h(fMc) @ fMo
        s, Z = project(cMo_true, self.points_o)
        return self.observe_projected(s, Z, cMo_true)

    @property
    def pixel_map(self) -> tuple[Array, Array]:
        """(scale, offset): pixels uv = s scale + offset, as :meth:`observe_projected` maps them."""
        return self._scale, self._offset

    def observe_projected(self, s: Array, Z: Array, cMo_true: Array, uv: Array | None = None) -> CameraReading:
        """:meth:`observe` of points already projected from cMo_true (``spjctl.target.project``):
        ``uv`` = s scale + offset (:attr:`pixel_map`) when the caller computed it too (the
        simulator's compiled view, :mod:`spjctl.native`)."""
        if any(z <= 0.0 for z in Z.tolist()):  # = np.any(Z <= 0.0), without the ufunc overhead
            return CameraReading(s, Z, None, False, "point_behind_camera")
        if self.believed is not None:  # a miscalibrated camera: true pixels, believed K
            uv = self.intr.to_pixels(s)
            if self.noise_px > 0.0:
                uv = uv + self.rng.normal(0.0, self.noise_px, size=s.shape)
            s = self.believed.to_normalized(uv)
            if self.enforce_fov and not self.uv_in_image(uv):
                return CameraReading(s, Z, None, False, "out_of_fov")
            if self.pose_source == "truth":
                cMo = cMo_true.copy()  # the caller keeps cMo_true as the ground truth: not shared
            else:
                cMo = self._pose_believed(uv)  # type: ignore[misc]
            if cMo is None:
                return CameraReading(s, Z, None, False, "pose_failed")
            return CameraReading(s, Z, cMo)
        if self.noise_px > 0.0:
            uv = self.intr.to_pixels(s) + self.rng.normal(0.0, self.noise_px, size=s.shape)
            s = self.intr.to_normalized(uv)
        if self.enforce_fov and not self.in_image(s):
            # A point off the sensor is not seen: the whole target is lost, as a tag
            # detector loses a tag with a corner outside the frame.
            return CameraReading(s, Z, None, False, "out_of_fov")
        if self.pose_source == "truth":
            cMo = cMo_true.copy()  # the caller keeps cMo_true as the ground truth: not shared
        else:
            cMo = self._pose(s * self._scale + self._offset if uv is None else uv)
            if cMo is None:
                return CameraReading(s, Z, None, False, "pose_failed")
        # Depths are the true ones, as in ViSP's simulated features; the pose
        # estimate serves switching (delta) and MESM's T.
        return CameraReading(s, Z, cMo)


def camera_intrinsics(cfg: RunConfig, default_640: tuple[float, float, float, float]) -> Intrinsics:
    """Configured intrinsics, else the default scaled to the configured resolution."""
    c = cfg.camera
    sx, sy = c.width / 640.0, c.height / 480.0
    px, py, u0, v0 = default_640
    return Intrinsics(
        c.px if c.px is not None else px * sx,
        c.py if c.py is not None else py * sy,
        c.u0 if c.u0 is not None else u0 * sx,
        c.v0 if c.v0 is not None else v0 * sy,
        c.width,
        c.height,
    )
