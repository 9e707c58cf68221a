"""`cosim bench`'s own arithmetic: the real-time period search, the CPU samples' interpolation,
and a ceiling ratio that cannot be met when every pair was disturbed."""

from __future__ import annotations

import os

from orchestrator.bench.cpu import CpuSampler, cpu_seconds
from orchestrator.bench.pairs import median_cpu
from orchestrator.bench.realtime import PERIODS, fastest_held
from orchestrator.bench.report import check_targets
from orchestrator.bench.runs import gains_for_period, ring_with_chords


def _search(first_held: int, start: int, max_probes: int) -> tuple[int | None, list[int]]:
    tried: list[int] = []

    def probe(i: int) -> bool:
        tried.append(i)
        return i >= first_held

    return fastest_held(probe, start, len(PERIODS), max_probes), tried


def test_the_search_reaches_a_period_far_slower_than_its_start() -> None:
    # the quick bench used to try three neighbours of the start and report "no period held"
    held, tried = _search(first_held=PERIODS.index(0.03), start=PERIODS.index(0.005), max_probes=5)
    assert held is not None and PERIODS[held] == 0.03
    assert len(tried) <= 5


def test_the_search_goes_faster_when_its_first_probe_holds() -> None:
    held, tried = _search(first_held=PERIODS.index(0.002), start=PERIODS.index(0.004), max_probes=5)
    assert held is not None and PERIODS[held] == 0.002
    assert tried[0] == PERIODS.index(0.004)


def test_the_search_tries_the_slowest_period_before_giving_up() -> None:
    held, tried = _search(first_held=len(PERIODS), start=0, max_probes=10)
    assert held is None and tried[-1] == len(PERIODS) - 1


def test_cpu_between_two_samples_is_interpolated() -> None:
    sampler = CpuSampler({"p": 1})
    sampler.samples["p"] = [(10.0, 1.0), (11.0, 2.0), (12.0, 4.0)]
    assert sampler.cpu_between("p", 10.5, 11.5) == 1.5  # from 1.5 s of CPU to 3.0
    assert sampler.cpu_between("p", 9.0, 11.0) is None  # no sample before the window


def test_cpu_seconds_reads_this_process() -> None:
    before = cpu_seconds(os.getpid())
    sum(i * i for i in range(2_000_000))
    after = cpu_seconds("self")
    assert before is not None and after is not None and after > before
    assert cpu_seconds(2**31 - 1) is None


def test_the_median_run_keeps_figures_that_add_up() -> None:
    runs = [{"a": 1.0, "b": 2.0, "total": 3.0}, {"a": 5.0, "b": 5.0, "total": 10.0},
            {"a": 2.0, "b": 3.0, "total": 5.0}]
    assert median_cpu(runs) == runs[2]


def _report(ratio: float, valid: bool) -> dict:
    n5 = {"followers": 5, "record": True, "steps_per_s": 300.0, "ratio_to_ceiling": ratio,
          "ratio_valid": valid, "disturbed_ratios": [] if valid else [1.09, 1.16],
          "step_p50_us": 3000.0, "realtime_sustainable_period_s": 0.01,
          "cpu_us_per_step": {"total": 4000.0}}
    return {"lockstep": [n5], "realtime": [{"followers": 5, "probes": [
        {"period_s": 0.01, "held": True, "overruns": 0}]}]}


def test_a_ratio_of_disturbed_pairs_is_never_met() -> None:
    ceiling = next(t for t in check_targets(_report(1.12, valid=False)) if "ceiling" in t["target"])
    assert not ceiling["met"] and ceiling["measured"] is None
    assert "invalid" in ceiling["short_by"] and "1.09" in ceiling["short_by"]
    credible = next(t for t in check_targets(_report(0.95, valid=True)) if "ceiling" in t["target"])
    assert credible["met"]


def test_the_cpu_target_is_checked_against_the_total() -> None:
    cpu = next(t for t in check_targets(_report(0.9, valid=True)) if "CPU" in t["target"])
    assert not cpu["met"] and cpu["short_by"] == "2.67x"


def test_every_probe_period_resolves_its_gains(tmp_path) -> None:
    # the quick bench stopped at its first probe on a quiet machine: 1 s is no whole number of
    # 7.5 ms periods, and the gains were resolved with the scenario file's own duration
    scenario = tmp_path / "ring5.toml"
    scenario.write_text(ring_with_chords(5))
    for period in PERIODS:
        sets = gains_for_period(scenario, period)
        assert [s.split("=")[0] for s in sets] == ["control.c", "control.lambda", "control.adaptation_gain"]
        assert all(float(s.split("=")[1]) > 0 for s in sets)


def _arm(steps_per_s: float, p99_ms: float | None = None, overruns: int = 0) -> dict:
    run = {"steps_per_s": steps_per_s, "cpu_us_per_step": {"total": 1e6 / steps_per_s}}
    if p99_ms is not None:
        run["realtime"] = {"lateness_p99_ms": p99_ms, "overruns": overruns}
    return run


def test_a_realtime_lever_is_the_ratio_of_its_lateness_and_says_its_overruns() -> None:
    from orchestrator.bench.levers import lever_result
    from orchestrator.bench.report import lever_lines

    pairs = {"with": [_arm(300, 0.05), _arm(310, 0.2, overruns=3), _arm(305, 0.06)],
             "without": [_arm(290, 1.0), _arm(300, 1.0), _arm(280, 2.0, overruns=7)]}
    lever = lever_result("SCHED_FIFO", "normal", 0.005, pairs)
    assert lever["ratio_of"] == "lateness_p99"
    assert lever["ratios"] == [0.05, 0.2, 0.03] and lever["ratio"] == 0.05  # the median pair
    assert lever["with_lateness_p99_ms"] == 0.06 and lever["without_overruns"] == [0, 0, 7]
    free = lever_result("mesh", "router", None, {"with": [_arm(400)], "without": [_arm(200)]})
    assert free["ratio_of"] == "steps_per_s" and free["ratio"] == 2.0
    assert free["with_cpu_us_per_step"] == 2500.0
    rows = lever_lines([lever, free])
    assert "SCHED_FIFO, --realtime at 5 ms" in rows[-2] and "overruns [0, 3, 0] against [0, 0, 7]" in rows[-2]
    assert "fell behind" not in rows[-2]  # the p99 of one arm is under the period: jitter
    behind = lever_result("mesh", "router", 0.003, {"with": [_arm(330, 586.0, overruns=5992)],
                                                    "without": [_arm(331, 209.0, overruns=2958)]})
    assert lever_lines([behind])[-1].endswith(
        "overruns [5992] against [2958]; both arms fell behind (p99 over the period): a ratio of lags, "
        "not of jitter |")
    assert rows[-1].startswith("| mesh | router | 400 | 200 | 2500 / 5000 | 2.000 (2.00) |")


def test_the_real_time_probes_say_the_first_steps_and_the_stalls_by_cause() -> None:
    from orchestrator.bench.report import probe_lines

    probe = {"period_s": 0.002, "sched": "fifo", "seconds": 60.0, "held": False, "rtf": 0.97,
             "overruns": 12, "lateness_p50_ms": 0.02, "lateness_p99_ms": 0.3, "lateness_p999_ms": 4.1,
             "lateness_max_ms": 101.0, "warmup_step_ms": 6.5,
             "first_100": {"steps": 100, "overruns": 0, "max_ms": 0.9},
             "stalls": {"count": 3, "by_phase": {"controls": 2, "publish": 0, "plants": 1}},
             "cpu_us_per_step": {"total": 3900.0}}
    row = probe_lines([probe])[-1]
    assert row.startswith("| 2 ms | SCHED_FIFO | no | 0.970 | 0.02 / 0.3 / 4.1 / 101 | 12 | 0, 0.9 | 6.5 |")
    assert "| 3 (2, 0, 1) | 3900 |" in row


def test_the_skeleton_lines_give_the_ratio_and_every_part() -> None:
    from orchestrator.bench.report import skeleton_lines
    from orchestrator.bench.skeleton import PARTS

    cpu = {"launcher": 1000.0, "orchestrator": 500.0, "leader": 200.0, "agent-1": 300.0, "total": 2000.0}
    report = {"skeleton": {"rounds": 2, "steps": 600, "bare_over_minimal": 0.8, "ratios": [0.79, 0.81],
                           "steps_per_s": {"bare": 400.0, "minimal": 500.0},
                           "cpu_us_per_step": {"bare": cpu, "minimal": cpu},
                           "parts_us_per_step": dict.fromkeys(PARTS, 50.0)}}
    text = "\n".join(skeleton_lines(report))
    assert "bare / minimal = 0.80 of steps/s (0.79, 0.81)" in text
    assert "| bare | 400 | 2000 | 1000 | 500 | 200 | 300 |" in text
    assert all(f"- {part}: 50" in text for part in PARTS)
