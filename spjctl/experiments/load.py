"""Loading experiments: an experiment file (``spjctl batch``) or a sweep (file and/or options).

Both give one :class:`~spjctl.experiments.spec.Experiment`, checked by
:func:`spjctl.experiments.expand.check` before any episode runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import ValidationError

from spjctl.config import RunConfig, apply_overrides, config_to_dict, format_validation_error, read_yaml, validate
from spjctl.experiments.expand import check
from spjctl.experiments.spec import (
    Axis,
    Experiment,
    ExperimentSpec,
    SweepError,
    VariantSpec,
    _cli_sets,
    _resolve_base,
    parse_axis,
    parse_laws,
    parse_values,
)


def load_experiment(path: str | Path, overrides: list[str] | None = None) -> Experiment:
    """An experiment file (``spjctl batch``); validated by :func:`spjctl.experiments.expand.check`.

    ``overrides`` (``FIELD=VALUE``, the CLI's ``--set``) apply to every episode, after the
    grid and the variants, so ``--set robot.saturate=false`` reruns a whole table unsaturated.
    """
    source = Path(path)
    raw = read_yaml(source)
    try:
        spec = ExperimentSpec.model_validate(raw)
    except ValidationError as exc:
        raise SweepError(format_validation_error(str(source), exc)) from None
    base, base_src = _resolve_base(spec.base, source)
    try:  # every episode then carries the full config (defaults included), as the results record it
        base = config_to_dict(RunConfig.model_validate(base))
    except ValidationError:
        pass  # valid only with the overrides: each episode is validated as a whole (expand.check)
    variants = spec.variants or [VariantSpec(name="run")]
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        raise SweepError(f"{source}: variants: names must be unique ({names})")
    exp = Experiment(
        name=spec.name or source.stem,
        title=spec.title or (spec.name or source.stem),
        kind="batch",
        source=str(source),
        base=base,
        grid=[Axis(k, tuple(v)) for k, v in spec.grid.items()],
        zip=[Axis(k, tuple(v)) for k, v in spec.zip.items()],
        cases=list(spec.cases),
        variants=variants,
        cli_sets=_cli_sets(overrides),
        thresholds=list(spec.thresholds),
        plots=spec.plots,
        description=spec.description.strip(),
        base_src=base_src,
    )
    check(exp)
    return exp


def load_sweep(
    path: Path | None,
    x: str | None,
    y: str | None,
    laws: str | None,
    base_config: Path | None,
    overrides: list[str],
) -> Experiment:
    """A sweep from a YAML file and/or the command line (the command line wins)."""
    spec: dict[str, Any] = {}
    source = "<command line>"
    if path is not None:
        spec = read_yaml(path)
        source = str(path)
        unknown = set(spec) - {"base", "x", "y", "laws"}
        if unknown:
            raise SweepError(f"{source}: unknown field(s) {', '.join(sorted(unknown))} (known: base, x, y, laws)")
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
    # Resolved once, so every episode carries the full config (as a batch does); no MCAP by default.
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
    exp = Experiment(
        name="sweep", title="sweep", kind="sweep", source=source, base=base, grid=[ay, ax], variants=law_list,
        law_major=True, base_src=f"{source}: base",
    )
    check(exp)
    return exp


