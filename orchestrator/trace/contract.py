"""The trace contract: what a trace file holds besides the keys of `orchestrator.bus.topics`.

Every message is a JSON object with a JSON schema (the `jsonschema` encoding
of MCAP), one channel per topic. Messages on a run's keys that were not sent
by the key's owner are written on a channel of their own whose metadata holds
`FOREIGN`. The recorder and the in-process reference both write through
`orchestrator.trace.writer.TraceWriter`; docs/TRACES.md describes the file.
"""

from __future__ import annotations

from typing import Any

from mcap.writer import IndexType

# A recorder killed mid-run loses its open chunk, so chunks are not large; mcap's Writer
# keeps one ChunkIndex per chunk until finish(), which `orchestrator.trace.writer.ChunkIndexSpill`
# moves to disk (docs/BENCHMARKS.md, "Recorder"). Message indexes stay: Foxglove's indexed reader
# refuses chunks without them.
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



def foxglove_schema(name: str) -> dict[str, Any]:
    """The schema a trace carries for one of Foxglove's well-known messages (`viz/*` topics).

    Foxglove recognises these by name; the messages follow the JSON form of its
    published schemas, which tests/system/test_foxglove.py checks them against
    (the `@foxglove/schemas` package), so no copy of them is kept here.
    """
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": name, "type": "object",
            "$comment": "a well-known Foxglove schema, recognised by name"}


FOREIGN = "cosim.foreign"  # channel metadata key: messages on this channel were not sent by its owner
