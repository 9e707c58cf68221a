"""`cosim filter`: a trace cut down to some topics and a stretch of simulated time.

The cut is a valid, indexed MCAP written like a repair (`orchestrator.trace.rewrite`):
every metadata record of the source is kept, and one more, `cut`, says what
was selected from which file. A time bound selects on the messages' own
simulated time `t` (the viewer's, Foxglove's messages, on their log time, which is
simulated time); messages without one (publish counts) are kept only when no time
bound is given.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from mcap.records import Message

from orchestrator.bus.codec import decode
from orchestrator.bus.topics import is_viewer_topic
from orchestrator.trace.inspect import topic_matches
from orchestrator.trace.rewrite import Rewritten, rewrite


def _in_window(name: str, record: Message, t_from: float | None, t_to: float | None) -> bool:
    message = decode(record.data)
    t = None if message is None else message.get("t")
    if t is None and is_viewer_topic(name):  # Foxglove's messages: their log time is simulated time
        t = record.log_time / 1e9
    if not isinstance(t, int | float) or isinstance(t, bool) or not math.isfinite(t):
        return False
    return (t_from is None or t >= t_from) and (t_to is None or t <= t_to)


def cut_trace(source: Path, target: Path, topic: str | None = None,
              t_from: float | None = None, t_to: float | None = None) -> Rewritten:
    timed = t_from is not None or t_to is not None
    selected: dict[str, bool] = {}  # per topic, so the pattern is matched once

    def keep(name: str, record: Message) -> bool:
        wanted = selected.get(name)
        if wanted is None:
            wanted = selected[name] = topic_matches(name, topic)
        return wanted and (not timed or _in_window(name, record, t_from, t_to))

    def record(messages: int) -> dict[str, dict[str, str]]:
        cut: dict[str, Any] = {"source": str(source), "topic": topic, "from_s": t_from,
                               "to_s": t_to, "messages": messages}
        return {"cut": {"json": json.dumps(cut, sort_keys=True)}}

    return rewrite(source, target, keep, record)
