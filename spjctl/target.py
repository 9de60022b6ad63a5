"""The target model and the desired features derived from it.

The target is a planar square of 4 points in its own frame (z = 0), ordered
(-h, -h), (h, -h), (h, h), (-h, h) like the paper's Table 4. Cameras return
features in this order. The desired camera pose is cdMo = T(0, 0, Z*).
"""

from __future__ import annotations

import math

import numpy as np

from spjctl.config import RunConfig, ScenarioConfig
from spjctl.geometry import rot_y, rot_z, translation

Array = np.ndarray


def square_points(half_size: float) -> Array:
    h = half_size
    return np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])


def project(cMo: Array, points_o: Array) -> tuple[Array, Array]:
    """Normalized image coordinates (k, 2) and depths (k,) of object points."""
    P = points_o @ cMo[:3, :3].T + cMo[:3, 3]
    Z = P[:, 2]
    return P[:, :2] / Z[:, None], Z


def desired_pose(desired_depth: float) -> Array:
    return translation(0.0, 0.0, desired_depth)


def initial_pose(scenario: ScenarioConfig, cdMo: Array) -> Array:
    """cMo0 = Rz(roll) . T(tx, ty, tz) . cdMo . Ry(tilt) (SPEC section 3 convention)."""
    M = np.eye(4)
    M[:3, :3] = rot_z(math.radians(scenario.roll_deg))
    M = M @ translation(*scenario.translation) @ cdMo
    R = np.eye(4)
    R[:3, :3] = rot_y(math.radians(scenario.tilt_deg))
    return M @ R


class Target:
    """Object points, desired pose and desired features for one config."""

    def __init__(self, cfg: RunConfig) -> None:
        self.points_o = square_points(cfg.target.half_size)
        self.cdMo = desired_pose(cfg.target.desired_depth)
        self.s_star, self.Z_star = project(self.cdMo, self.points_o)
        self.cMo0 = initial_pose(cfg.scenario, self.cdMo)
