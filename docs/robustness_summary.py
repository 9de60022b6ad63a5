"""Summary of `spjctl batch configs/experiments/robustness.yaml`: one row per error level.

    python docs/robustness_summary.py out/robustness/results.csv

A cell is "successes/runs, median iterations (RFM), max retreat mm, max commanded |q_dot| rad/s" over the
runs of that level (seeds 0-19 for the seeded errors); success = converged or settled.
"""

from __future__ import annotations

import csv
import re
import statistics
import sys
from collections import defaultdict


def main(path: str) -> None:
    groups: dict[tuple[str, str, str], list[dict[str, str]]] = defaultdict(list)
    order: list[str] = []
    laws: list[str] = []
    for r in csv.DictReader(open(path, newline="")):
        level = re.sub(r" #\d+$", "", r["row"].rsplit(", ", 1)[0])
        roll = r["scenario.roll_deg"]
        if level not in order:
            order.append(level)
        if r["variant"] not in laws:
            laws.append(r["variant"])
        groups[(level, roll, r["variant"])].append(r)
    for roll in ("140", "180"):
        print(f"\n**{roll}°** — successes/runs, median iterations (RFM), max retreat mm, max commanded |q̇| rad/s\n")
        print("| error | " + " | ".join(laws) + " |")
        print("|---|" + "---|" * len(laws))
        for level in order:
            cells = []
            for law in laws:
                rs = groups.get((level, roll, law), [])
                ok = [r for r in rs if r["reason"] in ("converged", "settled")]
                if not rs:
                    cells.append("")
                    continue
                cell = f"{len(ok)}/{len(rs)}"
                if ok:
                    it = statistics.median(int(r["iterations"]) for r in ok)
                    rfm = statistics.median(int(r["rfm_iterations"]) for r in ok)
                    ret = max(float(r["retreat_mm"]) for r in ok)
                    pk = max(float(r["max_qdot_cmd"]) for r in ok)
                    cell += f", {it:g}" + (f" ({rfm:g})" if rfm else "") + f", {ret:.2f}, {pk:.3g}"
                fails = sorted({r["reason"] for r in rs if r not in ok})
                if fails:
                    cell += " NC: " + "/".join(fails)
                cells.append(cell)
            print(f"| {level} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "out/robustness/results.csv")
