"""Per-episode figures of an experiment: a Fig. 5-like panel per chosen episode (from its log)
and, per row, an overlay of the chosen laws (``--plots ID,ID`` / ``all``)."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from spjctl.experiments.expand import episodes, slug
from spjctl.experiments.spec import Experiment, SweepError


def select_plots(exp: Experiment, spec: str | list[str] | None) -> list[str]:
    """Episode ids chosen by ``all``, ``none`` or ``ID,ID`` (unknown ids are an error)."""
    if spec is None:
        spec = exp.plots
    items = spec if isinstance(spec, list) else [s.strip() for s in str(spec).split(",") if s.strip()]
    if items in ([], ["none"]):
        return []
    if exp.size > 5000:
        raise SweepError(f"{exp.source}: plots: per-episode figures are for experiments up to 5000 episodes")
    known = [ep.id for ep in episodes(exp)]
    if items == ["all"]:
        return known
    ks = set(known)
    for i in items:
        if i not in ks:
            raise SweepError(f"{exp.source}: plots: no episode {i[:80]!r} (see --dry-run for the ids)")
    return items


def _plot_one(args: tuple[str, str, str]) -> str:
    from spjctl.plot import plot_run

    log, png, title = args
    return str(plot_run(log, png, title))


def _plot_cmp(args: tuple[list[str], str, list[str], str]) -> str:
    from spjctl.plot import plot_compare

    logs, png, labels, title = args
    return str(plot_compare(logs, png, labels, title))


def write_plots(exp: Experiment, rows: dict[str, dict[str, Any]], ids: list[str], out_dir: Path,
                workers: int) -> list[Path]:
    """A panel per chosen episode, and per row an overlay of its chosen episodes (one per law)."""
    pdir = out_dir / "plots"
    jobs_one, jobs_cmp = [], []
    chosen = set(ids)
    eps_all = [ep for ep in episodes(exp) if ep.id in chosen]
    for ep in eps_all:
        r = rows.get(ep.id)
        if r and r.get("log") and Path(r["log"]).exists():
            title = f"{exp.name} · {ep.variant} · {ep.row_label} · {r['reason']}"
            jobs_one.append((r["log"], str(pdir / f"{ep.id}.png"), title))
    labels = list(dict.fromkeys(ep.row_label for ep in eps_all))
    for label in labels:
        eps = [ep for ep in eps_all if ep.row_label == label]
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


