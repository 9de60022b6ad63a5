"""``spjctl sweep``: convergence-basin maps over two scenario axes for several laws.

The paper claims SPJASM widens the convergence zone of ESM. A sweep runs one
episode per (law, x, y) cell of a grid over two config fields, e.g. the roll
about the optical axis x the target tilt::

    spjctl sweep --x scenario.roll_deg=0:180:19 --y scenario.tilt_deg=0:40:9 --laws esm,spjesm,spjasm

or from a YAML file (``spjctl sweep SWEEP.yaml``)::

    base: {loop: {max_iterations: 1500}}     # a run config: inline mapping or a path
    x: {field: scenario.roll_deg, values: "0:180:19"}   # start:stop:count, or a list
    y: {field: scenario.tilt_deg, values: [0, 10, 20, 30, 40]}
    laws: [esm, spjesm, {name: spjasm60, set: {controller.epsilon_deg: 60}}]

Law names are presets (:data:`LAW_PRESETS`, the paper's Table 1 settings)
applied on top of the base config; a mapping ``{name, set}`` defines another.

Output (``--out``, default ``out/sweep``): ``results.csv`` (one row per
episode, in grid order whatever order they finished in, so two executors give
the same file), one heat-map PNG per law and metric (outcome, iterations,
max commanded joint speed, camera retreat) and ``overview.png`` (laws x metrics).

Memory: episodes are generated lazily, run with at most 2 x workers in flight,
and each result is appended to a partial CSV as it arrives; the main process
keeps only the byte offset of each row and the four plotted numbers per cell
(a few bytes per episode). ``results.csv`` is then written in grid order from
the offsets. Episodes do not record MCAP unless ``--record``.

Executors: local worker processes (:func:`spjctl.parallel.run_items`), or Dask
(``pip install -e .[dask]``; ``--scheduler ADDRESS`` of a running
``dask.distributed`` scheduler whose workers can import spjctl, or
``--scheduler local`` for a ``LocalCluster`` on this machine).
"""

from __future__ import annotations

import copy
import csv
import io
import math
import resource
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from spjctl.config import (
    ConfigError,
    apply_overrides,
    config_to_dict,
    parse_value,
    read_yaml,
    set_path,
    validate,
)

#: Law presets (paper Table 1): name -> config overrides on top of the base config.
LAW_PRESETS: dict[str, dict[str, Any]] = {
    "esm": {"controller.law": "esm", "controller.gain.kind": "constant", "controller.gain.lam": 0.5},
    "spjesm": {
        "controller.law": "spjesm",
        "controller.gain.kind": "constant",
        "controller.gain.lam": 0.5,
        "controller.alpha": 0.75,
    },
    "spjasm": {"controller.law": "spjasm", "controller.gain.kind": "adaptive"},
    "esm_adaptive": {"controller.law": "esm", "controller.gain.kind": "adaptive"},
    "mesm": {"controller.law": "mesm", "controller.gain.kind": "constant", "controller.gain.lam": 0.5},
    "mjp": {"controller.law": "mjp", "controller.gain.kind": "constant", "controller.gain.lam": 0.5},
    "jpc_current": {"controller.law": "jpc_current", "controller.gain.kind": "constant", "controller.gain.lam": 0.5},
    "jpc_desired": {"controller.law": "jpc_desired", "controller.gain.kind": "constant", "controller.gain.lam": 0.5},
}

CSV_FIELDS = [
    "index",
    "law",
    "ix",
    "iy",
    "x",
    "y",
    "reason",
    "converged",
    "iterations",
    "rfm_iterations",
    "coarse_iterations",
    "max_qdot_cmd",
    "max_qdot_applied",
    "peak_energy",
    "max_cond",
    "retreat_mm",
    "advance_mm",
    "final_error_norm",
    "final_translation_mm",
    "final_rotation_deg",
    "tie_break_iterations",
    "detail",
]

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
    ("budget", "#f9a825"),
    ("diverged", "#c62828"),
    ("joint_limit", "#6a1b9a"),
    ("point_behind_camera", "#1565c0"),
    ("nan", "#000000"),
    ("lost_target", "#8d6e63"),
    ("error", "#616161"),
]


class SweepError(ValueError):
    """A bad sweep description (one line naming the file/option and field)."""


@dataclass(frozen=True)
class Axis:
    field: str
    values: tuple[float, ...]

    @property
    def label(self) -> str:
        return self.field


def parse_values(text: Any, where: str) -> tuple[float, ...]:
    """``start:stop:count`` (inclusive linspace), ``a,b,c``, a YAML list or one number."""
    if isinstance(text, list | tuple):
        vals = list(text)
    elif isinstance(text, int | float):
        vals = [text]
    elif isinstance(text, str) and text.count(":") == 2:
        try:
            a, b, n = text.split(":")
            start, stop, count = float(a), float(b), int(n)
        except ValueError:
            raise SweepError(f"{where}: expected start:stop:count, got {text!r}") from None
        if count < 1:
            raise SweepError(f"{where}: count must be >= 1, got {count}")
        return tuple(float(v) for v in np.linspace(start, stop, count))
    elif isinstance(text, str):
        vals = [parse_value(v) for v in text.split(",") if v.strip()]
    else:
        raise SweepError(f"{where}: expected values, got {text!r}")
    out = []
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise SweepError(f"{where}: axis values must be numbers, got {v!r}")
        out.append(float(v))
    if not out:
        raise SweepError(f"{where}: no values")
    return tuple(out)


def parse_axis(text: str, where: str) -> Axis:
    """``FIELD=VALUES`` from the command line."""
    if "=" not in text:
        raise SweepError(f"{where} {text}: expected FIELD=start:stop:count or FIELD=a,b,c")
    name, vals = text.split("=", 1)
    return Axis(name.strip(), parse_values(vals.strip(), f"{where} {name.strip()}"))


@dataclass
class Law:
    name: str
    overrides: dict[str, Any]


def parse_laws(spec: Iterable[Any], where: str) -> list[Law]:
    laws: list[Law] = []
    for item in spec:
        if isinstance(item, str):
            name = item.strip()
            if name not in LAW_PRESETS:
                raise SweepError(f"{where}: unknown law {name!r}; presets: {', '.join(LAW_PRESETS)}")
            laws.append(Law(name, dict(LAW_PRESETS[name])))
        elif isinstance(item, dict) and "name" in item:
            base = dict(LAW_PRESETS.get(str(item["name"]), {}))
            extra = item.get("set") or {}
            if not isinstance(extra, dict):
                raise SweepError(f"{where}: law {item['name']}: 'set' must be a mapping of field: value")
            laws.append(Law(str(item["name"]), {**base, **extra}))
        else:
            raise SweepError(f"{where}: a law is a preset name or {{name, set}}, got {item!r}")
    if not laws:
        raise SweepError(f"{where}: no laws")
    names = [lw.name for lw in laws]
    if len(set(names)) != len(names):
        raise SweepError(f"{where}: duplicate law names {names}")
    return laws


@dataclass
class Sweep:
    base: dict[str, Any]
    x: Axis
    y: Axis
    laws: list[Law]
    source: str = "<command line>"
    record: bool = False
    log_dir: Path | None = None

    @property
    def size(self) -> int:
        return len(self.laws) * len(self.x.values) * len(self.y.values)

    def index(self, li: int, ix: int, iy: int) -> int:
        return (li * len(self.y.values) + iy) * len(self.x.values) + ix

    def config_dict(self, law: Law, xv: float, yv: float) -> dict[str, Any]:
        data = copy.deepcopy(self.base)
        for k, v in law.overrides.items():
            set_path(data, k, v)
        set_path(data, self.x.field, xv)
        set_path(data, self.y.field, yv)
        return data

    def validate(self) -> None:
        """Build and validate the corner episodes of every law before anything runs."""
        for law in self.laws:
            for xv in {self.x.values[0], self.x.values[-1]}:
                for yv in {self.y.values[0], self.y.values[-1]}:
                    validate(self.config_dict(law, xv, yv), f"{self.source}: law {law.name}")

    def items(self) -> Iterator[dict[str, Any]]:
        """Episode work items, lazily, in grid order."""
        for li, law in enumerate(self.laws):
            for iy, yv in enumerate(self.y.values):
                for ix, xv in enumerate(self.x.values):
                    i = self.index(li, ix, iy)
                    item: dict[str, Any] = {"id": i, "config": self.config_dict(law, xv, yv)}
                    if self.record and self.log_dir is not None:
                        item["log"] = str(self.log_dir / f"{law.name}_{ix:03d}_{iy:03d}.mcap")
                    yield item

    def cell(self, index: int) -> tuple[int, int, int]:
        nx, ny = len(self.x.values), len(self.y.values)
        li, rest = divmod(index, nx * ny)
        iy, ix = divmod(rest, nx)
        return li, ix, iy


def load_sweep(
    path: Path | None,
    x: str | None,
    y: str | None,
    laws: str | None,
    base_config: Path | None,
    overrides: list[str],
) -> Sweep:
    """A sweep from a YAML file and/or the command line (the command line wins)."""
    spec: dict[str, Any] = {}
    source = "<command line>"
    if path is not None:
        spec = read_yaml(path)
        source = str(path)
        unknown = set(spec) - {"base", "x", "y", "laws"}
        if unknown:
            raise SweepError(f"{source}: unknown field(s) {', '.join(sorted(unknown))} (known: base, x, y, laws)")
    # Base config: the file's base (mapping or path), or --config; then --set.
    base_spec = spec.get("base")
    cfg_path: Path | None = base_config
    base_data: dict[str, Any] = {}
    if base_config is None and isinstance(base_spec, str):
        cfg_path = (path.parent / base_spec) if path is not None and not Path(base_spec).is_absolute() else Path(
            base_spec
        )
    elif isinstance(base_spec, dict):
        base_data = base_spec
    elif base_spec is not None and base_config is None:
        raise SweepError(f"{source}: base: expected a mapping or a config path")
    if cfg_path is not None:
        base_data = read_yaml(cfg_path)
    base_data = apply_overrides(base_data, overrides)
    # Resolve once, so every episode carries the full config (as a batch does).
    cfg = validate(base_data, f"{cfg_path or source}: base")
    base = config_to_dict(cfg.model_copy(update={"record": cfg.record.model_copy(update={"enabled": False})}))

    def axis(name: str, cli: str | None) -> Axis:
        if cli is not None:
            return parse_axis(cli, f"--{name}")
        a = spec.get(name)
        if a is None:
            raise SweepError(f"{source}: {name}: missing (give --{name} FIELD=start:stop:count)")
        if not isinstance(a, dict) or "field" not in a or "values" not in a:
            raise SweepError(f"{source}: {name}: expected {{field, values}}")
        return Axis(str(a["field"]), parse_values(a["values"], f"{source}: {name}.values"))

    ax, ay = axis("x", x), axis("y", y)
    if ax.field == ay.field:
        raise SweepError(f"{source}: x and y sweep the same field {ax.field}")
    if laws is not None:
        law_list = parse_laws(laws.split(","), "--laws")
    else:
        law_list = parse_laws(spec.get("laws") or ["esm", "spjesm", "spjasm"], f"{source}: laws")
    sw = Sweep(base, ax, ay, law_list, source)
    try:
        sw.validate()
    except ConfigError as exc:
        raise SweepError(str(exc)) from None
    return sw


# -- executors ---------------------------------------------------------------------------------


def run_items_dask(
    items: Iterable[dict[str, Any]], scheduler: str, workers: int | None = None, connect_timeout: float = 10.0
) -> Iterator[dict[str, Any]]:
    """Like :func:`spjctl.parallel.run_items` on a Dask cluster, streaming, bounded in flight."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SweepError("--scheduler needs Dask: pip install -e '.[dask]'") from None
    from spjctl.parallel import default_workers, run_item

    cluster = None
    if scheduler == "local":
        cluster = LocalCluster(
            n_workers=workers or default_workers(),
            threads_per_worker=1,  # PyBullet and the GIL: one episode per process
            processes=True,
            dashboard_address=None,
        )
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=connect_timeout)
        except OSError as exc:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    try:
        slots = max(1, sum(client.nthreads().values()))
        window = 2 * slots
        it = iter(items)
        ac = as_completed()
        inflight = 0
        for item in it:
            ac.add(client.submit(run_item, item, pure=False))
            inflight += 1
            if inflight >= window:
                break
        for fut in ac:
            res = fut.result()
            fut.release()
            inflight -= 1
            yield res
            nxt = next(it, None)
            if nxt is not None:
                ac.add(client.submit(run_item, nxt, pure=False))
                inflight += 1
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# -- results -----------------------------------------------------------------------------------


def _num(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def result_row(sw: Sweep, res: dict[str, Any]) -> list[str]:
    li, ix, iy = sw.cell(int(res["id"]))
    m = res.get("metrics") or {}
    reason = str(res.get("reason", "error"))
    retreat = m.get("retreat_m")
    advance = m.get("advance_m")
    return [
        str(res["id"]),
        sw.laws[li].name,
        str(ix),
        str(iy),
        _num(sw.x.values[ix]),
        _num(sw.y.values[iy]),
        reason,
        "1" if reason == "converged" else "0",
        _num(m.get("iterations")),
        _num(m.get("rfm_iterations")),
        _num(m.get("coarse_iterations")),
        _num(m.get("max_qdot_cmd")),
        _num(m.get("max_qdot_applied")),
        _num(m.get("peak_energy")),
        _num(m.get("max_cond")),
        _num(None if retreat is None else retreat * 1e3),
        _num(None if advance is None else advance * 1e3),
        _num(m.get("final_error_norm")),
        _num(m.get("final_translation_mm")),
        _num(m.get("final_rotation_deg")),
        _num(m.get("tie_break_iterations")),
        str(res.get("detail", "")),
    ]


def _csv_line(row: list[str]) -> bytes:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(row)
    return buf.getvalue().encode()


@dataclass
class Grid:
    """The four plotted numbers per cell (all that the main process keeps per episode)."""

    outcome: np.ndarray  # index into OUTCOMES, -1 not run
    iterations: np.ndarray
    max_qdot: np.ndarray
    retreat: np.ndarray

    @classmethod
    def empty(cls, n_laws: int, ny: int, nx: int) -> Grid:
        shape = (n_laws, ny, nx)
        return cls(
            np.full(shape, -1, dtype=np.int8),
            np.full(shape, np.nan, dtype=np.float32),
            np.full(shape, np.nan, dtype=np.float32),
            np.full(shape, np.nan, dtype=np.float32),
        )

    def put(self, li: int, ix: int, iy: int, res: dict[str, Any]) -> None:
        names = [o for o, _ in OUTCOMES]
        reason = str(res.get("reason", "error"))
        self.outcome[li, iy, ix] = names.index(reason) if reason in names else names.index("error")
        m = res.get("metrics") or {}
        if reason == "converged" and m.get("iterations") is not None:
            self.iterations[li, iy, ix] = m["iterations"]
        if m.get("max_qdot_cmd") is not None:
            self.max_qdot[li, iy, ix] = m["max_qdot_cmd"]
        if m.get("retreat_m") is not None:
            self.retreat[li, iy, ix] = 1e3 * m["retreat_m"]


@dataclass
class SweepSummary:
    episodes: int
    seconds: float
    out: Path
    csv: Path
    pngs: list[Path]
    per_law: list[dict[str, Any]]
    peak_rss_main_mb: float
    peak_rss_worker_mb: float
    executor: str


def _peak_rss_mb() -> tuple[float, float]:
    """Peak resident memory (MB) of this process and of its largest reaped child (Linux KB units)."""
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    return me, kids


def run_sweep(
    sw: Sweep,
    out: Path,
    workers: int | None = None,
    scheduler: str | None = None,
    on_result: Callable[[int, dict[str, Any]], None] | None = None,
    plots: bool = True,
) -> SweepSummary:
    """Run every episode, stream rows to disk, write results.csv in grid order and the PNGs."""
    from spjctl.parallel import run_items

    out.mkdir(parents=True, exist_ok=True)
    if sw.record:
        sw.log_dir = out / "logs"
        sw.log_dir.mkdir(exist_ok=True)
    n = sw.size
    nx, ny = len(sw.x.values), len(sw.y.values)
    grid = Grid.empty(len(sw.laws), ny, nx)
    offsets = np.full(n, -1, dtype=np.int64)
    lengths = np.zeros(n, dtype=np.int32)
    partial = out / "results.partial.csv"
    t0 = time.perf_counter()
    source: Iterator[dict[str, Any]]
    if scheduler:
        source = run_items_dask(sw.items(), scheduler, workers)
        executor = f"dask ({scheduler})"
    else:
        source = run_items(sw.items(), workers)
        executor = f"processes ({workers or 'all cores'})"
    done = 0
    with partial.open("wb") as fh:
        for res in source:
            i = int(res["id"])
            line = _csv_line(result_row(sw, res))
            offsets[i] = fh.tell()
            lengths[i] = len(line)
            fh.write(line)
            fh.flush()  # a crash keeps every finished row
            li, ix, iy = sw.cell(i)
            grid.put(li, ix, iy, res)
            done += 1
            if on_result is not None:
                on_result(done, res)
    seconds = time.perf_counter() - t0
    csv_path = out / "results.csv"
    with partial.open("rb") as src, csv_path.open("wb") as dst:
        dst.write(_csv_line(CSV_FIELDS))
        for i in range(n):
            if offsets[i] >= 0:
                src.seek(int(offsets[i]))
                dst.write(src.read(int(lengths[i])))
    partial.unlink()
    pngs = write_plots(sw, grid, out) if plots else []
    per_law = []
    for li, law in enumerate(sw.laws):
        oc = grid.outcome[li]
        conv = int(np.count_nonzero(oc == 0))
        ran = int(np.count_nonzero(oc >= 0))
        it = grid.iterations[li]
        per_law.append(
            {
                "law": law.name,
                "episodes": ran,
                "converged": conv,
                "median_iterations": float(np.nanmedian(it)) if conv else math.nan,
                "max_qdot_cmd": float(np.nanmax(grid.max_qdot[li])) if ran else math.nan,
                "max_retreat_mm_converged": float(np.nanmax(np.where(oc == 0, grid.retreat[li], np.nan)))
                if conv
                else math.nan,
                "failures": {
                    name: int(np.count_nonzero(oc == k))
                    for k, (name, _) in enumerate(OUTCOMES)
                    if k and (oc == k).any()
                },
            }
        )
    me, kids = _peak_rss_mb()
    return SweepSummary(done, seconds, out, csv_path, pngs, per_law, me, kids, executor)


# -- plots -------------------------------------------------------------------------------------


def _edges(v: tuple[float, ...]) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.size == 1:
        return np.array([a[0] - 0.5, a[0] + 0.5])
    mid = (a[1:] + a[:-1]) / 2.0
    return np.concatenate(([a[0] - (mid[0] - a[0])], mid, [a[-1] + (a[-1] - mid[-1])]))


def _draw(ax: Any, sw: Sweep, grid: Grid, li: int, metric: str, ranges: dict[str, tuple[float, float]]) -> Any:
    from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm

    xe, ye = _edges(sw.x.values), _edges(sw.y.values)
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
        iy, ix = np.nonzero(grid.outcome[li] > 0)
        if iy.size and metric != "iterations":
            xs, ys = np.asarray(sw.x.values)[ix], np.asarray(sw.y.values)[iy]
            ax.scatter(xs, ys, marker="x", s=9, linewidths=0.7, color="#9e9e9e", label="failed")
    ax.set_xlabel(sw.x.label)
    ax.set_ylabel(sw.y.label)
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


def write_plots(sw: Sweep, grid: Grid, out: Path) -> list[Path]:
    """One PNG per law and metric, plus overview.png (laws as rows, metrics as columns)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ranges = _ranges(grid)  # shared colour scales: the laws are compared at a glance
    paths: list[Path] = []
    for li, law in enumerate(sw.laws):
        for metric, (title, _, _) in METRICS.items():
            fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
            im = _draw(ax, sw, grid, li, metric, ranges)
            _colorbar(fig, ax, im, metric)
            ax.set_title(f"{law.name}: {title}", fontsize=10)
            fig.tight_layout()
            p = out / f"{law.name}_{metric}.png"
            fig.savefig(p)
            plt.close(fig)
            paths.append(p)
    nl, nm = len(sw.laws), len(METRICS)
    fig, axes = plt.subplots(nl, nm, figsize=(4.6 * nm, 3.3 * nl), dpi=100, squeeze=False)
    for li, law in enumerate(sw.laws):
        for mi, (metric, (title, _, _)) in enumerate(METRICS.items()):
            ax = axes[li][mi]
            im = _draw(ax, sw, grid, li, metric, ranges)
            _colorbar(fig, ax, im, metric)
            ax.set_title(f"{law.name}: {title}", fontsize=9)
    fig.suptitle(
        f"convergence basins: {sw.x.label} × {sw.y.label} ({sw.size} episodes; grey = not converged / n.a.)",
        fontsize=11,
    )
    fig.tight_layout()
    p = out / "overview.png"
    fig.savefig(p)
    plt.close(fig)
    paths.append(p)
    return paths


def replot(out: Path) -> list[Path]:
    """Redraw the PNGs of a finished sweep from its sweep.yaml and results.csv (no episode runs)."""
    spec_path, csv_path = out / "sweep.yaml", out / "results.csv"
    for p in (spec_path, csv_path):
        if not p.is_file():
            raise SweepError(f"{p}: not found (is {out} a sweep's output folder?)")
    sw = load_sweep(spec_path, None, None, None, None, [])
    grid = Grid.empty(len(sw.laws), len(sw.y.values), len(sw.x.values))
    with csv_path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            metrics = None
            if row["iterations"]:
                metrics = {
                    "iterations": int(row["iterations"]),
                    "max_qdot_cmd": float(row["max_qdot_cmd"]),
                    "retreat_m": float(row["retreat_mm"]) / 1e3,
                }
            li, ix, iy = sw.cell(int(row["index"]))
            grid.put(li, ix, iy, {"reason": row["reason"], "metrics": metrics})
    return write_plots(sw, grid, out)


def describe(sw: Sweep) -> str:
    return (
        f"{sw.size} episodes: {len(sw.laws)} laws ({', '.join(lw.name for lw in sw.laws)}) × "
        f"{sw.x.field} {len(sw.x.values)} values [{sw.x.values[0]:g} … {sw.x.values[-1]:g}] × "
        f"{sw.y.field} {len(sw.y.values)} values [{sw.y.values[0]:g} … {sw.y.values[-1]:g}]"
    )


def sweep_yaml(sw: Sweep) -> str:
    """The sweep as a YAML file (written beside the results for the record)."""
    return yaml.safe_dump(
        {
            "base": sw.base,
            "x": {"field": sw.x.field, "values": list(sw.x.values)},
            "y": {"field": sw.y.field, "values": list(sw.y.values)},
            "laws": [{"name": lw.name, "set": lw.overrides} for lw in sw.laws],
        },
        sort_keys=False,
    )

