"""The ``spjctl`` command line (typer): the app, every command's options and help, and its wiring.

Exit codes: 0 success/converged, 1 a run ended with a named failure (or a
replay mismatch), 2 bad input (config, file, driver), 130 interrupted.

A command's body lives with its job: ``cli.episode`` (run), ``cli.logs`` (info, recover,
replay, golden), ``cli.benchmark`` (bench), ``experiments.frontend`` (batch, sweep),
``plot`` and ``diff``; ``cli.edge`` is how every command meets the terminal (consoles, exit
codes, one-line errors). Nothing imports this package but ``spjctl.__main__``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
import yaml
from rich.table import Table

from spjctl.cli.benchmark import bench_command
from spjctl.cli.edge import App, Group, console, guard_commands, live_default_value, resolve_config
from spjctl.cli.episode import run_command
from spjctl.cli.logs import golden_command, info_command, recover_command, replay_command
from spjctl.config import RunConfig, config_to_dict

__all__ = ["app", "live_default_value", "main"]


app = App(
    help=(
        "Switched Part Jacobian adaptive visual servoing (SPJASM): run, record, replay.\n\n"
        "Exit codes: 0 success (a run converged, a replay matched); 1 a run ended with a named failure, "
        "its Stop was not confirmed (the arm may still be moving), a replay mismatch or a partial log; "
        "2 bad input (config, file, field, driver); 130 interrupted. A driver's warning (a session that "
        "would not close) is one line on stderr and changes no exit code."
    ),
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,  # --install-completion / --show-completion (bash, zsh, fish, PowerShell)
    cls=Group,
)
config_app = typer.Typer(help="Inspect configs.", no_args_is_help=True)


def _show_version(value: bool) -> None:
    if value:
        from spjctl import __version__

        typer.echo(f"spjctl {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool, typer.Option("--version", callback=_show_version, is_eager=True, help="Print the version and exit")
    ] = False,
) -> None:
    """Switched Part Jacobian adaptive visual servoing (SPJASM): run, record, replay."""
app.add_typer(config_app, name="config")

ConfigArg = Annotated[
    Path | None, typer.Argument(help="YAML config (default: the paper's 180 deg SPJASM case)")
]
SetOpt = Annotated[
    list[str] | None, typer.Option("--set", "-s", help="Override a field: a.b=value (YAML value)")
]


@app.command()
def run(
    config: ConfigArg = None,
    set_: SetOpt = None,
    driver: Annotated[str | None, typer.Option("--driver", "-d", help="Driver name (see `spjctl drivers`)")] = None,
    log: Annotated[str | None, typer.Option(
        "--log", help="MCAP output path; a folder (an existing one, or a path ending in /): a new log in it"
    )] = None,
    no_record: Annotated[bool, typer.Option("--no-record", help="Do not write an MCAP log")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Compute and log commands, never send them")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace the --log file if it exists")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
    json_: Annotated[bool, typer.Option("--json", help="Print the outcome and metrics as one JSON object")] = False,
    live: Annotated[
        str | None,
        typer.Option(
            "--live",
            metavar="[HOST:PORT]",
            help="also stream the run to Foxglove (WebSocket, foxglove.sdk.v1; default 127.0.0.1:8765); "
            "a simulator then runs in real time (--set loop.realtime=false to not)",
        ),
    ] = None,
) -> None:
    """Run the servo loop on a driver and record it to MCAP."""
    run_command(config, set_, driver, log, no_record, dry_run, overwrite, quiet, json_, live)


@config_app.command("schema")
def config_schema() -> None:
    """Print the JSON schema of a run config (pydantic), every field with its type, default and limits."""
    import json

    typer.echo(json.dumps(RunConfig.model_json_schema(), indent=2))


@config_app.command("show")
def config_show(config: ConfigArg = None, set_: SetOpt = None) -> None:
    """Print the resolved config (defaults + file + --set) as YAML."""
    cfg = resolve_config(config, set_)
    typer.echo(yaml.safe_dump(config_to_dict(cfg), sort_keys=False), nl=False)


@app.command()
def drivers() -> None:
    """List installed drivers (entry-point group ``spjctl.drivers``)."""
    from spjctl.driver import available_drivers

    t = Table(title="drivers")
    t.add_column("name")
    t.add_column("factory")
    for name, target in sorted(available_drivers().items()):
        t.add_row(name, target)
    console.print(t)


LogArg = Annotated[Path, typer.Argument(help="MCAP log")]


@app.command()
def info(
    log: LogArg,
    json_: Annotated[bool, typer.Option("--json", help="Print the summary as one JSON object")] = False,
) -> None:
    """Summarize a log: topics, counts, duration, metrics, config."""
    info_command(log, json_)


@app.command()
def recover(
    src: LogArg,
    dst: Annotated[Path, typer.Argument(help="finalized MCAP to write (refused if it exists, unless --overwrite)")],
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace DST if it exists")] = False,
) -> None:
    """Rewrite every intact record of a damaged or unfinished MCAP file into a finalized one."""
    recover_command(src, dst, overwrite)


@app.command()
def replay(
    log: LogArg,
    tolerance: Annotated[float, typer.Option(help="max |Δq̇| allowed (rad/s); default exact")] = 0.0,
    resim_: Annotated[bool, typer.Option("--resim", help="re-run the closed loop and compare trajectories")] = False,
    allow_partial: Annotated[
        bool, typer.Option("--allow-partial", help="replay what a damaged, truncated or unfinished log holds")
    ] = False,
    live: Annotated[
        str | None,
        typer.Option(
            "--live",
            metavar="[HOST:PORT]",
            help="play the log to Foxglove (WebSocket, default 127.0.0.1:8765) at its recorded rate instead",
        ),
    ] = None,
    speed: Annotated[float, typer.Option("--speed", help="with --live: playback rate (2 = twice as fast)")] = 1.0,
) -> None:
    """Recompute every recorded command from the log's own config and compare (or, with
    --live, play it to Foxglove)."""
    replay_command(log, tolerance, resim_, allow_partial, live, speed)


@app.command()
def golden(
    logs: Annotated[
        list[Path] | None, typer.Argument(help="logs or folders of logs to replay (default: logs/golden/)")
    ] = None,
    rerecord: Annotated[bool, typer.Option("--rerecord", help="re-record every golden log (intended change)")] = False,
    tolerance: Annotated[float | None, typer.Option(help="max |Δq̇| (rad/s); default 1e-9")] = None,
    allow_partial: Annotated[bool, typer.Option("--allow-partial", help="replay what damaged logs hold")] = False,
) -> None:
    """Replay the golden logs in logs/golden/, or your own logs and folders (any driver, sim or real:
    open loop from the recorded observations); or re-record logs/golden/ deliberately."""
    golden_command(logs, rerecord, tolerance, allow_partial)


ExecutorOpt = Annotated[
    str, typer.Option("--executor", help="auto (vectorized where it applies) | vectorized | process | dask")
]
ChunkOpt = Annotated[
    int | None, typer.Option("--chunk", help="episodes per task (vectorized / Dask); default from the size")
]
SchedulerOpt = Annotated[
    str | None, typer.Option("--scheduler", help="Dask scheduler ADDRESS, or 'local' for a LocalCluster")
]


@app.command()
def batch(
    experiment: Annotated[Path, typer.Argument(help="experiment YAML (configs/experiments/table*.yaml)")],
    workers: Annotated[int | None, typer.Option("--workers", "-j", help="processes (default: all cores)")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="skip episodes already in results.csv")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="list the episodes and exit")] = False,
    plots: Annotated[str | None, typer.Option("--plots", help="all | none | ID,ID (default: the file's)")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="results folder (default out/<name>/)")] = None,
    set_: SetOpt = None,
    scheduler: SchedulerOpt = None,
    executor: ExecutorOpt = "auto",
    record: Annotated[
        bool | None, typer.Option("--record/--no-record", help="one MCAP per episode (default: the configs')")
    ] = None,
    chunk: ChunkOpt = None,
) -> None:
    """Run an experiment (base config x grid x variants) in parallel; write results.csv/.md, logs, plots."""
    from spjctl.experiments.frontend import batch_command

    batch_command(experiment, workers, resume, dry_run, plots, out, set_ or [], scheduler, executor, record, chunk)


@app.command()
def plot(
    logs: Annotated[list[Path], typer.Argument(help="one log: Fig. 5-like panel; several: overlay")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="PNG path (default: beside the first log)")] = None,
    label: Annotated[list[str] | None, typer.Option("--label", "-l", help="legend label per log")] = None,
) -> None:
    """Plot recorded runs to PNG (matplotlib, Agg)."""
    from spjctl.plot import plot_command

    plot_command(logs, out, label)


@app.command()
def diff(
    a: Annotated[Path, typer.Argument(help="first log (A)")],
    b: Annotated[Path, typer.Argument(help="second log (B)")],
    tolerance: Annotated[float, typer.Option(help="max |Δq̇| (rad/s) still counted as the same command")] = 0.0,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="also write an overlay plot PNG here")] = None,
) -> None:
    """Compare two logs: recorded metrics (B - A), the first step k whose commanded q̇
    (/spjctl/command) differs by more than --tolerance, and an optional overlay plot.

    Exit 0: same commands within the tolerance at every step and the same outcome; 1: they
    differ; 2: bad input (missing, damaged or unfinished log, bad tolerance)."""
    from spjctl.diff import diff_command

    diff_command(a, b, tolerance, out)


@app.command()
def bench(
    json_path: Annotated[Path | None, typer.Option("--json", help="write the results (with machine info) here")] = None,
    repeat: Annotated[int, typer.Option("--repeat", "-r", min=3, max=1000, help="repeats per measure (median)")] = 7,
    only: Annotated[
        str | None,
        typer.Option("--only", help="sections: steps,pinv,loop,rendered,episode,recording,live,replay,batch,engine"),
    ] = None,
    batch_episodes: Annotated[int, typer.Option("--batch-episodes", min=1, max=10_000)] = 16,
    workers: Annotated[
        int | None, typer.Option("--workers", "-j", min=1, max=1024, help="batch processes (default: all cores)")
    ] = None,
    against: Annotated[
        str | None,
        typer.Option("--against", help="git revision: the loop section measured on it too, paired (before/after)"),
    ] = None,
) -> None:
    """Benchmark the control step (reference vs fast path), the loop, recording, replay and batches."""
    bench_command(json_path, repeat, only, batch_episodes, workers, against)


@app.command()
def sweep(
    spec: Annotated[Path | None, typer.Argument(help="sweep YAML (base, x, y, laws); options override it")] = None,
    x: Annotated[str | None, typer.Option("--x", help="FIELD=start:stop:count or FIELD=a,b,c")] = None,
    y: Annotated[str | None, typer.Option("--y", help="FIELD=start:stop:count or FIELD=a,b,c")] = None,
    laws: Annotated[str | None, typer.Option("--laws", help="comma-separated presets (esm,spjesm,spjasm,…)")] = None,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="base run config YAML")] = None,
    set_: SetOpt = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="results folder")] = Path("out/sweep"),
    workers: Annotated[int | None, typer.Option("--workers", "-j", help="processes (default: all cores)")] = None,
    scheduler: SchedulerOpt = None,
    record: Annotated[bool, typer.Option("--record", help="write one MCAP per episode (off by default)")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="describe the sweep and exit")] = False,
    replot_: Annotated[bool, typer.Option("--replot", help="only redraw the PNGs of the sweep in --out")] = False,
    plots: Annotated[str, typer.Option("--plots", help="all | none (heat maps)")] = "all",
    executor: ExecutorOpt = "auto",
    resume: Annotated[bool, typer.Option("--resume", help="keep finished rows of --out, run the rest")] = False,
    chunk: ChunkOpt = None,
) -> None:
    """Convergence-basin map: one episode per (law, x, y); CSV + heat-map PNGs."""
    from spjctl.experiments.frontend import sweep_command

    sweep_command(spec, x, y, laws, config, set_ or [], out, workers, scheduler, record, dry_run, replot_, plots,
                  executor, resume, chunk)


guard_commands(app)


def main() -> None:  # pragma: no cover
    sys.exit(app())

