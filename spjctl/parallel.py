"""Run many episodes across worker processes, streaming results as they finish.

Shared by ``spjctl batch`` and ``spjctl sweep``. Work items are plain dicts
(a resolved config as JSON-able data plus an optional log path) so they cross
process boundaries cheaply; results are plain dicts too, yielded as soon as
each finishes so nothing grows with the number of episodes.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def run_item(item: dict[str, Any]) -> dict[str, Any]:
    """Run one episode described by ``{"id", "config", "log"?}``; never raises."""
    from spjctl.config import ConfigError, validate
    from spjctl.runner import run_episode

    out: dict[str, Any] = {"id": item["id"]}
    try:
        cfg = validate(item["config"], f"episode {item['id']}")
        log = Path(item["log"]) if item.get("log") else None
        # The item decides: a log path records the episode there, none records nothing.
        cfg = cfg.model_copy(update={"record": cfg.record.model_copy(update={"enabled": log is not None})})
        result, path = run_episode(cfg, log)
        out.update(
            reason=result.reason, detail=result.detail, metrics=result.metrics.to_dict(), log=str(path or "")
        )
    except ConfigError as exc:
        out.update(reason="config_error", detail=str(exc), metrics=None, log="")
    except Exception as exc:  # an episode's failure never stops the others
        out.update(reason="error", detail=f"{type(exc).__name__}: {exc}", metrics=None, log="")
    return out


def run_items(items: Iterable[dict[str, Any]], workers: int | None = None) -> Iterator[dict[str, Any]]:
    """Yield ``run_item`` results in completion order, keeping at most 2 x workers in flight."""
    workers = workers or default_workers()
    it = iter(items)
    if workers == 1:
        for item in it:
            yield run_item(item)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        pending: set[Future[dict[str, Any]]] = set()
        for item in it:
            pending.add(pool.submit(run_item, item))
            if len(pending) >= 2 * workers:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    yield f.result()
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                yield f.result()
