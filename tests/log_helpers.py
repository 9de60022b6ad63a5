"""Reading and rewriting MCAP logs with the mcap library alone (not spjctl's reader).

The tests that check what spjctl's reader, ``recover`` and ``replay`` make of a damaged or
edited log need an independent account of what is in the file: these helpers give it
from the file's bytes and the official mcap reader/writer, so they also survive a rewrite
of spjctl's recording code.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import Writer


@dataclass
class ChunkInfo:
    start: int  # byte offset of the chunk record
    end: int  # byte offset just past it
    message_start_time: int
    message_end_time: int
    messages: list[tuple[str, int, dict[str, Any]]]  # (topic, log_time, decoded JSON)

    def count(self, topic: str) -> int:
        return sum(1 for t, _, _ in self.messages if t == topic)


def chunks(path: Path) -> list[ChunkInfo]:
    """Every chunk of a finalized log, in file order, with its decoded messages."""
    raw = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None, f"{path}: no summary"
    topics = {c.id: c.topic for c in summary.channels.values()}
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        start, end = ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length
        chunk = next(StreamReader(io.BytesIO(raw[start:end]), skip_magic=True, emit_chunks=True).records)
        assert isinstance(chunk, Chunk)
        msgs = []
        for r in breakup_chunk(chunk, validate_crc=True):
            if isinstance(r, Channel):
                topics[r.id] = r.topic
            elif isinstance(r, Message):
                msgs.append((topics[r.channel_id], r.log_time, orjson.loads(r.data)))
        out.append(ChunkInfo(start, end, ci.message_start_time, ci.message_end_time, msgs))
    return out


def rewrite(src: Path, dst: Path, edit: Callable[[str, dict[str, Any]], dict[str, Any]]) -> None:
    """Copy ``src`` to ``dst`` message by message through ``edit(topic, msg) -> msg``,
    keeping schemas, channels, metadata and times (the official writer)."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        rows = list(reader.iter_messages(log_time_order=False))
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start()
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for name, meta in metadata:
            w.add_metadata(name, meta)
        for schema, channel, msg in rows:
            if schema is not None and schema.id not in schema_ids:
                schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schema_ids.get(channel.schema_id, 0)
                )
            data = orjson.dumps(edit(channel.topic, orjson.loads(msg.data)))
            w.add_message(channel_ids[channel.id], msg.log_time, data, msg.publish_time, msg.sequence)
        w.finish()


def messages(path: Path, topic: str) -> list[dict[str, Any]]:
    """Every message of ``topic`` in a finalized log, in file order (the official reader)."""
    with open(path, "rb") as f:
        return [orjson.loads(m.data) for _, _, m in make_reader(f).iter_messages([topic], log_time_order=False)]
