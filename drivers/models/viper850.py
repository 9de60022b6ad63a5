"""Adept Viper850 (6-DoF), the paper's simulated arm: ViSP's vpViper850 (SPEC section 3).

Standard DH, the end-effector frame e 0.1816 m past joint 6 (SPEC's DH table;
eJe and eMc refer to it), the mechanical flange 0.08 m past joint 6 (at q = 0
it sits at (0.35, 0, 0.82) m as SPEC states), the simulator's hand-eye eMc
and intrinsics, 0.7 rad/s joint-velocity saturation (ViSP's default). Two
joint-limit tables: the arm's ("hardware") and vpSimulatorViper850's
("simulator").
"""

from __future__ import annotations

import math

import numpy as np

from drivers.models.robot import RobotModel
from spjctl.geometry import homogeneous, rxyz, translation
from spjctl.kinematics import DHChain, DHRow

PI = math.pi
NAME = "viper850"

CHAIN = DHChain(
    rows=(
        DHRow(0.075, 0.335, -PI / 2),
        DHRow(0.365, 0.0, 0.0),
        DHRow(0.090, 0.0, -PI / 2, offset=-PI),
        DHRow(0.0, 0.405, PI / 2),
        DHRow(0.0, 0.0, -PI / 2),
        DHRow(0.0, 0.0, 0.0, offset=-PI),
    ),
    tool=translation(0.0, 0.0, 0.1816),
)

#: Mechanical flange from DH frame 6 (the tool frame e is 0.1016 m further).
FLANGE = translation(0.0, 0.0, 0.08)

#: ViSP vpSimulatorViper850 camera mount.
EMC = homogeneous(
    rxyz(math.radians(0.1527764261), math.radians(1.285092455), math.radians(-90.75777848)),
    np.array([-0.04558630174, -0.00134326752, 0.001000828017]),
)

HARDWARE_LIMITS_DEG = (
    np.array([-170.0, -190.0, -29.0, -190.0, -120.0, -360.0]),
    np.array([170.0, 45.0, 256.0, 190.0, 120.0, 360.0]),
)
SIMULATOR_LIMITS_DEG = (
    np.array([-50.0, -135.0, -40.0, -190.0, -110.0, -184.0]),
    np.array([50.0, -40.0, 215.0, 190.0, 110.0, 184.0]),
)
SPEED_LIMIT = 0.7  # rad/s, ViSP's default saturation
Q0 = np.array([0.0, -PI / 2, PI, 0.0, PI / 2, 0.0])
INTRINSICS_640 = (868.0, 869.0, 320.0, 240.0)  # px, py, u0, v0
ROLL_JOINT = 5


def joint_limits(which: str = "hardware") -> tuple[np.ndarray, np.ndarray]:
    return MODEL.limits(which)


MODEL = RobotModel(
    name=NAME,
    chain=CHAIN,
    eMc=EMC,
    joint_limits={
        "hardware": (np.radians(HARDWARE_LIMITS_DEG[0]), np.radians(HARDWARE_LIMITS_DEG[1])),
        "simulator": (np.radians(SIMULATOR_LIMITS_DEG[0]), np.radians(SIMULATOR_LIMITS_DEG[1])),
    },
    qdot_max=np.full(6, SPEED_LIMIT),
    q0=Q0,
    roll_joint=ROLL_JOINT,
    intrinsics_640=INTRINSICS_640,
    source="ViSP vpViper850 / vpSimulatorViper850 (SPEC section 3)",
    flange=FLANGE,
)
