"""`cosim repair`: rewrite a trace cut short or damaged as a valid, indexed MCAP.

Every record that passes the reader's checks is kept (`orchestrator.trace.rewrite`):
everything up to the last complete record of a file cut short, and every sound
chunk of a damaged file; the damaged chunks are dropped and reported with their
byte ranges and the messages their indexes say they held.
"""

from __future__ import annotations

from pathlib import Path

from orchestrator.trace.rewrite import Rewritten, rewrite


def repair(source: Path, target: Path) -> Rewritten:
    return rewrite(source, target)


def source_state(result: Rewritten) -> str:
    """What was wrong with the source and what the repair dropped, in one line."""
    source = result.source
    parts = []
    if source.truncated:
        parts.append(f"cut short ({source.error}); kept everything up to the last complete record")
    parts += [f"DAMAGED: dropped the {damage.describe()}" for damage in source.damaged]
    if source.orphans:
        parts.append(f"dropped {source.orphans} messages on channels declared nowhere readable")
    if source.damaged:
        parts.append("kept every part that passed its check")
    if source.malformed_metadata:
        parts.append(f"kept the malformed metadata records {', '.join(source.malformed_metadata)} "
                     f"as they were")
    return "; ".join(parts) if parts else "was complete and sound: nothing dropped"
