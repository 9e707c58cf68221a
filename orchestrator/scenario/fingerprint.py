"""What the participants of a run compare at step −1: their resolved scenarios, key by key.

Each process resolves the scenario itself (file, `extends`, `--set` and the flags it was given),
so one started with other options runs another network while the trace's metadata, written
from the recorder's copy, says otherwise. Every hello carries the sender's `scenario_leaves`;
the orchestrator refuses to start step 0 with anyone whose leaves differ from its own, and names
the keys (orchestrator/bus/handshake.py).

A leaf is a dotted key of the resolved document (``links.default.p``, ``links."0->3".delay``)
with its value; a value longer than SHOWN_MAX characters of JSON (a matrix, the edge list) is
carried as a digest. A plant's ``fmu`` is the digest of the file's bytes, not its path: the same
FMU at another path on another machine agrees, another FMU at the same path does not.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Any

SHOWN_MAX = 64  # characters of JSON: a leaf longer than this travels as its digest
BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def digest(value: Any) -> str:
    return "sha256:" + hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:16]


def file_digest(path: Path) -> str:
    """The digest of a file's bytes, read in chunks (an FMU can be large)."""
    sha = hashlib.sha256()
    with path.open("rb") as stream:
        while chunk := stream.read(1 << 20):
            sha.update(chunk)
    return "sha256:" + sha.hexdigest()[:16]


def _dotted(prefix: str, key: str) -> str:
    part = key if BARE_KEY.fullmatch(key) else json.dumps(key)  # links."0->3", as TOML writes it
    return f"{prefix}.{part}" if prefix else part


def _leaf(value: Any) -> Any:
    return value if len(json.dumps(value)) <= SHOWN_MAX else digest(value)


def scenario_leaves(document: dict[str, Any], repo_root: Path) -> dict[str, Any]:
    """Every leaf of a resolved scenario document, by dotted key; plants' FMUs by content."""
    leaves: dict[str, Any] = {}

    def walk(prefix: str, table: dict[str, Any]) -> None:
        for key in sorted(table):
            value, path = table[key], _dotted(prefix, key)
            if isinstance(value, dict) and value:
                walk(path, value)
            else:
                leaves[path] = _leaf(value)

    walk("", document)
    for name, plant in document.get("plants", {}).items():
        if isinstance(plant, dict) and isinstance(plant.get("fmu"), str):
            fmu = Path(plant["fmu"])
            fmu = fmu if fmu.is_absolute() else repo_root / fmu
            if fmu.is_file():
                leaves[_dotted(_dotted("plants", name), "fmu")] = file_digest(fmu)
    return leaves
