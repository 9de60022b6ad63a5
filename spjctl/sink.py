"""What the loop writes to: a sink of iteration records and events.

The loop knows nothing of MCAP; :mod:`spjctl.record` implements this
protocol. ``NullSink`` records nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from spjctl.driver import Observation
from spjctl.step import ControlOutput


@dataclass
class IterationRecord:
    k: int
    obs: Observation
    eJe: np.ndarray | None
    out: ControlOutput | None  # None when the step held (invalid features)
    applied: np.ndarray


class Sink(Protocol):
    def iteration(self, rec: IterationRecord) -> None: ...

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None: ...


class NullSink:
    def iteration(self, rec: IterationRecord) -> None:
        pass

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        pass


class RecordError(Exception):
    """The sink cannot record any more (disk full, writer gone, file deleted): the run must
    stop, with reason ``record_failed``; a run that cannot be recorded does not go on."""
