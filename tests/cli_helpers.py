"""Running the real `spjctl` command from tests, and reading its one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parent.parent


def spjctl(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "spjctl", *args], capture_output=True, text=True, cwd=cwd or ROOT, timeout=120
    )


def one_line(stderr: str) -> str:
    """The only non-empty line of ``stderr`` (fails if there are more)."""
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    return lines[0]
