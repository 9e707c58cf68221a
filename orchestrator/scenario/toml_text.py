"""Scenario TOML read into tables: a file's text, a `--set`/`--vary` value, a `--set` override;
refused in one line where it is not TOML or nests deeper than any scenario key."""

from __future__ import annotations

import tomllib
from typing import Any

from orchestrator.errors import ScenarioError

MAX_NESTING = 16  # tables and arrays inside each other; the defaults go 4 deep (graph.edges)


def parse_override(text: str) -> tuple[list[str], Any]:
    """'control.c=200' -> (['control', 'c'], 200); the value is read as TOML, else as a string."""
    if "=" not in text:
        raise ScenarioError(f"--set {text}: expected key=value")
    key, raw = text.split("=", 1)
    value = parse_toml_value(raw, f"--set {text}")
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ScenarioError(f"--set {text}: empty key")
    return parts, value


def nesting_depth(value: Any) -> int:
    """How many tables and arrays deep VALUE goes, without recursion (a hostile file nests 10**5)."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict | list):
            depth += 1
            deepest = max(deepest, depth)
            stack.extend((v, depth) for v in (item.values() if isinstance(item, dict) else item))
    return deepest


def _check_nesting(source: str, document: Any) -> None:
    if nesting_depth(document) > MAX_NESTING:
        raise ScenarioError(f"{source}: tables and arrays nested more than {MAX_NESTING} deep; "
                            "no scenario key holds that")


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """TOML text as a table, refused in one line if it is not TOML or nests too deep (tomllib
    recurses once per level: 1000 arrays deep end in RecursionError)."""
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{source}: tables and arrays nested more than {MAX_NESTING} deep; "
                            "no scenario key holds that") from None
    _check_nesting(source, document)
    return document


def parse_toml_value(raw: str, source: str) -> Any:
    """The value of `--set key=RAW` or `--vary key=RAW`: read as TOML, else as a string."""
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw
    except RecursionError:
        raise ScenarioError(f"{source}: nested more than {MAX_NESTING} deep") from None
    _check_nesting(source, value)
    return value
