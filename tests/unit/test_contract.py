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
                                {"from": 2, "fate": "dropped", "age": None}]},
    "clock": {"step": 3, "t": 0.003},
    "event": {"t": 0.1, "step": None, "level": "error", "source": "agent-2", "kind": "lost",
              "message": "gone"},
    "count": {"process": "agent-1", "counts": {"x": 3}},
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
    if "links" in message:
        for sub, value in itertools.product(("from", "fate", "age"), REPLACEMENTS):
            changed = copy.deepcopy(message)
            changed["links"][0][sub] = value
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
    assert checked > 400 and rejected > 200


def test_topics_outside_the_contract_are_not_judged() -> None:
    assert conforms(None, {"anything": None})
