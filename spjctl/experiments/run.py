"""The engine: an experiment's episodes -> an executor -> streamed rows -> renderers.

:func:`run_experiment` expands the episodes lazily, skips those ``--resume``
finds finished (same config hash; log still there when recording), hands the
rest to an executor in chunks, streams each result row to disk as it arrives
(:mod:`.render.csv`), and at the end -- also after Ctrl-C or a lost Dask
cluster -- writes ``results.csv`` in grid order and the renderers' files.

Executors (``executor``):

* ``auto`` / ``vectorized``: chunks of episodes on worker processes; each chunk
  runs vectorized where it can and through the single-episode loop where not
  (the reason is reported once per kind, :attr:`Summary.fallbacks`);
* ``process``: one episode per task through the single-episode loop;
* ``dask``: chunks as Dask tasks (``scheduler`` ADDRESS or ``local``).
"""

from __future__ import annotations

import math
import resource
import time
from collections.abc import Callable, Iterator
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from spjctl.experiments.expand import Episode, episodes
from spjctl.experiments.render.csv import RowStore, previous_rows
from spjctl.experiments.render.heatmap import Grid
from spjctl.experiments.rows import INFRA_FAILURES, columns, make_row
from spjctl.experiments.spec import Experiment

Executor = Literal["auto", "vectorized", "process", "dask"]


class EngineError(RuntimeError):
    """The run could not go on (a lost Dask cluster); rows so far are in results.csv."""


@dataclass
class Summary:
    out: Path
    csv: Path | None = None
    episodes: int = 0  # run now
    skipped: int = 0  # kept from an earlier run (--resume)
    seconds: float = 0.0
    executor: str = ""
    by_executor: dict[str, int] = field(default_factory=dict)
    fallbacks: dict[str, int] = field(default_factory=dict)
    notes: list[tuple[str, str]] = field(default_factory=list)
    failures: list[tuple[str, str, str]] = field(default_factory=list)  # infra failures (id, reason, detail)
    failures_total: int = 0
    per_law: list[dict[str, Any]] = field(default_factory=list)
    pngs: list[Path] = field(default_factory=list)
    peak_rss_main_mb: float = 0.0
    peak_rss_worker_mb: float = 0.0
    error: str = ""


def finished(row: dict[str, str] | None, ep: Episode, record: bool) -> bool:
    """A previous row counts when its config hash matches and (recording) its log is still there."""
    if not row or row.get("config_hash") != ep.hash or not row.get("reason"):
        return False
    if row.get("reason") in INFRA_FAILURES:
        return False  # try again: the machinery, not the control, failed
    log = row.get("log") or ""
    return not record or (bool(log) and Path(log).is_file())


def _peak_rss_mb() -> tuple[float, float]:
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    return me, kids


def _item(ep: Episode, logs: Path | None) -> dict[str, Any]:
    cfg = ep.config
    log = None
    if logs is not None:
        log = str(logs / f"{ep.id}.mcap")  # ids are slugs: the log stays inside --out
        cfg = {**cfg, "record": {**cfg.get("record", {}), "enabled": True, "path": log}}
    return {"index": ep.index, "id": ep.id, "config": cfg, "log": log}


def run_experiment(
    exp: Experiment,
    out: Path,
    *,
    executor: Executor = "auto",
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    record: bool | None = None,
    chunk_size: int | None = None,
    on_row: Callable[[dict[str, str], int, int], None] | None = None,
    on_fallback: Callable[[str], None] | None = None,
    render: Callable[[Experiment, Path, Grid, Summary], None] | None = None,
) -> Summary:
    """Run every (unfinished) episode; see the module docstring. ``record`` None = each
    episode's own ``record.enabled`` (experiment files); True/False for all."""
    from spjctl.experiments.executors.process import default_workers, run_items

    out.mkdir(parents=True, exist_ok=True)
    n_workers = workers or default_workers()
    summ = Summary(out)
    # --scheduler means Dask; its tasks are chunks, stepped vectorized unless --executor process.
    use_dask = bool(scheduler) or executor == "dask"
    vectorize = executor != "process"
    prev = previous_rows(out) if resume else {}
    store = RowStore(out, columns(exp), exp.size, prev)
    grid = Grid.empty(exp.size)
    for i, r in prev.items():
        if 0 <= i < exp.size:
            grid.put(i, r)
    eps_by_index: dict[int, Episode] = {}
    logs_dir = out / "logs"
    todo_count = [0]

    def items() -> Iterator[dict[str, Any]]:
        """Unfinished episodes as work items, chunked per law for the vectorized executor."""
        # One chunk per worker (at most 512 episodes): a lockstep iteration costs ~1 ms whatever
        # the chunk's size, so few large chunks; episodes dealt round-robin, so every chunk
        # holds the same mix of laws and grid regions (the same work).
        size = chunk_size or max(8, min(512, math.ceil(exp.size / n_workers)))
        lanes = 1 if chunk_size else n_workers
        buffers: dict[int, list[dict[str, Any]]] = {}
        dealt = 0
        thresholds = list(exp.thresholds)
        for ep in episodes(exp):
            rec = ep.config.get("record", {}).get("enabled", False) if record is None else record
            if resume and ep.index in store and finished(prev.get(ep.index), ep, bool(rec)):
                summ.skipped += 1
                continue
            store.offsets[ep.index] = -1  # a stale row (changed config, lost log) is not kept
            grid.outcome[ep.index] = -1
            if rec:
                logs_dir.mkdir(exist_ok=True)
            it = _item(ep, logs_dir if rec else None)
            if not rec:
                it["config"] = {**it["config"], "record": {**it["config"].get("record", {}), "enabled": False}}
            eps_by_index[ep.index] = ep
            todo_count[0] += 1
            if not vectorize and not use_dask:
                it["thresholds"] = thresholds
                yield it
                continue
            lane = dealt % lanes
            dealt += 1
            buf = buffers.setdefault(lane, [])
            buf.append(it)
            if len(buf) >= size:
                yield {"chunk": buf, "vectorize": vectorize, "thresholds": thresholds}
                buffers[lane] = []
        for buf in buffers.values():
            if buf:
                yield {"chunk": buf, "vectorize": vectorize, "thresholds": thresholds}

    def take(res: dict[str, Any]) -> None:
        ep = eps_by_index.pop(int(res["index"]))
        row = make_row(exp, ep, res)
        store.add(ep.index, row)
        grid.put(ep.index, row)
        summ.episodes += 1
        how = str(res.get("executor", "process"))
        summ.by_executor[how] = summ.by_executor.get(how, 0) + 1
        fb = res.get("fallback")
        if fb:
            if fb not in summ.fallbacks and on_fallback is not None:
                on_fallback(fb)
            summ.fallbacks[fb] = summ.fallbacks.get(fb, 0) + 1
        from spjctl.experiments.executors.vectorized import equilibrium_note

        note = res.get("note") or equilibrium_note(ep.config)  # the same for every executor
        if note and len(summ.notes) < 1000:
            summ.notes.append((ep.id, str(note)))
        if row["reason"] in INFRA_FAILURES:
            summ.failures_total += 1
            if len(summ.failures) < 100:
                summ.failures.append((ep.id, row["reason"], row["detail"]))
        if on_row is not None:
            on_row(row, summ.episodes, exp.size - summ.skipped)

    t0 = time.perf_counter()  # wall time for the user only; never enters the numbers
    summ.executor = (f"dask ({scheduler or 'local'})" if use_dask else
                     f"{'vectorized' if vectorize else 'process'} ({n_workers} workers)")
    try:
        if use_dask:
            from spjctl.experiments.executors.dask import DaskLost, run_items_dask

            try:
                for res in run_items_dask(items(), scheduler or "local", workers):
                    take(res)
            except DaskLost as exc:
                summ.error = str(exc)
                raise EngineError(f"{exc}; {summ.episodes} rows kept in {out}/results.csv, "
                                  f"rerun with --resume to finish") from None
        else:
            _run_pool(items(), n_workers, take, eps_by_index, run_items)
    finally:  # also on Ctrl-C: what finished is written, in grid order
        summ.seconds = time.perf_counter() - t0
        summ.csv = store.finish()
        summ.per_law = grid.per_law(exp)
        summ.peak_rss_main_mb, summ.peak_rss_worker_mb = _peak_rss_mb()
        if render is not None:
            render(exp, out, grid, summ)
    return summ


def _run_pool(source: Iterator[dict[str, Any]], workers: int, take: Callable[[dict[str, Any]], None],
              pending: dict[int, Episode], run_items: Callable[..., Iterator[dict[str, Any]]]) -> None:
    """Process pool; a worker that dies (segfault, OOM) costs only the episode that killed it."""
    sent: dict[int, dict[str, Any]] = {}

    def tracked() -> Iterator[dict[str, Any]]:
        for it in source:
            for one in it.get("chunk", [it]):
                sent[one["index"]] = one
            yield it

    while True:
        try:
            for res in run_items(tracked(), workers):
                sent.pop(int(res["index"]), None)
                take(res)
            return
        except BrokenProcessPool:
            # Run what was in flight one at a time in fresh pools, so the episode that kills
            # its process is named and the others still run; then go on with the rest.
            for idx, it in list(sent.items()):
                if idx not in pending:
                    continue
                try:
                    for res in run_items([{**it, "thresholds": it.get("thresholds") or []}], 2):
                        take(res)
                except BrokenProcessPool:
                    take({"index": idx, "reason": "crashed", "detail": "worker process died", "log": it.get("log")})
                sent.pop(idx, None)
