"""The series the figures of `cosim plot` need, read from a trace alone.

Everything comes from the trace's messages: plant states and truths, the
leader's state, and each agent's control (u, f̂, Ŵ). Long traces are
decimated while reading (every `stride`-th step is kept, decided from the
step number before the JSON is decoded), so a 100k-step trace stays fast.
Drawing is `orchestrator.trace.figures`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from orchestrator.bus.topics import parse_topic
from orchestrator.errors import UsageError
from orchestrator.trace.metrics import metrics_window_of
from orchestrator.trace.reader import TraceContents, checked_message, iter_records, read_metadata

MAX_POINTS = 20_000  # samples kept per series
# Values drawn at most this large: beyond it differences and squares of drawn values stop
# being finite, and matplotlib's tickers overflow (a diverged run of 1e254 rad ended in
# OverflowError). Such values, and NaN and inf, are left out of the figures as gaps.
PLOT_LIMIT = 1e150
_STEP_KEY = b'"step":'
_PLOTTED = ("leader_state", "plant_state", "plant_truth", "agent_control")


@dataclass
class _Series:
    """Columns of (step, t, values...) per node, as read."""

    rows: dict[int, list[tuple[float, ...]]] = field(default_factory=dict)

    def add(self, node: int, row: tuple[float, ...]) -> bool:
        """Keep a row as wide as the node's first (a lookalike's W of another length is not)."""
        rows = self.rows.setdefault(node, [])
        if rows and len(rows[0]) != len(row):
            return False
        rows.append(row)
        return True

    def arrays(self) -> dict[int, np.ndarray]:
        out = {}
        for node, rows in sorted(self.rows.items()):
            array = np.array(rows, dtype=float)
            out[node] = array[np.argsort(array[:, 0], kind="stable")]
        return out


@dataclass
class TraceData:
    """The series the figures need, each an array sorted by step."""

    leader: np.ndarray  # columns step, t, q, qd
    plant: dict[int, np.ndarray]  # step, t, q, qd
    truth: dict[int, np.ndarray]  # step, t, f
    control: dict[int, np.ndarray]  # step, t, u, f_hat
    weights: dict[int, np.ndarray]  # step, t, W_1..W_η
    stride: int
    messages: int
    metrics_window: float  # [s] the trace's simulation.metrics_window: the "late" panels' span
    damage: str | None  # what failed the file's checks and was skipped, in one line
    skipped: str | None  # what was read but did not fit the contract, in one line
    clipped: str | None = None  # what was left out of the figures as not drawable, in one line
    # the followers whose control carried an NN estimate f_hat: a protocol without a network
    # (ren-beard, a PD plug-in) sends none, and its f_hat column is NaN, not a failed value
    estimated: frozenset[int] = frozenset()


def _step_of(data: bytes) -> int | None:
    """The "step" field of a compact JSON message without decoding all of it."""
    at = data.find(_STEP_KEY)
    if at < 0:
        return None
    start = at + len(_STEP_KEY)
    end = start
    while end < len(data) and data[end : end + 1].isdigit():
        end += 1
    return int(data[start:end]) if end > start else None


def _stride(path: Path, max_points: int) -> int:
    """Keep every stride-th step so that at most ~max_points remain."""
    try:
        run = read_metadata(path).get("run", {})
        steps = int(run.get("steps", 0))
    except Exception:  # noqa: BLE001 - no summary index (a trace cut short): read everything
        steps = 0
    return max(1, math.ceil(steps / max_points)) if steps else 1


def read_trace(path: Path, max_points: int = MAX_POINTS) -> TraceData:
    """The plotted series of a trace; UsageError if it is not a trace or holds no data."""
    with open(path, "rb") as stream:
        magic = stream.read(8)
    if not magic.startswith(b"\x89MCAP"):
        raise UsageError(f"{path}: not an MCAP trace (bad magic bytes)")
    stride = _stride(path, max_points)
    contents = TraceContents()
    leader: list[tuple[float, ...]] = []
    plant, truth, control, weights = _Series(), _Series(), _Series(), _Series()
    estimated: set[int] = set()
    for topic, record in iter_records(path, contents):
        step = _step_of(record.data)
        if step is not None and step % stride:
            continue
        ref = parse_topic(topic)
        if ref is None or ref.kind not in _PLOTTED:
            continue
        msg = checked_message(topic, record.data, contents)
        if msg is None:
            continue
        node = ref.node
        if ref.kind == "leader_state":
            leader.append((msg["step"], msg["t"], msg["q"], msg["qd"]))
        elif ref.kind == "plant_state":
            plant.add(node, (msg["step"], msg["t"], msg["q"], msg["qd"]))
        elif ref.kind == "plant_truth":
            truth.add(node, (msg["step"], msg["t"], msg["f"]))
        elif ref.kind == "agent_control":
            # a protocol without a network sends no f_hat and no W: its panels stay empty
            if "W" not in msg or weights.add(node, (msg["step"], msg["t"], *msg["W"])):
                control.add(node, (msg["step"], msg["t"], msg["u"], msg.get("f_hat", math.nan)))
                if "f_hat" in msg:
                    estimated.add(node)
            else:
                contents.malformed_messages += 1
    if contents.messages == 0:
        reason = contents.error or contents.damage_note()
        detail = f" ({reason})" if reason else ""
        raise UsageError(f"{path}: the trace holds no messages{detail}")
    if not leader or not plant.rows:
        raise UsageError(f"{path}: the trace holds no leader or plant states to plot")
    leader_array = np.array(leader, dtype=float)
    data = TraceData(
        leader=leader_array[np.argsort(leader_array[:, 0], kind="stable")],
        plant=plant.arrays(),
        truth=truth.arrays(),
        control=control.arrays(),
        weights=weights.arrays(),
        stride=stride,
        estimated=frozenset(estimated),
        messages=contents.messages,
        metrics_window=metrics_window_of(contents.metadata),
        damage=contents.damage_note(),
        skipped=contents.skipped_note(),
    )
    data.clipped = clip_undrawable(data)
    return data


def clip_undrawable(data: TraceData) -> str | None:
    """Replace every value (not step or t) that is NaN, inf or beyond ±PLOT_LIMIT by NaN, which
    the figures draw as a gap; say in one line how many there were and from when."""
    clipped, first = 0, None
    # (array, first column judged): a follower without an estimate has no f_hat to judge
    arrays = [(a, 2) for a in (data.leader, *data.plant.values(), *data.truth.values(),
                               *data.weights.values())]
    arrays += [(a, 2) if i in data.estimated else (a[:, :3], 2) for i, a in data.control.items()]
    for array, first_column in arrays:
        values = array[:, first_column:]
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(values) <= PLOT_LIMIT)
        if not bad.any():
            continue
        clipped += int(bad.sum())
        at = array[np.argmax(bad.any(axis=1))]
        if first is None or at[0] < first[0]:
            first = (float(at[0]), float(at[1]))
        values[bad] = np.nan
    if first is None:
        return None
    return (f"left out of the figures {clipped} values that are not finite or beyond "
            f"±{PLOT_LIMIT:g} (from step {first[0]:.0f}, t = {first[1]:g} s): drawn as gaps")


def aligned(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows of a and b at the steps both hold: (t, a rows, b rows)."""
    _common, ia, ib = np.intersect1d(a[:, 0], b[:, 0], assume_unique=False, return_indices=True)
    return a[ia, 1], a[ia], b[ib]
