"""The points of a sweep: `--vary` parsed into axes, and their combinations times the seeds.

`KEY=START:STOP:STEP` is a range with STOP included (the numbers are read as
decimals, so 0:0.9:0.1 gives 0.3, not 0.30000000000000004); `KEY=V1,V2,...` a
list, each value read as TOML like `--set` reads it. `K1+K2=A1+B1,A2+B2` varies
two keys together (one axis: the Gilbert-Elliott pairs of a given mean loss).
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from typing import Any

from orchestrator.errors import UsageError
from orchestrator.scenario.toml_text import parse_toml_value

SEED_KEY = "simulation.seed"  # set by --seeds, never varied
# A sweep's points are each checked (a scenario load) before any runs, and each run takes
# seconds at least: 10,000 points is hours of runs already; more is refused before any is made.
MAX_POINTS = 10_000


@dataclass(frozen=True)
class Axis:
    """One --vary: the keys it sets (one, or several varied together) and their values."""

    keys: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]  # one tuple per value, one entry per key


@dataclass(frozen=True)
class Point:
    """One run of the sweep: a value for every varied key, and a seed."""

    values: tuple[tuple[str, Any], ...]  # (key, value) in the order of the axes
    seed: int

    @property
    def key(self) -> str:
        """The point's name in the journal, the same on every machine and every rerun."""
        return json.dumps([list(map(list, self.values)), self.seed], separators=(",", ":"))

    def overrides(self) -> list[str]:
        return [f"{key}={toml_value(value)}" for key, value in self.values]


def toml_value(value: Any) -> str:
    """A value as --set reads it back: TOML, with strings quoted."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    return json.dumps(value)  # a JSON string is a TOML basic string


def _scalar(text: str, where: str) -> Any:
    text = text.strip()
    if not text:
        raise UsageError(f"--vary {where}: an empty value")
    return parse_toml_value(text, f"--vary {where}")  # a bare word (gilbert_elliott) stays a string


def _number(text: str, where: str) -> Decimal:
    try:
        return Decimal(text.strip())
    except InvalidOperation:
        raise UsageError(f"--vary {where}: {text.strip()!r} is not a number") from None


def parse_range(text: str, where: str) -> list[int | float]:
    """START:STOP:STEP, STOP included; ints if all three are ints."""
    parts = text.split(":")
    if len(parts) != 3:
        raise UsageError(f"--vary {where}: a range is START:STOP:STEP")
    start, stop, step = (_number(p, where) for p in parts)
    if not all(n.is_finite() for n in (start, stop, step)):
        raise UsageError(f"--vary {where}: a range's bounds and step must be finite")
    if step == 0:
        raise UsageError(f"--vary {where}: the step is zero")
    if (stop - start) * step < 0:
        raise UsageError(f"--vary {where}: the step {step} goes away from STOP {stop} "
                         f"(wrong sign: the range is empty)")
    count = int((stop - start) / step) + 1
    if count > MAX_POINTS:  # refused before a value is made: 1:1e12:1 would fill the memory
        raise UsageError(f"--vary {where}: {count} values, more than the {MAX_POINTS} points a sweep "
                         "may have; take a coarser STEP")
    whole = all("." not in p and "e" not in p.lower() for p in parts)
    values = [start + i * step for i in range(count)]
    return [int(v) for v in values] if whole else [float(v) for v in values]


def parse_axis(text: str) -> Axis:
    """One --vary KEY=SPEC."""
    if "=" not in text:
        raise UsageError(f"--vary {text}: expected KEY=V1,V2,... or KEY=START:STOP:STEP")
    key_text, spec = text.split("=", 1)
    keys = tuple(k.strip() for k in key_text.split("+"))
    if not all(keys):
        raise UsageError(f"--vary {text}: an empty key")
    if SEED_KEY in keys:
        raise UsageError(f"--vary {text}: the seeds are set by --seeds N")
    if not spec.strip():
        raise UsageError(f"--vary {text}: no values")
    if len(keys) == 1 and ":" in spec and "," not in spec and not spec.strip().startswith(("\"", "'")):
        return Axis(keys, tuple((v,) for v in parse_range(spec, text)))
    values = []
    for item in spec.split(","):
        parts = item.split("+") if len(keys) > 1 else [item]
        if len(parts) != len(keys):
            raise UsageError(f"--vary {text}: {item.strip()!r} has {len(parts)} values for "
                             f"{len(keys)} keys (write V1+V2 for K1+K2)")
        values.append(tuple(_scalar(p, text) for p in parts))
    return Axis(keys, tuple(values))


def parse_axes(texts: list[str]) -> list[Axis]:
    axes = [parse_axis(t) for t in texts]
    seen: set[str] = set()
    for axis in axes:
        for key in axis.keys:
            if key in seen:
                raise UsageError(f"--vary: {key} is varied twice")
            seen.add(key)
    if not axes:
        raise UsageError("--vary: give at least one KEY=VALUES")
    return axes


def point_count(axes: list[Axis], seeds: list[int]) -> int:
    return math.prod(len(axis.values) for axis in axes) * len(seeds)


def points(axes: list[Axis], seeds: list[int]) -> list[Point]:
    """Every combination of the axes' values, each for every seed; in a fixed order. At most
    MAX_POINTS: more is refused in one line, before any point is made."""
    count = point_count(axes, seeds)
    if count > MAX_POINTS:
        sizes = " x ".join(str(len(axis.values)) for axis in axes)
        raise UsageError(f"--vary, --seeds: {sizes} values x {len(seeds)} seeds = {count} points, more "
                         f"than the {MAX_POINTS} a sweep may have")
    grid = []
    for combination in itertools.product(*(axis.values for axis in axes)):
        values = tuple((key, value) for axis, entry in zip(axes, combination, strict=True)
                       for key, value in zip(axis.keys, entry, strict=True))
        grid.extend(Point(values, seed) for seed in seeds)
    return grid


def varied_keys(axes: list[Axis]) -> list[str]:
    return [key for axis in axes for key in axis.keys]
