"""A robot model as data: kinematic chain, limits, speeds, camera mount, intrinsics, start pose.

Pure data and math (NumPy and the kinematics of :mod:`spjctl.kinematics`):
no PyBullet, no driver, no config. The simulator (:mod:`drivers.sim`), the
URDF writer (:mod:`drivers.urdf_gen`), the Kortex adapter and config checks
all read the same :class:`RobotModel`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from spjctl.kinematics import KinematicChain

Array = np.ndarray


def _frozen(a: Array | None) -> Array | None:
    if a is None:
        return None
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)  # module-level tables are shared: nobody may change them in place
    return out


@dataclass(frozen=True)
class RobotModel:
    """Everything spjctl needs to know about an arm with an eye-in-hand camera.

    Angles in rad, speeds in rad/s, lengths in m. ``joint_limits`` holds named
    tables (``"hardware"`` always; ``"simulator"`` where a simulator of the
    arm uses other ones, as ViSP's Viper850 does); a continuous joint has
    -inf/+inf. ``eMc`` is the camera in the end-effector frame e of ``chain``.
    ``intrinsics_640`` are (px, py, u0, v0) of a 640x480 image (scaled for
    other sizes by the camera). ``roll_joint`` (0-based) turns the camera
    about its optical axis (the part Jacobian's default entry).
    """

    name: str
    chain: KinematicChain
    eMc: Array
    joint_limits: dict[str, tuple[Array, Array]]
    qdot_max: Array
    q0: Array
    roll_joint: int
    intrinsics_640: tuple[float, float, float, float]
    #: Where the numbers come from (shown by ``spjctl drivers`` and in docs).
    source: str = ""
    #: Acceleration limits (rad/s^2) where published; None otherwise.
    accel_max: Array | None = None
    #: The manufacturer's own maximum joint speeds, when they differ from ``qdot_max``.
    qdot_max_actuator: Array | None = None
    #: Mechanical flange in the last joint frame (drawn in the URDF when given).
    flange: Array | None = None
    #: Radius of the URDF's primitive link shapes (m): looks only.
    link_radius: float = 0.04
    #: The URDF this model's simulator loads (generated, ``drivers/urdf/``).
    urdf_file: str = field(default="")

    def __post_init__(self) -> None:
        n = self.chain.n
        object.__setattr__(self, "eMc", _frozen(self.eMc))
        object.__setattr__(self, "qdot_max", _frozen(self.qdot_max))
        object.__setattr__(self, "q0", _frozen(self.q0))
        object.__setattr__(self, "accel_max", _frozen(self.accel_max))
        object.__setattr__(self, "qdot_max_actuator", _frozen(self.qdot_max_actuator))
        object.__setattr__(self, "flange", _frozen(self.flange))
        object.__setattr__(
            self, "joint_limits", {k: (_frozen(lo), _frozen(hi)) for k, (lo, hi) in self.joint_limits.items()}
        )
        if not self.urdf_file:
            object.__setattr__(self, "urdf_file", f"{self.name}.urdf")
        # A model that contradicts itself is a programming error: say so at import.
        for what, a in (("qdot_max", self.qdot_max), ("q0", self.q0)):
            if a.shape != (n,):
                raise ValueError(f"model {self.name}: {what} has {a.size} values for {n} joints")
        if "hardware" not in self.joint_limits:
            raise ValueError(f"model {self.name}: no 'hardware' joint-limit table")
        for table, (lo, hi) in self.joint_limits.items():
            if lo.shape != (n,) or hi.shape != (n,) or not np.all(lo < hi):
                raise ValueError(f"model {self.name}: joint-limit table {table!r} is not n ordered pairs")
        if not 0 <= self.roll_joint < n:
            raise ValueError(f"model {self.name}: roll_joint {self.roll_joint} out of range")
        if not np.all(self.qdot_max > 0):
            raise ValueError(f"model {self.name}: qdot_max must be positive")

    @property
    def n(self) -> int:
        return self.chain.n

    def limits(self, which: str = "hardware") -> tuple[Array, Array]:
        """(q_min, q_max) of a named table; KeyError naming the tables the model has."""
        try:
            return self.joint_limits[which]
        except KeyError:
            have = ", ".join(sorted(self.joint_limits))
            raise KeyError(f"model {self.name} has no {which!r} joint limits (it has: {have})") from None

    @property
    def continuous(self) -> Array:
        """True for the joints without position limits."""
        lo, hi = self.limits("hardware")
        return ~(np.isfinite(lo) & np.isfinite(hi))

    def fMc(self, q: Array) -> Array:
        """Camera pose in the base frame, float64: fMe(q) . eMc."""
        return self.chain.fMe(q) @ self.eMc

    def eJe(self, q: Array) -> Array:
        return self.chain.eJe(q)

