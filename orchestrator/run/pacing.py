"""--realtime pacing, and the step-time figures every run reports."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from orchestrator.run.timing import DurationHistogram


def percentiles_us(durations: DurationHistogram) -> dict[str, float] | None:
    """p50, p99 and max of step durations, in microseconds."""
    if not durations.n:
        return None
    return {"p50": 1e6 * durations.quantile(0.5), "p99": 1e6 * durations.quantile(0.99),
            "max": 1e6 * durations.max_s, "steps": durations.n, "total_s": durations.total_s}


@dataclass
class Pacing:
    """--realtime: start step k at wall time t_start + k h, and measure how late each start is."""

    h: float
    start: float = 0.0
    lateness: DurationHistogram = field(default_factory=DurationHistogram)
    deadline_misses: int = 0

    def wait_for(self, k: int) -> None:
        if k == 0:
            self.start = time.perf_counter()
        target = self.start + k * self.h
        now = time.perf_counter()
        if target > now:
            time.sleep(target - now)
            now = time.perf_counter()
        late = max(0.0, now - target)
        self.lateness.add(late)
        self.deadline_misses += late > self.h
