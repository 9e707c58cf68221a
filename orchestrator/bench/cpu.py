"""CPU per step of every process of a bench run, read from /proc while it steps.

The bench samples each process's utime + stime (all its threads) every
SAMPLE_S while the lockstep runs, and the orchestrator says on the system-wide
monotonic clock when step 0 began and the last step ended; each process's CPU
over that window is interpolated between the samples either side of its ends,
so start-up (imports, FMU loading, the step −1 handshake) and shutdown are left
out. The launcher is the bench's own process (the router and the recorder run
in it, as in `cosim run`); the sampling loop's own CPU is taken out of it.
"""

from __future__ import annotations

import bisect
import os
import time
from dataclasses import dataclass, field

SAMPLE_S = 0.01  # between samples: /proc's CPU times count in ticks of 10 ms anyway
TICKS_PER_S = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int | str) -> float | None:
    """utime + stime of process ``pid`` (every thread of it) [s]; None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            text = stat.read()
    except OSError:
        return None
    # the command name, field 2, may hold spaces: the fields after its ')' are fixed
    fields = text[text.rindex(b")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_PER_S  # utime, stime: fields 14 and 15


@dataclass
class CpuSampler:
    """Samples of (monotonic time, CPU seconds) per named process."""

    pids: dict[str, int]  # name -> pid; "launcher" is this process
    samples: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    own_cpu_s: float = 0.0  # the sampling's own CPU, charged to this process and taken out

    def sample(self) -> None:
        began = time.thread_time()
        now = time.monotonic()
        for name, pid in self.pids.items():
            cpu = cpu_seconds("self" if pid == os.getpid() else pid)
            if cpu is not None:
                self.samples.setdefault(name, []).append((now, cpu))
        self.own_cpu_s += time.thread_time() - began

    def cpu_between(self, name: str, start: float, end: float) -> float | None:
        """CPU seconds ``name`` used between ``start`` and ``end`` (monotonic), interpolated;
        None without a sample before the window, or with the last one long before its end. A
        process that exited within a sample interval of the end is taken at its last sample
        (short by at most that interval's CPU)."""
        series = self.samples.get(name, [])
        if len(series) < 2 or series[0][0] > start or series[-1][0] < end - 2 * SAMPLE_S:
            return None
        return _at(series, end) - _at(series, start)

    def per_step_us(self, start: float, end: float, steps: int) -> dict[str, float | None]:
        """µs of CPU per step of each process over the stepping window, and their total."""
        result: dict[str, float | None] = {}
        for name in self.pids:
            cpu = self.cpu_between(name, start, end)
            if cpu is not None and name == "launcher":
                cpu = max(0.0, cpu - self.own_cpu_s * (end - start) / self.span())
            result[name] = None if cpu is None else 1e6 * cpu / steps
        known = [v for v in result.values() if v is not None]
        result["total"] = sum(known) if len(known) == len(self.pids) else None
        return result

    def span(self) -> float:
        """Seconds from the first sample to the last (of any process)."""
        times = [t for series in self.samples.values() for t, _ in series]
        return max(times) - min(times) if len(times) > 1 else 1.0


def _at(series: list[tuple[float, float]], when: float) -> float:
    """CPU seconds at ``when``, linear between the samples either side."""
    i = bisect.bisect_left(series, (when, float("-inf")))
    if i == 0:
        return series[0][1]
    if i >= len(series):
        return series[-1][1]
    (t0, c0), (t1, c1) = series[i - 1], series[i]
    return c0 if t1 == t0 else c0 + (c1 - c0) * (when - t0) / (t1 - t0)
