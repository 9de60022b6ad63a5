"""The rich tables of a ``spjctl bench`` result."""

from __future__ import annotations

import math
from typing import Any

from spjctl.bench.common import ROBOTS, TARGETS, VISP_STEP_US


def _fmt(v: float | None, spec: str = ".3g") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def _mark(ok: bool) -> str:
    return "[green]✓[/]" if ok else "[red]✗[/]"


def render(result: dict[str, Any]) -> list[Any]:
    """Rich renderables of a bench result."""
    from rich.markup import escape
    from rich.table import Table

    out: list[Any] = []
    m = result["machine"]
    out.append(
        f"[bold]spjctl bench[/] · {m['cpu']} · {m['cores']} cores · Python {m['python']} · "
        f"numpy {m['versions'].get('numpy')} · load {', '.join(f'{x:.2f}' for x in m.get('load_average_start', []))}"
        f" · median of {result['settings']['repeat']} repeats"
        + (f" · sim truth: {escape(m['sim_truth'])}" if "sim_truth" in m else "")
    )
    if "steps" in result:
        for robot, _ in ROBOTS:
            rows = [r for r in result["steps"] if r["robot"] == robot]
            skipped = [r for r in rows if "skipped" in r]
            if skipped:
                out.append(f"[yellow]{robot}: skipped ({skipped[0]['skipped']})[/]")
                continue
            if not rows:
                continue
            t = Table(title=f"{robot} ({rows[0]['n_joints']} joints): one control step, 4 points "
                      f"(µs, median; ViSP C++ {VISP_STEP_US} µs)")
            for c in ("law", "mode", "reference", "fast", "speed-up", "× ViSP", "max |Δq̇|", "target"):
                t.add_column(c, justify="left" if c in ("law", "mode") else "right")
            for r in rows:
                tgt = ""
                if robot == "viper850" and r["law"] == "spj (RFM)":
                    tgt = f"≤ {TARGETS['spj_rfm_step_us']:g} {_mark(r['fast_us'] <= TARGETS['spj_rfm_step_us'])}"
                elif robot == "viper850" and r["law"] in ("esm", "spjasm (full)"):
                    tgt = f"≤ {TARGETS['full_step_us']:g} {_mark(r['fast_us'] <= TARGETS['full_step_us'])}"
                t.add_row(
                    r["law"],
                    r["mode"],
                    f"{r['reference_us']:.1f}",
                    f"{r['fast_us']:.1f}",
                    f"{r['speedup']:.1f}×",
                    f"{r['ratio_to_visp']:.2f}",
                    f"{r['max_abs_diff']:.0e}",
                    tgt,
                )
            out.append(t)
    if "pinv" in result:
        head, *rows = result["pinv"]
        conds = ", ".join(f"{r:g}°: {c:.2g}" for r, c in zip(head["states"], head["cond"], strict=True))
        pt = Table(title=f"pseudo-inverse of J_sm (8×6), u = J⁺e; cond {conds}")
        for c in ("method", "rel. error vs exact", "rel. diff vs reference", "µs"):
            pt.add_column(c, justify="left" if c == "method" else "right")
        for r in rows:
            pt.add_row(r["method"], f"{r['max_rel_error_vs_exact']:.1e}", f"{r['max_rel_diff_vs_reference']:.1e}",
                       f"{r['us']:.1f}")
        out.append(pt)
    t = Table(title="loop, episode, recording, replay, batch (median)")
    t.add_column("measure")
    t.add_column("value", justify="right")
    t.add_column("target", justify="right")
    if "loop" in result:
        lp = result["loop"]
        goal = TARGETS["loop_iteration_us"]
        for key, what in (("iteration", "nothing recorded"), ("iteration_recording", "recording on")):
            now = lp[f"{key}_us"]
            value = f"{now:.0f} µs ({lp['iterations_per_episode']} it)"
            if f"{key}_before_us" in lp:
                value = (f"{now:.0f} µs vs {lp[f'{key}_before_us']:.0f} µs at {lp['against']} "
                         f"(× {lp[f'{key}_ratio']:.2f})")
            t.add_row(f"loop iteration, analytic camera, {what} (180° run / iterations)", value,
                      f"≤ {goal:g} µs {_mark(now <= goal)}")
            if f"{key}_cpu_us" in lp:
                t.add_row(f"  loop thread's CPU time per iteration, {what}",
                          f"{lp[f'{key}_cpu_us']:.0f} µs vs {lp[f'{key}_cpu_before_us']:.0f} µs "
                          f"(× {lp[f'{key}_cpu_ratio']:.2f})", "")
            if f"{key}_each_us" in lp:  # one iteration's own time: the episode's set-up and end left out
                each = lp[f"{key}_each_us"]
                value = f"{each:.0f} µs"
                if f"{key}_each_before_us" in lp:
                    value += f" vs {lp[f'{key}_each_before_us']:.0f} µs (× {lp[f'{key}_each_ratio']:.2f})"
                t.add_row(f"  one iteration, median over the run's iterations, {what}", value,
                          f"≤ {goal:g} µs {_mark(each <= goal)}")
        if "same_numbers" in lp:
            def word(same: bool | None) -> str:
                return "-" if same is None else "[green]bit-identical[/]" if same else "[yellow]differ[/]"

            its = f"({lp['iterations_per_episode']} vs {lp['iterations_per_episode_before']} it)"
            t.add_row(f"  q and q̇ of every iteration vs {lp['against']}", f"{word(lp.get('same_commands'))} {its}", "")
            t.add_row(f"  q, s, Z, cMo, eJe, q̇ of every iteration vs {lp['against']}", word(lp["same_numbers"]), "")
        if "sim_truth_before" in lp:
            t.add_row(f"  simulator's truth: this tree / {lp['against']}",
                      f"{escape(lp['sim_truth'])} / {escape(lp['sim_truth_before'])}", "")
    if "rendered" in result:
        rd = result["rendered"]
        if "skipped" in rd:
            t.add_row("loop iteration, rendered camera", f"[yellow]skipped: {rd['skipped']}[/]", "")
        else:
            for res in ("640x480", "320x240"):
                v = rd[res]["iterations_per_s"]
                tgt = f"≥ 20 {_mark(v >= 20)}" if res == "640x480" else ""
                t.add_row(f"loop rate, rendered camera {res}", f"{v:.1f} it/s ({1e3 / v:.1f} ms/it)", tgt)
    if "episode" in result:
        ep = result["episode"]
        ok = ep["episode_ms"] <= TARGETS["episode_ms"]
        t.add_row("180° Viper850 episode (driver + loop, no log)", f"{ep['episode_ms']:.1f} ms",
                  f"≤ 50 ms {_mark(ok)}")
        t.add_row("  of which run_loop", f"{ep['loop_only_ms']:.1f} ms", "")
    if "recording" in result:
        rc = result["recording"]
        held = f"180° held {rc['iterations']:.0f} it"
        if "overhead_cpu_us" in rc:
            ok = rc["overhead_cpu_fraction"] < TARGETS["recording_fraction"]
            t.add_row(
                f"recording cost per iteration, loop thread's CPU, paired (recorded vs NullSink, {held})",
                f"{rc['overhead_cpu_us']:.1f} µs = {100 * rc['overhead_cpu_fraction']:.1f} % of "
                f"{rc['iteration_null_cpu_us']:.0f} µs",
                f"< 10 % {_mark(ok)}",
            )
        ok = rc["overhead_fraction"] < TARGETS["recording_fraction"]
        t.add_row(
            f"recording cost per iteration, wall clock, paired ({held}; the writer's CPU competes at load)",
            f"{rc['overhead_us']:.1f} µs = {100 * rc['overhead_fraction']:.1f} % of {rc['iteration_null_us']:.0f} µs",
            f"< 10 % {_mark(ok)}",
        )
        if "handoff_us" in rc:
            t.add_row("  the hand-off only, paired (writer child frees the rows unencoded): wall / CPU",
                      f"{rc['handoff_us']:.1f} / {rc.get('handoff_cpu_us', float('nan')):.1f} µs", "")
        if "in_call_median_us" in rc:
            t.add_row("  inside the recorder's calls (loop thread): all / median iteration() call",
                      f"{rc['in_call_us']:.1f} / {rc['in_call_median_us']:.1f} µs", "")
        if "episode" in rc:
            ep = rc["episode"]
            t.add_row(
                f"  the 180° episode ({ep['iterations']:.0f} it, its final safety stop waits for the "
                "writer): CPU / wall (share) / hand-off wall",
                f"{ep.get('overhead_cpu_us', float('nan')):.1f} / {ep['overhead_us']:.1f} "
                f"({100 * ep['overhead_fraction']:.1f} %) / {ep.get('handoff_us', float('nan')):.1f} µs",
                "",
            )
        t.add_row("  recorder open + finalize", f"{rc['open_close_ms']:.1f} ms", "")
        if "writer_process_us" in rc:
            w_us, it_us = rc["writer_process_us"], rc["iteration_null_us"]
            in_run = rc.get("writer_cpu_us")
            t.add_row("  writer process per iteration (foxglove-sdk MCAP writer): alone / CPU in the runs",
                      f"{w_us:.0f} / {'-' if in_run is None else f'{in_run:.0f}'} µs",
                      f"< {it_us:.0f} µs, keeps up {_mark(w_us < it_us)}")
    if "live" in result:  # spjctl.bench_live: --live, a subscribed WebSocket client vs none
        lv = result["live"]
        t.add_row(
            "live: iteration with a WebSocket client vs none",
            f"{lv['iteration_client_us']:.0f} vs {lv['iteration_no_client_us']:.0f} µs "
            f"(Δ {lv['client_cost_us']:+.0f} µs = {100 * lv['client_cost_fraction']:+.1f} %)",
            f"{lv['client_messages']} messages received",
        )
    if "replay" in result:
        rp = result["replay"]
        t.add_row("replay (incl. reading the log)", f"{rp['iterations_per_s']:.0f} it/s", "")
    if "batch" in result:
        b = result["batch"]
        t.add_row(
            f"batch (run_items, {b['workers']} workers, {b['episodes']} episodes)",
            f"{b['episodes_per_s']:.1f} episodes/s",
            "",
        )
    if t.row_count:
        out.append(t)
    if "loop" in result:
        bd = result["loop"]["breakdown_us"]
        bt = Table(title="where one loop iteration goes (µs per call, median, 180° start state)")
        bt.add_column("call")
        bt.add_column("µs", justify="right")
        for k, v in bd.items():
            bt.add_row(k, f"{v:.1f}")
        # One of each call an iteration makes (RFM step; write is inside send; eJe a look-up).
        skip = ("reference", "full law", "driver.write")
        parts = sum(v for k, v in bd.items() if not any(x in k for x in skip))
        bt.add_row("[dim]sum of the parts (roll-first step, the full law's extra, once-per-episode costs)[/]",
                   f"[dim]{parts:.0f}[/]")
        bt.add_row("[dim]measured iteration[/]", f"[dim]{result['loop']['iteration_us']:.0f}[/]")
        out.append(bt)
    if "engine" in result:
        from spjctl.experiments.bench_engine import render_engine

        out.append(render_engine(result["engine"]))
    return out
