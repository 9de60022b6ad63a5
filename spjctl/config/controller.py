"""The ``controller`` section: the control law, its gain (24), part Jacobian (20) and tie break."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from spjctl.config.base import _Model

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
