"""The Table 10 laws inside the servo task: features from an observation, the switched law's state.

:mod:`spjctl.laws_classic` holds the laws as pure functions; this is the thin
stateful part :class:`spjctl.controller.Controller` delegates to for those laws:
it derives each law's features from (s, Z, pose estimate) and keeps the only
state, the mode and bound of the switched IBVS/PBVS law. Everything comes from
the step's inputs, so a replay of recorded inputs recomputes every command.
"""

from __future__ import annotations

import math

import numpy as np

from spjctl import laws, laws_classic
from spjctl.config import ControllerConfig
from spjctl.geometry import inv_h
from spjctl.step import SIGMA_HYBRID_IBVS, SIGMA_HYBRID_PBVS

Array = np.ndarray

#: controller.law values served here.
CLASSIC_LAWS = frozenset({"pbvs", "ibvs_2half", "ibvs_partitioned", "ibvs_cylindrical", "hybrid_switched"})

#: Switching signal of the switched law (ControlOutput.sigma; 1 and 2 are SPJ's full law and RFM).
_SIGMA = {laws_classic.HYBRID_PBVS: SIGMA_HYBRID_PBVS, laws_classic.HYBRID_IBVS: SIGMA_HYBRID_IBVS}


class ClassicTask:
    """One servo task with a law of :data:`CLASSIC_LAWS`."""

    def __init__(self, cfg: ControllerConfig, s_star: Array, Z_star: Array, cdMo: Array, cVe: Array) -> None:
        self.law = cfg.law
        self.cc = cfg.classic
        self.s_star = np.asarray(s_star, dtype=float).reshape(-1, 2)
        self.cdMo = np.asarray(cdMo, dtype=float)
        self.cVe = cVe
        # 2 1/2 D: the target centre's image point and depth at the goal. The depth of the
        # centre of a planar square is the mean of its corners' depths (depth is affine on
        # the plane and the centre is the corners' mean).
        self.p_star = laws_classic.image_centre(self.s_star)
        self.Z0_star = float(np.mean(Z_star))
        self.reset()

    def reset(self) -> None:
        self.mode = self.cc.hybrid_start
        self.V_ref = math.nan

    def _cdMc(self, cMo: Array | None) -> Array:
        if cMo is None:
            raise ValueError(f"{self.law} needs a pose estimate (camera gave none)")
        return self.cdMo @ inv_h(cMo)

    def step(
        self, s: Array, Z: Array, cMo: Array | None, e: Array, L_s: Array, eJe: Array, gain: laws.Gain
    ) -> tuple[laws.LawOutput, int]:
        """(law output, sigma): sigma is 3/4 for the switched law in PBVS/IBVS, else 0."""
        law, cVe = self.law, self.cVe
        if law == "pbvs":
            return laws_classic.pbvs(self._cdMc(cMo), cVe, eJe, gain), 0
        if law == "ibvs_2half":
            cdMc = self._cdMc(cMo)
            p = laws_classic.image_centre(s)
            Z0 = float(np.mean(Z))
            return laws_classic.ibvs_2half(p, Z0, self.p_star, self.Z0_star, cdMc[:3, :3], cVe, eJe, gain), 0
        if law == "ibvs_partitioned":
            cc = self.cc
            return laws_classic.ibvs_partitioned(s, Z, self.s_star, cVe, eJe, gain, cc.k_wz, cc.k_vz), 0
        if law == "ibvs_cylindrical":
            return laws_classic.ibvs_cylindrical(s, Z, self.s_star, cVe, eJe, gain), 0
        if law == "hybrid_switched":
            cdMc = self._cdMc(cMo)
            V_i = laws_classic.lyapunov(e)
            V_p = laws_classic.lyapunov(laws_classic.pbvs_error(cdMc))
            if math.isnan(self.V_ref):  # first step: the idle law's value is the bound's base
                self.V_ref = V_i if self.mode == laws_classic.HYBRID_PBVS else V_p
            self.mode, self.V_ref, _ = laws_classic.hybrid_switch(self.mode, V_i, V_p, self.V_ref, self.cc.hybrid_gamma)
            if self.mode == laws_classic.HYBRID_PBVS:
                out = laws_classic.pbvs(cdMc, cVe, eJe, gain)
            else:
                out = laws.jpc_current(e, L_s, cVe, eJe, gain)
            return out, _SIGMA[self.mode]
        raise ValueError(f"unknown law {law}")  # pragma: no cover - CLASSIC_LAWS and the config agree
