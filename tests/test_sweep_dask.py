"""The Dask executor of spjctl sweep on a LocalCluster gives the same CSV as local worker processes."""

from __future__ import annotations

from pathlib import Path

# dask is in the test extra: a missing dask fails here instead of skipping the tests.
import dask.distributed  # noqa: F401
import pytest

from spjctl.experiments.executors.dask import run_items_dask
from spjctl.experiments.expand import episodes
from spjctl.experiments.load import load_sweep
from spjctl.experiments.run import run_experiment as run_sweep
from spjctl.experiments.spec import SweepError


def tiny():
    return load_sweep(
        None, "scenario.roll_deg=0,150,180", "scenario.tilt_deg=0,5", "esm,spjasm", None, ["loop.max_iterations=400"]
    )


def test_dask_local_cluster_gives_the_same_csv_as_processes(tmp_path: Path) -> None:
    """--scheduler ADDRESS against a LocalCluster started here (2 worker processes)."""
    from dask.distributed import LocalCluster

    local = run_sweep(tiny(), tmp_path / "local", workers=2)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask = run_sweep(tiny(), tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert dask.executor.startswith("dask (tcp://") and dask.episodes == local.episodes == 12
    a, b = local.csv.read_bytes(), dask.csv.read_bytes()
    assert a.count(b"\n") == 13
    assert a == b


def test_dask_streams_with_a_bounded_window() -> None:
    """Items are pulled lazily: never more than 2 x threads ahead of the results."""
    sw = tiny()
    pulled = 0

    def items():
        nonlocal pulled
        for ep in episodes(sw):
            it = {"index": ep.index, "config": ep.config, "log": None}
            pulled += 1
            yield it

    ahead = []
    done = 0
    for _ in run_items_dask(items(), "local", workers=1):  # --scheduler local: a LocalCluster of its own
        done += 1
        ahead.append(pulled - done)
    assert done == sw.size and max(ahead) <= 2


def test_unreachable_scheduler_is_a_clear_error() -> None:
    with pytest.raises(SweepError, match="cannot connect"):
        list(run_items_dask(iter([]), "tcp://127.0.0.1:9", workers=1, connect_timeout=1.0))
