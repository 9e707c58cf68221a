"""Synchronisation metrics and per-edge link totals, recomputed from a trace alone.

`cosim reference`, `cosim run` and `cosim inspect` all call `trace_metrics`,
so summary.json and inspect agree by construction.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.links import LinkStats
from orchestrator.bus.topics import parse_topic
from orchestrator.trace.reader import TraceContents, iter_messages

WINDOW_S = 5.0  # the "over the last 5 s"
# Per-step series are kept only for the last WINDOW_S + FORGET_MARGIN_S seconds seen so
# far, so memory stays bounded however long the trace (a 10-minute soak held 3 GB when
# they were kept whole). The margin covers messages recorded a little out of step order.
FORGET_MARGIN_S = 0.5


@dataclass
class _Accumulator:
    sum_sq: float = 0.0
    count: int = 0
    max_abs: float = 0.0

    def add(self, value: float) -> None:
        self.sum_sq += value * value
        self.count += 1
        self.max_abs = max(self.max_abs, abs(value))

    @property
    def rms(self) -> float | None:
        return math.sqrt(self.sum_sq / self.count) if self.count else None


@dataclass
class _Series:
    leader: dict[int, tuple[float, float]] = field(default_factory=dict)
    plant: dict[int, dict[int, tuple[float, float]]] = field(default_factory=dict)
    truth: dict[int, dict[int, float]] = field(default_factory=dict)
    f_hat: dict[int, dict[int, float]] = field(default_factory=dict)

    def forget_before(self, step: int) -> None:
        """Drop the steps before ``step``; what is kept keeps its order (so the sums of
        the metrics are the same as with nothing dropped). Rebuilt rather than deleted
        from the front: a dict's first key is found by scanning past deleted slots."""
        self.leader = _since(self.leader, step)
        for by_node in (self.plant, self.truth, self.f_hat):
            for node, by_step in by_node.items():
                by_node[node] = _since(by_step, step)


def _since(by_step: dict[int, Any], step: int) -> dict[int, Any]:
    return {k: v for k, v in by_step.items() if k >= step}


def trace_metrics(
    path: Path, t_from: float | None = None, t_to: float | None = None
) -> tuple[dict[str, Any], TraceContents]:
    """Summary metrics of a trace; the sync window is the last 5 s of what it holds."""
    contents = TraceContents()
    series = _Series()
    links: dict[str, LinkStats] = {}
    u_all, w_all = _Accumulator(), _Accumulator()
    u_win, w_win = _Accumulator(), _Accumulator()
    recent_controls: deque[tuple[float, float, float]] = deque()  # (t, u, max|W|)
    h = None
    last_step = -1
    end_t = 0.0
    pruned_at = 0.0  # end_t when the series were last pruned
    for topic, msg in iter_messages(path, contents):
        try:  # a message that does not fit the contract is left out, never trusted
            t = msg.get("t")
            step = msg.get("step")
            ref = parse_topic(topic)
            if ref is None:
                continue
            is_leader = ref.kind == "leader_state"
            if is_leader and step == 1:
                h = t  # the control period, whatever window is asked for
            if t is None or (t_from is not None and t < t_from) or (t_to is not None and t > t_to):
                continue
            if is_leader:
                series.leader[step] = (msg["q"], msg["qd"])
                last_step = max(last_step, step)
                continue
            node = ref.node
            if ref.kind == "plant_state":
                series.plant.setdefault(node, {})[step] = (msg["q"], msg["qd"])
            elif ref.kind == "plant_truth":
                series.truth.setdefault(node, {})[step] = msg["f"]
            elif ref.kind == "agent_control":
                series.f_hat.setdefault(node, {})[step] = msg["f_hat"]
                u, w_max = msg["u"], max((abs(w) for w in msg["W"]), default=0.0)
                u_all.add(u)
                w_all.add(w_max)
                recent_controls.append((t, u, w_max))
                end_t = max(end_t, t)
                for decision in msg.get("links", []):
                    edge = f"{decision['from']}->{node}"
                    links.setdefault(edge, LinkStats()).record(decision["fate"], decision["age"])
        except (KeyError, TypeError, ValueError):
            continue
        if h and end_t - pruned_at > 1.0:  # once per simulated second
            pruned_at = end_t
            forget_until = end_t - WINDOW_S - FORGET_MARGIN_S
            series.forget_before(math.floor(forget_until / h))
            while recent_controls and recent_controls[0][0] < forget_until:
                recent_controls.popleft()
    h = h if h is not None else 0.0
    window_start = end_t + h - WINDOW_S
    for t, u, w_max in recent_controls:
        if t >= window_start - 1e-12:
            u_win.add(u)
            w_win.add(w_max)
    q_err, qd_err, f_err = _Accumulator(), _Accumulator(), _Accumulator()
    for node, states in series.plant.items():
        for step, (q, qd) in states.items():
            leader = series.leader.get(step)
            if leader is None or step * h < window_start - 1e-12:
                continue
            q_err.add(q - leader[0])
            qd_err.add(qd - leader[1])
            f = series.truth.get(node, {}).get(step)
            f_hat = series.f_hat.get(node, {}).get(step)
            if f is not None and f_hat is not None:
                f_err.add(f - f_hat)
    metrics = {
        "window_s": [max(window_start, 0.0), end_t + h],
        "last_5s": {
            "max_abs_q_error": q_err.max_abs,
            "rms_q_error": q_err.rms,
            "max_abs_qd_error": qd_err.max_abs,
            "rms_qd_error": qd_err.rms,
            "rms_f_error": f_err.rms,
            "max_abs_W": w_win.max_abs,
            "max_abs_u": u_win.max_abs,
        },
        "whole_run": {"max_abs_W": w_all.max_abs, "max_abs_u": u_all.max_abs},
        "steps": last_step + 1,
        "simulated_time_s": (last_step + 1) * h,
        "links": {edge: stats.as_dict() for edge, stats in sorted(links.items())},
    }
    return metrics, contents

