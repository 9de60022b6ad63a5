"""An experiment: a base config, axes (grid / zip / cases) and variants (the laws).

Two file formats describe one :class:`Experiment`:

* an experiment file (``spjctl batch``, ``configs/experiments/*.yaml``)::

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
    thresholds: [1.0e-2]              # extra iteration counts
    plots: none                       # default of --plots

* a sweep (``spjctl sweep``, ``docs/sweeps/*.yaml`` or the command line)::

    base: {loop: {max_iterations: 1500}}
    x: {field: scenario.roll_deg, values: "0:180:19"}   # start:stop:count, or a list
    y: {field: scenario.tilt_deg, values: [0, 10, 20, 30, 40]}
    laws: [esm, spjesm, {name: spjasm60, set: {controller.epsilon_deg: 60}}]

Law names are presets (:data:`LAW_PRESETS`, the paper's Table 1 settings). A
sweep is an experiment with the grid {y, x} and one variant per law, its
episodes law-major (all of one law's map, then the next).
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from spjctl.config import (
    ConfigError,
    RunConfig,
    parse_value,
    read_yaml,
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
    # The Table 10 laws (spjctl.laws_classic), with ESM's Table 1 gain as in configs/experiments/table10.yaml.
    **{
        name: {"controller.law": name, "controller.gain.kind": "constant", "controller.gain.lam": 0.5}
        for name in ("pbvs", "ibvs_2half", "ibvs_partitioned", "ibvs_cylindrical", "hybrid_switched")
    },
}


class SweepError(ConfigError):
    """A bad experiment or sweep description (one line naming the file/option and field)."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CaseSpec(_Model):
    """An explicit row of the table with its own overrides."""

    name: str
    id: str | None = None  # short name for episode ids and file names
    set: dict[str, Any] = Field(default_factory=dict)


class VariantSpec(_Model):
    """A column group of the table (a law and its parameters)."""

    name: str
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


@dataclass(frozen=True)
class Axis:
    field: str
    values: tuple[Any, ...]

    @property
    def label(self) -> str:
        return self.field


@dataclass
class Experiment:
    """Everything needed to expand and run the episodes (see :mod:`spjctl.experiments.expand`)."""

    name: str
    title: str
    kind: Literal["batch", "sweep"]
    source: str
    base: dict[str, Any]
    grid: list[Axis]
    zip: list[Axis] = field(default_factory=list)
    cases: list[CaseSpec] = field(default_factory=list)
    variants: list[VariantSpec] = field(default_factory=list)
    cli_sets: list[tuple[str, Any]] = field(default_factory=list)
    thresholds: list[float] = field(default_factory=list)
    plots: str | list[str] = "none"
    description: str = ""
    law_major: bool = False  # sweep: all of one law's episodes first
    base_src: str = ""

    @property
    def row_fields(self) -> list[str]:
        return (["case"] if self.cases else []) + [a.field for a in self.grid] + [a.field for a in self.zip]

    @property
    def n_rows(self) -> int:
        n = max(1, len(self.cases))
        for a in self.grid:
            n *= len(a.values)
        return n * (len(self.zip[0].values) if self.zip else 1)

    @property
    def size(self) -> int:
        """Number of episodes, computed without expanding anything."""
        return self.n_rows * len(self.variants)

    @property
    def plot_axes(self) -> tuple[Axis, Axis] | None:
        """(x, y) of a two-axis grid without cases/zip: the heat maps' axes."""
        if len(self.grid) == 2 and not self.cases and not self.zip:
            return self.grid[1], self.grid[0]
        return None


DEFAULT_MAX_EPISODES = 1_000_000


def max_episodes() -> int:
    """The episode cap: ``SPJCTL_MAX_EPISODES`` or 1,000,000 (checked before anything is expanded)."""
    raw = os.environ.get("SPJCTL_MAX_EPISODES", "")
    try:
        return int(raw) if raw else DEFAULT_MAX_EPISODES
    except ValueError:
        return DEFAULT_MAX_EPISODES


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


def _cli_sets(overrides: list[str] | None) -> list[tuple[str, Any]]:
    out = []
    for item in overrides or []:
        if "=" not in item:
            raise SweepError(f"--set {item}: expected FIELD=VALUE")
        key, val = item.split("=", 1)
        out.append((key.strip(), parse_value(val)))
    return out


def _resolve_base(base: dict[str, Any] | str | None, source: Path) -> tuple[dict[str, Any], str]:
    if base is None:
        return {}, "<defaults>"
    if isinstance(base, dict):
        return base, f"{source}: base"
    p = Path(base)
    candidates = [p] if p.is_absolute() else [source.parent / p, Path.cwd() / p]
    for c in candidates:
        if c.exists():
            return read_yaml(c), str(c)
    raise SweepError(f"{source}: base: run config {base!r} not found")


def parse_values(text: Any, where: str) -> tuple[float, ...]:
    """``start:stop:count`` (inclusive linspace), ``a,b,c``, a YAML list or one number."""
    if isinstance(text, list | tuple):
        vals = list(text)
    elif isinstance(text, int | float) and not isinstance(text, bool):
        vals = [text]
    elif isinstance(text, str) and text.count(":") == 2:
        try:
            a, b, n = text.split(":")
            start, stop, count = float(a), float(b), int(n)
        except ValueError:
            raise SweepError(f"{where}: expected start:stop:count, got {text[:80]!r}") from None
        if count < 1:
            raise SweepError(f"{where}: count must be >= 1, got {count}")
        if not (np.isfinite(start) and np.isfinite(stop)):
            raise SweepError(f"{where}: start and stop must be finite numbers, got {text[:80]!r}")
        if count > max_episodes():
            raise SweepError(f"{where}: {count} values exceed the episode cap {max_episodes()} (SPJCTL_MAX_EPISODES)")
        return tuple(float(v) for v in np.linspace(start, stop, count))
    elif isinstance(text, str):
        items = text.split(",")
        # An empty item ("1,,2", "1,2,") is a typo, not a value to drop: the sweep would silently
        # run fewer values than were typed.
        empty = [i + 1 for i, v in enumerate(items) if not v.strip()]
        if empty and len(items) > 1:
            raise SweepError(f"{where}: value {empty[0]} of {len(items)} is empty in {text[:80]!r}")
        vals = [parse_value(v) for v in items if v.strip()]
    else:
        raise SweepError(f"{where}: expected values, got {str(text)[:80]!r}")
    out = []
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise SweepError(f"{where}: axis values must be numbers, got {str(v)[:80]!r}")
        if not np.isfinite(float(v)):
            raise SweepError(f"{where}: axis values must be finite, got {v!r}")
        out.append(float(v))
    if not out:
        raise SweepError(f"{where}: no values")
    return tuple(out)


def parse_axis(text: str, where: str) -> Axis:
    """``FIELD=VALUES`` from the command line."""
    if "=" not in text:
        raise SweepError(f"{where} {text[:80]}: expected FIELD=start:stop:count or FIELD=a,b,c")
    name, vals = text.split("=", 1)
    return Axis(name.strip(), parse_values(vals.strip(), f"{where} {name.strip()}"))


def parse_laws(spec: Iterable[Any], where: str) -> list[VariantSpec]:
    laws: list[VariantSpec] = []
    for item in spec:
        if isinstance(item, str):
            name = item.strip()
            if name not in LAW_PRESETS:
                raise SweepError(f"{where}: unknown law {name[:80]!r}; presets: {', '.join(LAW_PRESETS)}")
            laws.append(VariantSpec(name=name, id=name, set=dict(LAW_PRESETS[name])))
        elif isinstance(item, dict) and "name" in item:
            name = str(item["name"])
            extra = item.get("set") or {}
            if not isinstance(extra, dict):
                raise SweepError(f"{where}: law {name[:80]}: 'set' must be a mapping of field: value")
            laws.append(VariantSpec(name=name, id=name, set={**LAW_PRESETS.get(name, {}), **extra}))
        else:
            raise SweepError(f"{where}: a law is a preset name or {{name, set}}, got {str(item)[:80]!r}")
    if not laws:
        raise SweepError(f"{where}: no laws")
    names = [lw.name for lw in laws]
    if len(set(names)) != len(names):
        raise SweepError(f"{where}: duplicate law names {names}")
    return laws


def sweep_yaml(exp: Experiment) -> str:
    """A sweep as a YAML file (written beside the results for the record and --replot)."""
    import yaml

    axes = exp.plot_axes
    if axes is None:
        raise SweepError(f"{exp.source}: not a two-axis sweep")
    x, y = axes
    return yaml.safe_dump(
        {
            "base": exp.base,
            "x": {"field": x.field, "values": list(x.values)},
            "y": {"field": y.field, "values": list(y.values)},
            "laws": [{"name": lw.name, "set": lw.set} for lw in exp.variants],
        },
        sort_keys=False,
    )


def describe(exp: Experiment) -> str:
    parts = [f"{exp.size} episodes: {len(exp.variants)} laws ({', '.join(v.id or v.name for v in exp.variants)})"]
    for a in reversed(exp.grid):
        vals = a.values
        parts.append(f"{a.field} {len(vals)} values [{_fmt(vals[0])} … {_fmt(vals[-1])}]")
    if exp.cases:
        parts.append(f"{len(exp.cases)} cases")
    return " × ".join(parts)


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float | int) and not isinstance(v, bool) else str(v)
