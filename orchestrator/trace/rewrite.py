"""A new trace from an old one's records: what `cosim repair` and `cosim filter` share.

Every record that passes the reader's checks (`orchestrator.trace.reader`) is
copied as it was: schemas, channels (their metadata, so foreign channels stay
marked), metadata records in their place among the messages, and each kept
message with its log and publish times and sequence number; the same chunk
compression and chunk size. mcap's Writer adds the summary, the indexes and
the footer. The file is written under a temporary name and renamed at the end,
so an interrupted rewrite never leaves an unfinished file at the target.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.records import Chunk, Header, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from orchestrator.errors import empty_selection
from orchestrator.outputs import open_output
from orchestrator.trace.contract import CHUNK_SIZE, DATA_CRC, INDEXES
from orchestrator.trace.reader import READ_ERRORS, TraceContents, iter_records
from orchestrator.trace.writer import fresh

COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}
Keep = Callable[[str, Message], bool]


@dataclass
class Rewritten:
    messages: int  # written
    schemas: int
    channels: int
    metadata: int
    compression: str
    source: TraceContents  # what reading the source found: cut short, damage, skipped


def source_format(path: Path) -> tuple[str, str, str]:
    """(profile, library) of the file's Header and the compression of its first chunk
    (defaults where unreadable: "", "cosim", "zstd")."""
    profile, library, compression = "", "cosim", "zstd"
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream, emit_chunks=True).records:
                if isinstance(record, Header):
                    profile, library = record.profile, record.library
                elif isinstance(record, Chunk):
                    if record.compression in COMPRESSIONS:
                        compression = record.compression
                    break
        except READ_ERRORS:
            pass
    return profile, library, compression


class _Copy:
    """The target's Writer, with the source's schemas and channels registered on first use."""

    def __init__(self, out: Any, header: tuple[str, str, str], contents: TraceContents) -> None:
        profile, library, compression = header
        self.writer = Writer(out, chunk_size=CHUNK_SIZE, compression=COMPRESSIONS[compression],
                             index_types=INDEXES, enable_data_crcs=DATA_CRC)
        self.writer.start(profile=profile, library=library)
        self.contents = contents
        self.schema_ids: dict[int, int] = {0: 0}
        self.channel_ids: dict[int, int] = {}
        self.metadata = 0
        self.messages = 0

    def flush_metadata(self) -> None:
        """The metadata records read since the last message, in their place."""
        for record in self.contents.metadata_records[self.metadata:]:
            self.writer.add_metadata(record.name, record.metadata)
        self.metadata = len(self.contents.metadata_records)

    def message(self, record: Message) -> None:
        self.flush_metadata()
        channel_id = self.channel_ids.get(record.channel_id)
        if channel_id is None:
            channel = self.contents.channels[record.channel_id]
            schema_id = self.schema_ids.get(channel.schema_id)
            if schema_id is None:
                schema = self.contents.schemas.get(channel.schema_id)
                schema_id = 0 if schema is None else self.writer.register_schema(
                    schema.name, schema.encoding, schema.data)
                self.schema_ids[channel.schema_id] = schema_id
            channel_id = self.channel_ids[record.channel_id] = self.writer.register_channel(
                channel.topic, channel.message_encoding, schema_id, channel.metadata)
        self.writer.add_message(channel_id, record.log_time, record.data, record.publish_time,
                                record.sequence)
        self.messages += 1


def rewrite(source: Path, target: Path, keep: Keep | None = None,
            extra_metadata: Callable[[int], dict[str, dict[str, str]]] | None = None) -> Rewritten:
    """Copy `source` to `target`, the messages `keep` accepts (all by default); then the
    records `extra_metadata(messages written)` returns. UsageError, and `target` left
    as it was, if `keep` accepts none."""
    header = source_format(source)
    contents = TraceContents()
    partial = target.with_name(f".{target.name}.partial")
    try:
        with open_output(fresh(partial)) as out:  # made afresh, no symlink followed
            copy = _Copy(out, header, contents)
            for topic, record in iter_records(source, contents, include_foreign=True):
                if keep is None or keep(topic, record):
                    copy.message(record)
            if keep is not None and copy.messages == 0:
                raise empty_selection(f"{source}: no message matches the selection; nothing written",
                                      contents.damage_note())
            copy.flush_metadata()
            for name, value in (extra_metadata(copy.messages) if extra_metadata else {}).items():
                copy.writer.add_metadata(name, value)
                copy.metadata += 1
            copy.writer.finish()
        os.replace(partial, target)
    except OSError as exc:
        if exc.filename is None:  # a write to the open file: name it (disk full, say)
            raise OSError(exc.errno, exc.strerror, str(target)) from exc
        raise
    finally:
        partial.unlink(missing_ok=True)
    return Rewritten(copy.messages, len(copy.schema_ids) - 1, len(copy.channel_ids),
                     copy.metadata, header[2], contents)
