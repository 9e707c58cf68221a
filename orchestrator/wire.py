"""Decoding and checking messages from the bus: anything malformed is rejected, never trusted.

A process that receives a message it cannot use counts it and goes on; it
never raises on foreign traffic.
"""

from __future__ import annotations

import math
from typing import Any

import orjson


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _step(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def decode(payload: bytes) -> dict[str, Any] | None:
    try:
        message = orjson.loads(payload)  # rejects NaN/Infinity tokens and >64-bit integers
    except (orjson.JSONDecodeError, RecursionError):
        return None
    return message if isinstance(message, dict) else None


def state_message(payload: bytes) -> dict[str, Any] | None:
    """A {step, t, q, qd} message with finite numbers, else None."""
    message = decode(payload)
    if message is None or not _step(message.get("step")):
        return None
    if not all(_number(message.get(key)) for key in ("t", "q", "qd")):
        return None
    return message


def control_message(payload: bytes) -> dict[str, Any] | None:
    """An agent's control with a finite u, else None."""
    message = decode(payload)
    if message is None or not _step(message.get("step")) or not _number(message.get("u")):
        return None
    return message


def clock_message(payload: bytes) -> dict[str, Any] | None:
    message = decode(payload)
    if message is None or not _step(message.get("step")) or not _number(message.get("t")):
        return None
    return message
