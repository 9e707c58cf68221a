"""`cosim plot`: the chapter's Figs 2-6 (SPEC.md §5) drawn from a trace alone.

Everything comes from the trace's messages: plant states and truths, the
leader's state, and each agent's control (u, f̂, Ŵ). Long traces are
decimated while reading (every `stride`-th step is kept, decided from the
step number before the JSON is decoded), so a 100k-step trace stays fast.

Figures written to ``out``:

- ``fig2_states.png``: q_i, q̇_i of followers 1..N with the leader's (node 0), and u_i
- ``fig3_errors.png``: q_i − q_0, q̇_i − q̇_0 and f_i − f̂_i (transient, and |·| on a log scale)
- ``fig4_f_vs_fhat.png``: f_i and f̂_i over time, and f vs f̂ over the last 5 s
- ``fig5_weights.png``: the NN output weights Ŵ_i over time
- ``fig6_phase.png``: phase plane q vs q̇ of every node and the leader
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.tracefile import TraceContents, iter_records, read_metadata

MAX_POINTS = 20_000  # samples kept per series
TRANSIENT_S = 2.0  # span of the left-hand "transient" panels
STEADY_S = 5.0  # the last-5-s window of the f vs f̂ scatter
_NODE = re.compile(r"/(plant|agent)/(\d+)/(state|truth|control)$")
_STEP_KEY = b'"step":'


@dataclass
class _Series:
    """Columns of (step, t, values...) per node, as read."""

    rows: dict[int, list[tuple[float, ...]]] = field(default_factory=dict)

    def add(self, node: int, row: tuple[float, ...]) -> None:
        self.rows.setdefault(node, []).append(row)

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


def _usage_error(message: str) -> Exception:
    from orchestrator.cli import UsageError

    return UsageError(message)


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
        raise _usage_error(f"{path}: not an MCAP trace (bad magic bytes)")
    stride = _stride(path, max_points)
    contents = TraceContents()
    leader: list[tuple[float, ...]] = []
    plant, truth, control, weights = _Series(), _Series(), _Series(), _Series()
    for topic, record in iter_records(path, contents):
        step = _step_of(record.data)
        if step is not None and step % stride:
            continue
        if topic.endswith("/leader/state"):
            msg = _decode(record.data)
            if msg is not None:
                leader.append((msg["step"], msg["t"], msg["q"], msg["qd"]))
            continue
        match = _NODE.search(topic)
        if not match:
            continue
        msg = _decode(record.data)
        if msg is None:
            continue
        kind, node, what = match.group(1), int(match.group(2)), match.group(3)
        if kind == "plant" and what == "state":
            plant.add(node, (msg["step"], msg["t"], msg["q"], msg["qd"]))
        elif kind == "plant" and what == "truth":
            truth.add(node, (msg["step"], msg["t"], msg["f"]))
        elif kind == "agent" and what == "control":
            control.add(node, (msg["step"], msg["t"], msg["u"], msg["f_hat"]))
            weights.add(node, (msg["step"], msg["t"], *msg["W"]))
    if contents.messages == 0:
        detail = f" ({contents.error})" if contents.error else ""
        raise _usage_error(f"{path}: the trace holds no messages{detail}")
    if not leader or not plant.rows:
        raise _usage_error(f"{path}: the trace holds no leader or plant states to plot")
    leader_array = np.array(leader, dtype=float)
    return TraceData(
        leader=leader_array[np.argsort(leader_array[:, 0], kind="stable")],
        plant=plant.arrays(),
        truth=truth.arrays(),
        control=control.arrays(),
        weights=weights.arrays(),
        stride=stride,
        messages=contents.messages,
    )


def _decode(data: bytes) -> dict[str, Any] | None:
    try:
        value = json.loads(data)
    except ValueError:
        return None
    return value if isinstance(value, dict) else None


def _aligned(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows of a and b at the steps both hold: (t, a rows, b rows)."""
    common, ia, ib = np.intersect1d(a[:, 0], b[:, 0], assume_unique=False, return_indices=True)
    del common
    return a[ia, 1], a[ia], b[ib]


def plot_trace(trace: Path, out: Path) -> list[Path]:
    """Draw fig2..fig6 of the chapter from ``trace`` into folder ``out``; return the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = read_trace(trace)
    out.mkdir(parents=True, exist_ok=True)
    nodes = sorted(data.plant)
    cmap = plt.get_cmap("tab10")
    colour = {i: cmap((i - 1) % 10) for i in nodes}
    lead_style = {"color": "black", "linestyle": "--", "linewidth": 1.2, "label": "node 0 (leader)"}
    t0, q0, qd0 = data.leader[:, 1], data.leader[:, 2], data.leader[:, 3]
    t_end = float(t0[-1])
    tag = f"{trace.parent.name}/{trace.name}" + (f", every {data.stride}th step" if data.stride > 1
                                                  else "")
    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        fig.suptitle(f"{fig.get_suptitle()}\n{tag}", fontsize=9)
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)

    # Fig 2: states of all nodes and the inputs.
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for i in nodes:
        p = data.plant[i]
        axes[0].plot(p[:, 1], p[:, 2], color=colour[i], lw=0.9, label=f"node {i}")
        axes[1].plot(p[:, 1], p[:, 3], color=colour[i], lw=0.9, label=f"node {i}")
        if i in data.control:
            c = data.control[i]
            axes[2].plot(c[:, 1], c[:, 2], color=colour[i], lw=0.9, label=f"node {i}")
    axes[0].plot(t0, q0, **lead_style)
    axes[1].plot(t0, qd0, **lead_style)
    axes[0].set_ylabel(r"position $q_i$ [rad]")
    axes[1].set_ylabel(r"velocity $\dot q_i$ [rad/s]")
    axes[2].set_ylabel(r"input $u_i$ [N·m]")
    axes[2].set_yscale("symlog", linthresh=1.0)
    axes[2].set_xlabel("time t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=len(nodes) + 1, fontsize=7, loc="upper right")
    fig.suptitle("Fig. 2: positions, velocities and inputs")
    save(fig, "fig2_states.png")

    # Fig 3: disagreements and NN estimation errors: transient (left), |·| log (right).
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex="col")
    rows: list[tuple[str, str]] = [
        (r"$q_i - q_0$ [rad]", r"$|q_i - q_0|$ [rad]"),
        (r"$\dot q_i - \dot q_0$ [rad/s]", r"$|\dot q_i - \dot q_0|$ [rad/s]"),
        (r"$f_i - \hat f_i$ [N·m]", r"$|f_i - \hat f_i|$ [N·m]"),
    ]
    for i in nodes:
        t, p, lead = _aligned(data.plant[i], data.leader)
        series = [p[:, 2] - lead[:, 2], p[:, 3] - lead[:, 3]]
        times = [t, t]
        if i in data.truth and i in data.control:
            tf, f, c = _aligned(data.truth[i], data.control[i])
            series.append(f[:, 2] - c[:, 3])
            times.append(tf)
        for row, (ts, values) in enumerate(zip(times, series, strict=False)):
            early = ts <= TRANSIENT_S
            axes[row, 0].plot(ts[early], values[early], color=colour[i], lw=0.9, label=f"node {i}")
            axes[row, 1].semilogy(ts, np.abs(values) + 1e-12, color=colour[i], lw=0.6,
                                  label=f"node {i}")
    for row, (left, right) in enumerate(rows):
        axes[row, 0].set_ylabel(left)
        axes[row, 1].set_ylabel(right)
        for ax in axes[row]:
            ax.grid(alpha=0.3)
    axes[2, 0].set_xlabel(f"time t [s] (first {TRANSIENT_S:g} s)")
    axes[2, 1].set_xlabel("time t [s] (whole run)")
    axes[0, 0].legend(ncol=len(nodes), fontsize=7)
    fig.suptitle("Fig. 3: disagreement with the leader (node 0) and NN estimation error")
    save(fig, "fig3_errors.png")

    # Fig 4: f and f̂ over time (left), f vs f̂ over the last 5 s (right).
    fig, axes = plt.subplots(len(nodes), 2, figsize=(11, 1.7 * len(nodes) + 1.5),
                             sharex="col", squeeze=False)
    steady_from = t_end - STEADY_S
    for row, i in enumerate(nodes):
        ax_t, ax_s = axes[row]
        if i in data.truth and i in data.control:
            t, f, c = _aligned(data.truth[i], data.control[i])
            ax_t.plot(t, f[:, 2], color=colour[i], lw=1.0, label=f"$f_{i}$ (true)")
            ax_t.plot(t, c[:, 3], color="black", lw=0.8, ls="--", label=f"$\\hat f_{i}$ (NN)")
            settled = t >= min(TRANSIENT_S, 0.5 * t_end)
            if settled.any():
                lo = float(min(f[settled, 2].min(), c[settled, 3].min()))
                hi = float(max(f[settled, 2].max(), c[settled, 3].max()))
                pad = 0.15 * (hi - lo) + 1e-9
                ax_t.set_ylim(lo - pad, hi + pad)
            late = t >= steady_from
            ax_s.plot(f[late, 2], c[late, 3], ".", color=colour[i], ms=1.5, label=f"node {i}")
            if late.any():
                lo = float(min(f[late, 2].min(), c[late, 3].min()))
                hi = float(max(f[late, 2].max(), c[late, 3].max()))
                ax_s.plot([lo, hi], [lo, hi], color="grey", lw=0.8, label=r"$\hat f = f$")
        ax_t.set_ylabel(f"node {i} [N·m]")
        ax_s.set_ylabel(r"$\hat f_i$ [N·m]")
        ax_t.legend(fontsize=7, loc="upper right")
        ax_s.legend(fontsize=7, loc="upper left")
        for ax in (ax_t, ax_s):
            ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time t [s]")
    axes[-1, 1].set_xlabel(f"true $f_i$ [N·m] (last {STEADY_S:g} s)")
    fig.suptitle(r"Fig. 4: true nonlinearity $f_i$ and NN estimate $\hat f_i = \hat W_i^T \phi_i(x_i)$"
                 f" (left: y range of t ≥ {TRANSIENT_S:g} s)")
    save(fig, "fig4_f_vs_fhat.png")

    # Fig 5: NN weights.
    fig, axes = plt.subplots(len(nodes), 1, figsize=(9, 1.6 * len(nodes) + 1.5), sharex=True,
                             squeeze=False)
    for row, i in enumerate(nodes):
        ax = axes[row, 0]
        if i in data.weights:
            w = data.weights[i]
            for k in range(2, w.shape[1]):
                ax.plot(w[:, 1], w[:, k], lw=0.8)
            ax.text(0.01, 0.85, f"node {i}: $\\hat W_{i}$, {w.shape[1] - 2} neurons",
                    transform=ax.transAxes, fontsize=8, color=colour[i])
        ax.set_ylabel(r"$\hat W_i$ [N·m]")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time t [s]")
    fig.suptitle(r"Fig. 5: NN output weights $\hat W_i$ (one line per neuron)")
    save(fig, "fig5_weights.png")

    # Fig 6: phase plane, whole run (left) and the last 5 s (right).
    fig, (ax_all, ax_late) = plt.subplots(1, 2, figsize=(12, 5.8))
    late_leader = t0 >= t_end - STEADY_S
    ax_late.plot(q0[late_leader], qd0[late_leader], color="0.6", lw=4.0, label="node 0 (leader)")
    for i in nodes:
        p = data.plant[i]
        ax_all.plot(p[:, 2], p[:, 3], color=colour[i], lw=0.8, label=f"node {i}")
        ax_all.plot(p[0, 2], p[0, 3], "o", color=colour[i], ms=4)
        late = p[:, 1] >= t_end - STEADY_S
        ax_late.plot(p[late, 2], p[late, 3], color=colour[i], lw=0.8, label=f"node {i}")
    ax_all.plot(q0, qd0, **lead_style)
    ax_all.set_title("whole run (dots: initial states)", fontsize=9)
    ax_late.set_title(f"last {STEADY_S:g} s", fontsize=9)
    for ax in (ax_all, ax_late):
        ax.set_xlabel("position q [rad]")
        ax.set_ylabel(r"velocity $\dot q$ [rad/s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    fig.suptitle(r"Fig. 6: phase plane $q$ vs $\dot q$ of every node and the leader")
    save(fig, "fig6_phase.png")
    return paths
