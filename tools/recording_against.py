"""Recording cost per loop iteration on this tree and on a git revision, paired (before/after).

    python tools/recording_against.py REV [ROUNDS]

Each round runs, for each tree in turn (alternating which goes first), a fresh process that
measures three (NullSink, recorder, NullSink) triples of the 180 deg case held for 1,500
iterations and prints the median iteration and the median recorded-minus-unrecorded difference,
on the wall clock and on the loop thread's CPU clock (``time.thread_time``);
the script prints the medians over the rounds and the load average before and after. Only the
public API (``McapRecorder``, ``run_loop``) is used, so any revision with the writer process
(2026-12, issue 10) can be measured. The revision's files come from ``git archive``
(:func:`spjctl.bench.revision_tree`): nothing is added to the repository.
"""

from __future__ import annotations

import os
import statistics
import sys
from pathlib import Path

_WORKER = r"""
import json, statistics, tempfile, time
from pathlib import Path
from spjctl.config import load_config
from spjctl.driver import make_driver
from spjctl.loop import run_loop
from spjctl.record import McapRecorder

cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false", "loop.max_iterations=1500",
                         "loop.threshold=1e-300"])
tmp = Path(tempfile.mkdtemp())
n = [0]

def run(record):
    n[0] += 1
    drv = make_driver(cfg)
    rec = McapRecorder(tmp / f"r{n[0]}.mcap", cfg, drv.info) if record else None
    t0, c0 = time.perf_counter(), time.thread_time()
    res = run_loop(cfg, drv, rec)
    dt, dc = time.perf_counter() - t0, time.thread_time() - c0
    if rec is not None:
        rec.close()
    drv.close()
    return dt / res.metrics.iterations, dc / res.metrics.iterations

run(False), run(True)
nulls, diffs, cpu = [], [], []
for _ in range(3):
    a, b, c = run(False), run(True), run(False)
    nulls.append((a[0] + c[0]) / 2)
    diffs.append(b[0] - (a[0] + c[0]) / 2)
    cpu.append(b[1] - (a[1] + c[1]) / 2)
print(json.dumps({"null_us": statistics.median(nulls) * 1e6, "recording_us": statistics.median(diffs) * 1e6,
                  "recording_cpu_us": statistics.median(cpu) * 1e6}))
"""


def _round(tree: Path) -> dict[str, float]:
    from spjctl.bench import run_in_tree

    return run_in_tree(tree, _WORKER)


def main() -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from spjctl.bench import against_args

    rev, rounds, sha, before = against_args(sys.argv[1:], __doc__ or "", "recording_against")
    trees = {"this tree": Path(__file__).resolve().parent.parent, f"{rev} ({sha[:10]})": before}
    got: dict[str, list[dict[str, float]]] = {k: [] for k in trees}
    load0 = os.getloadavg()
    for i in range(rounds):
        for name in list(trees)[:: 1 if i % 2 == 0 else -1]:
            got[name].append(_round(trees[name]))
    load1 = os.getloadavg()
    print(f"load {load0[0]:.2f} -> {load1[0]:.2f}; {rounds} rounds of 3 triples, 180 deg held 1500 it")
    for name, rs in got.items():
        null = statistics.median(r["null_us"] for r in rs)
        rec = statistics.median(r["recording_us"] for r in rs)
        cpu = statistics.median(r["recording_cpu_us"] for r in rs)
        each = ", ".join(f"{r['recording_us']:.0f}" for r in rs)
        print(f"{name:>24}: iteration {null:.0f} us, recording +{rec:.1f} us = {100 * rec / null:.1f} % ({each});"
              f" loop thread CPU +{cpu:.1f} us")


if __name__ == "__main__":
    main()
