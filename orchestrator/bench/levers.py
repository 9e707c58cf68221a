"""`cosim bench --levers`: each data-plane lever against its alternative, in interleaved pairs."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from orchestrator.bench.pairs import interleaved, median, median_cpu
from orchestrator.bench.runs import lockstep, ring_with_chords
from orchestrator.bus.collector import GC_ENV
from orchestrator.bus.mailbox import INBOX_ENV
from orchestrator.bus.participant import EXPRESS_ENV
from orchestrator.bus.session import CLIENT_RUNTIME, LOWLATENCY_ENV
from orchestrator.bus.truths import PER_PLANT_ENV

ZENOH_DEFAULT_RUNTIME = "(app: (worker_threads: 1))"  # zenoh's own default, stated (overrides ours)

LEVERS: list[tuple[str, dict[str, Any], dict[str, Any], str]] = [
    # (name, kept variant, its alternative, what differs); N = 5, with recording
    ("recorder in the router's process, on its session", {"recorder": "router"}, {"recorder": "process"},
     "the recorder as a client process of its own, each message crossing one more socket"),
    ("every process drains its subscriptions' Zenoh channels in its main loop (orchestrator/bus/mailbox.py)",
     {"recorder": "router"}, {"recorder": "router", "env": {INBOX_ENV: "queue"}},
     "a Python callback on Zenoh's threads feeding one queue per process, as before"),
    ("the plants' truth values as one bundle per step (orchestrator/bus/truths.py)",
     {"recorder": "router"}, {"recorder": "router", "env": {PER_PLANT_ENV: "1"}},
     "one plant/<i>/truth message per plant and step, as before the bundle"),
    # what more any other way for the truth values could gain: no truth messages at all
    ("no truth values on the bus at all (the bound of any other way)",
     {"recorder": "router", "scenario": "ring5-no-truth.toml"}, {"recorder": "router"},
     "the bundle"),
    ("Zenoh runtimes of each client process handed over to one (ZENOH_RUNTIME, 3 threads)",
     {"recorder": "router", "env": {"ZENOH_RUNTIME": CLIENT_RUNTIME}},
     {"recorder": "router", "env": {"ZENOH_RUNTIME": ZENOH_DEFAULT_RUNTIME}},
     "zenoh's default runtimes (7 threads per process)"),
    ("publishers batch (express=False)", {"recorder": "router"},
     {"recorder": "router", "env": {EXPRESS_ENV: "1"}}, "express=True: every put sent at once"),
    ("loopback peer mesh with the step -1 handshake (--mesh)", {"recorder": "router", "mesh": True},
     {"recorder": "router"}, "clients of the router: every message between processes through the router"),
    # the hops (issue 30): each message's way through the router, and what it costs there
    ("the router in the orchestrator's process, the recorder on its session",
     {"recorder": "router", "router_in_orchestrator": True}, {"recorder": "router"},
     "the router and the recorder in the launcher's process, as `cosim run` has them"),
    ("the router in the orchestrator's process, the recorder a client process",
     {"recorder": "process", "router_in_orchestrator": True}, {"recorder": "router"},
     "the router and the recorder in the launcher's process, as `cosim run` has them"),
    ("lowlatency transport on every session (COSIM_LOWLATENCY=1: no batching, QoS off)",
     {"recorder": "router", "env": {LOWLATENCY_ENV: "1"}}, {"recorder": "router"},
     "Zenoh's default transport (batching, QoS priorities)"),
    ("the router's Zenoh runtimes handed over to one (ZENOH_RUNTIME in the router's process)",
     {"recorder": "router", "router_env": {"ZENOH_RUNTIME": CLIENT_RUNTIME}},
     {"recorder": "router", "router_env": {"ZENOH_RUNTIME": ZENOH_DEFAULT_RUNTIME}},
     "the router (in a process of its own in both arms) with Zenoh's default runtimes"),
    ("lowlatency and the router's runtimes handed over to one",
     {"recorder": "router", "env": {LOWLATENCY_ENV: "1"}, "router_env": {"ZENOH_RUNTIME": CLIENT_RUNTIME}},
     {"recorder": "router", "router_env": {"ZENOH_RUNTIME": ZENOH_DEFAULT_RUNTIME}},
     "neither (the router in a process of its own in both arms)"),
    ("the start-up heap collected and frozen at step 0 (orchestrator/bus/collector.py)",
     {"recorder": "router", "realtime": True}, {"recorder": "router", "realtime": True,
                                                 "env": {GC_ENV: "default"}},
     "Python's collector as it comes (COSIM_GC=default)"),
    ("lowlatency on the peer mesh's links between peers (COSIM_LOWLATENCY=peers)",
     {"recorder": "router", "mesh": True, "env": {LOWLATENCY_ENV: "peers"}},
     {"recorder": "router", "mesh": True}, "the mesh on Zenoh's default transport"),
    ("lowlatency on the peer mesh's links between peers under --realtime",
     {"recorder": "router", "realtime": True, "mesh": True, "env": {LOWLATENCY_ENV: "peers"}},
     {"recorder": "router", "realtime": True, "mesh": True}, "the mesh on Zenoh's default transport"),
    ("loopback peer mesh under --realtime (--mesh)", {"recorder": "router", "realtime": True, "mesh": True},
     {"recorder": "router", "realtime": True}, "clients of the router"),
    # real-time rigs' scheduling, under --realtime at the period the bench found held at N = 5 and
    # at the next faster one: what each does to the lateness (orchestrator/run/scheduling.py)
    ("SCHED_FIFO priorities (--sched fifo)", {"recorder": "router", "realtime": True,
                                               "sched": "fifo"},
     {"recorder": "router", "realtime": True}, "the normal scheduler"),
    ("CPU affinity, processes spread over the CPUs (--sched pin)",
     {"recorder": "router", "realtime": True, "sched": "pin"},
     {"recorder": "router", "realtime": True}, "no pinning"),
    ("SCHED_FIFO and CPU affinity (--sched fifo,pin)",
     {"recorder": "router", "realtime": True, "sched": "fifo,pin"},
     {"recorder": "router", "realtime": True}, "the normal scheduler, no pinning"),
]


def measure_levers(scenario: Path, steps: int, work: Path, rounds: int,
                   periods: list[float] | None = None, realtime_s: float = 10.0) -> list[dict[str, Any]]:
    """Each lever against its alternative, interleaved, ``rounds`` pairs; ratio = with / without
    of steps/s, or, for the levers run under --realtime, of the p99 lateness at each of
    ``periods`` (runs of ``realtime_s`` seconds)."""

    (scenario.parent / "ring5-no-truth.toml").write_text(ring_with_chords(5, truth=False))

    def run(variant: dict[str, Any], period: float | None) -> Any:
        def go() -> dict[str, Any]:
            saved = {k: os.environ.get(k) for k in variant.get("env", {})}
            os.environ.update(variant.get("env", {}))  # the children inherit it
            try:
                return lockstep(scenario.parent / variant.get("scenario", scenario.name),
                                max(50, round(realtime_s / period)) if period else steps, work,
                                variant["recorder"], mesh=variant.get("mesh", False), period=period,
                                sched=variant.get("sched"),
                                router_env=variant.get("router_env"),
                                router_in_orchestrator=variant.get("router_in_orchestrator", False))
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
        return go

    results = []
    for name, kept, alternative, against in LEVERS:
        for period in (periods or []) if kept.get("realtime") else [None]:
            pairs = interleaved({"with": run(kept, period), "without": run(alternative, period)}, rounds)
            results.append(lever_result(name, against, period, pairs))
            print(f"bench: lever {name}{'' if period is None else f' at {1e3 * period:g} ms'}: "
                  f"{results[-1]['ratio']:.3f}; CPU per step {results[-1]['with_cpu_us_per_step']} / "
                  f"{results[-1]['without_cpu_us_per_step']} µs", file=sys.stderr, flush=True)
    return results


def lever_result(name: str, against: str, period: float | None,
                 pairs: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """One lever's pairs: medians of each arm and the median of the pairs' ratios (steps/s, or p99
    lateness under --realtime), with the CPU per step of both arms."""
    def lateness(run: dict[str, Any]) -> float:
        return float((run.get("realtime") or {}).get("lateness_p99_ms", float("inf")))

    measure = lateness if period else (lambda run: run["steps_per_s"])
    ratios = [measure(a) / measure(b) if measure(b) else float("inf")
              for a, b in zip(pairs["with"], pairs["without"], strict=True)]
    result = {"lever": name, "against": against, "rounds": len(ratios), "period_s": period,
              "ratio_of": "lateness_p99" if period else "steps_per_s",
              "with_steps_per_s": median([r["steps_per_s"] for r in pairs["with"]]),
              "without_steps_per_s": median([r["steps_per_s"] for r in pairs["without"]]),
              "ratio": median(ratios), "ratios": ratios,
              "with_cpu_us_per_step": median_cpu([r["cpu_us_per_step"] for r in pairs["with"]]).get("total"),
              "without_cpu_us_per_step": median_cpu([r["cpu_us_per_step"]
                                                     for r in pairs["without"]]).get("total")}
    if period:
        for arm in ("with", "without"):
            result[f"{arm}_lateness_p99_ms"] = median([lateness(r) for r in pairs[arm]])
            result[f"{arm}_overruns"] = [(r.get("realtime") or {}).get("overruns") for r in pairs[arm]]
    return result
