"""Step durations and lateness in constant memory: a log-binned histogram.

A run of any length keeps ~28 000 counters instead of one float per step (a
10-minute run held 600 000 of them, and a sorted copy, in the orchestrator).
Quantiles are exact to 0.1 % of the value above 1 µs; below 1 µs they read 0.
"""

from __future__ import annotations

import math

import numpy as np

SMALLEST_S = 1e-6  # the first bin holds everything below this
RELATIVE_WIDTH = 1e-3  # each further bin is 0.1 % wider than the one before
LARGEST_S = 1e6  # 11 days: lateness of a long --realtime run that falls behind
_LOG_GROWTH = math.log1p(RELATIVE_WIDTH)
_BINS = 2 + int(math.log(LARGEST_S / SMALLEST_S) / _LOG_GROWTH)


class DurationHistogram:
    def __init__(self) -> None:
        self.counts = np.zeros(_BINS, dtype=np.int64)
        self.n = 0
        self.total_s = 0.0
        self.max_s = 0.0

    def add(self, seconds: float) -> None:
        self.n += 1
        self.total_s += seconds
        self.max_s = max(self.max_s, seconds)
        if seconds < SMALLEST_S:
            self.counts[0] += 1
        else:
            self.counts[min(_BINS - 1, 1 + int(math.log(seconds / SMALLEST_S) / _LOG_GROWTH))] += 1

    def quantile(self, q: float) -> float:
        """The value at index ``min(n - 1, int(q n))`` of the sorted durations, to 0.1 %."""
        if self.n == 0:
            raise ValueError("no durations")
        index = min(self.n - 1, int(q * self.n))
        bin_ = int(np.searchsorted(np.cumsum(self.counts), index, side="right"))
        if bin_ == 0:
            return 0.0
        lower = SMALLEST_S * math.exp((bin_ - 1) * _LOG_GROWTH)
        return min(self.max_s, lower * math.sqrt(1.0 + RELATIVE_WIDTH))  # the bin's geometric middle
