"""A run to be killed (tests/test_hostile_logs.py, tools/kill_figures.py): ``python kill_child.py
PROGRESS LOG SET...`` runs one episode recording to LOG and appends ``k t monotonic`` to PROGRESS
after every iteration, so the killer knows how far the loop had got (not a test module)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from spjctl.config import load_config
from spjctl.episode import run_episode, terminate_as_interrupt


def main() -> None:
    progress, log, *sets = sys.argv[1:]
    fd = os.open(progress, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    def tick(k: int, _err: float) -> None:
        os.write(fd, f"{k} {k * cfg.loop.dt!r} {time.monotonic()!r}\n".encode())

    cfg = load_config(None, sets)
    try:
        with terminate_as_interrupt():
            result, _ = run_episode(cfg, Path(log), on_iteration=tick)
    except KeyboardInterrupt:
        sys.exit(130)
    print(result.reason, flush=True)


if __name__ == "__main__":
    main()
