"""Where recording's cost goes inside ``run_loop`` on this tree and on another, paired (before/after).

    python tools/loop_ends_against.py REV|DIR [EPISODES] [null,rec]

Two worker processes, one on this tree's code and one on REV's (a git revision, extracted with
``git archive`` by :func:`spjctl.bench.revision_tree`) or on DIR (a copy of a tree, e.g. with one
constant changed), run the 180 deg Viper850 episode (analytic camera) in alternating order (ABBA),
NullSink and/or the MCAP recorder. Per episode, from a callback at every iteration: run_loop's time
/ its iterations, the loop thread's CPU / iterations, the median and mean iteration, the 90th and
99th percentile, the time in iterations slower than twice the median ("over"), from run_loop's
start to the first iteration's end ("start") and from the last iteration's end to run_loop's return
("end": the final safety stop's sync with the writer process, the end event). Prints the medians of
each side and the median of the per-episode ratios this tree / REV, and the load before and after.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

_WORKER = r"""
import gc, json, os, statistics, sys, tempfile, time
from spjctl.config import load_config
from spjctl.driver import make_driver
from spjctl.loop import run_loop

cfg = load_config(None, ["driver=viper850-sim", "record.enabled=false"])
path = os.path.join(tempfile.mkdtemp(prefix="spjctl-ends-"), "l.mcap")
pc = time.perf_counter


def episode(rec):
    drv = make_driver(cfg)
    sink = None
    if rec:
        from spjctl.record import McapRecorder
        sink = McapRecorder(path, cfg, drv.info)
    ts = []
    gc.collect()
    t0, c0 = pc(), time.thread_time()
    res = run_loop(cfg, drv, sink, lambda k, e: ts.append(pc()))
    c1, t1 = time.thread_time(), pc()
    if sink is not None:
        sink.close()
    drv.close()
    n = res.metrics.iterations
    d = sorted(b - a for a, b in zip(ts, ts[1:]))
    med = d[len(d) // 2]
    return {"per_it": (t1 - t0) / n, "cpu": (c1 - c0) / n, "med": med, "mean": sum(d) / len(d),
            "p90": d[int(0.9 * len(d))], "p99": d[int(0.99 * len(d))], "over": sum(x for x in d if x > 2 * med),
            "start": ts[0] - t0, "end": t1 - ts[-1]}


print(json.dumps({"ready": 1}), flush=True)
for line in sys.stdin:
    if line.strip() == "quit":
        break
    print(json.dumps(episode(line.strip() == "rec")), flush=True)
"""

FIELDS = ("per_it", "cpu", "med", "mean", "p90", "p99", "over", "start", "end")


def main() -> None:
    if len(sys.argv) < 2:
        raise SystemExit(__doc__.split("\n\n")[1].strip())
    here = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(here))
    from spjctl.bench.common import revision_tree

    rev = sys.argv[1]
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 40
    kinds = sys.argv[3].split(",") if len(sys.argv) > 3 else ["rec"]
    before = Path(rev) if os.path.isdir(rev) else revision_tree(rev)[1]
    trees = {"before": before, "after": here}
    workers = {}
    for side, tree in trees.items():
        env = {**os.environ, "PYTHONPATH": str(tree), "MPLBACKEND": "Agg"}
        workers[side] = subprocess.Popen([sys.executable, "-c", _WORKER], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, text=True, env=env, cwd=tree)
        workers[side].stdout.readline()  # type: ignore[union-attr]

    def ask(side: str, kind: str) -> dict[str, float]:
        w = workers[side]
        w.stdin.write(kind + "\n")  # type: ignore[union-attr]
        w.stdin.flush()  # type: ignore[union-attr]
        return json.loads(w.stdout.readline())  # type: ignore[union-attr]

    print(f"load before: {os.getloadavg()[0]:.2f}")
    got: dict[tuple[str, str], list[dict[str, float]]] = {(s, k): [] for s in trees for k in kinds}
    for side in trees:
        for kind in kinds:
            ask(side, kind)  # warm-up (imports, the writer process)
    for i in range(n):
        order = ("after", "before") if i % 2 == 0 else ("before", "after")
        for kind in kinds:
            for side in order:
                got[(side, kind)].append(ask(side, kind))
    for w in workers.values():
        w.stdin.write("quit\n")  # type: ignore[union-attr]
        w.stdin.flush()  # type: ignore[union-attr]
        w.wait()
    print(f"load after: {os.getloadavg()[0]:.2f}; {n} episodes each; before = {before}")
    for kind in kinds:
        print(kind)
        for f in FIELDS:
            a = [x[f] for x in got[("after", kind)]]
            b = [x[f] for x in got[("before", kind)]]
            r = statistics.median(x / y for x, y in zip(a, b, strict=True) if y > 0)
            print(f"  {f:7s} before {statistics.median(b) * 1e6:9.1f} us  after {statistics.median(a) * 1e6:9.1f} us"
                  f"  (paired ratio x{r:.3f})")


if __name__ == "__main__":
    main()
