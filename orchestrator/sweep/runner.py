"""`cosim sweep`: check every point, resume what a folder holds, run the rest, write the table.

Every point's scenario is loaded (and so checked) before anything runs, so a
bad value is one line and nothing starts. Points already in the folder's
journal are not run again. However the run ends (done, Ctrl-C, SIGTERM), the
table is rewritten from the journal, so what finished is never lost.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from orchestrator.errors import ScenarioError, UsageError, exit_cleanly_on_sigterm, signals_deferred
from orchestrator.outputs import replace_file
from orchestrator.run.supervision import run_supervised
from orchestrator.sweep import engines
from orchestrator.sweep.grid import Axis, Point, points
from orchestrator.sweep.point import PointJob, log_file, trace_folder
from orchestrator.sweep.progress import Progress
from orchestrator.sweep.table import Journal, prepare_folder, read_journal, write_tables

TIMING_FILE = "timing.json"
TABLES_EVERY_S = 5.0
CHECKING_SAID_FROM = 1000  # points; fewer are checked in a few seconds at most


@dataclass(frozen=True)
class SweepRequest:
    scenario: str | None  # a file or a name in scenarios/, as `cosim run` takes it
    overrides: tuple[str, ...]  # --set, the same for every point
    axes: tuple[Axis, ...]
    seeds: int  # seeds 1..N
    duration: float | None
    metrics_window: float | None
    mode: str
    out: Path
    jobs: int = 1
    scheduler: str | None = None
    keep_traces: bool = False


@dataclass
class SweepOutcome:
    total: int
    done: int
    ran: int
    counts: dict[str, int] = field(default_factory=dict)  # ok / diverged / error, of the whole table
    unwritten: list[str] = field(default_factory=list)  # points whose trace hit a full disk
    wall_s: float = 0.0
    run_s: float = 0.0  # the points' own simulation time, summed
    jobs: int = 1  # the local pool's processes (--jobs, capped at the usable CPUs and the points)
    interrupt: BaseException | None = None


def check_points(request: SweepRequest, grid: list[Point]) -> tuple[str, str | None]:
    """Load every point's scenario (the checks of `cosim run`, the sampling period's included):
    the scenario file, absolute, and a warning if some points are too short for their metrics
    window."""
    from orchestrator.scenario import load, resolve_path
    from orchestrator.scenario.document import read_document
    from orchestrator.scenario.plants import check_plants
    from orchestrator.scenario.sampling import check_sampling

    source = ""
    transient = []  # (duration, window) of the points no longer than their metrics window
    document = read_document(resolve_path(request.scenario))  # read and parsed once, not per point
    if len(grid) >= CHECKING_SAID_FROM:  # a few ms each: say why nothing else shows yet
        print(f"cosim sweep: checking the scenario of each of the {len(grid)} points before any runs",
              file=sys.stderr, flush=True)
    for point in grid:
        try:
            scenario = load(request.scenario, [*request.overrides, *point.overrides()], request.duration,
                            point.seed, None, request.metrics_window, document=document)
            if not source:
                check_plants(scenario)  # the FMUs are the same for every point
                source = str(Path(scenario.source).resolve())
            check_sampling(scenario)  # the period or the gains may be what the point varies
        except ScenarioError as exc:
            given = set(point.overrides())
            message = str(exc)
            if any(message.startswith(f"--set {text}:") for text in given):
                message = "--vary " + message.removeprefix("--set ")
            raise ScenarioError(message) from None
        simulation = scenario.simulation
        if simulation.duration <= simulation.metrics_window:
            transient.append((simulation.duration, simulation.metrics_window))
    warning = None
    if transient:
        duration, window = transient[0]
        warning = (f"cosim sweep: warning: {len(transient)} of {len(grid)} points last {duration:g} s, "
                   f"not longer than the {window:g} s metrics window: their window columns "
                   f"(disagreement, nn_error, ...) cover the whole run, transient included "
                   f"(column steady_state false)")
    return source, warning


def spec_of(request: SweepRequest) -> dict[str, Any]:
    """What makes two sweeps the same sweep (not how they run: jobs, engine, traces). The
    scenario as given, so that a sweep folder resumes from another checkout too."""
    spec = {"scenario": request.scenario or "default", "set": list(request.overrides),
            "vary": [{"keys": list(a.keys), "values": [list(v) for v in a.values]} for a in request.axes],
            "seeds": request.seeds, "duration": request.duration,
            "metrics_window": request.metrics_window, "mode": request.mode}
    return json.loads(json.dumps(spec))


def run_sweep(request: SweepRequest) -> SweepOutcome:
    grid = points(list(request.axes), list(range(1, request.seeds + 1)))
    # every point loaded: the plug-in's import and the sampling check's FMU steps are user code,
    # so under its deadline, in a supervised child (orchestrator/run/supervision.py)
    source, warning = run_supervised(lambda: check_points(request, grid))
    client = engines.connect(request.scheduler) if request.scheduler else None  # unreachable: one line
    try:
        prepare_folder(request.out, spec_of(request))
        if warning:  # once the sweep is sure to start: a refusal stays one line
            print(warning, file=sys.stderr, flush=True)
        return _run(request, grid, source, client)
    finally:
        if client is not None:
            client.close()


def _run(request: SweepRequest, grid: list[Point], source: str, client: Any) -> SweepOutcome:
    exit_cleanly_on_sigterm()  # from here on SIGTERM stops the sweep as Ctrl-C does
    done = read_journal(request.out)
    order = run_order(grid)
    jobs = [PointJob(grid[i], source, request.overrides, request.duration, request.metrics_window,
                     request.mode, str(trace_folder(request.out, i)) if request.keep_traces else None,
                     str(log_file(request.out, i)))
            for i in order if grid[i].key not in done]
    outcome = SweepOutcome(total=len(grid), done=len(grid) - len(jobs), ran=0)
    if client is None:
        outcome.jobs, note = engines.pool_size(request.jobs, len(jobs))
        if note:
            print(note, file=sys.stderr, flush=True)
    journal = Journal(request.out)
    progress = Progress(len(grid), outcome.done)
    timings: list[dict[str, float]] = []
    started = time.perf_counter()

    tables_written = -math.inf  # the first point's row is on disk at once

    def on_done(record: dict[str, Any]) -> None:
        nonlocal tables_written
        if "unwritten" in record:  # its trace hit a full disk: no row, the next run of the command runs it
            outcome.unwritten.append(record["unwritten"])
            progress.point_done(record["outcome"])
            return
        # a Ctrl-C between the two left a point in the journal (the resume skips it) and not in
        # the table the interrupt writes (found with the suite on both cores): both, or neither
        with signals_deferred:
            journal.append(record)
            done[record["key"]] = record
        timings.append(record["timing"])
        outcome.ran += 1
        # the table is readable while the sweep runs, at most TABLES_EVERY_S old: rewriting it
        # after every point would write n(n+1)/2 rows over a sweep of n points
        if time.perf_counter() - tables_written >= TABLES_EVERY_S:
            write_tables(request.out, grid, done)
            tables_written = time.perf_counter()
        progress.point_done(record["outcome"])

    try:
        if client is not None:
            engines.run_dask(jobs, client, on_done)
        else:
            engines.run_local(jobs, outcome.jobs, on_done)
    except KeyboardInterrupt as interrupt:  # Ctrl-C, or SIGTERM (errors.Terminated)
        outcome.interrupt = interrupt
    finally:
        outcome.wall_s = time.perf_counter() - started
        journal.close()
        progress.close()
        outcome.done = write_tables(request.out, grid, done)
        _write_timing(request, outcome, timings)
    for point in grid:
        if point.key in done:
            kind = done[point.key]["outcome"].split(" ")[0].rstrip(":")
            outcome.counts[kind] = outcome.counts.get(kind, 0) + 1
    return outcome


def coarse_to_fine(n: int) -> list[int]:
    """0..n-1 with the ends first, then the middle, then the middles of the halves, ...:
    however few of them have run, they span the range."""
    order = [0, n - 1] if n > 1 else list(range(n))
    spans = [(0, n - 1)]
    while spans:
        low, high = spans.pop(0)
        if high - low > 1:
            middle = (low + high) // 2
            order.append(middle)
            spans += [(low, middle), (middle, high)]
    return order


def run_order(grid: list[Point]) -> list[int]:
    """The order the points are run in (not the table's): seed by seed, and within a seed
    coarse to fine, so that a sweep stopped early has already seen the whole range."""
    seeds = sorted({point.seed for point in grid})
    per_seed = [[i for i, point in enumerate(grid) if point.seed == seed] for seed in seeds]
    return [indices[k] for indices in per_seed for k in coarse_to_fine(len(indices))]


def _write_timing(request: SweepRequest, outcome: SweepOutcome, timings: list[dict[str, float]]) -> None:
    """How long this run of the command took, and how much of it the points' simulations."""
    outcome.run_s = sum(t.get("run_s", 0.0) for t in timings)
    record = {"engine": f"dask {request.scheduler}" if request.scheduler else f"local, {outcome.jobs} jobs",
              "mode": request.mode, "points_run": outcome.ran, "wall_s": outcome.wall_s,
              "points_per_minute": 60 * outcome.ran / outcome.wall_s if outcome.wall_s else None,
              "run_s": outcome.run_s,  # the simulations alone (reference: without the metrics)
              "metrics_s": sum(t.get("metrics_s", 0.0) for t in timings),
              "point_s": sum(t.get("point_s", 0.0) for t in timings),
              "point_cpu_s": sum(t.get("point_cpu_s", 0.0) for t in timings),
              "interrupted": outcome.interrupt is not None}
    if outcome.ran:
        replace_file(request.out / TIMING_FILE, (json.dumps(record, indent=1) + "\n").encode())


def overhead_fraction(outcome: SweepOutcome, jobs: int) -> float | None:
    """The share of the pool's time not spent simulating: start-up, scenario loading,
    metrics, the journal and the table (a local pool of ``jobs`` only)."""
    if not outcome.ran or not outcome.wall_s:
        return None
    return 1.0 - outcome.run_s / (outcome.wall_s * jobs)


def refuse_bad_request(request: SweepRequest) -> None:
    if request.seeds < 1:
        raise UsageError(f"--seeds {request.seeds}: at least 1")
    if request.jobs < 1:
        raise UsageError(f"--jobs {request.jobs}: at least 1")
