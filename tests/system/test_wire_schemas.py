"""The wire's JSON Schemas (orchestrator/bus/wire, docs/WIRE.md) hold for what the project
itself sends: every message of a distributed run's trace, and the hellos of step −1."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import jsonschema
import orjson

from orchestrator.bus.handshake import FULL_EVERY, WIRE_VERSION, Handshake
from orchestrator.bus.topics import Topics, topic_kind
from orchestrator.trace.reader import TraceContents, iter_records
from tests.helpers.cosim import REPO

WIRE = REPO / "orchestrator" / "bus" / "wire"


def _validators() -> dict[str, jsonschema.Draft202012Validator]:
    found = {}
    for path in sorted(WIRE.glob("*.schema.json")):
        schema = json.loads(path.read_text())
        jsonschema.Draft202012Validator.check_schema(schema)
        found[path.name.removesuffix(".schema.json")] = jsonschema.Draft202012Validator(schema)
    return found


def test_every_message_of_a_distributed_trace_follows_its_schema(distributed: Path) -> None:
    validators = _validators()
    seen: dict[str, int] = {}
    for topic, record in iter_records(distributed, TraceContents()):  # every record, unfiltered
        kind = topic_kind(topic)
        if kind is None:
            continue  # the viewer's channels: Foxglove's schemas (tests/system/test_foxglove.py)
        validators[kind].validate(json.loads(record.data))
        seen[kind] = seen.get(kind, 0) + 1
    assert set(seen) == {"clock", "plant_state", "plant_truth", "leader_state", "agent_state",
                         "agent_control", "event", "count"}, seen


def test_the_hellos_follow_their_schema() -> None:
    said: list[bytes] = []
    me = SimpleNamespace(topics=Topics("w"), name="agent-1", nonce="0123456789abcdef",
                         session=SimpleNamespace(put=lambda key, payload, attachment: said.append(payload)))
    hello = _validators()["hello"]
    handshake = Handshake(me, {"orchestrator"}, {"simulation.step": 0.001, "leader.beta": 1.0})
    for _ in range(FULL_EVERY + 1):
        handshake.say(go=True)
    for payload in said:
        hello.validate(orjson.loads(payload))
    assert orjson.loads(said[0])["wire"] == WIRE_VERSION and "scenario" in orjson.loads(said[0])
