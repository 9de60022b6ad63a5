"""``spjctl bench --only engine``: microseconds per episode-step, vectorized vs the single-episode loop.

For each law with a vectorized form, the same set of episodes (Viper850
simulator, analytic camera, starts spread over 90-179 deg roll and 0-20 deg
tilt, saturated) is run by :func:`spjctl.experiments.executors.vectorized.run_group`
(all ``batch`` episodes in lockstep, one process) and a subset of it by
:func:`spjctl.loop.run_loop` (one episode at a time, no recording), the two
interleaved in every repeat so both see the same machine load. The figure is
wall time over the episode-steps (control iterations) actually run; it
includes the vectorized executor's setup (per-episode constants), not the
loop's driver construction (a PyBullet scene per episode).
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from spjctl.config import RunConfig, validate

CONST = {"kind": "constant", "lam": 0.5}
LAWS: dict[str, dict[str, Any]] = {
    "spjasm": {"controller": {"law": "spjasm"}},
    "spjesm": {"controller": {"law": "spjesm", "gain": CONST, "alpha": 0.75}},
    "esm": {"controller": {"law": "esm", "gain": CONST}},
    "mjp": {"controller": {"law": "mjp", "gain": CONST}},
    "jpc_current": {"controller": {"law": "jpc_current", "gain": CONST}},
    "jpc_desired": {"controller": {"law": "jpc_desired", "gain": CONST}},
    "mesm (pose truth)": {"controller": {"law": "mesm", "gain": CONST}, "camera": {"pose_source": "truth"}},
}


def _configs(law: dict[str, Any], n: int) -> list[RunConfig]:
    rolls = np.linspace(90.0, 179.0, n)
    tilts = np.resize(np.linspace(0.0, 20.0, 7), n)
    return [validate({**law, "scenario": {"roll_deg": float(r), "tilt_deg": float(t)}, "record": {"enabled": False},
                      "loop": {"max_iterations": 1500}}, "bench") for r, t in zip(rolls, tilts, strict=True)]


def _vectorized(cfgs: list[RunConfig]) -> tuple[float, int]:
    from spjctl.experiments.executors.vectorized import _model_for, run_group

    model = _model_for(cfgs[0])
    assert not isinstance(model, str), model
    t0 = time.perf_counter()
    res = run_group(cfgs, model, [])
    dt = time.perf_counter() - t0
    return dt, sum(r["metrics"]["iterations"] for r in res)


def _loop(cfgs: list[RunConfig]) -> tuple[float, int]:
    from spjctl.driver import make_driver
    from spjctl.loop import run_loop

    total, steps = 0.0, 0
    for cfg in cfgs:
        drv = make_driver(cfg)  # building the driver (PyBullet scene) is not counted
        try:
            t0 = time.perf_counter()
            steps += run_loop(cfg, drv, None).metrics.iterations
            total += time.perf_counter() - t0
        finally:
            drv.close()
    return total, steps


def bench_engine(repeat: int = 3, batch: int = 256, loop_episodes: int = 8) -> list[dict[str, Any]]:
    """One row per law: median µs per episode-step of each executor and the ratio."""
    rows = []
    for name, law in LAWS.items():
        cfgs = _configs(law, batch)
        sub = cfgs[:: max(1, batch // loop_episodes)][:loop_episodes]
        vec, lp = [], []
        for _ in range(repeat):
            dt, n = _vectorized(cfgs)
            vec.append(dt / n * 1e6)
            dt, n = _loop(sub)
            lp.append(dt / n * 1e6)
        v, m = statistics.median(vec), statistics.median(lp)
        rows.append({"law": name, "batch": batch, "loop_episodes": len(sub), "vectorized_us": v,
                     "loop_us": m, "speedup": m / v, "vectorized_min_us": min(vec), "loop_min_us": min(lp)})
    # The prototype's figure was measured at B = 1,000 SPJASM episodes: the same size, once.
    cfgs = _configs(LAWS["spjasm"], 1000)
    dt, n = _vectorized(cfgs)
    rows.append({"law": "spjasm", "batch": 1000, "loop_episodes": 0, "vectorized_us": dt / n * 1e6, "loop_us": None,
                 "speedup": None, "seconds": dt, "episode_steps": n})
    return rows


def render_engine(rows: list[dict[str, Any]]) -> Any:
    from rich.table import Table

    t = Table(title="engine: µs per episode-step, vectorized (B episodes in lockstep) vs the single-episode loop "
                    "(median; paired in each repeat)")
    for c in ("law", "B", "vectorized µs", "loop µs", "loop / vectorized"):
        t.add_column(c, justify="left" if c == "law" else "right")
    for r in rows:
        t.add_row(r["law"], str(r["batch"]), f"{r['vectorized_us']:.2f}",
                  "-" if r["loop_us"] is None else f"{r['loop_us']:.1f}",
                  "-" if r["speedup"] is None else f"{r['speedup']:.1f}×")
    return t
