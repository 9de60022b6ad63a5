"""kill -9 figures for issue 10.2: N kills at random times of a fast and of a real-time run;
the simulated and wall time each log lost (min / median / max).

    .venv/bin/python tools/kill_figures.py [N] [SEED]

The loop's process (tests/kill_child.py) appends ``k t monotonic`` after every iteration to a
progress file, so the killer knows how far it got; the log is read back once the writer
process has finalized it. Lost simulated time = (last k of the loop - last k in the log) x dt;
lost wall time = kill instant - when the log's last iteration ran.
"""

from __future__ import annotations

import random
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from test_hostile_logs import kill_and_measure


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    rng = random.Random(int(sys.argv[2]) if len(sys.argv) > 2 else 0)
    for mode, realtime in (("fast", False), ("real-time", True)):
        sims, walls, complete = [], [], 0
        for i in range(n):
            wait = rng.uniform(0.3, 4.0)
            with tempfile.TemporaryDirectory() as tmp:
                r = kill_and_measure(Path(tmp), realtime, wait)
            sims.append(r["lost_sim_s"])
            walls.append(r["lost_wall_s"])
            complete += r["data"].complete
            print(f"{mode} kill {i + 1}: after {wait:.2f} s, loop at k={r['k_loop']}, log to k={r['k_log']}, "
                  f"lost {r['lost_sim_s']:.2f} s simulated / {r['lost_wall_s']:.3f} s wall, "
                  f"finalized={r['data'].complete}", flush=True)
        print(f"{mode}: {n} kills, {complete} logs finalized; lost simulated time min/median/max "
              f"{min(sims):.2f} / {statistics.median(sims):.2f} / {max(sims):.2f} s; "
              f"lost wall time {min(walls):.3f} / {statistics.median(walls):.3f} / {max(walls):.3f} s")


if __name__ == "__main__":
    main()
