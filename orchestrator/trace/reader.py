"""Reading traces back: every record in file order, each checked, none believed blindly.

One walk over the file serves every trace tool. It frames the records itself
(opcode and length, the MCAP record layout) so that a record that fails its
check is skipped by its length and reading goes on with the next one:

- a chunk whose data does not decompress, declares more than a chunk of this
  project can hold, decompresses to more or less than it declares, or whose
  uncompressed CRC does not match, is *damaged* (`orchestrator.trace.chunks`):
  its byte range is noted (with the number of messages its message indexes say
  it held) and its messages are not read;
- the data section's CRC (in the Data End record) and the summary's CRC (in the
  Footer) catch a change outside the chunks;
- a file that ends before its footer is *cut short* (a recorder killed): read
  up to its last complete record.

Messages that do not fit their kind's schema and metadata records of the wrong
shape are skipped and counted, never used (`orchestrator.trace.contract`).
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)
from mcap.stream_reader import MAGIC_SIZE

from orchestrator.bus.codec import decode
from orchestrator.bus.topics import topic_kind
from orchestrator.trace.chunks import chunk_data, chunk_records
from orchestrator.trace.contract import FOREIGN, METADATA_TYPES, conforms

MAGIC = b"\x89MCAP0\r\n"
# What a damaged or forged record can raise while mcap parses or decompresses it
# (a CRC mismatch is mcap's CRCValidationError, a ValueError).
READ_ERRORS = (McapError, EOFError, ValueError, KeyError, IndexError, OSError, struct.error,
               zstandard.ZstdError, MemoryError, OverflowError)
_RECORDS: dict[int, type] = {Opcode.HEADER: Header, Opcode.SCHEMA: Schema,
                             Opcode.CHANNEL: Channel, Opcode.CHUNK: Chunk,
                             Opcode.MESSAGE_INDEX: MessageIndex, Opcode.METADATA: Metadata,
                             Opcode.DATA_END: DataEnd, Opcode.FOOTER: Footer}
_FOOTER_CHECKED = 16  # the Footer's summary_start and summary_offset_start, under its CRC


@dataclass
class Damage:
    """A stretch of the file that failed its check and was not read."""

    start: int  # [bytes] offset of the record's opcode
    end: int  # [bytes] one past its last byte
    record: str  # "chunk", "metadata", "data section", "summary section", ...
    error: str
    messages: int | None = None  # lost with it, as its message indexes count them

    def as_dict(self) -> dict[str, Any]:
        return {"start": self.start, "end": self.end, "record": self.record,
                "error": self.error, "messages": self.messages}

    def describe(self) -> str:
        lost = "" if self.messages is None else (
            ", no message lost" if self.messages == 0 else f", {self.messages} messages")
        return f"{self.record} at bytes {self.start}-{self.end} ({self.error}{lost})"


@dataclass
class TraceContents:
    """What a pass over the file found besides the messages."""

    metadata: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    truncated: bool = False
    error: str | None = None  # why reading stopped early
    messages: int = 0
    damaged: list[Damage] = field(default_factory=list)
    malformed_messages: int = 0  # decoded, but not fitting their kind's schema: skipped
    malformed_metadata: list[str] = field(default_factory=list)  # names of records skipped
    metadata_records: list[Metadata] = field(default_factory=list)  # as read, in file order
    orphans: int = 0  # messages on a channel declared nowhere readable: skipped
    sound_chunks: set[int] = field(default_factory=set)  # offsets of the chunks that passed every check

    def damage_note(self) -> str | None:
        """One line naming what failed its check, or None for a sound file."""
        return damage_note(self.damaged)

    def skipped_note(self) -> str | None:
        """One line counting what was read but left out as not fitting the contract."""
        parts = []
        if self.malformed_messages:
            parts.append(f"{self.malformed_messages} messages that do not fit their schema")
        if self.orphans:
            parts.append(f"{self.orphans} messages on channels declared nowhere readable")
        if self.malformed_metadata:
            parts.append(f"malformed metadata records {', '.join(self.malformed_metadata)}")
        return "skipped " + "; ".join(parts) if parts else None


def damage_note(damaged: list[Damage]) -> str | None:
    """One line naming the parts that failed their check, or None if none did."""
    if not damaged:
        return None
    n = len(damaged)
    lost = [d.messages for d in damaged if d.messages is not None]
    total = f"; {sum(lost)} messages lost" if n > 1 and lost else ""
    return (f"DAMAGED: {n} part{'s' if n > 1 else ''} of the file failed the check and "
            f"{'were' if n > 1 else 'was'} skipped: "
            + "; ".join(d.describe() for d in damaged) + total)


def _summary_channels(path: Path, contents: TraceContents) -> None:
    """Schemas and channels from the file's summary, for messages whose declaring chunk
    was damaged (mcap's Writer declares a channel in the first chunk that uses it)."""
    try:
        with open(path, "rb") as stream:
            summary = make_reader(stream).get_summary()
    except READ_ERRORS:
        return
    if summary is not None:
        for schema_id, schema in summary.schemas.items():
            contents.schemas.setdefault(schema_id, schema)
        for channel_id, channel in summary.channels.items():
            contents.channels.setdefault(channel_id, channel)


def _parse(opcode: int, body: bytes) -> McapRecord | None:
    kind = _RECORDS.get(opcode)
    if kind is None:
        return None  # summary-only records (indexes, statistics): the walk does not need them
    stream = ReadDataStream(io.BytesIO(body))
    return kind.read(stream, len(body)) if kind is Message else kind.read(stream)


def _record_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"record of opcode {opcode:#x}"


def _next_chunk(stream: IO[bytes], start: int, size: int) -> int | None:
    """The offset of the next record after `start` that frames and checks as a sound chunk:
    where reading resumes after a record whose length field was damaged."""
    stream.seek(start)
    data = stream.read()
    at = data.find(bytes([Opcode.CHUNK]), 1)
    while at >= 0:
        if at + 9 <= len(data):
            (length,) = struct.unpack_from("<Q", data, at + 1)
            if at + 9 + length <= len(data):
                try:
                    chunk = _parse(Opcode.CHUNK, data[at + 9: at + 9 + length])
                    if isinstance(chunk, Chunk) and chunk.uncompressed_crc:
                        chunk_records(chunk)
                        return start + at
                except READ_ERRORS:
                    pass
        at = data.find(bytes([Opcode.CHUNK]), at + 1)
    return None


def _indexes_of(chunk: Chunk) -> dict[int, list[tuple[int, int]]]:
    """What the chunk's message indexes must hold: per channel, (log time, offset of the
    message in the chunk's uncompressed records), in the chunk's order."""
    data = chunk_data(chunk)
    indexes: dict[int, list[tuple[int, int]]] = {}
    at = 0
    while at + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, at)
        if opcode == Opcode.MESSAGE:
            channel_id, _sequence, log_time = struct.unpack_from("<HIQ", data, at + 9)
            indexes.setdefault(channel_id, []).append((log_time, at))
        at += 9 + length
    return indexes


def _mismatched_indexes(stream: IO[bytes], chunks: list[tuple[int, int, list[tuple[int, int]]]]
                        ) -> list[Damage]:
    """The message indexes that do not match the sound chunk they follow. A message index has
    no CRC of its own: only the data section's catches it, and only this says it was the
    index, which no reader here uses, and that every message was read."""
    found = []
    for start, end, indexes in chunks:
        stream.seek(start + 9)
        chunk = _parse(Opcode.CHUNK, stream.read(end - start - 9))
        assert isinstance(chunk, Chunk)  # it was read as one, sound, before
        expected = _indexes_of(chunk)
        for index_start, index_end in indexes:
            stream.seek(index_start + 9)
            try:
                index = _parse(Opcode.MESSAGE_INDEX, stream.read(index_end - index_start - 9))
                matches = isinstance(index, MessageIndex) and \
                    sorted(index.records) == expected.get(index.channel_id)
            except READ_ERRORS:
                matches = False
            if not matches:
                found.append(Damage(index_start, index_end, "message index",
                                    f"does not match the chunk at bytes {start}-{end} it indexes, "
                                    f"so the data section's CRC fails; every message of that "
                                    f"chunk was read", messages=0))
    return found


def iter_file(path: Path, contents: TraceContents) -> Iterator[McapRecord]:
    """Every record that passes its check, in file order, the records of each sound chunk
    in place of the chunk; damage and a file cut short noted in `contents`."""
    size = path.stat().st_size
    with open(path, "rb") as stream:
        magic = stream.read(MAGIC_SIZE)
        if magic != MAGIC:
            contents.truncated, contents.error = True, "no MCAP magic at the start"
            return
        ends_whole = _ends_with_magic(stream, size)
        data_crc: int | None = zlib.crc32(magic)  # None once a record could not be framed
        summary_crc: int | None = None  # running from the end of Data End
        offset = MAGIC_SIZE
        last_chunk: Damage | None = None  # the chunk just skipped, for its message indexes
        sound_chunks: list[tuple[int, int, list[tuple[int, int]]]] = []  # with their indexes
        while True:
            stream.seek(offset)
            head = stream.read(9)
            if len(head) < 9:
                contents.truncated = True
                contents.error = contents.error or f"the file ends at byte {offset}, before its footer"
                return
            opcode, length = struct.unpack("<BQ", head)
            end = offset + 9 + length
            if end > size or opcode == 0:
                if not ends_whole:  # a recorder killed mid-record
                    contents.truncated = True
                    contents.error = (f"the record at byte {offset} is cut short "
                                      f"(the file ends at byte {size})")
                    return
                resume = _next_chunk(stream, offset, size)
                contents.damaged.append(Damage(offset, resume or size, "record framing",
                                               f"a {_record_name(opcode)} with an impossible length"))
                if resume is None:
                    return
                data_crc = summary_crc = None  # no section CRC can hold across a lost stretch
                offset = resume
                continue
            body = stream.read(length)
            crc_before = data_crc
            if summary_crc is not None:
                checked = body[:_FOOTER_CHECKED] if opcode == Opcode.FOOTER else body
                summary_crc = zlib.crc32(checked, zlib.crc32(head, summary_crc))
            elif data_crc is not None:
                data_crc = zlib.crc32(body, zlib.crc32(head, data_crc))
            offset = end
            try:
                record = _parse(opcode, body)
            except READ_ERRORS as exc:
                contents.damaged.append(Damage(end - 9 - length, end, _record_name(opcode),
                                               f"{type(exc).__name__}: {exc}"))
                continue
            if isinstance(record, Chunk):
                last_chunk = None
                try:
                    inner = chunk_records(record)  # bounded: a zstd bomb is damage
                except READ_ERRORS as exc:
                    last_chunk = Damage(end - 9 - length, end, "chunk", f"{type(exc).__name__}: {exc}")
                    contents.damaged.append(last_chunk)
                else:
                    sound_chunks.append((end - 9 - length, end, []))
                    contents.sound_chunks.add(end - 9 - length)
                    yield from inner
            elif isinstance(record, MessageIndex):
                if last_chunk is not None:
                    last_chunk.messages = (last_chunk.messages or 0) + len(record.records)
                elif sound_chunks:
                    sound_chunks[-1][2].append((end - 9 - length, end))
            elif isinstance(record, DataEnd):
                if crc_before is not None and record.data_section_crc not in (0, crc_before) \
                        and not contents.damaged:
                    # a record outside the chunks changed: a message index can be told by its
                    # chunk; a metadata record (no CRC of its own) cannot
                    contents.damaged += _mismatched_indexes(stream, sound_chunks) or [
                        Damage(MAGIC_SIZE, end - 9 - length, "data section",
                               "CRC mismatch: a record outside the chunks changed")]
                summary_crc = 0
            elif isinstance(record, Footer):
                if record.summary_start and summary_crc is not None \
                        and record.summary_crc not in (0, summary_crc):
                    contents.damaged.append(Damage(record.summary_start, end, "summary section",
                                                   "CRC mismatch: the summary and indexes are not trusted"))
                return
            elif record is not None:
                yield record


def _ends_with_magic(stream: IO[bytes], size: int) -> bool:
    """Whether the file ends as a finished MCAP does: told apart from a file cut short."""
    if size < 2 * MAGIC_SIZE:
        return False
    stream.seek(size - MAGIC_SIZE)
    whole = stream.read(MAGIC_SIZE) == MAGIC
    stream.seek(MAGIC_SIZE)
    return whole


def iter_records(
    path: Path, contents: TraceContents, include_foreign: bool = False
) -> Iterator[tuple[str, Message]]:
    """(topic, message) in file order, from every record that passed its check.

    Messages the recorder marked foreign (on the run's keys, not sent by the
    key's owner: forged or stray traffic) are left out unless asked for.
    """
    summary_read = False
    for record in iter_file(path, contents):
        if isinstance(record, Message):
            channel = contents.channels.get(record.channel_id)
            if channel is None and not summary_read:
                summary_read = True
                _summary_channels(path, contents)
                channel = contents.channels.get(record.channel_id)
            if channel is None:
                contents.orphans += 1
                continue
            contents.messages += 1
            if include_foreign or FOREIGN not in channel.metadata:
                yield channel.topic, record
        elif isinstance(record, Schema):
            contents.schemas[record.id] = record
        elif isinstance(record, Channel):
            contents.channels[record.id] = record
        elif isinstance(record, Metadata):
            _add_metadata(contents, record)


def _metadata_value(data: dict[str, str]) -> Any:
    """A record's value: JSON text under "json" (TraceWriter.metadata), else the map itself."""
    if set(data) == {"json"}:
        return json.loads(data["json"])
    return dict(data)


def _add_metadata(contents: TraceContents, record: Metadata) -> None:
    contents.metadata_records.append(record)
    try:
        value = _metadata_value(record.metadata)
    except (ValueError, RecursionError):  # not JSON, or nested deeper than json parses
        value = None
    expected = METADATA_TYPES.get(record.name)
    if value is None or (expected is not None and not isinstance(value, expected)):
        contents.malformed_metadata.append(record.name)
    else:
        contents.metadata[record.name] = value


def checked_message(topic: str, data: bytes, contents: TraceContents) -> dict[str, Any] | None:
    """A message decoded and checked against its kind's schema; None (and counted) if it
    does not fit, None uncounted if it is not a JSON object at all."""
    message = decode(data)
    if message is None:
        return None
    if not conforms(topic_kind(topic), message):
        contents.malformed_messages += 1
        return None
    return message


def iter_messages(path: Path, contents: TraceContents) -> Iterator[tuple[str, dict[str, Any]]]:
    """(topic, decoded JSON message) of every message that fits its kind's schema."""
    for topic, record in iter_records(path, contents):
        message = checked_message(topic, record.data, contents)
        if message is not None:
            yield topic, message


def read_metadata(path: Path) -> dict[str, Any]:
    """Metadata records: via the summary index of a sound file, else by a pass over it."""
    contents = TraceContents()
    try:
        with open(path, "rb") as stream:
            for record in make_reader(stream).iter_metadata():
                _add_metadata(contents, record)
        return contents.metadata
    except READ_ERRORS:
        contents = TraceContents()
        for _ in iter_records(path, contents):
            pass
        return contents.metadata
