"""A lean MCAP writer for the recording hot path.

Why not ``mcap.writer.Writer``: its ``add_message`` costs ~5 us in Python
(a Message dataclass, statistics, a per-record RecordBuilder round trip of six
``struct.pack`` calls); at four messages per iteration that alone was ~21 us
of a ~33 us recorder, against a ~220 us loop iteration (measured, see
docs/BENCHMARKS.md), and recording must stay under 10 %. Here a message is one
``struct.pack`` into the open chunk's bytearray plus an index append.

Only the message/chunk path is written by hand. Every other record (header,
schema, channel, metadata, chunk, message index, statistics, summary offsets,
footer) is serialized by the ``mcap`` package's own record classes, and the
file layout mirrors ``mcap.writer.Writer`` (chunked, zstd, message indexes,
repeated schemas/channels in the summary, summary CRC). Tests read every file
back with the official seeking reader.
"""

from __future__ import annotations

import struct
import zlib
from typing import IO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
_MSG = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MSG_FIXED = 2 + 4 + 8 + 8


class LeanMcapWriter:
    """Chunked MCAP writer: ``register_*``, ``add_metadata``, ``add_message``, ``flush``, ``finish``."""

    def __init__(self, stream: IO[bytes], chunk_size: int = 256 * 1024, library: str = "spjctl") -> None:
        self._out = stream
        self._chunk_size = chunk_size
        # zstd level 1: 2x faster than the default level 3 on these JSON chunks (0.98 vs
        # 1.89 ms per 480 KB, measured) for 10 % more bytes; still ~4x smaller than raw.
        self._zstd = zstandard.ZstdCompressor(level=1)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._n_messages = 0
        self._t_min = 0
        self._t_max = 0
        self._pos = 0
        self._new_chunk()
        self._write(MAGIC)
        self._record(Header(profile="", library=library))

    # -- low level ------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._out.write(data)
        self._pos += len(data)

    def _record(self, rec: object) -> int:
        """Serialize one mcap record at the current position; returns its length."""
        b = RecordBuilder()
        rec.write(b)  # type: ignore[attr-defined]
        data = b.end()
        self._write(data)
        return len(data)

    def _new_chunk(self) -> None:
        self._buf = bytearray()
        self._index: dict[int, list[tuple[int, int]]] = {}
        self._c_min = 0
        self._c_max = 0

    # -- API ------------------------------------------------------------------
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        s = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(s)
        self._record(s)
        return s.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        c = Channel(
            id=len(self._channels), topic=topic, message_encoding=message_encoding, schema_id=schema_id, metadata={}
        )
        self._channels.append(c)
        self._counts[c.id] = 0
        self._record(c)
        return c.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._pos
        length = self._record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        buf = self._buf
        if not buf:
            self._c_min = self._c_max = log_time
        elif log_time < self._c_min:
            self._c_min = log_time
        elif log_time > self._c_max:
            self._c_max = log_time
        idx = self._index.get(channel_id)
        if idx is None:
            idx = self._index[channel_id] = []
        idx.append((log_time, len(buf)))
        buf += _MSG.pack(Opcode.MESSAGE, _MSG_FIXED + len(data), channel_id, sequence, log_time, publish_time)
        buf += data
        self._counts[channel_id] += 1
        if len(buf) >= self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        raw = bytes(self._buf)
        if not raw:
            return
        n = sum(len(v) for v in self._index.values())
        if self._n_messages == 0:
            self._t_min, self._t_max = self._c_min, self._c_max
        else:
            self._t_min, self._t_max = min(self._t_min, self._c_min), max(self._t_max, self._c_max)
        self._n_messages += n
        packed = self._zstd.compress(raw)
        start = self._pos
        length = self._record(
            Chunk(
                compression="zstd",
                data=packed,
                message_start_time=self._c_min,
                message_end_time=self._c_max,
                uncompressed_crc=zlib.crc32(raw),
                uncompressed_size=len(raw),
            )
        )
        offsets: dict[int, int] = {}
        index_start = self._pos
        for ch, records in self._index.items():
            offsets[ch] = self._pos
            # MessageIndex record, packed in one call (the mcap class packs 2 fields per entry).
            n_bytes = 16 * len(records)
            flat = [v for rec in records for v in rec]
            self._write(
                struct.pack(f"<BQHI{2 * len(records)}Q", Opcode.MESSAGE_INDEX, 2 + 4 + n_bytes, ch, n_bytes, *flat)
            )
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=self._c_min,
                message_end_time=self._c_max,
                chunk_start_offset=start,
                chunk_length=length,
                message_index_offsets=offsets,
                message_index_length=self._pos - index_start,
                compression="zstd",
                compressed_size=len(packed),
                uncompressed_size=len(raw),
            )
        )
        self._new_chunk()

    def flush(self) -> None:
        """Close the open chunk and push everything to the OS: a crash now loses nothing before this."""
        self._finish_chunk()
        self._out.flush()

    def finish(self) -> None:
        self._finish_chunk()
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._pos
        b = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list) -> None:
            start = b.count
            for r in records:
                r.write(b)
            if records:
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                             group_length=b.count - start))

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        stats = Statistics(
            message_count=self._n_messages,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_min,
            message_end_time=self._t_max,
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + b.count
        for o in offsets:
            o.write(b)
        summary = b.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, offset_start), crc)
        self._write(summary)
        self._record(Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc))
        self._write(MAGIC)
        self._out.flush()
