"""Process executor: episodes (or chunks of them) across a pool of worker processes.

Work items are plain dicts so they cross process boundaries cheaply:
``{"index", "config", "log"?}`` for one episode. A chunk is
``{"chunk": [items...], "vectorize": bool, "thresholds": [...]}``: its
episodes run vectorized where they can (:mod:`.vectorized`) and one by one
through the single-episode loop otherwise. Results are dicts
``{"index", "reason", "detail", "metrics", "extras", "log", "executor"}``,
yielded as soon as each finishes, with at most 2 x workers in flight.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def run_item(item: dict[str, Any], thresholds: list[float] | None = None) -> dict[str, Any]:
    """Run one episode through the single-episode loop; never raises."""
    from spjctl.config import ConfigError, validate
    from spjctl.episode import run_episode
    from spjctl.experiments.rows import ExtrasSink

    out: dict[str, Any] = {"index": item["index"], "executor": "process", "extras": None}
    try:
        cfg = validate(item["config"], f"episode {item.get('id', item['index'])}")
        log = Path(item["log"]) if item.get("log") else None
        # The item decides: a log path records the episode there, none records nothing.
        cfg = cfg.model_copy(update={"record": cfg.record.model_copy(update={"enabled": log is not None})})
        taps: list[ExtrasSink] = []

        def tap(inner: Any) -> ExtrasSink:
            taps.append(ExtrasSink(list(thresholds or item.get("thresholds") or []), inner))
            return taps[-1]

        result, path = run_episode(cfg, log, tap=tap, overwrite=True)  # the engine owns its folder (--resume)
        out.update(reason=result.reason, detail=result.detail, metrics=result.metrics.to_dict(),
                   log=str(path or ""), extras=taps[0].extras() if taps else None)
    except ConfigError as exc:
        out.update(reason="config_error", detail=str(exc), metrics=None, log="")
    except Exception as exc:  # an episode's failure never stops the others
        out.update(reason="error", detail=f"{type(exc).__name__}: {exc}"[:2000], metrics=None, log="")
    return out


def run_chunk(chunk: dict[str, Any]) -> list[dict[str, Any]]:
    """Run a chunk of episodes: vectorized where possible, the loop for the rest; never raises."""
    items: list[dict[str, Any]] = chunk["chunk"]
    thresholds = list(chunk.get("thresholds") or [])
    results: dict[int, dict[str, Any]] = {}
    if chunk.get("vectorize", True):
        from spjctl.experiments.executors.vectorized import run_items_vectorized

        results.update(run_items_vectorized(items, thresholds))
    fallbacks = results.pop(-1, {}).get("fallbacks", {})
    for it in items:
        if it["index"] not in results:
            results[it["index"]] = run_item(it, thresholds)
            if it["index"] in fallbacks:
                results[it["index"]]["fallback"] = fallbacks[it["index"]]
    return [results[it["index"]] for it in items]


def _submit(pool: ProcessPoolExecutor, item: dict[str, Any]) -> Future[Any]:
    return pool.submit(run_chunk, item) if "chunk" in item else pool.submit(run_item, item)


def _flat(res: dict[str, Any] | list[dict[str, Any]]) -> list[dict[str, Any]]:
    return res if isinstance(res, list) else [res]


def run_items(items: Iterable[dict[str, Any]], workers: int | None = None) -> Iterator[dict[str, Any]]:
    """Yield results (of episodes and of chunks) in completion order, at most 2 x workers in flight."""
    workers = workers or default_workers()
    it = iter(items)
    if workers == 1:
        for item in it:
            yield from _flat(run_chunk(item) if "chunk" in item else run_item(item))
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        pending: set[Future[Any]] = set()
        for item in it:
            pending.add(_submit(pool, item))
            if len(pending) >= 2 * workers:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    yield from _flat(f.result())
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                yield from _flat(f.result())
