"""Per-episode metrics of the vectorized executor, kept as arrays (no per-episode Python per step).

:class:`Acc` is :class:`spjctl.metrics.MetricsAccumulator` for B episodes at
once, plus the columns the result rows take from every control step
(:class:`spjctl.experiments.rows.ExtrasSink` in the single-episode loop).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from spjctl.step import SIGMA_RFM

Array = np.ndarray

#: Outcome codes while running (0 = still running).
REASON_CODES = ["running", "converged", "diverged", "joint_limit", "point_behind_camera", "nan", "budget", "error"]


class Acc:
    """MetricsAccumulator as arrays, plus the columns the batch tables read from logs."""

    def __init__(self, B: int, n_thr: int) -> None:
        z = np.zeros(B)
        self.iterations = np.zeros(B, int)
        self.rfm = np.zeros(B, int)
        self.tie = np.zeros(B, int)
        self.coarse = np.full(B, -1)
        self.final_err = np.full(B, math.nan)
        self.max_cond = z.copy()
        self.cmd, self.cmd_j = z.copy(), np.zeros(B, int)
        self.app, self.app_j = z.copy(), np.zeros(B, int)
        self.energy = z.copy()
        # columns of every control step (the log's /spjctl/control and /spjctl/command), stops included
        self.cond_rfm = np.full(B, -math.inf)
        self.cond_full = np.full(B, -math.inf)
        self.cond_all = np.full(B, -math.inf)
        self.signed, self.signed_j = z.copy(), np.zeros(B, int)
        self.energy_cmd = z.copy()
        self.steps = np.zeros(B, int)
        self.iters_thr = np.full((B, n_thr), -1)
        self.d0 = np.full(B, math.nan)
        self.dmin = np.full(B, math.inf)
        self.dmax = np.full(B, -math.inf)

    def control(self, ix: Array, sigma: Array, err: Array, cond: Array, cmd: Array, thr: Array) -> None:
        """What the log of a control step holds (every step with a law output)."""
        fin = np.isfinite(cond)
        rfm = sigma == SIGMA_RFM
        self.cond_rfm[ix] = np.where(rfm & fin, np.maximum(self.cond_rfm[ix], cond), self.cond_rfm[ix])
        self.cond_full[ix] = np.where(~rfm & fin, np.maximum(self.cond_full[ix], cond), self.cond_full[ix])
        self.cond_all[ix] = np.where(fin, np.maximum(self.cond_all[ix], cond), self.cond_all[ix])
        a = np.abs(np.where(np.isfinite(cmd), cmd, 0.0))
        j = np.argmax(a, axis=1)
        v = cmd[np.arange(len(ix)), j]
        better = np.abs(v) > np.abs(self.signed[ix])
        self.signed[ix] = np.where(better, v, self.signed[ix])
        self.signed_j[ix] = np.where(better, j + 1, self.signed_j[ix])
        self.energy_cmd[ix] = np.maximum(self.energy_cmd[ix], np.einsum("bi,bi->b", a, a))
        self.steps[ix] += 1
        if thr.size:
            hit = (err[:, None] < thr[None, :]) & (self.iters_thr[ix] < 0)
            self.iters_thr[ix] = np.where(hit, self.steps[ix][:, None], self.iters_thr[ix])

    def step(self, ix: Array, sigma: Array, err: Array, cond: Array, cmd: Array, app: Array, tie: Array,
             coarse: Array) -> None:
        """:meth:`MetricsAccumulator.step` for the episodes ``ix``."""
        self.iterations[ix] += 1
        it = self.iterations[ix]
        self.rfm[ix] += sigma == SIGMA_RFM
        self.tie[ix] += tie
        first = (self.coarse[ix] < 0) & (err < coarse)
        self.coarse[ix] = np.where(first, it, self.coarse[ix])
        self.final_err[ix] = err
        self.max_cond[ix] = np.where(np.isfinite(cond), np.maximum(self.max_cond[ix], cond), self.max_cond[ix])
        r = np.arange(len(ix))
        for val, jj, arr in ((self.cmd, self.cmd_j, cmd), (self.app, self.app_j, app)):
            a = np.abs(arr)
            j = np.argmax(a, axis=1)
            m = a[r, j]
            better = m > val[ix]
            val[ix] = np.where(better, m, val[ix])
            jj[ix] = np.where(better, j + 1, jj[ix])
        self.energy[ix] = np.maximum(self.energy[ix], np.einsum("bi,bi->b", app, app))


def result(i: int, reason: Array, detail: list[str], acc: Acc, lastR: Array, lastt: Array,
            P: dict[str, Array], thresholds: list[float]) -> dict[str, Any]:
    from spjctl.geometry import rotation_angle

    d0, dstar = acc.d0[i], P["cdt"][i][2]
    hi, lo = max(d0, dstar), min(d0, dstar)
    R = lastR[i] @ P["cdR"][i].T
    metrics = {
        "iterations": int(acc.iterations[i]),
        "rfm_iterations": int(acc.rfm[i]),
        "coarse_iterations": int(acc.coarse[i]) if acc.coarse[i] >= 0 else None,
        "max_qdot_cmd": float(acc.cmd[i]),
        "max_qdot_cmd_joint": int(acc.cmd_j[i]),
        "max_qdot_applied": float(acc.app[i]),
        "max_qdot_applied_joint": int(acc.app_j[i]),
        "peak_energy": float(acc.energy[i]),
        "max_cond": float(acc.max_cond[i]),
        "retreat_m": max(0.0, float(acc.dmax[i] - hi)),
        "advance_m": max(0.0, float(lo - acc.dmin[i])),
        "final_error_norm": float(acc.final_err[i]),
        "final_translation_mm": float(np.linalg.norm(lastt[i] - P["cdt"][i]) * 1e3),
        "final_rotation_deg": math.degrees(rotation_angle(R)),
        "tie_break_iterations": int(acc.tie[i]),
    }

    def opt(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    extras: dict[str, Any] = {
        "max_cond_rfm": opt(acc.cond_rfm[i]),
        "max_cond_full": opt(acc.cond_full[i]),
        "max_cond_all": opt(acc.cond_all[i]),
        "max_qdot_cmd_signed": float(acc.signed[i]),
        "max_qdot_cmd_joint": int(acc.signed_j[i]),
        "peak_energy_cmd": float(acc.energy_cmd[i]),
    }
    for ti, thv in enumerate(thresholds):
        v = acc.iters_thr[i, ti]
        extras[f"iters@{thv:g}"] = int(v) if v >= 0 else None
    return {"reason": REASON_CODES[reason[i]], "detail": detail[i], "metrics": metrics, "extras": extras}


