"""Kinova Gen3 (7-DoF and 6-DoF) with the vision module, from Kinova's published description.

Facts carried over from Kinovarobotics/ros2_kortex, ``kortex_description/arms/gen3/``:

* Joint origins (xyz, rpy as published, 3.1416 and 1.5708 included) and axes
  (all z): ``7dof/urdf/GEN3_URDF_V12_vision.urdf`` and
  ``6dof/urdf/GEN3-6DOF_VISION_URDF_ARM_V01.urdf``, up to the fixed
  ``EndEffector`` joint. Continuous joints: 1, 3, 5, 7 (7-DoF); 1, 4, 6 (6-DoF).
* Camera: the vision module's ``color_module`` joint of ``gen3_macro.xacro``
  (the real module, not the Gazebo one): ``camera_color_frame`` at
  (0, 0.05639, -0.00305) m, rpy (pi, pi, 0) from ``end_effector_link``. Its z
  axis is the tool axis, out of the wrist: an optical frame (z forward).
* Position limits of the limited joints: the current ``gen3_macro.xacro``
  (the 6-DoF's read here; the 7-DoF's as SPEC section 6 quotes it): +-2.24,
  +-2.57, +-2.09 rad (7-DoF joints 2, 4, 6; 6-DoF joints 2, 3, 5). The V12 /
  V01 URDF files carry older, wider ones (+-2.41, +-2.66, +-2.23): the model
  keeps the narrower, current values.
* Speeds: ``7dof/config/joint_limits.yaml`` maximum_velocities, 0.8727 rad/s
  (50 deg/s) on every joint, the same as the V12 / V01 URDFs' velocity
  attributes: ``qdot_max``. The actuators' own maxima of the xacro, 1.3963
  (large actuators) and 1.2218 rad/s (small), are kept as
  ``qdot_max_actuator``. Accelerations: joint_limits.yaml's
  maximum_accelerations (7-DoF).
* Intrinsics: Kinova's default colour calibration of the vision module at
  640x480 (Kinovarobotics/ros_kortex_vision,
  ``launch/calibration/default_color_calib_640x480.ini``: fx 653.68229,
  fy 651.855994, cx 311.753415, cy 232.400954, no distortion). A real arm's
  own values come from its VisionConfig service or a calibration file.

End-effector frame e (of eJe and eMc): Kinova's ``end_effector_link`` turned
pi about x, so that z_e is the last joint's axis (as for the Jaco-2 model) and
eJe's roll column is (0, 0, 0, 0, 0, 1) up to the published 3.1416 ~ pi:
the part Jacobian's alpha = 1 on the roll joint then turns the camera the way
the joint does. eMc = Rx(pi) . (color_module origin).

Home (Kinova's): (0, 15, 180, 230, 0, 55, 90) deg on the 7-DoF; the model's
q0 is it with joint 4 read in (-180, 180] (230 -> -130 deg, inside +-2.57 rad).
The 6-DoF's start is (0, 15, -130, 0, 55, 90) deg: the 7-DoF Home without its
joint 3 (the 6-DoF's elbow origin turns by pi where the 7-DoF's joint 3 sits
at 180 deg); its camera pose is within a few mm of the 7-DoF Home's (tested).
"""

from __future__ import annotations

import math

import numpy as np

from drivers.models.robot import RobotModel
from spjctl.geometry import homogeneous, rot_x
from spjctl.kinematics import URDFChain, URDFJoint, origin_matrix

PI = math.pi
INF = math.inf

#: Published joint origins (xyz m, rpy rad) of GEN3_URDF_V12_vision.urdf, Actuator1..7.
GEN3_7DOF_ORIGINS: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (
    ((0.0, 0.0, 0.15643), (3.1416, 2.7629e-18, -4.9305e-36)),
    ((0.0, 0.005375, -0.12838), (1.5708, 2.1343e-17, -1.1102e-16)),
    ((0.0, -0.21038, -0.006375), (-1.5708, 1.2326e-32, -2.9122e-16)),
    ((0.0, 0.006375, -0.21038), (1.5708, -6.6954e-17, -1.6653e-16)),
    ((0.0, -0.20843, -0.006375), (-1.5708, 2.2204e-16, -6.373e-17)),
    ((0.0, 0.00017505, -0.10593), (1.5708, 9.2076e-28, -8.2157e-15)),
    ((0.0, -0.10593, -0.00017505), (-1.5708, -5.5511e-17, 9.6396e-17)),
)
#: Fixed joint EndEffector (Bracelet_Link -> EndEffector_Link).
GEN3_7DOF_END_EFFECTOR = ((0.0, 0.0, -0.0615250000000001), (3.14159265358979, 1.09937075168372e-32, 0.0))

#: Published joint origins of GEN3-6DOF_VISION_URDF_ARM_V01.urdf, Actuator1..6.
GEN3_6DOF_ORIGINS: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (
    ((0.0, 0.0, 0.15643), (-3.1416, 0.0, 0.0)),
    ((0.0, 0.005375, -0.12838), (1.5708, 0.0, 0.0)),
    ((0.0, -0.41, 0.0), (3.1416, 0.0, 0.0)),
    ((0.0, 0.20843, -0.006375), (1.5708, 0.0, 0.0)),
    ((0.0, -0.00017505, -0.10593), (-1.5708, 0.0, 0.0)),
    ((0.0, 0.10593, -0.00017505), (1.5708, 0.0, 0.0)),
)
GEN3_6DOF_END_EFFECTOR = ((0.0, 0.0, -0.061525), (3.1416, 0.0, -3.1416))

#: gen3_macro.xacro, joint color_module (end_effector_link -> camera_color_frame), both arms.
COLOR_MODULE = ((0.0, 0.05639, -0.00305), (3.14159265358979, 3.14159265358979, 0.0))

#: e = Kinova's end_effector_link turned pi about x (z_e along the last joint's axis).
EE_FROM_KINOVA_EE = homogeneous(rot_x(PI))

#: Limits (rad) of the limited joints, current gen3_macro.xacro.
J_LARGE_LIMIT, J_ELBOW_LIMIT, J_WRIST_LIMIT = 2.24, 2.57, 2.09
#: joint_limits.yaml maximum_velocities (rad/s), maximum_accelerations (rad/s^2).
SPEED_LIMIT_7DOF = (0.8727,) * 7
ACCEL_LIMIT_7DOF = (1.0, 1.0, 1.0, 1.0, 10.0, 10.0, 10.0)
#: The V01 URDF's velocity attributes (rad/s).
SPEED_LIMIT_6DOF = (0.8727,) * 6
#: gen3_macro.xacro velocity attributes: the actuators' maxima (rad/s).
ACTUATOR_SPEED_7DOF = (1.3963, 1.3963, 1.3963, 1.3963, 1.2218, 1.2218, 1.2218)
ACTUATOR_SPEED_6DOF = (1.3963, 1.3963, 1.3963, 1.2218, 1.2218, 1.2218)

HOME_7DOF_DEG = (0.0, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0)
Q0_7DOF_DEG = (0.0, 15.0, 180.0, -130.0, 0.0, 55.0, 90.0)
Q0_6DOF_DEG = (0.0, 15.0, -130.0, 0.0, 55.0, 90.0)

#: Kinova's default 640x480 colour calibration (px, py, u0, v0).
INTRINSICS_640 = (653.68229, 651.855994, 311.753415, 232.400954)


def _chain(origins, end_effector) -> URDFChain:  # type: ignore[no-untyped-def]
    return URDFChain(
        joints=tuple(URDFJoint(xyz, rpy) for xyz, rpy in origins),
        tool=origin_matrix(*end_effector) @ EE_FROM_KINOVA_EE,
    )


#: eMc: the colour sensor frame in e.
EMC = EE_FROM_KINOVA_EE @ origin_matrix(*COLOR_MODULE)

CHAIN_7DOF = _chain(GEN3_7DOF_ORIGINS, GEN3_7DOF_END_EFFECTOR)
CHAIN_6DOF = _chain(GEN3_6DOF_ORIGINS, GEN3_6DOF_END_EFFECTOR)

_L, _E, _W = J_LARGE_LIMIT, J_ELBOW_LIMIT, J_WRIST_LIMIT

GEN3 = RobotModel(
    name="gen3",
    chain=CHAIN_7DOF,
    eMc=EMC,
    joint_limits={
        "hardware": (
            np.array([-INF, -_L, -INF, -_E, -INF, -_W, -INF]),
            np.array([INF, _L, INF, _E, INF, _W, INF]),
        )
    },
    qdot_max=np.array(SPEED_LIMIT_7DOF),
    q0=np.radians(Q0_7DOF_DEG),
    roll_joint=6,
    intrinsics_640=INTRINSICS_640,
    source="Kinovarobotics/ros2_kortex kortex_description/arms/gen3/7dof (GEN3_URDF_V12_vision.urdf, "
    "gen3_macro.xacro, config/joint_limits.yaml); ros_kortex_vision default colour calibration",
    accel_max=np.array(ACCEL_LIMIT_7DOF),
    qdot_max_actuator=np.array(ACTUATOR_SPEED_7DOF),
    link_radius=0.04,
)

GEN3_6DOF = RobotModel(
    name="gen3-6dof",
    chain=CHAIN_6DOF,
    eMc=EMC,
    joint_limits={
        "hardware": (
            np.array([-INF, -_L, -_E, -INF, -_W, -INF]),
            np.array([INF, _L, _E, INF, _W, INF]),
        )
    },
    qdot_max=np.array(SPEED_LIMIT_6DOF),
    q0=np.radians(Q0_6DOF_DEG),
    roll_joint=5,
    intrinsics_640=INTRINSICS_640,
    source="Kinovarobotics/ros2_kortex kortex_description/arms/gen3/6dof (GEN3-6DOF_VISION_URDF_ARM_V01.urdf, "
    "gen3_macro.xacro); ros_kortex_vision default colour calibration",
    qdot_max_actuator=np.array(ACTUATOR_SPEED_6DOF),
    link_radius=0.04,
)
