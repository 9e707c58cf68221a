"""Scenario values -> values an FMU variable of a given FMI type and shape takes.

Every FMI 2.0 / 3.0 type a parameter can have is accepted: Float32/64 (Real),
Int8..UInt64 (Integer), Boolean, String and Enumeration (by item name or
value).  Nothing is coerced: ``true`` is no Float64 and ``"1.5"`` no number.
Arrays (FMI 3.0) take a flat row-major list or nested lists of the
variable's shape.  A refusal is a ``ValueProblem`` whose text says what was
expected and what was given; the caller names the file and the variable.
"""

from __future__ import annotations

import math
from typing import Any

from fmpy.model_description import ModelVariable

FLOAT_TYPES = frozenset({"Real", "Float64", "Float32"})
_FLOAT32_MAX = 3.4028234663852886e38
# Ranges of the integer types; FMI 2's Integer and Enumeration are 32-bit, FMI 3's enumerations Int64.
_INT_RANGES = {
    "Int8": (-(2**7), 2**7 - 1), "UInt8": (0, 2**8 - 1),
    "Int16": (-(2**15), 2**15 - 1), "UInt16": (0, 2**16 - 1),
    "Int32": (-(2**31), 2**31 - 1), "UInt32": (0, 2**32 - 1),
    "Int64": (-(2**63), 2**63 - 1), "UInt64": (0, 2**64 - 1),
    "Integer": (-(2**31), 2**31 - 1),
}
SETTABLE_TYPES = FLOAT_TYPES | set(_INT_RANGES) | {"Boolean", "String", "Enumeration"}


class ValueProblem(ValueError):
    """A scenario value the variable cannot take; the message says why."""


def _given(value: Any) -> str:
    kind = {bool: "a boolean", str: "a string", int: "an integer", float: "a float",
            list: "a list", dict: "a table"}.get(type(value), type(value).__name__)
    text = repr(value) if not isinstance(value, bool) else str(value).lower()
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({kind})"


def _items(var: ModelVariable) -> dict[str, int]:
    declared = var.declaredType
    return {item.name: int(item.value) for item in (declared.items if declared else [])}


def _bound(var: ModelVariable, which: str) -> str | None:
    value = getattr(var, which, None)
    if value is None and var.declaredType is not None:
        value = getattr(var.declaredType, which, None)
    return value


def describe(var: ModelVariable, shape: tuple[int, ...]) -> str:
    """'Float64', 'Float64 of shape [2, 2]', 'Enumeration (off=0, on=1)', with min/max."""
    text = var.type
    if var.type == "Enumeration":
        text += " (" + ", ".join(f"{k}={v}" for k, v in _items(var).items()) + ")"
    if shape:
        text += f" of shape [{', '.join(map(str, shape))}]"
    low, high = _bound(var, "min"), _bound(var, "max")
    if low is not None or high is not None:
        text += f" in [{low if low is not None else '-inf'}, {high if high is not None else 'inf'}]"
    return text


def _check_range(var: ModelVariable, number: float | int) -> None:
    low, high = _bound(var, "min"), _bound(var, "max")
    if low is not None and number < float(low):
        raise ValueProblem(f"{number!r} is below the minimum {low}")
    if high is not None and number > float(high):
        raise ValueProblem(f"{number!r} is above the maximum {high}")


def scalar(var: ModelVariable, value: Any) -> Any:
    """The one value of a scalar (or one array element) of ``var``'s type."""
    t = var.type
    if t in FLOAT_TYPES:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueProblem(f"got {_given(value)}; expected a number")
        number = float(value)
        if math.isnan(number):
            # FMI gives no way to declare NaN meaningful, and it passes no min/max check.
            raise ValueProblem("got nan; a parameter must be a number, not NaN")
        if t == "Float32" and math.isfinite(number) and abs(number) > _FLOAT32_MAX:
            raise ValueProblem(f"{number!r} does not fit a Float32")
        _check_range(var, number)
        return number
    if t in _INT_RANGES or t == "Enumeration":
        if t == "Enumeration" and isinstance(value, str):
            items = _items(var)
            if value not in items:
                raise ValueProblem(f"got {_given(value)}; the items are {', '.join(items)}")
            return items[value]
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueProblem(f"got {_given(value)}; expected an integer"
                               + (" or an item name" if t == "Enumeration" else ""))
        if t == "Enumeration":
            if value not in _items(var).values():
                raise ValueProblem(f"{value} is no item's value; the items are "
                                   + ", ".join(f"{k}={v}" for k, v in _items(var).items()))
        else:
            low, high = _INT_RANGES[t]
            if not low <= value <= high:
                raise ValueProblem(f"{value} does not fit a {t} [{low}, {high}]")
        _check_range(var, value)
        return value
    if t == "Boolean":
        if not isinstance(value, bool):
            raise ValueProblem(f"got {_given(value)}; expected true or false")
        return value
    if t == "String":
        if not isinstance(value, str):
            raise ValueProblem(f"got {_given(value)}; expected a string")
        return value
    raise ValueProblem(f"a {t} variable cannot be set from a scenario")


def _nested(var: ModelVariable, value: Any, shape: tuple[int, ...], at: tuple[int, ...],
            out: list[Any]) -> None:
    if not shape:
        if isinstance(value, list):
            raise ValueProblem(f"element {list(at)} is a list; the nesting is deeper than the shape")
        try:
            out.append(scalar(var, value))
        except ValueProblem as e:
            raise ValueProblem(f"element {list(at)} (1-based): {e}") from None
        return
    where = f"at {list(at)} " if at else ""
    if not isinstance(value, list):
        raise ValueProblem(f"{where}got {_given(value)} where a list of {shape[0]} is needed")
    if len(value) != shape[0]:
        raise ValueProblem(f"{where}a list of {len(value)} where {shape[0]} are needed")
    for i, item in enumerate(value, start=1):
        _nested(var, item, shape[1:], (*at, i), out)


def typed_value(var: ModelVariable, shape: tuple[int, ...], value: Any) -> Any:
    """A scalar for a scalar variable; the flat row-major list of elements for an array."""
    if not shape:
        if isinstance(value, list):
            raise ValueProblem(f"got a list of {len(value)}; the variable is a scalar")
        return scalar(var, value)
    size = math.prod(shape)
    if not isinstance(value, list):
        raise ValueProblem(f"got {_given(value)}; expected a list of {size} (flat, row-major) "
                           f"or nested lists of shape {list(shape)}")
    out: list[Any] = []
    if len(shape) == 1 or any(isinstance(v, list) for v in value):
        _nested(var, value, shape, (), out)
        return out
    if len(value) != size:  # flat, row-major
        raise ValueProblem(f"got a flat list of {len(value)}; expected {size} "
                           f"(row-major) or nested lists of shape {list(shape)}")
    for i, item in enumerate(value, start=1):
        try:
            out.append(scalar(var, item))
        except ValueProblem as e:
            raise ValueProblem(f"element {i} of the flat list: {e}") from None
    return out
