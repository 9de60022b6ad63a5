"""The writer process's encoding per row on this tree and on a git revision, paired (before/after).

    python tools/writer_against.py REV [ROUNDS]

The rows are the ring rows of one 180 deg Viper850 run held at its goal for 1,500 iterations,
made once by this tree (``spjctl.bench._ring_rows``: the loop's own ``RowRing.put``) and handed to
each tree's ``write_ring_rows`` + ``_LogWriter`` (the writer process's work: ring rows to JSON
messages, /tf, foxglove-sdk's MCAP writer, zstd, the file), in blocks of 130 rows (what a 10-20 ms
poll finds at ~120 us an iteration) and in one block. Each round runs both trees in fresh processes,
alternating which goes first; each process prints the median of 5 passes; the script prints the
medians over the rounds and the load average before and after. The revision's files come from
``git archive`` (:func:`spjctl.bench.revision_tree`): nothing is added to the repository.
"""

from __future__ import annotations

import os
import pickle
import statistics
import sys
import tempfile
from pathlib import Path

_WORKER = r"""
import json, pickle, statistics, sys, tempfile, time
from pathlib import Path
from spjctl.record import writer

layout, rows, reasons, viz, law = pickle.loads(Path(sys.argv[1]).read_bytes())
tmp = Path(tempfile.mkdtemp())
out = {}
for name, bs in (("block130_us", 130), ("whole_us", len(rows))):
    vals = []
    for _ in range(6):
        lw = writer._LogWriter(tmp / "w.mcap", law, {}, viz)
        t0 = time.perf_counter()
        for o in range(0, len(rows), bs):
            writer.write_ring_rows(lw, layout, [rows[o:o + bs]], reasons)
        lw.finish()
        vals.append((time.perf_counter() - t0) / len(rows) * 1e6)
    out[name] = statistics.median(vals[1:])
out["bytes"] = (tmp / "w.mcap").stat().st_size
print(json.dumps(out))
"""


def _round(tree: Path, rows_file: Path) -> dict[str, float]:
    from spjctl.bench import run_in_tree

    return run_in_tree(tree, _WORKER, str(rows_file))


def main() -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    import numpy as np

    from spjctl import bench

    rev, rounds, sha, before = bench.against_args(sys.argv[1:], __doc__ or "", "writer_against")
    cfg = bench._episode_cfg([f"loop.max_iterations={bench.RECORDING_HELD_ITERATIONS}", "loop.threshold=1e-300"])
    layout, blocks, reasons, viz = bench._ring_rows(cfg)
    rows = np.concatenate(blocks)
    with tempfile.TemporaryDirectory() as tmp:
        rows_file = Path(tmp) / "rows.pickle"
        rows_file.write_bytes(pickle.dumps((layout, rows, reasons, viz, cfg.controller.law)))
        trees = {"this tree": Path(__file__).resolve().parent.parent, f"{rev} ({sha[:10]})": before}
        got: dict[str, list[dict[str, float]]] = {k: [] for k in trees}
        load0 = os.getloadavg()
        for i in range(rounds):
            for name in list(trees)[:: 1 if i % 2 == 0 else -1]:
                got[name].append(_round(trees[name], rows_file))
        load1 = os.getloadavg()
    print(f"load {load0[0]:.2f} -> {load1[0]:.2f}; {rounds} rounds; {len(rows)} rows of the 180 deg held run")
    for name, rs in got.items():
        b130 = statistics.median(r["block130_us"] for r in rs)
        whole = statistics.median(r["whole_us"] for r in rs)
        print(f"{name:>24}: {b130:.1f} us a row in blocks of 130, {whole:.1f} us in one block; "
              f"file {rs[-1]['bytes']} bytes")


if __name__ == "__main__":
    main()
