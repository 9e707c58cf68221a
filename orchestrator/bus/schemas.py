"""The wire's JSON Schemas (docs/WIRE.md), one file per message in orchestrator/bus/wire/.

They are the spec: a participant nobody here wrote checks its messages against these files,
the trace carries them as its channels' schemas (`orchestrator.trace.contract`), and the
tests check every message the project sends against them.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

WIRE_SCHEMAS = Path(__file__).with_name("wire")


@functools.cache
def _file(kind: str) -> dict[str, Any]:
    return json.loads((WIRE_SCHEMAS / f"{kind}.schema.json").read_text())


def wire_schema(kind: str) -> dict[str, Any]:
    """The JSON Schema of one kind of message, as the trace carries it (its file without the
    ``$id``, which names the file in the spec)."""
    return {key: value for key, value in _file(kind).items() if key != "$id"}
