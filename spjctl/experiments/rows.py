"""One result row per episode: the single schema of every executor and renderer.

The columns are the union of what ``spjctl batch`` and ``spjctl sweep``
reported. Every column is computed while the episode runs (end metrics from
:class:`spjctl.metrics.MetricsAccumulator`, the rest from the control steps by
:class:`ExtrasSink`, or the vectorized executor's arrays), so a row is the same
whether the episode was recorded or not, and whichever executor ran it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from spjctl.experiments.expand import Episode, format_value
from spjctl.experiments.spec import Experiment
from spjctl.sink import IterationRecord

#: Iterations of a run that did not converge are printed as NC (reason), like the paper.
NAMED_FAILURES = {"diverged", "joint_limit", "point_behind_camera", "nan", "budget", "lost_target"}
#: Reasons that mean the machinery, not the control, failed (exit code 1; rerun on --resume).
INFRA_FAILURES = {"error", "config_error", "crashed", "interrupted"}

METRIC_COLUMNS = [
    "max_qdot_cmd",
    "max_qdot_cmd_joint",
    "max_qdot_cmd_signed",
    "max_qdot_applied",
    "max_qdot_applied_joint",
    "peak_energy",
    "peak_energy_cmd",
    "max_cond",
    "max_cond_rfm",
    "max_cond_full",
    "retreat_mm",
    "advance_mm",
    "final_error_norm",
    "final_translation_mm",
    "final_rotation_deg",
    "tie_break_iterations",
]


def columns(exp: Experiment) -> list[str]:
    """The CSV header: identity, the experiment's own axes, outcome, metrics, provenance."""
    cols = ["index", "id", "law", "variant", "row", "ix", "iy", "x", "y", *exp.row_fields]
    cols += ["reason", "converged", "detail", "iterations", "rfm_iterations", "coarse_iterations"]
    cols += [f"iters@{t:g}" for t in exp.thresholds]
    return [*cols, *METRIC_COLUMNS, "log", "config_hash"]


class ExtrasSink:
    """The columns an end-of-run Metrics lacks, from every control step (as the log holds them).

    The condition number in each mode, the signed largest commanded joint speed
    (commands the loop refused at a stop included), the commanded energy, and
    iteration counts to other thresholds.
    """

    def __init__(self, thresholds: list[float], inner: Any = None) -> None:
        self.thresholds = thresholds
        self.inner = inner
        self.cond_rfm = self.cond_full = self.cond_all = -math.inf
        self.signed, self.signed_j, self.energy = 0.0, 0, 0.0
        self.steps = 0
        self.iters: dict[float, int | None] = dict.fromkeys(thresholds)

    def iteration(self, rec: IterationRecord) -> None:
        if self.inner is not None:
            self.inner.iteration(rec)
        out = rec.out
        if out is None:
            return
        self.steps += 1
        c = out.cond
        if c is not None and math.isfinite(c):
            if out.sigma == 2:
                self.cond_rfm = max(self.cond_rfm, c)
            else:
                self.cond_full = max(self.cond_full, c)
            self.cond_all = max(self.cond_all, c)
        cmd = np.where(np.isfinite(out.qdot), out.qdot, 0.0)
        j = int(np.argmax(np.abs(cmd)))
        if abs(cmd[j]) > abs(self.signed):
            self.signed, self.signed_j = float(cmd[j]), j + 1
        self.energy = max(self.energy, float(cmd @ cmd))
        for t, v in self.iters.items():
            if v is None and out.err_norm < t:
                self.iters[t] = self.steps

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        if self.inner is not None:
            self.inner.event(t, kind, data)

    def extras(self) -> dict[str, Any]:
        def opt(v: float) -> float | None:
            return v if math.isfinite(v) else None

        out: dict[str, Any] = {
            "max_cond_rfm": opt(self.cond_rfm),
            "max_cond_full": opt(self.cond_full),
            "max_cond_all": opt(self.cond_all),
            "max_qdot_cmd_signed": self.signed,
            "max_qdot_cmd_joint": self.signed_j,
            "peak_energy_cmd": self.energy,
        }
        out.update({f"iters@{t:g}": v for t, v in self.iters.items()})
        return out


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def make_row(exp: Experiment, ep: Episode, result: dict[str, Any]) -> dict[str, str]:
    """The row of one episode's result (every value a CSV cell string)."""
    row: dict[str, Any] = {"index": ep.index, "id": ep.id, "law": ep.law, "variant": ep.variant, "row": ep.row_label}
    axes = exp.plot_axes
    if axes is not None:
        x, y = axes
        nx = len(x.values)
        row.update(ix=ep.row % nx, iy=ep.row // nx, x=ep.row_values[x.field], y=ep.row_values[y.field])
    for k, v in ep.row_values.items():
        row[k] = format_value(v) if isinstance(v, list | tuple) else v
    reason = str(result.get("reason", "error"))
    row.update(reason=reason, converged=reason == "converged", detail=result.get("detail", ""))
    m = result.get("metrics") or {}
    ex = result.get("extras") or {}
    for k in ("iterations", "rfm_iterations", "coarse_iterations", "max_qdot_cmd", "max_qdot_cmd_joint",
              "max_qdot_applied", "max_qdot_applied_joint", "peak_energy", "max_cond", "final_error_norm",
              "final_translation_mm", "final_rotation_deg", "tie_break_iterations"):
        row[k] = m.get(k)
    row["retreat_mm"] = None if m.get("retreat_m") is None else m["retreat_m"] * 1e3
    row["advance_mm"] = None if m.get("advance_m") is None else m["advance_m"] * 1e3
    for k in ("max_cond_rfm", "max_cond_full", "max_qdot_cmd_signed", "peak_energy_cmd"):
        row[k] = ex.get(k)
    if m:
        # A command the loop refused (joint limit, safety stop) is not in the end metrics; the
        # tables report what the law asked for, so take the larger (as the logs show it).
        signed = ex.get("max_qdot_cmd_signed")
        if signed is not None and abs(signed) > (row["max_qdot_cmd"] or 0.0):
            row["max_qdot_cmd"], row["max_qdot_cmd_joint"] = abs(signed), ex.get("max_qdot_cmd_joint")
        c_all = ex.get("max_cond_all")
        if c_all is not None and c_all > (row["max_cond"] or 0.0):
            row["max_cond"] = c_all
    for t in exp.thresholds:
        row[f"iters@{t:g}"] = ex.get(f"iters@{t:g}")
    row["log"] = result.get("log") or ""
    row["config_hash"] = ep.hash
    return {k: _cell(v) for k, v in row.items()}
