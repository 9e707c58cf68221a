"""`cosim inspect`: what a trace holds, recomputed from the trace alone.

The synchronisation metrics and link statistics come from
`orchestrator.trace.metrics.trace_metrics`, the function that writes summary.json,
so the two agree by construction. Topic counts come from the file's summary
(Statistics record) when the file is whole, sound and unfiltered; otherwise
from one more pass over the messages. What failed the reader's checks (damaged
chunks, with their byte ranges) and what did not fit the contract is reported,
never counted in.
"""

from __future__ import annotations

import fnmatch
import struct
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader

from orchestrator.bus.codec import decode
from orchestrator.bus.topics import parse_topic, short_topic, topic_kind
from orchestrator.errors import empty_selection
from orchestrator.trace.contract import FOREIGN
from orchestrator.trace.metrics import trace_metrics
from orchestrator.trace.reader import TraceContents, checked_message, iter_records

METADATA_SHOWN = ("run", "scenario", "graph", "seeds", "versions", "participants",
                  "recording", "end", "cut")
REPORTED_LEVELS = ("error", "warning")


def topic_matches(topic: str, pattern: str | None) -> bool:
    """Exact or glob match on the full topic or on the topic without cosim/<run>/."""
    if pattern is None:
        return True
    short = short_topic(topic)
    return any(name == pattern or fnmatch.fnmatchcase(name, pattern) for name in (topic, short))


def inspect_trace(path: Path, topic: str | None = None, t_from: float | None = None,
                  t_to: float | None = None) -> dict[str, Any]:
    """The whole report as one JSON-ready dict."""
    metrics, contents = trace_metrics(path, t_from, t_to)
    filtered = t_from is not None or t_to is not None
    sound = not (contents.truncated or contents.damaged)
    indexed = None if (filtered or not sound) else _summary_counts(path, contents.sound_chunks)
    h = (contents.metadata.get("run") or {}).get("step")
    if indexed is None or not metrics["simulated_time_s"]:
        # filtered, damaged, or without the states steps are counted from (a cut of some
        # topics): the span is that of the messages' own times
        counts, foreign, events, span = _scan(path, topic, t_from, t_to, h)
    else:
        counts, foreign = indexed
        events = _events_indexed(path, topic, counts, h)
        span = metrics["simulated_time_s"]
    schemas = {s.id: s.name for s in contents.schemas.values()}
    channel_schema = {c.topic: schemas.get(c.schema_id, "") for c in contents.channels.values()}
    topics = [
        {"topic": name, "kind": topic_kind(name), "schema": channel_schema.get(name, ""),
         "messages": n, "rate_per_s": n / span if span else None}
        for name, n in sorted(counts.items()) if topic_matches(name, topic)
    ]
    if topic is not None and not topics and not any(topic_matches(name, topic) for name in foreign):
        # one rule with `cosim filter` and --from/--to: a selection of nothing is refused
        raise empty_selection(f"--topic {topic}: no topic of the trace matches "
                              f"(it has {len(counts)} topics, e.g. {_example(counts)})",
                              contents.damage_note())
    links = {edge: stats for edge, stats in metrics["links"].items()
             if _edge_selected(edge, topic, counts)}
    return {
        "trace": str(path),
        "bytes": path.stat().st_size,
        "complete": sound,
        "truncated": contents.truncated,
        "read_error": contents.error,
        # byte ranges that failed their check (chunk CRC, decompression, section CRCs)
        "damaged": [d.as_dict() for d in contents.damaged],
        "messages_read": contents.messages,
        # read but left out of everything below: not fitting the contract
        "skipped": {"malformed_messages": contents.malformed_messages,
                    "malformed_metadata": contents.malformed_metadata,
                    "orphan_messages": contents.orphans},
        "selection": {"topic": topic, "from_s": t_from, "to_s": t_to, "span_s": span},
        "metadata": {name: contents.metadata[name] for name in METADATA_SHOWN
                     if name in contents.metadata},
        "topics": topics,
        # on the run's keys but not sent by the key's owner (forged or stray): left out
        # of the topics above and of every metric
        "foreign": [{"topic": name, "messages": n} for name, n in sorted(foreign.items())
                    if topic_matches(name, topic)],
        "links": links,
        "faults": events,
        "metrics": metrics,
    }


def _example(counts: dict[str, int]) -> str:
    """A topic to show how --topic is written (without the cosim/<run>/ prefix)."""
    return short_topic(min(counts)) if counts else "none"


def _edge_selected(edge: str, topic: str | None, counts: dict[str, int]) -> bool:
    if topic is None:
        return True
    receiver = edge.split("->")[1]
    return any(topic_matches(name, topic) for name in counts
               if (ref := parse_topic(name)) and ref.kind == "agent_control"
               and str(ref.node) == receiver)


def _summary_counts(path: Path, sound_chunks: set[int]) -> tuple[dict[str, int], dict[str, int]] | None:
    """Messages per topic, the owners' and the foreign, from the Statistics record;
    None if the file has none, or if its chunk index names a chunk the walk did not check
    (mcap's indexed reader, which reads the events, decompresses a chunk unbounded)."""
    try:
        with open(path, "rb") as stream:
            summary = make_reader(stream).get_summary()
    except (McapError, OSError, ValueError, EOFError, struct.error):
        return None
    if summary is None or summary.statistics is None:
        return None
    if any(index.chunk_start_offset not in sound_chunks for index in summary.chunk_indexes):
        return None
    counts: dict[str, int] = {}
    foreign: dict[str, int] = {}
    for channel_id, n in summary.statistics.channel_message_counts.items():
        channel = summary.channels.get(channel_id)
        if channel is not None:
            into = foreign if FOREIGN in channel.metadata else counts
            into[channel.topic] = into.get(channel.topic, 0) + n
    return counts, foreign


def _events_indexed(path: Path, topic: str | None, counts: dict[str, int],
                    h: float | None) -> list[dict]:
    """Warning and error events, read through the chunk index (only their chunks)."""
    wanted = [name for name in counts if topic_kind(name) == "event" and topic_matches(name, topic)]
    if not wanted:
        return []
    with open(path, "rb") as stream:
        found = [(channel.topic, decode(message.data)) for _s, channel, message
                 in make_reader(stream).iter_messages(topics=wanted)]
    return [_fault(name, event, h) for name, event in found if _is_fault(event)]


def _scan(path: Path, topic: str | None, t_from: float | None, t_to: float | None,
          h: float | None) -> tuple[dict[str, int], dict[str, int], list[dict], float | None]:
    """Counts per topic (owners', foreign), faults and the simulated span, by reading
    every message."""
    counts: dict[str, int] = {}
    foreign: dict[str, int] = {}
    events: list[dict] = []
    t_min = t_max = None  # of the clock's ticks
    any_min = any_max = None  # of every message's own t, while no clock has been seen
    timed = t_from is not None or t_to is not None
    contents = TraceContents()
    for name, record in iter_records(path, contents, include_foreign=True):
        if FOREIGN in contents.channels[record.channel_id].metadata:
            foreign[name] = foreign.get(name, 0) + 1
            continue
        kind = topic_kind(name)
        if timed or kind in ("event", "clock") or t_min is None:
            message = checked_message(name, record.data, contents)
            if message is None:
                continue
            t = message.get("t")
            if t_min is None and isinstance(t, int | float) and kind not in ("event", "count"):
                any_min = t if any_min is None else min(any_min, t)
                any_max = t if any_max is None else max(any_max, t)
            if timed and (t is None or (t_from is not None and t < t_from)
                          or (t_to is not None and t > t_to)):
                continue
            if kind == "event" and _is_fault(message) and topic_matches(name, topic):
                events.append(_fault(name, message, h))
            if kind == "clock" and t is not None:
                t_min = t if t_min is None else min(t_min, t)
                t_max = t if t_max is None else max(t_max, t)
        counts[name] = counts.get(name, 0) + 1
    if t_max is None:  # no clock (a cut of some topics): the span of the messages' own times
        t_min, t_max = any_min, any_max
    span = None if t_max is None or t_min is None else t_max - t_min + (h or 0.0)
    return counts, foreign, events, span


def _is_fault(event: Any) -> bool:
    return isinstance(event, dict) and event.get("level") in REPORTED_LEVELS


def _fault(topic: str, event: dict[str, Any], h: float | None) -> dict[str, Any]:
    """The event, with its time from its step (t_k = k h) when it was sent without one (an
    agent's numerical fault): the time is known, so the report shows it."""
    fault = {"topic": topic, **event}
    step = event.get("step")
    if event.get("t") is None and isinstance(step, int) and not isinstance(step, bool) \
            and isinstance(h, int | float):
        fault["t"] = step * h
    return fault
