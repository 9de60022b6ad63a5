"""Golden logs: small recorded runs under ``logs/golden/`` that regression tests replay.

Each golden log is recorded from ``configs/golden/<name>.yaml``. When a change
of behaviour is intended, re-record them deliberately with
``spjctl golden --rerecord`` and commit the new logs with the change that
explains them; ``spjctl golden`` (no flag) replays them all.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from spjctl.config import load_config
from spjctl.replay import ReplayReport, replay

ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = ROOT / "configs" / "golden"
LOG_DIR = ROOT / "logs" / "golden"

#: Cross-machine tolerance on recorded commands (rad/s). On the machine that wrote
#: a log replay is exact (0.0); another CPU's LAPACK kernels may differ in the last
#: bits of an SVD. A one-line change in a law moves commands by far more.
GOLDEN_TOLERANCE = 1e-9


@dataclass
class Golden:
    name: str
    config: Path
    log: Path


def goldens() -> list[Golden]:
    return [Golden(p.stem, p, LOG_DIR / f"{p.stem}.mcap") for p in sorted(CONFIG_DIR.glob("*.yaml"))]


def rerecord(g: Golden) -> str:
    from spjctl.episode import run_episode

    cfg = load_config(g.config)
    result, _ = run_episode(cfg, g.log, overwrite=True)
    return result.reason


def check(g: Golden, tolerance: float = GOLDEN_TOLERANCE, allow_partial: bool = False) -> ReplayReport:
    return replay(g.log, tolerance, allow_partial)
