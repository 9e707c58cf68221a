"""`cosim repair`: rewrite a trace cut short as a valid, indexed MCAP.

Everything up to the last complete record is kept: the same schemas,
channels, metadata and messages (log/publish times, sequence numbers), the
same chunk compression and chunk size; the mcap Writer adds the summary,
the indexes and the footer.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from orchestrator.trace.contract import CHUNK_SIZE, INDEXES

READ_ERRORS = (McapError, EOFError, ValueError, KeyError, OSError, struct.error)


@dataclass
class RepairResult:
    messages: int
    schemas: int
    channels: int
    metadata: int
    truncated: bool
    error: str | None
    compression: str


def chunk_compression(path: Path) -> str:
    """The compression of the file's first chunk ("" if none or unreadable)."""
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    return record.compression
        except READ_ERRORS:
            pass
    return ""


def repair(source: Path, target: Path) -> RepairResult:
    compression = chunk_compression(source) or "zstd"
    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}
    if compression not in kinds:
        compression = "zstd"
    schema_ids: dict[int, int] = {0: 0}
    channel_ids: dict[int, int] = {}
    counts = {"messages": 0, "metadata": 0}
    error = None
    with open(source, "rb") as src, open(target, "wb") as out:
        writer: Writer | None = None
        reader = StreamReader(src, emit_chunks=False)
        try:
            for record in reader.records:
                if isinstance(record, Header):
                    writer = Writer(out, chunk_size=CHUNK_SIZE, compression=kinds[compression],
                                    index_types=INDEXES)
                    writer.start(profile=record.profile, library=record.library)
                elif writer is None:
                    continue
                elif isinstance(record, Schema):
                    if record.id not in schema_ids:
                        schema_ids[record.id] = writer.register_schema(
                            record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    if record.id not in channel_ids:
                        channel_ids[record.id] = writer.register_channel(
                            record.topic, record.message_encoding,
                            schema_ids.get(record.schema_id, 0), record.metadata)
                elif isinstance(record, Message):
                    writer.add_message(channel_ids[record.channel_id], record.log_time,
                                       record.data, record.publish_time, record.sequence)
                    counts["messages"] += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, record.metadata)
                    counts["metadata"] += 1
        except READ_ERRORS as exc:
            error = f"{type(exc).__name__}: {exc}"
        if writer is None:
            raise ValueError(f"{source}: no MCAP header found")
        writer.finish()
    return RepairResult(counts["messages"], len(schema_ids) - 1, len(channel_ids),
                        counts["metadata"], error is not None, error, compression)
