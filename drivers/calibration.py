"""Camera calibration files as users have them, and undistortion that honours their lens model.

Formats (OpenCV's own YAML and XML through ``cv2.FileStorage``, JSON through ``json``, any
other YAML through PyYAML: OpenCV's YAML parser rejects Kalibr's block sequences):

* **ROS camera_info YAML** (``camera_calibration``'s ``ost.yaml``, ``camera_info_manager``):
  ``image_width``, ``image_height``, ``camera_matrix`` {rows, cols, data},
  ``distortion_model``, ``distortion_coefficients`` {rows, cols, data};
* **OpenCV FileStorage** as OpenCV's calibration sample writes it (``image_width``,
  ``image_height``, ``camera_matrix``, ``distortion_coefficients``; ``fisheye_model: 1``
  when it calibrated a fisheye), and the interactive-calibration tool's layout
  (``cameraResolution`` [w, h], ``cameraMatrix``, ``dist_coeffs``); plain lists or
  ``!!opencv-matrix`` alike, a few aliases (``K``, ``D``, ``width``, ...);
* **Kalibr camchain YAML**: ``cam0`` (the first camera) with ``camera_model: pinhole``,
  ``intrinsics`` [fu, fv, pu, pv], ``distortion_model`` ``radtan`` (k1, k2, r1, r2) or
  ``equidistant`` (k1..k4), ``distortion_coeffs``, ``resolution`` [w, h].

Lens models (:attr:`CameraCalibration.model`), each undistorted by OpenCV's own code:

* ``plumb_bob`` (4 or 5 coefficients k1, k2, p1, p2[, k3]; Kalibr's ``radtan``) and
  ``rational_polynomial`` (8: ... k4, k5, k6; OpenCV's 12/14-coefficient thin-prism and
  tilt models too): :func:`cv2.undistortPoints`;
* ``equidistant`` (4: k1..k4; ROS ``equidistant``, OpenCV ``fisheye``, Kalibr
  ``equidistant``): :func:`cv2.fisheye.undistortPoints`.

A model named in the file is obeyed, and one spjctl does not know is refused in one
line: reading a fisheye's k1..k4 as k1, k2, p1, p2 is silently wrong by tens of pixels
at the image corners (tested). Without a name the model follows the coefficient count.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from spjctl.config import ConfigError

Array = np.ndarray

PLUMB_BOB, RATIONAL, EQUIDISTANT = "plumb_bob", "rational_polynomial", "equidistant"
#: Names a file may give -> the model, and the coefficient counts each model takes.
MODEL_NAMES = {
    "plumb_bob": PLUMB_BOB,
    "radtan": PLUMB_BOB,  # Kalibr
    "rational_polynomial": RATIONAL,
    "equidistant": EQUIDISTANT,  # ROS, Kalibr
    "fisheye": EQUIDISTANT,  # OpenCV
    "kannala_brandt": EQUIDISTANT,  # the same 4-coefficient model (ROS 2 camera_calibration)
}
MODEL_SIZES = {PLUMB_BOB: (4, 5), RATIONAL: (8, 12, 14), EQUIDISTANT: (4,)}
DIST_SIZES = (4, 5, 8, 12, 14)

FIELDS = {
    "camera_matrix": ("camera_matrix", "cameraMatrix", "K"),
    "distortion_coefficients": ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D"),
    "image_width": ("image_width", "width"),
    "image_height": ("image_height", "height"),
}


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics K (3x3), distortion coefficients in ``model``'s order, image size."""

    K: Array
    dist: Array
    width: int
    height: int
    model: str = PLUMB_BOB
    #: Which layout the file had (for messages and the log).
    source: str = ""

    def undistort_px(self, uv: Array) -> Array:
        """Distorted pixels -> the pixels an ideal pin-hole camera K would see (float64)."""
        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if not np.any(self.dist):
            return pts.reshape(-1, 2).copy()
        if self.model == EQUIDISTANT:
            out = cv2.fisheye.undistortPoints(pts, self.K, self.dist.reshape(4, 1), P=self.K)
        else:
            out = cv2.undistortPoints(pts, self.K, self.dist, P=self.K)
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)

    def normalized(self, uv: Array) -> Array:
        """Distorted pixels -> normalized image coordinates (x, y) = ((u - u0) / px, (v - v0) / py)."""
        ideal = self.undistort_px(uv)
        K = self.K
        y = (ideal[:, 1] - K[1, 2]) / K[1, 1]
        x = (ideal[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.column_stack((x, y))


@contextlib.contextmanager
def quiet_opencv() -> Iterator[None]:
    """OpenCV logs warnings to stderr on a failed open; the error line says it better."""
    log = cv2.utils.logging
    old = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        log.setLogLevel(old)


#: Calibration files are small; a bigger one is not one (and not worth parsing).
MAX_BYTES = 1 << 20


def _from_node(node: cv2.FileNode) -> object:
    """A FileStorage node as plain Python (maps, lists, floats, strings; matrices as lists)."""
    if node.empty() or node.isNone():
        return None
    if node.isMap():
        with contextlib.suppress(cv2.error, SystemError):
            m = node.mat()
            if m is not None:
                return np.asarray(m, dtype=np.float64).tolist()
        return {k: _from_node(node.getNode(k)) for k in node.keys()}
    if node.isSeq():
        return [_from_node(node.at(i)) for i in range(node.size())]
    if node.isString():
        return node.string()
    if node.isReal() or node.isInt():
        return float(node.real())
    return None


def _read_tree(p: Path, where: str) -> dict:
    """The file as a Python mapping: OpenCV's own YAML/XML through cv2.FileStorage, JSON through
    json, any other YAML (ROS, Kalibr: block sequences OpenCV's parser rejects) through PyYAML."""
    import json

    import yaml

    raw = p.read_bytes()
    if len(raw) > MAX_BYTES:
        raise ConfigError(f"{where}: {len(raw)} bytes, not a calibration file (at most {MAX_BYTES})")
    head = raw.lstrip()[:64]
    tree: object = None
    first_error: str | None = None
    # OpenCV's own files (its YAML directive, XML, !!opencv-matrix tags) go to its own reader.
    opencv = head.startswith((b"%YAML", b"<?xml", b"<opencv_storage")) or b"!!opencv-matrix" in raw
    if not opencv:
        try:
            text = raw.decode("utf-8")
            tree = json.loads(text) if head.startswith(b"{") else yaml.safe_load(text)
        except (UnicodeDecodeError, ValueError, yaml.YAMLError) as exc:
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            opencv, first_error = True, msg[:200]  # FileStorage may still read it
    if opencv:
        try:
            with quiet_opencv():
                fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        except Exception as exc:  # cv2.error, or SystemError wrapping it
            msg = first_error or str(exc.__cause__ or exc).strip().splitlines()[-1]
            raise ConfigError(f"{where}: not an OpenCV YAML/XML/JSON file ({msg})") from None
        if not fs.isOpened():
            raise ConfigError(f"{where}: not an OpenCV YAML/XML/JSON file")
        try:
            tree = _from_node(fs.root())
        except (UnicodeDecodeError, ValueError, cv2.error, SystemError) as exc:
            msg = first_error or str(exc).strip().splitlines()[-1][:200]
            raise ConfigError(f"{where}: not an OpenCV YAML/XML/JSON file ({msg})") from None
        finally:
            fs.release()
    if not isinstance(tree, dict):
        raise ConfigError(f"{where}: not an OpenCV YAML/XML/JSON file (no top-level mapping)")
    return tree


#: A calibration holds tens of numbers; a field that nests more is not one (YAML aliases can
#: make a 1 KB file a structure of billions of items: do not walk it).
MAX_ITEMS = 4096


def _values(v: object, budget: list[int] | None = None) -> Array | None:
    """Numbers of a value: a (nested) list, {rows, cols, data} (ROS; OpenCV JSON's type_id), a scalar."""
    budget = [MAX_ITEMS] if budget is None else budget
    budget[0] -= 1
    if budget[0] < 0:
        return None
    if v is None or isinstance(v, (str, bool)):
        return None
    if isinstance(v, dict):
        vals = _values(v.get("data"), budget)
        rows, cols = v.get("rows"), v.get("cols")
        if vals is not None and rows is not None and cols is not None:
            with contextlib.suppress(ValueError, TypeError):
                return vals.reshape(int(rows), int(cols))
        return vals
    if isinstance(v, list):
        items = []
        for x in v:
            item = _values(x, budget)
            if item is None:
                return None
            items.append(item)
        if budget[0] < 0:
            return None
        try:
            return np.asarray(items, dtype=np.float64)
        except ValueError:
            return None
    if isinstance(v, (int, float)):
        return np.asarray(float(v), dtype=np.float64)
    return None


def _string(v: object) -> str | None:
    return v.strip() if isinstance(v, str) else None


def _model(name: str | None, where: str, field: str) -> str | None:
    if name is None:
        return None
    key = name.strip().lower()
    if key in ("", "none"):
        return None
    if key not in MODEL_NAMES:
        known = "plumb_bob, rational_polynomial, equidistant (fisheye); Kalibr radtan, equidistant"
        raise ConfigError(f"{where}: {field}: {name!r} is not a lens model spjctl can undistort ({known})")
    return MODEL_NAMES[key]


def _kalibr(cam: dict, where: str) -> CameraCalibration:
    w = f"{where}: cam0"
    cm = _string(cam.get("camera_model"))
    if cm != "pinhole":
        raise ConfigError(f"{w}.camera_model: {cm!r}: only Kalibr's pinhole camera model is supported")
    intr = _values(cam.get("intrinsics"))
    if intr is None or intr.size != 4:
        raise ConfigError(f"{w}.intrinsics: needs [fu, fv, pu, pv]")
    fu, fv, pu, pv = (float(x) for x in intr.reshape(-1))
    K = np.array([[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]])
    name = _string(cam.get("distortion_model"))
    model = _model(name, w, "distortion_model") or PLUMB_BOB
    dist = _values(cam.get("distortion_coeffs"))
    dist = np.zeros(4) if dist is None and name in (None, "none") else dist
    if dist is None:
        raise ConfigError(f"{w}.distortion_coeffs: missing")
    res = _values(cam.get("resolution"))
    if res is None or res.size != 2:
        raise ConfigError(f"{w}.resolution: needs [width, height]")
    return _checked(K, dist.reshape(-1), res.reshape(-1)[0], res.reshape(-1)[1], model, "kalibr", w)


def _checked(
    K: Array, dist: Array, w: float, h: float, model: str | None, source: str, where: str
) -> CameraCalibration:
    if K.size != 9:
        raise ConfigError(f"{where}: camera_matrix: needs 3x3 values, got {K.size}")
    K = K.reshape(3, 3).astype(np.float64)
    if not np.all(np.isfinite(K)) or not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])):
        raise ConfigError(f"{where}: camera_matrix: not a camera matrix [[fx,0,cx],[0,fy,cy],[0,0,1]]")
    dist = np.asarray(dist, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(dist)):
        raise ConfigError(f"{where}: distortion_coefficients: not finite")
    if model is None:
        if dist.size not in DIST_SIZES:
            raise ConfigError(f"{where}: distortion_coefficients: needs 4, 5, 8, 12 or 14 values, got {dist.size}")
        model = PLUMB_BOB if dist.size <= 5 else RATIONAL
    elif dist.size not in MODEL_SIZES[model]:
        want = " or ".join(str(n) for n in MODEL_SIZES[model])
        raise ConfigError(f"{where}: distortion_coefficients: the {model} model takes {want} values, got {dist.size}")
    if not all(math.isfinite(v) and v > 0 and v == int(v) for v in (w, h)):
        raise ConfigError(f"{where}: image_width/image_height: positive integers needed")
    return CameraCalibration(K, dist, int(w), int(h), model, source)


def load_calibration(path: str | Path) -> CameraCalibration:
    """Read a calibration file (ROS, OpenCV, Kalibr); a ConfigError names the file and what is wrong."""
    p = Path(path)
    where = f"{p}: camera.calibration"
    if not p.is_file():
        raise ConfigError(f"{where}: no such file")
    tree = _read_tree(p, where)
    cam0 = tree.get("cam0")
    if isinstance(cam0, dict):
        return _kalibr(cam0, where)
    found: dict[str, Array] = {}
    for name, aliases in FIELDS.items():
        for a in aliases:
            v = _values(tree.get(a))
            if v is not None:
                found[name] = v
                break
    source = "ros" if _string(tree.get("distortion_model")) is not None else "opencv"
    res = _values(tree.get("cameraResolution"))  # opencv_interactive-calibration
    if res is not None and res.size == 2 and "image_width" not in found and "image_height" not in found:
        found["image_width"], found["image_height"] = res.reshape(-1)[:1], res.reshape(-1)[1:]
        source = "opencv-interactive"
    missing = [n for n in FIELDS if n not in found]
    if missing:
        raise ConfigError(f"{where}: missing field(s): {', '.join(missing)}")
    model = _model(_string(tree.get("distortion_model")), where, "distortion_model")
    fish = _values(tree.get("fisheye_model"))  # OpenCV's calibration sample, -fisheye
    if model is None and fish is not None and fish.size == 1 and float(fish.reshape(-1)[0]) != 0.0:
        model = EQUIDISTANT
    w, h = (float(found[k].reshape(-1)[0]) for k in ("image_width", "image_height"))
    return _checked(found["camera_matrix"], found["distortion_coefficients"], w, h, model, source, where)


def pinhole(px: float, py: float, u0: float, v0: float, width: int, height: int) -> CameraCalibration:
    """A calibration without distortion (``camera.px/py/u0/v0``, or a VisionConfig reading)."""
    K = np.array([[px, 0.0, u0], [0.0, py, v0], [0.0, 0.0, 1.0]])
    return CameraCalibration(K, np.zeros(5), int(width), int(height), PLUMB_BOB, "config")
