"""Log schemas: topics, their JSON schemas, the schema version and the JSON encoding.

Messages are JSON (orjson: float64 values round-trip exactly) with a ``jsonschema`` per
topic, times in integer ns of the driver's clock. Topics are documented in
``docs/LOG_FORMAT.md``.
"""

from __future__ import annotations

import math
import platform
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np
import orjson

from spjctl import __version__

SCHEMA_VERSION = 1
MAGIC = b"\x89MCAP0\r\n"

T_OBS, T_CTRL, T_CMD, T_EVENT, T_TF, T_IMAGE = (
    "/spjctl/observation",
    "/spjctl/controller",
    "/spjctl/command",
    "/spjctl/events",
    "/tf",
    "/camera/image",
)

_num_array = {"type": "array", "items": {"type": ["number", "null"]}}
_time = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}

SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    T_OBS: (
        "spjctl.Observation",
        {
            "type": "object",
            "properties": {
                "k": {"type": "integer"},
                "t": {"type": "number"},
                "q": _num_array,
                "s": {**_num_array, "description": "normalized (x, y) per point, flattened"},
                "Z": _num_array,
                "cMo": {"type": ["array", "null"], "description": "pose estimate, 4x4 row-major"},
                "valid": {"type": "boolean"},
                "reason": {"type": "string"},
                "eJe": {"type": ["array", "null"], "description": "6 x n row-major"},
                "cMo_true": {"type": ["array", "null"]},
            },
        },
    ),
    T_CTRL: (
        "spjctl.ControllerState",
        {
            "type": "object",
            "properties": {
                "k": {"type": "integer"},
                "t": {"type": "number"},
                "law": {"type": "string"},
                "sigma": {"type": "integer", "description": "1 full law, 2 roll-first mode, 0 no switching"},
                "mode": {"type": "string"},
                "lam": {"type": ["number", "null"]},
                "delta_deg": {"type": ["number", "null"]},
                "err_norm": {"type": ["number", "null"]},
                "err_inf": {"type": ["number", "null"]},
                "cond": {"type": ["number", "null"]},
                "rank": {"type": "integer"},
                "tie_break": {"type": "boolean"},
                "held": {"type": "boolean"},
            },
        },
    ),
    T_CMD: (
        "spjctl.Command",
        {
            "type": "object",
            "properties": {
                "k": {"type": "integer"},
                "t": {"type": "number"},
                "qdot_cmd": _num_array,
                "qdot_applied": _num_array,
            },
        },
    ),
    T_EVENT: (
        "spjctl.Event",
        {
            "type": "object",
            "properties": {
                "t": {"type": ["number", "null"]},
                "kind": {"type": "string", "description": "mode_switch | safety_stop | end | ..."},
                "data": {"type": "object"},
            },
        },
    ),
    T_TF: (
        "foxglove.FrameTransforms",
        {
            "type": "object",
            "properties": {
                "transforms": {
                    "type": "array",
                    "items": {
                        "type": "object",
                        "properties": {
                            "timestamp": _time,
                            "parent_frame_id": {"type": "string"},
                            "child_frame_id": {"type": "string"},
                            "translation": {
                                "type": "object",
                                "properties": {k: {"type": "number"} for k in "xyz"},
                            },
                            "rotation": {
                                "type": "object",
                                "properties": {k: {"type": "number"} for k in "xyzw"},
                            },
                        },
                    },
                }
            },
        },
    ),
    T_IMAGE: (
        "foxglove.CompressedImage",
        {
            "type": "object",
            "properties": {
                "timestamp": _time,
                "frame_id": {"type": "string"},
                "data": {"type": "string", "contentEncoding": "base64"},
                "format": {"type": "string"},
            },
        },
    ),
}


def _dumps(obj: Any) -> bytes:
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)


def _ns(t: float) -> int:
    return int(round(t * 1e9)) if math.isfinite(t) else 0


def versions() -> dict[str, str]:
    """Versions of what shaped the numbers in a log."""
    out = {"spjctl": __version__, "python": platform.python_version(), "numpy": np.__version__}
    for pkg in ("mcap", "pybullet", "opencv-python-headless", "pydantic"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:  # pragma: no cover
            out[pkg] = "unknown"
    return out


