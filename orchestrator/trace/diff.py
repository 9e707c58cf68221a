"""`cosim diff`: where two traces first differ, and by how much per signal.

Messages are matched per topic (without the `cosim/<run>/` prefix) and step,
and compared by their JSON content; log and publish times are ignored, and so
are the bookkeeping topics (publish counts, lifecycle events), the viewer's
log (`viz/log`: the run's mode and its lifecycle events) and metadata records.
The viewer's scene and frames (`viz/scene`, `viz/tf`) are compared like the
rest, matched by the step of their log time (each is made from one step's
messages, `orchestrator.trace.viewer`), so a run that draws something else
than its reference is not called identical.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from itertools import zip_longest
from pathlib import Path
from typing import Any

from orchestrator.bus.codec import decode
from orchestrator.bus.topics import is_viewer_topic, parse_topic, short_topic
from orchestrator.trace.export import flatten
from orchestrator.trace.reader import TraceContents, iter_records

# a device's traffic (docs/WIRE.md §8) carries what plant/<i>/state and plant/<i>/truth
# record, which are compared; its latencies are wall times, as log times are
IGNORED_KINDS = ("count", "event", "plant_torque", "device_state", "device_latency")
IGNORED_VIEWER = "/viz/log"
IGNORED = ["cosim/<run>/count/* (publish counts)", "cosim/<run>/events/* (lifecycle events)",
           "cosim/<run>/viz/log (the viewer's log: the run's mode and lifecycle events)",
           "cosim/<run>/plant/<i>/torque, plant/<i>/latency and device/<i>/state (a device's "
           "traffic: its plant's state and truth are compared)",
           "metadata records (run, participants, versions, recording, end, ...)",
           "log and publish times"]


@dataclass
class Difference:
    identical: bool = True
    first: tuple[int, str] | None = None  # (step, topic) of the first differing message
    first_fields: list[str] = field(default_factory=list)
    compared: int = 0
    only_in_a: int = 0
    only_in_b: int = 0
    first_missing: tuple[int, str, str] | None = None  # (step, topic, "A"/"B" holding it)
    max_abs: dict[str, float] = field(default_factory=dict)  # "kind.field" -> max |a - b|
    mismatches: dict[str, int] = field(default_factory=dict)  # non-numeric fields
    truncated: list[str] = field(default_factory=list)
    damaged: dict[str, str] = field(default_factory=dict)  # path -> what failed its check
    configuration: list[tuple[str, Any, Any]] = field(default_factory=list)  # (key, A, B)

    def as_dict(self) -> dict[str, Any]:
        return {
            "identical": self.identical,
            "first_difference": None if self.first is None else
            {"step": self.first[0], "topic": self.first[1], "fields": self.first_fields},
            "first_missing": None if self.first_missing is None else
            {"step": self.first_missing[0], "topic": self.first_missing[1],
             "only_in": self.first_missing[2]},
            "messages_compared": self.compared, "only_in_a": self.only_in_a,
            "only_in_b": self.only_in_b, "max_abs_difference": self.max_abs,
            "non_numeric_mismatches": self.mismatches, "ignored": IGNORED,
            "truncated": self.truncated, "damaged": self.damaged,
            "configuration": [{"key": k, "a": va, "b": vb} for k, va, vb in self.configuration],
        }


def viewer_step(log_ns: int, contents: TraceContents) -> int | str:
    """The step of a viewer's frame, from its log time (the simulated time of its step) and
    the step length in the trace's "run" record; without that record, the log time itself."""
    run = contents.metadata.get("run")
    h = run.get("step") if isinstance(run, dict) else None
    if isinstance(h, int | float) and not isinstance(h, bool) and h > 0:
        return round(log_ns / (h * 1e9))
    return f"{log_ns} ns"


def _keyed(path: Path, contents: TraceContents) -> Iterator[tuple[tuple[str, Any], Any]]:
    for topic, record in iter_records(path, contents):
        ref = parse_topic(topic)
        viewer = is_viewer_topic(topic)
        if (ref is not None and ref.kind in IGNORED_KINDS) or (viewer and topic.endswith(IGNORED_VIEWER)):
            continue
        message = decode(record.data)
        if message is None:
            continue
        step = viewer_step(record.log_time, contents) if viewer else message.get("step")
        yield (short_topic(topic), step), message


def diff_traces(a: Path, b: Path) -> Difference:
    """Stream both files side by side; hold only the messages not yet matched."""
    result = Difference()
    ca, cb = TraceContents(), TraceContents()
    pending_a: dict[tuple[str, Any], Any] = {}
    pending_b: dict[tuple[str, Any], Any] = {}
    for item_a, item_b in zip_longest(_keyed(a, ca), _keyed(b, cb)):
        for item, mine, other, swap in ((item_a, pending_a, pending_b, False),
                                        (item_b, pending_b, pending_a, True)):
            if item is None:
                continue
            key, message = item
            if key in other:
                theirs = other.pop(key)
                pair = (theirs, message) if swap else (message, theirs)
                _compare(result, key, *pair)
            else:
                mine[key] = message
    for pending, label in ((pending_a, "A"), (pending_b, "B")):
        for topic, step in pending:
            result.identical = False
            candidate = (_order(step), topic, label)
            if result.first_missing is None or candidate[:2] < (
                    _order(result.first_missing[0]), result.first_missing[1]):
                result.first_missing = (step, topic, label)
        if label == "A":
            result.only_in_a = len(pending)
        else:
            result.only_in_b = len(pending)
    result.truncated = [str(p) for p, c in ((a, ca), (b, cb)) if c.truncated]
    result.damaged = {str(p): note for p, c in ((a, ca), (b, cb)) if (note := c.damage_note())}
    result.configuration = configuration_differences(ca.metadata, cb.metadata)
    return result


ABSENT = "(absent)"
CONFIGURATION = ("scenario", "seeds")  # the metadata records that say how a run was set up


def _leaves(value: Any, prefix: str) -> Iterator[tuple[str, Any]]:
    """(dotted key, value) of every leaf of nested tables; a list is one leaf."""
    if isinstance(value, dict) and value:
        for key, item in value.items():
            yield from _leaves(item, f"{prefix}.{key}" if prefix else str(key))
    else:
        yield prefix, value


def configuration_differences(a: dict[str, Any], b: dict[str, Any]) -> list[tuple[str, Any, Any]]:
    """(key, value in A, value in B) of every scenario key and seed that differs: scenario
    keys as in the scenario file (`control.c`), seeds as `seeds.<name>`."""
    differing = []
    for record in CONFIGURATION:
        prefix = "" if record == "scenario" else record
        la = dict(_leaves(a.get(record, {}), prefix))
        lb = dict(_leaves(b.get(record, {}), prefix))
        for key in sorted(set(la) | set(lb)):
            va, vb = la.get(key, ABSENT), lb.get(key, ABSENT)
            if va != vb:
                differing.append((key, va, vb))
    return differing


def _order(step: Any) -> float:
    return step if isinstance(step, int | float) else math.inf


def _compare(result: Difference, key: tuple[str, Any], a: Any, b: Any) -> None:
    result.compared += 1
    if a == b:
        return
    topic, step = key
    ref = parse_topic(f"cosim/run/{topic}")
    kind = topic if ref is None else ref.kind
    fa = dict(flatten(a)) if isinstance(a, dict) else {"value": a}
    fb = dict(flatten(b)) if isinstance(b, dict) else {"value": b}
    differing = []
    for name in sorted(set(fa) | set(fb)):
        va, vb = fa.get(name), fb.get(name)
        if va == vb:
            continue
        differing.append(name)
        signal = f"{kind}.{name}"
        numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (va, vb))
        if numeric:
            result.max_abs[signal] = max(result.max_abs.get(signal, 0.0), abs(va - vb))
        else:
            result.mismatches[signal] = result.mismatches.get(signal, 0) + 1
    result.identical = False
    if result.first is None or (_order(step), topic) < (_order(result.first[0]), result.first[1]):
        result.first = (step, topic)
        result.first_fields = differing


def format_diff(a: Path, b: Path, result: Difference) -> str:
    lines = [f"A: {a}", f"B: {b}"]
    if result.configuration:
        lines.append(f"configured differently ({len(result.configuration)} scenario keys and "
                     f"seeds, from the metadata):")
        width = max(len(key) for key, _a, _b in result.configuration)
        lines += [f"  {key:<{width}}  A {_shown(va)}  B {_shown(vb)}"
                  for key, va, vb in result.configuration]
    else:
        lines.append("configured the same (scenario keys and seeds in the metadata)")
    lines.append(f"compared {result.compared} messages by topic and step")
    if result.identical:
        lines.append("identical")
    if result.first is not None:
        step, topic = result.first
        lines.append(f"first difference: step {step}, topic {topic} "
                     f"(fields {', '.join(result.first_fields)})")
    if result.first_missing is not None:
        step, topic, label = result.first_missing
        lines.append(f"first unmatched message: step {step}, topic {topic}, only in {label} "
                     f"({result.only_in_a} only in A, {result.only_in_b} only in B)")
    if result.max_abs:
        lines.append("max |A - B| per signal:")
        width = max(len(s) for s in result.max_abs)
        lines += [f"  {s:<{width}}  {v:.6g}" for s, v in sorted(result.max_abs.items())]
    for signal, n in sorted(result.mismatches.items()):
        lines.append(f"  {signal}: {n} messages differ (non-numeric)")
    for path in result.truncated:
        lines.append(f"note: {path} is cut short; compared what it holds")
    for path, note in result.damaged.items():
        lines.append(f"note: {path}: {note}; compared the parts that passed")
    lines.append("ignored: " + "; ".join(IGNORED))
    return "\n".join(lines)


def _shown(value: Any) -> str:
    return value if value == ABSENT else json.dumps(value)
