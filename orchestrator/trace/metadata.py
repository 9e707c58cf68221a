"""The metadata records that make a trace explain itself (docs/TRACES.md, "Metadata")."""

from __future__ import annotations

import os
import platform
import socket
from importlib import metadata as importlib_metadata
from typing import Any

from agents.graph import theorem_gains
from orchestrator.scenario import Scenario
from orchestrator.trace.writer import TraceWriter

# what a trace's MCAP times mean (docs/TRACES.md, "One timeline")
TIMELINES = {
    "reference": {"log_time": "simulated time of the message's step", "publish_time": "the log time"},
    "recorded": {"log_time": "simulated time of the message's step",
                 "publish_time": "wall clock when the recorder received it"},
}


def software_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for package in ("cosim", "numpy", "fmpy", "eclipse-zenoh", "mcap"):
        try:
            versions[package] = importlib_metadata.version(package)
        except importlib_metadata.PackageNotFoundError:
            versions[package] = "unknown"
    return versions


def gains_report(scenario: Scenario) -> dict[str, Any]:
    """The gains in force and those of Theorem 1 (31)-(32), for every run."""
    lam, c = scenario.gains()
    report: dict[str, Any] = {"in_force": {"lambda": lam, "c": c}}
    if scenario.control.gains == "sampled":  # Π is chosen for h too (docs/PROTOCOL.md §7)
        report["in_force"]["adaptation_gain"] = scenario.control.adaptation_gain
    for form in ("corrected", "chapter"):
        tg = theorem_gains(scenario.graph, form)
        report[f"theorem_{form}_P"] = {
            "lambda": tg.lam, "c": tg.c, "kappa_max": tg.kappa_max,
            "kappa_min_per_phi_max": tg.kappa_min_over_phi_max,
            "lambda_min_Q": tg.sigma_min_q, "sigma_min_L_plus_B": tg.sigma_min_lb,
        }
    report["lyapunov_weights"] = scenario.lyapunov_weights().tolist()
    return report


def graph_record(scenario: Scenario) -> dict[str, Any]:
    g = scenario.graph
    return {
        "followers": g.followers,
        "edges": [[j, i, w] for j, i, w in g.edges],
        "pinning": list(g.pinning),
        "in_degree": [g.in_degree(i) for i in scenario.followers],
    }


def this_process(role: str) -> dict[str, Any]:
    return {"role": role, "pid": os.getpid(), "host": socket.gethostname()}


def write_run_metadata(
    writer: TraceWriter, scenario: Scenario, run_id: str, mode: str,
    participants: list[dict[str, Any]] | None = None,
) -> None:
    writer.metadata("run", {"run_id": run_id, "mode": mode, "source": scenario.source,
                            "steps": scenario.steps, "step": scenario.h,
                            "timeline": TIMELINES["reference" if mode == "reference" else "recorded"]})
    writer.metadata("scenario", scenario.document)
    writer.metadata("graph", graph_record(scenario))
    writer.metadata("gains", gains_report(scenario))
    writer.metadata("seeds", {"seed": scenario.seed, "nn": "default_rng([seed, node, 0xB45])",
                              "links": "default_rng([seed, src, dst, 0x11])"})
    writer.metadata("versions", software_versions())
    if mode == "reference":  # a distributed run's recorder writes the table at the end
        writer.metadata("participants", participants or [this_process(mode)])
