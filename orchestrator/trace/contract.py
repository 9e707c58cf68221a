"""The trace contract: what a trace file holds besides the keys of `orchestrator.bus.topics`.

Every message is a JSON object with a JSON schema (the `jsonschema` encoding
of MCAP), one channel per topic. Messages on a run's keys that were not sent
by the key's owner are written on a channel of their own whose metadata holds
`FOREIGN`. The recorder and the in-process reference both write through
`orchestrator.trace.writer.TraceWriter`; docs/TRACES.md describes the file.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.writer import IndexType

from orchestrator.bus.schemas import wire_schema

# A recorder killed mid-run loses its open chunk, so chunks are not large; mcap's Writer
# keeps one ChunkIndex per chunk until finish(), which `orchestrator.trace.writer.ChunkIndexSpill`
# moves to disk (docs/BENCHMARKS.md, "Recorder"). Message indexes stay: Foxglove's indexed reader
# refuses chunks without them.
CHUNK_SIZE = 1024 * 1024
# The most a reader decompresses of one chunk. mcap's Writer closes a chunk once its records pass
# CHUNK_SIZE, so a chunk holds at most 1 MiB plus the one record that crossed it (this project's
# messages are a few KiB; a scene of 50 arms about 60 KiB). 64 chunk sizes is a wide margin: a chunk
# declaring more, or decompressing to more than it declares, is damage (a zstd bomb), not read.
MAX_CHUNK_BYTES = 64 * CHUNK_SIZE
INDEXES = IndexType.ALL
# The Data End record's CRC of the whole data section: the chunks carry CRCs of their own, but
# the metadata records between them only have this one (mcap's Writer leaves it 0 by default).
DATA_CRC = True
# kind -> (schema name, JSON schema). The schemas are the wire's (docs/WIRE.md): one file per
# message in orchestrator/bus/wire/, the spec a participant written elsewhere follows; the trace
# carries the same schema for each message it records. They use only what viewers' JSON-Schema
# decoders accept (Foxglove's builds its message types from the schema and refuses anything
# else): a type on every field, one type (no unions: a value that may be missing is an absent
# field), objects with their properties (a map is an array of records); tests/unit/test_contract.py
# checks every schema here keeps to it.
SCHEMA_NAMES = {
    "plant_state": "cosim.PlantState",
    "plant_truth": "cosim.PlantTruth",
    "leader_state": "cosim.LeaderState",
    "agent_state": "cosim.AgentState",
    "agent_control": "cosim.AgentControl",
    "clock": "cosim.Clock",
    "event": "cosim.Event",
    "count": "cosim.PublishCount",
    "plant_torque": "cosim.PlantTorque",  # a device-served plant's (docs/WIRE.md §8)
    "device_state": "cosim.DeviceState",
    "device_latency": "cosim.DeviceLatency",
}
SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    kind: (name, wire_schema(kind)) for kind, name in SCHEMA_NAMES.items()}


_FOXGLOVE_FILE = Path(__file__).with_name("foxglove_schemas.json")


@functools.cache
def _foxglove_schemas() -> dict[str, dict[str, Any]]:
    return json.loads(_FOXGLOVE_FILE.read_text())["schemas"]


def foxglove_schema(name: str) -> dict[str, Any]:
    """Foxglove's published JSON Schema of one of its well-known messages (`viz/*` topics).

    From `foxglove_schemas.json`, which scripts/foxglove_schemas.py writes from the
    `@foxglove/schemas` npm package (no Python package ships the JSON Schemas;
    foxglove-sdk has only their Protobuf form) and tests/system/test_foxglove.py checks
    against that package, so a trace carries the schemas Foxglove itself publishes.
    """
    return _foxglove_schemas()[name]


FOREIGN = "cosim.foreign"  # channel metadata key: messages on this channel were not sent by its owner

# What the metadata records the tools read must be (docs/TRACES.md, "Metadata"); a record
# of another shape is reported as malformed and left out, never half-believed.
METADATA_TYPES: dict[str, type] = {
    "run": dict, "scenario": dict, "graph": dict, "gains": dict, "seeds": dict,
    "versions": dict, "participants": list, "recording": dict, "end": dict, "cut": dict,
}
_JSON_TYPES: dict[str, tuple[type, ...]] = {  # exact types: a bool is not a number here
    "number": (int, float), "integer": (int,), "string": (str,), "object": (dict,),
    "array": (list,), "null": (type(None),), "boolean": (bool,),
}
Check = Callable[[Any], bool]


def _compile(schema: dict[str, Any]) -> Check:
    """A check of a value against the subset of JSON Schema the contract uses (type, enum,
    items, properties, required), built once per schema; tested against jsonschema."""
    if "enum" in schema:
        allowed = schema["enum"]
        return lambda value: value in allowed
    kinds = schema.get("type", [])
    types = frozenset(t for name in ([kinds] if isinstance(kinds, str) else kinds)
                      for t in _JSON_TYPES[name])
    items = _compile(schema["items"]) if "items" in schema else None
    required = tuple(schema.get("required", ()))
    # fields whose whole schema is a type are checked inline: this runs on every message read
    by_type: dict[str, frozenset[type]] = {}
    by_check: dict[str, Check] = {}
    for name, sub in schema.get("properties", {}).items():
        if set(sub) == {"type"}:
            by_type[name] = frozenset(_JSON_TYPES[sub["type"]]) if isinstance(sub["type"], str) \
                else frozenset(t for n in sub["type"] for t in _JSON_TYPES[n])
        else:
            by_check[name] = _compile(sub)
    is_object = bool(by_type or by_check)

    def check(value: Any) -> bool:
        if types and type(value) not in types:
            return False
        if items is not None and type(value) is list:
            return all(items(item) for item in value)
        if is_object and type(value) is dict:
            for name in required:
                if name not in value:
                    return False
            for name, item in value.items():
                allowed = by_type.get(name)
                if allowed is not None:
                    if type(item) not in allowed:
                        return False
                elif name in by_check and not by_check[name](item):
                    return False
        return True

    return check


_CHECKS: dict[str, Check] = {kind: _compile(schema) for kind, (_name, schema) in SCHEMAS.items()}


def conforms(kind: str | None, message: dict[str, Any]) -> bool:
    """Whether a decoded message fits its kind's schema (a topic outside the contract: yes).

    Our own check rather than jsonschema's validator: this runs on every message a
    tool reads, and jsonschema costs tens of microseconds per message.
    """
    check = _CHECKS.get(kind) if kind is not None else None
    return True if check is None else check(message)
