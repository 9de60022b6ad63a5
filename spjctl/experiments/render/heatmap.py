"""Heat maps of a two-axis experiment (a sweep): one PNG per law and metric, and overview.png.

The engine keeps four numbers per episode (:class:`Grid`, a few bytes each),
so a 100,000-episode map is drawn without holding any rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spjctl.experiments.expand import slug
from spjctl.experiments.spec import Experiment, SweepError

#: Plotted metrics: key -> (title, CSV column, colour map).
METRICS: dict[str, tuple[str, str, str]] = {
    "outcome": ("outcome", "reason", ""),
    "iterations": ("iterations to |e|₂ < threshold (converged runs)", "iterations", "viridis"),
    "max_qdot": ("max commanded |q̇ᵢ| (rad/s, log; x = failed)", "max_qdot_cmd", "magma"),
    "retreat": ("camera retreat (mm, log; x = failed)", "retreat_mm", "cividis"),
}

#: Metrics drawn on a log scale, with the floor values are clipped to.
LOG_METRICS = {"max_qdot": 1e-2, "retreat": 1e-2}

#: Outcome colours: converged first, then the loop's named failures.
OUTCOMES = [
    ("converged", "#2e7d32"),
    ("settled", "#81c784"),
    ("budget", "#f9a825"),
    ("diverged", "#c62828"),
    ("joint_limit", "#6a1b9a"),
    ("point_behind_camera", "#1565c0"),
    ("nan", "#000000"),
    ("lost_target", "#8d6e63"),
    ("error", "#616161"),
]


@dataclass
class Grid:
    """The four plotted numbers per cell (all that the main process keeps per episode)."""

    outcome: np.ndarray  # index into OUTCOMES, -1 not run
    iterations: np.ndarray
    max_qdot: np.ndarray
    retreat: np.ndarray

    @classmethod
    def empty(cls, n: int) -> Grid:
        shape = (n,)
        return cls(
            np.full(shape, -1, dtype=np.int8),
            np.full(shape, np.nan, dtype=np.float32),
            np.full(shape, np.nan, dtype=np.float32),
            np.full(shape, np.nan, dtype=np.float32),
        )

    def put(self, i: int, row: dict[str, str]) -> None:
        """Episode ``i``'s numbers from its result row."""
        reason = row.get("reason", "error")
        self.outcome[i] = _CODES.get(reason, _CODES["error"])
        it, q, r = _f(row.get("iterations")), _f(row.get("max_qdot_cmd")), _f(row.get("retreat_mm"))
        self.iterations[i] = it if reason in ("converged", "settled") else math.nan
        self.max_qdot[i] = q
        self.retreat[i] = r

    def maps(self, n_laws: int, ny: int, nx: int) -> Grid:
        """The arrays as (law, y, x) maps (episodes are law-major, x fastest)."""
        shape = (n_laws, ny, nx)
        return Grid(*(a.reshape(shape) for a in (self.outcome, self.iterations, self.max_qdot, self.retreat)))

    def per_law(self, exp: Experiment) -> list[dict[str, Any]]:
        """Converged count, median iterations, worst command, worst retreat of each law."""
        out = []
        nl = len(exp.variants)
        for li, var in enumerate(exp.variants):
            idx = np.arange(li, self.outcome.size, nl) if not exp.law_major else np.arange(
                li * exp.n_rows, (li + 1) * exp.n_rows)
            oc, it = self.outcome[idx], self.iterations[idx]
            conv, ran = int(np.count_nonzero(oc == 0)), int(np.count_nonzero(oc >= 0))
            q, r = self.max_qdot[idx], self.retreat[idx]
            out.append({
                "law": var.id or var.name,
                "episodes": ran,
                "converged": conv,
                "median_iterations": float(np.nanmedian(it)) if conv else math.nan,
                "max_qdot_cmd": float(np.nanmax(q)) if np.isfinite(q).any() else math.nan,
                "max_retreat_mm_converged": float(np.nanmax(np.where(oc == 0, r, np.nan))) if conv else math.nan,
                "failures": {name: int(np.count_nonzero(oc == k)) for k, (name, _) in enumerate(OUTCOMES)
                             if k and (oc == k).any()},
            })
        return out


def _edges(v: tuple[float, ...]) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.size == 1:
        return np.array([a[0] - 0.5, a[0] + 0.5])
    mid = (a[1:] + a[:-1]) / 2.0
    return np.concatenate(([a[0] - (mid[0] - a[0])], mid, [a[-1] + (a[-1] - mid[-1])]))


def _draw(ax: Any, sw: Experiment, grid: Grid, li: int, metric: str, ranges: dict[str, tuple[float, float]]) -> Any:
    from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm

    xa, ya = sw.plot_axes  # type: ignore[misc]
    xe, ye = _edges(xa.values), _edges(ya.values)
    if metric == "outcome":
        cmap = ListedColormap([c for _, c in OUTCOMES])
        cmap = cmap.with_extremes(bad="#ffffff")
        data = np.ma.masked_less(grid.outcome[li].astype(float), 0)
        norm = BoundaryNorm(np.arange(-0.5, len(OUTCOMES) + 0.5), cmap.N)
        im = ax.pcolormesh(xe, ye, data, cmap=cmap, norm=norm, edgecolors="white", linewidth=0.3)
    else:
        import matplotlib
        from matplotlib.colors import Normalize

        data = getattr(grid, metric)[li]
        lo, hi = ranges[metric]
        cmap = matplotlib.colormaps[METRICS[metric][2]].copy()
        cmap = cmap.with_extremes(bad="#dddddd")  # not converged (iterations) / not run
        if metric in LOG_METRICS:
            # Log scale: sub-mm retreats and rad/s-level speeds stay visible beside the outliers.
            floor = LOG_METRICS[metric]
            data = np.where(np.isfinite(data), np.maximum(data, floor), np.nan)
            norm: Any = LogNorm(vmin=floor, vmax=max(hi, floor * 10.0))
        else:
            norm = Normalize(vmin=lo, vmax=hi if hi > lo else lo + 1.0)
        im = ax.pcolormesh(
            xe, ye, np.ma.masked_invalid(data), cmap=cmap, norm=norm, edgecolors="white", linewidth=0.3
        )
        # Mark failed episodes so a colour never hides a failure (their numbers are up to the stop).
        iy, ix = np.nonzero(grid.outcome[li] > 1)  # neither converged nor settled
        if iy.size and metric != "iterations":
            xs, ys = np.asarray(xa.values)[ix], np.asarray(ya.values)[iy]
            ax.scatter(xs, ys, marker="x", s=9, linewidths=0.7, color="#9e9e9e", label="failed")
    ax.set_xlabel(xa.label)
    ax.set_ylabel(ya.label)
    return im


def _ranges(grid: Grid) -> dict[str, tuple[float, float]]:
    out = {}
    for metric in ("iterations", "max_qdot", "retreat"):
        a = getattr(grid, metric)
        fin = a[np.isfinite(a)]
        out[metric] = (float(fin.min()), float(fin.max())) if fin.size else (0.0, 1.0)
    return out


def _colorbar(fig: Any, ax: Any, im: Any, metric: str) -> None:
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    if metric == "outcome":
        cb.set_ticks(range(len(OUTCOMES)))
        cb.set_ticklabels([o for o, _ in OUTCOMES], fontsize=7)


def write_plots(sw: Experiment, flat: Grid, out: Path) -> list[Path]:
    """One PNG per law and metric, plus overview.png (laws as rows, metrics as columns)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xa, ya = sw.plot_axes  # type: ignore[misc]
    grid = flat.maps(len(sw.variants), len(ya.values), len(xa.values))
    ranges = _ranges(grid)  # shared colour scales: the laws are compared at a glance
    paths: list[Path] = []
    for li, law in enumerate(sw.variants):
        for metric, (title, _, _) in METRICS.items():
            fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
            im = _draw(ax, sw, grid, li, metric, ranges)
            _colorbar(fig, ax, im, metric)
            ax.set_title(f"{law.id or law.name}: {title}", fontsize=10)
            fig.tight_layout()
            p = out / f"{slug(law.id or law.name)}_{metric}.png"
            fig.savefig(p)
            plt.close(fig)
            paths.append(p)
    nl, nm = len(sw.variants), len(METRICS)
    fig, axes = plt.subplots(nl, nm, figsize=(4.6 * nm, 3.3 * nl), dpi=100, squeeze=False)
    for li, law in enumerate(sw.variants):
        for mi, (metric, (title, _, _)) in enumerate(METRICS.items()):
            ax = axes[li][mi]
            im = _draw(ax, sw, grid, li, metric, ranges)
            _colorbar(fig, ax, im, metric)
            ax.set_title(f"{law.id or law.name}: {title}", fontsize=9)
    fig.suptitle(
        f"convergence basins: {xa.label} × {ya.label} ({sw.size} episodes; grey = not converged / n.a.)",
        fontsize=11,
    )
    fig.tight_layout()
    p = out / "overview.png"
    fig.savefig(p)
    plt.close(fig)
    paths.append(p)
    return paths




def _f(v: str | None) -> float:
    try:
        return float(v) if v not in (None, "") else math.nan
    except ValueError:
        return math.nan


_CODES = {name: k for k, (name, _) in enumerate(OUTCOMES)}


def replot(out: Path) -> list[Path]:
    """Redraw the PNGs of a finished sweep from its sweep.yaml and results.csv (no episode runs)."""
    from spjctl.experiments.load import load_sweep
    from spjctl.experiments.render.csv import read_rows

    spec_path, csv_path = out / "sweep.yaml", out / "results.csv"
    for p in (spec_path, csv_path):
        if not p.is_file():
            raise SweepError(f"{p}: not found (is {out} a sweep's output folder?)")
    exp = load_sweep(spec_path, None, None, None, None, [])
    grid = Grid.empty(exp.size)
    for row in read_rows(csv_path):
        i = int(row["index"])
        if 0 <= i < exp.size:
            grid.put(i, row)
    return write_plots(exp, grid, out)
