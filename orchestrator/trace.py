"""The trace contract (DESIGN.md): topics, JSON schemas, and the MCAP writer.

Every message is a JSON object published under ``cosim/<run>/...``. The
recorder and the in-process reference both write through `TraceWriter`, so
their files share topics, schemas and metadata records.
"""

from __future__ import annotations

import io
import json
import platform
import re
import struct
import tempfile
from collections.abc import Iterator
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import IO, Any

import orjson
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import ChunkIndex
from mcap.writer import CompressionType, IndexType, Writer

# A recorder killed mid-run loses its open chunk, so chunks are not large. mcap's
# writer keeps one ChunkIndex per chunk in memory until finish() (with a per-channel
# dict of message-index offsets), which made the recorder's RSS grow with the length
# of the run: 151 KiB per 1000 steps of `default` at 64 KiB chunks, 19 KiB at 1 MiB.
# `ChunkIndexSpill` moves them to an anonymous temporary file instead.
# Message indexes stay: Foxglove's indexed reader refuses chunks without them.
CHUNK_SIZE = 1024 * 1024
INDEXES = IndexType.ALL
NUMBER = {"type": "number"}
INTEGER = {"type": "integer"}


def _schema(title: str, properties: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
        "required": required,
    }


STEP_FIELDS = {"step": INTEGER, "t": NUMBER}
STATE = {**STEP_FIELDS, "q": NUMBER, "qd": NUMBER}
LINK_DECISION = {
    "type": "object",
    "properties": {
        "from": INTEGER,
        "fate": {"enum": ["delivered", "delayed", "dropped"]},
        "age": {"type": ["integer", "null"]},
    },
    "required": ["from", "fate", "age"],
}

# kind -> (schema name, JSON schema)
SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "plant_state": ("cosim.PlantState", _schema("Plant state", STATE, ["step", "t", "q", "qd"])),
    "plant_truth": (
        "cosim.PlantTruth",
        _schema("True nonlinearity f_i (evaluation only)", {**STEP_FIELDS, "f": NUMBER},
                ["step", "t", "f"]),
    ),
    "leader_state": (
        "cosim.LeaderState",
        _schema("Leader state", {**STATE, "u0": NUMBER, "reference": NUMBER},
                ["step", "t", "q", "qd"]),
    ),
    "agent_state": ("cosim.AgentState", _schema("Agent state", STATE, ["step", "t", "q", "qd"])),
    "agent_control": (
        "cosim.AgentControl",
        _schema(
            "Agent control",
            {
                **STEP_FIELDS,
                "u": NUMBER, "e1": NUMBER, "e2": NUMBER, "r": NUMBER, "f_hat": NUMBER,
                "W": {"type": "array", "items": NUMBER},
                "links": {"type": "array", "items": LINK_DECISION},
            },
            ["step", "t", "u", "e1", "e2", "r", "f_hat", "W"],
        ),
    ),
    "clock": ("cosim.Clock", _schema("Lockstep clock", STEP_FIELDS, ["step", "t"])),
    "event": (
        "cosim.Event",
        _schema(
            "Fault or lifecycle event",
            {"t": NUMBER, "step": {"type": ["integer", "null"]}, "level": {"type": "string"},
             "source": {"type": "string"}, "kind": {"type": "string"},
             "message": {"type": "string"}},
            ["level", "source", "kind", "message"],
        ),
    ),
    "count": (
        "cosim.PublishCount",
        _schema("Messages a process published, per topic",
                {"process": {"type": "string"}, "counts": {"type": "object"}},
                ["process", "counts"]),
    ),
}

_KIND_PATTERNS = [
    (re.compile(r"^cosim/[^/]+/plant/\d+/state$"), "plant_state"),
    (re.compile(r"^cosim/[^/]+/plant/\d+/truth$"), "plant_truth"),
    (re.compile(r"^cosim/[^/]+/leader/state$"), "leader_state"),
    (re.compile(r"^cosim/[^/]+/agent/\d+/state$"), "agent_state"),
    (re.compile(r"^cosim/[^/]+/agent/\d+/control$"), "agent_control"),
    (re.compile(r"^cosim/[^/]+/clock$"), "clock"),
    (re.compile(r"^cosim/[^/]+/events$"), "event"),
    (re.compile(r"^cosim/[^/]+/count/[^/]+$"), "count"),
]


FOREIGN = "cosim.foreign"  # channel metadata key: messages on this channel were not sent by its owner


def topic_owner(topic: str) -> str | None:
    """The participant that alone may publish on a topic; None where any participant may."""
    parts = topic.split("/")
    if len(parts) < 3:
        return None
    rest = parts[2:]
    if rest[0] in ("plant", "clock"):
        return "orchestrator"
    if rest[0] == "leader":
        return "leader"
    if rest[0] == "agent" and len(rest) > 1:
        return f"agent-{rest[1]}"
    if rest[0] == "count" and len(rest) > 1:
        return rest[1]
    return None


def topic_kind(topic: str) -> str | None:
    """The message kind of a topic of the contract, or None for a foreign topic."""
    for pattern, kind in _KIND_PATTERNS:
        if pattern.match(topic):
            return kind
    return None


class Topics:
    """Key expressions of one run."""

    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        self.prefix = f"cosim/{run_id}"
        self.all = f"{self.prefix}/**"
        self.clock = f"{self.prefix}/clock"
        self.leader_state = f"{self.prefix}/leader/state"
        self.events = f"{self.prefix}/events"

    def plant_state(self, i: int) -> str:
        return f"{self.prefix}/plant/{i}/state"

    def plant_truth(self, i: int) -> str:
        return f"{self.prefix}/plant/{i}/truth"

    def agent_state(self, i: int) -> str:
        return f"{self.prefix}/agent/{i}/state"

    def agent_control(self, i: int) -> str:
        return f"{self.prefix}/agent/{i}/control"

    def count(self, process: str) -> str:
        return f"{self.prefix}/count/{process}"

    @property
    def alive_all(self) -> str:
        """Liveliness tokens of every participant: cosim-alive/<run>/<name>/<nonce>."""
        return f"cosim-alive/{self.run_id}/**"

    def alive(self, process: str, nonce: str) -> str:
        """Liveliness token of a participant (not a data topic, never recorded)."""
        return f"cosim-alive/{self.run_id}/{process}/{nonce}"


def encode(message: dict[str, Any]) -> bytes:
    """Compact JSON. orjson writes the shortest repr that round-trips every double
    exactly, and is 14-55x faster than the json module on a control message
    (docs/BENCHMARKS.md, "Levers"); it is on every step's hot path."""
    return orjson.dumps(message)


def software_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for package in ("cosim", "numpy", "fmpy", "eclipse-zenoh", "mcap"):
        try:
            versions[package] = importlib_metadata.version(package)
        except importlib_metadata.PackageNotFoundError:
            versions[package] = "unknown"
    return versions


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
                              index_types=INDEXES)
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
