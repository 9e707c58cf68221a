"""The MCAP writer of every trace: JSON messages with jsonschema schemas, zstd in small chunks.

Given the scenario, it puts every message on the simulated timeline (log time =
the simulated time of the message's step, publish time = when it was received)
and adds the viewer's channels derived from what it writes
(`orchestrator.trace.viewer`); docs/TRACES.md, "One timeline".
"""

from __future__ import annotations

import io
import json
import os
import struct
import tempfile
from collections.abc import Iterator
from importlib import metadata as importlib_metadata
from itertools import chain
from pathlib import Path
from typing import IO, Any

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import ChunkIndex, MessageIndex
from mcap.writer import CompressionType, Writer

from orchestrator.bus.codec import decode, encode
from orchestrator.bus.topics import Topics, topic_kind
from orchestrator.outputs import NOFOLLOW, open_output
from orchestrator.scenario import Scenario
from orchestrator.trace.contract import CHUNK_SIZE, DATA_CRC, FOREIGN, INDEXES, SCHEMAS, foxglove_schema
from orchestrator.trace.viewer import FOXGLOVE_SCHEMAS, ViewerChannels


class ChunkIndexSpill:
    """The list of ChunkIndex records mcap's Writer keeps until finish(), on disk.

    The Writer only appends to it while writing and iterates it once in finish(),
    so a file of serialized records (the MCAP encoding itself) serves both and the
    writer's memory stays flat however long the run. The file is anonymous: a
    killed recorder leaves nothing behind (``cosim repair`` rebuilds the index).
    """

    def __init__(self) -> None:
        self._file = tempfile.TemporaryFile()  # noqa: SIM115 - closed after iteration
        self._count = 0

    def append(self, index: ChunkIndex) -> None:
        builder = RecordBuilder()
        index.write(builder)
        self._file.write(builder.end())
        self._count += 1

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[ChunkIndex]:
        self._file.seek(0)
        for _ in range(self._count):
            opcode, length = struct.unpack("<BQ", self._file.read(9))
            assert opcode == Opcode.CHUNK_INDEX, opcode
            yield ChunkIndex.read(ReadDataStream(io.BytesIO(self._file.read(length))))
        self._file.seek(0, io.SEEK_END)

    def close(self) -> None:
        self._file.close()


class PackedMessageIndex(MessageIndex):
    """mcap's MessageIndex, written with one struct pack for all its entries (mcap packs each
    time and offset apart: two calls per message at every chunk's end)."""

    def write(self, stream: RecordBuilder) -> None:
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(self.records) * 16)
        stream.write(struct.pack(f"<{2 * len(self.records)}Q", *chain.from_iterable(self.records)))
        stream.finish_record()


class MessageAppender:
    """mcap's `Writer.add_message` for a chunked file, with one struct pack per message.

    mcap builds a `Message` object and writes its five fields one `struct.pack`
    and buffer write at a time; at 22 messages a step that was most of the
    recorder's CPU. This writes the same record bytes and keeps the same
    statistics, message index and chunk boundaries as the Writer would (the file
    is byte-identical: tests/unit/test_trace_writer.py). It reaches into the
    Writer's private state, checked at start so that an mcap release that
    renames it fails loudly.
    """

    HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log and publish time
    FIXED = 2 + 4 + 8 + 8  # the record's fields before the data

    def __init__(self, writer: Writer) -> None:
        try:
            self._stats = writer._Writer__statistics  # type: ignore[attr-defined]
            self._chunk = writer._Writer__chunk_builder  # type: ignore[attr-defined]
            self._chunk_size = writer._Writer__chunk_size  # type: ignore[attr-defined]
            self._finalize = writer._Writer__finalize_chunk  # type: ignore[attr-defined]
            self._chunk.record_writer._buffer  # noqa: B018 - the check
        except AttributeError as exc:
            raise RuntimeError(f"mcap {importlib_metadata.version('mcap')}: Writer internals changed: "
                               f"{exc}") from None
        if self._chunk is None:
            raise RuntimeError("MessageAppender needs a chunked Writer")

    def add(self, channel: int, log_ns: int, data: bytes, publish_ns: int, sequence: int) -> None:
        stats, chunk = self._stats, self._chunk
        if stats.message_count == 0:
            stats.message_start_time = log_ns
        elif log_ns < stats.message_start_time:
            stats.message_start_time = log_ns
        if log_ns > stats.message_end_time:
            stats.message_end_time = log_ns
        stats.channel_message_counts[channel] += 1
        stats.message_count += 1
        if chunk.num_messages == 0:
            chunk.message_start_time = log_ns
        elif log_ns < chunk.message_start_time:
            chunk.message_start_time = log_ns
        if log_ns > chunk.message_end_time:
            chunk.message_end_time = log_ns
        buffer = chunk.record_writer._buffer
        offset = buffer.tell()
        index = chunk.message_indices.get(channel)
        if index is None:
            index = chunk.message_indices[channel] = PackedMessageIndex(channel_id=channel, records=[])
        index.records.append((log_ns, offset))
        chunk.num_messages += 1
        buffer.write(self.HEADER.pack(Opcode.MESSAGE, self.FIXED + len(data), channel, sequence,
                                      log_ns, publish_ns))
        buffer.write(data)
        if offset + 9 + self.FIXED + len(data) > self._chunk_size:
            self._finalize()


class SimulatedTime:
    """The log time of a message: the simulated time of its step, t_k = k h, in ns.

    A message without a step of the run (publish counts, an event raised between
    steps, anything foreign: its step is not to be trusted) is put at the latest
    step seen, so the timeline never runs backwards for it.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.step_ns = round(scenario.h * 1e9)
        self.last_step = scenario.steps
        self.now_ns = 0

    def of(self, message: Any) -> int:
        # exact types (decoded JSON has no others; a bool is no step): asked of every message
        step = message.get("step") if type(message) is dict else None
        if type(step) is int and 0 <= step <= self.last_step:
            ns = step * self.step_ns
            self.now_ns = max(self.now_ns, ns)
            return ns
        return self.now_ns


class TraceWriter:
    """An MCAP file of JSON messages with jsonschema schemas, zstd in small chunks.

    With ``scenario`` and ``run_id``: log times on the simulated timeline and the
    viewer's channels; without (tests of the file format, the bench's stand-in),
    log time = the time the caller gives.
    """

    def __init__(self, path: Path, stream: IO[bytes] | None = None, scenario: Scenario | None = None,
                 run_id: str | None = None) -> None:
        self.path = path
        # written under a name of its own and renamed over PATH when it ends (finished, or cut
        # short by a full disk), so that a trace already there (--force) stays whole until then
        # and a writer killed outright leaves PATH alone and its own file named as partial
        self.partial = None if stream is not None else partial_trace(path)
        self._file = stream or open_output(fresh(self.partial))  # noqa: SIM115 - closed in finish()
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD,
                              index_types=INDEXES, enable_data_crcs=DATA_CRC)
        # mcap.writer.Writer has no hook for where it keeps chunk indexes: swap its private
        # list for the spill (checked, so that an mcap release that renames it fails loudly).
        if getattr(self._writer, "_Writer__chunk_indices", None) != []:
            raise RuntimeError(f"mcap {importlib_metadata.version('mcap')}: Writer keeps no chunk-index list")
        self._chunk_indexes = ChunkIndexSpill()
        self._writer._Writer__chunk_indices = self._chunk_indexes  # type: ignore[attr-defined]
        self._writer.start(profile="", library="cosim")
        self._append = MessageAppender(self._writer).add
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[tuple[str, bool], int] = {}
        self._sequence: dict[tuple[str, bool], int] = {}
        self.counts: dict[str, int] = {}  # messages per topic from the topic's owner
        self.foreign = 0
        self.messages = 0
        self.finished = False
        self.timeline = SimulatedTime(scenario) if scenario is not None else None
        self.viewer = ViewerChannels(scenario, run_id) if scenario is not None and run_id else None
        self._viewer_topics = Topics(run_id or "").viewer

    def _channel(self, topic: str, foreign: bool, well_known: str | None = None) -> int:
        channel = self._channels.get((topic, foreign))
        if channel is not None:
            return channel
        kind = topic_kind(topic)
        schema_id = 0
        if kind is not None or well_known is not None:
            name, schema = SCHEMAS[kind] if kind is not None else (well_known, foxglove_schema(well_known))
            if name not in self._schema_ids:
                self._schema_ids[name] = self._writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode()
                )
            schema_id = self._schema_ids[name]
        channel = self._writer.register_channel(
            topic=topic, message_encoding="json", schema_id=schema_id,
            metadata={FOREIGN: "true"} if foreign else {},
        )
        self._channels[(topic, foreign)] = channel
        self._sequence[(topic, foreign)] = 0
        if not foreign and well_known is None:
            self.counts[topic] = 0
        return channel

    def write(self, topic: str, data: bytes, received_ns: int, foreign: bool = False,
              message: dict[str, Any] | None = None) -> None:
        """One message received at ``received_ns`` (``message``: its decoded form, if the caller
        has it); ``foreign`` ones (not sent by the topic's owner) go on a channel of their own,
        marked in its metadata, so that readers can leave them out."""
        log_ns = received_ns
        if self.timeline is not None:
            if message is None and not foreign:
                message = decode(data)
            log_ns = self.timeline.of(None if foreign else message)
        self._add(topic, foreign, data, log_ns, received_ns)
        if foreign:
            self.foreign += 1
        else:
            self.counts[topic] += 1
        if self.viewer is not None:
            derived = (self.viewer.on_foreign(topic, log_ns) if foreign
                       else self.viewer.on_message(topic, message, log_ns) if message else [])
            if derived:  # most messages make no viewer message
                self._write_viewer(derived)

    def _add(self, topic: str, foreign: bool, data: bytes, log_ns: int, publish_ns: int,
             well_known: str | None = None) -> None:
        channel = self._channels.get((topic, foreign))  # `_channel`'s first test, here: every message
        if channel is None:
            channel = self._channel(topic, foreign, well_known)
        sequence = self._sequence[(topic, foreign)]
        self._append(channel, log_ns, data, publish_ns, sequence)
        self._sequence[(topic, foreign)] = sequence + 1
        self.messages += 1

    def _write_viewer(self, derived: list[tuple[str, dict[str, Any], int]]) -> None:
        """The viewer's messages: made here, so their publish time is their log time."""
        for name, message, ns in derived:
            self._add(self._viewer_topics(name), False, encode(message), ns, ns, FOXGLOVE_SCHEMAS[name])

    def metadata(self, name: str, value: Any) -> None:
        """A metadata record; values are JSON text so nested data survives."""
        self._writer.add_metadata(name, {"json": json.dumps(value, sort_keys=True)})
        if name == "run" and self.viewer is not None and isinstance(value, dict):
            self._write_viewer(self.viewer.started(value, self._now_ns()))

    def finish(self) -> None:
        if self.finished:
            return
        self.finished = True
        if self.viewer is not None:
            self._write_viewer([*self.viewer.flush(), *self.viewer.ended(self._now_ns())])
        try:
            self._writer.finish()
            self._chunk_indexes.close()
            self._file.close()
        except OSError:  # the disk filled as the summary went in: the trace, cut short, in place
            self.abandon()
            raise
        self._put_in_place()

    def _put_in_place(self) -> None:
        if self.partial is not None:
            os.replace(self.partial, self.path)

    def _now_ns(self) -> int:
        """The latest time on the trace's simulated timeline (0 before any step)."""
        return self.timeline.now_ns if self.timeline is not None else 0

    def abandon(self) -> None:
        """Stop after a write failed (disk full): what reached the disk stays, cut short where
        it failed, for `cosim repair`; nothing more is written, not even the summary."""
        self.finished = True
        self._chunk_indexes.close()
        try:
            self._file.close()  # flushes its buffer: the disk may still take part of it
        except OSError:
            pass
        self._put_in_place()  # the trace of this run, cut short: there for `cosim repair`


def partial_trace(path: Path) -> Path:
    """The name a trace is written under until it ends: trace.mcap -> trace.partial.mcap."""
    return path.with_name(f"{path.stem}.partial{path.suffix}")


def fresh(path: Path) -> Path:
    """PATH made afresh (O_EXCL, no symlink followed): a stale one of an earlier writer removed."""
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | NOFOLLOW, 0o644))
    return path


def adopt_partial(path: Path) -> bool:
    """A trace whose writer never ended (a thread stuck, a process killed): its partial file
    put in place, cut short, for the run's summary and `cosim repair`; whether there was one."""
    try:
        os.replace(partial_trace(path), path)
    except FileNotFoundError:
        return False
    return True
