"""Run metrics as in the paper's tables (SPEC section 4), accumulated per iteration.

Definitions:
- iterations: control steps until |e|_2 < threshold (the step that sees it counts);
  rfm_iterations: of those, steps in roll-first mode; coarse_iterations: steps
  until |e|_2 < coarse_threshold (ViSP tutorials' e.e < 1e-4).
- max |q_dot_i| commanded (before saturation) and applied (sent), with the joint.
- peak joint energy: max over time of sum_i q_dot_i^2 of the applied command.
- max condition number of the task Jacobian in use.
- camera retreat / advance: d(t) is the depth of the target origin along the
  optical axis (cMo[2, 3], from the ground-truth pose when the driver has it,
  else the estimate). The task itself moves d from d0 to d*; retreat is how far
  d went above max(d0, d*), advance how far below min(d0, d*).
- final pose error: translation (mm) and rotation angle (deg) of cMo vs cdMo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from spjctl.geometry import rotation_angle

Array = np.ndarray


@dataclass
class Metrics:
    iterations: int = 0
    rfm_iterations: int = 0
    coarse_iterations: int | None = None
    max_qdot_cmd: float = 0.0
    max_qdot_cmd_joint: int = 0
    max_qdot_applied: float = 0.0
    max_qdot_applied_joint: int = 0
    peak_energy: float = 0.0
    max_cond: float = 0.0
    retreat_m: float = 0.0
    advance_m: float = 0.0
    final_error_norm: float = math.nan
    final_translation_mm: float = math.nan
    final_rotation_deg: float = math.nan
    tie_break_iterations: int = 0

    def to_dict(self) -> dict[str, float | int | None]:
        # = dataclasses.asdict (every field is a number or None: nothing to copy deeply), ~10x cheaper
        return {name: getattr(self, name) for name in _FIELDS}


_FIELDS = tuple(f.name for f in fields(Metrics))


class MetricsAccumulator:
    def __init__(self, cdMo: Array, coarse_threshold: float) -> None:
        self.m = Metrics()
        self.cdMo = cdMo
        self.coarse = coarse_threshold
        self.d_star = float(cdMo[2, 3])
        self.d0: float | None = None
        self.d_min = math.inf
        self.d_max = -math.inf
        self._last: Array | None = None

    def observe_pose(self, cMo: Array | None) -> None:
        if cMo is None:
            return
        d = float(cMo[2, 3])
        if self.d0 is None:
            self.d0 = d
        if d < self.d_min:
            self.d_min = d
        if d > self.d_max:
            self.d_max = d
        self._last = cMo  # the final pose error is computed once, in finish()

    def step(self, sigma: int, err_norm: float, cond: float, cmd: Array, applied: Array, tie: bool) -> None:
        self.step_floats(sigma, err_norm, cond, cmd.tolist(), applied, applied.tolist(), tie)

    def step_floats(
        self, sigma: int, err_norm: float, cond: float, cmd: list[float], applied: Array, applied_l: list[float],
        tie: bool,
    ) -> None:
        """:meth:`step` with the commanded q_dot as floats and the applied one as array and floats
        (the loop has them as lists already)."""
        m = self.m
        m.iterations += 1
        if sigma == 2:
            m.rfm_iterations += 1
        if tie:
            m.tie_break_iterations += 1
        if m.coarse_iterations is None and err_norm < self.coarse:
            m.coarse_iterations = m.iterations
        m.final_error_norm = err_norm
        if math.isfinite(cond) and cond > m.max_cond:  # = max(m.max_cond, cond)
            m.max_cond = cond
        # |q_dot| maxima on Python floats (6 numbers cost less than NumPy's per-call overhead):
        # max() and list.index() give np.argmax's first largest entry when nothing is NaN.
        if math.isnan(sum(cmd) + sum(applied_l)):  # a NaN (or Inf - Inf): np.argmax's pick, the first NaN
            a_cmd, a_app = list(map(abs, cmd)), list(map(abs, applied_l))
            peak_cmd, peak_app = a_cmd[int(np.argmax(a_cmd))], a_app[int(np.argmax(a_app))]
        else:
            peak_cmd, peak_app = max(map(abs, cmd)), max(map(abs, applied_l))
        if peak_cmd > m.max_qdot_cmd:
            m.max_qdot_cmd, m.max_qdot_cmd_joint = peak_cmd, list(map(abs, cmd)).index(peak_cmd) + 1
        if peak_app > m.max_qdot_applied:
            m.max_qdot_applied, m.max_qdot_applied_joint = peak_app, list(map(abs, applied_l)).index(peak_app) + 1
        energy = float(applied.dot(applied))  # = applied @ applied (the same ddot), without matmul's overhead
        if energy > m.peak_energy:  # = max(m.peak_energy, energy) (a NaN energy never replaces it)
            m.peak_energy = energy

    def finish(self) -> Metrics:
        last = self._last
        if last is not None:
            d = last[:3, 3] - self.cdMo[:3, 3]
            t_err = math.sqrt(d.dot(d))  # = np.linalg.norm(d): the sqrt of the same ddot
            r_err = rotation_angle(last[:3, :3] @ self.cdMo[:3, :3].T)
            self.m.final_translation_mm = float(t_err * 1e3)
            self.m.final_rotation_deg = math.degrees(r_err)
        if self.d0 is not None:
            hi, lo = max(self.d0, self.d_star), min(self.d0, self.d_star)
            self.m.retreat_m = max(0.0, self.d_max - hi)
            self.m.advance_m = max(0.0, lo - self.d_min)
        return self.m
