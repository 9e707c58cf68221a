"""The codec of the wire: compact JSON out, checked decoders in.

Encoding uses orjson, which writes the shortest repr that round-trips every
double exactly and is much faster than the json module on the per-step hot
path (docs/BENCHMARKS.md, "Levers"). Decoding never trusts: a process that
receives a message it cannot use counts it and goes on; it never raises on
foreign traffic. The trace tools decode with the same `decode`.
"""

from __future__ import annotations

import math
from typing import Any

import orjson


def encode(message: dict[str, Any]) -> bytes:
    """A message as compact JSON bytes (NaN and infinities become null)."""
    return orjson.dumps(message)


# The checks below run for every message of every step (about 40 calls a step in an agent):
# exact types, not isinstance, since decoded JSON holds only exact ints and floats (and a bool
# is no number here), and no generator, each a call of its own.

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


def state_message(payload: bytes) -> dict[str, Any] | None:
    """A {step, t, q, qd} message with finite numbers, else None."""
    message = decode(payload)
    if message is None:
        return None
    get = message.get
    if not (_step(get("step")) and _number(get("t")) and _number(get("q")) and _number(get("qd"))):
        return None
    return message


def control_message(payload: bytes) -> dict[str, Any] | None:
    """An agent's control with a finite u, else None."""
    message = decode(payload)
    if message is None or not _step(message.get("step")) or not _number(message.get("u")):
        return None
    return message


def clock_message(payload: bytes) -> dict[str, Any] | None:
    """A clock tick {step, t}, else None."""
    message = decode(payload)
    if message is None or not _step(message.get("step")) or not _number(message.get("t")):
        return None
    return message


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
