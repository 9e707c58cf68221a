"""The parts of a step measured on their own: the bus floor, the in-process reference, an FMU
call, the trace writer."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from orchestrator.bus.session import free_loopback_port, open_router
from orchestrator.scenario import REPO_ROOT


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


def writer_cost(trace: Path, work: Path) -> dict[str, float]:
    """CPU µs per step the trace writer spends on one step's messages (those of ``trace``), bare
    (log time given, as the format tests write) and as runs write (the simulated timeline and the
    viewer's channels: decoding each message, deriving the scene at `simulation.viewer_rate`)."""
    from orchestrator.scenario import load
    from orchestrator.trace.reader import TraceContents, iter_records
    from orchestrator.trace.writer import TraceWriter

    records = [(topic, m.data, m.log_time) for topic, m in iter_records(trace, TraceContents())
               if "/viz/" not in topic]
    steps = 1 + max(ns for _, _, ns in records) // 1_000_000
    scenario = load("default", duration=steps * 0.001)
    cost = {}
    for name, options in (("bare", {}), ("timeline_and_viewer", {"scenario": scenario, "run_id": "bench"})):
        writer = TraceWriter(work / f"writer-{name}.mcap", **options)  # type: ignore[arg-type]
        started = time.process_time()
        for topic, data, ns in records:
            writer.write(topic, data, ns)
        writer.finish()
        cost[f"{name}_us_per_step"] = 1e6 * (time.process_time() - started) / steps
    cost["viewer_extra_us_per_step"] = cost["timeline_and_viewer_us_per_step"] - cost["bare_us_per_step"]
    return cost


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
