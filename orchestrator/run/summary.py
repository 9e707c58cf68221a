"""summary.json of a run, written whole or not at all; what its recording check says."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from orchestrator.outputs import replace_file


def write_summary(out: Path, summary: dict[str, Any]) -> Path:
    """summary.json, whole or not at all: a disk that fills up leaves no file cut short."""
    return replace_file(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())


def why_incomplete(check: dict[str, Any]) -> str:
    """Why a recording is not complete, in a few words: the publishers that sent no counts of
    what they published (they did not finish: hung, killed), and the topics short of messages."""
    why = []
    if missing := check.get("missing_publishers"):
        why.append(f"no counts from {', '.join(missing)}: {'it' if len(missing) == 1 else 'they'} "
                   "did not finish the run (hung or killed), so what "
                   f"{'it' if len(missing) == 1 else 'they'} published is not known")
    if short := check.get("mismatched_topics"):
        topic, n = next(iter(short.items()))
        more = f" and {len(short) - 1} more topics" if len(short) > 1 else ""
        why.append(f"{topic}: {n.get('recorded')} of {n.get('published')} recorded{more}")
    if check.get("published") is None:
        why.append("the recorder did not finish the trace")
    return "; ".join(why) or "see summary.json 'recording'"
