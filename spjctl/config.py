"""Run configuration: pydantic models, YAML loading and ``--set`` overrides.

Every field has a default, so an empty file is the paper's headline case
(Viper850, 180 deg pure rotation, SPJASM alpha = 1, epsilon = 45 deg, adaptive
gain (3.0, 0.3, 10)). Unknown fields are errors. Errors are reported as one
line naming the file and the dotted field (:class:`ConfigError`).

A config can move a real arm, so every number is checked at load: finite
everywhere (``allow_inf_nan=False``), positive where a limit, a period, a size
or a gain must be, integers within what the parts downstream accept, and
(:func:`check_for_driver`) per-joint values of the driver's joint count, q0
inside its joint limits, the part Jacobian on its joints; all before any
driver is built. YAML is read bounded: a file over :data:`MAX_CONFIG_BYTES`,
nesting or aliases expanding beyond :data:`MAX_YAML_NODES` values (an alias
bomb) are refused, and error messages quote inputs through a bounded repr.
"""

from __future__ import annotations

import copy
import ipaddress
import math
import os
import re
import reprlib
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    SecretStr,
    ValidationError,
    WithJsonSchema,
    field_validator,
    model_validator,
)

if TYPE_CHECKING:
    from spjctl.registry import DriverModel

#: A config file larger than this is refused unread (configs are a few kB).
MAX_CONFIG_BYTES = 1 << 20
#: A YAML document whose values, aliases expanded, outnumber this is refused (alias bombs).
MAX_YAML_NODES = 100_000
#: Environment variable read for ``robot.password`` when the config does not give one.
PASSWORD_ENV = "SPJCTL_ROBOT_PASSWORD"
#: How a secret is shown in a dumped config (a log, ``config show``); reading it back means "unset".
SECRET_MASK = "**********"


class ConfigError(Exception):
    """A config problem, formatted as ``<file>: <field>: <message>``."""


_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = 60
_repr.maxlist = _repr.maxtuple = _repr.maxdict = _repr.maxset = 6
_repr.maxlevel = 3


def short_repr(value: Any, limit: int = 120) -> str:
    """A repr bounded in time and length, whatever the value (huge, deep or self-referencing)."""
    try:
        text = _repr.repr(value)
    except Exception:  # a repr that raises still gets named
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def clip(text: Any, limit: int = 200) -> str:
    """``str(text)`` on one line, at most ``limit`` characters (for error messages)."""
    try:
        s = " ".join(str(text).split())
    except Exception:
        s = f"<{type(text).__name__}>"
    return s if len(s) <= limit else s[: limit - 3] + "..."


class _Model(BaseModel):
    # Every float field of every section is finite: NaN or Inf reaching a limit, a gain or
    # a command is how a bad value becomes motion.
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


def _per_joint(value: Any) -> float | list[float] | None:
    """A per-joint limit: one number for every joint, or one per joint; finite and > 0."""
    if value is None:
        return None
    if isinstance(value, (list, tuple)):
        if not value:
            raise ValueError("needs one positive value or one per joint (got an empty list)")
        return [_positive(v, f"value {i + 1} ") for i, v in enumerate(value)]
    return _positive(value, "")


def _positive(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{what}must be a number > 0 (got {short_repr(v)})")
    try:
        x = float(v)
    except OverflowError:
        raise ValueError(f"{what}is out of range (got {short_repr(v)})") from None
    if not (math.isfinite(x) and x > 0.0):
        raise ValueError(f"{what}must be finite and > 0 (got {short_repr(v)})")
    return x


#: robot.speed_limit, safety.accel_limit: a number or a list of numbers, each finite and > 0.
PerJointLimit = Annotated[
    float | list[float] | None,
    PlainValidator(_per_joint),
    WithJsonSchema({"anyOf": [{"type": "number"}, {"type": "array", "items": {"type": "number"}}, {"type": "null"}]}),
]

_LABEL = r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_HOSTNAME = re.compile(rf"^(?=.{{1,253}}$){_LABEL}(?:\.{_LABEL})*$")


def _address(value: Any) -> str:
    if not isinstance(value, str):
        raise ValueError(f"must be an IP address or a host name (got {short_repr(value)})")
    try:
        ipaddress.ip_address(value)
    except ValueError:
        if not _HOSTNAME.match(value):
            raise ValueError(f"is not an IP address or a host name (got {short_repr(value)})") from None
    return value


#: An IP address or a DNS host name (no port, no spaces, no NUL).
Address = Annotated[str, PlainValidator(_address), WithJsonSchema({"type": "string"})]


#: Bounds of the law parameters (checked at load; a value beyond them is a typo, and past ~1e150
#: the interaction matrix products overflow and the pseudo-inverse fails on non-finite entries).
#: A part-Jacobian sensitivity alpha (19)-(20) scales the roll speed as 1/alpha (Table 2: v·alpha
#: is nearly constant; the paper uses 0.75..1.5): 1e-3..1e3 is six decades of speed scaling.
SENSITIVITY_MIN, SENSITIVITY_MAX = 1e-3, 1e3
#: A gain lambda (1/s): the discrete loop needs lambda·dt < 2 to converge at all (the paper uses
#: 0.5..3); 1000 1/s already needs dt < 2 ms.
GAIN_MAX = 1000.0


class GainConfig(_Model):
    """Constant gain ``lam`` or the adaptive gain (24) ``(lam0, lam_inf, slope0)``."""

    kind: Literal["constant", "adaptive"] = Field(
        "adaptive", description="constant: lambda = lam; adaptive: lambda_adp(x) of (24) from lam0, lam_inf, slope0"
    )
    lam: float = Field(0.5, gt=0, le=GAIN_MAX, description="constant gain lambda of (17) (1/s), 0 < lam <= 1000")
    lam0: float = Field(
        3.0, gt=0, le=GAIN_MAX,
        description="adaptive gain (24): lambda_0, the gain at x = 0 (1/s); >= lam_inf when slope0 > 0; <= 1000",
    )
    lam_inf: float = Field(
        0.3, gt=0, le=GAIN_MAX, description="adaptive gain (24): lambda_inf, the gain as x -> infinity (1/s); <= 1000"
    )
    slope0: float = Field(
        10.0, ge=0, le=1e4,
        description="adaptive gain (24): lambda'_0, the slope magnitude of lambda at x = 0 (1/s per unit of x); "
        "0 = constant lam0; <= 1e4 (the paper uses 10)",
    )
    input: Literal["feature_error", "joint_command", "visp"] = Field(
        "joint_command",
        description="x of (24): feature_error = |e|_inf (the paper's text); joint_command = |J^+ e|_inf of the task "
        "Jacobian in use (default: roll-first counts closest to Table 1, SPEC section 2); visp = ViSP's "
        "vpAdaptiveGain input, factor x |J^+ e|_inf (2 |J_sm^+ e|_inf for ESM; the paper-table experiments use it)",
    )

    @model_validator(mode="after")
    def _monotone(self) -> GainConfig:
        # (24) with lam0 < lam_inf and slope0 > 0: (lam0 - lam_inf) exp(+slope0 x / |lam0 - lam_inf|)
        # grows without bound and the gain turns negative: the loop would drive the error up.
        if self.kind == "adaptive" and self.slope0 > 0 and self.lam0 < self.lam_inf:
            raise ValueError(
                f"lam0 {self.lam0:g} < lam_inf {self.lam_inf:g}: the adaptive gain (24) turns negative for large "
                "errors (give lam0 >= lam_inf, or slope0 0)"
            )
        return self


class PartJacobianEntry(_Model):
    """One sensitivity of the part Jacobian (20): joint (1-based) -> twist axis."""

    joint: int = Field(ge=1, le=64, description="joint of the sensitivity, 1-based (1..the arm's joint count)")
    axis: Literal["vx", "vy", "vz", "wx", "wy", "wz"] = Field(
        "wz", description="end-effector twist row of J_p^e (19)-(20) the joint drives (wz: roll about the optical axis)"
    )
    value: float = Field(
        1.0, ge=-SENSITIVITY_MAX, le=SENSITIVITY_MAX,
        description="sensitivity (a, b, c, gamma, beta or alpha of (20)); the joint speed scales as 1/|value| "
        "(Table 2); 1e-3 <= |value| <= 1e3, sign = direction",
    )

    @field_validator("value")
    @classmethod
    def _nonzero(cls, v: float) -> float:
        if v == 0.0:
            raise ValueError("must not be 0 (a zero sensitivity selects nothing)")
        if abs(v) < SENSITIVITY_MIN:
            raise ValueError(f"|value| must be >= {SENSITIVITY_MIN:g} (the joint speed scales as 1/|value|)")
        return v


class TieBreakConfig(_Model):
    """Exit from the 180 deg ties of roll-first mode (spjctl.tiebreak, laws.spj)."""

    kappa: float = Field(
        0.05, ge=0, le=1,
        description="roll command floor kappa |e| / |a| when the tie break fires (a: J_sp's roll column); "
        "0 disables the tie break; <= 1 (|e| / |a| is the largest command the law itself can give)",
    )
    tol: float = Field(
        1e-12, ge=0, lt=1,
        description="round-off tie when |a.e| <= tol |a| |e| (the law's own roll command is round-off); "
        "< 1 (|a.e| <= |a| |e| always: 1 would make every step a tie)",
    )
    band_deg: float = Field(
        0.25, ge=0, le=180,
        description="goal tie when |delta| is within this of 180 deg (deg): both turns equally long to within it",
    )
    margin_deg: float = Field(
        1.0, ge=0, le=180,
        description="a turn is feasible when the goal's joint vector keeps this distance from the joint limits (deg)",
    )
    direction: Literal[1, -1] = Field(
        1, description="camera roll direction about +z (optical axis) when both turns tie in length and margin"
    )
    rule: Literal["ties", "band"] = Field(
        "ties",
        description="ties (spjctl.tiebreak); band: the rule before issue 13 (fires while |a.e| < kappa |a| |e|, "
        "within ~2 deg of 180 deg, or `direction` within band_deg of 180 deg), kept so older logs replay exactly",
    )


class ClassicLawsConfig(_Model):
    """Parameters of the Table 10 laws (spjctl.laws_classic) that the gain does not cover."""

    k_wz: float = Field(
        1.0, gt=0, le=100,
        description="XY/Z-partitioned IBVS: wz = k_wz lambda wrap(theta_z - theta_z*) (dimensionless factor, <= 100)",
    )
    k_vz: float = Field(
        1.0, gt=0, le=100,
        description="XY/Z-partitioned IBVS: vz = k_vz lambda ln(sigma*/sigma) (dimensionless factor, <= 100)",
    )
    hybrid_gamma: float = Field(
        2.0, gt=1, le=1e6,
        description="switched IBVS/PBVS: switch when the idle law's V exceeds hybrid_gamma x its value at the "
        "last switch (> 1)",
    )
    hybrid_start: Literal["pbvs", "ibvs"] = Field("pbvs", description="switched IBVS/PBVS: the law it starts with")


class ControllerConfig(_Model):
    """The control law (paper section III and Table 10's classic laws)."""

    law: Literal[
        "spjasm", "spjesm", "esm", "mjp", "mesm", "jpc_current", "jpc_desired",
        "pbvs", "ibvs_2half", "ibvs_partitioned", "ibvs_cylindrical", "hybrid_switched",
    ] = Field(
        "spjasm",
        description="spjasm (26): roll-first J_sp (21) then J_sm (18), adaptive gain (24); spjesm: the same, constant "
        "gain; esm (15)/(17); mjp (5); mesm (16); jpc_current/jpc_desired (12); the Table 10 classic laws",
    )
    gain: GainConfig = Field(GainConfig(), description="the gain lambda: constant or adaptive (24)")
    part_jacobian: list[PartJacobianEntry] | None = Field(
        None, min_length=1, max_length=64,
        description="entries of the part Jacobian J_p^e (20); unset = alpha on the model's roll joint about wz (19) "
        "(joint 6 of the Viper850 and Gen3 6-DoF, 7 of the Jaco-2 and Gen3)",
    )
    alpha: float = Field(
        1.0, ge=SENSITIVITY_MIN, le=SENSITIVITY_MAX,
        description="roll sensitivity alpha of (19) when part_jacobian is unset; the roll speed scales as 1/alpha "
        "(Table 2: 0.75..1.5); 1e-3 <= alpha <= 1e3",
    )
    epsilon_deg: float = Field(
        45.0, ge=0, le=180,
        description="roll threshold epsilon of (26) (deg): roll-first mode (sigma = 2) while |delta| > epsilon",
    )
    switching: Literal["latched", "hysteresis"] = Field(
        "latched",
        description="latched: once |delta| <= epsilon, J_sm for the rest of the run; hysteresis: back to roll-first "
        "when |delta| > epsilon + hysteresis_deg",
    )
    hysteresis_deg: float = Field(
        5.0, ge=0, le=180,
        description="with switching hysteresis: the margin above epsilon to re-enter roll-first mode (deg)",
    )
    tie_break: TieBreakConfig = Field(
        TieBreakConfig(), description="exit from the 180 deg ties of roll-first mode (spjctl.tiebreak)"
    )
    classic: ClassicLawsConfig = Field(
        ClassicLawsConfig(), description="parameters of the Table 10 classic laws"
    )
    fast_path: bool = Field(
        True,
        description="run the step through spjctl.fastpath (same results within 1e-12); false = the plain "
        "spjctl.laws composition (the reference)",
    )

    @model_validator(mode="after")
    def _law_gain(self) -> ControllerConfig:
        if self.law == "spjasm" and self.gain.kind != "adaptive":
            raise ValueError("law spjasm needs gain.kind adaptive (use spjesm for a constant gain)")
        if self.law == "spjesm" and self.gain.kind != "constant":
            raise ValueError("law spjesm needs gain.kind constant (use spjasm for an adaptive gain)")
        return self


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


class KortexFakeConfig(_Model):
    """Driver ``kortex-fake``: where the fake arm answers, and faults to inject.

    Times are seconds on the fake's clock (simulated unless ``loop.realtime``).
    """

    ip: Address = Field("192.168.1.10", description="the fake answers on this address only; any other robot.ip is "
                        "unreachable")
    actuators: int | None = Field(
        None, gt=0, le=64, description="actuators the fake reports; unset = the kinematic model's joint count"
    )
    fault_at_s: float | None = Field(None, ge=0, description="the arm reports a fault at this time (s); unset = never")
    estop_at_s: float | None = Field(
        None, ge=0, description="the arm's emergency stop is pressed at this time (s); unset = never"
    )
    drop_at_s: float | None = Field(None, ge=0, description="the connection drops at this time (s); unset = never")
    silence_at_s: float | None = Field(
        None, ge=0,
        description="from this time on (s) nothing answers: calls time out, the session callback fires; unset = never",
    )
    delay_at_s: float | None = Field(
        None, ge=0, description="from this time on (s) one call takes delay_s longer (a robot-side stall)"
    )
    delay_s: float = Field(0.0, ge=0, le=3600, description="the stall added by delay_at_s (s), <= 3600")
    journal: str | None = Field(
        None, description="JSON-lines journal of every call the fake received (its own record; never overwritten)"
    )


#: Kinematic models (``drivers.models``; the core names them, it does not import them).
ROBOT_MODELS = ("viper850", "jaco2", "gen3", "gen3-6dof")


class RobotConfig(_Model):
    """Robot options; each driver uses what applies to it."""

    model: Literal["viper850", "jaco2", "gen3", "gen3-6dof"] | None = Field(
        None,
        description="kinematic model, independent of the transport; unset = the driver's own (viper850-sim: "
        "viper850, jaco2-sim: jaco2, gen3-sim: gen3, gen3-6dof-sim: gen3-6dof, sim: viper850)",
    )
    joint_limits: Literal["hardware", "simulator"] = Field(
        "hardware",
        description="which joint-limit table of the model: the arm's hardware limits, or ViSP's simulator limits",
    )
    q0: list[float] | None = Field(
        None, min_length=1, max_length=64,
        description="start joint angles (rad), one per joint, inside the joint limits; unset = the model's start pose",
    )
    speed_limit: PerJointLimit = Field(
        None,
        description="joint speed limit for saturation (rad/s), one for all joints or one per joint, each > 0; "
        "unset = the model's (0.7 rad/s for the Viper850)",
    )
    saturate: bool = Field(
        True, description="scale the whole command so every |q_dot_i| <= speed_limit_i (direction kept), as ViSP does"
    )
    ip: Address = Field("192.168.1.10", description="Kortex arm: IP address or host name (drivers kortex, kortex-fake)")
    port: int = Field(10000, ge=1, le=65535, description="Kortex arm: TCP port of the API (10000)")
    username: str = Field("admin", min_length=1, max_length=256, description="Kortex arm: session user name")
    password: SecretStr = Field(
        default_factory=lambda: SecretStr(os.environ.get(PASSWORD_ENV, "admin")),
        description="Kortex arm: session password; never written to a log or printed (shown as **********); "
        "unset = $SPJCTL_ROBOT_PASSWORD, else Kinova's factory default",
    )
    # Kortex sends these as uint32 milliseconds; an hour is far beyond any sensible session.
    session_timeout_ms: int = Field(
        1000, gt=0, le=3_600_000,
        description="Kortex session inactivity timeout (ms, CreateSessionInfo); the session callback reports a "
        "dropped link after this long without an answer",
    )
    connection_timeout_ms: int = Field(
        2000, gt=0, le=3_600_000, description="Kortex connection / call timeout (ms)"
    )
    fake: KortexFakeConfig = Field(
        KortexFakeConfig(), description="driver kortex-fake: its address and the faults to inject"
    )

    @field_validator("password", mode="before")
    @classmethod
    def _password(cls, v: Any) -> Any:
        # A dumped config shows the mask: reading it back means "not given" (env, then default).
        if v is None or (isinstance(v, str) and v == SECRET_MASK):
            return SecretStr(os.environ.get(PASSWORD_ENV, "admin"))
        if isinstance(v, int) and not isinstance(v, bool):  # YAML reads `password: 123456` as an int
            v = str(v)
        if isinstance(v, str) and len(v) > 1024:
            raise ValueError("is longer than 1024 characters")
        return v


class CameraConfig(_Model):
    """The camera on the end effector: what it sees, its intrinsics and how features are measured."""

    kind: Literal["analytic", "rendered", "opencv"] = Field(
        "analytic",
        description="analytic: the 4 points projected exactly (ViSP's simulated features); rendered: a PyBullet "
        "image of an AprilTag, detected; opencv: a real camera (camera.device), tag detected",
    )
    # An image is width x height bytes at least: bounded so a typo cannot ask for gigabytes.
    width: int = Field(640, gt=0, le=16384, description="image width (px), <= 16384")
    height: int = Field(480, gt=0, le=16384, description="image height (px), <= 16384")
    px: float | None = Field(
        None, gt=0, le=1e6, description="focal length / pixel width (px); unset = the driver's (ViSP's 868 at 640x480)"
    )
    py: float | None = Field(
        None, gt=0, le=1e6, description="focal length / pixel height (px); unset = the driver's (ViSP's 869)"
    )
    u0: float | None = Field(
        None, ge=0, le=16384, description="principal point, column (px); unset = the driver's (320 at 640x480)"
    )
    v0: float | None = Field(
        None, ge=0, le=16384, description="principal point, row (px); unset = the driver's (240 at 640x480)"
    )
    noise_px: float = Field(
        0.0, ge=0, le=1000,
        description="analytic camera: standard deviation of the Gaussian noise added to each image coordinate "
        "(px, seeded)",
    )
    fov: Literal["ignore", "enforce"] = Field(
        "ignore",
        description="analytic camera: enforce loses the target when a point leaves the image ([0, width) x "
        "[0, height) px), as a rendered or real camera does; ignore projects onto an unbounded image plane (ViSP)",
    )
    pose_source: Literal["pnp", "truth"] = Field(
        "pnp",
        description="camera pose for the switching angle delta and MESM: cv2.solvePnP on the image points, or the "
        "simulator's truth",
    )
    depth: Literal["true", "estimated", "desired"] | None = Field(
        None,
        description="depths Z of the interaction matrix L_s (3): true (the simulator's, as ViSP), estimated (z of "
        "each model point under the pose estimate, what a real camera gives), desired (the constant Z*, the classic "
        "approximation); unset = true for the analytic camera, estimated otherwise (resolved in the recorded config)",
    )

    @field_validator("depth", mode="before")
    @classmethod
    def _depth_true(cls, v: Any) -> Any:
        return "true" if v is True else v  # YAML reads a bare `true` as a boolean

    # Rendered / OpenCV camera options.
    tag_size: float = Field(
        0.096, gt=0, le=20,
        description="edge of the AprilTag's black square (m); unset = 2 x target.half_size (the target's model "
        "points are the tag corners); set = must agree with it for a camera that sees a tag",
    )
    min_decision_margin: float = Field(
        30.0, ge=0,
        description="rendered/opencv camera: an AprilTag detection with a lower decision margin is rejected "
        "(tag_low_margin)",
    )
    hold_frames: int = Field(
        5, ge=0, le=1_000_000,
        description="frames with invalid features the loop holds still through before it stops (lost_target)",
    )
    device: Annotated[int, Field(ge=0, le=1024)] | Annotated[str, Field(min_length=1, max_length=4096)] = Field(
        "0", description="OpenCV camera: a device index (0, \"0\"), a video file or a stream URL"
    )
    calibration: str | None = Field(
        None, min_length=1, max_length=4096,
        description="OpenCV camera: calibration file (ROS camera_info, OpenCV FileStorage, Kalibr camchain); "
        "unset = the pinhole of px, py, u0, v0",
    )


#: Default convergence threshold for image-based cameras (see LoopConfig.threshold).
IMAGE_THRESHOLD = 1e-3


def resolve_depth(camera: CameraConfig) -> str:
    """camera.depth, or its default for the camera kind; drivers write it back so the log says it."""
    if camera.depth is None:
        camera.depth = "true" if camera.kind == "analytic" else "estimated"
    return camera.depth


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


class LoopConfig(_Model):
    """The servo loop: period, budget and the conditions that end a run."""

    dt: float = Field(0.04, ge=1e-4, le=60, description="control period (s); also the simulators' time step")
    max_iterations: int = Field(
        3000, gt=0, le=100_000_000, description="iteration budget: the run ends with reason budget after this many"
    )
    threshold: float = Field(
        1e-5, gt=0,
        description="converged when |e|_2 < threshold (normalized image coordinates, SPEC section 4); unset = 1e-5 "
        "for the analytic camera, 1e-3 for cameras that detect a tag (their corner error leaves |e|_2 at 2e-4..2e-3)",
    )
    coarse_threshold: float = Field(
        1e-2, gt=0,
        description="the iteration count to |e|_2 < coarse_threshold is reported too (ViSP's tutorial threshold)",
    )
    divergence_factor: float = Field(
        10.0, gt=1, description="diverged when |e|_2 exceeds this multiple of its initial value (> 1)"
    )
    settle_factor: float = Field(
        2.0, gt=0,
        description="settled (a success apart from converged) when a camera with a noise model keeps |e|_2 < "
        "settle_factor x its noise floor, sigma sqrt(sum over points of 1/px^2 + 1/py^2), for settle_iterations",
    )
    settle_iterations: int = Field(
        25, gt=0, description="consecutive iterations under the settle bound that count as settled"
    )
    realtime: bool = Field(
        False,
        description="pace the loop to the wall clock (a simulator then runs in real time; the watchdog runs); "
        "false = simulated time, as fast as it computes",
    )
    deadline_factor: float = Field(
        2.0, gt=1, le=1000,
        description="the safety stop fires when a moving arm's command is older than deadline_factor x dt",
    )


class RecordConfig(_Model):
    """The MCAP log of a run."""

    enabled: bool = Field(True, description="write an MCAP log of the run")
    dir: str = Field("logs/runs", description="folder of the logs (named <time>_<driver>_<law>_<roll>deg.mcap)")
    path: str | None = Field(None, description="the log's path; unset = a new file in dir")
    flush_period_s: float = Field(
        1.0, gt=0, description="the log is flushed to disk at least this often (s, wall and run time)"
    )
    image_every: int = Field(
        5, ge=0, le=1_000_000, description="log every n-th camera frame as JPEG (image-based cameras); 0 = none"
    )
    writer: Literal["process", "inline"] = Field(
        "process",
        description="process: encoding, compression and writing in a forked writer process (inline where no child "
        "can be made, e.g. daemonic workers); inline: in the loop's process",
    )


class SafetyConfig(_Model):
    """Safety supervisor (spjctl.safety); the deadline is loop.deadline_factor x loop.dt."""

    accel_limit: PerJointLimit = Field(
        None,
        description="joint acceleration limit (rad/s^2), one for all or one per joint: the change of the command per "
        "period is scaled as a whole to fit; unset = no limit",
    )
    position_margin_deg: float | None = Field(
        None, ge=0, le=90,
        description="stop before a joint enters this margin of its position limit (deg); unset = 0 for a simulator, "
        "5 for a real arm",
    )
    watchdog: bool = Field(
        True, description="real time: a thread stops a moving arm when the loop stalls past the deadline"
    )
    feedback_speed_factor: float = Field(
        3.0, gt=1, le=1000,
        description="a joint reading implying a speed above this multiple of the arm's limit (or of the command in "
        "effect, when larger) stops the run (feedback_jump)",
    )
    feedback_tolerance_deg: float = Field(
        0.5, ge=0, le=90,
        description="slack on that check (deg): encoder and float32 rounding, unwrapping at 0/360 deg",
    )
    stop_attempts: int = Field(3, ge=1, le=20, description="a Stop that fails is sent again, up to this many attempts")


class RunConfig(_Model):
    """One run: the driver, the scenario, the law and everything around it (``spjctl config show``)."""

    driver: str = Field(
        "viper850-sim", min_length=1, max_length=128,
        description="driver name (spjctl drivers): viper850-sim, jaco2-sim, gen3-sim, gen3-6dof-sim, sim, kortex, "
        "kortex-fake",
    )
    # numpy's SeedSequence takes any int >= 0; logs store it as JSON (int64 keeps every reader happy).
    seed: int = Field(
        0, ge=0, le=2**63 - 1,
        description="seed of every random draw (pixel noise, injected errors, dropped frames), 0..2^63-1",
    )
    scenario: ScenarioConfig = Field(ScenarioConfig(), description="the start pose relative to the desired one")
    target: TargetConfig = Field(TargetConfig(), description="the planar 4-point target")
    controller: ControllerConfig = Field(ControllerConfig(), description="the control law and its parameters")
    # A factory, not one shared instance: robot.password's default reads the environment at load.
    robot: RobotConfig = Field(
        default_factory=RobotConfig, description="the arm: model, start pose, speed limits, Kortex connection"
    )
    camera: CameraConfig = Field(CameraConfig(), description="the camera and how image features are measured")
    loop: LoopConfig = Field(LoopConfig(), description="period, budget and the end conditions of the loop")
    record: RecordConfig = Field(RecordConfig(), description="the MCAP log")
    safety: SafetyConfig = Field(SafetyConfig(), description="the safety supervisor's limits and stop")
    inject: InjectConfig = Field(InjectConfig(), description="errors injected into a simulation study")
    dry_run: bool = Field(False, description="compute, limit and log every command, never send one to the arm")

    @model_validator(mode="after")
    def _tag_size(self) -> RunConfig:
        tag = 2.0 * self.target.half_size
        if "tag_size" not in self.camera.model_fields_set:
            self.camera.tag_size = tag  # follows the target unless given
        elif self.camera.kind != "analytic" and abs(self.camera.tag_size - tag) > 1e-9:
            raise ValueError(
                f"camera.tag_size {self.camera.tag_size:g} m must equal 2 x target.half_size ({tag:g} m): "
                "the target's model points are the tag's corners"
            )
        if "threshold" not in self.loop.model_fields_set and self.camera.kind != "analytic":
            self.loop.threshold = IMAGE_THRESHOLD
        if self.camera.depth == "true" and self.camera.kind == "opencv":
            raise ValueError("camera.depth true: an OpenCV camera has no true depth (use estimated or desired)")
        return self


_UNION_TAG = re.compile(r"^([a-z-]+\[.*\]|int|float|str|bool|none|constrained-[a-z]+|function-.*)$")


def _fmt_loc(loc: tuple[Any, ...]) -> str:
    # pydantic names the member of a union it tried (``int``, ``list[float]``): not a field.
    return ".".join(short_repr(p, 40) if not isinstance(p, (str, int)) else str(p)
                    for p in loc if not (isinstance(p, str) and _UNION_TAG.match(p)))


def format_validation_error(source: str, err: ValidationError) -> str:
    """One line: ``source: field: message`` for the first error (count if more)."""
    errs = err.errors(include_url=False)
    first = errs[0]
    loc = _fmt_loc(first["loc"]) or "(root)"
    msg = first["msg"].replace("\n", " ")
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    secret = any(isinstance(p, str) and "password" in p for p in first["loc"])  # never echo a secret
    if "input" in first and first["type"] not in ("missing", "extra_forbidden") and not isinstance(
        first["input"], dict
    ) and "(got " not in msg and not secret:  # a whole section as "input" says nothing
        msg += f" (got {short_repr(first['input'])})"
    if first["type"] == "extra_forbidden":
        msg = "unknown field"
    more = f" (+{len(errs) - 1} more)" if len(errs) > 1 else ""
    return f"{source}: {loc}: {msg}{more}"


def _check_size(data: Any, where: str) -> None:
    """Refuse a YAML value that is self-referencing or expands beyond MAX_YAML_NODES values.

    ``yaml.safe_load`` shares aliased nodes, so loading an alias bomb is cheap; whatever
    walks the result (validation, deepcopy, repr, JSON) pays the expansion. Counted once per
    distinct node (memoized by identity): linear in the document, not in its expansion.
    """
    sizes: dict[int, int] = {}
    active: set[int] = set()

    def size(x: Any, depth: int) -> int:
        if not isinstance(x, (dict, list)):
            return 1
        key = id(x)
        if key in sizes:
            return sizes[key]
        if key in active:
            raise ConfigError(f"{where}: a YAML value contains itself (recursive alias): refused")
        if depth > 100:
            raise ConfigError(f"{where}: YAML nested more than 100 levels deep: refused")
        active.add(key)
        items = list(x.keys()) + list(x.values()) if isinstance(x, dict) else x
        n = 1
        for item in items:
            n += size(item, depth + 1)
            if n > MAX_YAML_NODES:
                raise ConfigError(
                    f"{where}: YAML expands to more than {MAX_YAML_NODES:,} values (aliases): refused"
                )
        active.discard(key)
        sizes[key] = n
        return n

    size(data, 0)


def _load_yaml(text: str, where: str) -> Any:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f"{where}: line {mark.line + 1}" if mark is not None else where
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{at}: invalid YAML: {clip(problem, 160)}") from None
    except (RecursionError, MemoryError):
        raise ConfigError(f"{where}: YAML nested too deeply: refused") from None
    except ValueError as exc:  # e.g. an integer literal too long for int() (sys.get_int_max_str_digits)
        raise ConfigError(f"{where}: invalid YAML value: {clip(str(exc).split(';')[0], 160)}") from None
    _check_size(data, where)
    return data


def parse_value(text: str, where: str = "--set") -> Any:
    """A ``--set`` value is YAML: 1.5, true, [0, 0, 0.1], hardware."""
    return _load_yaml(text, where)


def set_path(data: dict[str, Any], dotted: str, value: Any) -> None:
    node = data
    parts = dotted.split(".")
    if not all(parts):
        raise ConfigError(f"--set {clip(dotted, 80)}: empty field name")
    for p in parts[:-1]:
        nxt = node.get(p)
        if not isinstance(nxt, dict):
            nxt = {}
            node[p] = nxt
        node = nxt
    node[parts[-1]] = value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    data = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {clip(item, 80)}: expected FIELD=VALUE")
        key, val = item.split("=", 1)
        set_path(data, key.strip(), parse_value(val, f"--set {clip(key.strip(), 60)}"))
    return data


def read_yaml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{path}: larger than {MAX_CONFIG_BYTES >> 10} KiB: not a config file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})") from None
    data = _load_yaml(text, str(path))
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: (root): expected a mapping of fields")
    return data


def validate(data: dict[str, Any], source: str, check_driver: bool = True) -> RunConfig:
    """Validate the fields, then (``check_driver``) the config against its driver's model."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: (root): expected a mapping of fields")
    try:
        cfg = RunConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(source, exc)) from None
    except (RecursionError, OverflowError, MemoryError) as exc:
        raise ConfigError(f"{source}: (root): cannot validate ({type(exc).__name__})") from None
    if check_driver:
        check_for_driver(cfg, source)
    return cfg


def check_for_driver(cfg: RunConfig, source: str = "config") -> DriverModel | None:
    """Check per-joint values against the driver's model, before the driver is built.

    ``robot.q0`` has the driver's joint count and lies inside its joint limits
    (the ones ``robot.joint_limits`` selects); ``robot.speed_limit`` and
    ``safety.accel_limit`` have one value or one per joint; part Jacobian (20)
    entries name joints the arm has; the position margin leaves room to move.
    Returns the model (None when the driver does not describe itself).
    """
    from spjctl.registry import UnknownDriverError, describe_driver

    try:
        model = describe_driver(cfg)
    except UnknownDriverError as exc:
        raise ConfigError(f"{source}: driver: {exc}") from None
    except ConfigError as exc:  # the driver's own field checks (robot.model, robot.joint_limits)
        raise ConfigError(f"{source}: {exc}") from None
    if model is None:
        return None
    n = model.n_joints
    q0 = cfg.robot.q0
    if q0 is not None:
        if len(q0) != n:
            raise ConfigError(
                f"{source}: robot.q0: model {model.name} has {n} joints, got {len(q0)} values (driver {cfg.driver})"
            )
        for j, (q, lo, hi) in enumerate(zip(q0, model.q_min, model.q_max, strict=True)):
            if not (lo <= q <= hi):
                raise ConfigError(
                    f"{source}: robot.q0.{j}: {q:g} rad ({math.degrees(q):.1f} deg) is outside joint {j + 1}'s "
                    f"limits [{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg"
                )
    for field, value in (("robot.speed_limit", cfg.robot.speed_limit), ("safety.accel_limit", cfg.safety.accel_limit)):
        if isinstance(value, list) and len(value) not in (1, n):
            raise ConfigError(
                f"{source}: {field}: model {model.name} has {n} joints, got {len(value)} values "
                f"(give one for all or one per joint)"
            )
    for i, entry in enumerate(cfg.controller.part_jacobian or []):
        if entry.joint > n:
            raise ConfigError(
                f"{source}: controller.part_jacobian.{i}.joint: joint {entry.joint} does not exist "
                f"(model {model.name} of driver {cfg.driver} has joints 1..{n})"
            )
    margin = cfg.safety.position_margin_deg
    if margin is not None and margin > 0:
        span = [math.degrees(hi - lo) for lo, hi in zip(model.q_min, model.q_max, strict=True)]
        for j, sp in enumerate(span):
            if math.isfinite(sp) and 2.0 * margin >= sp:
                raise ConfigError(
                    f"{source}: safety.position_margin_deg: {margin:g} deg on both ends leaves joint {j + 1} "
                    f"(range {sp:.1f} deg) no room to move"
                )
    return model


def load_config(
    path: str | Path | None = None, overrides: list[str] | None = None, check_driver: bool = True
) -> RunConfig:
    """Load a YAML config (or the defaults), apply ``--set`` overrides, validate (see :func:`validate`)."""
    data: dict[str, Any] = {}
    source = "<defaults>"
    if path is not None:
        data = read_yaml(Path(path))
        source = str(path)
    if overrides:
        data = apply_overrides(data, overrides)
        source = f"{source} (with --set)"
    return validate(data, source, check_driver)


def config_to_dict(cfg: RunConfig) -> dict[str, Any]:
    return cfg.model_dump(mode="json")
