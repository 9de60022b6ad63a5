"""The ``spjctl`` command line (typer).

Exit codes: 0 success/converged, 1 a run ended with a named failure (or a
replay mismatch), 2 bad input (config, file, driver), 130 interrupted.
"""

from __future__ import annotations

import functools
import math
import os
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import click
import typer
import yaml
from rich.markup import escape
from rich.table import Table
from typer.core import TyperGroup

from spjctl.config import ConfigError, RunConfig, clip, config_to_dict, load_config
from spjctl.console import UNWRAPPED_WIDTH, output_console, stdout_is_terminal


def live_default_value(argv: list[str]) -> list[str]:
    """``--live`` takes an optional HOST:PORT (typer has no optional option values): a
    ``--live`` not followed by a value with a ``:`` gets the default address inserted."""
    from spjctl.record.live import DEFAULT_HOST, DEFAULT_PORT

    out: list[str] = []
    for i, tok in enumerate(argv):
        out.append(tok)
        if tok == "--live":
            nxt = argv[i + 1] if i + 1 < len(argv) else None
            if nxt is None or nxt.startswith("-") or ":" not in nxt:
                out.append(f"{DEFAULT_HOST}:{DEFAULT_PORT}")
        if tok == "--":
            out.extend(argv[i + 1 :])
            break
    return out


#: click's ClickException as typer raises it (typer 0.2x vendors click as ``typer._click``; older
#: typer raises click's own): the base of every usage error.
ClickException: type[Exception] = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


def _plain_help(cmd: click.Command) -> None:
    """Plain (click) help for a command and its subcommands: typer's rich help draws panels
    as wide as the console, which an unwrapped console would make 100,000 columns wide."""
    if hasattr(cmd, "rich_markup_mode"):
        cmd.rich_markup_mode = None  # type: ignore[attr-defined]
    for sub in getattr(cmd, "commands", {}).values():
        _plain_help(sub)


class _Group(TyperGroup):
    """The top-level group: bad usage (an unknown option, a value out of range, a missing
    argument) is one line and exit 2, as every other bad input; help and output into a pipe
    or a file are not wrapped (``spjctl --help | grep``, ``spjctl run > out.txt``)."""

    def main(self, args: Any = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        if not stdout_is_terminal():
            _plain_help(self)
            if "COLUMNS" not in os.environ:  # click wraps help at min(COLUMNS or 80, 80) otherwise
                extra.setdefault("terminal_width", UNWRAPPED_WIDTH)
                extra.setdefault("max_content_width", UNWRAPPED_WIDTH)
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, False, **extra)
        except ClickException as exc:
            if type(exc).__name__ == "NoArgsIsHelpError":  # `spjctl` alone: the help, exit 2 (click's)
                text = exc.format_message()  # type: ignore[attr-defined]
                if text.strip():  # plain help, to stdout as rich help is (typer's rich help is printed already)
                    typer.echo(text)
                sys.exit(exc.exit_code)  # type: ignore[attr-defined]
            ctx = getattr(exc, "ctx", None)
            where = f"{ctx.command_path}: " if ctx is not None else ""
            see = f" (see {ctx.command_path} --help)" if ctx is not None else ""
            msg = clip(exc.format_message(), 400)  # type: ignore[attr-defined]
            err_console.print(f"[bold red]error:[/] {escape(where + msg + see)}",
                              highlight=False, soft_wrap=True)
            sys.exit(EXIT_INPUT)
        except (typer.Abort, click.exceptions.Abort):
            err_console.print("[red]aborted[/]", highlight=False)
            sys.exit(EXIT_FAIL)
        sys.exit(rv if isinstance(rv, int) and not isinstance(rv, bool) else 0)


class _App(typer.Typer):
    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if not args and "args" not in kwargs:  # the command line (entry point, python -m spjctl)
            kwargs["args"] = live_default_value(sys.argv[1:])
        return super().__call__(*args, **kwargs)


app = _App(
    help=(
        "Switched Part Jacobian adaptive visual servoing (SPJASM): run, record, replay.\n\n"
        "Exit codes: 0 success (a run converged, a replay matched); 1 a run ended with a named failure, "
        "a replay mismatch or a partial log; 2 bad input (config, file, field, driver); 130 interrupted."
    ),
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,  # --install-completion / --show-completion (bash, zsh, fish, PowerShell)
    cls=_Group,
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

console = output_console()  # unwrapped into a pipe or a file (spjctl.console)
err_console = output_console(stderr=True, soft_wrap=True)  # an error is one line, however narrow the terminal

EXIT_FAIL, EXIT_INPUT, EXIT_INTERRUPT = 1, 2, 130

ConfigArg = Annotated[
    Path | None, typer.Argument(help="YAML config (default: the paper's 180 deg SPJASM case)")
]
SetOpt = Annotated[
    list[str] | None, typer.Option("--set", "-s", help="Override a field: a.b=value (YAML value)")
]


def fail_input(msg: str) -> typer.Exit:
    err_console.print(f"[bold red]error:[/] {msg}", highlight=False, soft_wrap=True)
    return typer.Exit(EXIT_INPUT)


def unconfirmed_stop(stop: dict | None) -> str:
    """What to tell the user when the Stop was not acknowledged (safety_stop: stop_delivered false)."""
    why = (stop or {}).get("stop_error")
    tail = f" (last Stop error: {clip(why, 200)})" if why else ""
    return (f"Stop NOT confirmed: the arm may still be moving, use the emergency stop{tail}")


def resolve_config(config: Path | None, overrides: list[str] | None, extra: list[str] | None = None) -> RunConfig:
    try:
        return load_config(config, (overrides or []) + (extra or []))
    except ConfigError as exc:
        raise fail_input(str(exc)) from None


def metrics_table(title: str, result_reason: str, detail: str, m: dict, dt: float) -> Table:
    t = Table(title=title, show_header=True, header_style="bold")
    t.add_column("metric")
    t.add_column("value", justify="right")
    ok = result_reason in ("converged", "settled")  # settled: at a noisy camera's floor (spjctl.loop)
    t.add_row("outcome", f"[{'green' if ok else 'red'}]{result_reason}[/] ({detail})")
    t.add_row("iterations (RFM)", f"{m['iterations']} ({m['rfm_iterations']})")
    coarse = m.get("coarse_iterations")
    t.add_row("iterations to |e|₂ < 1e-2", "-" if coarse is None else str(coarse))
    t.add_row("time simulated", f"{m['iterations'] * dt:.2f} s")
    t.add_row("max |q̇| commanded", f"{m['max_qdot_cmd']:.4g} rad/s (joint {m['max_qdot_cmd_joint']})")
    t.add_row("max |q̇| applied", f"{m['max_qdot_applied']:.4g} rad/s (joint {m['max_qdot_applied_joint']})")
    t.add_row("peak joint energy Σq̇²", f"{m['peak_energy']:.4g}")
    t.add_row("max condition number", f"{m['max_cond']:.4g}")
    t.add_row("camera retreat / advance", f"{m['retreat_m'] * 1e3:.3f} / {m['advance_m'] * 1e3:.3f} mm")
    t.add_row("final |e|₂", f"{m['final_error_norm']:.3g}")
    fe_t, fe_r = m["final_translation_mm"], m["final_rotation_deg"]
    if fe_t is not None and not (isinstance(fe_t, float) and math.isnan(fe_t)):
        t.add_row("final pose error", f"{fe_t:.4f} mm, {fe_r:.4f}°")
    if m.get("tie_break_iterations"):
        t.add_row("tie-break steps (180° equilibrium)", str(m["tie_break_iterations"]))
    return t


@app.command()
def run(
    config: ConfigArg = None,
    set_: SetOpt = None,
    driver: Annotated[str | None, typer.Option("--driver", "-d", help="Driver name (see `spjctl drivers`)")] = None,
    log: Annotated[Path | None, typer.Option("--log", help="MCAP output path")] = None,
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
    from spjctl.driver import UnknownDriverError
    from spjctl.episode import run_episode, terminate_as_interrupt
    from spjctl.loop import stop_confirmed
    from spjctl.record.recorder import LogBusyError, LogCreateError, LogExistsError

    extra = []
    if driver:
        extra.append(f"driver={driver}")
    if no_record:
        extra.append("record.enabled=false")
    if dry_run:
        extra.append("dry_run=true")
    address = None
    if live is not None:
        from spjctl.record.live import LiveAddressError, check_address, parse_address

        if no_record:
            raise fail_input("--live streams what is recorded: it cannot go with --no-record")
        try:
            address = parse_address(live)
            check_address(*address, "--live")
        except LiveAddressError as exc:
            raise fail_input(str(exc)) from None
        set_ = ["loop.realtime=true", *(set_ or [])]  # watchable; a --set of the user's wins
    cfg = resolve_config(config, set_, extra)
    if address is not None:
        err_console.print(
            f"live: ws://{address[0]}:{address[1]} (Foxglove: Open connection -> Foxglove WebSocket)", highlight=False
        )
    from spjctl.record.recorder import LiveServerError

    try:
        with terminate_as_interrupt():
            result, path = run_episode(cfg, log, overwrite=overwrite, live=address)
    except LiveServerError as exc:
        raise fail_input(str(exc)) from None
    except (LogExistsError, LogBusyError, LogCreateError) as exc:
        raise fail_input(str(exc)) from None
    except UnknownDriverError as exc:
        raise fail_input(str(exc)) from None
    except ConfigError as exc:
        raise fail_input(str(exc)) from None
    except KeyboardInterrupt as exc:
        stop = getattr(exc, "spjctl_stop", None)
        said = "arm stopped" if stop_confirmed(stop) else unconfirmed_stop(stop)
        err_console.print(f"[yellow]interrupted ({str(exc) or 'SIGINT'}); {said}, log finalized[/]",
                          highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_INTERRUPT) from None
    except Exception as exc:
        stop = getattr(exc, "spjctl_stop", None)
        if _is_input_error(exc) or stop_confirmed(stop):
            raise  # the edge says it in one line
        err_console.print(f"[red]run failed: error[/] ({type(exc).__name__}: {clip(exc, 300)}); "
                          f"{unconfirmed_stop(stop)}", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_FAIL) from None
    if json_:
        import orjson

        doc = {"reason": result.reason, "detail": result.detail, "succeeded": result.succeeded,
               "stop_confirmed": result.stop_confirmed,
               "metrics": result.metrics.to_dict(), "timing": result.timing, "log": str(path) if path else None}
        typer.echo(orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY).decode())
    elif not quiet:
        title = f"{cfg.driver} · {cfg.controller.law} · roll {cfg.scenario.roll_deg:g}°"
        console.print(metrics_table(title, result.reason, result.detail, result.metrics.to_dict(), cfg.loop.dt))
        if result.timing is not None:  # fixed-rate loop (spjctl.rate): period, jitter, overruns
            from spjctl.rate import TimingStats

            console.print(f"loop timing: {TimingStats(**result.timing).summary()}", highlight=False)
        if path:
            console.print(f"log: {path}")
    if not result.succeeded:
        said = "" if result.stop_confirmed else f"; {unconfirmed_stop(result.stop)}"
        err_console.print(f"[red]run failed: {result.reason}[/] ({result.detail}){said}",
                          highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_FAIL)
    if not result.stop_confirmed:  # converged, but the final Stop was never acknowledged
        err_console.print(f"[red]{unconfirmed_stop(result.stop)}[/]", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_FAIL)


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


def _read(path: Path, topics: set[str] | None = None):  # -> LogData
    from spjctl.record import LogError, read_log

    try:
        return read_log(path, topics)
    except LogError as exc:
        raise fail_input(str(exc)) from None


@app.command()
def info(
    log: LogArg,
    json_: Annotated[bool, typer.Option("--json", help="Print the summary as one JSON object")] = False,
) -> None:
    """Summarize a log: topics, counts, duration, metrics, config."""
    data = _read(log)
    if json_:
        _info_json(log, data)
        return
    t = Table(title=str(log))
    t.add_column("topic")
    t.add_column("messages", justify="right")
    for topic, msgs in sorted(data.messages.items()):
        t.add_row(topic, str(len(msgs)))
    console.print(t)
    times = [x for ts in data.log_times.values() for x in ts]
    if times:
        console.print(f"duration: {(max(times) - min(times)) / 1e9:.3f} s")
    meta = data.metadata.get("spjctl", {})
    console.print(f"schema version: {meta.get('schema_version', '?')}  driver: {meta.get('driver', '?')}  "
                  f"seed: {meta.get('seed', '?')}")
    if "versions" in meta:
        console.print(f"versions: {meta['versions']}")
    problems = list(data.problems)
    try:
        end = data.end_event()
        if end:
            d = end["data"]
            cfg_dt = 0.04
            try:
                cfg_dt = float(data.config["loop"]["dt"])
            except Exception:
                pass
            console.print(metrics_table("recorded outcome", d["reason"], d["detail"], d["metrics"], cfg_dt))
    except (KeyError, TypeError, ValueError, AttributeError) as exc:  # a damaged or hand-edited end event
        what = f"missing field {exc}" if isinstance(exc, KeyError) else f"{type(exc).__name__}: {clip(exc)}"
        problems.append(f"{log}: the end event (/spjctl/events): malformed ({what})")
    try:
        console.print(yaml.safe_dump(data.config, sort_keys=False))
    except Exception:
        pass
    v = data.check_version()
    if v:
        problems.append(v)
    for p in problems:
        err_console.print(f"[red]{p}[/]", highlight=False, soft_wrap=True)
    if problems:
        raise typer.Exit(EXIT_INPUT)


def _info_json(log: Path, data: Any) -> None:
    import orjson

    times = [x for ts in data.log_times.values() for x in ts]
    meta = data.metadata.get("spjctl", {})
    end = data.end_event()
    problems = list(data.problems)
    v = data.check_version()
    if v:
        problems.append(v)
    doc = {
        "log": str(log),
        "complete": data.complete,
        "topics": {t: len(m) for t, m in sorted(data.messages.items())},
        "duration_s": (max(times) - min(times)) / 1e9 if times else None,
        "schema_version": data.schema_version,
        "driver": meta.get("driver"),
        "seed": meta.get("seed"),
        "outcome": end.get("data") if isinstance(end, dict) else None,
        "problems": problems,
    }
    typer.echo(orjson.dumps(doc, option=orjson.OPT_NON_STR_KEYS).decode())
    if problems:
        raise typer.Exit(EXIT_INPUT)


@app.command()
def recover(src: LogArg, dst: Annotated[Path, typer.Argument(help="finalized MCAP to write")]) -> None:
    """Rewrite every intact record of a damaged or unfinished MCAP file into a finalized one."""
    from spjctl.record import LogError
    from spjctl.record import recover as do_recover

    try:
        rep = do_recover(src, dst)
    except LogError as exc:
        raise fail_input(str(exc)) from None
    data = rep.data
    for p in data.problems + data.notes:
        err_console.print(f"[yellow]{p}[/]", highlight=False, soft_wrap=True)
    if rep.dropped_orphans:
        err_console.print(f"[yellow]{src}: {rep.dropped_orphans} message(s) dropped: their channel's "
                          "definition was lost[/]", highlight=False, soft_wrap=True)
    of = f" of the {data.expected_messages} the source's summary counts" if data.expected_messages is not None else ""
    console.print(f"recovered {rep.written} messages{of} ({data.chunks_ok} chunks read, {data.chunks_bad} damaged, "
                  f"{rep.attachments} attachments) -> {dst}", highlight=False, soft_wrap=True)
    if rep.unverified:
        err_console.print(f"[yellow]{dst}: {rep.unverified} of these messages come from chunks that failed their CRC "
                          "(kept unverified: one of them holds the damaged byte)[/]", highlight=False, soft_wrap=True)
    if "spjctl" not in data.metadata:
        err_console.print(f"[yellow]{src}: no spjctl metadata: not a spjctl log (copied as it is)[/]",
                          highlight=False, soft_wrap=True)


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
    if live is not None:
        _replay_live(log, live, speed)
        return
    from spjctl.config import ConfigError as CfgErr
    from spjctl.record import LogError, PartialLogError
    from spjctl.replay import check_tolerance, resim
    from spjctl.replay import replay as do_replay

    try:
        check_tolerance(tolerance)
    except ValueError as exc:
        raise fail_input(str(exc)) from None

    try:
        if resim_:
            r = resim(log, tolerance)
            console.print(
                f"resim: {r.steps_resim} steps (recorded {r.steps_recorded}); outcome {r.reason_resim} "
                f"(recorded {r.reason_recorded}); max |Δq| {r.max_q_diff:.3g} rad, "
                f"max |Δq̇| {r.max_cmd_diff:.3g} rad/s"
            )
            if not r.ok:
                where = f"first mismatch at step {r.first_mismatch}" if r.first_mismatch is not None else ""
                err_console.print(f"[red]resim differs from the log[/] {where}")
                raise typer.Exit(EXIT_FAIL)
            return
        r = do_replay(log, tolerance, allow_partial)
    except PartialLogError as exc:
        err_console.print(f"[red]error:[/] {exc} (--allow-partial replays what it holds)", highlight=False,
                          soft_wrap=True)
        raise typer.Exit(EXIT_FAIL) from None
    except (LogError, CfgErr) as exc:
        raise fail_input(str(exc)) from None
    console.print(f"replayed {r.steps} steps; max |Δq̇| = {r.max_diff:.3g} rad/s (tolerance {r.tolerance:g})")
    if not r.ok:
        err_console.print(f"[red]mismatch: first at step {r.first_mismatch}[/]")
        raise typer.Exit(EXIT_FAIL)


def _replay_live(log: Path, live: str, speed: float) -> None:
    from spjctl.record import LogError, read_log
    from spjctl.record.live import LiveAddressError, check_address, parse_address, play

    try:
        if not (math.isfinite(speed) and speed > 0):
            raise LiveAddressError(f"--speed {speed:g}: must be a finite number > 0")
        address = parse_address(live)
        data = read_log(log)
        if data.problems:  # play only what is intact: a damaged log is recovered first
            raise LogError(f"{data.problems[0]} (spjctl recover {log} FIXED.mcap, then play FIXED.mcap)")
        check_address(*address, "--live")
    except (LiveAddressError, LogError) as exc:
        raise fail_input(str(exc)) from None
    err_console.print(f"live: ws://{address[0]}:{address[1]} playing {log} at {speed:g}x", highlight=False)
    try:
        n = play(log, *address, speed)
    except OSError as exc:
        raise fail_input(str(exc)) from None
    except KeyboardInterrupt:
        err_console.print("[yellow]interrupted[/]")
        raise typer.Exit(EXIT_INTERRUPT) from None
    console.print(f"played {n} messages of {log}")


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
    from spjctl import golden as g
    from spjctl.record import LogError
    from spjctl.replay import check_tolerance

    tol = g.GOLDEN_TOLERANCE if tolerance is None else tolerance
    try:
        check_tolerance(tol)
    except ValueError as exc:
        raise fail_input(str(exc)) from None
    if logs and rerecord:
        raise fail_input("--rerecord re-records logs/golden/ from configs/golden/; it takes no LOG arguments")
    if logs:
        items = []
        for p in logs:
            if p.is_dir():
                found = sorted(p.rglob("*.mcap"))
                if not found:
                    raise fail_input(f"{p}: no .mcap logs in this folder")
                items += [g.Golden(str(f.relative_to(p)), Path(), f) for f in found]
            elif p.exists():
                items.append(g.Golden(p.name, Path(), p))
            else:
                raise fail_input(f"{p}: no such log or folder")
    else:
        items = g.goldens()
    t = Table(title="golden logs")
    for col in ("name", "steps" if not rerecord else "outcome", "max |Δq̇|", "status"):
        t.add_column(col)
    failed = False
    for item in items:
        if rerecord:
            t.add_row(item.name, g.rerecord(item), "", f"wrote {item.log.name}")
            continue
        try:
            r = g.check(item, tol, allow_partial)
        except LogError as exc:  # missing, damaged, truncated, unfinished or short
            failed = True
            t.add_row(item.name, "-", "-", f"[red]{exc}[/]")
            continue
        failed |= not r.ok
        status = "[green]ok[/]" if r.ok else f"[red]mismatch at step {r.first_mismatch}[/]"
        t.add_row(item.name, str(r.steps), f"{r.max_diff:.3g}", status)
    console.print(t)
    if failed:
        raise typer.Exit(EXIT_FAIL)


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
    from spjctl.bench import SECTIONS, BenchInputError, render, run_bench

    sections = [s.strip() for s in only.split(",") if s.strip()] if only else list(SECTIONS)
    bad = [s for s in sections if s not in SECTIONS]
    if bad:
        raise fail_input(f"--only: unknown section {', '.join(bad)} (known: {', '.join(SECTIONS)})")
    if json_path is not None:  # before minutes of benchmarking, not after
        check_writable(json_path, "--json")
    try:
        with console.status("benchmarking…") as status:
            result = run_bench(sections, repeat, batch_episodes, workers,
                               lambda s: status.update(f"benchmarking {s}…"), against)
    except BenchInputError as exc:
        raise fail_input(str(exc)) from None
    for r in render(result):
        console.print(r)
    if json_path is not None:
        import orjson

        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_bytes(orjson.dumps(result, option=orjson.OPT_INDENT_2 | orjson.OPT_SERIALIZE_NUMPY))
        console.print(f"results: {json_path}")


def check_writable(path: Path, what: str) -> None:
    """Fail (one line, exit 2) unless ``path`` can be written as a file: not a directory, its
    folder creatable, the file openable for writing. Probed by opening it (permission bits
    say nothing to root or on a read-only mount); a file the probe created is removed."""
    if path.is_dir():
        raise fail_input(f"{what} {path}: is a directory (give a file name)")
    for up in path.parents:  # mkdir would say "File exists" of a file in the way
        if up.exists():
            if not up.is_dir():
                raise fail_input(f"{what} {path}: cannot write: {up} is not a directory")
            break
    existed = path.exists() or path.is_symlink()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise fail_input(f"{what} {path}: cannot write: {exc.strerror or clip(exc)}") from None
    if not existed:
        path.unlink(missing_ok=True)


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


# -- the edge: no traceback for any input ------------------------------------------------------
#: Exceptions that mean "bad input" wherever they are raised (matched by class name along the
#: MRO so the CLI need not import every module that defines one).
INPUT_ERRORS = {"ConfigError", "LogError", "SweepError", "ExperimentError", "UnknownDriverError", "BatchError"}


def _is_input_error(exc: BaseException) -> bool:
    return any(c.__name__ in INPUT_ERRORS for c in type(exc).__mro__)


def _edge(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a command: bad input -> one line, exit 2; anything else -> one line, exit 1."""

    @functools.wraps(fn)
    def command(*args: Any, **kwargs: Any) -> Any:
        try:
            with warnings.catch_warnings():
                # NumPy's "invalid value" warnings are noise here: the loop checks every value
                # and names the stop; they would only make the one-line error several lines.
                warnings.simplefilter("ignore", RuntimeWarning)
                return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort, ClickException, click.exceptions.ClickException, KeyboardInterrupt,
                SystemExit):
            raise
        except Exception as exc:
            if _is_input_error(exc):
                raise fail_input(clip(exc, 500)) from None
            if isinstance(exc, OSError):  # a path the user gave: missing, a directory, read-only, full
                where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
                raise fail_input(f"{where}{exc.strerror or clip(exc)}") from None
            if isinstance(exc, RecursionError | MemoryError | OverflowError):
                raise fail_input(f"{name}: input too large or too deep ({type(exc).__name__})") from None
            err_console.print(
                f"[red]{name} failed: error[/] ({type(exc).__name__}: {clip(exc, 300)})", highlight=False,
                soft_wrap=True,
            )
            raise typer.Exit(EXIT_FAIL) from None

    return command


def _guard_commands(t: typer.Typer, prefix: str = "") -> None:
    for info in t.registered_commands:
        if info.callback is not None and not getattr(info.callback, "__wrapped__", None):
            name = info.name or info.callback.__name__.rstrip("_").replace("_", " ")
            info.callback = _edge(f"{prefix}{name}", info.callback)
    for group in t.registered_groups:
        if group.typer_instance is not None:
            _guard_commands(group.typer_instance, f"{prefix}{group.name} ")


_guard_commands(app)


def main() -> None:  # pragma: no cover
    sys.exit(app())
