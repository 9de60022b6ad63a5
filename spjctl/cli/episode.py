"""``spjctl run``: one episode on a driver, recorded; its outcome as a table, JSON or a one-line failure."""

from __future__ import annotations

import math
import os
from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from spjctl.cli.edge import console, err_console, is_input_error, resolve_config
from spjctl.config import ConfigError, RunConfig, clip
from spjctl.console import EXIT_FAIL, EXIT_INTERRUPT, fail_input


def unconfirmed_stop(stop: dict | None, reports: list[dict] | None = None) -> str:
    """What to tell the user when the Stop was not acknowledged (safety_stop: stop_delivered false,
    or a driver's ``stop_failed`` report: a Stop at close that failed, which is then the last one)."""
    why = (stop or {}).get("stop_error")
    for r in reports or ():
        if r.get("level") == "stop_failed":
            why = f"{r.get('source')}: {r.get('detail')}"
    tail = f" (last Stop error: {escape(clip(why, 200))})" if why else ""
    return (f"Stop NOT confirmed: the arm may still be moving, use the emergency stop{tail}")


def say_driver_warnings(driver: str, reports: list[dict] | None) -> None:
    """One line on stderr per ``warning`` the driver reported (spjctl.driver.REPORT_LEVELS); notes
    are in the log only, and a ``stop_failed`` is said by :func:`unconfirmed_stop`."""
    for r in reports or ():
        if r.get("level") == "warning":
            what = escape(f"{r.get('source')}: {clip(r.get('detail'), 300)}")  # a driver's text, not markup
            err_console.print(f"[yellow]warning: driver {driver}: {what}[/]", highlight=False, soft_wrap=True)


def metrics_table(title: str, result_reason: str, detail: str, m: dict, dt: float) -> Table:
    t = Table(title=title, show_header=True, header_style="bold")
    t.add_column("metric")
    t.add_column("value", justify="right")
    ok = result_reason in ("converged", "settled")  # settled: at a noisy camera's floor (spjctl.loop)
    t.add_row("outcome", f"[{'green' if ok else 'red'}]{result_reason}[/] ({escape(detail)})")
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


def log_target(cfg: RunConfig, log: str | None) -> tuple[RunConfig, Path | None]:
    """(the config, the --log file) of ``--log``: a folder (an existing one, or a path ending in a
    slash) is where the run's new log goes, named as in ``record.dir`` (a typer Path would drop
    the slash: ``--log runs/`` wrote a file named ``runs``)."""
    if log is None:
        return cfg, None
    if not log:
        raise fail_input("--log: an empty path")
    path = Path(log).expanduser()
    if not (log.endswith(("/", os.sep)) or path.is_dir()):
        return cfg, path
    from spjctl.config.run import RecordConfig

    if cfg.record.enabled is False:
        return cfg, path  # refused by run_episode (a log asked for with --no-record)
    record = RecordConfig.model_validate({**cfg.record.model_dump(), "dir": str(path), "path": None})
    return cfg.model_copy(update={"record": record}), None


def run_command(config: Path | None, set_: list[str] | None, driver: str | None, log: str | None, no_record: bool,
                dry_run: bool, overwrite: bool, quiet: bool, json_: bool, live: str | None) -> None:
    """The body of ``spjctl run`` (its options and help: :func:`spjctl.cli.run`)."""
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
    cfg, log_path = log_target(cfg, log)
    if address is not None and not cfg.record.enabled:  # said before the address is announced
        raise fail_input("--live streams what is recorded: it cannot go with record.enabled: false")
    if address is not None:
        err_console.print(
            f"live: ws://{address[0]}:{address[1]} (Foxglove: Open connection -> Foxglove WebSocket)", highlight=False
        )
    from spjctl.record.recorder import LiveServerError

    try:
        try:
            with terminate_as_interrupt():
                result, path = run_episode(cfg, log_path, overwrite=overwrite, live=address)
        except BaseException as exc:
            say_driver_warnings(cfg.driver, getattr(exc, "spjctl_reports", None))
            raise
    except LiveServerError as exc:
        raise fail_input(str(exc)) from None
    except (LogExistsError, LogBusyError, LogCreateError) as exc:
        raise fail_input(str(exc)) from None
    except UnknownDriverError as exc:
        raise fail_input(str(exc)) from None
    except ConfigError as exc:
        raise fail_input(str(exc)) from None
    except KeyboardInterrupt as exc:
        stop, reports = getattr(exc, "spjctl_stop", None), getattr(exc, "spjctl_reports", None)
        said = "arm stopped" if stop_confirmed(stop, reports) else unconfirmed_stop(stop, reports)
        log_said = f"log finalized: {exc.spjctl_log}" if getattr(exc, "spjctl_log", None) else "no log written"
        # (said is markup-safe already: unconfirmed_stop escapes the driver's text)
        err_console.print(f"[yellow]interrupted ({escape(str(exc) or 'SIGINT')}); {said}, {escape(log_said)}[/]",
                          highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_INTERRUPT) from None
    except Exception as exc:
        stop, reports = getattr(exc, "spjctl_stop", None), getattr(exc, "spjctl_reports", None)
        if is_input_error(exc) or stop_confirmed(stop, reports):
            raise  # the edge says it in one line
        err_console.print(f"[red]run failed: error[/] ({type(exc).__name__}: {escape(clip(exc, 300))}); "
                          f"{unconfirmed_stop(stop, reports)}", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_FAIL) from None
    if json_:
        import orjson

        doc = {"reason": result.reason, "detail": result.detail, "succeeded": result.succeeded,
               "stop_confirmed": result.stop_confirmed, "driver_reports": result.reports,
               "metrics": result.metrics.to_dict(), "timing": result.timing, "log": str(path) if path else None}
        typer.echo(orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY).decode())
    elif not quiet:
        title = f"{cfg.driver} · {cfg.controller.law} · roll {cfg.scenario.roll_deg:g}°"
        console.print(metrics_table(title, result.reason, result.detail, result.metrics.to_dict(), cfg.loop.dt))
        if result.timing is not None:  # fixed-rate loop (spjctl.rate): period, jitter, overruns
            from spjctl.rate import TimingStats

            console.print(f"loop timing: {TimingStats(**result.timing).summary()}", highlight=False)
        if path:
            console.print(f"log: {escape(str(path))}")
    say_driver_warnings(cfg.driver, result.reports)
    if not result.succeeded:
        said = "" if result.stop_confirmed else f"; {unconfirmed_stop(result.stop, result.reports)}"
        err_console.print(f"[red]run failed: {result.reason}[/] ({escape(result.detail)}){said}",
                          highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_FAIL)
    if not result.stop_confirmed:  # converged, but the final Stop was never acknowledged
        err_console.print(f"[red]{unconfirmed_stop(result.stop, result.reports)}[/]", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_FAIL)
