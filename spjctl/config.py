"""Run configuration: pydantic models, YAML loading and ``--set`` overrides.

Every field has a default, so an empty file is the paper's headline case
(Viper850, 180 deg pure rotation, SPJASM alpha = 1, epsilon = 45 deg, adaptive
gain (3.0, 0.3, 10)). Unknown fields are errors. Errors are reported as one
line naming the file and the dotted field (:class:`ConfigError`).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


class ConfigError(Exception):
    """A config problem, formatted as ``<file>: <field>: <message>``."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class GainConfig(_Model):
    """Constant gain ``lam`` or the adaptive gain (24) ``(lam0, lam_inf, slope0)``."""

    kind: Literal["constant", "adaptive"] = "adaptive"
    lam: float = Field(0.5, gt=0)
    lam0: float = Field(3.0, gt=0)
    lam_inf: float = Field(0.3, gt=0)
    slope0: float = Field(10.0, ge=0)
    #: Input x of (24): "feature_error" = |e|_inf (the paper's text),
    #: "joint_command" = |J^+ e|_inf of the task Jacobian in use (default: the roll-first
    #: iteration counts closest to the paper's Table 1, SPEC section 2),
    #: "visp" = ViSP's vpAdaptiveGain input, factor * |J^+ e|_inf (2|J_sm^+ e|_inf for ESM);
    #: the paper-table experiments use "visp": it reproduces the paper's peak speeds and
    #: energies (docs/RESULTS.md).
    input: Literal["feature_error", "joint_command", "visp"] = "joint_command"


class PartJacobianEntry(_Model):
    """One sensitivity of the part Jacobian (20): joint (1-based) -> twist axis."""

    joint: int = Field(ge=1)
    axis: Literal["vx", "vy", "vz", "wx", "wy", "wz"] = "wz"
    value: float = 1.0


class TieBreakConfig(_Model):
    """Deterministic exit from the 180 deg equilibrium of roll-first mode (see laws.spj)."""

    kappa: float = Field(0.05, ge=0, description="0 disables the tie break")
    #: Within this distance of 180 deg the sign of delta is round-off: use `direction`.
    band_deg: float = Field(0.5, ge=0)
    #: Camera roll direction about +z (optical axis) when delta is ambiguous.
    direction: Literal[1, -1] = 1


class ClassicLawsConfig(_Model):
    """Parameters of the Table 10 laws (spjctl.laws_classic) that the gain does not cover."""

    #: XY/Z-partitioned IBVS: wz = k_wz lambda wrap(theta_z - theta_z*), vz = k_vz lambda ln(sigma*/sigma).
    k_wz: float = Field(1.0, gt=0)
    k_vz: float = Field(1.0, gt=0)
    #: Switched IBVS/PBVS: switch when the idle law's V exceeds hybrid_gamma x its value at the last switch.
    hybrid_gamma: float = Field(2.0, gt=1)
    hybrid_start: Literal["pbvs", "ibvs"] = "pbvs"


class ControllerConfig(_Model):
    law: Literal[
        "spjasm", "spjesm", "esm", "mjp", "mesm", "jpc_current", "jpc_desired",
        "pbvs", "ibvs_2half", "ibvs_partitioned", "ibvs_cylindrical", "hybrid_switched",
    ] = "spjasm"
    gain: GainConfig = GainConfig()
    #: None: alpha = 1 on the driver's roll joint (joint 6 of the Viper850, 7 of the Jaco-2).
    part_jacobian: list[PartJacobianEntry] | None = None
    alpha: float = Field(1.0, gt=0, description="roll sensitivity when part_jacobian is None")
    epsilon_deg: float = Field(45.0, ge=0, le=180)
    switching: Literal["latched", "hysteresis"] = "latched"
    hysteresis_deg: float = Field(5.0, ge=0)
    tie_break: TieBreakConfig = TieBreakConfig()
    classic: ClassicLawsConfig = ClassicLawsConfig()
    #: Run the step through spjctl.fastpath (same results within 1e-12); false = the
    #: plain spjctl.laws composition (the reference).
    fast_path: bool = True

    @model_validator(mode="after")
    def _law_gain(self) -> ControllerConfig:
        if self.law == "spjasm" and self.gain.kind != "adaptive":
            raise ValueError("law spjasm needs gain.kind adaptive (use spjesm for a constant gain)")
        if self.law == "spjesm" and self.gain.kind != "constant":
            raise ValueError("law spjesm needs gain.kind constant (use spjasm for an adaptive gain)")
        return self


class ScenarioConfig(_Model):
    """Start pose: cMo0 = Rz(roll) . T(translation) . cdMo . Ry(tilt) (SPEC section 3).

    ``translation`` moves the target in the camera frame; ``tilt_deg`` turns
    the target about its own y axis.
    """

    roll_deg: float = 180.0
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tilt_deg: float = 0.0


class TargetConfig(_Model):
    """Planar square target of 4 points (paper Table 4: +-0.045 m) at the desired depth."""

    half_size: float = Field(0.045, gt=0)
    desired_depth: float = Field(1.0, gt=0)


class KortexFakeConfig(_Model):
    """Driver ``kortex-fake``: where the fake arm answers, and faults to inject.

    Times are seconds on the fake's clock (simulated unless ``loop.realtime``).
    """

    #: The fake answers on this address only; any other robot.ip is unreachable.
    ip: str = "192.168.1.10"
    #: Actuators the fake reports; None = the kinematic model's joint count.
    actuators: int | None = Field(None, gt=0)
    fault_at_s: float | None = Field(None, ge=0)
    estop_at_s: float | None = Field(None, ge=0)
    drop_at_s: float | None = Field(None, ge=0)
    #: From silence_at_s on, nothing answers: calls time out, the session callback fires.
    silence_at_s: float | None = Field(None, ge=0)
    #: From delay_at_s on, one call takes delay_s longer (a stall on the robot side).
    delay_at_s: float | None = Field(None, ge=0)
    delay_s: float = Field(0.0, ge=0)
    #: JSON-lines journal of every call the fake received (its own record).
    journal: str | None = None


#: Kinematic models (``drivers.models``; the core names them, it does not import them).
ROBOT_MODELS = ("viper850", "jaco2", "gen3", "gen3-6dof")


class RobotConfig(_Model):
    """Robot options; each driver uses what applies to it."""

    #: Kinematic model, independent of the transport: None = the driver's own
    #: (viper850-sim: viper850, jaco2-sim: jaco2, gen3-sim: gen3, gen3-6dof-sim: gen3-6dof,
    #: sim: viper850). ``drivers.models.get_model(name)`` gives its joints, limits, speeds, eMc.
    model: Literal["viper850", "jaco2", "gen3", "gen3-6dof"] | None = None
    joint_limits: Literal["hardware", "simulator"] = "hardware"
    q0: list[float] | None = None
    #: Per-joint speed limit (rad/s) for saturation; None = driver default (0.7 for the Viper850).
    speed_limit: list[float] | float | None = None
    saturate: bool = True
    # Kortex connection (drivers "kortex", "kortex-fake").
    ip: str = "192.168.1.10"
    port: int = 10000
    username: str = "admin"
    password: str = "admin"
    session_timeout_ms: int = Field(1000, gt=0)
    connection_timeout_ms: int = Field(2000, gt=0)
    fake: KortexFakeConfig = KortexFakeConfig()


class CameraConfig(_Model):
    kind: Literal["analytic", "rendered", "opencv"] = "analytic"
    width: int = Field(640, gt=0)
    height: int = Field(480, gt=0)
    #: Intrinsics in pixels; None = driver default (ViSP's 868, 869, 320, 240 at 640x480).
    px: float | None = None
    py: float | None = None
    u0: float | None = None
    v0: float | None = None
    noise_px: float = Field(0.0, ge=0)
    #: Analytic camera: "enforce" loses the target when a point leaves the image
    #: ([0, width) x [0, height) in pixels), as a rendered or real camera does; "ignore"
    #: projects onto an unbounded image plane (ViSP's simulated features).
    fov: Literal["ignore", "enforce"] = "ignore"
    #: Pose for switching and MESM: cv2.solvePnP on the image points, or the simulator's truth.
    pose_source: Literal["pnp", "truth"] = "pnp"
    #: Depths Z of the interaction matrix L_s (3): "true" (the simulator's, as ViSP's
    #: simulation), "estimated" (z of each model point under the pose estimate, what a real
    #: camera gives), "desired" (the constant Z* of the desired pose, the classic IBVS
    #: approximation). Unset: "true" for the analytic camera, "estimated" for cameras that
    #: detect a tag in an image (resolved in the recorded config).
    depth: Literal["true", "estimated", "desired"] | None = None

    @field_validator("depth", mode="before")
    @classmethod
    def _depth_true(cls, v: Any) -> Any:
        return "true" if v is True else v  # YAML reads a bare `true` as a boolean
    # Rendered / OpenCV camera options.
    #: Edge of the tag's black square (m); unset = 2 x target.half_size (the target's model
    #: points are the tag corners), set = must agree with it for a camera that sees a tag.
    tag_size: float = Field(0.096, gt=0)
    min_decision_margin: float = Field(30.0, ge=0)
    hold_frames: int = Field(5, ge=0)
    #: OpenCV camera: a device index (0, "0"), a video file or a stream URL.
    device: int | str = "0"
    calibration: str | None = None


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

    #: The depths given to the law are depth_scale x the camera.depth source.
    depth_scale: float = Field(1.0, gt=0)
    #: Relative error of the focal lengths the controller believes: px' = px (1 + fx).
    fx: float = Field(0.0, gt=-1)
    fy: float = Field(0.0, gt=-1)
    #: Error of the believed principal point, pixels: u0' = u0 + cx, v0' = v0 + cy.
    cx: float = 0.0
    cy: float = 0.0
    #: Hand-eye error: the believed eMc is the true one times a rotation of this angle
    #: about a random axis and a translation of this length in a random direction (seeded).
    eMc_rot_deg: float = Field(0.0, ge=0)
    eMc_trans_mm: float = Field(0.0, ge=0)
    #: The camera reading the loop gets is this many periods old (the joint state is not).
    latency_frames: int = Field(0, ge=0)
    #: Probability that a frame is lost (reading invalid, reason "frame_dropped"; seeded).
    drop_rate: float = Field(0.0, ge=0, lt=1)

    def active(self) -> bool:
        return self != InjectConfig()


class LoopConfig(_Model):
    dt: float = Field(0.04, gt=0)
    max_iterations: int = Field(3000, gt=0)
    #: Converged when |e|_2 < threshold (SPEC section 4). The count to the
    #: ViSP-tutorial threshold (|e|_2 < 1e-2) is reported as well. Unless given, it
    #: follows the camera: 1e-5 for the analytic camera, 1e-3 for cameras that detect
    #: a tag in an image, whose corner error leaves |e|_2 at 2e-4..2e-3 that no
    #: camera motion can remove (measured at 640x480 and 320x240).
    threshold: float = Field(1e-5, gt=0)
    coarse_threshold: float = Field(1e-2, gt=0)
    #: Diverged when |e|_2 exceeds this multiple of its initial value.
    divergence_factor: float = Field(10.0, gt=1)
    #: Settled (a success reported apart from converged) when a camera with a noise model
    #: (the analytic camera's noise_px) keeps |e|_2 < settle_factor x its noise floor for
    #: settle_iterations consecutive iterations. The floor is the RMS |e|_2 of pure pixel
    #: noise, sigma sqrt(sum over points of 1/px^2 + 1/py^2) (1.63e-3 at 0.5 px, 868 px).
    settle_factor: float = Field(2.0, gt=0)
    settle_iterations: int = Field(25, gt=0)
    realtime: bool = False
    deadline_factor: float = Field(2.0, gt=1)


class RecordConfig(_Model):
    enabled: bool = True
    dir: str = "logs/runs"
    path: str | None = None
    flush_period_s: float = Field(1.0, gt=0)
    image_every: int = Field(5, ge=0)
    #: "process": JSON encoding, compression and file writing in a forked writer process
    #: (falls back to "inline" where no child can be made, e.g. daemonic workers).
    writer: Literal["process", "inline"] = "process"


class SafetyConfig(_Model):
    """Safety supervisor (spjctl.safety); the deadline is loop.deadline_factor x loop.dt."""

    #: Per-joint acceleration limit (rad/s^2): the change of the command per period is
    #: scaled as a whole to fit. None = no limit.
    accel_limit: list[float] | float | None = None
    #: Stop before a joint enters this margin of its position limit; None = 0 for a
    #: simulator, 5 deg for a real arm.
    position_margin_deg: float | None = Field(None, ge=0)
    #: Real time: a thread stops a moving arm when the loop stalls past the deadline.
    watchdog: bool = True


class RunConfig(_Model):
    driver: str = "viper850-sim"
    seed: int = 0
    scenario: ScenarioConfig = ScenarioConfig()
    target: TargetConfig = TargetConfig()
    controller: ControllerConfig = ControllerConfig()
    robot: RobotConfig = RobotConfig()
    camera: CameraConfig = CameraConfig()
    loop: LoopConfig = LoopConfig()
    record: RecordConfig = RecordConfig()
    safety: SafetyConfig = SafetyConfig()
    inject: InjectConfig = InjectConfig()
    dry_run: bool = False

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


def _fmt_loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc if not (isinstance(p, str) and p.startswith("function-")))


def format_validation_error(source: str, err: ValidationError) -> str:
    """One line: ``source: field: message`` for the first error (count if more)."""
    errs = err.errors()
    first = errs[0]
    loc = _fmt_loc(first["loc"]) or "(root)"
    msg = first["msg"]
    if "input" in first and first["type"] not in ("missing", "extra_forbidden") and not isinstance(
        first["input"], dict
    ):  # a whole section as "input" says nothing (model-level checks name their fields)
        msg += f" (got {first['input']!r})"
    if first["type"] == "extra_forbidden":
        msg = "unknown field"
    more = f" (+{len(errs) - 1} more)" if len(errs) > 1 else ""
    return f"{source}: {loc}: {msg}{more}"


def parse_value(text: str) -> Any:
    """A ``--set`` value is YAML: 1.5, true, [0, 0, 0.1], hardware."""
    return yaml.safe_load(text)


def set_path(data: dict[str, Any], dotted: str, value: Any) -> None:
    node = data
    parts = dotted.split(".")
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
            raise ConfigError(f"--set {item}: expected FIELD=VALUE")
        key, val = item.split("=", 1)
        set_path(data, key.strip(), parse_value(val))
    return data


def read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}:{where}: invalid YAML: {getattr(exc, 'problem', exc)}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: (root): expected a mapping of fields")
    return data


def validate(data: dict[str, Any], source: str) -> RunConfig:
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(source, exc)) from None


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> RunConfig:
    """Load a YAML config (or the defaults) and apply ``--set`` overrides."""
    data: dict[str, Any] = {}
    source = "<defaults>"
    if path is not None:
        data = read_yaml(Path(path))
        source = str(path)
    if overrides:
        data = apply_overrides(data, overrides)
        source = f"{source} (with --set)"
    return validate(data, source)


def config_to_dict(cfg: RunConfig) -> dict[str, Any]:
    return cfg.model_dump(mode="json")
