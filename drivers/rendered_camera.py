"""A rendered eye-in-hand camera: a tag36h11 AprilTag plate, TinyRenderer, pupil-apriltags.

The sensing chain of the paper's real experiment (section IV-G), in simulation:

1. Scene: a square plate carrying tag36h11 id 0 (official orientation) as a
   textured quad with exact UVs, in a PyBullet DIRECT client of its own that
   holds only the plate: an eye-in-hand camera never sees the arm carrying
   it, so the same camera serves both simulated arms. (Measured with
   :func:`bench_render` with the Viper850's model: its shapes, behind the camera, cost
   TinyRenderer nothing visible, 14.1 vs 12.3 ms a plain 640x480 frame;
   what costs is each covered pixel, ~0.15 us, and the clearing of the
   frame, ~10 ms at 640x480.)
2. Image: ``pybullet.getCameraImage`` (ER_TINY_RENDERER, ambient light only)
   with a view matrix from fMc (camera frame x right, y down, z forward;
   OpenGL's eye frame is it turned pi about x) and a projection matrix from
   the intrinsics (px, py, u0, v0, width, height). TinyRenderer samples pixel
   column i at window x = i and returns rows top-down (row r samples window
   y = H - 1 - r): :func:`projection_matrix` accounts for both (measured on the
   edges of an untextured quad, tested). TinyRenderer does not anti-alias: an
   edge within a few degrees of a pixel axis then carries no sub-pixel
   position, and corners jump by up to 0.2 px between camera positions
   0.05 px apart, enough to make the ill-conditioned task Jacobian chatter at
   convergence (|e|_2 stalled at 2e-3, measured). A camera integrates light
   over each pixel, so the region that holds the tag's black square is
   rendered up to :data:`SUPERSAMPLE` times finer each way (fewer when the tag
   is large: :data:`MAX_SUBPIXELS`) and area-averaged into a white frame (the
   plate's margin and the background are white, so the frame equals a
   full-frame supersampled render; the region comes from where the simulator
   knows the plate is, and nothing of it reaches the detector). Corner
   errors are then 0.04-0.15 px (3 / 2 sub-pixels) and the stall 2-6e-4.
3. Detection (:mod:`drivers.apriltag`, shared with the OpenCV camera):
   ``pupil_apriltags.Detector(families="tag36h11")`` at full resolution
   finds tag id 0, its corners and decision margin; the corners are put in
   the order of s* (``spjctl.target.square_points``: (-h, -h), (h, -h),
   (h, h), (-h, h)) and OpenCV's pixel convention, then refined by fitting a
   line to each edge of the black square (pupil's own refinement leaves
   0.1 px steps; the rendered frame is pin-hole, so the edges are straight).
4. Reading (:func:`drivers.apriltag.tag_reading`): features = the 4 refined
   corners normalized with the intrinsics; cMo = the tag pose from those
   corners by ``cv2.solvePnP`` SQPnP (the tag frame, x right, y down, z into
   the tag, is the target's object frame; SQPnP 0.6 deg worst rotation error
   on the test poses near fronto-parallel views, IPPE 2.3 / 4.9 deg at
   640x480 / 320x240), or the simulator's truth with ``camera.pose_source:
   truth``; depths = z of the 4 model points under cMo. The roll delta used
   for switching is well determined either way. Named failures, never an
   exception: ``tag_not_found``, ``tag_ambiguous`` (tag id 0 found more than
   once), ``tag_low_margin`` (decision margin < ``camera.min_decision_margin``),
   ``pose_failed``. The loop holds for ``camera.hold_frames`` frames, then
   stops with ``lost_target``.

OpenCV's ``cv2.aruco`` DICT_APRILTAG_36h11 images decode to the same ids but
are turned 180 deg against the official tags (and against pupil-apriltags'
corner order); :func:`tag_image` turns them back
(:func:`drivers.apriltag.official_tag_image`), and the tests check the corner
order and the pose.

Tag size: the tag's black square is 2 x ``target.half_size`` (the target's
model points are its corners); ``camera.tag_size`` must agree (validated by
the config). The plate adds :data:`MARGIN_CELLS` white cells around it.
``camera.noise_px`` applies to the analytic camera only.
"""

from __future__ import annotations

import math
import statistics
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from drivers.apriltag import TAG_CELLS, TagDetector, official_tag_image, tag_reading
from drivers.cameras import CameraReading, Intrinsics
from spjctl.config import RunConfig
from spjctl.geometry import homogeneous, inv_h, quaternion_from_matrix, rot_x
from spjctl.target import project, square_points

if TYPE_CHECKING:
    from drivers.models.robot import RobotModel

try:  # pybullet without its stderr banner, when the shared helper is there
    from drivers._pybullet import pb
except ImportError:  # pragma: no cover
    import pybullet as pb

Array = np.ndarray

TAG_ID = 0
#: Corner error of the rendered camera's detection, px (the worst measured, module docstring): its
#: noise model, for the tie break (a roll command below the noise is a tie, spjctl.tiebreak).
CORNER_NOISE_PX = 0.15
MARGIN_CELLS = 2  # white cells around the black square on the plate
CELL_TEXELS = 64  # texture resolution: 64 texels a cell, far finer than a pixel
SUPERSAMPLE = 3  # sub-pixels per pixel (each way) in the tag's region
#: Cap on a region's rendered sub-pixels: TinyRenderer spends ~0.15 us on each covered one
#: (measured), so a close tag gets fewer sub-pixels and a frame stays under ~25 ms.
MAX_SUBPIXELS = 160_000
ROI_MARGIN_PX = 8  # white kept around the black square in the fine region (edge fit reach + slack)
NEAR, FAR = 0.01, 20.0  # clip planes (m)
BACKGROUND = 255  # TinyRenderer's clear colour (white), also the plate's margin

#: OpenGL eye frame (x right, y up, z backward) from the camera frame (x right, y down, z forward).
_GL_FROM_CAM = homogeneous(rot_x(math.pi))


def tag_image(tag_id: int = TAG_ID, cell_px: int = CELL_TEXELS, margin_cells: int = MARGIN_CELLS) -> Array:
    """The plate's texture: the official-orientation tag36h11 image (uint8), white margin included."""
    return official_tag_image(tag_id, cell_px, quiet_cells=margin_cells)


def projection_matrix(intr: Intrinsics, near: float = NEAR, far: float = FAR) -> Array:
    """OpenGL projection (4x4, row-major) whose TinyRenderer image is the pin-hole K image.

    With x_w = W (1 + x_ndc) / 2 and y_w = H (1 + y_ndc) / 2, pixel (u, v) of
    the returned image samples x_w = u and y_w = H - 1 - v, so u = px X/Z + u0
    needs x_ndc = 2 (px X/Z + u0) / W - 1, and v = py Y/Z + v0 needs
    y_ndc = 1 - 2 (py Y/Z + v0 + 1) / H (eye coordinates: X = x_e, Y = -y_e, Z = -z_e).
    """
    W, H = float(intr.width), float(intr.height)
    return np.array(
        [
            [2.0 * intr.px / W, 0.0, 1.0 - 2.0 * intr.u0 / W, 0.0],
            [0.0, 2.0 * intr.py / H, 2.0 * (intr.v0 + 1.0) / H - 1.0, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )


def region_intrinsics(intr: Intrinsics, x0: int, y0: int, w: int, h: int, S: int) -> Intrinsics:
    """Intrinsics of pixels [x0, x0+w) x [y0, y0+h) rendered S times finer.

    Sub-pixel i of the region has its centre at u = x0 - 1/2 + (i + 1/2)/S
    (pixel centres at integers), so i = S (u - x0 + 1/2) - 1/2.
    """
    return Intrinsics(
        S * intr.px,
        S * intr.py,
        S * (intr.u0 - x0 + 0.5) - 0.5,
        S * (intr.v0 - y0 + 0.5) - 0.5,
        S * w,
        S * h,
    )


def _gl(M: Array) -> list[float]:
    """Column-major flattening (PyBullet's matrix layout)."""
    return [float(v) for v in np.asarray(M, dtype=float).T.reshape(-1)]


class TagScene:
    """A DIRECT PyBullet client holding only the tag plate at fMo."""

    def __init__(self, tag_size: float, fMo: Array, tag_id: int = TAG_ID) -> None:
        self.client = pb.connect(pb.DIRECT)
        self.tag_size = tag_size
        self.fMo = np.asarray(fMo, dtype=float)
        half = 0.5 * tag_size * (TAG_CELLS + 2 * MARGIN_CELLS) / TAG_CELLS
        # Quad in the object frame (z = 0), seen from z < 0 (the camera side).
        # Texture row 0 (the tag's top) at y = -half, column 0 at x = -half;
        # UV v runs up the image.
        verts = [[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]]
        uvs = [[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]]
        normals = [[0.0, 0.0, -1.0]] * 4
        # TinyRenderer culls back faces: this winding faces the camera side (z < 0), and
        # the back of the plate stays blank (drawing both windings doubles the cost).
        indices = [0, 2, 1, 0, 3, 2]
        vs = pb.createVisualShape(
            pb.GEOM_MESH, vertices=verts, indices=indices, uvs=uvs, normals=normals, physicsClientId=self.client
        )
        self.body = pb.createMultiBody(
            baseMass=0.0,
            baseVisualShapeIndex=vs,
            basePosition=[float(v) for v in self.fMo[:3, 3]],
            baseOrientation=list(quaternion_from_matrix(self.fMo[:3, :3])),
            physicsClientId=self.client,
        )
        with tempfile.TemporaryDirectory(prefix="spjctl-tag-") as tmp:
            png = Path(tmp) / f"tag36h11_{tag_id:05d}.png"
            cv2.imwrite(str(png), tag_image(tag_id))
            tex = pb.loadTexture(str(png), physicsClientId=self.client)
        pb.changeVisualShape(self.body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=self.client)

    def render(self, fMc: Array, intr: Intrinsics) -> Array:
        """Grayscale uint8 (H, W) image from camera pose fMc, one sample per pixel."""
        _, _, rgba, _, _ = pb.getCameraImage(
            intr.width,
            intr.height,
            viewMatrix=_gl(_GL_FROM_CAM @ inv_h(fMc)),
            projectionMatrix=_gl(projection_matrix(intr)),
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
            shadow=0,
            lightAmbientCoeff=1.0,
            lightDiffuseCoeff=0.0,
            lightSpecularCoeff=0.0,
            physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(intr.height, intr.width, 4)[:, :, :3]
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)

    def tag_region(self, fMc: Array, intr: Intrinsics) -> tuple[int, int, int, int] | None:
        """Pixel box (x0, y0, w, h) holding the black square, None if it is not wholly in front."""
        cMo = inv_h(fMc) @ self.fMo
        s, Z = project(cMo, square_points(0.5 * self.tag_size))
        if np.any(Z <= 2.0 * NEAR):
            return None
        uv = intr.to_pixels(s)
        lo = np.floor(uv.min(axis=0)) - ROI_MARGIN_PX
        hi = np.ceil(uv.max(axis=0)) + ROI_MARGIN_PX + 1
        x0, y0 = int(max(lo[0], 0)), int(max(lo[1], 0))
        x1, y1 = int(min(hi[0], intr.width)), int(min(hi[1], intr.height))
        if x1 <= x0 or y1 <= y0:
            return 0, 0, 0, 0  # wholly outside the image: an empty frame
        return x0, y0, x1 - x0, y1 - y0

    def render_camera(self, fMc: Array, intr: Intrinsics, supersample: int = SUPERSAMPLE) -> Array:
        """The camera's frame: the tag's region area-averaged from S x S sub-pixels, white elsewhere."""
        roi = self.tag_region(fMc, intr) if supersample > 1 else None
        if roi is None:  # part of the tag behind the camera (or no supersampling): plain render
            return self.render(fMc, intr)
        x0, y0, w, h = roi
        frame = np.full((intr.height, intr.width), BACKGROUND, dtype=np.uint8)
        if w == 0:
            return frame
        S = int(max(1, min(supersample, math.isqrt(MAX_SUBPIXELS // (w * h)))))
        fine = self.render(fMc, region_intrinsics(intr, x0, y0, w, h, S))
        frame[y0 : y0 + h, x0 : x0 + w] = cv2.resize(fine, (w, h), interpolation=cv2.INTER_AREA) if S > 1 else fine
        return frame

    def close(self) -> None:
        if self.client >= 0 and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = -1


def tag_size_of(cfg: RunConfig) -> float:
    """The tag's black-square edge: the target's model is its 4 corners."""
    return 2.0 * cfg.target.half_size


class RenderedCamera:
    """SimCamera that renders the tag plate and detects it (see the module docstring).

    ``client`` is the arm's PyBullet client; the plate is drawn in a client of
    its own holding nothing else, so it is not used.
    """

    def __init__(
        self, client: int, fMo: Array, intrinsics: Intrinsics, cfg: RunConfig, believed: Intrinsics | None = None
    ) -> None:
        del client  # the camera's scene is its own client (plate only)
        self.intr = intrinsics
        #: K the corners are normalized and the pose estimated with (inject.fx...; else the true K).
        self.K = (believed or intrinsics).K
        self.tag_size = tag_size_of(cfg)
        self.points_o = square_points(cfg.target.half_size)
        self.pose_source = cfg.camera.pose_source
        self.scene = TagScene(self.tag_size, fMo)
        self.detector = TagDetector(cfg.camera.min_decision_margin, tag_id=TAG_ID, refine=True)

    def image(self, fMc: Array) -> Array:
        return self.scene.render_camera(fMc, self.intr)

    def observe(self, fMc: Array, fMo: Array) -> CameraReading:
        gray = self.image(fMc)
        truth = inv_h(fMc) @ fMo if self.pose_source == "truth" else None
        return tag_reading(self.detector.detect(gray), self.points_o, self.K, None, gray, truth)

    def close(self) -> None:
        self.scene.close()
        self.detector.close()

    def __del__(self) -> None:  # a camera dropped without close() must not leak its client
        scene = getattr(self, "scene", None)
        if scene is not None:
            try:
                scene.close()
            except Exception:  # interpreter shutdown
                pass


# ---------------------------------------------------------------------------
# Speed (for ``spjctl bench``; no timed assertions in tests)


def bench_rendered_loop(width: int, height: int, iterations: int, driver: str = "viper850-sim") -> float:
    """Iterations per second of the servo loop with the rendered camera at width x height.

    One episode of the default 180 deg case (``driver``'s defaults), recording
    off, ``iterations`` steps; the rate counts the loop only (read: render +
    detection, control, write), not building the driver. Take the median over
    several calls.
    """
    from spjctl.config import load_config
    from spjctl.driver import make_driver
    from spjctl.loop import run_loop

    cfg = load_config(
        None,
        [
            f"driver={driver}",
            "camera.kind=rendered",
            f"camera.width={int(width)}",
            f"camera.height={int(height)}",
            "record.enabled=false",
            "loop.threshold=1e-12",  # run all the iterations asked for
            f"loop.max_iterations={int(iterations)}",
        ],
    )
    drv = make_driver(cfg)
    count = 0

    def tick(k: int, err: float) -> None:
        nonlocal count
        count += 1

    try:
        t0 = time.perf_counter()
        run_loop(cfg, drv, None, tick)
        elapsed = time.perf_counter() - t0
    finally:
        drv.close()
    return count / elapsed if elapsed > 0 else math.nan


def bench_render(
    width: int,
    height: int,
    frames: int = 30,
    model: RobotModel | None = None,
    with_arm: bool = False,
    intrinsics_640: tuple[float, float, float, float] = (868.0, 869.0, 320.0, 240.0),
) -> dict[str, float]:
    """Median ms per frame: rendering the camera's frame, and detecting + refining the tag.

    The tag (0.09 m) 1 m in front of the camera, turned 180 deg. With a
    ``model`` the camera sits where the model's q0 puts it, with the model's
    intrinsics, and ``with_arm`` loads the model's URDF into the camera's
    client too, to measure what drawing the arm would cost. The camera itself
    knows no robot: the caller hands the model in.
    """
    fMc = np.eye(4)
    if model is not None:
        fMc = model.fMc(model.q0)
        intrinsics_640 = model.intrinsics_640
    sx, sy = width / 640.0, height / 480.0
    px, py, u0, v0 = intrinsics_640
    intr = Intrinsics(px * sx, py * sy, u0 * sx, v0 * sy, width, height)
    fMo = fMc @ homogeneous(np.diag([-1.0, -1.0, 1.0]), np.array([0.0, 0.0, 1.0]))
    scene = TagScene(0.09, fMo)
    if with_arm and model is not None:
        from drivers.urdf_gen import urdf_path

        arm = pb.loadURDF(str(urdf_path(model)), useFixedBase=True, physicsClientId=scene.client)
        revolute = [
            j for j in range(pb.getNumJoints(arm, physicsClientId=scene.client))
            if pb.getJointInfo(arm, j, physicsClientId=scene.client)[2] == pb.JOINT_REVOLUTE
        ]
        for j, qj in zip(revolute, model.q0, strict=True):
            pb.resetJointState(arm, j, float(qj), physicsClientId=scene.client)
    det = TagDetector(tag_id=TAG_ID, refine=True)
    t_r, t_d = [], []
    try:
        for _ in range(frames):
            t0 = time.perf_counter()
            g = scene.render_camera(fMc, intr)
            t1 = time.perf_counter()
            det.detect(g)
            t2 = time.perf_counter()
            t_r.append(t1 - t0)
            t_d.append(t2 - t1)
    finally:
        scene.close()
        det.close()
    return {"render_ms": statistics.median(t_r) * 1e3, "detect_ms": statistics.median(t_d) * 1e3}
