"""Dask executor: each task a chunk of episodes, streamed, bounded in flight.

``--scheduler ADDRESS`` of a running ``dask.distributed`` scheduler whose
workers can import spjctl, or ``--scheduler local`` for a ``LocalCluster``
on this machine (``pip install -e .[dask]``). A task is a chunk (see
:func:`spjctl.experiments.executors.process.run_chunk`), so scheduling costs
are paid per chunk, not per episode.

Losing the scheduler or a task (a worker killed, a connection dropped) ends
the run with :class:`DaskLost`, a named error; every row that arrived is kept
by the engine, and ``--resume`` runs the rest.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Iterator
from typing import Any

from spjctl.experiments.spec import SweepError


class DaskLost(RuntimeError):  # noqa: N818 - the run lost its cluster
    """The Dask scheduler or a task was lost; the rows so far are kept."""


def _one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())[:300]


def run_items_dask(
    items: Iterable[dict[str, Any]], scheduler: str, workers: int | None = None, connect_timeout: float = 10.0
) -> Iterator[dict[str, Any]]:
    """Like :func:`spjctl.experiments.executors.process.run_items` on a Dask cluster."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SweepError("--scheduler needs Dask: pip install -e '.[dask]'") from None
    from spjctl.experiments.executors.process import default_workers, run_chunk, run_item

    # distributed logs connection trouble on stderr line by line; the run reports it once, named.
    for name in ["distributed", *logging.root.manager.loggerDict]:
        if name.startswith("distributed"):
            logging.getLogger(name).setLevel(logging.CRITICAL)
    env_timeout = os.environ.get("SPJCTL_DASK_CONNECT_TIMEOUT", "")
    if env_timeout.replace(".", "", 1).isdigit():
        connect_timeout = float(env_timeout)
    cluster = None
    if scheduler == "local":
        cluster = LocalCluster(
            n_workers=workers or default_workers(),
            threads_per_worker=1,  # PyBullet and the GIL: one episode per process
            processes=True,
            dashboard_address=None,
        )
        client = Client(cluster)
    else:
        if "://" not in scheduler or any(c.isspace() for c in scheduler):
            raise SweepError(f"--scheduler {scheduler[:80]!r}: expected tcp://HOST:PORT or 'local'")
        try:
            client = Client(scheduler, timeout=connect_timeout)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise SweepError(f"--scheduler {scheduler[:80]}: cannot connect ({_one_line(exc)})") from None
    try:
        slots = max(1, sum(client.nthreads().values()))
        window = 2 * slots
        it = iter(items)
        ac = as_completed()

        def submit(item: dict[str, Any]) -> None:
            fn = run_chunk if "chunk" in item else run_item
            ac.add(client.submit(fn, item, pure=False))

        inflight = 0
        for item in it:
            submit(item)
            inflight += 1
            if inflight >= window:
                break
        for fut in ac:
            try:
                res = fut.result()
            except Exception as exc:  # a lost worker/task (KilledWorker, CancelledError, comm errors)
                raise DaskLost(f"dask: a task was lost ({_one_line(exc)})") from None
            fut.release()
            inflight -= 1
            yield from (res if isinstance(res, list) else [res])
            nxt = next(it, None)
            if nxt is not None:
                submit(nxt)
                inflight += 1
    except OSError as exc:
        raise DaskLost(f"dask: lost the scheduler ({_one_line(exc)})") from None
    finally:
        try:
            client.close(timeout=5)
        except Exception:
            pass
        if cluster is not None:
            cluster.close()
