"""`cosim bench`: where the time of a step goes, measured in one run on this machine.

(a) the bus floor: a 3-hop relay A → B → C → A between three processes over the
    Zenoh configuration that runs use (loopback peers around a router);
(b) the in-process reference's steps/s;
(c) the distributed lockstep's steps/s and step time p50/p99 for N = 5, 10, 20
    followers on ring-plus-chords graphs, with and without the recorder;
(d) the cost per step of the FMU calls;
and, in the full bench, --realtime at a 1 ms period with N = 5.
Figures go to stdout (or --json) and into docs/BENCHMARKS.md ("## Lockstep").
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from orchestrator.bus.session import free_loopback_port, open_router
from orchestrator.scenario import REPO_ROOT
from orchestrator.trace.metadata import software_versions

BENCHMARKS_MD = REPO_ROOT / "docs" / "BENCHMARKS.md"
SECTION = "## Lockstep"
TARGET_STEPS_PER_S = 1000.0  # issue: at N = 5 with recording, a 1 ms period at least real time
TARGET_FLOOR_RATIO = 3.0  # median step within 3x the 3-hop floor
TARGET_LATENESS_P99_MS = 1.0


def ring_with_chords(followers: int) -> str:
    """A scenario of N pendulums on a ring i → i+1 with chords i → i+3 every other node."""
    edges = [[i, i % followers + 1] for i in range(1, followers + 1)]
    if followers > 3:
        edges += [[i, (i + 2) % followers + 1] for i in range(1, followers + 1, 2)
                  if [i, (i + 2) % followers + 1] not in edges and (i + 2) % followers + 1 != i]
    plants = "\n".join(
        f"[plants.{i}]\nparameters = {{ J = {0.8 + 0.4 * (i % 5) / 4:.3f}, damping = 0.5, "
        f"m = 1.0, l = 0.5, q_start = {0.5 * ((i * 7) % 11 - 5) / 5:.3f} }}"
        for i in range(1, followers + 1)
    )
    return (f'name = "bench{followers}"\n[simulation]\nstep = 0.001\nduration = 1.0\n'
            f"[graph]\nfollowers = {followers}\nedges = {edges}\npinned = {{ 1 = 1.0 }}\n{plants}\n")


def _cosim_process(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, "-m", "orchestrator.cli", *argv], stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def lockstep(scenario: Path, steps: int, record: bool, work: Path, realtime: bool = False) -> dict[str, Any]:
    """One distributed run; the orchestrator's own step timings."""
    from orchestrator.scenario import load

    followers = load(str(scenario)).graph.followers
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = open_router(endpoint)
    run_id = f"bench{os.getpid()}{followers}{int(record)}"
    common = [str(scenario), "--run-id", run_id, "--endpoint", endpoint,
              "--duration", repr(steps * 0.001)]
    out = work / run_id
    out.mkdir(parents=True, exist_ok=True)
    procs = []
    try:
        if record:
            procs.append(_cosim_process(["record", *common, "--out", str(out)], out / "recorder.log"))
        procs.append(_cosim_process(["leader", *common], out / "leader.log"))
        for i in range(1, followers + 1):
            procs.append(_cosim_process(["agent", *common, "--id", str(i)], out / f"agent{i}.log"))
        stats = out / "stats.json"
        orchestrator = [*common, "--stats", str(stats), *([] if record else ["--no-recorder"]),
                        *(["--realtime"] if realtime else [])]
        started = time.perf_counter()
        code = _cosim_process(["orchestrator", *orchestrator], out / "orchestrator.log").wait()
        wall = time.perf_counter() - started
        for proc in procs:
            proc.wait(timeout=30)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
        router.close()
    if code != 0:
        raise RuntimeError(f"bench run failed: {(out / 'orchestrator.log').read_text()[-500:]}")
    result = json.loads(stats.read_text())
    timing = result["step_time_us"]
    return {"followers": followers, "record": record, "steps": steps,
            "steps_per_s": steps / timing["total_s"],  # lockstep only, start-up excluded
            "wall_s": wall,
            "step_p50_us": timing["p50"], "step_p99_us": timing["p99"],
            "realtime": result.get("realtime")}


def bus_floor(samples: int, work: Path, express: bool = False) -> dict[str, float]:
    """Median and p99 of a 3-hop relay A → B → C → A, three processes."""
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = open_router(endpoint)
    flags = ["--express"] if express else []
    relays = [subprocess.Popen([sys.executable, "-m", "orchestrator.bench.relay", "relay", endpoint, src, dst,
                                *flags]) for src, dst in (("b", "c"), ("c", "a"))]
    try:
        result = subprocess.run([sys.executable, "-m", "orchestrator.bench.relay", "source", endpoint,
                                 "a", "b", str(samples), *flags], capture_output=True, text=True,
                                timeout=120, check=True)
    finally:
        for relay in relays:
            relay.terminate()
            relay.wait(timeout=10)
        router.close()
    return json.loads(result.stdout)


def reference_speed(steps: int, work: Path) -> float:
    from orchestrator.run.reference import run_reference
    from orchestrator.scenario import load

    scenario = load("default", duration=steps * 0.001)
    result = run_reference(scenario, work, "benchref")
    return steps / result["wall_time_s"]


def fmu_cost(steps: int) -> dict[str, float]:
    """µs per do_step (set u, doStep, read q, qd, f) of each shipped plant."""
    from plant_fmu.adapter import PlantFMU

    costs = {}
    mapping = {"torque": "u", "position": "q", "velocity": "qd", "truth": "f"}
    for name in ("fmi2/Pendulum", "fmi3/Pendulum", "fmi2/FrictionPendulum"):
        with PlantFMU(REPO_ROOT / "build" / "fmus" / f"{name}.fmu", mapping) as plant:
            started = time.perf_counter()
            for _ in range(steps):
                plant.do_step(0.1, 0.001)
            costs[name] = 1e6 * (time.perf_counter() - started) / steps
    return costs


def run_bench(quick: bool) -> dict[str, Any]:
    steps = 1000 if quick else 5000
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        work = Path(tmp)
        floor = bus_floor(1000 if quick else 5000, work)
        report: dict[str, Any] = {
            "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": {"cores": os.cpu_count(), "platform": platform.platform(), **software_versions()},
            "quick": quick,
            "floor_3hop_us": floor["p50_us"],
            "floor_3hop_p99_us": floor["p99_us"],
            "reference_steps_per_s": reference_speed(steps, work),
            "fmu_step_us": fmu_cost(5000),
            "lockstep": [],
        }
        for followers in (5, 10, 20):
            scenario = work / f"ring{followers}.toml"
            scenario.write_text(ring_with_chords(followers))
            for record in (True, False):
                report["lockstep"].append(lockstep(scenario, steps, record, work))
        if not quick:
            scenario = work / "ring5.toml"
            rt = lockstep(scenario, 20000, True, work, realtime=True)
            report["realtime_20s_n5"] = rt["realtime"]
    report["targets"] = check_targets(report)
    return report


def check_targets(report: dict[str, Any]) -> list[dict[str, Any]]:
    """Each target of the issue with the measured number and whether it is met."""
    n5 = next(r for r in report["lockstep"] if r["followers"] == 5 and r["record"])
    targets = [
        {"target": "N=5 with recording: steps/s >= 1000", "measured": n5["steps_per_s"],
         "met": n5["steps_per_s"] >= TARGET_STEPS_PER_S},
        {"target": "N=5 median step <= 3 x 3-hop floor",
         "measured": n5["step_p50_us"] / report["floor_3hop_us"],
         "met": n5["step_p50_us"] <= TARGET_FLOOR_RATIO * report["floor_3hop_us"]},
    ]
    by_n = {r["followers"]: r["step_p50_us"] for r in report["lockstep"] if r["record"]}
    growth = (by_n[20] / by_n[5]) / (20 / 5)
    targets.append({"target": "step time grows no worse than linearly in N (p50(20)/p50(5) <= 4)",
                    "measured": by_n[20] / by_n[5], "met": growth <= 1.0})
    realtime = report.get("realtime_20s_n5")
    if realtime:
        targets.append({"target": "--realtime 1 ms, N=5, 20 s: p99 lateness < 1 ms",
                        "measured": realtime["lateness_p99_ms"],
                        "met": realtime["lateness_p99_ms"] < TARGET_LATENESS_P99_MS})
    return targets


def markdown(report: dict[str, Any]) -> str:
    m = report["machine"]
    lines = [
        SECTION, "",
        f"Measured by `cosim bench{' --quick' if report['quick'] else ''}` on {report['date']}: "
        f"{m['cores']} cores, {m['platform']}, Python {m['python']}, eclipse-zenoh {m['eclipse-zenoh']}, "
        f"fmpy {m['fmpy']}, numpy {m['numpy']}, mcap {m['mcap']}. Shared machine: figures are medians.", "",
        f"- bus floor, 3-hop relay between three processes: p50 {report['floor_3hop_us']:.0f} µs, "
        f"p99 {report['floor_3hop_p99_us']:.0f} µs",
        f"- in-process reference (`default`, 5 followers): {report['reference_steps_per_s']:.0f} steps/s",
        "- FMU call per step (set u, doStep over 1 ms, read q, qd, f): "
        + ", ".join(f"{k} {v:.1f} µs" for k, v in report["fmu_step_us"].items()), "",
        "| followers | recording | steps/s | step p50 [µs] | step p99 [µs] |",
        "|---|---|---|---|---|",
    ]
    for r in report["lockstep"]:
        lines.append(f"| {r['followers']} | {'yes' if r['record'] else 'no'} | {r['steps_per_s']:.0f} | "
                     f"{r['step_p50_us']:.0f} | {r['step_p99_us']:.0f} |")
    lines += ["", "| target | measured | met |", "|---|---|---|"]
    for t in report["targets"]:
        lines.append(f"| {t['target']} | {t['measured']:.3g} | {'yes' if t['met'] else 'NO'} |")
    return "\n".join(lines) + "\n"


def write_section(text: str, path: Path = BENCHMARKS_MD) -> None:
    """Replace the "## Lockstep" section of docs/BENCHMARKS.md, leaving the others."""
    old = path.read_text() if path.exists() else "# Benchmarks\n\n"
    start = old.find(SECTION)
    if start < 0:
        new = old.rstrip("\n") + "\n\n" + text
    else:
        end = old.find("\n## ", start + len(SECTION))
        new = old[:start] + text + (old[end + 1:] if end >= 0 else "")
    path.write_text(new)


def main(quick: bool, as_json: bool, write: bool) -> int:
    report = run_bench(quick)
    if as_json:
        print(json.dumps(report, indent=2))
    else:
        print(markdown(report))
    if write:
        write_section(markdown(report))
    return 0
