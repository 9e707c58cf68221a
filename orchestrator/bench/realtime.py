"""The fastest --realtime period a run of the bench holds (p99 lateness under 20 % of it)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from orchestrator.bench.runs import lockstep
from orchestrator.bus.certs import resolve_mesh

# the --realtime periods tried, fastest first [s]
PERIODS = (0.0005, 0.00075, 0.001, 0.0015, 0.002, 0.003, 0.004, 0.005, 0.0075, 0.01, 0.015, 0.02,
           0.03, 0.05, 0.075, 0.1)
REALTIME_LATENESS_FRACTION = 0.2  # sustainable: p99 lateness under 20 % of the period


def realtime_mesh() -> bool:
    """Whether the probes' processes are a peer mesh: as `cosim run --realtime` links them (the
    mesh, where its certificates can be made), asked when a probe runs, not at import."""
    return resolve_mesh(None, realtime=True)[0]


def sustainable_period(scenario: Path, steps_per_s: float, seconds: float, work: Path,
                       max_probes: int = 5) -> dict[str, Any]:
    """The fastest period of PERIODS whose --realtime run keeps p99 lateness under 20 % of it.

    A paced step is slower than a free-running one (every process wakes from idle at each
    step), so the search starts at twice the free-running step time. Until a period holds it
    gallops slower (1, 2, 4 ... places along PERIODS, the slowest always tried), then halves the
    gap between the fastest period held and the slowest not held; if the first period holds it
    tries faster ones. At most ``max_probes`` runs of ``seconds``.
    """
    start = next((i for i, p in enumerate(PERIODS) if p >= 2.0 / steps_per_s), len(PERIODS) - 1)
    probes: list[dict[str, Any]] = []

    def probe(i: int) -> bool:
        period = PERIODS[i]
        run = lockstep(scenario, max(50, round(seconds / period)), work, "router", period=period,
                       mesh=realtime_mesh())
        rt = run["realtime"] or {}
        held = rt.get("lateness_p99_ms", float("inf")) < REALTIME_LATENESS_FRACTION * 1e3 * period
        probes.append({"period_s": period, "held": held, "overruns": rt.get("overruns"),
                       "lateness_p99_ms": rt.get("lateness_p99_ms"), "rtf": rt.get("rtf")})
        return held

    held = fastest_held(probe, start, len(PERIODS), max_probes)
    best = None if held is None else PERIODS[held]
    return {"realtime_sustainable_period_s": best, "probe_s": seconds, "probes": probes}


def fastest_held(probe: Callable[[int], bool], start: int, n: int, max_probes: int) -> int | None:
    """The index of the fastest period held among 0..n-1 (faster first), probing from ``start``
    (see `sustainable_period`); None if none held within ``max_probes`` probes."""
    probes = 0

    def tried(i: int) -> bool:
        nonlocal probes
        probes += 1
        return probe(i)

    not_held, held, i, jump = -1, None, start, 1
    while probes < max_probes:
        if tried(i):
            held = i
            break
        not_held = i
        if i == n - 1:
            break
        i, jump = min(i + jump, n - 1), 2 * jump
    if held is not None and not_held < 0:  # the first probe held: try faster ones
        while held > 0 and probes < max_probes and tried(held - 1):
            held -= 1
    while held is not None and held - not_held > 1 and not_held >= 0 and probes < max_probes:
        middle = (held + not_held) // 2
        if tried(middle):
            held = middle
        else:
            not_held = middle
    return held


# the real-time probes of issue 30: `default` (N = 5) with the gains chosen for each period, 60 s
FIXED_PERIODS = (0.002, 0.003, 0.005)
SCHEDULERS = ("off", "fifo")


def fixed_probes(scenario: Path, seconds: float, work: Path) -> list[dict[str, Any]]:
    """Each of FIXED_PERIODS under --realtime, with the normal scheduler and with SCHED_FIFO
    (--sched, orchestrator/run/scheduling.py), in turn: lateness percentiles, the first 100
    steps apart (the warm-up, orchestrator/run/pacing.py), stalls by cause, CPU per step."""
    probes = []
    mesh = realtime_mesh()
    for period in FIXED_PERIODS:
        for sched in SCHEDULERS:
            run = lockstep(scenario, round(seconds / period), work, "router", period=period,
                           mesh=mesh, sched=None if sched == "off" else sched)
            rt = run["realtime"] or {}
            held = (rt.get("lateness_p99_ms") or float("inf")) < REALTIME_LATENESS_FRACTION * 1e3 * period
            probes.append({"period_s": period, "sched": sched, "seconds": seconds, "held": held,
                           "mesh": mesh,
                           "steps": run["steps"], "cpu_us_per_step": run["cpu_us_per_step"],
                           **{key: rt.get(key) for key in (
                               "rtf", "overruns", "lateness_p50_ms", "lateness_p99_ms",
                               "lateness_p999_ms", "lateness_max_ms", "warmup_step_ms", "first_100",
                               "after_100", "stalls")}})
    return probes
