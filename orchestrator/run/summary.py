"""summary.json of a run, written whole or not at all."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def write_summary(out: Path, summary: dict[str, Any]) -> Path:
    """summary.json, whole or not at all: a disk that fills up leaves no file cut short."""
    path = out / "summary.json"
    partial = out / ".summary.json.partial"
    try:
        partial.write_text(json.dumps(summary, indent=2) + "\n")
        partial.replace(path)
    except OSError:
        partial.unlink(missing_ok=True)
        raise
    return path
