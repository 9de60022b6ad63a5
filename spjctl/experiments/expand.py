"""Expansion: an :class:`~spjctl.experiments.spec.Experiment` -> its episodes, lazily.

Rows are the product of ``cases`` (or one empty case), the ``grid`` and the
``zip``; episodes are rows x variants (row-major for a batch table,
variant-major for a sweep). The size is known before anything is expanded and
refused above :func:`max_episodes` (``SPJCTL_MAX_EPISODES``, default 1,000,000).

Validation happens before any episode runs (:func:`check`): every overridden
field must exist; every episode is built and validated for experiments up to
:data:`VALIDATE_ALL` episodes, otherwise every axis value and every variant
and case are (each once) -- a bad value is a :class:`SweepError` naming the
file and the grid/variant entry that set it. Episode ids and log names are
slugs (``[A-Za-z0-9.+-_]``), so no name in an experiment can place a file
outside ``--out``.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import orjson
from pydantic import ValidationError

from spjctl.config import RunConfig, format_validation_error, set_path
from spjctl.experiments.spec import CaseSpec, Experiment, SweepError, field_error, max_episodes

#: Experiments up to this size have every episode validated before the first runs.
VALIDATE_ALL = 5000
@dataclass
class Episode:
    index: int  # position in the results (grid order)
    id: str  # slug: episode id and log file name
    variant: str  # the variant's (law's) name
    law: str  # its short id
    row: int
    row_label: str
    row_values: dict[str, Any]
    config: dict[str, Any]
    hash: str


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
    """A file-name-safe id: never a path separator, never '..' or '.' alone."""
    s = text.replace("°", "deg").replace("α", "alpha").replace("ε", "eps").replace("λ", "lam")
    s = re.sub(r"[^A-Za-z0-9.+-]+", "_", s)
    s = re.sub(r"\.{2,}", "_", s)  # no '..' anywhere
    s = re.sub(r"_+", "_", s).strip("_.")
    return s[:80] or "x"


def config_hash(cfg: dict[str, Any]) -> str:
    """Hash of everything that shapes an episode's numbers (the record section excluded)."""
    data = {k: v for k, v in cfg.items() if k != "record"}
    return hashlib.sha256(orjson.dumps(data, option=orjson.OPT_SORT_KEYS)).hexdigest()[:16]


def _rows(exp: Experiment) -> Iterator[tuple[CaseSpec | None, tuple[Any, ...], tuple[Any, ...]]]:
    cases: list[CaseSpec | None] = list(exp.cases) or [None]
    grid = itertools.product(*(a.values for a in exp.grid)) if exp.grid else iter([()])
    grid_rows = list(grid) if len(cases) > 1 or exp.zip else grid
    zip_rows = list(zip(*(a.values for a in exp.zip), strict=True)) if exp.zip else [()]
    for case in cases:
        for g in grid_rows:
            for z in zip_rows:
                yield case, g, z


def row_label(exp: Experiment, case: CaseSpec | None, g: tuple[Any, ...], z: tuple[Any, ...]) -> str:
    vals = ([case.name] if case is not None else []) + [format_value(v) for v in (*g, *z)]
    return ", ".join(vals) or "run"


def _row_id(case: CaseSpec | None, g: tuple[Any, ...], z: tuple[Any, ...]) -> str:
    parts = ([slug(case.id or case.name)] if case is not None else []) + [slug(format_value(v)) for v in (*g, *z)]
    return "_".join(parts) or "run"


def _config(exp: Experiment, case: CaseSpec | None, g: tuple[Any, ...], z: tuple[Any, ...], vi: int,
            origins: list[tuple[str, str]] | None = None) -> dict[str, Any]:
    data = copy.deepcopy(exp.base)
    var = exp.variants[vi]
    steps: list[tuple[str, Any, str]] = []
    if case is not None:
        steps += [(k, v, f"cases ({case.name}).set.{k}") for k, v in case.set.items()]
    steps += [(a.field, v, f"grid.{a.field} = {v!r}") for a, v in zip(exp.grid, g, strict=True)]
    steps += [(a.field, v, f"zip.{a.field} = {v!r}") for a, v in zip(exp.zip, z, strict=True)]
    # A sweep's law sets a preset, then the axes: the axis wins (as in sweep files so far).
    var_steps = [(k, v, f"variants[{vi}] ({var.name}).set.{k}") for k, v in var.set.items()]
    steps = var_steps + steps if exp.law_major else steps + var_steps
    steps += [(k, v, f"--set {k}") for k, v in exp.cli_sets]
    for k, v, origin in steps:
        set_path(data, k, v)
        if origins is not None:
            origins.append((k, origin))
    return data


def episodes(exp: Experiment) -> Iterator[Episode]:
    """Every episode in grid order, built lazily (configs are plain JSON-able dicts); ids unique."""
    seen: set[str] = set()
    for ep in _episodes(exp):
        while ep.id in seen:  # two values with one slug (0.1 and '0.1'): keep both, apart
            ep.id += "_"
        seen.add(ep.id)
        yield ep


def _episodes(exp: Experiment) -> Iterator[Episode]:
    nv = len(exp.variants)
    if exp.law_major:
        for vi, var in enumerate(exp.variants):
            for r, (case, g, z) in enumerate(_rows(exp)):
                yield _episode(exp, vi * exp.n_rows + r, r, case, g, z, vi, var.id or var.name)
        return
    for r, (case, g, z) in enumerate(_rows(exp)):
        for vi, var in enumerate(exp.variants):
            yield _episode(exp, r * nv + vi, r, case, g, z, vi, var.id or var.name)


def _episode(exp: Experiment, index: int, r: int, case: CaseSpec | None, g: tuple[Any, ...], z: tuple[Any, ...],
             vi: int, law: str) -> Episode:
    var = exp.variants[vi]
    values: dict[str, Any] = {}
    if case is not None:
        values["case"] = case.name
    values.update(zip((a.field for a in exp.grid), g, strict=True))
    values.update(zip((a.field for a in exp.zip), z, strict=True))
    rid = _row_id(case, g, z)
    eid = f"{slug(law)}_{rid}" if len(exp.variants) > 1 else rid
    cfg = _config(exp, case, g, z, vi)
    return Episode(index, eid, var.name, law, r, row_label(exp, case, g, z), values, cfg, config_hash(cfg))


def _locate(loc: tuple[Any, ...], origins: list[tuple[str, str]]) -> str | None:
    """The override (origin label) responsible for a validation error at ``loc``."""
    path = ".".join(str(p) for p in loc if not (isinstance(p, str) and p.startswith("function-")))
    best: tuple[int, str] | None = None
    for key, origin in origins:
        if path == key or path.startswith(key + ".") or (path and key.startswith(path + ".")):
            score = len(key) if path.startswith(key) else len(path)
            if best is None or score > best[0]:
                best = (score, origin)
    return best[1] if best else None


def validate_episode(exp: Experiment, case: CaseSpec | None, g: tuple[Any, ...], z: tuple[Any, ...], vi: int,
                     where: str) -> RunConfig:
    origins: list[tuple[str, str]] = []
    data = _config(exp, case, g, z, vi, origins)
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        origin = _locate(tuple(err["loc"]), origins) or f"{exp.base_src}: episode {where}"
        raise SweepError(f"{exp.source}: {format_validation_error(origin, exc)}") from None


def check(exp: Experiment) -> None:
    """Size, names and values of an experiment, before any episode runs (see module docstring)."""
    src = exp.source
    named = [(a.field, f"grid.{a.field}") for a in exp.grid] + [(a.field, f"zip.{a.field}") for a in exp.zip]
    for i, c in enumerate(exp.cases):
        named += [(k, f"cases[{i}] ({c.name}).set.{k}") for k in c.set]
    for i, v in enumerate(exp.variants):
        named += [(k, f"variants[{i}] ({v.name}).set.{k}") for k in v.set]
    named += [(k, f"--set {k}") for k, _ in exp.cli_sets]
    for key, origin in named:
        why = field_error(key)
        if why:
            raise SweepError(f"{src}: {origin}: {why}")
    for a in exp.grid + exp.zip:
        if not a.values:
            raise SweepError(f"{src}: {'grid' if a in exp.grid else 'zip'}.{a.field}: empty list of values")
    lengths = {len(a.values) for a in exp.zip}
    if len(lengths) > 1:
        detail = ", ".join(f"{a.field}: {len(a.values)}" for a in exp.zip)
        raise SweepError(f"{src}: zip: lists must have the same length ({detail})")
    cap = max_episodes()
    if exp.size > cap:
        raise SweepError(f"{src}: {exp.size} episodes exceed the cap of {cap} (set SPJCTL_MAX_EPISODES to raise it)")
    labels: set[str] = set()  # a set: the check is linear in the number of rows
    for case, g, z in _rows(exp):
        label = row_label(exp, case, g, z)
        if label in labels:
            raise SweepError(f"{src}: two rows share the label {label[:80]!r}; give cases distinct names")
        labels.add(label)
    for var in exp.variants:
        for key in var.paper:
            if key not in labels:
                raise SweepError(f"{src}: variants ({var.name}).paper: no row labelled {key!r}")
    _check_values(exp)


def _check_values(exp: Experiment) -> None:
    from spjctl.driver import available_drivers, describe_driver

    known = available_drivers()
    if exp.size <= VALIDATE_ALL:
        todo = [(c, g, z, vi) for c, g, z in _rows(exp) for vi in range(len(exp.variants))]
    else:  # every axis value, case and variant once (with the other axes at their first value)
        first_g = tuple(a.values[0] for a in exp.grid)
        first_z = tuple(a.values[0] for a in exp.zip)
        cases: list[CaseSpec | None] = list(exp.cases) or [None]
        todo = [(c, first_g, first_z, vi) for c in cases for vi in range(len(exp.variants))]
        for ai, a in enumerate(exp.grid):
            todo += [(cases[0], (*first_g[:ai], v, *first_g[ai + 1:]), first_z, 0) for v in a.values]
        for zi in range(len(exp.zip[0].values) if exp.zip else 0):
            todo.append((cases[0], first_g, tuple(a.values[zi] for a in exp.zip), 0))
    for c, g, z, vi in todo:
        cfg = validate_episode(exp, c, g, z, vi, _row_id(c, g, z))
        if cfg.driver not in known:
            raise SweepError(f"{exp.source}: driver: unknown driver {cfg.driver!r} (known: {sorted(known)})")
        model = describe_driver(cfg)
        if model is not None and not model.simulated:
            # Episodes run in parallel and each starts from its own pose: on one real arm that is
            # two controllers at once and a jump to a start the arm is not at.
            raise SweepError(f"{exp.source}: driver: {cfg.driver!r} is a real arm (or stands in for one); "
                             "experiments run simulator drivers only")
