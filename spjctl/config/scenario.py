"""The study a run sets up: the ``scenario`` (start pose), the ``target`` and the ``inject``ed errors."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from spjctl.config.base import _Model

#: A coordinate of the start translation (m): the target within 100 m, as target.desired_depth.
_Coordinate = Annotated[float, Field(ge=-100, le=100)]


class ScenarioConfig(_Model):
    """Start pose: cMo0 = Rz(roll) . T(translation) . cdMo . Ry(tilt) (SPEC section 3).

    ``translation`` moves the target in the camera frame; ``tilt_deg`` turns
    the target about its own y axis.
    """

    roll_deg: float = Field(
        180.0, ge=-360, le=360,
        description="start rotation about the optical axis from the desired pose (deg; the paper's 'rotation error', "
        "Table 1: 90..180)",
    )
    translation: tuple[_Coordinate, _Coordinate, _Coordinate] = Field(
        (0.0, 0.0, 0.0), description="start translation of the target in the camera frame (m), each within +-100"
    )
    tilt_deg: float = Field(
        0.0, ge=-180, le=180, description="start turn of the target about its own y axis (deg)"
    )


class TargetConfig(_Model):
    """Planar square target of 4 points (paper Table 4: +-0.045 m) at the desired depth."""

    # Physical ranges (m): beyond them the interaction matrix under- or overflows.
    half_size: float = Field(
        0.045, ge=1e-4, le=10, description="half the side of the square of 4 points (m; Table 4: 0.045)"
    )
    desired_depth: float = Field(
        1.0, ge=1e-3, le=100, description="depth Z* of the target at the desired pose (m), along the optical axis"
    )


class InjectConfig(_Model):
    """Errors injected into a simulation study (simulator drivers only; drivers.inject).

    Random draws (the hand-eye error's axes, the dropped frames) come from ``seed``
    and the values drawn are recorded in the log (driver_info.injected). Pixel noise
    is ``camera.noise_px``.
    """

    depth_scale: float = Field(
        1.0, ge=0.01, le=100,
        description="the depths given to the law are depth_scale x the camera.depth source (0.01..100)",
    )
    fx: float = Field(
        0.0, gt=-1, le=10,
        description="relative error of the focal length px the controller believes: px' = px (1 + fx); -1 < fx <= 10",
    )
    fy: float = Field(
        0.0, gt=-1, le=10,
        description="relative error of the focal length py the controller believes: py' = py (1 + fy); -1 < fy <= 10",
    )
    cx: float = Field(
        0.0, ge=-16384, le=16384, description="error of the believed principal point column (px): u0' = u0 + cx"
    )
    cy: float = Field(
        0.0, ge=-16384, le=16384, description="error of the believed principal point row (px): v0' = v0 + cy"
    )
    eMc_rot_deg: float = Field(
        0.0, ge=0, le=180,
        description="hand-eye error: the believed eMc is the true one turned by this angle about a random axis "
        "(deg, seeded)",
    )
    eMc_trans_mm: float = Field(
        0.0, ge=0, le=1000,
        description="hand-eye error: and shifted by this length in a random direction (mm, seeded), <= 1000",
    )
    latency_frames: int = Field(
        0, ge=0, le=100_000,
        description="the camera reading the loop gets is this many periods old (the joint state is not)",
    )
    drop_rate: float = Field(
        0.0, ge=0, lt=1,
        description="probability that a frame is lost (reading invalid, reason frame_dropped; seeded), 0 <= p < 1",
    )

    def active(self) -> bool:
        return self != InjectConfig()
