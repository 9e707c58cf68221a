"""The reader's own schema check agrees with jsonschema on the contract's schemas."""

from __future__ import annotations

import copy
import itertools
from typing import Any

import jsonschema

from orchestrator.trace.contract import SCHEMAS, conforms

GOOD: dict[str, dict[str, Any]] = {
    "plant_state": {"step": 3, "t": 0.003, "q": 0.1, "qd": -0.2},
    "plant_truth": {"step": 3, "t": 0.003, "f": 1.5},
    "leader_state": {"step": 3, "t": 0.003, "q": 0.1, "qd": 0.0, "u0": 0.0, "reference": 1},
    "agent_state": {"step": 3, "t": 0.003, "q": 0.1, "qd": 0.2},
    "agent_control": {"step": 3, "t": 0.003, "u": 1.0, "e1": 0.0, "e2": 0.0, "r": 0.0,
                      "f_hat": 0.5, "W": [0.1, 0.2],
                      "links": [{"from": 0, "fate": "delayed", "age": 2},
                                {"from": 2, "fate": "dropped"}]},  # no value held from 2: no age
    "clock": {"step": 3, "t": 0.003},
    "event": {"t": 0.1, "level": "error", "source": "agent-2", "kind": "lost",  # no step: absent
              "message": "gone"},
    "count": {"process": "agent-1", "counts": [{"topic": "x", "count": 3}], "rejected": 0,
              "name": "agent-1", "pid": 12, "host": "h", "argv": ["agent"], "started": 1.5,
              "ended": 2.5, "rss_start_kb": 10, "rss_end_kb": 11, "cpu_s": 0.1,
              "scheduler": {"policy": "normal", "priority": 0, "cpus": [0, 1]}},
    # a device-served plant's (docs/WIRE.md §8)
    "plant_torque": {"step": 3, "t": 0.003, "u": -2.5, "h": 0.001},
    "device_state": {"step": 4, "t": 0.004, "q": 0.1, "qd": -0.2, "f": 1.5},
    "device_latency": {"step": 3, "latency_s": 0.0004, "deadline_s": 0.001, "missed": False},
}
# values a lookalike trace holds where a field should be (1.0 as a step is left out: jsonschema
# counts an integral float as an integer, the reader does not, and no writer of ours makes one)
REPLACEMENTS = [None, "0.1", "x", True, [], {}, [1.0, None], 7, 0.5, "delivered"]


def variants(message: dict[str, Any]):  # noqa: ANN201 - a generator of messages
    """Each field replaced by each value, each field removed, and a list item replaced."""
    for key, value in itertools.product(message, REPLACEMENTS):
        changed = copy.deepcopy(message)
        changed[key] = value
        yield changed
    for key in message:
        yield {k: v for k, v in message.items() if k != key}
    for key, subs in (("links", ("from", "fate", "age")), ("counts", ("topic", "count")),
                      ("scheduler", ("policy", "priority", "cpus"))):
        if key not in message:
            continue
        for sub, value in itertools.product(subs, REPLACEMENTS):
            changed = copy.deepcopy(message)
            record = changed[key][0] if isinstance(changed[key], list) else changed[key]
            record[sub] = value
            yield changed


def test_conforms_agrees_with_jsonschema() -> None:
    checked = rejected = 0
    for kind, (_name, schema) in SCHEMAS.items():
        validator = jsonschema.Draft202012Validator(schema)
        assert conforms(kind, GOOD[kind]) and validator.is_valid(GOOD[kind])
        for message in variants(GOOD[kind]):
            assert conforms(kind, message) == validator.is_valid(message), (kind, message)
            checked += 1
            rejected += not validator.is_valid(message)
    assert checked > 550 and rejected > 300


def decoder_refusals(schema: dict[str, Any], path: str = "") -> list[str]:
    """What a viewer's JSON-Schema decoder (Foxglove's builds its message types from the
    schema) refuses in an object schema: a field without one type, an object without its
    properties, an array of arrays or of untyped items."""
    refused = []
    if schema.get("type") != "object" or not isinstance(schema.get("properties"), dict):
        return [f"{path or 'the message'}: not an object with properties"]
    for name, field in schema["properties"].items():
        where = f"{path}{name}"
        kind = field.get("type")
        if not isinstance(kind, str) or kind == "null":
            refused.append(f"{where}: type {kind!r}")
        elif kind == "object":
            refused += decoder_refusals(field, f"{where}.")
        elif kind == "array":
            item = field.get("items", {}).get("type")
            if item == "object":
                refused += decoder_refusals(field["items"], f"{where}[].")
            elif item not in ("boolean", "string", "number", "integer"):
                refused.append(f"{where}: items of type {item!r}")
    return refused


def test_every_schema_is_one_a_viewer_decodes() -> None:
    """issue 28: Foxglove listed `links.fate` (an enum without a type), `t` of events (a
    type union) and `counts` (a free-form map) as channels it could not decode."""
    refused = {kind: decoder_refusals(schema) for kind, (_name, schema) in SCHEMAS.items()}
    assert {kind: r for kind, r in refused.items() if r} == {}


def test_topics_outside_the_contract_are_not_judged() -> None:
    assert conforms(None, {"anything": None})
