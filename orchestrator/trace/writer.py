"""The MCAP writer of every trace: JSON messages with jsonschema schemas, zstd in small chunks."""

from __future__ import annotations

import io
import json
import struct
import tempfile
from collections.abc import Iterator
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import IO, Any

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import ChunkIndex
from mcap.writer import CompressionType, Writer

from orchestrator.bus.topics import topic_kind
from orchestrator.trace.contract import CHUNK_SIZE, DATA_CRC, FOREIGN, INDEXES, SCHEMAS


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


class TraceWriter:
    """An MCAP file of JSON messages with jsonschema schemas, zstd in small chunks."""

    def __init__(self, path: Path, stream: IO[bytes] | None = None) -> None:
        self.path = path
        self._file = stream or open(path, "wb")  # noqa: SIM115 - closed in finish()
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD,
                              index_types=INDEXES, enable_data_crcs=DATA_CRC)
        # mcap.writer.Writer has no hook for where it keeps chunk indexes: swap its private
        # list for the spill (checked, so that an mcap release that renames it fails loudly).
        if getattr(self._writer, "_Writer__chunk_indices", None) != []:
            raise RuntimeError(f"mcap {importlib_metadata.version('mcap')}: Writer keeps no chunk-index list")
        self._chunk_indexes = ChunkIndexSpill()
        self._writer._Writer__chunk_indices = self._chunk_indexes  # type: ignore[attr-defined]
        self._writer.start(profile="", library="cosim")
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[tuple[str, bool], int] = {}
        self._sequence: dict[tuple[str, bool], int] = {}
        self.counts: dict[str, int] = {}  # messages per topic from the topic's owner
        self.foreign = 0
        self.messages = 0
        self.finished = False

    def _channel(self, topic: str, foreign: bool) -> int:
        channel = self._channels.get((topic, foreign))
        if channel is not None:
            return channel
        kind = topic_kind(topic)
        schema_id = 0
        if kind is not None:
            name, schema = SCHEMAS[kind]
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
        if not foreign:
            self.counts[topic] = 0
        return channel

    def write(self, topic: str, data: bytes, log_time_ns: int, foreign: bool = False) -> None:
        """One message; ``foreign`` ones (not sent by the topic's owner) go on a channel of
        their own, marked in its metadata, so that readers can leave them out."""
        channel = self._channel(topic, foreign)
        self._writer.add_message(
            channel_id=channel, log_time=log_time_ns, data=data, publish_time=log_time_ns,
            sequence=self._sequence[(topic, foreign)],
        )
        self._sequence[(topic, foreign)] += 1
        self.messages += 1
        if foreign:
            self.foreign += 1
        else:
            self.counts[topic] += 1

    def metadata(self, name: str, value: Any) -> None:
        """A metadata record; values are JSON text so nested data survives."""
        self._writer.add_metadata(name, {"json": json.dumps(value, sort_keys=True)})

    def finish(self) -> None:
        if self.finished:
            return
        self.finished = True
        self._writer.finish()
        self._chunk_indexes.close()
        self._file.close()
