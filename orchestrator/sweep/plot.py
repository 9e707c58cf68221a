"""`cosim plot-sweep`: a sweep's table drawn against what it varied.

One varied key: the metric against the key, the median over seeds as a line and
the spread (lowest to highest seed) as a band, on a log axis, with the values
where a seed diverged marked and the tracking threshold drawn. Two varied keys:
a heat map of the median, each cell with its value, and the share of seeds that
diverged where any did.
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path
from typing import Any

from orchestrator.errors import UsageError
from orchestrator.outputs import open_output
from orchestrator.sweep.table import COLUMN_LABELS, MAX_SPEC_BYTES, SPEC_FILE, read_table
from plant_fmu.bounded_files import read_regular


def _axes_of(folder: Path) -> list[list[str]]:
    try:
        spec = json.loads(read_regular(folder / SPEC_FILE, MAX_SPEC_BYTES))
        axes = [list(axis["keys"]) for axis in spec["vary"]]
    except (OSError, ValueError, KeyError, TypeError, RecursionError):  # FileRefused included
        raise UsageError(f"{folder}: no readable {SPEC_FILE} (not a sweep folder)") from None
    if not all(isinstance(key, str) for keys in axes for key in keys):
        raise UsageError(f"{folder}: {SPEC_FILE} names no varied keys (not a sweep folder)")
    return axes


def _label(keys: list[str]) -> str:
    return " + ".join(keys)


def _value(row: dict[str, Any], keys: list[str]) -> Any:
    values = tuple(row[k] for k in keys)
    return values[0] if len(values) == 1 else values


def _tick(value: Any) -> str:
    return "+".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value) \
        if isinstance(value, tuple) else (f"{value:g}" if isinstance(value, float) else str(value))


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


class Cell:
    """The seeds of one combination: the metric of those that ran to the end, and how many diverged."""

    def __init__(self) -> None:
        self.values: list[float] = []
        self.diverged = 0
        self.seeds = 0
        self.transient = 0  # values of runs no longer than their window: the whole run, offset included

    def add(self, row: dict[str, Any], metric: str) -> None:
        self.seeds += 1
        if row["outcome"].startswith("diverged"):
            self.diverged += 1
        elif row["outcome"] == "ok" and isinstance(row.get(metric), int | float) and row[metric] > 0:
            self.values.append(row[metric])
            if row.get("steady_state") is False:
                self.transient += 1

    @property
    def median(self) -> float:
        return statistics.median(self.values) if self.values else math.nan


TRANSIENT_NOTE = ("transient: the runs are no longer than their metrics window, so the value is "
                  "over the whole run, its initial offset included, not a steady state")


def _metric_label(metric: str, cells: dict[tuple, Cell]) -> str:
    """The metric's label, true of the window its values are over: "over the last window"
    only if no value is of a run no longer than the window."""
    label = COLUMN_LABELS.get(metric, metric)
    if any(cell.transient for cell in cells.values()):
        label = label.replace("over the last window", "over the window (transient: whole run)")
    return label


def _cells(rows: list[dict[str, Any]], axes: list[list[str]], metric: str) -> dict[tuple, Cell]:
    cells: dict[tuple, Cell] = {}
    for row in rows:
        cells.setdefault(tuple(_value(row, keys) for keys in axes), Cell()).add(row, metric)
    return cells


def _read(folder: Path, metric: str) -> tuple[list[dict[str, Any]], list[list[str]]]:
    rows = read_table(folder)
    axes = _axes_of(folder)
    missing = sorted({key for keys in axes for key in keys} - set(rows[0]))
    if missing:
        raise UsageError(f"{folder}: the table has no column {', '.join(missing)}, which {SPEC_FILE} "
                         "says was varied")
    if metric not in rows[0]:
        raise UsageError(f"--metric {metric}: not a column of the table "
                         f"(columns: {', '.join(k for k in rows[0] if k != 'links')})")
    if len(axes) not in (1, 2):
        raise UsageError(f"{folder}: plot-sweep draws one or two varied keys; this sweep varies {len(axes)}")
    return rows, axes


def summary_table(folder: Path, metric: str = "disagreement") -> list[str]:
    """The figure's numbers as a Markdown table: per combination, the seeds that finished,
    how many diverged, and the median, lowest and highest of the metric over the others."""
    rows, axes = _read(folder, metric)
    cells = _cells(rows, axes, metric)
    head = [_label(keys) for keys in axes]
    transient = any(cell.transient for cell in cells.values())
    extra = ["transient"] if transient else []
    lines = ["| " + " | ".join([*head, "seeds", "diverged", f"median {metric}", "min", "max", *extra])
             + " |", "|" + "---|" * (len(head) + 5 + len(extra))]
    for combination, cell in cells.items():
        # "-": no point of the cell that did not diverge, so no value to summarise (not a NaN)
        numbers = [f"{v:.3g}" if math.isfinite(v) else "-"
                   for v in (cell.median, min(cell.values, default=math.nan),
                             max(cell.values, default=math.nan))]
        flag = [f"{cell.transient}/{len(cell.values)}"] if transient else []
        lines.append("| " + " | ".join([*map(_tick, combination), str(cell.seeds), str(cell.diverged),
                                        *numbers, *flag]) + " |")
    if transient:
        lines += ["", f"{metric}: {_metric_label(metric, cells)}; {TRANSIENT_NOTE}"]
    return lines


def plot_sweep(folder: Path, out: Path | None = None, threshold: float | None = 0.05,
               metric: str = "disagreement") -> list[Path]:
    rows, axes = _read(folder, metric)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = out or folder  # made and shown writable by the command line (--out)
    cells = _cells(rows, axes, metric)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    if len(axes) == 1:
        _against_one(ax, cells, axes[0], metric, threshold)
    else:
        _heat_map(fig, ax, cells, axes, metric)
    transient = " (TRANSIENT: runs no longer than the window)" if any(
        cell.transient for cell in cells.values()) else ""
    ax.set_title(f"{folder.name}: {metric}, median over seeds{transient}", fontsize=10)
    fig.tight_layout()
    path = out / f"sweep-{metric}.png"
    try:
        with open_output(path) as png:  # not through a symlink at its name
            fig.savefig(png, format=path.suffix.lstrip(".") or "png")
    except OSError as exc:  # a folder named like the figure, a full disk
        raise UsageError(f"{path}: cannot write the figure ({exc.strerror or exc})") from None
    finally:
        plt.close(fig)
    return [path]


def _against_one(ax: Any, cells: dict[tuple, Cell], keys: list[str], metric: str,
                 threshold: float | None) -> None:
    xs = [x for (x,) in cells]
    numeric = _numeric(xs)
    positions = xs if numeric else list(range(len(xs)))
    medians = [cells[(x,)].median for x in xs]
    low = [min(cells[(x,)].values, default=math.nan) for x in xs]
    high = [max(cells[(x,)].values, default=math.nan) for x in xs]
    ax.fill_between(positions, low, high, alpha=0.25, label="spread over seeds (min to max)")
    ax.plot(positions, medians, "o-", label="median over seeds")
    if threshold is not None:
        ax.axhline(threshold, color="k", linestyle=":", linewidth=1, label=f"threshold {threshold:g}")
    diverged = [(p, cells[(x,)]) for p, x in zip(positions, xs, strict=True) if cells[(x,)].diverged]
    if diverged:
        ax.axvline(diverged[0][0], color="r", linestyle="--", linewidth=1,
                   label="divergence boundary (first value where a seed diverged)")
        # a diverged seed has no value to draw (its disagreement is that of a run cut short):
        # a red cross at the top of the axes at each value where any did
        ax.plot([p for p, _ in diverged], [0.97] * len(diverged), "rx", markersize=8,
                transform=ax.get_xaxis_transform(), label="diverged (outcome), not drawn as a value")
        for p, cell in diverged:
            ax.annotate(f"{cell.diverged}/{cell.seeds} div.", (p, 1), xycoords=("data", "axes fraction"),
                        xytext=(0, -18), textcoords="offset points", ha="center", fontsize=7, color="r")
    ax.set_yscale("log")
    if not numeric:
        ax.set_xticks(positions, [_tick(x) for x in xs], fontsize=8)
    ax.set_xlabel(_label(keys))
    ax.set_ylabel(_metric_label(metric, cells), fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)


def _heat_map(fig: Any, ax: Any, cells: dict[tuple, Cell], axes: list[list[str]], metric: str) -> None:
    from matplotlib.colors import LogNorm

    xs = list(dict.fromkeys(x for x, _ in cells))
    ys = list(dict.fromkeys(y for _, y in cells))
    grid = [[cells[(x, y)].median if (x, y) in cells else math.nan for x in xs] for y in ys]
    finite = [v for line in grid for v in line if math.isfinite(v)]
    norm = LogNorm(min(finite), max(finite)) if finite and min(finite) < max(finite) else None
    image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", norm=norm)
    fig.colorbar(image, ax=ax).set_label(f"{_metric_label(metric, cells)}\n(median over seeds)",
                                         fontsize=7)
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            cell = cells.get((x, y))
            if cell is None:
                continue
            text = f"{cell.median:.2g}" if math.isfinite(cell.median) else "-"
            if cell.diverged:
                text += f"\n{cell.diverged}/{cell.seeds} div."
            if cell.transient:
                text += "\ntransient"
            light = math.isfinite(cell.median) and norm is not None and norm(cell.median) > 0.6
            ax.text(i, j, text, ha="center", va="center", fontsize=7, color="k" if light else "w")
    ax.set_xticks(range(len(xs)), [_tick(x) for x in xs], fontsize=8)
    ax.set_yticks(range(len(ys)), [_tick(y) for y in ys], fontsize=8)
    ax.set_xlabel(_label(axes[0]))
    ax.set_ylabel(_label(axes[1]))
