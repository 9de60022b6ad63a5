"""MCAP recording and tolerant reading of run logs (an edge of the system).

- :mod:`spjctl.record.schemas`: topics, JSON schemas, schema version;
- :mod:`spjctl.record.writer`: encoding rows into MCAP (inline, or in the writer process);
- :mod:`spjctl.record.process`: the writer process (fork, rings, its serving loop);
- :mod:`spjctl.record.recorder`: :class:`McapRecorder`, the loop's sink;
- :mod:`spjctl.record.reader`: :func:`read_log` and :func:`recover`.
"""

from spjctl.record.reader import LogData, LogError, PartialLogError, RecoverReport, read_log, recover
from spjctl.record.recorder import McapRecorder
from spjctl.record.schemas import (
    MAGIC,
    SCHEMA_VERSION,
    SCHEMAS,
    T_ANNOT,
    T_CALIB,
    T_CMD,
    T_CTRL,
    T_EVENT,
    T_IMAGE,
    T_LOG,
    T_OBS,
    T_SCENE,
    T_TF,
    T_URDF,
    versions,
)

__all__ = [
    "MAGIC",
    "SCHEMAS",
    "SCHEMA_VERSION",
    "T_ANNOT",
    "T_CALIB",
    "T_CMD",
    "T_CTRL",
    "T_EVENT",
    "T_IMAGE",
    "T_LOG",
    "T_OBS",
    "T_SCENE",
    "T_TF",
    "T_URDF",
    "LogData",
    "LogError",
    "McapRecorder",
    "PartialLogError",
    "RecoverReport",
    "read_log",
    "recover",
    "versions",
]
