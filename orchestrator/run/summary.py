"""summary.json of a run, written whole or not at all."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from orchestrator.outputs import replace_file


def write_summary(out: Path, summary: dict[str, Any]) -> Path:
    """summary.json, whole or not at all: a disk that fills up leaves no file cut short."""
    return replace_file(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
