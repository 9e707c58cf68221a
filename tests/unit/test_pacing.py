"""--realtime pacing: step 0 is the warm-up, the schedule starts at step 1."""

from __future__ import annotations

import time

import pytest

from orchestrator.run.pacing import FIRST_STEPS, Pacing, RealtimeLost


def test_a_slow_first_step_is_the_warm_up_not_an_overrun() -> None:
    # step 0 does everything for the first time (publishers, routes, first calls) and takes
    # several periods: with --realtime-policy abort that aborted every run at step 1
    pacing = Pacing(0.002, "abort")
    assert pacing.wait_for(0) is None
    time.sleep(0.02)  # ten periods of warm-up work
    assert pacing.wait_for(1) is None
    report = pacing.report(pacing.lateness.n)
    assert report is not None
    assert report["overruns"] == 0 and report["kept"] is True
    assert report["warmup_step_ms"] >= 20.0
    assert report["first_100"]["steps"] == 1 and report["after_100"] is None


def test_the_schedule_counts_from_step_1_and_an_overrun_after_it_aborts() -> None:
    pacing = Pacing(0.002, "abort")
    pacing.wait_for(0)
    pacing.wait_for(1)
    time.sleep(0.02)  # step 1's work took ten periods
    with pytest.raises(RealtimeLost, match="real time lost at step 2"):
        pacing.wait_for(2)


def test_the_first_steps_are_reported_apart_from_the_rest() -> None:
    pacing = Pacing(1e-5, "warn")  # 10 µs: steps come back to back, some overrun
    pacing.wait_for(0)
    for k in range(1, FIRST_STEPS + 51):
        if k == FIRST_STEPS + 10:
            time.sleep(0.2)  # one stall after the first steps
        pacing.wait_for(k)
    report = pacing.report(pacing.lateness.n)
    assert report is not None
    first, rest = report["first_100"], report["after_100"]
    assert first["steps"] == FIRST_STEPS and rest["steps"] == 50
    assert rest["max_ms"] >= 200.0 > first["max_ms"]
    assert report["overruns"] == first["overruns"] + rest["overruns"]
    assert report["lateness_max_ms"] == rest["max_ms"]
    assert report["lateness_p50_ms"] <= report["lateness_p99_ms"] <= report["lateness_p999_ms"]


def test_the_real_time_factor_ends_with_the_last_step_not_with_the_report() -> None:
    # the bench's stats are written after the run's end handshake (seconds, on a loaded machine)
    pacing = Pacing(0.001, "warn")
    for k in range(0, 51):
        pacing.wait_for(k)
    pacing.stop()
    assert pacing.stopped is not None
    paced_wall = pacing.stopped - (pacing.start + pacing.h)
    time.sleep(0.2)  # the end of the run: counts, receipts, closing
    report = pacing.report(pacing.lateness.n)
    assert report is not None and pacing.lateness.n == 50
    assert report["rtf"] == pytest.approx(50 * 0.001 / paced_wall)
