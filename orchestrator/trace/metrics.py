"""Synchronisation metrics and per-edge link totals, recomputed from a trace alone.

`cosim reference`, `cosim run` and `cosim inspect` all call `trace_metrics`,
so summary.json and inspect agree by construction; `cosim sweep` feeds the
same `SyncMetrics` a reference run's messages as they are made, so a sweep's
rows are what `cosim inspect` would print for each point's trace.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.links import LinkStats
from orchestrator.bus.topics import TopicRef, parse_topic
from orchestrator.errors import UsageError, empty_selection
from orchestrator.scenario.defaults import DEFAULTS
from orchestrator.trace.reader import TraceContents, iter_messages

# The default of simulation.metrics_window, and the window of traces made before that key
# existed (their scenario record does not hold it).
WINDOW_S = 5.0
# Per-step series are kept only for the last window + FORGET_MARGIN_S seconds seen so
# far, so memory stays bounded however long the trace (a 10-minute soak held 3 GB when
# they were kept whole). The margin covers messages recorded a little out of step order.
FORGET_MARGIN_S = 0.5
# the kinds of message the metrics read: every other one is passed over unread
_MEASURED_KINDS = frozenset({"leader_state", "plant_state", "plant_truth", "agent_control"})


def metrics_window_of(metadata: dict[str, Any]) -> float:
    """The sync-metrics window [s] a trace was made with: its scenario record's
    simulation.metrics_window, or WINDOW_S for a trace from before that key."""
    scenario = metadata.get("scenario")
    simulation = scenario.get("simulation") if isinstance(scenario, dict) else None
    value = simulation.get("metrics_window") if isinstance(simulation, dict) else None
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value > 0:
        return float(value)
    return WINDOW_S


def _bound_of(metadata: dict[str, Any], key: str) -> float:
    """simulation.<key> of the trace's scenario record, or its default (traces from before it)."""
    scenario = metadata.get("scenario")
    simulation = scenario.get("simulation") if isinstance(scenario, dict) else None
    value = simulation.get(key) if isinstance(simulation, dict) else None
    if isinstance(value, int | float) and not isinstance(value, bool) and value > 0:
        return float(value)
    return float(DEFAULTS["simulation"][key])


def beyond_bounds(metadata: dict[str, Any], q_error: float | None, qd_error: float | None) -> str | None:
    """What of the window's largest errors is beyond the run's divergence bounds, or not finite
    (a trace from before divergence was a verdict, run on to 1e254 rad); None if nothing is, or
    if there is no error to judge (no step: a cut of some topics)."""
    for name, value, key, unit in (("max|q_i - q_0|", q_error, "divergence_bound", "rad"),
                                   ("max|qd_i - qd_0|", qd_error, "divergence_velocity_bound",
                                    "rad/s")):
        if value is None:
            continue
        bound = _bound_of(metadata, key)
        if not value <= bound:  # NaN and inf included
            return f"{name} = {value:.4g} {unit} is beyond simulation.{key} = {bound:g} {unit}"
    return None


def completion(metadata: dict[str, Any], steps: int, cut_short: bool = False,
               selected: bool = False, beyond: str | None = None) -> dict[str, Any]:
    """How the run of a trace ended, for the metrics' readers: "complete", "diverged" (the
    end record holds the verdict, agents/divergence.py, or the values themselves are
    ``beyond`` the bounds) or "incomplete" (aborted, cut short, or fewer steps than the
    run's record says and no end). ``steps``: the steps the metrics saw; ``selected``: only
    some of them were asked for (inspect --from/--to), so fewer steps than the run's are no
    sign of a missing end."""
    end = metadata.get("end")
    end = end if isinstance(end, dict) else {}
    run = metadata.get("run")
    total = run.get("steps") if isinstance(run, dict) else None
    total = total if isinstance(total, int) and not isinstance(total, bool) else None
    state = {"steps": steps, "of": total}
    if isinstance(end.get("diverged"), dict):
        return {"state": "diverged", "outcome": str(end.get("outcome")), **state}
    if beyond is not None:
        return {"state": "diverged", "outcome": f"no verdict recorded, but {beyond}", **state}
    if cut_short:
        why = "the trace is cut short"
    elif end.get("ok") is False:
        why = "the run was aborted"
    elif not selected and "cut" not in metadata and total is not None and steps < total:
        why = "the trace has no end" if not end else "fewer steps than the run's"
    else:
        return {"state": "complete", **state}
    return {"state": "incomplete", "why": why, **state}


def _selection_text(t_from: float | None, t_to: float | None) -> str:
    """The selection as the user gave it (`cosim inspect --from/--to`)."""
    parts = ([f"--from {t_from:g}"] if t_from is not None else []) + (
        [f"--to {t_to:g}"] if t_to is not None else [])
    return " ".join(parts)


@dataclass
class _Accumulator:
    """Sum of squares and largest magnitude; both None until a value is added (a metric
    with no data is absent, never a perfect 0)."""

    sum_sq: float = 0.0
    count: int = 0
    largest: float = 0.0

    def add(self, value: float) -> None:
        self.sum_sq += value * value
        self.count += 1
        self.largest = max(self.largest, abs(value))

    @property
    def max_abs(self) -> float | None:
        return self.largest if self.count else None

    @property
    def rms(self) -> float | None:
        return math.sqrt(self.sum_sq / self.count) if self.count else None


@dataclass
class _Series:
    leader: dict[int, tuple[float, float]] = field(default_factory=dict)
    plant: dict[int, dict[int, tuple[float, float]]] = field(default_factory=dict)
    truth: dict[int, dict[int, float]] = field(default_factory=dict)
    f_hat: dict[int, dict[int, float]] = field(default_factory=dict)
    forgotten_to: int | None = None  # the steps before it are forgotten

    def forget_before(self, step: int) -> None:
        """Drop the steps before ``step``. Deleted step by step from where the last call
        stopped: a few thousand deletions a simulated second instead of rebuilding every
        series (what is kept keeps its order, so the sums of the metrics are unchanged)."""
        start = self.forgotten_to
        if start is None:
            start = min(self.leader, default=step)
        for by_step in (self.leader, *self.plant.values(), *self.truth.values(), *self.f_hat.values()):
            for old in range(start, step):
                by_step.pop(old, None)
        self.forgotten_to = max(start, step)


def _step_of(msg: dict[str, Any]) -> int | None:
    """The message's step, if it has a whole-number one (a bool is not)."""
    step = msg.get("step")
    return step if isinstance(step, int) and not isinstance(step, bool) else None


def _ignore(_msg: dict[str, Any]) -> None:
    """What reads a message of a kind the metrics do not use."""


class SyncMetrics:
    """The metrics of a stream of (topic, message) pairs, fed one at a time with `add`.

    `trace_metrics` feeds it a trace; `cosim sweep` feeds it a reference run's messages as
    they are made, so a sweep point needs no trace and its numbers are the ones `cosim
    inspect` would print for the same run's trace.
    """

    def __init__(self, window_s: float | None = None, t_from: float | None = None,
                 t_to: float | None = None) -> None:
        self.window = window_s  # None: resolved from the trace's metadata by trace_metrics
        self.t_from, self.t_to = t_from, t_to
        self.series = _Series()
        self.links: dict[str, LinkStats] = {}
        self._link_of: dict[tuple[Any, Any], LinkStats] = {}  # (from, to) -> its entry of links
        self.u_all, self.w_all = _Accumulator(), _Accumulator()
        self.recent_controls: deque[tuple[int, float, float]] = deque()  # (step, u, max|W|)
        self.h: float | None = None
        self.first_step: int | None = None  # of the selection, on the leader's steps
        self.last_step = -1
        self.trace_t: list[float] = []  # [first, last] leader time of the whole trace, for the error
        self.pruned_at = 0  # last_step when the series were last pruned
        self._handlers: dict[str, Callable[[dict[str, Any]], None]] = {}  # topic -> what reads it

    def add(self, topic: str, msg: dict[str, Any]) -> None:
        handler = self._handlers.get(topic)
        if handler is None:  # first sight of the topic: a run has few, each seen 10⁴–10⁶ times
            handler = self._handlers[topic] = self._handler_for(parse_topic(topic))
        try:  # a message that does not fit the contract is left out, never trusted
            handler(msg)
        except (KeyError, TypeError, ValueError):
            return

    def _handler_for(self, ref: TopicRef | None) -> Callable[[dict[str, Any]], None]:
        if ref is None or ref.kind not in _MEASURED_KINDS:
            return _ignore
        if ref.kind == "leader_state":
            return self._add_leader
        node = ref.node
        return {"plant_state": lambda msg: self._add_plant(node, msg),
                "plant_truth": lambda msg: self._add_truth(node, msg),
                "agent_control": lambda msg: self._add_control(node, msg)}[ref.kind]

    def _selected_step(self, msg: dict[str, Any]) -> int | None:
        """The message's step if it is in the selection; None if not, or if it has none
        (the step keys every series and the window: a message without one is not trusted)."""
        step = _step_of(msg)
        if step is None:
            return None
        t = msg.get("t")
        if t is None or (self.t_from is not None and t < self.t_from) or (
                self.t_to is not None and t > self.t_to):
            return None
        return step

    def _add_leader(self, msg: dict[str, Any]) -> None:
        step, t = _step_of(msg), msg.get("t")
        if step is not None:
            if step == 1:
                self.h = t  # the control period, whatever window is asked for
            if isinstance(t, int | float):
                trace_t = self.trace_t
                if not trace_t:
                    self.trace_t = [t, t]
                elif t < trace_t[0] or t > trace_t[1]:
                    self.trace_t = [min(trace_t[0], t), max(trace_t[1], t)]
        if (step := self._selected_step(msg)) is None:
            return
        self.series.leader[step] = (msg["q"], msg["qd"])
        if step > self.last_step:
            self.last_step = step
            self._forget_old_steps()
        if self.first_step is None or step < self.first_step:
            self.first_step = step

    def _forget_old_steps(self) -> None:
        if self.h and (self.last_step - self.pruned_at) * self.h > 1.0 and self.window is not None:
            self.pruned_at = self.last_step  # once per simulated second
            forget_step = math.floor((self.last_step * self.h - self.window - FORGET_MARGIN_S) / self.h)
            self.series.forget_before(forget_step)
            while self.recent_controls and self.recent_controls[0][0] < forget_step:
                self.recent_controls.popleft()

    def _add_plant(self, node: int, msg: dict[str, Any]) -> None:
        if (step := self._selected_step(msg)) is not None:
            self.series.plant.setdefault(node, {})[step] = (msg["q"], msg["qd"])

    def _add_truth(self, node: int, msg: dict[str, Any]) -> None:
        if (step := self._selected_step(msg)) is not None:
            self.series.truth.setdefault(node, {})[step] = msg["f"]

    def _add_control(self, node: int, msg: dict[str, Any]) -> None:
        if (step := self._selected_step(msg)) is None:
            return
        if "f_hat" in msg:  # a protocol without a network sends none (docs/PROTOCOL.md §C1)
            self.series.f_hat.setdefault(node, {})[step] = msg["f_hat"]
        u, w_max = msg["u"], max(map(abs, msg.get("W", ())), default=0.0)
        self.u_all.add(u)
        self.w_all.add(w_max)
        self.recent_controls.append((step, u, w_max))
        for decision in msg.get("links", []):
            source = decision["from"]
            stats = self._link_of.get((source, node))
            if stats is None:  # first sight of the edge: one LinkStats per edge name
                stats = self.links.setdefault(f"{source}->{node}", LinkStats())
                self._link_of[(source, node)] = stats
            stats.record(decision["fate"], decision.get("age"))

    def result(self, metadata: dict[str, Any], cut_short: bool = False) -> dict[str, Any]:
        """The metrics of everything added; ``metadata`` (the trace's) gives the window if
        none was given, the period of a one-step run, and how the run ended (`completion`:
        its "end" record; ``cut_short``, a trace read only up to where it was cut)."""
        window = self.window if self.window is not None else metrics_window_of(metadata)
        h = self.h
        if h is None:  # a one-step trace: the period from the run record
            run_step = (metadata.get("run") or {}).get("step")
            h = float(run_step) if isinstance(run_step, int | float) else 0.0
        first_step, last_step, series = self.first_step, self.last_step, self.series
        steps = 0 if first_step is None else last_step - first_step + 1
        if (self.t_from is not None or self.t_to is not None) and steps == 0:
            held = (f"its steps are at t in [{self.trace_t[0]:g}, {self.trace_t[1]:g}] s"
                    if self.trace_t else "it holds no steps")
            raise UsageError(f"{_selection_text(self.t_from, self.t_to)}: no step of the trace "
                             f"is in the selection ({held})")
        # The window is the last `window` seconds in whole steps, never before the data's start.
        window_steps = max(1, math.floor(window / h + 1e-9)) if h else steps
        start = 0 if first_step is None else max(first_step, last_step + 1 - window_steps)
        u_win, w_win = _Accumulator(), _Accumulator()
        for step, u, w_max in self.recent_controls:
            if steps and step >= start:  # no step, no window: nothing is in it
                u_win.add(u)
                w_win.add(w_max)
        q_err, qd_err, f_err = _Accumulator(), _Accumulator(), _Accumulator()
        for node, states in series.plant.items():
            for step, (q, qd) in states.items():
                leader = series.leader.get(step)
                if leader is None or step < start:
                    continue
                q_err.add(q - leader[0])
                qd_err.add(qd - leader[1])
                f = series.truth.get(node, {}).get(step)
                f_hat = series.f_hat.get(node, {}).get(step)
                if f is not None and f_hat is not None:
                    f_err.add(f - f_hat)
        # bounds as the time the window's steps cover: step k holds [t_k, t_k + h); none
        # without a step (no leader state: a cut of some topics, a file of other data)
        bounds = [start * h, (last_step + 1) * h] if steps else None
        # a NaN passes max() unseen, not the sum of squares
        worst_q = math.nan if math.isnan(q_err.sum_sq) else q_err.max_abs
        worst_qd = math.nan if math.isnan(qd_err.sum_sq) else qd_err.max_abs
        ended = completion(metadata, steps, cut_short,
                           selected=self.t_from is not None or self.t_to is not None,
                           beyond=beyond_bounds(metadata, worst_q, worst_qd))
        return {
            "window_s": bounds,
            "window": {"from_s": bounds and bounds[0], "to_s": bounds and bounds[1],
                       "steps": max(0, last_step + 1 - start) if steps else 0,
                       # the span the window covers, which a run shorter than the setting
                       # cuts, and the setting (simulation.metrics_window) itself
                       "length_s": (last_step + 1 - start) * h if steps else 0.0,
                       "setting_s": float(window)},
            # the window is the tail of a longer span, not the whole of it (start included),
            # of a run that did not diverge or stop short
            "steady_state": first_step is not None and start > first_step
            and ended["state"] == "complete",
            "completion": ended,
            # rms_f_error is over these followers only: a plant without a truth output has no f
            "f_error_followers": sorted(node for node in series.plant if series.truth.get(node)),
            "followers_without_truth": sorted(node for node in series.plant
                                              if not series.truth.get(node)),
            # a protocol without a network (ren-beard, a PD plug-in) sends no f_hat
            "followers_without_f_hat": sorted(node for node in series.plant
                                              if not series.f_hat.get(node)),
            "last_5s": {
                "max_abs_q_error": q_err.max_abs,
                "rms_q_error": q_err.rms,
                "max_abs_qd_error": qd_err.max_abs,
                "rms_qd_error": qd_err.rms,
                "rms_f_error": f_err.rms,
                "max_abs_W": w_win.max_abs,
                "max_abs_u": u_win.max_abs,
            },
            "whole_run": {"max_abs_W": self.w_all.max_abs, "max_abs_u": self.u_all.max_abs},
            "steps": steps,
            "simulated_time_s": steps * h,
            "links": {edge: stats.as_dict() for edge, stats in sorted(self.links.items())},
        }


def trace_metrics(
    path: Path, t_from: float | None = None, t_to: float | None = None,
    window_s: float | None = None,
) -> tuple[dict[str, Any], TraceContents]:
    """Summary metrics of a trace, or of the steps with t in [t_from, t_to] (either bound
    may be open).

    The sync metrics ("last_5s", kept under that name for summary.json's readers) are
    over the last ``window_s`` seconds of what is selected (default: the trace's own
    simulation.metrics_window, see `metrics_window_of`), or over all of it if it is no
    longer than that; "window" gives the bounds and "steady_state" says which. Raises
    UsageError for a selection that holds no step, rather than reporting zeros that
    would read as perfect synchronisation.
    """
    if t_from is not None and t_to is not None and t_from > t_to:
        raise UsageError(f"{_selection_text(t_from, t_to)}: the selection is empty "
                         f"(--from is after --to)")
    contents = TraceContents()
    metrics = SyncMetrics(window_s, t_from, t_to)
    for topic, msg in iter_messages(path, contents):
        if metrics.window is None:  # the metadata records come before the first message
            metrics.window = metrics_window_of(contents.metadata)
        metrics.add(topic, msg)
    try:
        return metrics.result(contents.metadata, cut_short=contents.truncated), contents
    except UsageError as exc:  # an empty selection: damage, if the trace has damaged parts
        raise empty_selection(str(exc), contents.damage_note()) from None
