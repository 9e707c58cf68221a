"""--realtime pacing, and the step-time figures every run reports.

Step k is due at wall time ``t_0 + k h`` on the monotonic clock
(`time.perf_counter`, CLOCK_MONOTONIC on Linux: immune to clock steps). A step
that starts more than one period after it was due is an *overrun*: real time
is lost. What happens then is the policy (`--realtime-policy`):

- ``warn`` (default): say so once, keep the schedule; late steps start at once,
  so the run catches up when it can, and the end says whether it kept real time;
- ``abort``: stop the run at the first overrun, with one line;
- ``skip``: say so, and move the schedule to the late step (t_0 += lateness), so
  the lost time is skipped rather than made up: after a hiccup the steps keep a
  steady period instead of coming back to back, as a rig with real hardware
  would need. (There is no separate ``catch-up``: ``warn`` is it.)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from orchestrator.run.timing import DurationHistogram

POLICIES = ("warn", "abort", "skip")


def percentiles_us(durations: DurationHistogram) -> dict[str, float] | None:
    """p50, p99 and max of step durations, in microseconds."""
    if not durations.n:
        return None
    return {"p50": 1e6 * durations.quantile(0.5), "p99": 1e6 * durations.quantile(0.99),
            "max": 1e6 * durations.max_s, "steps": durations.n, "total_s": durations.total_s}


class RealtimeLost(Exception):
    """--realtime-policy abort: a step started more than one period late."""


@dataclass
class Pacing:
    """--realtime: start step k at t_0 + k h, and measure how late each start is."""

    h: float
    policy: str = "warn"
    start: float = 0.0
    lateness: DurationHistogram = field(default_factory=DurationHistogram)
    overruns: int = 0
    first_overrun: tuple[int, float] | None = None  # (step, seconds late)
    skipped_s: float = 0.0  # wall time moved out of the schedule by the skip policy

    def wait_for(self, k: int) -> float | None:
        """Sleep until step k is due; return how late it starts if that is an overrun."""
        if k == 0:
            self.start = time.perf_counter()
        due = self.start + k * self.h
        now = time.perf_counter()
        if due > now:
            time.sleep(due - now)
            now = time.perf_counter()
        late = max(0.0, now - due)
        self.lateness.add(late)
        if late <= self.h:
            return None
        self.overruns += 1
        if self.first_overrun is None:
            self.first_overrun = (k, late)
        if self.policy == "abort":
            raise RealtimeLost(f"real time lost at step {k} (t = {k * self.h:g} s): it started "
                               f"{1e3 * late:.3g} ms late, more than the {1e3 * self.h:g} ms period "
                               "(--realtime-policy abort)")
        if self.policy == "skip":
            self.start += late
            self.skipped_s += late
        return late

    def report(self, steps: int) -> dict[str, float | int | bool | None] | None:
        """What summary.json says about real time: kept or not, by how much, from when."""
        if not self.lateness.n:
            return None
        wall = time.perf_counter() - self.start + self.skipped_s
        first = self.first_overrun
        return {
            "kept": self.overruns == 0,
            "policy": self.policy,
            "period_ms": 1e3 * self.h,
            "rtf": (steps * self.h) / wall if wall > 0 else None,
            "overruns": self.overruns,
            "deadline_misses": self.overruns,  # the name of earlier traces
            "first_overrun_step": None if first is None else first[0],
            "first_overrun_late_ms": None if first is None else 1e3 * first[1],
            "skipped_ms": 1e3 * self.skipped_s,
            "lateness_p50_ms": 1e3 * self.lateness.quantile(0.5),
            "lateness_p99_ms": 1e3 * self.lateness.quantile(0.99),
            "lateness_max_ms": 1e3 * self.lateness.max_s,
        }
