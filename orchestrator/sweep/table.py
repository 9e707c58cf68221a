"""A sweep's folder: what sweep it holds, the journal of finished points, the results table.

`sweep.json` says which sweep the folder holds, so a rerun of the same command
resumes it and a different one is refused. `points.jsonl` gets one line per
finished point, flushed as each finishes: an interrupted sweep loses only the
points that were running. `results.parquet` and `results.csv` are rebuilt from
the journal, one row per point in the grid's order, so the same sweep gives the
same table whatever ran it and in whatever order the points finished.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from agents.divergence import verdict_step
from orchestrator.errors import UsageError
from orchestrator.sweep.grid import Point

SPEC_FILE = "sweep.json"
JOURNAL_FILE = "points.jsonl"
PARQUET_FILE = "results.parquet"
CSV_FILE = "results.csv"

# The columns after the varied keys and the seed, and where each comes from in the
# metrics of `orchestrator.trace.metrics` (the window is simulation.metrics_window, 5 s).
METRIC_COLUMNS = {
    "disagreement": ("last_5s", "max_abs_q_error"),  # max_i |q_i - q_0| over the window [rad]
    "rms_q_error": ("last_5s", "rms_q_error"),
    "max_abs_qd_error": ("last_5s", "max_abs_qd_error"),
    "nn_error": ("last_5s", "rms_f_error"),  # rms(f_i - f_hat_i) over the window [N m]
    "max_abs_u": ("last_5s", "max_abs_u"),
    "max_abs_u_run": ("whole_run", "max_abs_u"),
    "max_abs_W": ("last_5s", "max_abs_W"),
    # False when the run is not longer than the window: the window columns then cover the
    # whole run, its transient included
    "steady_state": ("steady_state",),
    "steps": ("steps",),
}
LINK_COLUMNS = ("sent", "dropped", "drop_rate", "longest_drop_burst", "mean_age_steps")
# what each column is, with its unit, for the axes of `cosim plot-sweep`
COLUMN_LABELS = {
    "disagreement": "max_i |q_i - q_0| over the last window [rad]",
    "rms_q_error": "rms(q_i - q_0) over the last window [rad]",
    "max_abs_qd_error": "max_i |qd_i - qd_0| over the last window [rad/s]",
    "nn_error": "rms(f_i - f_hat_i) over the last window [N m]",
    "max_abs_u": "max |u_i| over the last window [N m]",
    "max_abs_u_run": "max |u_i| over the whole run [N m]",
    "max_abs_W": "max |W_i| over the last window",
    "drop_rate": "share of messages dropped",
    "longest_drop_burst": "longest run of drops on one link [steps]",
    "mean_age_steps": "mean age of the values used [steps]",
}


def prepare_folder(out: Path, spec: dict[str, Any]) -> None:
    """Make the folder, or check it holds this very sweep; one line if not."""
    path = out / SPEC_FILE
    if path.exists():
        try:
            held = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise UsageError(f"--out {out}: {SPEC_FILE} cannot be read ({exc})") from None
        if held != spec:
            differ = sorted(k for k in set(held) | set(spec) if held.get(k) != spec.get(k))
            raise UsageError(f"--out {out}: holds a different sweep (its {', '.join(differ)} differ); "
                             f"give another --out, or the same command as before to resume it")
        return
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out {out}: exists and holds something other than a sweep")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot make this folder ({exc.strerror or exc})") from None
    path.write_text(json.dumps(spec, indent=1) + "\n")


def read_journal(out: Path) -> dict[str, dict[str, Any]]:
    """The finished points by key; a last line cut short by an interrupt is left out."""
    done: dict[str, dict[str, Any]] = {}
    path = out / JOURNAL_FILE
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        done[record["key"]] = record
    return done


class Journal:
    """Appends finished points to points.jsonl, each on disk before the next is taken."""

    def __init__(self, out: Path) -> None:
        self._file = open(out / JOURNAL_FILE, "a")  # noqa: SIM115 - closed by close()

    def append(self, record: dict[str, Any]) -> None:
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()


def row_of(point: Point, record: dict[str, Any]) -> dict[str, Any]:
    """One row of the table: the varied values, the seed, the outcome, the metrics, the links."""
    row: dict[str, Any] = dict(point.values)
    outcome = record["outcome"]
    row["seed"] = point.seed
    row["outcome"] = outcome
    row["diverged_step"] = verdict_step(outcome)
    metrics = record.get("metrics")
    for column, path in METRIC_COLUMNS.items():
        value: Any = metrics
        for part in path:
            value = value.get(part) if isinstance(value, dict) else None
        row[column] = value
    row.update(link_totals((metrics or {}).get("links")))
    row["links"] = json.dumps((metrics or {}).get("links"), sort_keys=True) if metrics else None
    return row


def link_totals(links: dict[str, dict[str, Any]] | None) -> dict[str, Any]:
    """Every link's counts summed; the longest burst of any link; the mean age over all
    links (each link's mean weighted by what it sent)."""
    if not links:
        return dict.fromkeys(LINK_COLUMNS)
    sent = sum(e["sent"] for e in links.values())
    dropped = sum(e["dropped"] for e in links.values())
    aged = [(e["mean_age_steps"], e["sent"]) for e in links.values() if e["mean_age_steps"] is not None]
    weight = sum(w for _, w in aged)
    return {"sent": sent, "dropped": dropped, "drop_rate": dropped / sent if sent else 0.0,
            "longest_drop_burst": max(e["longest_drop_burst"] for e in links.values()),
            "mean_age_steps": sum(a * w for a, w in aged) / weight if weight else None}


def write_tables(out: Path, grid: list[Point], done: dict[str, dict[str, Any]]) -> int:
    """results.parquet and results.csv of the finished points, in grid order; the row count."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    rows = [row_of(point, done[point.key]) for point in grid if point.key in done]
    if not rows:
        return 0
    table = pa.Table.from_pylist(rows)
    for name, write in ((PARQUET_FILE, pq.write_table), (CSV_FILE, pacsv.write_csv)):
        partial = out / f".{name}.partial"
        write(table, partial)
        partial.replace(out / name)  # never a half-written table, even if interrupted here
    return len(rows)


def read_table(out: Path) -> list[dict[str, Any]]:
    """The rows of DIR/results.parquet, for `cosim plot-sweep`."""
    import pyarrow.parquet as pq

    path = out / PARQUET_FILE
    if not path.exists():
        raise UsageError(f"{out}: no {PARQUET_FILE} (not a sweep folder, or no point finished yet)")
    return pq.read_table(path).to_pylist()
