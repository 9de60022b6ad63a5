"""Kinova Jaco-2 j2s7s300 (7-DoF, spherical wrist): kinematic model and PyBullet driver.

Model (SPEC section 3): Kinova's classic DH table, all a = 0, the base turned
pi about x, theta_1 = -q1 and theta_i = q_i for i = 2..7 (``DHChain`` rows with
``sign = -1`` on joint 1). DH frame 7 is the gripper frame g (z along the tool
axis, out of the wrist). The end-effector frame e of eJe and eMc is g turned
pi about x (``CHAIN.tool``): same origin, z along joint 7's axis. That makes
eJe's roll column exactly (0, 0, 0, 0, 0, 1), as the Viper850's is, so the
part Jacobian's alpha = 1 on joint 7 (paper section IV-G) turns the camera
the way joint 7 does. (With e = g, joint 7 turns about -z_e, alpha = +1 has
the wrong sign and roll-first mode holds the camera at 180 deg: measured.)
The URDF that PyBullet loads, ``drivers/urdf/jaco2.urdf``, is generated from
this model (``python -m drivers.urdf_gen``; primitive shapes, no Kinova
meshes), and the tests check its forward kinematics against :data:`CHAIN`.

Joint angles q are the DH table's. Kinova's ROS URDF (its joint origins are
quoted in SPEC) measures joints 1, 2, 4 and 6 the other way (not only J1):
the rotations agree exactly with q_dh = :data:`ROS_SIGN` * q_ros (mod 2 pi),
the ROS end-effector frame being g turned by Rz(-pi/2), but that URDF puts
the elbow offset on the other side of the arm (11.4 mm at J5 less 1.6 mm at
J2, against e2 = 9.8 mm): positions differ by up to 22.8 mm
(:func:`from_ros_angles`, tested). Which side the real arm has is for the
real-robot adapter to settle; IBVS tolerates a centimetre of model error.
The joint ranges of the limited joints are symmetric about pi, so they read
the same in both conventions.

Camera: the paper's hand-eye offset (x 2.6, y 7.5, z -11.8 mm) in the gripper
frame g, camera axes = g axes (optical axis along the tool axis, out of the
wrist): eMc = eMg . T(2.6, 7.5, -11.8 mm) with eMg = Rx(pi). Joint 7 rolls the
camera (``roll_joint`` 6, 0-based), joint 6 pitches and joint 5 yaws it, as
in the paper's section IV-G. Intrinsics: a 640x480 colour stream of the
Intel D415 the paper used (fx = fy = 615 px, centred).

Speeds: 36 deg/s on J1-J4, 48 deg/s on J5-J7 (per-joint ``qdot_max``;
saturation scales the whole command vector, :func:`spjctl.laws.saturate`).
"""

from __future__ import annotations

import math

import numpy as np

from drivers.models.robot import RobotModel
from spjctl.geometry import homogeneous, rot_x, translation
from spjctl.kinematics import DHChain, DHRow

PI = math.pi
NAME = "jaco2"

# Link lengths (m), SPEC section 3 / Kinova's DH document.
D1, D2, D3, D4, D5, D6, D7, E2 = 0.2755, 0.205, 0.205, 0.2073, 0.1038, 0.1038, 0.160, 0.0098

CHAIN = DHChain(
    rows=(
        DHRow(0.0, -D1, PI / 2, sign=-1.0),
        DHRow(0.0, 0.0, PI / 2),
        DHRow(0.0, -(D2 + D3), PI / 2),
        DHRow(0.0, -E2, PI / 2),
        DHRow(0.0, -(D4 + D5), PI / 2),
        DHRow(0.0, 0.0, PI / 2),
        DHRow(0.0, -(D6 + D7), PI),
    ),
    base=homogeneous(rot_x(PI)),
    tool=homogeneous(rot_x(PI)),  # e = gripper frame g turned pi about x (z along joint 7's axis)
)

#: Gripper frame g (DH frame 7) in e, and the camera in g (the paper's hand-eye calibration).
EMG = homogeneous(rot_x(PI))
GMC = translation(0.0026, 0.0075, -0.0118)

#: Hand-eye transform eMc: camera 2.6, 7.5, -11.8 mm from the gripper frame, axes parallel to g.
EMC = EMG @ GMC

#: Continuous joints 1, 3, 5, 7; J2 47-313 deg, J4 30-330 deg, J6 65-295 deg.
LIMITS_DEG = (
    np.array([-np.inf, 47.0, -np.inf, 30.0, -np.inf, 65.0, -np.inf]),
    np.array([np.inf, 313.0, np.inf, 330.0, np.inf, 295.0, np.inf]),
)
SPEED_LIMIT = np.radians([36.0, 36.0, 36.0, 36.0, 48.0, 48.0, 48.0])  # rad/s

#: Kinova's "Home" in its ROS angles (SPEC) and the sign map to this model's angles.
HOME_ROS = np.array([4.71, 2.84, 0.00, 0.75, 4.62, 4.48, 4.88])
ROS_SIGN = np.array([-1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0])

#: Start pose: the arm in a vertical plane (J3 = J5 = 0), the wrist bent so that the
#: camera looks straight down (optical axis -z of the base, image x along base x)
#: from (0.20, -0.28, 0.40) m, like the paper's target on a table beneath the arm.
#: J2/J4/J6 are 128/58/31 deg inside their limits. The target is placed on that
#: axis, fMo = fMc(q0) cMo0; the Tables 8-9 start (0.561 m) puts it 0.16 m below the base.
Q0 = np.array([2.2268, 3.0758, 0.0, 4.7516, 0.0, 1.6758, 4.0563])

INTRINSICS_640 = (615.0, 615.0, 320.0, 240.0)  # px, py, u0, v0
ROLL_JOINT = 6


def from_ros_angles(q_ros: np.ndarray) -> np.ndarray:
    """This model's q from Kinova ROS URDF angles, wrapped to [0, 2 pi)."""
    return np.mod(ROS_SIGN * np.asarray(q_ros, dtype=float), 2 * PI)


def joint_limits() -> tuple[np.ndarray, np.ndarray]:
    return MODEL.limits("hardware")


MODEL = RobotModel(
    name=NAME,
    chain=CHAIN,
    eMc=EMC,
    joint_limits={"hardware": (np.radians(LIMITS_DEG[0]), np.radians(LIMITS_DEG[1]))},
    qdot_max=SPEED_LIMIT,
    q0=Q0,
    roll_joint=ROLL_JOINT,
    intrinsics_640=INTRINSICS_640,
    source="Kinova j2s7s300 classic DH, limits and speeds (SPEC section 3); camera: the paper's section IV-G",
    link_radius=0.035,
)
