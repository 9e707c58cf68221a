"""The truth bundle: one message per step on the bus, the contract's per-plant messages in the trace."""

from __future__ import annotations

import pytest

from orchestrator.bus.codec import decode, encode
from orchestrator.bus.topics import Topics
from orchestrator.bus.truths import expand_truths, truth_bundle, truth_message

TOPICS = Topics("r1")


def test_a_bundle_expands_into_the_per_plant_messages_byte_for_byte() -> None:
    forces = {1: 0.1 + 0.2, 2: -3.141592653589793e-7, 10: 2.0}
    k, t = 1234, 1234 * 1e-3
    records = expand_truths(TOPICS, decode(truth_bundle(k, t, forces)))
    assert records == [(TOPICS.plant_truth(i), encode(truth_message(k, t, f)), truth_message(k, t, f))
                       for i, f in forces.items()]


def test_step_zero_and_a_null_force_expand_as_per_plant_messages_have_them() -> None:
    records = expand_truths(TOPICS, decode(truth_bundle(0, 0.0, {1: float("nan")})))
    assert records == [("cosim/r1/plant/1/truth", b'{"step":0,"t":0.0,"f":null}',
                        {"step": 0, "t": 0.0, "f": None})]


@pytest.mark.parametrize("payload", [
    b"not json", b"[]", b'{"step":1,"t":0.001}', b'{"step":-1,"t":0.0,"f":{}}',
    b'{"step":true,"t":0.0,"f":{}}', b'{"step":1,"t":"0","f":{}}', b'{"step":1,"t":0.001,"f":[1.0]}',
    b'{"step":1,"t":0.001,"f":{"x":1.0}}', b'{"step":1,"t":0.001,"f":{"1":"1.0"}}',
])
def test_anything_else_is_not_a_bundle(payload: bytes) -> None:
    assert expand_truths(TOPICS, decode(payload)) is None
