"""`cosim plot`: the chapter's Figs 2-6 (docs/PROTOCOL.md, "Figures") drawn from a trace alone.

Figures written to ``out``, one function each:

- ``fig2_states.png``: q_i, q̇_i of followers 1..N with the leader's (node 0), and u_i
- ``fig3_errors.png``: q_i − q_0, q̇_i − q̇_0 and f_i − f̂_i (transient, and |·| on a log scale)
- ``fig4_f_vs_fhat.png``: f_i and f̂_i over time, and f vs f̂ over the metrics window
- ``fig5_weights.png``: the NN output weights Ŵ_i over time
- ``fig6_phase.png``: phase plane q vs q̇ of every node and the leader

The series come from `orchestrator.trace.series.read_trace`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.outputs import make_own_folder, open_output
from orchestrator.trace.series import TraceData, aligned, read_trace

TRANSIENT_S = 2.0  # span of the left-hand "transient" panels
# The right-hand "late" panels of Figs 4 and 6 span the trace's sync-metrics window
# (simulation.metrics_window), the window summary.json's numbers are over.


@dataclass
class Figures:
    """What every figure shares: the data, the nodes, their colours and the leader's series."""

    data: TraceData
    nodes: list[int]
    colour: dict[int, Any]
    plt: Any

    @property
    def t0(self) -> np.ndarray:
        return self.data.leader[:, 1]

    @property
    def q0(self) -> np.ndarray:
        return self.data.leader[:, 2]

    @property
    def qd0(self) -> np.ndarray:
        return self.data.leader[:, 3]

    @property
    def t_end(self) -> float:
        return float(self.t0[-1])

    @property
    def steady_from(self) -> float:
        """Start of the metrics window: the last metrics_window seconds, as trace_metrics
        takes them (step k covers [t_k, t_k + h)), never before the first sample."""
        steps, t = self.data.leader[:, 0], self.t0
        h = float((t[-1] - t[0]) / (steps[-1] - steps[0])) if steps[-1] > steps[0] else 0.0
        return max(float(t[0]), self.t_end + h - self.data.metrics_window - 1e-9 * max(1.0, self.t_end))

    @property
    def steady_label(self) -> str:
        """What the late panels show, truly: the last seconds, or the whole of a short run."""
        window = self.data.metrics_window
        if self.steady_from > float(self.t0[0]):
            return f"last {window:g} s, t ≥ {self.steady_from:.4g} s"
        return f"whole run: shorter than the {window:g} s window, transient included"

    @property
    def leader_style(self) -> dict[str, Any]:
        return {"color": "black", "linestyle": "--", "linewidth": 1.2, "label": "node 0 (leader)"}


def plot_trace(trace: Path, out: Path, data: TraceData | None = None) -> list[Path]:
    """Draw fig2..fig6 of the chapter from ``trace`` (its series ``data`` if already read)
    into folder ``out``; return the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = data or read_trace(trace)
    make_own_folder(out)
    nodes = sorted(data.plant)
    cmap = plt.get_cmap("tab10")
    figures = Figures(data, nodes, {i: cmap((i - 1) % 10) for i in nodes}, plt)
    tag = f"{trace.parent.name}/{trace.name}" + (f", every {data.stride}th step" if data.stride > 1
                                                  else "")
    drawings: list[tuple[str, Callable[[Figures], Any]]] = [
        ("fig2_states.png", fig2_states), ("fig3_errors.png", fig3_errors),
        ("fig4_f_vs_fhat.png", fig4_f_vs_fhat), ("fig5_weights.png", fig5_weights),
        ("fig6_phase.png", fig6_phase),
    ]
    paths = []
    for name, draw in drawings:
        fig = draw(figures)
        fig.suptitle(f"{fig.get_suptitle()}\n{tag}", fontsize=9)
        fig.tight_layout()
        with open_output(out / name) as png:  # not through a symlink at its name
            fig.savefig(png, format="png", dpi=90)
        plt.close(fig)
        paths.append(out / name)
    return paths


def fig2_states(f: Figures) -> Any:
    """Fig. 2: positions, velocities and inputs of all nodes."""
    fig, axes = f.plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for i in f.nodes:
        p = f.data.plant[i]
        axes[0].plot(p[:, 1], p[:, 2], color=f.colour[i], lw=0.9, label=f"node {i}")
        axes[1].plot(p[:, 1], p[:, 3], color=f.colour[i], lw=0.9, label=f"node {i}")
        if i in f.data.control:
            c = f.data.control[i]
            axes[2].plot(c[:, 1], c[:, 2], color=f.colour[i], lw=0.9, label=f"node {i}")
    axes[0].plot(f.t0, f.q0, **f.leader_style)
    axes[1].plot(f.t0, f.qd0, **f.leader_style)
    axes[0].set_ylabel(r"position $q_i$ [rad]")
    axes[1].set_ylabel(r"velocity $\dot q_i$ [rad/s]")
    axes[2].set_ylabel(r"input $u_i$ [N·m]")
    axes[2].set_yscale("symlog", linthresh=1.0)
    axes[2].set_xlabel("time t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=len(f.nodes) + 1, fontsize=7, loc="upper right")
    fig.suptitle("Fig. 2: positions, velocities and inputs")
    return fig


def fig3_errors(f: Figures) -> Any:
    """Fig. 3: disagreements and NN estimation errors: transient (left), |·| log (right)."""
    fig, axes = f.plt.subplots(3, 2, figsize=(11, 8), sharex="col")
    rows: list[tuple[str, str]] = [
        (r"$q_i - q_0$ [rad]", r"$|q_i - q_0|$ [rad]"),
        (r"$\dot q_i - \dot q_0$ [rad/s]", r"$|\dot q_i - \dot q_0|$ [rad/s]"),
        (r"$f_i - \hat f_i$ [N·m]", r"$|f_i - \hat f_i|$ [N·m]"),
    ]
    for i in f.nodes:
        t, p, lead = aligned(f.data.plant[i], f.data.leader)
        series = [p[:, 2] - lead[:, 2], p[:, 3] - lead[:, 3]]
        times = [t, t]
        if i in f.data.truth and i in f.data.control and i in f.data.estimated:
            tf, truth, c = aligned(f.data.truth[i], f.data.control[i])
            series.append(truth[:, 2] - c[:, 3])
            times.append(tf)
        for row, (ts, values) in enumerate(zip(times, series, strict=False)):
            early = ts <= TRANSIENT_S
            axes[row, 0].plot(ts[early], values[early], color=f.colour[i], lw=0.9, label=f"node {i}")
            axes[row, 1].semilogy(ts, np.abs(values) + 1e-12, color=f.colour[i], lw=0.6,
                                  label=f"node {i}")
    if not any(i in f.data.truth and i in f.data.estimated for i in f.nodes):
        for ax in axes[2]:
            _note(ax, "no NN estimate from this protocol" if not f.data.estimated
                  else "no truth output")
    for row, (left, right) in enumerate(rows):
        axes[row, 0].set_ylabel(left)
        axes[row, 1].set_ylabel(right)
        for ax in axes[row]:
            ax.grid(alpha=0.3)
    axes[2, 0].set_xlabel(f"time t [s] (first {TRANSIENT_S:g} s)")
    axes[2, 1].set_xlabel("time t [s] (whole run)")
    axes[0, 0].legend(ncol=len(f.nodes), fontsize=7)
    fig.suptitle("Fig. 3: disagreement with the leader (node 0) and NN estimation error")
    return fig


def _note(ax: Any, text: str, colour: Any = "black") -> None:
    """A panel's reason for being empty, written in it."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=9,
            color=colour)


def _span(*columns: np.ndarray) -> tuple[float, float] | None:
    """The range of the drawable values (clipped ones are NaN); None if there are none."""
    kept = np.concatenate([c[np.isfinite(c)] for c in columns])
    return (float(kept.min()), float(kept.max())) if kept.size else None


def fig4_f_vs_fhat(f: Figures) -> Any:
    """Fig. 4: f and f̂ over time (left), f vs f̂ over the metrics window (right)."""
    fig, axes = f.plt.subplots(len(f.nodes), 2, figsize=(11, 1.7 * len(f.nodes) + 1.5),
                               sharex="col", squeeze=False)
    steady_from = f.steady_from
    for row, i in enumerate(f.nodes):
        ax_t, ax_s = axes[row]
        if i in f.data.truth and i in f.data.control and i in f.data.estimated:
            t, truth, c = aligned(f.data.truth[i], f.data.control[i])
            ax_t.plot(t, truth[:, 2], color=f.colour[i], lw=1.0, label=f"$f_{i}$ (true)")
            ax_t.plot(t, c[:, 3], color="black", lw=0.8, ls="--", label=f"$\\hat f_{i}$ (NN)")
            settled = t >= min(TRANSIENT_S, 0.5 * f.t_end)
            if (span := _span(truth[settled, 2], c[settled, 3])) is not None:
                lo, hi = span
                pad = 0.15 * (hi - lo) + 1e-9
                ax_t.set_ylim(lo - pad, hi + pad)
            late = t >= steady_from
            ax_s.plot(truth[late, 2], c[late, 3], ".", color=f.colour[i], ms=1.5, label=f"node {i}")
            if (span := _span(truth[late, 2], c[late, 3])) is not None:
                lo, hi = span
                ax_s.plot([lo, hi], [lo, hi], color="grey", lw=0.8, label=r"$\hat f = f$")
            ax_t.legend(fontsize=7, loc="upper right")
            ax_s.legend(fontsize=7, loc="upper left")
        else:  # a plant without a truth output (docs/PLANTS.md, "Roles"): nothing to compare f̂ with
            why = ("no truth output" if i not in f.data.truth else "no control recorded"
                   if i not in f.data.control else "no NN estimate from this protocol")
            for ax in (ax_t, ax_s):
                _note(ax, f"node {i}: {why}", f.colour[i])
        ax_t.set_ylabel(f"node {i} [N·m]")
        ax_s.set_ylabel(r"$\hat f_i$ [N·m]")
        for ax in (ax_t, ax_s):
            ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time t [s]")
    axes[-1, 1].set_xlabel(f"true $f_i$ [N·m] ({f.steady_label})")
    fig.suptitle(r"Fig. 4: true nonlinearity $f_i$ and NN estimate $\hat f_i = \hat W_i^T \phi_i(x_i)$"
                 f" (left: y range of t ≥ {TRANSIENT_S:g} s)")
    return fig


def fig5_weights(f: Figures) -> Any:
    """Fig. 5: the NN output weights, one line per neuron."""
    fig, axes = f.plt.subplots(len(f.nodes), 1, figsize=(9, 1.6 * len(f.nodes) + 1.5), sharex=True,
                               squeeze=False)
    for row, i in enumerate(f.nodes):
        ax = axes[row, 0]
        if i in f.data.weights:
            w = f.data.weights[i]
            for k in range(2, w.shape[1]):
                ax.plot(w[:, 1], w[:, k], lw=0.8)
            ax.text(0.01, 0.85, f"node {i}: $\\hat W_{i}$, {w.shape[1] - 2} neurons",
                    transform=ax.transAxes, fontsize=8, color=f.colour[i])
        else:
            _note(ax, f"node {i}: no NN weights from this protocol", f.colour[i])
        ax.set_ylabel(r"$\hat W_i$ [N·m]")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time t [s]")
    fig.suptitle(r"Fig. 5: NN output weights $\hat W_i$ (one line per neuron)")
    return fig


def fig6_phase(f: Figures) -> Any:
    """Fig. 6: phase plane, whole run (left) and the metrics window (right)."""
    fig, (ax_all, ax_late) = f.plt.subplots(1, 2, figsize=(12, 5.8))
    late_leader = f.t0 >= f.steady_from
    ax_late.plot(f.q0[late_leader], f.qd0[late_leader], color="0.6", lw=4.0, label="node 0 (leader)")
    for i in f.nodes:
        p = f.data.plant[i]
        ax_all.plot(p[:, 2], p[:, 3], color=f.colour[i], lw=0.8, label=f"node {i}")
        ax_all.plot(p[0, 2], p[0, 3], "o", color=f.colour[i], ms=4)
        late = p[:, 1] >= f.steady_from
        ax_late.plot(p[late, 2], p[late, 3], color=f.colour[i], lw=0.8, label=f"node {i}")
    ax_all.plot(f.q0, f.qd0, **f.leader_style)
    ax_all.set_title("whole run (dots: initial states)", fontsize=9)
    ax_late.set_title(f.steady_label, fontsize=9)
    for ax in (ax_all, ax_late):
        ax.set_xlabel("position q [rad]")
        ax.set_ylabel(r"velocity $\dot q$ [rad/s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    fig.suptitle(r"Fig. 6: phase plane $q$ vs $\dot q$ of every node and the leader")
    return fig
