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


# The three decoders below run for every message of every step: each is one Python call, with
# `decode`, `_step` and `_number` written out in it (the same checks).

def state_message(payload: bytes) -> dict[str, Any] | None:
    """A {step, t, q, qd} message with finite numbers, else None."""
    try:
        message = _loads(payload)
    except _BAD_JSON:
        return None
    if type(message) is not dict:
        return None
    get = message.get
    step, t, q, qd = get("step"), get("t"), get("q"), get("qd")
    if (type(step) is int and step >= 0 and type(t) in _NUMBERS and type(q) in _NUMBERS
            and type(qd) in _NUMBERS and _isfinite(t) and _isfinite(q) and _isfinite(qd)):
        return message
    return None


def control_message(payload: bytes) -> dict[str, Any] | None:
    """An agent's control with a finite u, else None."""
    try:
        message = _loads(payload)
    except _BAD_JSON:
        return None
    if type(message) is not dict:
        return None
    step, u = message.get("step"), message.get("u")
    if type(step) is int and step >= 0 and type(u) in _NUMBERS and _isfinite(u):
        return message
    return None


def clock_message(payload: bytes) -> dict[str, Any] | None:
    """A clock tick {step, t}, else None."""
    try:
        message = _loads(payload)
    except _BAD_JSON:
        return None
    if type(message) is not dict:
        return None
    step, t = message.get("step"), message.get("t")
    if type(step) is int and step >= 0 and type(t) in _NUMBERS and _isfinite(t):
        return message
    return None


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
