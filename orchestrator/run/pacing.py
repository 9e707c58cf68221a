"""--realtime pacing, and the step-time figures every run reports.

Step 0 is the warm-up: it runs as soon as the step −1 handshake is over, unpaced, and every
process does a whole step's work on every path of it (the orchestrator's puts and FMU calls,
each agent's receive, forward, controller and put, the leader's tick, the recorder's copy;
publishers declared, Zenoh's routes and Python's first calls made). Its messages are the run's
own: nothing is sent that a run without --realtime would not send, so the trace is the same.
Pacing starts with step 1: ``t_0`` is the moment step 1 starts, one period before it is due
(step 0's own length, often several periods the first time, is `warmup_step_ms`).

Step k ≥ 1 is due at wall time ``t_0 + k h`` on the monotonic clock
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
from typing import Any

from orchestrator.run.timing import DurationHistogram

POLICIES = ("warn", "abort", "skip")
FIRST_STEPS = 100  # the lateness of steps 1..100 is reported apart from the rest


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
    lateness: DurationHistogram = field(default_factory=DurationHistogram)  # steps 1..n
    first: DurationHistogram = field(default_factory=DurationHistogram)  # steps 1..FIRST_STEPS
    rest: DurationHistogram = field(default_factory=DurationHistogram)  # the steps after them
    overruns_first: int = 0  # overruns among steps 1..FIRST_STEPS
    warmup_s: float | None = None  # how long step 0, the unpaced warm-up, took
    warmup_began: float = 0.0
    overruns: int = 0
    first_overrun: tuple[int, float] | None = None  # (step, seconds late)
    skipped_s: float = 0.0  # wall time moved out of the schedule by the skip policy
    stopped: float | None = None  # when the last step ended (`stop`): the real-time factor's end

    def wait_for(self, k: int) -> float | None:
        """Sleep until step k is due; return how late it starts if that is an overrun. Step 0,
        the warm-up, is not waited for; step 1 sets the schedule (see the module's docstring)."""
        if k == 0:
            self.warmup_began = time.perf_counter()
            return None
        if k == 1:
            now = time.perf_counter()
            self.warmup_s = now - self.warmup_began
            self.start = now - self.h  # step 1 is due now
        due = self.start + k * self.h
        now = time.perf_counter()
        if due > now:
            time.sleep(due - now)
            now = time.perf_counter()
        late = max(0.0, now - due)
        self.lateness.add(late)
        (self.first if k <= FIRST_STEPS else self.rest).add(late)
        if late <= self.h:
            return None
        self.overruns += 1
        if k <= FIRST_STEPS:
            self.overruns_first += 1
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

    def stop(self) -> None:
        """The last step has ended: what comes after (the end of the run, the counts' receipts)
        is not part of the real-time factor. The first call counts."""
        if self.stopped is None:
            self.stopped = time.perf_counter()

    def report(self, steps: int) -> dict[str, Any] | None:
        """What summary.json says about real time: kept or not, by how much, from when;
        ``steps``: the paced steps run (step 0, the warm-up, is not one)."""
        if self.warmup_s is None:
            return None  # not even step 1 began
        # ``steps`` paced steps (1..n) since step 1 was due, at start + h; the skip policy moved
        # the start on by the time it skipped, which the wall time still includes
        end = self.stopped if self.stopped is not None else time.perf_counter()
        wall = end - (self.start + self.h) + self.skipped_s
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
            "lateness_p50_ms": _quantile_ms(self.lateness, 0.5),
            "lateness_p99_ms": _quantile_ms(self.lateness, 0.99),
            "lateness_p999_ms": _quantile_ms(self.lateness, 0.999),
            "lateness_max_ms": 1e3 * self.lateness.max_s,
            "warmup_step_ms": 1e3 * self.warmup_s,
            "first_100": _lateness_ms(self.first, self.overruns_first),
            "after_100": _lateness_ms(self.rest, self.overruns - self.overruns_first),
        }


def _quantile_ms(lateness: DurationHistogram, q: float) -> float | None:
    return 1e3 * lateness.quantile(q) if lateness.n else None


def _lateness_ms(lateness: DurationHistogram, overruns: int) -> dict[str, float | int] | None:
    """The lateness of some of the steps: how many, their percentiles and overruns."""
    if not lateness.n:
        return None
    return {"steps": lateness.n, "overruns": overruns,
            "p50_ms": 1e3 * lateness.quantile(0.5), "p99_ms": 1e3 * lateness.quantile(0.99),
            "p999_ms": 1e3 * lateness.quantile(0.999), "max_ms": 1e3 * lateness.max_s}
