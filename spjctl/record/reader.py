"""Tolerant reading of run logs, and recovery of damaged ones.

:func:`read_log` walks the file record by record, decompresses each chunk on its own and
keeps going past a damaged chunk, so a truncated file, a file without a summary or one with
a flipped byte still yields every complete chunk. Problems are collected as one-line strings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import orjson
from mcap.records import Channel, Chunk, Footer, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from spjctl import __version__
from spjctl.record.schemas import MAGIC, SCHEMA_VERSION, SCHEMAS, T_EVENT, _dumps, restore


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
            if b'"unset"' in r.data:  # version 2: values JSON cannot carry were left out
                restore(msg)
        except (orjson.JSONDecodeError, AttributeError, TypeError):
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
