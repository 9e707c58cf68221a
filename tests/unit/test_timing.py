"""DurationHistogram: quantiles within 0.1 % of the exact sorted ones, in constant memory."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orchestrator.run.timing import RELATIVE_WIDTH, SMALLEST_S, DurationHistogram

durations = st.lists(st.one_of(st.just(0.0), st.floats(min_value=0.0, max_value=5e3)), min_size=1,
                     max_size=400)


def exact(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


@settings(max_examples=300, deadline=None)
@given(durations, st.sampled_from([0.0, 0.5, 0.9, 0.99, 1.0]))
def test_quantile_within_a_bin_of_the_exact_one(values: list[float], q: float) -> None:
    histogram = DurationHistogram()
    for value in values:
        histogram.add(value)
    want, got = exact(values, q), histogram.quantile(q)
    if want < SMALLEST_S:
        assert got == 0.0
    else:
        assert abs(got - want) <= RELATIVE_WIDTH * want * (1 + 1e-9), (want, got)
    assert histogram.n == len(values)
    assert histogram.max_s == max(values)
    assert math.isclose(histogram.total_s, sum(values), rel_tol=1e-9, abs_tol=1e-12)


def test_a_long_run_adds_no_memory() -> None:
    rng = np.random.default_rng(3)
    samples = [float(x) for x in rng.lognormal(mean=math.log(3e-3), sigma=0.5, size=200_000)]
    histogram = DurationHistogram()
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for value in samples:
        histogram.add(value)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 10_000, grown  # a list of the durations would be ~1.7 MB
    assert histogram.quantile(0.99) == pytest.approx(sorted(samples)[int(0.99 * len(samples))],
                                                     rel=RELATIVE_WIDTH)


def test_empty_has_no_quantile() -> None:
    with pytest.raises(ValueError, match="no durations"):
        DurationHistogram().quantile(0.5)
