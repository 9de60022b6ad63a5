"""The servo task: features + law + switching state (like ViSP's vpServo).

:class:`Controller` turns one observation (s, Z, pose estimate) and the
manipulator Jacobian eJe into a joint-velocity command with one of the laws of
:mod:`spjctl.laws`. It owns the only state of the control: the switching
signal sigma of (25)-(26). Everything it needs is in its inputs, so replaying
recorded inputs reproduces every command bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from spjctl import laws
from spjctl.classic_task import CLASSIC_LAWS, ClassicTask
from spjctl.config import ConfigError, ControllerConfig, GainConfig
from spjctl.geometry import inv_h, roll_error, twist_transform
from spjctl.step import SIGMA_FULL, SIGMA_RFM, ControlOutput
from spjctl.tiebreak import ArmKinematics, TieBreak

Array = np.ndarray

__all__ = ["SIGMA_FULL", "SIGMA_RFM", "ControlOutput", "Controller", "make_gain", "part_jacobian_entries"]


def make_gain(cfg: GainConfig) -> laws.Gain:
    """The gain of a law: a constant, or (24) with the configured input x."""
    if cfg.kind == "constant":
        return cfg.lam
    lam0, lam_inf, slope0, which = cfg.lam0, cfg.lam_inf, cfg.slope0, cfg.input

    def gain(e: Array, u: Array, factor: float) -> float:
        if which == "feature_error":
            x = float(np.max(np.abs(e)))
        elif which == "joint_command":
            x = float(np.max(np.abs(u)))
        else:  # ViSP: |J1^+ e|_inf with J1 = J / factor
            x = factor * float(np.max(np.abs(u)))
        return laws.adaptive_gain(x, lam0, lam_inf, slope0)

    return gain


def part_jacobian_entries(cfg: ControllerConfig, roll_joint: int) -> list[tuple[int, int, float]]:
    if cfg.part_jacobian is None:
        return [(roll_joint, 5, cfg.alpha)]
    return [(p.joint - 1, laws.TWIST_AXES.index(p.axis), p.value) for p in cfg.part_jacobian]


class Controller:
    """One servo task for a given desired feature set and camera mount."""

    def __init__(
        self,
        cfg: ControllerConfig,
        s_star: Array,
        Z_star: Array,
        cdMo: Array,
        eMc: Array,
        n_joints: int,
        roll_joint: int,
        kinematics: ArmKinematics | None = None,
        q_limits: tuple[Array, Array] | None = None,
        feature_noise: float | None = None,
    ) -> None:
        self.cfg = cfg
        self.s_star = np.asarray(s_star, dtype=float)
        self.cdMo = np.asarray(cdMo, dtype=float)
        self.L_star = laws.interaction_matrix(self.s_star, Z_star)
        self.cVe = twist_transform(inv_h(np.asarray(eMc, dtype=float)))
        self.n_joints = n_joints
        entries = part_jacobian_entries(cfg, roll_joint)
        for joint, _, _ in entries:
            if not 0 <= joint < n_joints:
                raise ValueError(f"part_jacobian joint {joint + 1} outside 1..{n_joints}")
        self.J_p = laws.part_jacobian(n_joints, entries)
        rolls = [j for j, axis, _ in entries if axis == 5]
        self.tie_joint = rolls[0] if rolls else -1
        # Which way at a 180 deg tie: needs the arm's model and limits to see where each turn ends.
        self.tie = TieBreak(
            cfg.tie_break, max(self.tie_joint, 0), self.cdMo, eMc, self.cVe[5], kinematics, q_limits,
            feature_noise, self.s_star.size,
        )
        self.gain = make_gain(cfg.gain)
        self.switching = cfg.law in ("spjasm", "spjesm")
        self.epsilon = math.radians(cfg.epsilon_deg)
        self.hysteresis = math.radians(cfg.hysteresis_deg)
        self.sigma = 0
        # The Table 10 laws (spjctl.laws_classic): features and switched-law state there.
        self.classic = ClassicTask(cfg, s_star, Z_star, self.cdMo, self.cVe) if cfg.law in CLASSIC_LAWS else None
        self._checked = False  # part Jacobian checked against the arm (first step)
        # Fast path (spjctl.fastpath): the reference's results (tested within 1e-12), ~5x cheaper.
        self._fast = None
        if cfg.fast_path:
            from spjctl.fastpath import FastStep

            self._fast = FastStep(self)

    def reset(self) -> None:
        self.sigma = 0
        if self.classic is not None:
            self.classic.reset()
        self.tie.reset()

    def _update_sigma(self, delta: float) -> int:
        """Switching signal of (25)-(26): RFM while |delta| > epsilon."""
        if not math.isfinite(delta):
            return self.sigma or SIGMA_RFM  # no pose yet: start in RFM, else keep
        if self.sigma == 0:
            return SIGMA_RFM if abs(delta) > self.epsilon else SIGMA_FULL
        if self.sigma == SIGMA_RFM:
            return SIGMA_FULL if abs(delta) <= self.epsilon else SIGMA_RFM
        if self.cfg.switching == "hysteresis" and abs(delta) > self.epsilon + self.hysteresis:
            return SIGMA_RFM
        return SIGMA_FULL

    def _tie(self, ae: float, na: float, ne: float, delta: float, cMo: Array | None, eJe: Array) -> float | None:
        """Joint direction of the tie break's floor command, or None (spjctl.tiebreak)."""
        if self.tie_joint < 0:
            return None
        return self.tie(ae, na, ne, delta, cMo, eJe)

    def step(self, s: Array, Z: Array, cMo: Array | None, eJe: Array, q: Array | None = None) -> ControlOutput:
        """One command; ``q`` (the joint state) lets the tie break check the joint limits."""
        self.tie.q = q
        if not self._checked:
            self.check_part_jacobian(eJe)
        if self._fast is not None:
            return self._fast.step(s, Z, cMo, eJe)
        return self.reference_step(s, Z, cMo, eJe)

    def check_part_jacobian(self, eJe: Array) -> None:
        """Refuse a part Jacobian whose roll entry turns the camera the other way than the arm does.

        J_p is the model of what the roll joint does to the camera; if its entry has the
        opposite sign of the arm's own (cVe eJe)[5, j], every roll-first command turns the
        camera away from the goal and RFM settles at 180 deg (measured on the Jaco-2).
        """
        self._checked = True
        if not self.switching or self.tie_joint < 0:
            return
        j = self.tie_joint
        w_model = float(self.cVe[5] @ self.J_p[:, j])
        w_arm = float(self.cVe[5] @ eJe[:, j])
        # Only a clear reversal: a joint that barely rolls the camera (|w_arm| small, e.g.
        # a general J_p on a non-roll joint) is the user's modelling choice, not a sign slip.
        if w_model * w_arm < 0.0 and abs(w_arm) >= 0.5 * abs(w_model):
            raise ConfigError(
                f"controller.part_jacobian: the roll entry on joint {j + 1} turns the camera about its "
                f"optical axis at {w_model:+.3g} per rad/s, the arm at {w_arm:+.3g}: flip its sign"
            )

    def reference_step(self, s: Array, Z: Array, cMo: Array | None, eJe: Array) -> ControlOutput:
        """The step as the plain composition of spjctl.laws (the fast path's oracle)."""
        s = np.asarray(s, dtype=float)
        e = laws.feature_error(s, self.s_star)
        L_s = laws.interaction_matrix(s, Z)
        delta = roll_error(self.cdMo, cMo) if cMo is not None else math.nan
        law = self.cfg.law
        sigma = 0
        if self.switching:
            sigma = self.sigma = self._update_sigma(delta)
        if self.classic is not None:
            out, sigma = self.classic.step(s, Z, cMo, e, L_s, eJe, self.gain)
        elif sigma == SIGMA_RFM:
            kappa = self.cfg.tie_break.kappa if self.tie_joint >= 0 else 0.0

            def tie(ae: float, na: float, ne: float) -> float | None:
                return self._tie(ae, na, ne, delta, cMo, eJe)

            out = laws.spj(e, L_s, self.L_star, self.cVe, self.J_p, self.gain, kappa, self.tie_joint, tie)
        elif sigma == SIGMA_FULL or law == "esm":
            out = laws.esm(e, L_s, self.L_star, self.cVe, eJe, self.gain)
        elif law == "mjp":
            out = laws.mjp(e, L_s, self.L_star, self.cVe, eJe, self.gain)
        elif law == "mesm":
            if cMo is None:
                raise ValueError("MESM needs a pose estimate (camera gave none)")
            T = laws.mesm_T(self.cdMo, cMo)
            out = laws.mesm(e, L_s, self.L_star, T, self.cVe, eJe, self.gain)
        elif law == "jpc_current":
            out = laws.jpc_current(e, L_s, self.cVe, eJe, self.gain)
        elif law == "jpc_desired":
            out = laws.jpc_desired(e, self.L_star, self.cVe, eJe, self.gain)
        else:  # pragma: no cover - the config's Literal forbids it
            raise ValueError(f"unknown law {law}")
        return ControlOutput(
            qdot=out.qdot,
            sigma=sigma,
            lam=out.lam,
            delta=delta,
            err_norm=float(np.linalg.norm(e)),
            err_inf=float(np.max(np.abs(e))),
            cond=out.cond,
            rank=out.rank,
            tie_break=out.tie_break,
        )
