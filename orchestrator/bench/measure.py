"""`cosim bench`: where the time of a step goes, measured in one run on this machine.

(a) the bus floor: a 3-hop relay A → B → C → A between three processes;
(b) the in-process reference's steps/s, and the cost of one FMU call;
(c) for N = 5, 10, 20 and 50 followers on ring-plus-chords graphs, with and
    without recording: the distributed lockstep's steps/s and step times, and
    the bus's ceiling measured beside it (`orchestrator.bench.bare`: the same
    processes and messages without the work), so each row says what fraction
    of the bus's own speed the run keeps;
(d) for each N, the fastest --realtime period whose p99 lateness stays under
    20 % of the period;
(e) with --levers, each data-plane lever against its alternative, interleaved.
Figures go to stdout (or --json); `--write-docs` puts them into
docs/BENCHMARKS.md ("## Lockstep"), and only a full bench may do so.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from orchestrator.bench.levers import measure_levers
from orchestrator.bench.pairs import interleaved, median, median_cpu
from orchestrator.bench.parts import bus_floor, fmu_cost, reference_speed, writer_cost
from orchestrator.bench.realtime import PERIODS, fixed_probes, sustainable_period
from orchestrator.bench.runs import BenchRunFailed, lockstep, ring_with_chords
from orchestrator.bench.skeleton import part_costs, skeleton_pairs
from orchestrator.errors import UsageError
from orchestrator.scenario import REPO_ROOT
from orchestrator.trace.metadata import software_versions

FOLLOWERS = (5, 10, 20, 50)
# steps per lockstep measurement: fewer for larger N, whose steps are slower
STEPS = {5: 2000, 10: 1000, 20: 600, 50: 300}
QUICK_STEPS = {5: 600, 10: 300, 20: 150, 50: 80}
# a full run does the bare run's work and more: a ratio above this means the pair was disturbed
MAX_CREDIBLE_RATIO = 1.05


def lockstep_rows(scenario: Path, steps: int, work: Path, record: bool, rounds: int,
                  remeasure: int = 2) -> dict[str, Any]:
    """The full run and its ceiling (the bare run), interleaved; the row of the table.

    The full run does the bare run's work and more, so a pair whose ratio is above
    MAX_CREDIBLE_RATIO was disturbed (the machine is shared): it is measured again, up to
    ``remeasure`` more pairs, and left out. If no pair is credible, the row says so
    (``ratio_valid`` False) and no target is met on it.
    """
    recorder = "router" if record else None  # as `cosim run` places it
    runs = {"full": lambda: lockstep(scenario, steps, work, recorder),
            "bare": lambda: lockstep(scenario, steps, work, recorder, bare=True)}
    pairs = interleaved(runs, rounds)
    full, bare = pairs["full"], pairs["bare"]
    kept = [(f, b) for f, b in zip(full, bare, strict=True)
            if f["steps_per_s"] / b["steps_per_s"] <= MAX_CREDIBLE_RATIO]
    disturbed = [f["steps_per_s"] / b["steps_per_s"] for f, b in zip(full, bare, strict=True)
                 if f["steps_per_s"] / b["steps_per_s"] > MAX_CREDIBLE_RATIO]
    for _ in range(remeasure if disturbed else 0):
        if len(kept) >= rounds:
            break
        again = interleaved(runs, 1)
        f, b = again["full"][0], again["bare"][0]
        if f["steps_per_s"] / b["steps_per_s"] <= MAX_CREDIBLE_RATIO:
            kept.append((f, b))
        else:
            disturbed.append(f["steps_per_s"] / b["steps_per_s"])
    valid = bool(kept)
    if valid:
        full, bare = [f for f, _ in kept], [b for _, b in kept]
    ratios = [f["steps_per_s"] / b["steps_per_s"] for f, b in zip(full, bare, strict=True)]
    row = dict(full[len(full) // 2])
    row.update({"steps_per_s": median([r["steps_per_s"] for r in full]),
                "step_p50_us": median([r["step_p50_us"] for r in full]),
                "step_p99_us": median([r["step_p99_us"] for r in full]),
                "ceiling_steps_per_s": median([r["steps_per_s"] for r in bare]),
                "ratio_to_ceiling": median(ratios), "ratio_valid": valid,
                "disturbed_ratios": disturbed, "rounds": len(full),
                "cpu_us_per_step": median_cpu([r["cpu_us_per_step"] for r in full]),
                "ceiling_cpu_us_per_step": median_cpu([r["cpu_us_per_step"] for r in bare])})
    row["cpu_budget_us_per_step"] = (os.cpu_count() or 1) * 1e6 / row["steps_per_s"]
    return row



def run_bench(quick: bool, levers: bool = False) -> dict[str, Any]:
    steps = QUICK_STEPS if quick else STEPS
    rounds = 1 if quick else 2
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        work = Path(tmp)
        floor = bus_floor(1000 if quick else 5000, work)
        report: dict[str, Any] = {
            "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": {"cores": os.cpu_count(), "platform": platform.platform(), **software_versions()},
            "quick": quick,
            "floor_3hop_us": floor["p50_us"],
            "floor_3hop_p99_us": floor["p99_us"],
            "reference_steps_per_s": reference_speed(steps[5], work),
            "fmu_step_us": fmu_cost(5000),
            "writer_cost": writer_cost(work / "trace.mcap", work),
            "lockstep": [],
            "realtime": [],
        }
        for followers in FOLLOWERS:
            scenario = work / f"ring{followers}.toml"
            scenario.write_text(ring_with_chords(followers))
            # the large N take minutes per run: one interleaved round, two realtime probes
            n_rounds = rounds if followers <= 10 else 1
            rows = [lockstep_rows(scenario, steps[followers], work, record, n_rounds)
                    for record in (True, False)]
            realtime = sustainable_period(scenario, rows[0]["steps_per_s"], 10.0 if quick else 60.0, work,
                                          max_probes=5 if followers <= 10 else 3)
            rows[0]["realtime_sustainable_period_s"] = realtime["realtime_sustainable_period_s"]
            report["lockstep"] += rows
            report["realtime"].append({"followers": followers, **realtime})
            print(f"bench: N = {followers} done", file=sys.stderr, flush=True)
        n5 = next(r for r in report["lockstep"] if r["followers"] == 5 and r["record"])
        for key in ("ceiling_steps_per_s", "ratio_to_ceiling", "ratio_valid", "cpu_us_per_step",
                    "cpu_budget_us_per_step", "realtime_sustainable_period_s"):
            report[key] = n5[key]  # N = 5 with recording, the headline row
        # issue 30: the project's skeleton against the minimal pattern, in the same bench run
        report["skeleton"] = skeleton_pairs(work / "ring5.toml", steps[5], work, rounds)
        report["part_costs"] = part_costs()
        print("bench: the minimal pattern done", file=sys.stderr, flush=True)
        report["realtime_probes"] = fixed_probes(REPO_ROOT / "scenarios" / "default.toml",
                                                 10.0 if quick else 60.0, work)
        print("bench: the real-time probes done", file=sys.stderr, flush=True)
        if levers:
            held = report["realtime_sustainable_period_s"]
            faster = [p for p in PERIODS if held is not None and p < held][-1:]
            report["levers"] = measure_levers(work / "ring5.toml", steps[5] // 2, work, 3,
                                              periods=[*faster, *([held] if held else [])],
                                              realtime_s=10.0 if quick else 20.0)
    return report



def main(quick: bool, as_json: bool, write_docs: bool, levers: bool = False) -> int:
    from orchestrator.bench.report import markdown, write_section

    if write_docs and quick:
        raise UsageError("--write-docs needs a full bench: a quick one never replaces it "
                         "in docs/BENCHMARKS.md")
    try:
        report = run_bench(quick, levers)
    except BenchRunFailed as failed:
        print(f"cosim bench: {failed}", file=sys.stderr)
        return 1
    print(json.dumps(report, indent=2) if as_json else markdown(report))
    if write_docs:
        write_section(markdown(report))
    return 0
