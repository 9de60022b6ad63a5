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

The package, one module a concern (import from ``spjctl.config``; the modules are its layout):

- ``base``: the base model (no unknown fields, finite floats), shared field types, ConfigError
- ``controller``: the law, gain (24), part Jacobian (20), tie break, classic laws' parameters
- ``robot``: model, start pose, speed limits, Kortex connection (and its fake)
- ``camera``: camera kind, intrinsics, feature and depth measurement
- ``scenario``: start pose, target, injected errors
- ``run``: RunConfig and the loop, record and safety sections
- ``load``: bounded YAML, ``--set`` overrides, validation, the driver check, error formatting
"""

from __future__ import annotations

from spjctl.config.base import (
    Address,
    ConfigError,
    PerJointLimit,
    clip,
    short_repr,
)
from spjctl.config.camera import IMAGE_THRESHOLD, CameraConfig, resolve_depth
from spjctl.config.controller import (
    GAIN_MAX,
    SENSITIVITY_MAX,
    SENSITIVITY_MIN,
    ClassicLawsConfig,
    ControllerConfig,
    GainConfig,
    PartJacobianEntry,
    TieBreakConfig,
)
from spjctl.config.load import (
    MAX_CONFIG_BYTES,
    MAX_YAML_NODES,
    apply_overrides,
    check_for_driver,
    config_to_dict,
    format_validation_error,
    load_config,
    parse_value,
    read_yaml,
    set_path,
    validate,
)
from spjctl.config.robot import PASSWORD_ENV, ROBOT_MODELS, SECRET_MASK, KortexFakeConfig, RobotConfig
from spjctl.config.run import LoopConfig, RecordConfig, RunConfig, SafetyConfig
from spjctl.config.scenario import InjectConfig, ScenarioConfig, TargetConfig

__all__ = [
    "GAIN_MAX",
    "IMAGE_THRESHOLD",
    "MAX_CONFIG_BYTES",
    "MAX_YAML_NODES",
    "PASSWORD_ENV",
    "ROBOT_MODELS",
    "SECRET_MASK",
    "SENSITIVITY_MAX",
    "SENSITIVITY_MIN",
    "Address",
    "CameraConfig",
    "ClassicLawsConfig",
    "ConfigError",
    "ControllerConfig",
    "GainConfig",
    "InjectConfig",
    "KortexFakeConfig",
    "LoopConfig",
    "PartJacobianEntry",
    "PerJointLimit",
    "RecordConfig",
    "RobotConfig",
    "RunConfig",
    "SafetyConfig",
    "ScenarioConfig",
    "TargetConfig",
    "TieBreakConfig",
    "apply_overrides",
    "check_for_driver",
    "clip",
    "config_to_dict",
    "format_validation_error",
    "load_config",
    "parse_value",
    "read_yaml",
    "resolve_depth",
    "set_path",
    "short_repr",
    "validate",
]
