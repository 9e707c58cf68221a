"""Reading traces back: messages in file order, tolerant of a file cut short."""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from orchestrator.bus.codec import decode
from orchestrator.trace.contract import FOREIGN


@dataclass
class TraceContents:
    """What a pass over the file found besides the messages."""

    metadata: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    truncated: bool = False
    error: str | None = None
    messages: int = 0


def iter_records(
    path: Path, contents: TraceContents, include_foreign: bool = False
) -> Iterator[tuple[str, Message]]:
    """(topic, message) in file order; stops cleanly at the end of the last whole chunk.

    Messages the recorder marked foreign (on the run's keys, not sent by the
    key's owner: forged or stray traffic) are left out unless asked for.
    """
    with open(path, "rb") as stream:
        reader = StreamReader(stream, skip_magic=False, emit_chunks=False)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    contents.schemas[record.id] = record
                elif isinstance(record, Channel):
                    contents.channels[record.id] = record
                elif isinstance(record, Message):
                    contents.messages += 1
                    channel = contents.channels[record.channel_id]
                    if include_foreign or FOREIGN not in channel.metadata:
                        yield channel.topic, record
                elif isinstance(record, Metadata):
                    contents.metadata[record.name] = _metadata_value(record.metadata)
        except (McapError, EOFError, ValueError, KeyError, OSError, struct.error) as exc:
            contents.truncated = True
            contents.error = f"{type(exc).__name__}: {exc}"


def _metadata_value(data: dict[str, str]) -> Any:
    if set(data) == {"json"}:
        return json.loads(data["json"])
    return dict(data)


def iter_messages(path: Path, contents: TraceContents) -> Iterator[tuple[str, dict[str, Any]]]:
    """(topic, decoded JSON message) for the topics of the contract."""
    for topic, message in iter_records(path, contents):
        decoded = decode(message.data)
        if decoded is not None:
            yield topic, decoded


def read_metadata(path: Path) -> dict[str, Any]:
    """Metadata records: via the summary index, or by a pass over a file cut short."""
    try:
        with open(path, "rb") as stream:
            reader = make_reader(stream)
            return {m.name: _metadata_value(m.metadata) for m in reader.iter_metadata()}
    except (McapError, EOFError, ValueError, KeyError, OSError, struct.error):
        contents = TraceContents()
        for _ in iter_records(path, contents):
            pass
        return contents.metadata
