"""MCAP recording and tolerant reading of run logs (an edge of the system).

Writing: :class:`McapRecorder` is a :class:`spjctl.sink.Sink`. Messages are
JSON (orjson: float64 values round-trip exactly) with a ``jsonschema`` per
topic, times in integer ns of the driver's clock. Topics are documented in
``docs/LOG_FORMAT.md``. The writer flushes (closes its open chunk) at least
every ``record.flush_period_s`` of wall time, so a ``kill -9`` loses at most
that much; ``close()`` finalizes the file on every other exit.

Reading: :func:`read_log` walks the file record by record, decompresses each
chunk on its own and keeps going past a damaged chunk, so a truncated file, a
file without a summary or one with a flipped byte still yields every complete
chunk. Problems are collected as one-line strings.
"""

from __future__ import annotations

import base64
import math
import platform
import time
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.records import Channel, Chunk, Footer, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from spjctl import __version__
from spjctl.config import RunConfig, config_to_dict
from spjctl.driver import DriverInfo
from spjctl.geometry import quaternion_from_matrix
from spjctl.mcap_writer import LeanMcapWriter
from spjctl.sink import IterationRecord

SCHEMA_VERSION = 1
MAGIC = b"\x89MCAP0\r\n"

T_OBS, T_CTRL, T_CMD, T_EVENT, T_TF, T_IMAGE = (
    "/spjctl/observation",
    "/spjctl/controller",
    "/spjctl/command",
    "/spjctl/events",
    "/tf",
    "/camera/image",
)

_num_array = {"type": "array", "items": {"type": ["number", "null"]}}
_time = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}

SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    T_OBS: (
        "spjctl.Observation",
        {
            "type": "object",
            "properties": {
                "k": {"type": "integer"},
                "t": {"type": "number"},
                "q": _num_array,
                "s": {**_num_array, "description": "normalized (x, y) per point, flattened"},
                "Z": _num_array,
                "cMo": {"type": ["array", "null"], "description": "pose estimate, 4x4 row-major"},
                "valid": {"type": "boolean"},
                "reason": {"type": "string"},
                "eJe": {"type": ["array", "null"], "description": "6 x n row-major"},
                "cMo_true": {"type": ["array", "null"]},
            },
        },
    ),
    T_CTRL: (
        "spjctl.ControllerState",
        {
            "type": "object",
            "properties": {
                "k": {"type": "integer"},
                "t": {"type": "number"},
                "law": {"type": "string"},
                "sigma": {"type": "integer", "description": "1 full law, 2 roll-first mode, 0 no switching"},
                "mode": {"type": "string"},
                "lam": {"type": ["number", "null"]},
                "delta_deg": {"type": ["number", "null"]},
                "err_norm": {"type": ["number", "null"]},
                "err_inf": {"type": ["number", "null"]},
                "cond": {"type": ["number", "null"]},
                "rank": {"type": "integer"},
                "tie_break": {"type": "boolean"},
                "held": {"type": "boolean"},
            },
        },
    ),
    T_CMD: (
        "spjctl.Command",
        {
            "type": "object",
            "properties": {
                "k": {"type": "integer"},
                "t": {"type": "number"},
                "qdot_cmd": _num_array,
                "qdot_applied": _num_array,
            },
        },
    ),
    T_EVENT: (
        "spjctl.Event",
        {
            "type": "object",
            "properties": {
                "t": {"type": ["number", "null"]},
                "kind": {"type": "string", "description": "mode_switch | safety_stop | end | ..."},
                "data": {"type": "object"},
            },
        },
    ),
    T_TF: (
        "foxglove.FrameTransforms",
        {
            "type": "object",
            "properties": {
                "transforms": {
                    "type": "array",
                    "items": {
                        "type": "object",
                        "properties": {
                            "timestamp": _time,
                            "parent_frame_id": {"type": "string"},
                            "child_frame_id": {"type": "string"},
                            "translation": {
                                "type": "object",
                                "properties": {k: {"type": "number"} for k in "xyz"},
                            },
                            "rotation": {
                                "type": "object",
                                "properties": {k: {"type": "number"} for k in "xyzw"},
                            },
                        },
                    },
                }
            },
        },
    ),
    T_IMAGE: (
        "foxglove.CompressedImage",
        {
            "type": "object",
            "properties": {
                "timestamp": _time,
                "frame_id": {"type": "string"},
                "data": {"type": "string", "contentEncoding": "base64"},
                "format": {"type": "string"},
            },
        },
    ),
}


def _dumps(obj: Any) -> bytes:
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)


def _ns(t: float) -> int:
    return int(round(t * 1e9)) if math.isfinite(t) else 0


def versions() -> dict[str, str]:
    """Versions of what shaped the numbers in a log."""
    out = {"spjctl": __version__, "python": platform.python_version(), "numpy": np.__version__}
    for pkg in ("mcap", "pybullet", "opencv-python-headless", "pydantic"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:  # pragma: no cover
            out[pkg] = "unknown"
    return out


def _tf(ns: int, parent: str, child: str, M: np.ndarray) -> dict[str, Any]:
    qx, qy, qz, qw = quaternion_from_matrix(M[:3, :3])
    return {
        "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": float(M[0, 3]), "y": float(M[1, 3]), "z": float(M[2, 3])},
        "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
    }


def _flat(a: np.ndarray | None) -> Any:
    # ravel() is a view of a contiguous array and a copy otherwise: orjson needs C order.
    return None if a is None else a.ravel()


class McapRecorder:
    """Sink that writes one run to an MCAP file; a context manager that always finalizes."""

    def __init__(self, path: str | Path, cfg: RunConfig, info: DriverInfo) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        # The lean writer (spjctl.mcap_writer): mcap's Writer.add_message alone cost
        # ~21 us per iteration, over the recorder's 10 % budget; the file is the same format.
        self._w = LeanMcapWriter(self._f, chunk_size=256 * 1024, library=f"spjctl {__version__}")
        self.law = cfg.controller.law
        self.flush_period = cfg.record.flush_period_s
        self.image_every = cfg.record.image_every
        self._ch: dict[str, int] = {}
        for topic, (name, schema) in SCHEMAS.items():
            sid = self._w.register_schema(name=name, encoding="jsonschema", data=_dumps(schema))
            self._ch[topic] = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._seq: dict[str, int] = dict.fromkeys(SCHEMAS, 0)
        self._w.add_metadata(
            "spjctl",
            {
                "schema_version": str(SCHEMA_VERSION),
                "config": orjson.dumps(config_to_dict(cfg)).decode(),
                "seed": str(cfg.seed),
                "driver": cfg.driver,
                "versions": orjson.dumps(versions()).decode(),
            },
        )
        self._w.add_metadata(
            "driver_info",
            {
                "name": info.name,
                "n_joints": str(info.n_joints),
                "eMc": _dumps(_flat(info.eMc)).decode(),
                "q_min": _dumps(info.q_min).decode(),
                "q_max": _dumps(info.q_max).decode(),
                "qdot_max": _dumps(info.qdot_max).decode(),
                "roll_joint": str(info.roll_joint),
            },
        )
        self._w.flush()
        self._last_flush = time.monotonic()
        self._t = 0.0
        self._closed = False
        self._target_M: np.ndarray | None = None
        self._pending: list[IterationRecord] = []

    # -- Sink -------------------------------------------------------------
    def _add(self, topic: str, ns: int, payload: bytes) -> None:
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        self._w.add_message(self._ch[topic], log_time=ns, data=payload, publish_time=ns, sequence=seq)

    def iteration(self, rec: IterationRecord) -> None:
        """Queue one iteration; it is encoded and written at the next drain.

        Encoding in bulk, at most every ``record.flush_period_s`` (or 256
        iterations), costs less than half of encoding each iteration between
        the simulator's and the solver's calls (measured: the per-iteration
        path cost ~50 us inside the loop against ~18 us in isolation). The
        records hold the loop's own arrays, which the loop never mutates.
        """
        self._t = rec.obs.t
        self._pending.append(rec)
        if rec.obs.image is not None:
            self._drain()  # frames are large: do not hold them
        if len(self._pending) >= 256 or time.monotonic() - self._last_flush >= self.flush_period:
            self._drain()
            self._w.flush()
            self._last_flush = time.monotonic()

    def _drain(self) -> None:
        pending, self._pending = self._pending, []
        for rec in pending:
            self._encode(rec)

    def _encode(self, rec: IterationRecord) -> None:
        obs, out, t = rec.obs, rec.out, rec.obs.t
        ns = _ns(t)
        self._add(
            T_OBS,
            ns,
            _dumps(
                {
                    "k": rec.k,
                    "t": t,
                    "q": _flat(obs.q),
                    "s": _flat(obs.s),
                    "Z": _flat(obs.Z),
                    "cMo": _flat(obs.cMo),
                    "valid": obs.valid,
                    "reason": obs.reason,
                    "eJe": _flat(rec.eJe),
                    "cMo_true": _flat(obs.cMo_true),
                }
            ),
        )
        if out is None:
            ctrl: dict[str, Any] = {"k": rec.k, "t": t, "law": self.law, "held": True}
            cmd = np.zeros_like(rec.applied)
        else:
            ctrl = {
                "k": rec.k,
                "t": t,
                "law": self.law,
                "sigma": out.sigma,
                "mode": out.mode,
                "lam": out.lam,
                "delta_deg": math.degrees(out.delta),
                "err_norm": out.err_norm,
                "err_inf": out.err_inf,
                "cond": out.cond,
                "rank": out.rank,
                "tie_break": out.tie_break,
                "held": False,
            }
            cmd = out.qdot
        self._add(T_CTRL, ns, _dumps(ctrl))
        self._add(T_CMD, ns, _dumps({"k": rec.k, "t": t, "qdot_cmd": _flat(cmd), "qdot_applied": _flat(rec.applied)}))
        if obs.fMc_true is not None:
            tfs = [_tf(ns, "world", "camera", obs.fMc_true)]
            if obs.fMo_true is not None and obs.fMo_true is not self._target_M:
                # The target does not move: its transform goes out once (and again if it
                # ever changes); Foxglove keeps the latest transform of each frame.
                self._target_M = obs.fMo_true
                tfs.append(_tf(ns, "world", "target", obs.fMo_true))
            self._add(T_TF, ns, _dumps({"transforms": tfs}))
        if obs.image is not None and self.image_every and rec.k % self.image_every == 0:
            self.image(t, obs.image, obs.corners_px)

    def image(self, t: float, gray: np.ndarray, corners_px: np.ndarray | None = None) -> None:
        import cv2

        img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR) if gray.ndim == 2 else gray.copy()
        if corners_px is not None:
            for i, (u, v) in enumerate(corners_px):
                cv2.circle(img, (int(round(u)), int(round(v))), 4, (0, 0, 255), -1)
                cv2.putText(img, str(i), (int(u) + 5, int(v) - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 255))
        ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            return
        ns = _ns(t)
        msg = {
            "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
            "frame_id": "camera",
            "data": base64.b64encode(jpg.tobytes()).decode(),
            "format": "jpeg",
        }
        self._add(T_IMAGE, ns, _dumps(msg))

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        self._drain()  # keep the file in time order
        t = t if math.isfinite(t) else self._t
        self._add(T_EVENT, _ns(t), _dumps({"t": t, "kind": kind, "data": data}))
        if kind == "safety_stop":  # the arm was stopped: make the reason durable at once
            self._w.flush()
            self._last_flush = time.monotonic()

    # -- lifetime ---------------------------------------------------------
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._drain()
            self._w.finish()
        finally:
            self._f.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------
# Reading


class LogError(Exception):
    """A log that cannot be used at all (not MCAP, unreadable)."""


@dataclass
class LogData:
    path: Path
    messages: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    log_times: dict[str, list[int]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False  # the file reached its footer
    problems: list[str] = field(default_factory=list)
    chunks_ok: int = 0
    chunks_bad: int = 0

    @property
    def schema_version(self) -> int | None:
        v = self.metadata.get("spjctl", {}).get("schema_version")
        return int(v) if v is not None and v.isdigit() else None

    @property
    def config(self) -> dict[str, Any]:
        meta = self.metadata.get("spjctl")
        if meta is None or "config" not in meta:
            raise LogError(f"{self.path}: no spjctl metadata (config) in this log")
        return orjson.loads(meta["config"])

    def topic(self, name: str) -> list[dict[str, Any]]:
        return self.messages.get(name, [])

    def end_event(self) -> dict[str, Any] | None:
        ends = [e for e in self.topic(T_EVENT) if e.get("kind") == "end"]
        return ends[-1] if ends else None

    def check_version(self) -> str | None:
        v = self.schema_version
        if v is None:
            return f"{self.path}: no spjctl schema version in the metadata"
        if v > SCHEMA_VERSION:
            return (
                f"{self.path}: written with log schema version {v}; this spjctl "
                f"{__version__} reads versions up to {SCHEMA_VERSION} (upgrade spjctl)"
            )
        return None


def read_log(path: str | Path, topics: set[str] | None = None) -> LogData:
    """Read every complete record of an MCAP file, tolerating damage.

    Raises :class:`LogError` only when the file is unreadable or not MCAP.
    """
    p = Path(path)
    try:
        f = open(p, "rb")
    except OSError as exc:
        raise LogError(f"{p}: cannot open: {exc.strerror}") from None
    with f:
        if f.read(len(MAGIC)) != MAGIC:
            raise LogError(f"{p}: not an MCAP file (bad magic bytes)")
        f.seek(0)
        data = LogData(p)
        channels: dict[int, str] = {}
        raw: list[Message] = []  # decoded at the end: a channel may be defined only in the summary
        reader = StreamReader(f, emit_chunks=True, record_size_limit=1 << 30)
        records = reader.records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except Exception as exc:  # truncated tail: EndOfFile, struct.error, length limits, ...
                data.problems.append(
                    f"{p}: file ends inside a record near byte {f.tell()} ({type(exc).__name__}); "
                    f"kept {data.chunks_ok} complete chunk(s)"
                )
                break
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as exc:
                    data.chunks_bad += 1
                    data.problems.append(
                        f"{p}: damaged chunk (log time {rec.message_start_time}-{rec.message_end_time} ns) "
                        f"skipped: {type(exc).__name__}: {exc}"
                    )
                    continue
                data.chunks_ok += 1
                for r in inner:
                    _take(r, data, channels, raw)
            elif isinstance(rec, Footer):
                data.complete = True
            else:
                _take(rec, data, channels, raw)
        if not data.complete and not data.problems:
            data.problems.append(f"{p}: file was not finalized (no footer)")
    _decode(raw, data, channels, topics)
    return data


def _take(r: Any, data: LogData, channels: dict[int, str], raw: list[Message]) -> None:
    if isinstance(r, Channel):
        channels[r.id] = r.topic
    elif isinstance(r, Message):
        raw.append(r)
    elif isinstance(r, Metadata):
        data.metadata[r.name] = dict(r.metadata)


def _decode(raw: list[Message], data: LogData, channels: dict[int, str], topics: set[str] | None) -> None:
    orphans = 0
    for r in raw:
        topic = channels.get(r.channel_id)
        if topic is None:
            orphans += 1
            continue
        if topics is not None and topic not in topics:
            continue
        try:
            msg = orjson.loads(r.data)
        except orjson.JSONDecodeError:
            data.problems.append(f"{data.path}: undecodable message on {topic} at {r.log_time} ns")
            continue
        data.messages.setdefault(topic, []).append(msg)
        data.log_times.setdefault(topic, []).append(r.log_time)
    if orphans:
        data.problems.append(f"{data.path}: {orphans} message(s) on channels whose definition was lost")


def recover(src: str | Path, dst: str | Path) -> LogData:
    """Rewrite every complete record of ``src`` into a finalized MCAP ``dst``."""
    data = read_log(src)
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library=f"spjctl {__version__} (recovered)")
        ch: dict[str, int] = {}
        for topic, (name, schema) in SCHEMAS.items():
            sid = w.register_schema(name=name, encoding="jsonschema", data=_dumps(schema))
            ch[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for name, meta in data.metadata.items():
            w.add_metadata(name, meta)
        merged = []
        for topic, msgs in data.messages.items():
            if topic not in ch:
                continue
            for i, (m, t) in enumerate(zip(msgs, data.log_times[topic], strict=True)):
                merged.append((t, topic, i, m))
        merged.sort(key=lambda x: (x[0], list(SCHEMAS).index(x[1]), x[2]))
        for t, topic, i, m in merged:
            w.add_message(ch[topic], log_time=t, data=_dumps(m), publish_time=t, sequence=i)
        w.finish()
    return data
