"""Compare two results.csv files cell by cell (e.g. the vectorized and the process executor's).

    python tools/compare_results.py out/a/results.csv out/b/results.csv [--rel 1e-9]

Text cells must be equal; numbers equal within ``--rel`` relative (plus the
round-off floors of tests/test_engine_vectorized.py for the final pose residual
and depth excursions). A saturated maximum's joint is a tie and is reported
apart. Exit 0 when every cell agrees, 1 otherwise (the differing cells listed).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections import Counter

ABS = {"final_translation_mm": 1e-9, "final_rotation_deg": 1e-9, "final_error_norm": 1e-15, "retreat_mm": 1e-9,
       "advance_mm": 1e-9, "max_qdot_cmd": 1e-15, "max_qdot_cmd_signed": 1e-15, "peak_energy_cmd": 1e-30,
       "peak_energy": 1e-30, "max_qdot_applied": 1e-15}
#: Laws for which an exact 180 deg pure rotation is an equilibrium that round-off decides (the
#: executors name these episodes; see spjctl.experiments.executors.vectorized.equilibrium_note).
EQUILIBRIUM_LAWS = {"esm", "mjp", "jpc_current", "jpc_desired", "mesm"}


def at_equilibrium(row: dict[str, str]) -> bool:
    roll = _num(row.get("scenario.roll_deg") or row.get("x") or "")
    tilt = _num(row.get("scenario.tilt_deg") or "0") or 0.0
    return row.get("law") in EQUILIBRIUM_LAWS and roll is not None and abs(roll) % 360 == 180.0 and tilt == 0.0


def _num(v: str) -> float | None:
    try:
        return float(v)
    except ValueError:
        return None


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--rel", type=float, default=1e-9)
    ap.add_argument("--limit", type=int, default=20)
    args = ap.parse_args()
    with open(args.a, newline="") as fa, open(args.b, newline="") as fb:
        ra, rb = list(csv.DictReader(fa)), list(csv.DictReader(fb))
    if [r["id"] for r in ra] != [r["id"] for r in rb]:
        print("the files hold different episodes")
        return 1
    skip = {"log"}
    cells = diff = ties = eq = 0
    by_col: Counter[str] = Counter()
    shown = 0
    for x, y in zip(ra, rb, strict=True):
        for col in x:
            if col in skip:
                continue
            cells += 1
            u, v = x[col], y.get(col, "")
            if u == v:
                continue
            if at_equilibrium(x):
                eq += 1
                continue
            if col == "detail" and u.startswith("|e|_2 = ") and v.startswith("|e|_2 = "):
                u, v, col = u[8:], v[8:], "final_error_norm"  # the converged |e|_2, as printed
            fu, fv = _num(u), _num(v)
            if fu is not None and fv is not None and (fu == fv or (math.isfinite(fu) and math.isfinite(fv) and abs(
                    fu - fv) <= args.rel * max(abs(fu), abs(fv)) + ABS.get(col, 0.0))):
                continue
            if col == "max_qdot_applied_joint" and abs(float(x["max_qdot_applied"]) - 0.7) < 1e-9:
                ties += 1  # the saturation limit reached on several steps/joints
                continue
            if col.endswith("_joint") and abs(float(x[col.replace("_joint", "")] or 0.0)) < 1e-15:
                ties += 1  # the joint of a round-off zero (start = goal)
                continue
            diff += 1
            by_col[col] += 1
            if shown < args.limit:
                print(f"{x['id']}: {col}: {u} vs {v}")
                shown += 1
    print(f"{len(ra)} rows, {cells} cells: {cells - diff - ties - eq} agree, {ties} joint ties, {eq} in episodes "
          f"started at an exact equilibrium (round-off decides), {diff} differ"
          + (f" ({', '.join(f'{c} {n}' for c, n in by_col.most_common())})" if diff else ""))
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
