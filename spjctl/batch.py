"""Experiment batches: one YAML per table of the paper, run in parallel, tabulated.

An experiment file describes a set of episodes::

    name: table1                      # results go to out/<name>/ unless --out
    title: "Table 1. Pure rotational error"
    base: {loop: {max_iterations: 1000}}   # a run config: inline mapping or a path
    grid: {scenario.roll_deg: [90, 140, 165, 175, 180]}   # cartesian product
    zip: {}                           # lists that advance together (same length)
    cases: [{name: "Z", set: {scenario.translation: [0, 0, 0.2]}}]  # explicit rows
    variants:                         # the column groups of the table (the laws)
      - name: ESM
        set: {controller.law: esm, controller.gain.kind: constant}
        paper: {"90": {qdot: 1.18, cond: 202527, energy: 1.415, iterations: "176"}}
    thresholds: [1.0e-2]              # extra iteration counts, read from each log
    plots: none                       # default of --plots

Episodes are the product rows x variants, where the rows are the product of
``cases`` (or one empty case), the ``grid`` and the ``zip``. A row's label is
its case name and grid/zip values (``"90"``, ``"0.75, 45"``); ``paper`` maps
row labels to the paper's printed numbers for the side-by-side table.

Every episode's config is built and validated before any episode runs: an
unknown field or a value of the wrong type is a :class:`ConfigError` naming
the experiment file and the grid/variant entry that set it. Results are
written after every episode (``results.csv``), so ``--resume`` skips episodes
whose row is there with the same config hash and whose log exists.
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import itertools
import math
import os
import re
import shlex
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import orjson
import typer
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from spjctl.config import (
    ConfigError,
    RunConfig,
    apply_overrides,
    format_validation_error,
    parse_value,
    read_yaml,
    set_path,
)

#: Iterations of a run that did not converge are printed as NC (reason), like the paper.
NAMED_FAILURES = {"diverged", "joint_limit", "point_behind_camera", "nan", "budget", "lost_target"}
#: Reasons that mean the batch machinery, not the control, failed (exit code 1).
INFRA_FAILURES = {"error", "config_error", "crashed", "interrupted"}

PAPER_KEYS = ("qdot", "cond", "energy", "iterations", "retreat_cm")


# ---------------------------------------------------------------------------
# Experiment file model


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CaseSpec(_Model):
    """An explicit row of the table with its own overrides."""

    name: str
    #: Short name for episode ids and file names (default: from ``name``).
    id: str | None = None
    set: dict[str, Any] = Field(default_factory=dict)


class VariantSpec(_Model):
    """A column group of the table (a law and its parameters)."""

    name: str
    #: Short name for episode ids and file names (default: from ``name``).
    id: str | None = None
    set: dict[str, Any] = Field(default_factory=dict)
    #: The paper's numbers: row label -> {qdot, cond, energy, iterations, retreat_cm}.
    paper: dict[str, dict[Literal["qdot", "cond", "energy", "iterations", "retreat_cm"], Any]] = Field(
        default_factory=dict
    )


class ExperimentSpec(_Model):
    name: str | None = None
    title: str = ""
    description: str = ""
    base: dict[str, Any] | str | None = None
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    zip: dict[str, list[Any]] = Field(default_factory=dict)
    cases: list[CaseSpec] = Field(default_factory=list)
    variants: list[VariantSpec] = Field(default_factory=list)
    thresholds: list[Annotated[float, Field(gt=0)]] = Field(default_factory=list)
    plots: str | list[str] = "none"


@dataclass
class Episode:
    id: str
    variant: str
    row_label: str
    row_values: dict[str, Any]
    config: dict[str, Any]
    hash: str


@dataclass
class Experiment:
    name: str
    title: str
    description: str
    source: Path
    episodes: list[Episode]
    variants: list[VariantSpec]
    rows: list[str]  # row labels in order
    row_fields: list[str]  # "case" and the grid/zip fields
    thresholds: list[float]
    plots: str | list[str]

    def episode(self, eid: str) -> Episode:
        for ep in self.episodes:
            if ep.id == eid:
                return ep
        raise KeyError(eid)


# ---------------------------------------------------------------------------
# Loading and validation


def field_error(path: str) -> str | None:
    """Why the dotted ``path`` is not a RunConfig field (None when it is one)."""
    model: type[BaseModel] | None = RunConfig
    parts = path.split(".")
    for i, p in enumerate(parts):
        if model is None:
            return f"{'.'.join(parts[:i])} has no sub-fields"
        fields = model.model_fields
        if p not in fields:
            close = difflib.get_close_matches(p, list(fields), n=1)
            hint = f" (did you mean {'.'.join([*parts[:i], close[0]])}?)" if close else ""
            return f"unknown field{hint}"
        ann = fields[p].annotation
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    return None


def format_value(v: Any) -> str:
    """Short label text of a grid value: 90, 0.75, (0.1, -0.1, 0)."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float | int):
        return f"{v:g}"
    if isinstance(v, list | tuple):
        return "(" + ", ".join(format_value(x) for x in v) + ")"
    return str(v)


def slug(text: str) -> str:
    s = text.replace("°", "deg").replace("α", "alpha").replace("ε", "eps").replace("λ", "lam")
    s = re.sub(r"[^A-Za-z0-9.+-]+", "_", s).strip("_")
    return s or "x"


def config_hash(cfg: dict[str, Any]) -> str:
    """Hash of everything that shapes an episode's numbers (the record section excluded)."""
    data = {k: v for k, v in cfg.items() if k != "record"}
    return hashlib.sha256(orjson.dumps(data, option=orjson.OPT_SORT_KEYS)).hexdigest()[:16]


def _resolve_base(spec: ExperimentSpec, source: Path) -> tuple[dict[str, Any], str]:
    if spec.base is None:
        return {}, "<defaults>"
    if isinstance(spec.base, dict):
        return spec.base, f"{source}: base"
    p = Path(spec.base)
    candidates = [p] if p.is_absolute() else [source.parent / p, Path.cwd() / p]
    for c in candidates:
        if c.exists():
            return read_yaml(c), str(c)
    raise ConfigError(f"{source}: base: run config {spec.base!r} not found")


def _locate(loc: tuple[Any, ...], origins: list[tuple[str, str]]) -> str | None:
    """The override (origin label) responsible for a validation error at ``loc``."""
    path = ".".join(str(p) for p in loc if not (isinstance(p, str) and p.startswith("function-")))
    best: tuple[int, str] | None = None
    for key, origin in origins:
        # the override set exactly this field, a parent of it, or (cross-field check) a child
        if path == key or path.startswith(key + ".") or (path and key.startswith(path + ".")):
            score = len(key) if path.startswith(key) else len(path)
            if best is None or score > best[0]:
                best = (score, origin)
    return best[1] if best else None


def load_experiment(path: str | Path, overrides: list[str] | None = None) -> Experiment:
    """Read an experiment file, expand its episodes and validate every one of them.

    ``overrides`` (``FIELD=VALUE``, the CLI's ``--set``) apply to every episode, after the
    grid and the variants, so ``--set robot.saturate=false`` reruns a whole table unsaturated.
    """
    source = Path(path)
    raw = read_yaml(source)
    try:
        spec = ExperimentSpec.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(str(source), exc)) from None
    base, base_src = _resolve_base(spec, source)
    cli_sets: list[tuple[str, Any]] = []
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"--set {item}: expected FIELD=VALUE")
        key, val = item.split("=", 1)
        cli_sets.append((key.strip(), parse_value(val)))

    # Every overridden field must exist before any value is looked at.
    named: list[tuple[str, str]] = [(k, f"grid.{k}") for k in spec.grid]
    named += [(k, f"zip.{k}") for k in spec.zip]
    for i, c in enumerate(spec.cases):
        named += [(k, f"cases[{i}] ({c.name}).set.{k}") for k in c.set]
    for i, v in enumerate(spec.variants):
        named += [(k, f"variants[{i}] ({v.name}).set.{k}") for k in v.set]
    named += [(k, f"--set {k}") for k, _ in cli_sets]
    for key, origin in named:
        why = field_error(key)
        if why:
            raise ConfigError(f"{source}: {origin}: {why}")
    for key, values in {**spec.grid, **spec.zip}.items():
        if not values:
            where = "grid" if key in spec.grid else "zip"
            raise ConfigError(f"{source}: {where}.{key}: empty list of values")
    lengths = {len(v) for v in spec.zip.values()}
    if len(lengths) > 1:
        detail = ", ".join(f"{k}: {len(v)}" for k, v in spec.zip.items())
        raise ConfigError(f"{source}: zip: lists must have the same length ({detail})")

    cases = spec.cases or [CaseSpec(name="")]
    variants = spec.variants or [VariantSpec(name="run")]
    seen = [v.name for v in variants]
    if len(set(seen)) != len(seen):
        raise ConfigError(f"{source}: variants: names must be unique ({seen})")
    row_fields = (["case"] if spec.cases else []) + list(spec.grid) + list(spec.zip)
    grid_keys = list(spec.grid)
    grid_rows = list(itertools.product(*spec.grid.values())) if spec.grid else [()]
    zip_keys = list(spec.zip)
    zip_rows = list(zip(*spec.zip.values(), strict=True)) if spec.zip else [()]

    episodes: list[Episode] = []
    rows: list[str] = []
    ids: set[str] = set()
    for case in cases:
        for g in grid_rows:
            for z in zip_rows:
                values: dict[str, Any] = {}
                if spec.cases:
                    values["case"] = case.name
                values.update(zip(grid_keys, g, strict=True))
                values.update(zip(zip_keys, z, strict=True))
                label = ", ".join(format_value(v) for v in values.values()) or "run"
                row_id = (
                    "_".join(
                        [slug(case.id or case.name)] * bool(spec.cases) + [slug(format_value(v)) for v in [*g, *z]]
                    )
                    or "run"
                )
                if label in rows:
                    raise ConfigError(f"{source}: two rows share the label {label!r}; give cases distinct names")
                rows.append(label)
                for vi, var in enumerate(variants):
                    data = apply_overrides(base, [])
                    origins: list[tuple[str, str]] = []
                    for k, v in case.set.items():
                        set_path(data, k, v)
                        origins.append((k, f"cases ({case.name}).set.{k}"))
                    for k, v in zip(grid_keys, g, strict=True):
                        set_path(data, k, v)
                        origins.append((k, f"grid.{k} = {v!r}"))
                    for k, v in zip(zip_keys, z, strict=True):
                        set_path(data, k, v)
                        origins.append((k, f"zip.{k} = {v!r}"))
                    for k, v in var.set.items():
                        set_path(data, k, v)
                        origins.append((k, f"variants[{vi}] ({var.name}).set.{k}"))
                    for k, v in cli_sets:
                        set_path(data, k, v)
                        origins.append((k, f"--set {k}"))
                    eid = f"{slug(var.id or var.name)}_{row_id}" if len(variants) > 1 else row_id
                    while eid in ids:
                        eid += "_"
                    ids.add(eid)
                    try:
                        cfg = RunConfig.model_validate(data)
                    except ValidationError as exc:
                        err = exc.errors()[0]
                        origin = _locate(tuple(err["loc"]), origins)
                        where = origin or f"{base_src}: episode {eid}"
                        msg = format_validation_error(where, exc)
                        raise ConfigError(f"{source}: {msg}") from None
                    cfg_dict = cfg.model_dump(mode="json")
                    episodes.append(Episode(eid, var.name, label, values, cfg_dict, config_hash(cfg_dict)))
    _check_drivers(source, episodes)
    for var in variants:
        for key in var.paper:
            if key not in rows:
                raise ConfigError(f"{source}: variants ({var.name}).paper: no row labelled {key!r} (rows: {rows})")
    return Experiment(
        name=spec.name or source.stem,
        title=spec.title or (spec.name or source.stem),
        description=spec.description.strip(),
        source=source,
        episodes=episodes,
        variants=variants,
        rows=rows,
        row_fields=row_fields,
        thresholds=list(spec.thresholds),
        plots=spec.plots,
    )


def _check_drivers(source: Path, episodes: list[Episode]) -> None:
    from spjctl.driver import available_drivers

    known = available_drivers()
    for ep in episodes:
        name = ep.config["driver"]
        if name not in known:
            raise ConfigError(f"{source}: episode {ep.id}: driver: unknown driver {name!r} (known: {sorted(known)})")


# ---------------------------------------------------------------------------
# Per-episode numbers (metrics of the run plus what only the log has)


def iterations_to(err_norms: list[float], threshold: float) -> int | None:
    """Control steps until |e|_2 < threshold, counting the step that sees it (like Metrics)."""
    for i, e in enumerate(err_norms):
        if e is not None and e < threshold:
            return i + 1
    return None


def log_extras(log: Path, thresholds: Iterable[float]) -> dict[str, Any]:
    """Numbers the end metrics do not hold: the condition number in each mode, the signed
    peak joint velocity, the commanded energy and iteration counts to other thresholds."""
    from spjctl.record import T_CMD, T_CTRL, read_log

    data = read_log(log, {T_CTRL, T_CMD})
    ctrl = [c for c in data.topic(T_CTRL) if not c.get("held")]
    out: dict[str, Any] = {}
    cond_rfm = [c["cond"] for c in ctrl if c.get("sigma") == 2 and c.get("cond") is not None]
    cond_full = [c["cond"] for c in ctrl if c.get("sigma") != 2 and c.get("cond") is not None]
    out["max_cond_rfm"] = max(cond_rfm) if cond_rfm else None
    out["max_cond_full"] = max(cond_full) if cond_full else None
    errs = [c.get("err_norm") for c in ctrl]
    for thr in thresholds:
        out[f"iters@{thr:g}"] = iterations_to(errs, thr)
    best, best_joint, energy = 0.0, 0, 0.0
    for m in data.topic(T_CMD):
        cmd = [x for x in m.get("qdot_cmd") or [] if x is not None and math.isfinite(x)]
        if not cmd:
            continue
        j = max(range(len(cmd)), key=lambda i: abs(cmd[i]))
        if abs(cmd[j]) > abs(best):
            best, best_joint = cmd[j], j + 1
        energy = max(energy, sum(x * x for x in cmd))
    out["max_qdot_cmd_signed"] = best
    out["max_qdot_cmd_joint"] = best_joint
    out["peak_energy_cmd"] = energy
    conds = [c["cond"] for c in ctrl if c.get("cond") is not None and math.isfinite(c["cond"])]
    out["max_cond_all"] = max(conds) if conds else None
    if data.problems:
        out["log_problems"] = "; ".join(data.problems)
    return out


def make_row(ep: Episode, result: dict[str, Any], thresholds: list[float]) -> dict[str, Any]:
    row: dict[str, Any] = {"id": ep.id, "variant": ep.variant, "row": ep.row_label}
    for k, v in ep.row_values.items():
        row[k] = format_value(v) if isinstance(v, list | tuple) else v
    row["reason"] = result.get("reason", "error")
    row["detail"] = result.get("detail", "")
    m = result.get("metrics") or {}
    for k in (
        "iterations",
        "rfm_iterations",
        "coarse_iterations",
        "max_qdot_cmd",
        "max_qdot_cmd_joint",
        "max_qdot_applied",
        "max_qdot_applied_joint",
        "peak_energy",
        "max_cond",
        "final_error_norm",
        "final_translation_mm",
        "final_rotation_deg",
        "tie_break_iterations",
    ):
        row[k] = m.get(k)
    row["retreat_mm"] = None if m.get("retreat_m") is None else m["retreat_m"] * 1e3
    row["advance_mm"] = None if m.get("advance_m") is None else m["advance_m"] * 1e3
    log = result.get("log") or ""
    extras: dict[str, Any] = {}
    if log and Path(log).exists():
        try:
            extras = log_extras(Path(log), thresholds)
        except Exception as exc:  # a damaged log costs its extra columns, not the row
            extras = {"log_problems": f"{type(exc).__name__}: {exc}"}
    for k in ("max_cond_rfm", "max_cond_full", "max_qdot_cmd_signed", "peak_energy_cmd"):
        row[k] = extras.get(k)
    # A command the loop refused (joint limit, safety stop) is in the log but not in the
    # end metrics; the table reports what the law asked for, so take the larger.
    signed = extras.get("max_qdot_cmd_signed")
    if signed is not None and abs(signed) > (row["max_qdot_cmd"] or 0.0):
        row["max_qdot_cmd"], row["max_qdot_cmd_joint"] = abs(signed), extras.get("max_qdot_cmd_joint")
    c_all = extras.get("max_cond_all")
    if c_all is not None and c_all > (row["max_cond"] or 0.0):
        row["max_cond"] = c_all
    for thr in thresholds:
        row[f"iters@{thr:g}"] = extras.get(f"iters@{thr:g}")
    row["log"] = log
    row["log_problems"] = extras.get("log_problems", "")
    row["config_hash"] = ep.hash
    return row


# ---------------------------------------------------------------------------
# Results files


def csv_columns(exp: Experiment) -> list[str]:
    cols = ["id", "variant", "row", *exp.row_fields, "reason", "detail", "iterations", "rfm_iterations"]
    cols += ["coarse_iterations", *[f"iters@{t:g}" for t in exp.thresholds]]
    cols += [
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
        "log",
        "log_problems",
        "config_hash",
    ]
    return cols


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_csv(path: Path, exp: Experiment, rows: dict[str, dict[str, Any]]) -> None:
    import io

    cols = csv_columns(exp)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for ep in exp.episodes:
        if ep.id in rows:
            w.writerow({k: ("" if rows[ep.id].get(k) is None else rows[ep.id].get(k)) for k in cols})
    _atomic_write(path, buf.getvalue())


def read_csv(path: Path) -> dict[str, dict[str, str]]:
    if not path.exists():
        return {}
    with open(path, newline="") as f:
        return {r["id"]: r for r in csv.DictReader(f) if r.get("id")}


def _num(v: Any) -> float | None:
    if v is None or v == "":
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def fmt(v: Any, digits: int = 4) -> str:
    x = _num(v)
    if x is None:
        return "–"
    if not math.isfinite(x):
        return str(x)
    if x != 0 and (abs(x) >= 1e5 or abs(x) < 1e-3):
        return f"{x:.3g}"
    return f"{x:.{digits}g}"


def converged(row: dict[str, Any]) -> bool:
    """A success: converged, or settled at a noisy camera's floor (marked 'S' in tables)."""
    return row.get("reason") in ("converged", "settled")


def iter_cell(row: dict[str, Any]) -> str:
    """'119 (56)' like the paper, 'S 119 (56)' when settled, or 'NC (reason: detail)'."""
    if not converged(row):
        detail = str(row.get("detail") or "")
        return f"NC ({row.get('reason')}: {detail})" if detail else f"NC ({row.get('reason')})"
    it, rfm = row.get("iterations"), _num(row.get("rfm_iterations"))
    mark = "S " if row.get("reason") == "settled" else ""
    return f"{mark}{fmt(it)} ({fmt(rfm)})" if rfm else f"{mark}{fmt(it)}"


def qdot_cell(row: dict[str, Any]) -> str:
    cmd, app = _num(row.get("max_qdot_cmd")), _num(row.get("max_qdot_applied"))
    if cmd is None:
        return "–"
    signed = _num(row.get("max_qdot_cmd_signed"))
    text = fmt(signed if signed is not None and abs(abs(signed) - cmd) <= 1e-12 * max(cmd, 1) else cmd)
    j = row.get("max_qdot_cmd_joint")
    if j not in (None, ""):
        text += f" (q{int(float(j))})"
    if app is not None and abs(app - cmd) > 1e-9 * max(cmd, 1.0):
        text += f", sent {fmt(app)}"
    return text


def energy_cell(row: dict[str, Any]) -> str:
    e_app, e_cmd = _num(row.get("peak_energy")), _num(row.get("peak_energy_cmd"))
    if e_cmd is None or e_app is None or abs(e_cmd - e_app) <= 1e-9 * max(e_cmd, 1.0):
        return fmt(e_app)
    return f"{fmt(e_cmd)}, sent {fmt(e_app)}"


def cond_rfm_cell(row: dict[str, Any]) -> str:
    c = _num(row.get("max_cond_rfm"))
    return "–" if c is None else fmt(c)


def retreat_cell(row: dict[str, Any]) -> str:
    r = _num(row.get("retreat_mm"))
    return "–" if r is None else f"{r:.2f}"


COLUMNS: list[tuple[str, Callable[[dict[str, Any]], str]]] = [
    ("max q̇ rad/s", qdot_cell),
    ("max cond", lambda r: fmt(r.get("max_cond"))),
    ("cond in RFM", cond_rfm_cell),
    ("peak energy Σq̇²", energy_cell),
    ("iterations (RFM)", iter_cell),
    ("retreat mm", retreat_cell),
]


def _md_table(header: list[str], body: list[list[str]]) -> str:
    header = [h.replace("|", "\\|") for h in header]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in body]
    return "\n".join(lines)


def results_markdown(exp: Experiment, rows: dict[str, dict[str, Any]], command: str = "") -> str:
    """results.md: the table laid out like the paper's (one column group per law),
    then the paper's numbers next to ours where the experiment lists them."""
    by_cell = {(r["variant"], r["row"]): r for r in rows.values()}
    out = [f"# {exp.title}", ""]
    if exp.description:
        out += [exp.description, ""]
    if command:
        out += [f"Regenerate: `{command}`", ""]
    thr = ""
    if exp.episodes:
        loop = exp.episodes[0].config["loop"]
        thr = f"‖e‖₂ < {loop['threshold']:g}"
    out += [
        f"Iterations to {thr} (roll-first-mode iterations in brackets); NC = not converged, with the named "
        "reason. max |q̇| is the largest commanded joint speed (signed, with the joint), 'sent' the applied "
        "one when saturation cut it; energy is max over time of Σq̇² (commanded, and sent when different); "
        "retreat is how far the camera moved away from the target beyond max(start, goal) depth.",
        "",
    ]
    # One wide table like the paper's: a group of columns per law, headed by the law's short id.
    short = {var.name: var.id or slug(var.name) for var in exp.variants}
    if len(exp.variants) > 1:
        out += [*(f"- **{short[v.name]}**: {v.name}" for v in exp.variants), ""]
    header = ["row"] + [
        f"{short[var.name]}: {c}" if len(exp.variants) > 1 else c for var in exp.variants for c, _ in COLUMNS
    ]
    body = []
    for label in exp.rows:
        cells = [label]
        for var in exp.variants:
            r = by_cell.get((var.name, label))
            cells += [f(r) if r else "not run" for _, f in COLUMNS]
        body.append(cells)
    out += [_md_table(header, body), ""]
    extra = [f"iters@{t:g}" for t in exp.thresholds]
    header = ["row", *[v.name for v in exp.variants]]
    body = []
    for label in exp.rows:
        cells = [label]
        for var in exp.variants:
            r = by_cell.get((var.name, label))
            if r is None:
                cells.append("not run")
                continue
            parts = [f"1e-2: {fmt(r.get('coarse_iterations'))}"]
            parts += [f"{c[6:]}: {fmt(r.get(c))}" for c in extra]
            cells.append(", ".join(parts))
        body.append(cells)
    out += [
        "## Iterations to other thresholds",
        "",
        "The paper's counts were taken at an unstated, looser threshold; these are read from each log.",
        "",
        _md_table(header, body),
        "",
    ]
    cmp_rows = []
    for var in exp.variants:
        for label, ref in var.paper.items():
            r = by_cell.get((var.name, label))
            if r is None:
                continue
            cmp_rows.append(
                [
                    label,
                    var.name,
                    _paper(ref, "qdot"),
                    qdot_cell(r),
                    _paper(ref, "cond"),
                    fmt(r.get("max_cond")),
                    _paper(ref, "energy"),
                    energy_cell(r),
                    _paper(ref, "iterations"),
                    iter_cell(r) + f" [1e-2: {fmt(r.get('coarse_iterations'))}]",
                    _paper(ref, "retreat_cm"),
                    "–" if _num(r.get("retreat_mm")) is None else f"{_num(r.get('retreat_mm')) / 10:.3f}",
                ]
            )
    if cmp_rows:
        header = [
            "row",
            "law",
            "q̇ paper",
            "q̇ ours",
            "cond paper",
            "cond ours",
            "energy paper",
            "energy ours",
            "iterations paper",
            "iterations ours",
            "retreat cm paper",
            "retreat cm ours",
        ]
        out += ["## Paper vs ours", "", _md_table(header, cmp_rows), ""]
    return "\n".join(out)


def _paper(ref: dict[str, Any], key: str) -> str:
    v = ref.get(key)
    if v is None:
        return "–"
    return fmt(v) if isinstance(v, int | float) and not isinstance(v, bool) else str(v)


# ---------------------------------------------------------------------------
# Running


@dataclass
class BatchResult:
    out_dir: Path
    rows: dict[str, dict[str, Any]] = field(default_factory=dict)
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    plots: list[Path] = field(default_factory=list)

    @property
    def infra_failures(self) -> list[str]:
        return [i for i in self.ran if self.rows[i]["reason"] in INFRA_FAILURES]


def select_plots(exp: Experiment, spec: str | list[str] | None) -> list[str]:
    """Episode ids chosen by ``all``, ``none`` or ``ID,ID`` (unknown ids are an error)."""
    if spec is None:
        spec = exp.plots
    items = spec if isinstance(spec, list) else [s.strip() for s in str(spec).split(",") if s.strip()]
    if items in ([], ["none"]):
        return []
    if items == ["all"]:
        return [ep.id for ep in exp.episodes]
    known = {ep.id for ep in exp.episodes}
    for i in items:
        if i not in known:
            raise ConfigError(f"{exp.source}: plots: no episode {i!r} (see --dry-run for the ids)")
    return items


def finished(row: dict[str, Any] | None, ep: Episode) -> bool:
    """A previous result counts when its config hash matches and its log is still there."""
    if not row or row.get("config_hash") != ep.hash or not row.get("reason"):
        return False
    if row.get("reason") in INFRA_FAILURES:
        return False  # try again: the machinery, not the control, failed
    log = row.get("log") or ""
    return not ep.config["record"]["enabled"] or (bool(log) and Path(log).exists())


def prepare_items(exp: Experiment, out_dir: Path, todo: list[Episode]) -> list[dict[str, Any]]:
    items = []
    for ep in todo:
        cfg = dict(ep.config)
        log = None
        if cfg["record"]["enabled"]:
            log = str(out_dir / "logs" / f"{ep.id}.mcap")
            cfg["record"] = {**cfg["record"], "path": log}
        items.append({"id": ep.id, "config": cfg, "log": log})
    return items


def run_batch(
    exp: Experiment,
    out_dir: Path,
    workers: int | None = None,
    resume: bool = False,
    on_done: Callable[[dict[str, Any], int, int], None] | None = None,
    command: str = "",
) -> BatchResult:
    """Run every (unfinished) episode in worker processes; write results after each one."""
    from concurrent.futures.process import BrokenProcessPool

    from spjctl.parallel import run_items

    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "logs").mkdir(exist_ok=True)
    res = BatchResult(out_dir)
    old = read_csv(out_dir / "results.csv") if resume else {}
    todo = []
    for ep in exp.episodes:
        if resume and finished(old.get(ep.id), ep):
            res.rows[ep.id] = old[ep.id]
            res.skipped.append(ep.id)
        else:
            todo.append(ep)
    items = prepare_items(exp, out_dir, todo)
    by_id = {ep.id: ep for ep in exp.episodes}
    total = len(items)
    csv_path, md_path = out_dir / "results.csv", out_dir / "results.md"

    def take(result: dict[str, Any]) -> None:
        ep = by_id[result["id"]]
        row = make_row(ep, result, exp.thresholds)
        res.rows[ep.id] = row
        res.ran.append(ep.id)
        write_csv(csv_path, exp, res.rows)
        if on_done is not None:
            on_done(row, len(res.ran), total)

    try:
        pending = list(items)
        while pending:
            try:
                for result in run_items(pending, workers):
                    take(result)
            except BrokenProcessPool:
                # A worker died (segfault, OOM): run what is left one at a time in fresh pools
                # so the episode that kills its process is named and the others still run.
                left = [it for it in pending if it["id"] not in res.rows]
                for it in left:
                    try:
                        for result in run_items([it], 2):
                            take(result)
                    except BrokenProcessPool:
                        take({"id": it["id"], "reason": "crashed", "detail": "worker process died", "log": it["log"]})
            pending = [it for it in pending if it["id"] not in res.rows]
    finally:  # also on Ctrl-C: what finished is tabulated ('not run' for the rest)
        write_csv(csv_path, exp, res.rows)
        _atomic_write(md_path, results_markdown(exp, res.rows, command))
    return res


def dump_episode_configs(exp: Experiment, out_dir: Path) -> Path:
    """The resolved config of every episode, for the record (experiment.yaml)."""
    path = out_dir / "experiment.yaml"
    data = {"experiment": str(exp.source), "episodes": {ep.id: ep.config for ep in exp.episodes}}
    _atomic_write(path, yaml.safe_dump(data, sort_keys=False))
    return path


# ---------------------------------------------------------------------------
# Terminal side of `spjctl batch` (rich progress bar and summary; exit codes as in cli.py:
# 0 the batch ran -- a run that did not converge is a result, reported NC --, 1 an episode
# failed in the machinery (exception, crashed worker), 2 bad input, 130 interrupted).

console = Console()
err_console = Console(stderr=True)
EXIT_FAIL, EXIT_INPUT, EXIT_INTERRUPT = 1, 2, 130


def _fail_input(msg: str) -> typer.Exit:
    err_console.print(f"[bold red]error:[/] {msg}", highlight=False, soft_wrap=True)
    return typer.Exit(EXIT_INPUT)


def _plot_one(args: tuple[str, str, str]) -> str:
    from spjctl.plot import plot_run

    log, png, title = args
    return str(plot_run(log, png, title))


def _plot_cmp(args: tuple[list[str], str, list[str], str]) -> str:
    from spjctl.plot import plot_compare

    logs, png, labels, title = args
    return str(plot_compare(logs, png, labels, title))


def write_plots(exp: Any, rows: dict[str, dict[str, Any]], ids: list[str], out_dir: Path, workers: int) -> list[Path]:
    """A panel per chosen episode, and per row an overlay of its chosen episodes (one per law)."""
    pdir = out_dir / "plots"
    jobs_one, jobs_cmp = [], []
    for eid in ids:
        r = rows.get(eid)
        if r and r.get("log") and Path(r["log"]).exists():
            ep = exp.episode(eid)
            title = f"{exp.name} · {ep.variant} · {ep.row_label} · {r['reason']}"
            jobs_one.append((r["log"], str(pdir / f"{eid}.png"), title))
    chosen = set(ids)
    for label in exp.rows:
        eps = [ep for ep in exp.episodes if ep.row_label == label and ep.id in chosen]
        logs = [rows[ep.id]["log"] for ep in eps if rows.get(ep.id, {}).get("log")]
        if len(eps) >= 2 and len(logs) == len(eps) and all(Path(p).exists() for p in logs):
            jobs_cmp.append(
                (logs, str(pdir / f"compare_{slug(label)}.png"), [ep.variant for ep in eps], f"{exp.name} · {label}")
            )
    if not jobs_one and not jobs_cmp:
        return []
    with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
        done = list(pool.map(_plot_one, jobs_one)) + list(pool.map(_plot_cmp, jobs_cmp))
    return [Path(p) for p in done]


def _summary(exp: Any, rows: dict[str, dict[str, Any]]) -> Table:
    short = {v.name: v.id or v.name for v in exp.variants}
    t = Table(title=exp.title, header_style="bold")
    for c in ("row", "law", "max |q̇|", "max cond", "energy", "iterations (RFM)", "retreat mm"):
        t.add_column(c, justify="left" if c in ("row", "law", "iterations (RFM)") else "right")
    for ep in exp.episodes:
        r = rows.get(ep.id)
        if r is None:
            continue
        ok = converged(r)
        it = iter_cell(r)
        r_mm = r.get("retreat_mm")
        t.add_row(
            ep.row_label,
            short.get(ep.variant, ep.variant),
            qdot_cell(r),
            fmt(r.get("max_cond")),
            energy_cell(r),
            it if ok else f"[red]{it}[/]",
            "–" if r_mm in (None, "") else f"{float(r_mm):.2f}",
        )
    return t


def batch_command(
    experiment: Path,
    workers: int | None,
    resume: bool,
    dry_run: bool,
    plots: str | None,
    out: Path | None,
    overrides: list[str],
) -> None:
    from spjctl.parallel import default_workers

    try:
        exp = load_experiment(experiment, overrides)
        plot_ids = select_plots(exp, plots)
    except ConfigError as exc:
        raise _fail_input(str(exc)) from None
    if workers is not None and workers < 1:
        raise _fail_input(f"--workers: must be >= 1 (got {workers})")
    n_workers = workers or default_workers()
    out_dir = out or Path("out") / exp.name
    if dry_run:
        t = Table(title=f"{exp.title}: {len(exp.episodes)} episodes → {out_dir}/", header_style="bold")
        for c in ("id", "law", "row", "config hash"):
            t.add_column(c)
        for ep in exp.episodes:
            t.add_row(ep.id, ep.variant, ep.row_label, ep.hash)
        console.print(t)
        if plot_ids:
            console.print(f"plots: {', '.join(plot_ids)}")
        return
    argv = ["spjctl", "batch", str(experiment)]
    if out is not None:
        argv += ["--out", str(out)]
    for o in overrides:
        argv += ["--set", o]
    command = shlex.join(argv)
    out_dir.mkdir(parents=True, exist_ok=True)
    dump_episode_configs(exp, out_dir)
    t0 = time.perf_counter()  # wall time for the user only; never enters the numbers
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[last]}"),
        console=err_console,
        transient=False,
    )
    failed: list[str] = []
    with progress:
        task = progress.add_task(exp.name, total=None, last="")

        def on_done(row: dict[str, Any], done: int, total: int) -> None:
            ok = converged(row)
            if not ok:
                failed.append(row["id"])
            mark = "[green]✓[/]" if ok else f"[red]NC {row['reason']}[/]"
            progress.update(task, total=total, completed=done, last=f"{row['id']} {mark}")

        try:
            res = run_batch(exp, out_dir, n_workers, resume, on_done, command)
        except KeyboardInterrupt:
            progress.stop()
            err_console.print(
                f"[yellow]interrupted; finished episodes are in {out_dir}/results.csv — "
                f"rerun with --resume to continue[/]"
            )
            raise typer.Exit(EXIT_INTERRUPT) from None
        progress.update(task, total=max(len(res.ran), 1), completed=max(len(res.ran), 1))
    elapsed = time.perf_counter() - t0
    console.print(_summary(exp, res.rows))
    if res.skipped:
        console.print(f"resumed: skipped {len(res.skipped)} finished episode(s), ran {len(res.ran)}")
    png = write_plots(exp, res.rows, plot_ids, out_dir, n_workers) if plot_ids else []
    console.print(
        f"{len(res.ran)} episode(s) in {elapsed:.1f} s with {n_workers} worker(s); "
        f"{len(failed)} not converged → {out_dir}/results.csv, results.md"
        + (f", {len(png)} plot(s) in {out_dir}/plots/" if png else "")
    )
    bad = res.infra_failures
    if bad:
        for eid in bad:
            err_console.print(f"[red]{eid}: {res.rows[eid]['reason']}: {res.rows[eid]['detail']}[/]", soft_wrap=True)
        raise typer.Exit(EXIT_FAIL)
