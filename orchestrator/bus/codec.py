"""The codec of the wire: compact JSON out, checked decoders in.

Encoding uses orjson, which writes the shortest repr that round-trips every
double exactly and is much faster than the json module on the per-step hot
path (docs/BENCHMARKS.md, "Levers"). Decoding never trusts: a process that
receives a message it cannot use counts it and goes on; it never raises on
foreign traffic. The trace tools decode with the same `decode`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import Any

import orjson

# A message as compact JSON bytes (NaN and infinities become null): orjson's own function, not
# a wrapper around it, since every message of every step passes here and in a running process
# each Python call costs about a microsecond (docs/BENCHMARKS.md, "Calls per step")
encode: Callable[[Any], bytes] = orjson.dumps

# exact types, not isinstance: decoded JSON holds only exact ints and floats (a bool is no number)
_NUMBERS = (int, float)
_isfinite = math.isfinite
_loads = orjson.loads
_BAD_JSON = (orjson.JSONDecodeError, RecursionError)


def _number(value: Any) -> bool:
    kind = type(value)
    return (kind is float and math.isfinite(value)) or kind is int


def _step(value: Any) -> bool:
    return type(value) is int and value >= 0


def decode(payload: bytes) -> dict[str, Any] | None:
    """A JSON object, or None for anything else."""
    try:
        message = orjson.loads(payload)  # rejects NaN/Infinity tokens and >64-bit integers
    except (orjson.JSONDecodeError, RecursionError):
        return None
    return message if isinstance(message, dict) else None


def _step_and_numbers(payload: bytes, numbers: tuple[str, ...]) -> dict[str, Any] | None:
    """A JSON object with a step (an integer ≥ 0) and each of ``numbers`` finite, else None.

    The three decoders below are this function with their fields (`functools.partial`, whose
    call is no Python frame of its own): they run for every message of every step, so
    `decode`, `_step` and `_number` are written out here (the same checks).
    """
    try:
        message = _loads(payload)
    except _BAD_JSON:
        return None
    if type(message) is not dict:
        return None
    step = message.get("step")
    if type(step) is not int or step < 0:
        return None
    for name in numbers:
        value = message.get(name)
        if type(value) not in _NUMBERS or not _isfinite(value):
            return None
    return message


# A {step, t, q, qd} message with finite numbers (a plant's or an agent's state), else None.
state_message: Callable[[bytes], dict[str, Any] | None] = partial(_step_and_numbers, numbers=("t", "q", "qd"))
# An agent's control with a finite u, else None.
control_message: Callable[[bytes], dict[str, Any] | None] = partial(_step_and_numbers, numbers=("u",))
# A clock tick {step, t}, else None.
clock_message: Callable[[bytes], dict[str, Any] | None] = partial(_step_and_numbers, numbers=("t",))


def published_counts(counts: dict[str, int]) -> list[dict[str, Any]]:
    """A process's per-topic totals as the `count` message carries them (a map is an array of
    records in the trace contract, orchestrator/trace/contract.py), in topic order."""
    return [{"topic": topic, "count": n} for topic, n in sorted(counts.items())]


def counts_of(message: dict[str, Any]) -> dict[str, int] | None:
    """topic -> total of a `count` message; None if its `counts` is not the contract's array."""
    counts = message.get("counts")
    if not isinstance(counts, list):
        return None
    out: dict[str, int] = {}
    for record in counts:
        if not (isinstance(record, dict) and isinstance(record.get("topic"), str)
                and type(record.get("count")) is int):
            return None
        out[record["topic"]] = record["count"]
    return out


def control_problem(payload: bytes) -> str:
    """What makes an agent's control unusable (`control_message` refused it), in words for the
    line that names the agent (docs/WIRE.md §3: `agent_control`)."""
    message = decode(payload)
    if message is None:
        return "is not a JSON object"
    for name, check, what in (("step", _step, "an integer ≥ 0"), ("u", _number, "a finite number")):
        if name not in message:
            return f"has no {name} ({what})"
        if not check(message[name]):
            shown = repr(message[name])
            return f"has {name} = {shown[:40] + '...' if len(shown) > 40 else shown}, not {what}"
    return "is not an agent_control message"
