"""What one control step returns, shared by the reference controller and the fast path.

It lives below both (:mod:`spjctl.controller` and :mod:`spjctl.fastpath` import
it; neither imports the other's module for it), so the fast path receives
everything it needs and never imports the controller.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Array = np.ndarray

SIGMA_FULL = 1  # J_sm (ESM) over all joints
SIGMA_RFM = 2  # roll-first mode, J_sp
SIGMA_HYBRID_PBVS = 3  # switched IBVS/PBVS law (spjctl.classic_task) running PBVS
SIGMA_HYBRID_IBVS = 4  # ... running IBVS


@dataclass
class ControlOutput:
    qdot: Array
    sigma: int  # 1 full law, 2 roll-first mode, 3/4 switched law in PBVS/IBVS; 0 for laws without switching
    lam: float
    delta: float  # roll error (rad), nan when no pose estimate
    err_norm: float  # |e|_2
    err_inf: float  # |e|_inf
    cond: float
    rank: int
    tie_break: bool = False

    @property
    def mode(self) -> str:
        modes = {SIGMA_RFM: "rfm", SIGMA_FULL: "full", SIGMA_HYBRID_PBVS: "pbvs", SIGMA_HYBRID_IBVS: "ibvs"}
        return modes.get(self.sigma, "law")
