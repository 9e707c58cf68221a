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
from orchestrator.errors import UsageError, signals_deferred
from orchestrator.outputs import APPEND, OutputRefused, fresh_partial, make_own_folder, open_output
from orchestrator.sweep.grid import Point
from plant_fmu.bounded_files import MIB, FileRefused, open_regular, read_regular

SPEC_FILE = "sweep.json"
JOURNAL_FILE = "points.jsonl"
PARQUET_FILE = "results.parquet"
CSV_FILE = "results.csv"
MAX_SPEC_BYTES = 1 * MIB  # sweep.json: the command's arguments
MAX_JOURNAL_BYTES = 1024 * MIB  # points.jsonl: about 2 KiB a point, at most MAX_POINTS points
MAX_TABLE_BYTES = 1024 * MIB  # results.parquet, read whole by plot-sweep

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
    """Make the folder, or check it holds this very sweep; one line if not.

    sweep.json is written whole or not at all (a partial file renamed into place), so a sweep
    that stopped at its start (a full disk) leaves a folder the same command starts again in;
    a sweep.json left empty or cut short by an older cosim, with no point recorded, is
    written again rather than refused."""
    path = out / SPEC_FILE
    if out.is_dir():  # what a start that failed while writing sweep.json may have left
        (out / f".{SPEC_FILE}.partial").unlink(missing_ok=True)
    if path.exists() and not _started_without_points(out):
        try:
            held = json.loads(read_regular(path, MAX_SPEC_BYTES))
        except (OSError, ValueError, RecursionError) as exc:  # FileRefused included; nested too deep
            raise UsageError(f"--out {out}: {SPEC_FILE} cannot be read ({exc})") from None
        if held != spec:
            differ = sorted(k for k in set(held) | set(spec) if held.get(k) != spec.get(k))
            raise UsageError(f"--out {out}: holds a different sweep (its {', '.join(differ)} differ); "
                             f"give another --out, or the same command as before to resume it")
        return
    if out.exists() and (not out.is_dir() or any(p.name != SPEC_FILE for p in out.iterdir())):
        raise UsageError(f"--out {out}: exists and holds something other than a sweep")
    try:
        make_own_folder(out)
    except OutputRefused as exc:
        raise UsageError(f"--out {exc}") from None
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot make this folder ({exc.strerror or exc})") from None
    write_whole(path, json.dumps(spec, indent=1) + "\n")


def _started_without_points(out: Path) -> bool:
    """A sweep.json that does not parse, in a folder with no point recorded: a start that failed
    while writing it (a full disk), not another sweep."""
    try:
        json.loads(read_regular(out / SPEC_FILE, MAX_SPEC_BYTES))
        return False
    except (OSError, ValueError, RecursionError):
        journal = out / JOURNAL_FILE
        return not journal.exists() or journal.stat().st_size == 0


def write_whole(path: Path, text: str) -> None:
    """PATH holding TEXT, or (on any error: a full disk) left as it was, with no partial file."""
    partial = fresh_partial(path)  # made afresh: no symlink of anyone's followed
    try:
        with open_output(partial, "w") as out:
            out.write(text)
            out.flush()
            os.fsync(out.fileno())
        partial.replace(path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise


def read_journal(out: Path) -> dict[str, dict[str, Any]]:
    """The finished points by key. A last line cut short (SIGKILL, a full disk) is cut off the
    file here, so that the next record starts on a line of its own instead of joining it."""
    done: dict[str, dict[str, Any]] = {}
    path = out / JOURNAL_FILE
    if not path.exists():
        return done
    try:
        data = read_regular(path, MAX_JOURNAL_BYTES)
    except OSError as exc:  # plant_fmu.bounded_files.FileRefused included
        raise UsageError(f"--out {out}: {JOURNAL_FILE} cannot be read ({exc.strerror or exc})") from None
    whole = data.rfind(b"\n") + 1  # the torn tail after the last newline, if any
    if whole < len(data):
        os.truncate(path, whole)
    for line in data[:whole].decode(errors="replace").splitlines():
        try:
            record = json.loads(line)
        except (ValueError, RecursionError):  # a damaged line: that point runs again
            continue
        if isinstance(record, dict) and isinstance(record.get("key"), str):
            done[record["key"]] = record
    return done


class Journal:
    """Appends finished points to points.jsonl, each on disk before the next is taken."""

    def __init__(self, out: Path) -> None:
        self._file = open_output(out / JOURNAL_FILE, "a", APPEND)  # noqa: SIM115 - closed by close()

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
    """results.parquet and results.csv of the finished points, in grid order; the row count.
    Ctrl-C and SIGTERM wait for its end: one that landed inside pyarrow's first, lazy import of
    pandas left pyarrow half imported, and the table that the interrupt then writes failed."""
    with signals_deferred:
        return _write_tables(out, grid, done)


def _write_tables(out: Path, grid: list[Point], done: dict[str, dict[str, Any]]) -> int:
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    rows = [row_of(point, done[point.key]) for point in grid if point.key in done]
    if not rows:
        return 0
    table = pa.Table.from_pylist(rows)
    for name, write in ((PARQUET_FILE, pq.write_table), (CSV_FILE, pacsv.write_csv)):
        partial = out / f".{name}.partial"
        try:
            write(table, partial)
            partial.replace(out / name)  # never a half-written table
        except BaseException:
            partial.unlink(missing_ok=True)  # a full disk: leave no partial table behind
            raise
    return len(rows)


def read_table(out: Path) -> list[dict[str, Any]]:
    """The rows of DIR/results.parquet, for `cosim plot-sweep`: one line if it is not a regular
    file of at most MAX_TABLE_BYTES, not a parquet table, or one with no rows or no outcome."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = out / PARQUET_FILE
    if not path.exists():
        raise UsageError(f"{out}: no {PARQUET_FILE} (not a sweep folder, or no point finished yet)")
    try:
        with open_regular(path, MAX_TABLE_BYTES) as stream:
            # from memory and on this thread: pyarrow's own I/O threads on a Python file object
            # sometimes outlived the interpreter and aborted the process at exit
            rows = pq.read_table(pa.BufferReader(stream.read()), use_threads=False).to_pylist()
    except FileRefused as exc:
        raise UsageError(f"{exc} (a sweep's table is a parquet file)") from None
    except (pa.ArrowException, OSError, ValueError) as exc:  # a damaged or foreign file
        reason = " ".join(str(exc).split())[:200]
        raise UsageError(f"{path}: not a readable parquet table ({reason})") from None
    if not rows:
        raise UsageError(f"{path}: the table has no rows (no point finished yet)")
    if not all(isinstance(row.get("outcome"), str) for row in rows):
        raise UsageError(f"{path}: not a sweep's table (no text column 'outcome')")
    return rows
