"""One point of a sweep, run to its row of the table, wherever it runs (a pool process,
a Dask worker, this process).

Reference mode runs `run_reference` with no trace (unless traces are kept) and
feeds its messages to `SyncMetrics` as they are made: the metrics are the ones
`cosim inspect` gives for that run's trace, without writing or reading one.
Distributed mode is `cosim run` itself, in a child process; its summary.json
holds the same metrics from the recorded trace. A point that diverges, or
fails, is a row like any other (`outcome`).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orchestrator
from orchestrator.errors import EXIT_WRITE_FAILED, TRACE_FILE, is_disk_full, write_failure
from orchestrator.outputs import make_own_folder
from orchestrator.sweep.grid import Point

PACKAGE_ROOT = Path(orchestrator.__file__).resolve().parents[1]  # where `python -m orchestrator.cli` runs
OK = "ok"


@dataclass(frozen=True)
class PointJob:
    """Everything a worker needs to run one point: plain data, so it pickles anywhere."""

    point: Point
    scenario: str  # the scenario file, absolute
    overrides: tuple[str, ...]  # the sweep's --set, before the point's own values
    duration: float | None
    metrics_window: float | None
    mode: str  # "reference" | "distributed"
    trace_dir: str | None  # keep the point's trace here (--keep-traces)
    log: str | None = None  # the stacks and tracebacks of its user code, if it fails


def run_point(job: PointJob) -> dict[str, Any]:
    """The point's row: its metrics and outcome, and how long it took ("timing")."""
    started, cpu_started = time.perf_counter(), time.process_time()
    unwritten = None  # the point's trace could not be written (a full disk): not a result
    try:
        if job.mode == "reference":  # user code under its deadline: a hung point is an error row
            from orchestrator.run.supervision import run_supervised

            done = run_supervised(lambda: _unwritten_or_run(job))
            if isinstance(done, str):  # its trace met a full disk in the child: run again later
                raise Unwritten(done)
            metrics, outcome, timing = done
        else:
            metrics, outcome, timing = _run_distributed(job)
    except Unwritten as exc:
        metrics, outcome, timing, unwritten = None, f"error: {exc}", {}, str(exc)
    except Exception as exc:  # noqa: BLE001 - a point that cannot run is a result, not a crash
        if not is_disk_full(exc):
            metrics, outcome, timing = None, f"error: {first_line(exc)}", {}
        else:
            unwritten = write_failure(exc, Path(job.trace_dir) / TRACE_FILE if job.trace_dir else None)
            metrics, outcome, timing = None, f"error: {unwritten}", {}
    if unwritten is not None and job.trace_dir is not None:
        shutil.rmtree(job.trace_dir, ignore_errors=True)  # a trace cut short: it runs again whole
    timing["point_s"] = time.perf_counter() - started
    timing["point_cpu_s"] = time.process_time() - cpu_started  # this process's: a distributed run's are not
    return {"key": job.point.key, "outcome": outcome, "metrics": metrics, "timing": timing,
            **({"unwritten": unwritten} if unwritten is not None else {})}


def _unwritten_or_run(job: PointJob) -> tuple[Any, str, dict[str, Any]] | str:
    """`_run_reference` in the supervised child; a full disk there comes back as the line that
    says so (an exception's kind and errno do not all survive the way back to the parent)."""
    try:
        return _run_reference(job)
    except Exception as exc:
        if not is_disk_full(exc):
            raise
        return write_failure(exc, Path(job.trace_dir) / TRACE_FILE if job.trace_dir else None)


class Unwritten(Exception):
    """What a point wrote could not be written (a full disk): the point is run again later."""


def first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _load(job: PointJob) -> Any:
    from orchestrator.scenario import load

    return load(job.scenario, [*job.overrides, *job.point.overrides()], job.duration, job.point.seed,
                None, job.metrics_window)


def _run_reference(job: PointJob) -> tuple[dict | None, str, dict[str, float]]:
    from orchestrator.run.supervision import user_code_log

    if job.log is None:
        return _reference_point(job)
    with user_code_log(Path(job.log), keep_empty=False) as log:  # kept only if it says something
        return _reference_point(job, lambda exc: log.write("".join(traceback.format_exception(exc))))


def _reference_point(job: PointJob, log: Callable[[BaseException], None] | None = None,
                     ) -> tuple[dict | None, str, dict[str, float]]:
    from agents.divergence import outcome_of
    from orchestrator.run.reference import run_reference, trace_records
    from orchestrator.trace.metrics import SyncMetrics

    scenario = _load(job)
    metrics = SyncMetrics(window_s=scenario.simulation.metrics_window)
    tapped = [0.0]

    def tap(topic: str, message: dict[str, Any]) -> None:  # timed: the metrics are sweep overhead
        t0 = time.perf_counter()
        metrics.add(topic, message)
        tapped[0] += time.perf_counter() - t0

    out = None
    if job.trace_dir is not None:
        out = Path(job.trace_dir)
        make_own_folder(out)
    result = run_reference(scenario, out, "sweep", tap=tap, log=log)
    if result["interrupt"] is not None:
        raise result["interrupt"]
    outcome = outcome_of(result["error"])
    # what the trace's own records would say, so the metrics are the trace's (`cosim inspect`)
    return (metrics.result(trace_records(scenario, result)), outcome,
            {"run_s": result["wall_time_s"] - tapped[0], "metrics_s": tapped[0]})


def _run_distributed(job: PointJob) -> tuple[dict | None, str, dict[str, float]]:
    work = Path(job.trace_dir) if job.trace_dir is not None else Path(tempfile.mkdtemp(prefix="cosim-sweep-"))
    argv = [sys.executable, "-m", "orchestrator.cli", "run", job.scenario, "--out", str(work), "--force",
            "--seed", str(job.point.seed)]
    for override in (*job.overrides, *job.point.overrides()):
        argv += ["--set", override]
    if job.duration is not None:
        argv += ["--duration", repr(job.duration)]
    if job.metrics_window is not None:
        argv += ["--metrics-window", repr(job.metrics_window)]
    try:
        done = subprocess.run(argv, cwd=PACKAGE_ROOT, capture_output=True, text=True,
                              stdin=subprocess.DEVNULL, check=False)
        summary_path = work / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    finally:
        if job.trace_dir is None:
            shutil.rmtree(work, ignore_errors=True)
    last = (done.stderr.strip().splitlines() or [f"exit code {done.returncode}"])[-1]
    if done.returncode == EXIT_WRITE_FAILED:  # `cosim run`'s "disk full writing ...": no result
        raise Unwritten(last.removeprefix("cosim run: "))
    if summary is None:
        return None, f"error: {last}", {}
    metrics = {key: summary[key] for key in ("window_s", "window", "steady_state", "completion",
                                             "last_5s", "whole_run", "steps", "simulated_time_s",
                                             "links") if key in summary}
    timing = {"run_s": summary["wall_time_s"]}
    if done.returncode == 0 and not summary.get("error"):
        return metrics, OK, timing
    from agents.divergence import outcome_of

    return metrics, outcome_of(summary.get("error") or f"exit code {done.returncode}"), timing


def log_file(out: Path, index: int) -> Path:
    """Where the stacks and tracebacks of point number ``index``'s user code go, if it fails."""
    return out / "logs" / f"point-{index:05d}.log"


def trace_folder(out: Path, index: int) -> Path:
    """Where --keep-traces puts the trace (TRACE_FILE) of point number ``index`` of the grid."""
    return out / "traces" / f"point-{index:05d}"
